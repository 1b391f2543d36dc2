"""What a tune is asked to do, checked before the storage is touched: :class:`TuneSpec`.

    spec = TuneSpec.build("abca", trials=1000, batch=64)  # tune_controller's keyword options
    run_tuning(spec)                                      # tunebench.tuning.loop

==========  ========================================================================================
part        holds
==========  ========================================================================================
``Target``  what to tune: the controller (resolved once, here), the scenarios, their samples
``Goal``    the objective and its limits: metric(s), aggregate, ``--pick``, effort and fail limits,
            the early abort, the simulator's mode
``Store``   the storage: its URL, the study's name, the worker's lease, the poll interval
``Run``     the run: sampler, batch, budget of trials, timeout, seed
``Output``  the output: the gains file, the front file, ``--force``
==========  ========================================================================================

A part checks what it can alone when it is made: the target its controller and scenarios, the
run its sampler, budget and seed (drawn when not given), the store its lease. :class:`TuneSpec`
checks the rest, which needs several parts: the objective on the target's loops (the
:class:`~tunebench.tuning.objective.Objective` it builds), the early abort, ``--pick``, the
sampler against the objectives, the paper's gains in the search space, the sampler's optional
dependency, the gains and front files. It fills in what defaults to something of another part
(the study's name, the gains file, the front file), so a built spec leaves nothing open. Every
failure is the one-line error the command prints, with the message it always had.
:meth:`TuneSpec.build` checks in the order ``tune`` always did (the controller; the sampler,
the budget; the lease; the seed; the scenarios; the rest), but that the seed, being the run's,
now comes before the lease.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tunebench.controllers import Controller
from tunebench.controllers.base import OBSERVER_BANDWIDTH
from tunebench.defaults import DEFAULT_MAX_MEMBER_STEPS
from tunebench.errors import TuneError
from tunebench.model.plant import PlantParams
from tunebench.model.scenario import PAPER_SCENARIOS, Scenario, load_scenario
from tunebench.phases import check_work
from tunebench.tuning.objective import DEFAULT_MAX_SAT_FRACTION, DEFAULT_U_LIMIT, Objective
from tunebench.tuning.outputs import check_writable
from tunebench.tuning.pareto import Bound, parse_pick
from tunebench.tuning.samplers import SAMPLERS, make_sampler
from tunebench.tuning.spaces import OBSERVER_DEFAULT, SearchSpace, search_space, tunable
from tunebench.tuning.storage import DEFAULT_STORAGE, default_study_name
from tunebench.tuning.workers import DEFAULT_LEASE

__all__ = ["Goal", "Output", "Run", "Store", "Target", "TuneSpec", "pareto_file", "study_name"]


@dataclasses.dataclass(frozen=True)
class Target:
    """What to tune: a controller's gains on scenarios, or on Monte Carlo samples of them.

    ``controller``: a tunable controller or its name, resolved here once; ``scenarios``: names,
    .toml paths or scenarios, loaded here (None or empty: :data:`PAPER_SCENARIOS`);
    ``samples``, ``sample_seed``: the Monte Carlo draws of each scenario's ``[uncertainty]``
    (None: the file's; 0 samples: the nominal scenarios); ``observer``: the controller runs
    the velocity observer, whose bandwidth is tuned with its gains (tunebench.model.observer).
    """

    controller: type[Controller]
    scenarios: tuple[Scenario, ...]
    samples: int | None = None
    sample_seed: int | None = None
    observer: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "controller", tunable(self.controller))
        loaded = tuple(load_scenario(s) for s in (self.scenarios or PAPER_SCENARIOS))
        object.__setattr__(self, "scenarios", loaded)

    def model(self) -> PlantParams:
        """The believed plant the search space hangs on; the scenarios must agree on the paper
        gains it gives (ABCA's theta_hat(0) is the model's nominal theta)."""
        ctrl, first = self.controller, self.scenarios[0]
        paper = ctrl.defaults(first.model)
        for sc in self.scenarios[1:]:
            if ctrl.defaults(sc.model) != paper:
                raise TuneError(
                    f"scenarios {first.name!r} and {sc.name!r} give {ctrl.name} different default"
                    " gains (their [model] differs); tune them in separate studies"
                )
        return first.model


@dataclasses.dataclass(frozen=True)
class Goal:
    """The objective and its limits, as given; :class:`TuneSpec` checks them on the target.

    ``objectives`` (2 or 3 metrics, the first an error): a multi-objective study, whose gains
    file holds the knee of the front or, with ``pick`` (bounds like ``"u_tv<=2000"``), the
    lowest first objective within the bounds. ``early_abort``: the factor (>= 1) or None.
    """

    metric: str
    aggregate: str
    objectives: tuple[str, ...]
    pick: tuple[str, ...]
    u_limit: float
    max_sat_fraction: float
    max_fail_rate: float
    early_abort: float | None
    mode: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "objectives", tuple(self.objectives))
        pick = self.pick
        if isinstance(pick, str):  # one text, which may hold several bounds
            pick = (pick,) if pick else ()
        object.__setattr__(self, "pick", tuple(pick))


@dataclasses.dataclass(frozen=True)
class Store:
    """Where the study lives: ``url`` (an Optuna RDB URL or ``journal:PATH``), ``study`` (its
    name; None: the default one, set by :class:`TuneSpec`), ``lease`` (s: how long other hosts
    wait for this worker's heartbeat before they take back its claims), ``poll`` (s: how often a
    worker with nothing left to claim looks again)."""

    url: str
    study: str | None
    lease: float
    poll: float

    def __post_init__(self) -> None:
        if not (self.lease > 0 and math.isfinite(self.lease)):
            raise TuneError(f"--lease must be > 0 seconds, got {self.lease!r}")


@dataclasses.dataclass(frozen=True)
class Run:
    """How this worker searches: ``sampler``, ``batch`` trials asked and simulated together,
    ``trials`` the study's budget of finished trials, ``timeout`` (s) after which no new batch
    starts, ``seed`` the sampler's (None: drawn here, and recorded by the run)."""

    sampler: str
    batch: int
    trials: int
    timeout: float | None
    seed: int | None

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise TuneError(f"unknown sampler {self.sampler!r} (samplers: {', '.join(SAMPLERS)})")
        if isinstance(self.trials, bool) or self.trials <= 0:
            raise TuneError(f"--trials must be > 0, got {self.trials!r}")
        if isinstance(self.batch, bool) or self.batch <= 0:
            raise TuneError(f"--batch must be > 0, got {self.batch!r}")
        if self.timeout is not None and not self.timeout > 0:
            raise TuneError(f"--timeout must be > 0 seconds, got {self.timeout!r}")
        if self.seed is None:
            object.__setattr__(self, "seed", int.from_bytes(os.urandom(4), "little"))
        if not 0 <= self.seed < 2**32:
            raise TuneError(f"--seed must be in [0, 2^32), got {self.seed!r}")


@dataclasses.dataclass(frozen=True)
class Output:
    """The gains file ``out`` (None: ``results/gains/CONTROLLER.toml``), the front file
    ``pareto`` of a multi-objective study (None: ``OUT-pareto.csv`` beside ``out``), and
    ``force``: replace ``out`` even if it records a better or another objective."""

    out: Path | None
    pareto: Path | None
    force: bool

    def __post_init__(self) -> None:
        for key in ("out", "pareto"):
            if getattr(self, key) is not None:
                object.__setattr__(self, key, Path(getattr(self, key)))


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    """One tune, checked: its parts, with the study name and the files filled in, and what the
    loop needs from them: the objective, the search space, the paper's gains, the ``--pick``
    bounds (see the module docstring)."""

    target: Target
    goal: Goal
    store: Store
    run: Run
    output: Output
    # built from the parts in __post_init__
    objective: Objective = dataclasses.field(init=False, repr=False, compare=False)
    bounds: tuple[Bound, ...] = dataclasses.field(init=False, repr=False, compare=False)
    space: SearchSpace = dataclasses.field(init=False, repr=False, compare=False)
    paper_gains: dict[str, Any] = dataclasses.field(init=False, repr=False, compare=False)
    paper_params: dict[str, float] = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        objective = self._objective()
        early_abort = self.goal.early_abort
        if early_abort is not None:
            number = isinstance(early_abort, (int, float)) and not isinstance(early_abort, bool)
            if not (number and math.isfinite(early_abort) and early_abort >= 1):
                raise TuneError(
                    f"--early-abort must be a factor >= 1 (a stopped trial then ends above the"
                    f" best), got {early_abort!r}"
                )
            early_abort = float(early_abort)
            objective.check_early_abort()
        multi = bool(objective.objectives)
        if (self.goal.pick or self.output.pareto is not None) and not multi:
            raise TuneError("--pick and --pareto need two or three --objective")
        bounds = parse_pick(self.goal.pick, objective.metrics) if self.goal.pick else ()
        if multi and self.run.sampler == "cmaes":
            raise TuneError(
                "--sampler cmaes minimises one objective; with several --objective use tpe,"
                " nsga2, gp or random"
            )
        space, paper_gains, paper_params = self._paper_point()
        make_sampler(self.run.sampler, self.run.seed, self.run.batch)  # a missing dependency
        name = self.store.study or study_name(objective, early_abort, self.target.observer)
        built = {
            "objective": objective, "bounds": bounds, "space": space, "paper_gains": paper_gains,
            "paper_params": paper_params,
            "goal": dataclasses.replace(self.goal, early_abort=early_abort),
            "store": dataclasses.replace(self.store, study=name),
            "output": self._output(multi),
        }  # fmt: skip
        for key, value in built.items():
            object.__setattr__(self, key, value)

    def _objective(self) -> Objective:
        target, goal = self.target, self.goal
        return Objective(
            target.controller, target.scenarios, goal.metric, goal.aggregate, goal.u_limit,
            goal.max_sat_fraction, target.samples, target.sample_seed, goal.max_fail_rate,
            objectives=goal.objectives, mode=goal.mode,
        )  # fmt: skip

    def _paper_point(self) -> tuple[SearchSpace, dict[str, Any], dict[str, float]]:
        """The search space, the paper's gains and their parameters, which must lie in it."""
        ctrl = self.target.controller
        model = self.target.model()
        space = search_space(ctrl, model, observer=self.target.observer)
        paper_gains = ctrl.defaults(model)
        if self.target.observer:  # the paper's gains with the observer at its default
            paper_gains = {**paper_gains, OBSERVER_BANDWIDTH: OBSERVER_DEFAULT}
        paper_params = space.encode(paper_gains)
        if not space.contains(paper_params):
            raise TuneError(f"the paper's {ctrl.name} gains lie outside its search space here")
        return space, paper_gains, paper_params

    def _output(self, multi: bool) -> Output:
        """The files filled in and checked: the gains file writable before the first trial (not
        after the last), the front file (several objectives only) not a folder."""
        given = self.output
        out = given.out
        if out is None:
            out = Path("results") / "gains" / f"{self.target.controller.name}.toml"
        check_writable(out)
        pareto = None
        if multi:
            pareto = given.pareto if given.pareto is not None else pareto_file(out)
            check_writable(pareto, "--pareto")
        return dataclasses.replace(given, out=out, pareto=pareto)

    @classmethod
    def build(
        cls,
        controller: str | type[Controller],
        *,
        scenarios: Sequence[str | Path | Scenario] | None = None,
        samples: int | None = None,
        sample_seed: int | None = None,
        metric: str = "rms",
        aggregate: str = "mean",
        objectives: Sequence[str] = (),
        pick: Sequence[str] | str = (),
        u_limit: float = DEFAULT_U_LIMIT,
        max_sat_fraction: float = DEFAULT_MAX_SAT_FRACTION,
        max_fail_rate: float = 0.0,
        early_abort: float | None = None,
        mode: str = "exact",
        storage: str = DEFAULT_STORAGE,
        study: str | None = None,
        lease: float = DEFAULT_LEASE,
        poll: float = 1.0,
        sampler: str = "tpe",
        batch: int = 64,
        trials: int = 200,
        timeout: float | None = None,
        seed: int | None = None,
        out: str | Path | None = None,
        pareto: str | Path | None = None,
        force: bool = False,
        observer: bool = False,
        max_member_steps: float = DEFAULT_MAX_MEMBER_STEPS,
    ) -> TuneSpec:
        """The spec of :func:`~tunebench.tuning.loop.tune_controller`'s keyword options.

        ``scenarios``: names or .toml paths, default :data:`PAPER_SCENARIOS`. ``samples``,
        ``sample_seed``: Monte Carlo samples of each scenario's ``[uncertainty]`` (default the
        file's; 0 = the nominal scenarios), every trial on all of them, ``aggregate`` over the
        loops; ``max_fail_rate``: the fraction of those loops that may diverge or lose tracking
        (see :class:`~tunebench.tuning.objective.Objective`). ``seed``: the sampler's seed
        (drawn and recorded when None). ``out``: the gains file, default
        ``results/gains/CONTROLLER.toml``; an existing one with a better objective for the same
        objective is kept unless ``force`` (see :func:`tunebench.tuning.outputs.place_gains`).
        ``storage``, ``study``, ``lease``, ``poll``: see :class:`Store`. ``observer``: tune
        the controller with the velocity observer, its bandwidth a parameter of the search.

        ``objectives`` (2 or 3 metrics, the first an error; one is ``metric``): a
        multi-objective study; its non-dominated feasible trials go to ``pareto`` (default
        ``OUT-pareto.csv`` beside ``out``) and the gains file holds the knee of that front, or
        with ``pick`` (bounds like ``"u_tv<=2000"``) the lowest first objective within the
        bounds (:mod:`tunebench.tuning.pareto`).

        ``early_abort`` (FACTOR >= 1, off by default): stop a trial's loops once its lower bound
        (:class:`~tunebench.tuning.objective.EarlyAbort`) exceeds FACTOR x the best feasible
        value stored before its batch; such a trial could never have been the best. Only for one
        objective with a bounded metric (rms, max_abs, iae, peak_to_peak); the factor is part of
        the study's identity and default name (``-abortF``) and of the gains file's provenance.

        ``mode``: the simulator's arithmetic, "exact" (default) or "fast" (the lane kernel's
        fast mode, within 1e-9 of exact and faster on big batches); part of the study's
        identity and, when fast, of its default name (``-fast``) and the provenance. ``check``
        judges the gains in exact mode either way.

        ``max_member_steps``: a budget whose closed loops would simulate more steps than this
        (trials x loops x steps) is refused here (:func:`tunebench.phases.check_work`).
        """
        controller = tunable(controller)  # an unknown or untunable controller comes first
        run = Run(sampler, batch, trials, timeout, seed)
        store = Store(storage, study, lease, poll)
        target = Target(controller, scenarios, samples, sample_seed, observer)
        goal = Goal(
            metric, aggregate, tuple(objectives), pick, u_limit, max_sat_fraction, max_fail_rate,
            early_abort, mode,
        )  # fmt: skip
        spec = cls(target, goal, store, run, Output(out, pareto, force))
        check_work(*spec.work, max_member_steps, mode, "give fewer --trials or --samples, or"
                   " shorter scenarios")  # fmt: skip
        return spec

    @property
    def work(self) -> tuple[int, int]:
        """(closed loops, member-steps) of the whole budget: trials x the objective's loops."""
        trials = self.run.trials
        return trials * self.objective.n_loops, trials * self.objective.member_steps


def pareto_file(out: Path) -> Path:
    """The default --pareto: ``results/gains/pid.toml`` -> ``results/gains/pid-pareto.csv``."""
    return out.with_name(f"{out.stem}-pareto.csv")


def study_name(
    objective: Objective, early_abort: float | None = None, observer: bool = False
) -> str:
    """A tune's default study name (:func:`~tunebench.tuning.storage.default_study_name`); a
    multi-objective study names all its objectives, an early abort its factor (``-abort2``),
    a controller with the velocity observer ``-observer``."""
    controller = objective.controller.name
    name = default_study_name(controller, objective)
    if objective.objectives:
        head = f"{controller}-{objective.metric}-"
        name = f"{controller}-{'+'.join(objective.objectives)}-" + name.removeprefix(head)
    if early_abort is not None:
        name += f"-abort{early_abort:g}"
    return name + ("-observer" if observer else "")
