"""Benchmark: the default ``tunebench bench`` warm, and where its time goes.

    python benchmarks/bench_cli.py [--repeats 3] [--pythonpath DIR] [-- BENCH_ARGS...]

Runs from the repository root, so the bench finds ``results/gains/*.toml`` as a user's does
(5 paper scenarios x 6 row sets = 30 closed loops, 11 PNGs). One run first warms the numba
cache (a source edit drops it: the first run after one compiles for ~10-75 s); then, in
alternation, ``--repeats`` plain runs of ``python -P -m tunebench bench --out TMP`` in a
subprocess (wall time and the child's CPU time; best of the repeats) and ``--repeats``
instrumented runs (the same command in a subprocess that wraps the bench's stages with
timers) whose fastest gives the split:

- imports: ``import tunebench.cli`` (numba, pandas, the package; matplotlib is not in it);
- simulation: ``tunebench.reports.bench.run`` (the compiled batch and its metrics table);
- figures: the matplotlib import, drawing the figures and rendering the PNGs;
- tables: table.csv, table.md, summary.json;
- other: the rest (Typer, scenarios and gains files, the output folder swap, printing);
- exit: from the end of the command to the end of the process (the interpreter's shutdown:
  it frees every module and object), not part of the total in the process.

Each stage is given in wall time and in the process's CPU time (the simulation's threads add
up: it can take more CPU than wall time).

``--pythonpath DIR`` times another copy of the package (a ``git archive`` of main, with its
``scenarios/``) instead of the installed one, to compare before and after in one sitting. The
load average (1, 5, 15 min) is printed before and after: on a shared machine only figures
taken in one sitting compare. A speed goal lives here, never in a test.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Runs in the child: the CLI as `tunebench bench`, its stages wrapped with timers.
DRIVER = r"""
import json, sys, time
start, start_cpu = time.perf_counter(), time.process_time()
from tunebench import cli
from tunebench.reports import bench
spent = {"imports": time.perf_counter() - start, "simulation": 0.0, "figures": 0.0, "tables": 0.0}
cpu = {"imports": time.process_time() - start_cpu, "simulation": 0.0, "figures": 0.0, "tables": 0.0}

def timed(key, fn):
    def wrapper(*args, **kwargs):
        t, c = time.perf_counter(), time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[key] += time.perf_counter() - t
            cpu[key] += time.process_time() - c
    return wrapper

bench.run = timed("simulation", bench.run)
bench.run_monte_carlo = timed("simulation", bench.run_monte_carlo)
for name in ("table_csv", "markdown_tables", "summary"):
    setattr(bench, name, timed("tables", getattr(bench, name)))
original_figures, original_write = bench.bench_figures, bench.write_outputs

def bench_figures(result):
    drawn = timed("figures", original_figures)(result)
    return [(name, timed("figures", draw)) for name, draw in drawn]

def write_outputs(result, out, plots=True, **kwargs):
    if plots:
        t, c = time.perf_counter(), time.process_time()
        from tunebench.reports import plots as module  # matplotlib: counted with the figures
        module.png_bytes = timed("figures", module.png_bytes)
        spent["figures"] += time.perf_counter() - t
        cpu["figures"] += time.process_time() - c
    return original_write(result, out, plots=plots, **kwargs)

bench.bench_figures, bench.write_outputs = bench_figures, write_outputs
try:
    cli.app(sys.argv[2:], prog_name="tunebench")
except SystemExit as exc:
    if exc.code:
        raise
spent["total"], cpu["total"] = time.perf_counter() - start, time.process_time() - start_cpu
stages = ("imports", "simulation", "figures", "tables")
spent["other"] = spent["total"] - sum(spent[k] for k in stages)
cpu["other"] = cpu["total"] - sum(cpu[k] for k in stages)
with open(sys.argv[1], "w") as fh:
    json.dump({"wall": spent, "cpu": cpu, "end": time.time()}, fh)
"""


def load() -> str:
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def child_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """(wall s, CPU s) of one child run from the repository root; fails loudly."""
    cpu, wall = child_cpu(), time.perf_counter()
    done = subprocess.run(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wall, cpu = time.perf_counter() - wall, child_cpu() - cpu
    if done.returncode:
        sys.exit(f"{' '.join(cmd)} failed:\n{done.stderr.decode(errors='replace')}")
    return wall, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--pythonpath", type=Path, help="time this copy of the package")
    parser.add_argument("bench_args", nargs="*", help="after --: more `tunebench bench` options")
    args = parser.parse_args()
    env = dict(os.environ)
    if args.pythonpath:
        env["PYTHONPATH"] = str(args.pythonpath.resolve())
    with tempfile.TemporaryDirectory() as tmp:
        bench = ["bench", "--out", str(Path(tmp) / "out"), *args.bench_args]
        plain = [sys.executable, "-P", "-m", "tunebench", *bench]  # -P: not the cwd's package
        timings = Path(tmp) / "split.json"
        instrumented = [sys.executable, "-P", "-c", DRIVER, str(timings), *bench]
        print(load())
        where = subprocess.run(
            [sys.executable, "-P", "-c", "import tunebench; print(tunebench.__file__)"],
            env=env, capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
        print(f"package: {where}")
        wall, _ = run(plain, env)
        print(f"warm-up (cache): {wall:.2f} s")
        walls, cpus, splits = [], [], []
        for _ in range(args.repeats):
            wall, cpu = run(plain, env)
            walls.append(wall)
            cpus.append(cpu)
            run(instrumented, env)
            ended = time.time()  # the process has exited
            split = json.loads(timings.read_text())
            split["wall"]["exit"] = ended - split["end"]
            splits.append(split)
        print(f"tunebench {' '.join(args.bench_args) or 'bench'} (warm, best of {args.repeats}):"
              f" {min(walls):.2f} s wall, {min(cpus):.2f} s CPU"
              f" (all: {', '.join(f'{w:.2f}' for w in walls)} s)")  # fmt: skip
        best = min(splits, key=lambda s: s["wall"]["total"])
        wall, cpu = best["wall"], best["cpu"]
        print(
            f"split of the fastest instrumented run ({wall['total']:.2f} s wall,"
            f" {cpu['total']:.2f} s CPU in the process, then {wall['exit']:.2f} s to exit):"
        )
        for key in ("imports", "simulation", "figures", "tables", "other"):
            print(f"  {key:<11} {wall[key]:6.2f} s  {100 * wall[key] / wall['total']:4.0f} %"
                  f"   CPU {cpu[key]:6.2f} s")  # fmt: skip
        print(f"  {'exit':<11} {wall['exit']:6.2f} s  (interpreter shutdown, after the total)")
        print(load())


if __name__ == "__main__":
    main()
