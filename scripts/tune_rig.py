"""Tune the controllers on the realistic rig's plant spread with one budget; write results.

    python scripts/tune_rig.py [--trials 512] [--batch 64] [--seed 0] [--sampler tpe]
                               [--aggregate cvar90] [--u-limit 9] [--fail-rate pid=1] [--fresh]
                               [--controllers abca bsmca pid] [--report tuning-rig.md]

``--controllers``: the tunings, each a controller or ``NAME+observer`` (the controller with the
velocity observer, its bandwidth tuned with the gains: ``tune --observer``), its gains file
results/gains/rig/NAME.toml or NAME-observer.toml; ``--report``: the report's file name.
``--noise-top M``: the position noise's training spread widened to uniform [1 um, M] (m; the
scenarios' own is [1, 4] um), the scenarios renamed ``rig-...-noise-Xum`` and the gains file
NAME-noise-Xum.toml (issue 24: a gain set whose noise margin falls short of its spread).
``--suffix S``: the gains files NAME-S.toml (e.g. a retune with a stricter ``--u-limit``);
``--samples N``: N training draws per scenario instead of the files' 16.

The rig scenarios (``rig-table2``, ``rig-step``: a 100 Hz valve, one-sample delay, noisy
position, filtered-difference velocity, noisy pressures, +-10 V) over the Monte Carlo samples of
their ``[uncertainty]`` (16 draws of seed 1 each: every trial runs on 32 closed loops), under
the limits: |u_demand| <= 9 V and at most 1 % of the steps at the limit on EVERY loop, and no
loop may diverge or lose tracking (``--max-fail-rate 0``). 9 V, not the 10 V the gate holds
the gains to, is a design margin: gains tuned at 10 V on these 32 loops sit on the limit, and
asked for 10.2-10.3 V on 3 of 64 held-out loops. ``--fail-rate C=R`` (repeatable) lets
controller C's loops lose tracking on a fraction R: no PID of the 512 trials tracked every
draw within 5 % of the amplitude (the best lost at least 19 % of the loops), so the PID is
tuned with the fail rate counted and reported, not bounded (default ``pid=1``). The objective is the
``--aggregate`` of rms over the 32 loops: cvar90, the mean of the worst 10 % (4 loops), so the
tail counts and a p90's blind spot (the worst few loops) is closed.

Writes results/gains/rig/{abca,bsmca,pid}.toml (by default) (through ``tune_controller``; studies in
results/studies.db under their default names) and results/tuning-rig.md: the budget, the best
objective per controller beside the paper's, the wall time and where it went, the gains. The
comparison on held-out draws is scripts/robustness.py's (results/robustness.md).
"""

from __future__ import annotations

import dataclasses
import datetime
import os

from tune_paper import arguments, delete_studies  # scripts/ is on the path

import tunebench as tb
from tunebench.tuning.loop import format_gain, tune_controller

RIG_SCENARIOS = ("rig-table2", "rig-step")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the checkout


def main() -> None:
    args, results, storage = arguments(
        __doc__, trials=512, aggregate="cvar90", u_limit=9.0, fail_rate=["pid=1"], extra=_extra
    )
    scenarios, suffix = RIG_SCENARIOS, f"-{args.suffix}" if args.suffix else ""
    if args.noise_top is not None:
        suffix = suffix or f"-noise-{args.noise_top * 1e6:g}um"
        scenarios = tuple(widened_noise(tb.load_scenario(s), args.noise_top) for s in scenarios)
    runs = tune_controllers(
        args, results, storage, scenarios, "rig", args.controllers, suffix=suffix
    )
    lines = _report(args, runs)
    (results / args.report).write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {results / args.report}")


def _extra(parser) -> None:
    parser.add_argument("--controllers", nargs="+", default=list(tb.PAPER_CONTROLLERS))
    parser.add_argument("--report", default="tuning-rig.md")
    parser.add_argument("--noise-top", type=float, default=None)
    parser.add_argument("--suffix", default="")
    parser.add_argument("--samples", type=int, default=None)


def widened_noise(scenario: tb.Scenario, top: float) -> tb.Scenario:
    """``scenario`` with its ``[uncertainty.sensor] noise_std`` draw's upper end at ``top``."""
    draws = tuple(
        dataclasses.replace(d, b=top) if (d.table, d.name) == ("sensor", "noise_std") else d
        for d in scenario.uncertainty.draws
    )
    if draws == scenario.uncertainty.draws:
        raise SystemExit(f"--noise-top: {scenario.name} draws no noise_std")
    return dataclasses.replace(
        scenario,
        name=f"{scenario.name}-noise-{top * 1e6:g}um",
        uncertainty=dataclasses.replace(scenario.uncertainty, draws=draws),
    )


def tuning_name(entry: str) -> tuple[str, bool]:
    """``"pff+observer"`` -> ("pff", True); ``"pff"`` -> ("pff", False)."""
    name, _, option = entry.partition("+")
    if option not in ("", "observer"):
        raise SystemExit(f"--controllers: {entry!r}: NAME or NAME+observer")
    return name, option == "observer"


def gains_stem(entry: str) -> str:
    name, observer = tuning_name(entry)
    return f"{name}-observer" if observer else name


def tune_controllers(
    args,
    results,
    storage,
    scenario_names,
    gains_dir: str,
    controllers=tb.PAPER_CONTROLLERS,
    suffix: str = "",
) -> dict:
    """The ``controllers`` (the paper's three; :func:`tuning_name`) tuned with one budget on
    ``scenario_names`` (each over its ``[uncertainty]`` draws), their gains into
    results/gains/``gains_dir``/; ``--fresh`` drops their studies first. Also
    scripts/tune_press_fit.py's."""
    scenarios = tuple(tb.load_scenario(s) for s in scenario_names)
    fail_rate = {c: float(r) for c, r in (item.split("=") for item in args.fail_rate)}
    if args.fresh:
        for name in {tuning_name(entry)[0] for entry in controllers}:
            delete_studies(
                storage, scenarios, controllers=(name,), aggregate=args.aggregate,
                u_limit=args.u_limit, max_fail_rate=fail_rate.get(name, 0.0),
            )  # fmt: skip
    runs = {}
    for entry in controllers:
        name, observer = tuning_name(entry)
        runs[entry] = r = tune_controller(
            name,
            observer=observer,
            scenarios=list(scenario_names),
            samples=getattr(args, "samples", None),
            aggregate=args.aggregate,
            u_limit=args.u_limit,
            max_fail_rate=fail_rate.get(name, 0.0),
            trials=args.trials,
            batch=args.batch,
            sampler=args.sampler,
            seed=args.seed,
            storage=storage,
            out=results / "gains" / gains_dir / f"{gains_stem(entry)}{suffix}.toml",
            force=True,  # this script regenerates the committed results: its files are the record
        )
        print(f"{entry}: best {r.best_value:.4g} (paper {r.paper_value:.4g}) in {r.wall:.0f} s")
    return runs


def _study_wall(result) -> float:
    """Seconds the study's runs took together (started -> ended of each run record)."""
    when = datetime.datetime.fromisoformat
    return sum(
        (when(run["ended"]) - when(run["started"])).total_seconds()
        for run in result.runs.values()
        if "ended" in run and "started" in run
    )


def _report(
    args,
    runs,
    title: str = "Robust tuning on the realistic rig",
    script: str = "scripts/tune_rig.py",
    where: str = 'docs/rig-and-robustness.md, "A realistic rig"',
    gains_dir: str = "rig",
    follow: str = (
        "How these gains do on fresh (held-out) plants, against the paper's, the ideal-tuned"
        " and the nominal-rig-tuned ones, and the CI gate: `results/robustness.md`."
    ),
) -> list[str]:
    """The tuning report's lines (also scripts/tune_press_fit.py's, with its names)."""
    first = next(iter(runs.values()))
    obj = first.objective
    total = sum(_study_wall(r) for r in runs.values())
    per = {sc.name: sum(s.name == sc.name for s in obj.loops) for sc in obj.scenarios}
    out = [
        f"# {title}",
        "",
        f"Generated by `python {script}"
        f" --trials {args.trials} --batch {args.batch} --seed {args.seed}"
        f" --sampler {args.sampler} --aggregate {args.aggregate} --u-limit {args.u_limit:g}"
        + "".join(f" --fail-rate {item}" for item in args.fail_rate)
        + f"{' --fresh' if args.fresh else ''}"
        + (f" --controllers {' '.join(runs)}" if hasattr(args, "controllers") else "")
        + (f" --report {args.report}" if hasattr(args, "report") else "")
        + (f" --noise-top {args.noise_top:g}" if getattr(args, "noise_top", None) else "")
        + (f" --suffix {args.suffix}" if getattr(args, "suffix", "") else "")
        + (f" --samples {args.samples}" if getattr(args, "samples", None) else "")
        + f"` on {datetime.date.today().isoformat()}"
        f" ({os.cpu_count()} cores), tunebench {tb.__version__}.",
        "",
        f"- Scenarios: {', '.join(obj.scenario_names)} ({where}), each over"
        f" the Monte Carlo samples of its `[uncertainty]` ({', '.join(map(str, per.values()))}"
        f" draws, seed {', '.join(str(s) for s in sorted(set(obj.sample_seeds.values())))};"
        ' docs/rig-and-robustness.md, "Plant uncertainty"): every trial runs on'
        f" {obj.n_loops} closed loops in one batch.",
        f"- Budget: {args.trials} trials per controller (trial 0: the default gains, the"
        " paper's or for pff and adrc the model's; with the observer, at 50 Hz),"
        f" asked and simulated in batches of {args.batch}; sampler {args.sampler},"
        f" seed {args.seed}.",
        f"- Objective: {obj.metric} of e = x_p - x_d, {obj.aggregate} over the"
        f" {obj.n_loops} loops. Limits on every loop: |u| asked for <= {obj.u_limit:g} V"
        f" (before the command limit), at the limit in at most {100 * obj.max_sat_fraction:g} %"
        " of the steps. No loop may diverge or lose tracking (rms >"
        f" {100 * obj.lost_fraction:g} % of the reference amplitude), except where the table's"
        " fail-rate column says otherwise.",
        f"- Wall time: {total:.0f} s for the {len(runs)} tunings,"
        f" {sum(r.trials for r in runs.values()) * obj.n_loops:,} closed loops of"
        f" {obj.scenarios[0].duration:g} s (load"
        f" average {os.getloadavg()[1]:.1f} over the last 5 minutes of the run).",
        "",
        "## Best objective per controller",
        "",
        f"| controller | paper {obj.aggregate} {obj.metric} | tuned | paper / tuned | best trial"
        " | fail rate allowed | best's fail rate | failed | over the limits | study wall (s)"
        " | last run: wall (s) | simulation (s) | sampler (s) | storage (s) |",
        "| --- |" + " ---: |" * 13,
    ]
    for name, r in runs.items():
        t = r.timings
        paper = "infeasible" if not r.paper_value < float("inf") else f"{r.paper_value:.4g}"
        ratio = "-" if paper == "infeasible" else f"{r.paper_value / r.best_value:.3g}"
        out.append(
            f"| {name} | {paper} | {r.best_value:.4g} | {ratio} | {r.best_number} |"
            f" {r.objective.max_fail_rate:g} | {r.best_fail_rate:.3g} |"
            f" {r.failed} | {r.infeasible} | {_study_wall(r):.0f} | {r.wall:.0f} |"
            f" {t['simulation']:.0f} |"
            f" {t['sampler']:.0f} | {t['storage']:.0f} |"
        )
    out += [
        "",
        "The paper's value is its objective on the same loops, whether or not it is within the"
        " limits (trial 0 of each study says which limit it breaks, if any). Study wall: the"
        " summed duration of every run of the study (its run records); the last run's split"
        " (simulation, sampler, storage) is this script's run, which for a study already"
        " complete only reloads it.",
        "",
        "## Robust-tuned gains",
        "",
    ]
    for name, r in runs.items():
        gains = ", ".join(f"{k} = {format_gain(v)}" for k, v in r.best_gains.items())
        where = os.path.relpath(r.out, ROOT) if r.out else f"results/gains/{gains_dir}/"
        out.append(f"- {name} (`{where}`): {gains}")
    return [*out, "", follow]


if __name__ == "__main__":
    main()
