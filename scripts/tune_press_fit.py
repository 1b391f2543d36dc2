"""Robust-tune ABCA, BSMCA, PID and the industrial loop (pff) on the press cycle with one
budget; compare them on held-out plants; write results/press-fit.md.

    python scripts/tune_press_fit.py [--trials 256] [--batch 64] [--seed 0] [--sampler tpe]
                                     [--aggregate cvar90] [--u-limit 9] [--fail-rate C=R]
                                     [--samples 64] [--sample-seed 2] [--fresh]

``press-fit`` (a 63/36 mm single-rod cylinder, a D661 valve from its data sheet, a pump with a
relief valve, a press-fit contact, a jerk-limited approach - press - dwell - retract cycle, rig
sensors and valve; tunebench/scenarios/press-fit.toml says where each number comes from) over
the 16 Monte Carlo draws of its ``[uncertainty]`` (seed 1). Every controller gets the same
budget and the same limits as the rig's robust tuning (scripts/tune_rig.py): the cvar90 of rms
over the 16 loops, |u_demand| <= 9 V and at most 1 % of the steps at the limit on every loop,
no loop may diverge or lose tracking (rms > 5 % of the cycle's half-range, 2.2 mm) unless
``--fail-rate`` allows it.

Then the paper's gains (pff: its model-derived defaults) and the tuned ones of each controller
on ``--samples`` held-out draws (seed ``--sample-seed``, which no tuning saw): the rms, max |e|
and the effort (u_rms, the largest demand, the share over the limits), and one-sided Wilcoxon
signed-rank tests of the tuned controllers against each other on the same plants (paired by
draw). Writes
results/gains/press-fit/{abca,bsmca,pid,pff}.toml, results/press-fit.md and
results/press-fit/*.png.
"""

from __future__ import annotations

import itertools
import time

import numpy as np
from scipy.stats import wilcoxon
from tune_paper import arguments  # scripts/ is on the path
from tune_rig import _report, tune_controllers

import tunebench as tb
from tunebench.controllers.gains import GainSet, read_gains_file
from tunebench.reports import plots
from tunebench.reports.bench import run_monte_carlo
from tunebench.sim.metrics import DEFAULT_MAX_SAT_FRACTION, DEFAULT_U_LIMIT, over_limits

SCENARIO = "press-fit"
# the paper's three and the field's industrial loop (P/PI + feed-forward, controllers/pff.py)
CONTROLLERS = (*tb.PAPER_CONTROLLERS, "pff")


def main() -> None:
    args, results, storage = arguments(
        __doc__, trials=256, aggregate="cvar90", u_limit=9.0, fail_rate=[], extra=_extra
    )
    scenario = tb.load_scenario(SCENARIO)
    runs = tune_controllers(args, results, storage, (SCENARIO,), SCENARIO, CONTROLLERS)
    lines = _report(
        args, runs, title="Robust tuning on a press cycle (press-fit)",
        script="scripts/tune_press_fit.py",
        where='tunebench/scenarios/press-fit.toml; docs/scenarios.md, "press-fit"',
        gains_dir=SCENARIO, follow="",
    )  # fmt: skip
    lines += _held_out(args, results, scenario)
    (results / "press-fit.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {results / 'press-fit.md'}")


def _extra(parser) -> None:
    parser.add_argument("--samples", type=int, default=64, help="held-out draws")
    parser.add_argument("--sample-seed", type=int, default=2, help="their seed")


def _held_out(args, results, scenario: tb.Scenario) -> list[str]:
    """The paper's and the tuned gains on held-out draws: the table, the tests, the figures."""
    sets = []
    for c in CONTROLLERS:
        sets.append(GainSet(c, {}, "paper" if c in tb.PAPER_CONTROLLERS else "default"))
        gs = read_gains_file(results / "gains" / SCENARIO / f"{c}.toml")
        sets.append(GainSet(c, gs.gains, "tuned", gs.provenance, gs.path))
    t0 = time.perf_counter()
    mc = run_monte_carlo([scenario], sets, args.samples, args.sample_seed, trace=True)
    wall = time.perf_counter() - t0
    figures = results / SCENARIO
    figures.mkdir(parents=True, exist_ok=True)
    plots.save(plots.box_figure(SCENARIO, mc.rms_boxes(SCENARIO), "rms"), figures / "box-rms.png")
    for label, frame in mc.worst_rows(SCENARIO):
        if "(tuned)" in label:
            name = label.split(" ")[0]
            plots.save(plots.trace_figure(frame, label), figures / f"worst-{name}.png")
    loops = mc.samples
    lost_limit = mc.lost_fraction * scenario.reference.amplitude
    out = [
        "",
        f"## On {args.samples} held-out plants (draws of seed {args.sample_seed})",
        "",
        f"{len(loops)} closed loops in {wall:.0f} s (the worst draw of each row again, traced)."
        " Gains: paper = the paper's (Sec. 5), default = pff's model-derived defaults, tuned ="
        " above. Columns: rms and max |e| (m),"
        " median / p95 / worst over the draws; lost: rms > "
        f"{1e3 * lost_limit:.2g} mm ({100 * mc.lost_fraction:g} % of the cycle's"
        f" {1e3 * scenario.reference.amplitude:.3g} mm half-range) or diverged; effort: median"
        " u_rms (V), the largest demand over the draws (V), the share of draws over the limits"
        f" (|u| asked > {DEFAULT_U_LIMIT:g} V or at the limit in more than"
        f" {100 * DEFAULT_MAX_SAT_FRACTION:g} % of the steps).",
        "",
        "| controller | gains | rms median | rms p95 | rms worst | max abs median | max abs worst"
        " | lost | u_rms median | demand max | over limits |",
        "| --- | --- |" + " ---: |" * 9,
    ]
    rms = {}
    for gs in sets:
        on = loops[(loops["controller"] == gs.controller) & (loops["gains"] == gs.label)]
        r, m = on["rms"].to_numpy(), on["max_abs"].to_numpy()
        rms[gs.controller, gs.label] = r
        lost = ((r > lost_limit) | on["diverged"].to_numpy()).mean()
        over = over_limits(on["u_demand_max_abs"], on["sat_fraction"])
        out.append(
            f"| {gs.controller} | {gs.label} | {np.median(r):.3g} | {np.percentile(r, 95):.3g}"
            f" | {r.max():.3g} | {np.median(m):.3g} | {m.max():.3g} | {100 * lost:.0f} %"
            f" | {on['u_rms'].median():.3g} | {on['u_demand_max_abs'].max():.3g}"
            f" | {100 * over.mean():.0f} % |"
        )
    out += ["", "![rms per held-out draw](press-fit/box-rms.png)", ""]
    out += _ranking(rms)
    for c in CONTROLLERS:
        if (figures / f"worst-{c}.png").is_file():
            out += ["", f"![the tuned {c}'s worst draw](press-fit/worst-{c}.png)"]
    return out


def _ranking(rms: dict) -> list[str]:
    """The tuned controllers against each other, paired by draw: one-sided Wilcoxon tests."""
    out = ["### Does the paper's ranking (ABCA < BSMCA < PID) hold on the press cycle?", ""]
    pairs = list(itertools.combinations(CONTROLLERS, 2))
    for a, b in pairs:
        x, y = rms[a, "tuned"], rms[b, "tuned"]
        ok = np.isfinite(x) & np.isfinite(y)
        ratio = np.median(x[ok] / y[ok])
        less = wilcoxon(x[ok], y[ok], alternative="less").pvalue
        greater = wilcoxon(x[ok], y[ok], alternative="greater").pvalue
        verdict = (
            f"{a} lower" if less < 0.01 else f"{b} lower" if greater < 0.01 else "no difference"
        )
        out.append(
            f"- tuned {a} vs tuned {b}: median rms ratio {ratio:.3g} over {ok.sum()} draws;"
            f" one-sided Wilcoxon p = {less:.2g} ({a} lower), {greater:.2g} ({b} lower):"
            f" {verdict} at the 1 % level."
        )
    return out


if __name__ == "__main__":
    main()
