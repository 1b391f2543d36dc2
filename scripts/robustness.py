"""How the committed gains do on FRESH plants: the rig scenarios' held-out Monte Carlo draws.

    python scripts/robustness.py [--samples 64] [--sample-seed 2] [--gate-samples 32]

Every controller with its gain sets: for the paper's three, the paper's, the ideal-tuned
(results/gains/*.toml, tuned on the paper's scenarios), the nominal-rig-tuned
(results/gains/rig-nominal/, tuned on the rig without a spread), the robust-tuned
(results/gains/rig/, tuned over the spread's draws of seed 1, scripts/tune_rig.py) and the
robust-tuned with the velocity observer (results/gains/rig/C-observer.toml); for pff and adrc,
which have no paper gains, the model's defaults and the robust-tuned. Each on ``--samples``
draws of seed ``--sample-seed`` of rig-table2 and rig-step: draws no tuning saw. Writes
results/robustness.md (median, p95 and worst rms and max_abs, the rates, u_tv, sat_fraction, the
share of samples over the effort limits) and, as `tunebench bench --samples` writes a bench,
results/robustness/ (table.csv, samples.csv, table.md, summary.json, box-*.png and worst-*.png:
what `tunebench report --html` shows), and runs the held-out
CI gate (`tunebench check ... --samples N --sample-seed S --aggregate cvar90`) and, reported,
the best robust gain set against every other controller's best.
"""

from __future__ import annotations

import argparse
import datetime
import os
import time
from pathlib import Path

from tune_paper import gate_lines  # scripts/ is on the path

import tunebench as tb
from tunebench.controllers.gains import GainSet, read_gains_file
from tunebench.reports import plots
from tunebench.reports.bench import run_monte_carlo, write_outputs
from tunebench.tuning.check import check_gains
from tunebench.tuning.objective import DEFAULT_MAX_SAT_FRACTION, DEFAULT_U_LIMIT

RIG_SCENARIOS = ("rig-table2", "rig-step")
CONTROLLERS = (*tb.PAPER_CONTROLLERS, "pff", "adrc")
SETS = (  # label, gains file (None: the default gains); the paper's controllers
    ("paper", None),
    ("ideal-tuned", "results/gains/{c}.toml"),
    ("rig-nominal", "results/gains/rig-nominal/{c}.toml"),
    ("robust", "results/gains/rig/{c}.toml"),
    ("robust+observer", "results/gains/rig/{c}-observer.toml"),
)
MODEL_SETS = (  # the controllers without paper gains: their defaults follow the model
    ("model", None),
    ("robust", "results/gains/rig/{c}.toml"),
)
AGGREGATE = "cvar90"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--sample-seed", type=int, default=2)
    parser.add_argument("--gate-samples", type=int, default=32)
    parser.add_argument("--results", default="results")
    args = parser.parse_args()
    results = Path(args.results)
    scenarios = [tb.load_scenario(s) for s in RIG_SCENARIOS]
    gain_sets = []
    for c in CONTROLLERS:
        for label, file in SETS if c in tb.PAPER_CONTROLLERS else MODEL_SETS:
            if file is None:
                gain_sets.append(GainSet(c, {}, label))
            else:
                gs = read_gains_file(_file(file, c, results))
                gain_sets.append(GainSet(c, gs.gains, label, gs.provenance, gs.path))

    t0 = time.perf_counter()
    mc = run_monte_carlo(scenarios, gain_sets, args.samples, args.sample_seed)
    wall = time.perf_counter() - t0
    figures = results / "robustness"
    write_outputs(mc, figures)  # the bench's files: the tables, box-*.png, worst-*.png

    robust = {c: str(results / "gains" / "rig" / f"{c}.toml") for c in CONTROLLERS}
    nominal = str(results / "gains" / "rig-nominal" / "abca.toml")
    gate = dict(
        scenarios=list(RIG_SCENARIOS), samples=args.gate_samples,
        sample_seed=args.sample_seed, aggregate=AGGREGATE,
    )  # fmt: skip
    reports = [
        ("the robust ABCA against the paper's three controllers", robust["abca"], [], gate),
        (
            "the robust ABCA against the robust BSMCA and PID",
            robust["abca"],
            [robust["bsmca"], robust["pid"]],
            gate,
        ),
        ("for comparison: the nominal-rig-tuned ABCA against the paper's", nominal, [], gate),
    ]
    difference = [robust[c] for c in (*tb.PAPER_CONTROLLERS, "pff")]
    observed = {c: str(results / "gains" / "rig" / f"{c}-observer.toml") for c in ("abca", "bsmca")}
    reports += [
        (
            "the robust BSMCA with the observer against every robust gain set without it"
            " (CI gates it)",
            observed["bsmca"],
            difference,
            gate,
        ),
        (
            "reported, not gated: the robust ABCA with the observer against the same",
            observed["abca"],
            difference,
            gate,
        ),
    ]
    best, others = _best_robust(mc, gain_sets)
    reports.append(
        (
            f"reported, not gated: the best robust gain set on rig-table2 ({best.controller}"
            f" {best.label}) against every other controller's best there",
            best.path,
            [g.path for g in others],
            gate,
        )
    )
    lines = _report(args, mc, wall, scenarios)
    lines += ["## The held-out gate (CI runs the first two and the fourth)", ""]
    for title, file, against, options in reports:
        report = check_gains([file], against=against or None, **options)
        cmd = f"tunebench check {file} " + " ".join(f"--scenario {s}" for s in RIG_SCENARIOS)
        cmd += "".join(f" --against {a}" for a in against)
        cmd += f" --samples {args.gate_samples} --sample-seed {args.sample_seed}"
        cmd += f" --aggregate {AGGREGATE}"
        lines += gate_lines(f"{title}: `{cmd}`", report)
    (results / "robustness.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {results / 'robustness.md'} and {figures}/")


def _file(pattern: str, controller: str, results: Path) -> Path:
    return Path(pattern.format(c=controller).replace("results", str(results), 1))


def _best_robust(mc, gain_sets) -> tuple[GainSet, list[GainSet]]:
    """The tuned gain set (robust, robust+observer) with the lowest median rms on rig-table2,
    and each other controller's tuned set with the lowest there."""
    table = mc.table[mc.table["scenario"] == RIG_SCENARIOS[0]].set_index(["controller", "gains"])
    tuned = [g for g in gain_sets if g.label.startswith("robust")]
    per = {}
    for g in tuned:
        if (
            g.controller not in per
            or table.loc[(g.controller, g.label), "rms"]
            < table.loc[(per[g.controller].controller, per[g.controller].label), "rms"]
        ):
            per[g.controller] = g
    best = min(per.values(), key=lambda g: table.loc[(g.controller, g.label), "rms"])
    return best, [g for c, g in per.items() if c != best.controller]


def _report(args, mc, wall, scenarios) -> list[str]:
    summary = mc.table
    per_loop = mc.samples
    over_rate = summary.set_index(["scenario", "controller", "gains"])["over_limit_rate"]
    out = [
        "# Robustness: the committed gains on held-out plants",
        "",
        f"Generated by `python scripts/robustness.py --samples {args.samples}"
        f" --sample-seed {args.sample_seed} --gate-samples {args.gate_samples}` on"
        f" {datetime.date.today().isoformat()} ({os.cpu_count()} cores), tunebench"
        f" {tb.__version__}: {len(per_loop)} closed loops in {wall:.0f} s.",
        "",
        f"Each rig scenario over {args.samples} draws of its `[uncertainty]` with seed"
        f" {args.sample_seed} (docs/rig-and-robustness.md,"
        ' "Plant uncertainty"); the robust gains were tuned on the draws of seed 1, so none of'
        " these plants was seen by any tuning. Gain sets: paper;"
        " ideal-tuned (`results/gains/C.toml`, the paper's ideal scenarios); rig-nominal"
        " (`results/gains/rig-nominal/C.toml`, the rig without a spread); robust"
        " (`results/gains/rig/C.toml`, `scripts/tune_rig.py`: cvar90 of rms over 16 draws x 2"
        " scenarios, every draw within the limits); robust+observer (`C-observer.toml`, the"
        " same with the velocity observer, its bandwidth tuned with the gains); model (pff,"
        " adrc: no paper gains, the defaults their modules derive from the model).",
        "",
        "Columns: rms and max_abs of e (m): median / p95 / worst over the samples; lost: share"
        " of samples with rms > 5 % of the 0.2 m amplitude or diverged; over limits: share of"
        f" samples asking for |u| > {DEFAULT_U_LIMIT:g} V or at the limit in more than"
        f" {100 * DEFAULT_MAX_SAT_FRACTION:g} % of the steps; sat: median / p95 share of steps"
        " at the limit; u_tv: median total variation of the applied input (V/s).",
        "",
    ]
    for sc in scenarios:
        out += [
            f"## {sc.name}",
            "",
            f"![rms per sample](robustness/box-{plots.file_stem(sc.name)}.png)",
            "",
            "| controller | gains | rms median | rms p95 | rms worst | max_abs median"
            " | max_abs p95 | max_abs worst | lost | diverged | over limits | sat median / p95"
            " | u_tv |",
            "| --- | --- |" + " ---: |" * 11,
        ]
        rows = summary[summary["scenario"] == sc.name]
        for _, r in rows.iterrows():
            share = over_rate[(sc.name, r["controller"], r["gains"])]
            out.append(
                f"| {r['controller']} | {r['gains']} | {r['rms']:.3g} | {r['rms_p95']:.3g} |"
                f" {r['rms_worst']:.3g} | {r['max_abs']:.3g} | {r['max_abs_p95']:.3g} |"
                f" {r['max_abs_worst']:.3g} | {r['lost_rate']:.3g} | {r['diverged_rate']:.3g} |"
                f" {share:.3g} | {r['sat_fraction']:.2g} / {r['sat_fraction_p95']:.2g} |"
                f" {r['u_tv']:.4g} |"
            )
        out.append("")
    return out


if __name__ == "__main__":
    main()
