"""Benchmark: the margins of three gain sets on six axes over 32 samples of a rig scenario.

    python benchmarks/margins.py [--scenario rig-step] [--samples 32] [--sample-seed 2]
        [--gains results/gains/rig/abca.toml ...] [--axis mass ...] [--levels 6]

The search of :mod:`tunebench.margins.search` (no files written): the committed robust rig gains
of ABCA, BSMCA and PID on mass, bulk_modulus, leakage (factors), delay (periods), noise_std (m)
and u_max (factor), 9 sides, over held-out draws (seed 2). Prints the batches, the closed loops,
the member-steps, the search's wall and CPU time, the load average before and after, and each
gain set's limits. Measured (2026-12-21, load ~4 from other jobs on the 2 cores, ~1 core for
this): 7 batches, 3456 loops, 432 M member-steps, 63.6 s (docs/rig-and-robustness.md,
"Margins"). Warm the kernels first (a first run compiles, ~75 s). Asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import time

import tunebench as tb
from tunebench.margins.axes import scenario_axes
from tunebench.margins.command import gain_sets
from tunebench.margins.output import margin_rows

GAINS = tuple(f"results/gains/rig/{c}.toml" for c in ("abca", "bsmca", "pid"))
AXES = ("mass", "bulk_modulus", "leakage", "delay", "noise_std", "u_max")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="rig-step")
    parser.add_argument("--samples", type=int, default=32)
    parser.add_argument("--sample-seed", type=int, default=2)
    parser.add_argument("--gains", nargs="+", default=list(GAINS))
    parser.add_argument("--axis", nargs="+", default=list(AXES))
    parser.add_argument("--levels", type=int, default=6)
    args = parser.parse_args()
    sc = tb.load_scenario(args.scenario)
    sets, axes = gain_sets(args.gains), scenario_axes(sc, args.axis)
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    wall, cpu = time.perf_counter(), time.process_time()
    search = tb.search_margins(
        sets, sc, axes, samples=args.samples, sample_seed=args.sample_seed, levels=args.levels
    )
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    c = search.cost()
    print(
        f"{len(sets)} gain sets x {len(axes)} axes x {len(search.samples)} samples:"
        f" {c['batches']} batches, {c['loops']} loops, {c['member_steps'] / 1e6:.0f} M"
        f" member-steps, {wall:.1f} s wall, {cpu:.1f} s CPU"
        f" ({1e9 * cpu / c['member_steps']:.0f} ns CPU per member-step)"
    )
    rows = margin_rows(search)
    print(rows[["gains", "axis", "side", "limit", "fails_at", "status"]].to_string(index=False))


if __name__ == "__main__":
    main()
