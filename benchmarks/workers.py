"""Benchmark: trials per second with 1, 2 and 3 ``tunebench tune`` workers on one PostgreSQL study.

    python benchmarks/workers.py [--workers 1 2 3] [--trials 384] [--batch 32]
                                 [--controller abca] [--scenario paper-table2] [--storage URL]
                                 [--threads N]

Without ``--storage`` it starts a throwaway PostgreSQL server (tests/pgserver.py; Debian's
server binaries, run as the ``postgres`` user when we are root). For each worker count it
starts that many ``tunebench tune`` processes together on a fresh study with one ``--trials``
budget and one ``--seed``, waits for all, and prints the wall time (first start to last exit,
process start-up included), trials per second, and the check that the study holds exactly the
budget. By default the simulator in every worker uses every core, so on a machine with fewer
cores than workers they compete for the cores; ``--threads N`` sets NUMBA_NUM_THREADS for the
workers (e.g. cores / workers). A speed goal lives here, never in a test.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import optuna
from optuna.trial import TrialState

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from pgserver import throwaway_postgres  # noqa: E402

from tunebench.tuning.storage import open_storage  # noqa: E402


def _run(url: str, n: int, args: argparse.Namespace, tmp: str) -> tuple[float, int, int]:
    study = f"bench-{n}-workers-{int(time.time())}"
    cmd = [
        sys.executable, "-m", "tunebench", "tune", args.controller, "-s", args.scenario,
        "--trials", str(args.trials), "--batch", str(args.batch), "--seed", "0",
        "--storage", url, "--study", study,
    ]  # fmt: skip
    env = dict(os.environ)
    if args.threads:  # numba's threads per worker; default: every core in every worker
        env["NUMBA_NUM_THREADS"] = str(args.threads)
    t0 = time.perf_counter()
    procs = [
        subprocess.Popen(
            [*cmd, "--out", f"{tmp}/{study}-{i}.toml"],
            cwd=tmp,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        for i in range(n)
    ]
    for proc in procs:
        _, err = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit(f"a worker failed: {err.decode()[-2000:]}")
    wall = time.perf_counter() - t0
    trials = optuna.load_study(study_name=study, storage=open_storage(url)).get_trials()
    finished = sum(t.state in (TrialState.COMPLETE, TrialState.FAIL) for t in trials)
    released = sum(t.state == TrialState.PRUNED for t in trials)
    return wall, finished, released


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--trials", type=int, default=384)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--controller", default="abca")
    parser.add_argument("--scenario", default="paper-table2")
    parser.add_argument("--storage", default=None, help="default: a throwaway PostgreSQL")
    parser.add_argument("--threads", type=int, default=0, help="NUMBA_NUM_THREADS per worker")
    args = parser.parse_args()
    threads = args.threads or "all"
    print(f"{os.cpu_count()} cores; {args.controller} on {args.scenario}, budget {args.trials},"
          f" batch {args.batch}, simulator threads per worker: {threads}")  # fmt: skip
    with contextlib.ExitStack() as stack:
        url = args.storage or stack.enter_context(throwaway_postgres())
        tmp = stack.enter_context(tempfile.TemporaryDirectory())
        _run(url, 1, argparse.Namespace(**{**vars(args), "trials": 2, "batch": 2}), tmp)  # warm
        print("| workers | wall (s) | trials/s | finished | released claims |")
        print("|---:|---:|---:|---:|---:|")
        for n in args.workers:
            wall, finished, released = _run(url, n, args, tmp)
            print(f"| {n} | {wall:.1f} | {args.trials / wall:.1f} | {finished} | {released} |")


if __name__ == "__main__":
    main()
