"""What a tuning run found, and where it goes: :class:`TuneResult`, the files, the table.

- **The result** (:func:`tuned_result`): the study's finished trials as this worker holds them
  (:class:`~tunebench.tuning.storage.Mirror`), the best feasible one, or for several objectives
  the point of the front that ``--pick`` or the knee chooses (:mod:`tunebench.tuning.pareto`),
  beside the paper's gains.
- **The files** (:func:`place`): the gains file by the rule of
  :mod:`tunebench.tuning.outputs`, its provenance naming the run that proposed the trial; for
  several objectives the front file first (:mod:`tunebench.tuning.fronts`), which the gains
  file names.
- **The table** (:func:`render_result`): the tuned gains beside the paper's, the objective per
  scenario, where the time went.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.trial import FrozenTrial, TrialState
from rich.table import Table

from tunebench.controllers.gains import read_gains_file
from tunebench.errors import TunebenchError, TuneError
from tunebench.tuning import pareto
from tunebench.tuning.fronts import front_table, write_front
from tunebench.tuning.objective import Objective
from tunebench.tuning.outputs import Placed, place_gains
from tunebench.tuning.spec import TuneSpec
from tunebench.tuning.storage import Mirror, printable, redact, storage_note
from tunebench.tuning.workers import run_records
from tunebench.version import __version__

__all__ = ["TuneResult", "format_gain", "place", "render_result", "tuned_result"]


@dataclasses.dataclass
class TuneResult:
    """What a tuning run found; ``timings`` splits the wall time (s)."""

    controller: str
    study: str
    storage: str
    objective: Objective
    sampler: str
    seed: int
    batch: int
    trials: int  # finished trials in the study at the end
    new_trials: int  # of which this run added
    failed: int  # failed trials in the study
    infeasible: int  # complete trials over the effort limits
    best_number: int
    best_value: float
    best_gains: dict[str, Any]
    best_scores: tuple[float, ...]
    paper_value: float
    paper_gains: dict[str, Any]
    paper_scores: tuple[float, ...]
    out: str | None
    wall: float
    timings: dict[str, float]
    proposer: dict[str, Any] = dataclasses.field(default_factory=dict)  # of the best trial
    runs: dict[str, Any] = dataclasses.field(default_factory=dict)  # the study's history
    storage_note: str = ""  # e.g. that the study's database is not committed
    placed: Placed | None = None  # where the gains went, and why

    best_is_paper: bool = False  # the paper's gains were not beaten
    best_fail_rate: float = 0.0  # Monte Carlo: the best trial's share of failed loops
    # several objectives: the chosen point's values, the front and how the point was chosen
    best_values: tuple[float, ...] = ()
    front: Any = None  # pandas DataFrame, the rows of the --pareto file
    picked: str = ""
    pareto: str | None = None  # the front file written
    # --early-abort: the factor, trials stopped in the study, member-steps of this run's loops
    # in full and how many of them the aborts saved
    early_abort: float | None = None
    aborted: int = 0
    member_steps: int = 0
    member_steps_saved: int = 0


def tuned_result(spec: TuneSpec, mirror: Mirror, added: int) -> TuneResult:
    """The result of a run that added ``added`` trials, from the stored finished trials in
    ``mirror`` (a result dropped because its claim was retired is not one of them)."""
    objective = spec.objective
    everything = [
        t
        for t in mirror.memory.get_trials(deepcopy=False)
        if t.state.is_finished() and mirror.is_stored(t)
    ]
    complete = [t for t in everything if t.state == TrialState.COMPLETE]
    feasible = [t for t in complete if not any(v > 0.0 for v in t.constraints.values())]
    if not feasible:
        raise TuneError(
            f"no trial of study {spec.store.study!r} is usable: {len(everything) - len(complete)}"
            f" failed, {len(complete)} over the effort limits (see their fail_reason,"
            " u_demand_max_abs, sat_fraction)"
        )
    picked, front = "", None
    if objective.objectives:
        best, front, picked = _choose(spec, feasible, mirror)
    else:
        best = min(feasible, key=lambda t: t.value)  # the first of equals: the paper's if tied
    paper_value, paper_scores = _paper(spec, everything)
    return TuneResult(
        controller=spec.target.controller.name,
        study=spec.store.study,
        storage=redact(spec.store.url),
        objective=objective,
        sampler=spec.run.sampler,
        seed=spec.run.seed,
        batch=spec.run.batch,
        trials=len(everything),
        new_trials=added,
        failed=sum(t.state == TrialState.FAIL for t in everything),
        aborted=sum(t.state == TrialState.PRUNED for t in everything),
        infeasible=len(complete) - len(feasible),
        best_number=mirror.stored_number(best),
        best_value=float(best.values[0]),
        best_values=tuple(float(v) for v in best.values),
        front=front,
        picked=picked,
        best_gains=spec.space.decode(best.params),
        best_scores=_scores(best, objective.scenario_names),
        best_fail_rate=float(best.user_attrs.get("fail_rate", 0.0)),
        paper_value=float(paper_value),
        paper_gains=spec.paper_gains,
        paper_scores=paper_scores,
        out=printable(str(spec.output.out)),
        wall=0.0,
        timings={},
        proposer=_proposer(best),
        best_is_paper=bool(best.user_attrs.get("paper")),
        runs=_runs(mirror.stored),
        storage_note=storage_note(spec.store.url),
        early_abort=spec.goal.early_abort,
    )


def _paper(spec: TuneSpec, finished: Sequence[FrozenTrial]) -> tuple[float, tuple[float, ...]]:
    """The paper's objective value and scores: its trial's, or simulated when the study holds
    no complete paper trial (it failed, or another worker's is not stored yet)."""
    objective = spec.objective
    paper = next((t for t in finished if t.user_attrs.get("paper")), None)
    if paper is None or paper.state != TrialState.COMPLETE:
        ev = objective.evaluate([spec.paper_gains])[0]
        return (math.inf if ev.value is None else ev.value), ev.scores
    return paper.values[0], _scores(paper, objective.scenario_names)


def _scores(trial: FrozenTrial, names: Sequence[str]) -> tuple[float, ...]:
    scores = trial.user_attrs.get("scores", {})
    return tuple(math.inf if scores.get(n) is None else float(scores[n]) for n in names)


def _choose(
    spec: TuneSpec, feasible: Sequence[FrozenTrial], mirror: Mirror
) -> tuple[FrozenTrial, Any, str]:
    """The point of a multi-objective study's front that goes into the gains file: the knee,
    or the lowest first objective within the ``--pick`` bounds; the front's rows; how it was
    chosen."""
    values = np.array([t.values for t in feasible], dtype=float)
    on = np.flatnonzero(pareto.non_dominated(values))
    points = values[on]
    metrics = spec.objective.metrics
    bounds = spec.bounds
    if bounds:
        i = pareto.pick(points, metrics, bounds)
        how = (
            f"lowest {metrics[0]} with {', '.join(str(b) for b in bounds)}"
            f" of the {len(on)}-point front"
        )
    else:
        i = pareto.knee(points)
        how = (
            f"knee of the {len(on)}-point front (farthest from the"
            f" {'line' if len(metrics) == 2 else 'plane'} through its extremes,"
            " log10-normalised objectives)"
        )
    chosen = [feasible[j] for j in on]
    table = front_table(
        spec.target.controller.name,
        metrics,
        [mirror.stored_number(t) for t in chosen],
        points,
        [spec.space.decode(t.params) for t in chosen],
    )
    return chosen[i], table, how


def place(result: TuneResult, spec: TuneSpec) -> Placed:
    """Write the gains file (:func:`~tunebench.tuning.outputs.place_gains`) and, for several
    objectives, the front file first (the gains file names it)."""
    out, pareto_path, force = spec.output.out, spec.output.pareto, spec.output.force
    if pareto_path is not None:
        result.pareto = printable(str(pareto_path))
        write_front(pareto_path, result.front, _front_meta(result))
        # a multi-objective study's point is re-chosen from its whole front at every run:
        # the file of the same study is replaced, whatever its first objective
        same = _recorded_objective_id(out, result.controller) == result.objective.describe()
        force = force or same
    models = tuple(sc.model for sc in result.objective.scenarios)
    return place_gains(
        out, result.controller, result.best_gains, _provenance(result), force, models
    )


def _recorded_objective_id(out: Path, controller: str) -> Any:
    try:
        return read_gains_file(out, controller).provenance.get("objective_id")
    except (TunebenchError, OSError):
        return None


def _portable(path: str) -> str:
    """A scenario file as a front file records it: relative to the working directory when it
    lies under it (a front committed from a repository names ``scenarios/...``, not the
    machine's absolute path), else as given; a reader falls back to the scenario's name."""
    if not path:
        return path
    try:
        return Path(path).resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return path


def _front_meta(result: TuneResult) -> dict[str, Any]:
    """The first line of a front file: what it is a front of."""
    obj = result.objective
    return {
        "tunebench": __version__,
        "study": result.study,
        "storage": result.storage,
        "objectives": list(obj.metrics),
        "aggregate": obj.aggregate,
        "scenarios": list(obj.scenario_names),
        "scenario_files": [_portable(sc.source) for sc in obj.scenarios],
        "objective_id": obj.describe(),
        # what `front --paper/--gains` needs to simulate a point on the same loops
        "objective_args": {
            "aggregate": obj.aggregate,
            "u_limit": obj.u_limit if math.isfinite(obj.u_limit) else "inf",
            "max_sat_fraction": obj.max_sat_fraction,
            "samples": obj.samples,
            "sample_seed": obj.sample_seed,
            "max_fail_rate": obj.max_fail_rate,
            "lost_fraction": obj.lost_fraction,
        },
        "trials": result.trials,
        "chosen_trial": result.best_number,
        "picked": result.picked,
    }


def _proposer(trial: FrozenTrial) -> dict[str, Any]:
    """Sampler, seed, stream and worker of the run that proposed ``trial``, from its own
    attributes (a trial of the paper's gains was proposed by no sampler)."""
    attrs = trial.user_attrs
    return {k: attrs[k] for k in ("sampler", "seed", "sampler_seed", "worker", "run") if k in attrs}


def _runs(study: optuna.Study) -> dict[str, Any]:
    """The study's history of runs, oldest first (study user attributes ``run:<key>``)."""
    return run_records(study._storage.get_study_user_attrs(study._study_id))


def _provenance(result: TuneResult) -> dict[str, Any]:
    """What the gains file records. sampler, seed and worker are those of the run that proposed
    the best trial (not of this run, which may have resumed someone else's study)."""
    who = result.proposer
    best_run = result.runs.get(who.get("run", ""), {})
    prov = {
        "tunebench": __version__,
        "study": result.study,
        "storage": result.storage,
        "trial": result.best_number,
        "objective": result.best_value,
        "paper_objective": result.paper_value,
        "metric": result.objective.metric,
        "aggregate": result.objective.aggregate,
        "u_limit": result.objective.u_limit,
        "max_sat_fraction": result.objective.max_sat_fraction,
        "scenarios": list(result.objective.scenario_names),
        **_sampling(result),
        "sampler": who.get("sampler", "unknown (the trial predates run records)"),
        "seed": who.get("seed"),
        "batch": best_run.get("batch", result.batch),
        "trials": result.trials,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "objective_id": result.objective.describe(),
        "runs": len(result.runs),
    }
    if result.early_abort is not None:  # the search stopped trials that could not be the best
        prov["early_abort"] = result.early_abort
    if result.objective.mode != "exact":
        prov["mode"] = result.objective.mode
    if prov["seed"] is None:  # the paper's gains, or a trial from before run records
        del prov["seed"]
    if result.best_is_paper:
        prov["sampler"] = "none (the paper's gains)"
    for key in ("sampler_seed", "worker", "run"):
        if key in who:
            prov[key] = who[key]
    if result.storage_note:
        prov["storage_note"] = result.storage_note
    if result.objective.objectives:
        prov["objectives"] = list(result.objective.metrics)
        prov["objective_values"] = dict(
            zip(result.objective.metrics, result.best_values, strict=True)
        )
        prov["picked"] = result.picked
        if result.pareto is not None:
            prov["pareto"] = result.pareto
    return prov


def _sampling(result: TuneResult) -> dict[str, Any]:
    """The Monte Carlo part of the provenance: samples per scenario, ``sample_seed`` (one int
    when every scenario shares it, which ``check`` refuses to reuse), ``max_fail_rate`` and the
    best trial's ``fail_rate``."""
    objective = result.objective
    if not objective.monte_carlo:
        return {}
    ident = objective.describe()
    seeds = set(objective.sample_seeds.values())
    return {
        "samples": ident["samples"],
        "sample_seed": seeds.pop() if len(seeds) == 1 else objective.sample_seeds,
        "max_fail_rate": objective.max_fail_rate,
        "fail_rate": result.best_fail_rate,
        "lost_fraction": objective.lost_fraction,
    }


def format_gain(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(f"{float(v):.4g}" for v in value) + "]"
    return f"{float(value):.4g}"


def render_result(result: TuneResult, console: Any) -> None:
    """The best gains beside the paper's, both objectives and the per-scenario metric."""
    obj = result.objective
    table = Table(
        title=f"{result.controller}: tuned (trial {result.best_number}) vs paper",
        caption=f"study {result.study!r} in {result.storage}",
    )
    table.add_column("")
    table.add_column("paper", justify="right")
    table.add_column("tuned", justify="right")
    for gain in result.objective.controller.gains:
        if gain.name in result.best_gains:
            table.add_row(
                gain.name,
                format_gain(result.paper_gains[gain.name]),
                format_gain(result.best_gains[gain.name]),
            )
    table.add_section()
    table.add_row(
        f"objective: {obj.metric} ({obj.aggregate})",
        f"{result.paper_value:.4g}",
        f"[bold]{result.best_value:.4g}[/bold]",
    )
    for name, paper, best in zip(
        obj.scenario_names, result.paper_scores, result.best_scores, strict=True
    ):
        table.add_row(f"  {obj.metric} on {name}", f"{paper:.4g}", f"{best:.4g}")
    console.print(table)
    t = result.timings
    console.print(
        f"{result.trials} trials in the study ({result.new_trials} new, {result.failed} failed,"
        f" {result.infeasible} over the effort limits |u_demand| <= {obj.u_limit:g} V,"
        f" sat_fraction <= {obj.max_sat_fraction:g});"
        f" {result.wall:.1f} s:"
        + (f" compiling the simulator {t['compile']:.1f} s," if t.get("compile") else "")
        + f" simulation {t['simulation']:.1f} s, sampler {t['sampler']:.1f} s,"
        f" storage {t['storage']:.1f} s"
    )
    if result.early_abort is not None:
        share = result.member_steps_saved / result.member_steps if result.member_steps else 0.0
        console.print(
            f"early abort at {result.early_abort:g}x the best: {result.aborted} trials of the"
            f" study stopped; this run simulated"
            f" {result.member_steps - result.member_steps_saved:,} of {result.member_steps:,}"
            f" member-steps ({100 * share:.1f} % saved)"
        )
    placed = result.placed
    if placed is not None and placed.kept is not None:
        console.print(
            f"kept {printable(str(placed.kept))}: {placed.why}; this run's best written to"
            f" {result.out} (--force overwrites)"
        )
    else:
        console.print(f"best gains written to {result.out}")
    if result.objective.objectives:
        values = ", ".join(
            f"{m} {v:.4g}" for m, v in zip(obj.metrics, result.best_values, strict=True)
        )
        console.print(
            f"the gains file holds trial {result.best_number}, the {result.picked}: {values}"
        )
        if result.pareto is not None:
            console.print(f"front written to {result.pareto} ({len(result.front)} points)")
    if result.storage_note:
        console.print(f"note: {result.storage_note} (recorded in the gains file)")
