"""The controllers' error-effort Pareto fronts on the realistic rig, with one budget.

    python scripts/pareto_rig.py [--trials 640] [--batch 64] [--seed 0] [--sampler tpe]
                                 [--objective rms --objective u_tv] [--samples 0] [--fresh]
                                 [--u-limit 10] [--fail-rate pid=1] [--name pareto]
                                 [--controllers abca bsmca pid]

``--controllers``: the fronts, each a controller or ``NAME+observer`` (with the velocity
observer, its bandwidth tuned with the gains; files NAME-observer*), default the paper's three.

Tunes ABCA, BSMCA and PID on ``rig-table2`` and ``rig-step`` (mean over the two; ``--samples
0``, the default, the nominal rig; N: every trial on N Monte Carlo samples of each scenario's
``[uncertainty]``, ``--aggregate`` over them) for two objectives, the tracking error and the
valve effort, under the default effort limits (|u_demand| <= 10 V, at most 1 % of the steps at
the limit: constraints, so infeasible trials never enter a front). Each controller gets the
same budget, sampler and seed. Writes results/pareto/{abca,bsmca,pid}-pareto.csv (the fronts),
results/pareto/{abca,bsmca,pid}.toml (the knee of each front), results/pareto/fronts.png and
the generated report results/pareto.md (the dominance statement and the hypervolumes of
``tunebench front``). The studies live in the journal results/pareto-studies.log (not
committed; ``--fresh`` deletes it first, else a rerun tops the studies up to ``--trials``).
``--u-limit`` and ``--fail-rate CONTROLLER=F`` (repeatable) are ``tune``'s; ``--name NAME``
puts all of it under that name instead of ``pareto`` (results/NAME/, results/NAME.md,
results/NAME-studies.log). The committed robust fronts are ``--samples 16 --aggregate cvar90
--u-limit 9 --fail-rate pid=1 --name pareto-robust``: the robust single-objective tunings'
objective (scripts/tune_rig.py), under which no PID trial keeps tracking on every plant.
"""

from __future__ import annotations

import argparse
import datetime
import os
from pathlib import Path

from tune_rig import gains_stem, tuning_name  # scripts/ is on the path

import tunebench as tb
from tunebench.tuning.fronts import front_report
from tunebench.tuning.loop import tune_controller
from tunebench.tuning.objective import DEFAULT_U_LIMIT

RIG_SCENARIOS = ("rig-table2", "rig-step")


def arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=640)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sampler", default="tpe")
    parser.add_argument("--objective", action="append", help="default: rms and u_tv")
    parser.add_argument("--samples", type=int, default=0, help="Monte Carlo samples (0: nominal)")
    parser.add_argument("--aggregate", default="mean")
    parser.add_argument("--results", default="results")
    parser.add_argument("--fresh", action="store_true", help="delete the studies' journal first")
    parser.add_argument("--u-limit", type=float, default=DEFAULT_U_LIMIT)
    parser.add_argument("--fail-rate", action="append", default=[], metavar="CONTROLLER=F")
    parser.add_argument("--name", default="pareto", help="the results' folder, report, journal")
    parser.add_argument("--controllers", nargs="+", default=list(tb.PAPER_CONTROLLERS))
    args = parser.parse_args()
    args.objective = args.objective or ["rms", "u_tv"]
    args.fail_rates = {c: float(r) for c, r in (item.split("=") for item in args.fail_rate)}
    return args


def main() -> None:
    args = arguments()
    results = Path(args.results)
    folder = results / args.name
    journal = results / f"{args.name}-studies.log"
    if args.fresh:
        journal.unlink(missing_ok=True)
    runs = {}
    for entry in args.controllers:
        name, observer = tuning_name(entry)
        stem = gains_stem(entry)
        runs[entry] = tune_controller(
            name,
            observer=observer,
            scenarios=list(RIG_SCENARIOS),
            objectives=args.objective,
            aggregate=args.aggregate,
            samples=args.samples,
            u_limit=args.u_limit,
            max_fail_rate=args.fail_rates.get(name, 0.0),
            trials=args.trials,
            batch=args.batch,
            sampler=args.sampler,
            seed=args.seed,
            storage=f"journal:{journal}",
            out=folder / f"{stem}.toml",
            pareto=folder / f"{stem}-pareto.csv",
            force=True,  # this script regenerates the committed results: its files are the record
        )
        r = runs[entry]
        print(f"{entry}: {len(r.front)}-point front, knee trial {r.best_number} in {r.wall:.0f} s")
    csvs = [folder / f"{gains_stem(entry)}-pareto.csv" for entry in args.controllers]
    report = front_report(csvs, paper=True, png=folder / "fronts.png")
    lines = _report(args, runs, report)
    report_file = results / f"{args.name}.md"
    report_file.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {report_file} and {folder / 'fronts.png'}")


def _report(args, runs, report) -> list[str]:
    first = next(iter(runs.values()))
    obj = first.objective
    metrics = obj.metrics
    load = os.getloadavg()[1] if hasattr(os, "getloadavg") else float("nan")
    command = (
        f"python scripts/pareto_rig.py --trials {args.trials} --batch {args.batch}"
        f" --seed {args.seed} --sampler {args.sampler}"
        + "".join(f" --objective {m}" for m in args.objective)
        + f" --samples {args.samples} --aggregate {args.aggregate}"
        + (" --fresh" if args.fresh else "")
        + (f" --u-limit {args.u_limit:g}" if args.u_limit != DEFAULT_U_LIMIT else "")
        + "".join(f" --fail-rate {item}" for item in args.fail_rate)
        + (f" --name {args.name}" if args.name != "pareto" else "")
        + (
            f" --controllers {' '.join(args.controllers)}"
            if list(args.controllers) != list(tb.PAPER_CONTROLLERS)
            else ""
        )
    )
    where = args.name  # the results' folder
    fronts = " ".join(f"results/{where}/{gains_stem(c)}-pareto.csv" for c in args.controllers)
    out = [
        "# Error-effort Pareto fronts on the realistic rig"
        + (f", over {args.samples} plants per scenario" if args.samples else ""),
        "",
        f"Generated by `{command}` on {datetime.date.today().isoformat()}"
        f" ({os.cpu_count()} cores), tunebench {tb.__version__}.",
        "",
        f'- Scenarios: {", ".join(RIG_SCENARIOS)} (docs/rig-and-robustness.md, "A realistic rig"); '
        + (
            f"{args.samples} Monte Carlo samples of each scenario's [uncertainty] per trial."
            if args.samples
            else "the nominal rig (no Monte Carlo samples)."
        ),
        f"- Objectives: {', '.join(metrics)}, each the {obj.aggregate} over the scenarios;"
        f" effort limits as constraints: |u_demand| <= {obj.u_limit:g} V,"
        f" sat_fraction <= {obj.max_sat_fraction:g} (infeasible trials are not on a front)"
        + (
            "; no loop may diverge or lose tracking (rms over 5 % of the reference amplitude)"
            + "".join(f", except in {r:g} of {c}'s" for c, r in args.fail_rates.items())
            if args.samples
            else ""
        )
        + ".",
        f"- Budget: {args.trials} trials per controller (trial 0: the default gains, with the"
        " observer at 50 Hz), batches"
        f" of {args.batch}, sampler {args.sampler}, seed {args.seed}.",
        f"- Wall time: {sum(r.wall for r in runs.values()):.0f} s for this run's"
        f" {len(runs)} fronts (a front already complete in the journal only reloads)"
        f" (load average {load:.1f} over the last 5 minutes of the run).",
        "",
        "## The fronts",
        "",
        "| controller | front points | feasible trials | failed | over the limits | knee trial | "
        + " | ".join(f"knee {m}" for m in metrics)
        + " | "
        + " | ".join(f"lowest {m}" for m in metrics)
        + " |",
        "| --- |" + " ---: |" * (5 + 2 * len(metrics)),
    ]
    for name, r in runs.items():
        pts = r.front[list(metrics)].to_numpy()
        feasible = r.trials - r.failed - r.infeasible
        out.append(
            f"| {name} | {len(r.front)} | {feasible} | {r.failed} | {r.infeasible}"
            f" | {r.best_number} | "
            + " | ".join(f"{v:.4g}" for v in r.best_values)
            + " | "
            + " | ".join(f"{pts[:, j].min():.4g}" for j in range(len(metrics)))
            + " |"
        )
    out += ["", "Marked points (simulated on the same scenarios):", ""]
    for m in report.marks:
        out.append(
            f"- {m.label}: "
            + ", ".join(f"{k} {v:.4g}" for k, v in zip(metrics, m.values, strict=True))
        )
    out += [
        "",
        "## Which front dominates where",
        "",
        f"Each front read as the lowest {metrics[0]} it reaches at or below a given {metrics[1]},"
        f" on a common log-spaced grid of {metrics[1]} (`tunebench front`,"
        " `tunebench/tuning/pareto.py`):",
        "",
    ]
    out += [f"- {line}" for line in report.dominance.lines]
    out += [
        "",
        f"![fronts]({where}/fronts.png)",
        "",
        "Reproduce the statement and the figure from the committed fronts:",
        "",
        "```bash",
        f"tunebench front {fronts} --paper --png results/{where}/fronts.png",
        "```",
    ]
    return out


if __name__ == "__main__":
    main()
