"""Benchmark: the lane kernel of two or more source trees side by side, one thread each.

    python benchmarks/kernel_ab.py TREE [TREE ...] [--controller abca] [--scenario paper-table2]
        [--mode fast] [--batch 256] [--seconds 4] [--repeats 3] [--rounds 3]

Each TREE is a folder holding a ``tunebench/`` package (a ``git archive`` of a commit, or a
copy of the working tree with an experiment in it); ``TREE@zmm`` runs that tree with 512-bit
vectors (``NUMBA_CPU_FEATURES=<host>,-prefer-256-bit``). ``proto:TREE`` runs the SIMD lane
prototype of ``benchmarks/perf_prototype/`` (issue 26's yardstick: PID and ABCA on the paper's
plant, no rig chain) against TREE, an archive of commit bd03470, which it imports, with the
variant ``--proto-variant`` (its bench_lanes.py's syntax) on the same workload size. The
trees run alternately, ``--rounds`` times, each in a subprocess with ``PYTHONPATH=TREE``,
its own numba cache (``TREE/.nbcache[zmm]``: the first round compiles) and
``NUMBA_NUM_THREADS=1``; a round times ``--repeats`` calls of ``tb.simulate`` on ``--batch``
perturbed gain sets (throughput.py's ``perturbed``) over a ``--seconds`` cut of the scenario
and keeps the least process CPU time.
Printed: ns of CPU per member-step (one closed loop's step), the best round, the median over
the rounds of each tree's time over the first tree's in the same round (the figure to quote on
a shared machine), and every round.

Use cuts of 4 s or more: ``simulate`` spends about 39 us of Python per member before the
kernel runs (10 ms for 256 members), which swamps a short cut. On a shared machine only trees
measured in one sitting compare. A speed goal lives here, never in a test.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

# Runs in the child: one tree's kernel, best of the repeats.
CHILD = r"""
import dataclasses, sys, time
sys.path.insert(0, sys.argv[7])
import tunebench as tb
from throughput import perturbed
ctrl, scen, mode = sys.argv[1], sys.argv[2], sys.argv[3]
batch, secs, repeats = int(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
sc = dataclasses.replace(tb.load_scenario(scen), duration=secs)
gains = perturbed(ctrl, sc.model, batch)
tb.simulate(sc, ctrl, gains[:32], samples=0, mode=mode)  # compile or load the cache
best = float("inf")
for _ in range(repeats):
    c0 = time.process_time()
    tb.simulate(sc, ctrl, gains, samples=0, mode=mode)
    best = min(best, time.process_time() - c0)
print(1e9 * best / (batch * round(secs / sc.dt)))
"""


# Runs in the child for proto:TREE: the prototype's kernel, best of the repeats.
PROTO = r"""
import dataclasses, sys, time
sys.path.insert(0, sys.argv[7])
import tunebench as tb
from common import perturbed_gains
ctrl, scen, variant = sys.argv[1], sys.argv[2], sys.argv[3]
batch, secs, repeats = int(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
kind, *flags = variant.split("+")
if ctrl == "pid":
    from lanes_pid import W, LanesPID as Lanes
else:
    from lanes_abca import W, LanesABCA as Lanes
w = next((int(f[1:]) for f in flags if f.startswith("w") and f[1:].isdigit()), W)
sim = Lanes(kind, {"contract"} if "contract" in flags else False, w,
            "merged" if "merged" in flags else "exact", "split" in flags)
sc = dataclasses.replace(tb.load_scenario(scen), duration=secs)
gains = perturbed_gains(ctrl, batch, seed=1)
sim.simulate(sc, gains[:32])  # compile or load the cache
best = float("inf")
for _ in range(repeats):
    c0 = time.process_time()
    sim.simulate(sc, gains)
    best = min(best, time.process_time() - c0)
print(1e9 * best / (batch * round(secs / sc.dt)))
"""


def child_env(tree: str) -> tuple[str, dict[str, str]]:
    """The tree's folder and the child's environment (``TREE@zmm``: 512-bit vectors;
    ``proto:TREE``: the prototype, its own cache beside the tree's)."""
    proto = tree.startswith("proto:")
    path, _, flag = tree.removeprefix("proto:").partition("@")
    if flag not in ("", "zmm"):
        raise SystemExit(f"error: {tree}: unknown flag {flag!r} (known: zmm)")
    if not (Path(path) / "tunebench" / "__init__.py").is_file():
        raise SystemExit(f"error: {path}: no tunebench package there")
    env = dict(os.environ, PYTHONPATH=path, NUMBA_NUM_THREADS="1")
    env["NUMBA_CACHE_DIR"] = str(Path(path) / f".nbcache{'-proto' if proto else ''}{flag}")
    env["PROJECT"] = str(HERE.parent)  # the prototype's workload: this checkout's tuned gains
    if flag == "zmm":
        import llvmlite.binding as llvm

        env["NUMBA_CPU_FEATURES"] = llvm.get_host_cpu_features().flatten() + ",-prefer-256-bit"
    return path, env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trees", nargs="+", metavar="TREE")
    parser.add_argument("--controller", default="abca")
    parser.add_argument("--scenario", default="paper-table2")
    parser.add_argument("--mode", default="fast", choices=("scalar", "exact", "fast"))
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--proto-variant", default="fast+contract+merged+split")
    args = parser.parse_args()
    envs = {tree: child_env(tree) for tree in args.trees}
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    times: dict[str, list[float]] = {tree: [] for tree in args.trees}
    for _ in range(args.rounds):
        for tree, (path, env) in envs.items():
            proto = tree.startswith("proto:")
            how = args.proto_variant if proto else args.mode
            argv = [args.controller, args.scenario, how, str(args.batch)]
            argv += [str(args.seconds), str(args.repeats)]
            argv.append(str(HERE / "perf_prototype") if proto else str(HERE))
            out = subprocess.run(  # cwd: `python -c` puts it first on sys.path
                [sys.executable, "-c", PROTO if proto else CHILD, *argv], env=env, cwd=path,
                capture_output=True, text=True,
            )  # fmt: skip
            if out.returncode:
                raise SystemExit(f"error: {path}: {out.stderr.strip().splitlines()[-1]}")
            times[tree].append(float(out.stdout.split()[-1]))
    what = f"{args.controller}, {args.scenario}, {args.mode}, batch {args.batch}"
    first = times[args.trees[0]]
    for tree, ns in times.items():
        rounds = " ".join(f"{v:.1f}" for v in ns)
        ratio = statistics.median(v / f for v, f in zip(ns, first, strict=True))
        print(f"{tree:30s} {what}: {min(ns):6.2f} ns per member-step, median ratio to the"
              f" first tree within a round {ratio:.3f} (rounds: {rounds})")  # fmt: skip
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
