"""The margins of the committed rig gains, and ABCA against BSMCA on each rig scenario (issue 24).

    PYTHONPATH=. python scripts/margins_rig.py [--samples 32] [--sample-seed 2]
        [--compare-samples 64] [--gains results/gains/rig/X.toml ...] [--out results/margins.md]

Margins: every committed robust rig gain set (results/gains/rig/*.toml: the five controllers
and the three with the velocity observer) on rig-table2 and rig-step, over ``--samples`` draws
of seed ``--sample-seed`` (held out: tuning saw seed 1), on the scenario's [uncertainty.plant]
axes and the delay, the position noise, the command limit and the supply pressure
(``tunebench margins``' default axes; all samples must hold: track and stay within 10 V with at
most 1 % of the steps at the limit). Writes results/margins/<scenario>/ (margins.csv, .json,
.png) and the report ``--out``, which says where a gain set's noise margin falls below the upper
end of its training spread plus 25 % (4 um x 1.25 = 5 um; the rig scenarios' noise_std
spread is uniform 1-4 um).

ABCA against BSMCA: the robust pair (filtered-difference velocity) and the observer pair on
``--compare-samples`` draws of the same seed, per scenario: the paired rms, one-sided Wilcoxon
signed-rank tests in both directions (tunebench.tuning.check's), the median ratio and how many
samples each wins.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

import tunebench as tb
from tunebench.controllers.gains import read_gains_file
from tunebench.margins.axes import scenario_axes
from tunebench.margins.command import gain_sets
from tunebench.margins.output import write_outputs
from tunebench.sim.metrics import wilcoxon_less

ROOT = Path(__file__).resolve().parent.parent
RIG_SCENARIOS = ("rig-table2", "rig-step")
SETS = ("abca", "bsmca", "pid", "pff", "adrc", "abca-observer", "bsmca-observer", "pid-observer",
        "abca-noise-6um")  # fmt: skip
NOISE_TOP = 4.0e-6  # m, the upper end of the rig scenarios' noise_std spread
NOISE_NEED = 1.25 * NOISE_TOP  # m: a noise margin below it is reported
PAIRS = (("abca", "bsmca"), ("abca-observer", "bsmca-observer"))


def _rms(scenario: str, path: Path, samples: int, seed: int) -> np.ndarray:
    gs = read_gains_file(path)
    res = tb.simulate(scenario, gs.controller, gs.gains, samples=samples, sample_seed=seed)
    rms = res.metrics["rms"].to_numpy(dtype=float)
    return np.where(res.metrics["diverged"].to_numpy(dtype=bool), np.inf, rms)


def compare(samples: int, seed: int) -> list[str]:
    """The module docstring's ABCA-against-BSMCA section."""
    lines = [
        "## ABCA against BSMCA on each rig scenario",
        "",
        f"{samples} held-out draws of seed {seed}, paired (common random numbers); one-sided"
        " Wilcoxon signed-rank tests of rms in each direction.",
        "",
        "| scenario | pair | median rms ABCA (m) | median rms BSMCA (m) | median ratio ABCA/BSMCA"
        " | ABCA lower on | p (ABCA < BSMCA) | p (BSMCA < ABCA) |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    verdicts = []
    for sc in RIG_SCENARIOS:
        for a_name, b_name in PAIRS:
            a = _rms(sc, ROOT / f"results/gains/rig/{a_name}.toml", samples, seed)
            b = _rms(sc, ROOT / f"results/gains/rig/{b_name}.toml", samples, seed)
            ab, ba = wilcoxon_less(a, b), wilcoxon_less(b, a)
            wins = int(np.sum(a < b))
            lines.append(
                f"| {sc} | {a_name} / {b_name} | {np.median(a):.3g} | {np.median(b):.3g} |"
                f" {ab['median_ratio']:.3g} | {wins}/{a.size} | {ab['p']:.2g} | {ba['p']:.2g} |"
            )
            if ab["p"] < 0.01:
                verdicts.append(f"{sc}, {a_name} vs {b_name}: ABCA lower (p = {ab['p']:.2g})")
            elif ba["p"] < 0.01:
                verdicts.append(f"{sc}, {a_name} vs {b_name}: BSMCA lower (p = {ba['p']:.2g})")
            else:
                verdicts.append(
                    f"{sc}, {a_name} vs {b_name}: no difference at 1 % (p = {ab['p']:.2g},"
                    f" {ba['p']:.2g})"
                )
    return [*lines, "", *(f"- {v}" for v in verdicts), ""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--sample-seed", type=int, default=2)
    ap.add_argument("--compare-samples", type=int, default=64)
    ap.add_argument("--gains", nargs="+", default=[f"results/gains/rig/{s}.toml" for s in SETS])
    ap.add_argument("--out", default="results/margins.md")
    ap.add_argument(
        "--reuse", action="store_true",
        help="read results/margins/<scenario>*/margins.csv and .json instead of searching",
    )  # fmt: skip
    ap.add_argument("--tag", default="", help="search into results/margins/<scenario>-TAG")
    args = ap.parse_args()
    sets = gain_sets([ROOT / g for g in args.gains])
    start = time.perf_counter()
    lines = [
        "# Margins of the committed rig gains (scripts/margins_rig.py)",
        "",
        f"tunebench {tb.__version__}, {datetime.date.today()}; {args.samples} held-out draws of"
        f" seed {args.sample_seed} per scenario (tuning saw seed 1); a level holds when every"
        " draw keeps tracking and stays within 10 V with at most 1 % of the steps at the"
        " limit. Limits are factors on each draw's value (plant keys, u_max, supply_pressure)"
        " or values (delay: control periods; noise_std: m). `tunebench margins` writes the"
        " same; the figures: results/margins/<scenario>/margins.png.",
        "",
    ]
    flagged: list[str] = []
    for name in RIG_SCENARIOS:
        if not args.reuse:
            sc = tb.load_scenario(name)
            search = tb.search_margins(
                sets, sc, scenario_axes(sc), samples=args.samples, sample_seed=args.sample_seed
            )
            write_outputs(
                search, ROOT / "results" / "margins" / "-".join(filter(None, (name, args.tag)))
            )
        # every search of this scenario: results/margins/<scenario> and <scenario>-<tag>
        top = ROOT / "results" / "margins"
        folders = [f for f in sorted(top.glob(f"{name}*")) if (f / "margins.csv").exists()]
        folders = [f for f in folders if f.name == name or f.name.startswith(f"{name}-")]
        rows = pd.concat([pd.read_csv(f / "margins.csv") for f in folders], ignore_index=True)
        costs = [
            json.loads((f / "margins.json").read_text(encoding="utf-8"))["cost"] for f in folders
        ]
        cost = {k: sum(c[k] for c in costs) for k in ("batches", "loops")}
        wall = sum(c["seconds"] for c in costs)
        lines += [
            f"## {name}",
            "",
            f"{cost['batches']} batches, {cost['loops']} closed loops, {wall:.0f} s"
            f" ({len(folders)} searches: "
            + ", ".join(f"results/margins/{f.name}" for f in folders)
            + ").",
            "",
        ]
        axes = list(dict.fromkeys(rows["axis"]))
        lines += ["| gains | " + " | ".join(axes) + " |", "|---" * (len(axes) + 1) + "|"]
        for label in dict.fromkeys(rows["gains"]):
            mine = rows[rows["gains"] == label]
            cells = []
            for axis in axes:
                part = mine[mine["axis"] == axis]
                if (part["status"] == "fails at nominal").any():
                    cells.append("fails at nominal")
                    continue
                lo = part[part["side"] == "low"]["limit"]
                hi = part[part["side"] == "high"]["limit"]
                beyond = part[part["status"] == "holds over the range"]["side"].tolist()
                text = " .. ".join(
                    f"{v:.3g}" + ("+" if side in beyond else "")
                    for side, s in (("low", lo), ("high", hi))
                    for v in s
                )
                cells.append(text)
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
            noise = mine[(mine["axis"] == "noise_std") & (mine["side"] == "high")]
            if not noise.empty:
                status = noise["status"].iloc[0]
                limit = float(noise["limit"].iloc[0])
                if status == "fails at nominal" or limit < NOISE_NEED:
                    held = "0 (fails at nominal)" if status == "fails at nominal" else "{:.2g} um"
                    flagged.append(
                        f"{name}: {label}: noise margin {held.format(limit * 1e6)}, below the"
                        f" {NOISE_NEED * 1e6:g} um its training spread asks"
                    )
        lines += ["", "`+`: held over the whole searched range (the limit is beyond it).", ""]
    lines += [
        "## Noise margins below the training spread's upper end plus 25 %",
        "",
        *(f"- {f}" for f in flagged or ["none"]),
        "",
    ]
    lines += compare(args.compare_samples, args.sample_seed)
    lines.append(
        f"Wall time {time.perf_counter() - start:.0f} s, load average"
        f" {os.getloadavg()[0]:.1f} at the end."
    )
    text = "\n".join(lines) + "\n"
    (ROOT / args.out).write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
