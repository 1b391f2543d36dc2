"""Calibrate and time ``tunebench identify`` on tunebench's own records (issue 23).

    PYTHONPATH=. python scripts/identify_calibration.py [--seeds 50] [--out FILE.md]

Default --out: results/identification.md.

Coverage: the paper's plant without its disturbance is the base; the "machine" has mass 100 kg,
viscous damping 120 N s/m, bulk modulus 1.2e8 Pa, valve gain 4.4e-5 m/V (the base: 80, 80,
1.5e8, 4e-5). A 2 s multisine (0.5 .. 20 Hz, |u| <= 1 V) is replayed on the machine; each seed
draws Gaussian noise (numpy, default_rng(seed)) of 2e-6 m on x and 2e4 Pa on p1 and p2, and the
four parameters are identified from x, p1 and p2; the share of seeds whose 95 % interval holds
the truth, per parameter and over all.

Speed: six parameters (those four, coulomb_friction 14 N, supply_pressure 6.3e6 Pa) from a 10 s
record at 0.2 ms (one seed), wall time of ``identify`` in a process whose kernels are compiled
(a first, short identification runs before the clock starts).

Segments: the PID (paper gains) holding paper-table2's sine for 10 s on the machine; its
recorded valve command and the position (noise 2e-6 m, seed s) replayed open loop in five 2 s
segments (``segment=2.0``: each from the data, its velocity and pressures estimated); the four
parameters from x alone; coverage over the seeds, and the same records replayed whole from
rest for comparison. A record in motion: the 2 s multisine cut at 0.7 s (x, p1, p2), from rest
and as one segment. Bootstrap: seed 0's 2 s record (x only), 200 block-bootstrap refits
against the covariance's intervals.

Prediction: from seed 0's record, the identified scenario (paper-table2's file, its
disturbance back in, the 95 % intervals as [uncertainty.plant]) runs results/gains/pid.toml
on its 32 draws and on the machine's plant, 25 s: is the machine's RMS error within the draws'
range (tunebench/identification/check.py)?
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

import tunebench as tb
from tunebench.controllers.gains import read_gains_file
from tunebench.identification import Record, identify
from tunebench.identification.check import check_gains_on_identified
from tunebench.identification.estimate import replay_scenario
from tunebench.identification.experiment import input_signal
from tunebench.identification.output import identified_toml

TRUE = {"mass": 100.0, "viscous_damping": 120.0, "bulk_modulus": 1.2e8, "valve_gain": 4.4e-5}
SIX = {**TRUE, "coulomb_friction": 14.0, "supply_pressure": 6.3e6}
SIGMA_X, SIGMA_P = 2e-6, 2e4


def clean_record(base, truth, duration):
    t, u = input_signal("multisine", duration, base.dt, 1.0)
    sc = replay_scenario(base, Record(t, u, np.zeros_like(t)))
    res = tb.simulate_batch([tb.Member(sc, "replay", plant=truth)], trace=True, trace_every=1)
    tr = res.trace[0, : res.trace_rows[0]]
    return (t, u, *(tr[:, tb.TRACE_COLUMNS.index(c)] for c in ("x_p", "p1", "p2")))


def noisy(clean, seed):
    t, u, x, p1, p2 = clean
    rng = np.random.default_rng(seed)
    x = x + SIGMA_X * rng.standard_normal(t.size)
    p1 = p1 + SIGMA_P * rng.standard_normal(t.size)
    p2 = p2 + SIGMA_P * rng.standard_normal(t.size)
    return Record(t, u, x, p1, p2, file=f"seed {seed}")


def closed_loop_record(base, seed):
    """10 s of the paper's PID on the machine: its valve command and the noisy position."""
    loop = dataclasses.replace(base, duration=10.0)
    res = tb.simulate_batch([tb.Member(loop, "pid", plant=TRUE)], trace=True, trace_every=1)
    tr = res.trace[0, : res.trace_rows[0]]
    t, u, x = (tr[:, tb.TRACE_COLUMNS.index(c)] for c in ("t", "u_demand", "x_p"))
    x = x + SIGMA_X * np.random.default_rng(seed).standard_normal(t.size)
    return Record(t, u, x, file=f"closed loop, seed {seed}")


def _covered(ident, truth) -> dict[str, bool]:
    return {p: ident.interval[p][0] < v < ident.interval[p][1] for p, v in truth.items()}


def segments(base, seeds: int) -> list[str]:
    """The module docstring's segment, motion and bootstrap sections."""
    hits = dict.fromkeys(TRUE, 0)
    whole_hits = dict.fromkeys(TRUE, 0)
    walls, errors = [], {p: [] for p in TRUE}
    for seed in range(seeds):
        rec = closed_loop_record(base, seed)
        ident = identify([rec], base, list(TRUE), segment=2.0)
        walls.append(ident.wall_s)
        for p, ok in _covered(ident, TRUE).items():
            hits[p] += ok
            errors[p].append(ident.estimate[p] / TRUE[p] - 1.0)
        for p, ok in _covered(identify([rec], base, list(TRUE)), TRUE).items():
            whole_hits[p] += ok
        print("segments", seed, {p: round(errors[p][-1], 7) for p in TRUE}, flush=True)
    lines = [
        "",
        "## A 10 s closed-loop record in five 2 s segments",
        "",
        "The paper's PID holding paper-table2's sine on the machine; its valve command and the"
        f" position (noise {SIGMA_X:g} m) replayed open loop, x only, {seeds} seeds.",
        "",
        "| parameter | coverage, segments | RMS error, segments | coverage, whole from rest |",
        "|---|---|---|---|",
    ]
    for p in TRUE:
        e = np.array(errors[p])
        lines.append(
            f"| {p} | {hits[p]}/{seeds} | {np.sqrt(np.mean(e**2)):.2e} | {whole_hits[p]}/{seeds} |"
        )
    total, whole = sum(hits.values()), sum(whole_hits.values())
    lines += [
        f"| all | {total}/{4 * seeds} ({100 * total / (4 * seeds):.1f} %) | |"
        f" {whole}/{4 * seeds} ({100 * whole / (4 * seeds):.1f} %) |",
        "",
        f"Wall time, segments: median {np.median(walls):.1f} s, max {np.max(walls):.1f} s.",
    ]
    clean = clean_record(base, TRUE, 2.0)
    k = int(np.searchsorted(clean[0], 0.7))
    moving = noisy(tuple(a[k:] for a in clean), 2)
    rest = identify([moving], base, list(TRUE))
    seg = identify([moving], base, list(TRUE), segment=10.0)
    lines += ["", "## A record in motion (the multisine from 0.7 s; x, p1, p2; seed 2)", ""]
    for name, ident in (("from rest", rest), ("one segment, start estimated", seg)):
        worst = max(abs(ident.estimate[p] / v - 1.0) for p, v in TRUE.items())
        inside = sum(_covered(ident, TRUE).values())
        lines.append(f"- {name}: largest error {worst:.2e}, truth inside {inside}/4 intervals")
    rec = Record(clean[0], clean[1], noisy(clean, 0).x, file="seed 0")
    gn = identify([rec], base, list(TRUE))
    boot = identify([rec], base, list(TRUE), bootstrap=200, seed=1)
    lines += [
        "",
        "## Bootstrap (seed 0's 2 s record, x only, 200 block-bootstrap refits)",
        "",
        "| parameter | half-width, (2) | half-width, bootstrap | truth inside: (2), bootstrap |",
        "|---|---|---|---|",
    ]
    inside_gn, inside_boot = _covered(gn, TRUE), _covered(boot, TRUE)
    for p in TRUE:
        lines.append(
            f"| {p} | {gn.half_width(p):.3g} % | {boot.half_width(p):.3g} % |"
            f" {inside_gn[p]}, {inside_boot[p]} |"
        )
    lines.append(f"\nBootstrap wall time {boot.wall_s:.0f} s ({boot.evaluations} batches).")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--out", default="results/identification.md")
    ap.add_argument("--segment-seeds", type=int, default=50)
    args = ap.parse_args()
    base = dataclasses.replace(tb.load_scenario("paper-table2"), disturbances=())
    clean = clean_record(base, TRUE, 2.0)
    hits = dict.fromkeys(TRUE, 0)
    errors = {p: [] for p in TRUE}
    widths = {p: [] for p in TRUE}
    walls = []
    for seed in range(args.seeds):
        ident = identify([noisy(clean, seed)], base, list(TRUE))
        walls.append(ident.wall_s)
        for p, truth in TRUE.items():
            lo, hi = ident.interval[p]
            hits[p] += lo < truth < hi
            errors[p].append(ident.estimate[p] / truth - 1.0)
            widths[p].append(hi / ident.estimate[p] - 1.0)
        print(seed, {p: round(ident.estimate[p] / TRUE[p] - 1, 7) for p in TRUE}, flush=True)
    total = sum(hits.values())
    lines = [
        "# Identification: interval coverage and speed (scripts/identify_calibration.py)",
        "",
        f"tunebench {tb.__version__}, python {platform.python_version()}, {platform.machine()};"
        f" {args.seeds} noise seeds (numpy default_rng(seed), seeds 0..{args.seeds - 1}).",
        "Base: paper-table2 without its disturbance; machine: "
        + ", ".join(f"{k} = {v:g}" for k, v in TRUE.items())
        + f"; 2 s multisine 0.5..20 Hz, |u| <= 1 V; noise {SIGMA_X:g} m (x), {SIGMA_P:g} Pa"
        " (p1, p2); x, p1, p2 fitted.",
        "",
        "| parameter | coverage of the 95 % interval | mean error | RMS error | mean half-width |",
        "|---|---|---|---|---|",
    ]
    for p in TRUE:
        e = np.array(errors[p])
        lines.append(
            f"| {p} | {hits[p]}/{args.seeds} ({100 * hits[p] / args.seeds:.0f} %) |"
            f" {e.mean():+.2e} | {np.sqrt(np.mean(e**2)):.2e} | {np.mean(widths[p]):.2e} |"
        )
    lines += [
        f"| all | {total}/{4 * args.seeds} ({100 * total / (4 * args.seeds):.1f} %) | | | |",
        "",
        f"Wall time of one identification (4 parameters, 2 s): median {np.median(walls):.2f} s,"
        f" max {np.max(walls):.2f} s.",
    ]
    ident = identify([noisy(clean, 0)], base, list(TRUE))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "identified.toml"
        path.write_text(identified_toml(ident, base, ["seed 0"]), encoding="utf-8")
        identified = tb.load_scenario(path)
    gains = read_gains_file(Path(__file__).resolve().parent.parent / "results/gains/pid.toml")
    check = check_gains_on_identified(identified, "pid", gains.gains, TRUE, samples=32)
    lines += [
        "",
        "## A tuned gain set on the identified scenario and on the machine (seed 0)",
        "",
        "results/gains/pid.toml on paper-table2 (25 s, its disturbance) identified:"
        f" {check.line()}.",
    ]
    lines += segments(base, args.segment_seeds)
    clean10 = clean_record(base, SIX, 10.0)
    rec = noisy(clean10, 0)
    start = time.perf_counter()
    ident = identify([rec], base, list(SIX))
    wall = time.perf_counter() - start
    start = time.perf_counter()
    cut = identify([rec], base, list(SIX), segment=2.0)
    wall_cut = time.perf_counter() - start
    lines += [
        "",
        "## Six parameters from a 10 s record at 0.2 ms (seed 0)",
        "",
        "machine: " + ", ".join(f"{k} = {v:g}" for k, v in SIX.items()),
        "",
        f"wall time {wall:.1f} s ({ident.evaluations} simulated batches), converged:"
        f" {ident.converged}; in five 2 s segments ({len(SIX) + 4} x 5 members a Jacobian):"
        f" {wall_cut:.1f} s ({cut.evaluations} batches), converged: {cut.converged}, largest"
        " error "
        + f"{max(abs(cut.estimate[p] / v - 1.0) for p, v in SIX.items()):.2e}"
        + ", truth within every interval: "
        + str(all(cut.interval[p][0] < v < cut.interval[p][1] for p, v in SIX.items())),
        "",
        "```",
        ident.table(),
        "```",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    with open(args.out, "w", encoding="utf-8") as fh:
        fh.write(text)


if __name__ == "__main__":
    main()
