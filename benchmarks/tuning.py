"""Benchmark: 1000 ABCA trials over the five paper scenarios (5000 closed loops of 25 s).

    python benchmarks/tuning.py [--trials 1000] [--batch 64] [--sampler tpe] [--storage URL]
    python benchmarks/tuning.py --robust [--trials 512] [--samples 16]
    python benchmarks/tuning.py --early-abort 2 [--controller pid] [--trials 256]
    python benchmarks/tuning.py --abort-direct [--controller pid] [--batch 64]
    python benchmarks/tuning.py --mode fast   # the search in the lane kernel's fast mode
    python benchmarks/tuning.py --sampler-direct [--gc-off]  # the sampler alone, ours vs Optuna's

``--robust``: what a robust tune costs: the rig scenarios (rig-table2, rig-step) over
``--samples`` Monte Carlo draws each, cvar90 over the loops (scripts/tune_rig.py's objective):
512 trials x 16 samples x 2 scenarios = 16,384 closed loops. Measured by scripts/tune_rig.py
(the same objective, 2 cores, load ~3 from other jobs): PID 552 s wall, of which 547 s
simulation (33 ms per loop), 2 s sampler, 3 s storage; ABCA 660 s, BSMCA 914 s. The sampler and
storage cost per trial, the simulation per loop: a robust tune is the simulator's.

``--early-abort F``: ``tune --early-abort F`` (a trial stops once its lower bound exceeds F x
the best so far); the figures add the trials stopped and the fraction of member-steps (one
closed loop's step) saved, over the run and per batch of trials (the first batch has no best
to compare with: nothing is stopped there). ``--abort-direct``: one fixed batch of random
gain sets evaluated with and without an abort at thresholds that are the 10th percentile and
the median of their values, alternately (best of 2): simulation time against member-steps
saved on the same members (a tuning run with aborts follows another search path).

``--sampler-direct``: the sampler alone, on the loop's ask-and-tell with a cheap objective (no
simulation, no storage) over the controller's search space: tune's TPE
(:class:`~tunebench.tuning.samplers.CachedTPESampler`) and Optuna's own ``TPESampler``, alternately,
in CPU seconds, per batch as the study grows; both must draw the same trials. ``--gc-off`` runs the
asks with Python's cyclic garbage collector paused (same trials; what the collector costs).

Runs ``tune_controller`` on a fresh study in a temporary folder (default storage: SQLite
there, as ``tunebench tune`` uses) and prints the wall time split into simulation (the
compiled batch simulator), sampler (Optuna ask/tell in memory) and storage (writing finished
trials to, and reading them back from, the persistent storage). Target on the 2-core
development machine: <= 150 s wall. A speed goal lives here, never in a test.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numba
import numpy as np

from tunebench.tuning.loop import tune_controller


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="abca")
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--sampler", default="tpe")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--storage", default=None, help="default: SQLite in a temporary folder")
    parser.add_argument("--robust", action="store_true", help="the rig's Monte Carlo objective")
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--early-abort", type=float, default=None, metavar="F")
    parser.add_argument("--abort-direct", action="store_true")
    parser.add_argument("--mode", default="exact", choices=("exact", "fast"))
    parser.add_argument("--sampler-direct", action="store_true")
    parser.add_argument("--gc-off", action="store_true")
    args = parser.parse_args()
    if args.sampler_direct:
        _sampler_direct(args.controller, args.trials, args.batch, args.seed, args.gc_off)
        return
    if args.abort_direct:
        _abort_direct(args.controller, args.batch, args.seed)
        return
    objective = {}
    if args.robust:
        objective = {
            "scenarios": ["rig-table2", "rig-step"], "samples": args.samples,
            "aggregate": "cvar90",
        }  # fmt: skip

    # Compile (or load the cache) before the clock starts: it is paid once per install. A
    # batch of 16 fills a block of lanes in either mode, so the lane kernel is compiled here.
    with tempfile.TemporaryDirectory() as tmp:
        tune_controller(
            args.controller, trials=16, batch=16, seed=0, storage="sqlite:///" + tmp + "/w.db",
            out=Path(tmp) / "w.toml", early_abort=args.early_abort, mode=args.mode,
        )  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        storage = args.storage or f"sqlite:///{tmp}/bench.db"
        t0, c0 = time.perf_counter(), time.process_time()
        result = tune_controller(
            args.controller,
            trials=args.trials,
            batch=args.batch,
            sampler=args.sampler,
            seed=args.seed,
            storage=storage,
            out=Path(tmp) / "gains.toml",
            early_abort=args.early_abort,
            mode=args.mode,
            **objective,
        )
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        by_batch = _saved_by_batch(result, storage, args.batch) if args.early_abort else []
    t = result.timings
    other = wall - sum(t.values())
    loops = result.objective.n_loops  # scenarios x samples
    closed_loops = result.new_trials * loops
    figures = {
        "controller": args.controller,
        "trials": result.new_trials,
        "closed_loops": closed_loops,
        "batch": args.batch,
        "sampler": args.sampler,
        "mode": args.mode,
        "storage": "sqlite (temporary)" if args.storage is None else args.storage,
        "cpu_count": os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),  # all threads: the simulator's numba threads count each
        "simulation_s": round(t["simulation"], 1),
        "sampler_s": round(t["sampler"], 1),
        "storage_s": round(t["storage"], 1),
        "other_s": round(other, 1),
        "ms_per_closed_loop": round(1e3 * t["simulation"] / max(closed_loops, 1), 2),
        "best_value": result.best_value,
        "paper_value": result.paper_value,
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }
    if args.early_abort is not None:
        figures |= {
            "early_abort": args.early_abort,
            "aborted": result.aborted,
            "member_steps": result.member_steps,
            "member_steps_saved": result.member_steps_saved,
            "saved_fraction": round(result.member_steps_saved / max(result.member_steps, 1), 4),
            "saved_by_batch": by_batch,
        }
    print(
        f"{result.new_trials} {args.controller} trials x {loops} loops"
        f" ({', '.join(result.objective.scenario_names)}) = {closed_loops} closed loops,"
        f" batch {args.batch}, {args.sampler},"
        f" {figures['storage']}, {os.cpu_count()} cores:"
    )
    for key in ("simulation", "sampler", "storage"):
        print(f"  {key:<11} {t[key]:7.1f} s  {100 * t[key] / wall:5.1f} %")
    print(f"  {'other':<11} {other:7.1f} s  {100 * other / wall:5.1f} %")
    print(f"  {'wall':<11} {wall:7.1f} s" + ("" if args.robust else "  (target <= 150 s)"))
    if args.early_abort is not None:
        print(
            f"  early abort {args.early_abort:g}: {result.aborted} trials stopped,"
            f" {100 * figures['saved_fraction']:.1f} % of the member-steps saved (per batch:"
            f" {', '.join(f'{100 * x:.0f}' for x in by_batch)} %)"
        )
    print(json.dumps(figures))


def _abort_direct(controller: str, batch: int, seed: int) -> None:
    import optuna

    from tunebench.model.scenario import PAPER_SCENARIOS, load_scenario
    from tunebench.tuning.objective import Objective
    from tunebench.tuning.spaces import search_space

    scenarios = tuple(load_scenario(s) for s in PAPER_SCENARIOS)
    objective = Objective(controller, scenarios)
    space = search_space(controller, scenarios[0].model)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=seed))
    gains = []
    for _ in range(batch):
        trial = study.ask(space.distributions)
        gains.append(space.decode(trial.params))
        study.tell(trial, 0.0)
    values = [ev.value for ev in objective.evaluate(gains) if ev.value is not None]
    rows = []
    for q in (0.1, 0.5):
        threshold = float(np.quantile(values, q))
        best = [math.inf, math.inf]
        for _ in range(2):
            t0 = time.perf_counter()
            objective.evaluate(gains)
            t1 = time.perf_counter()
            cut = objective.evaluate(gains, abort_above=threshold)
            t2 = time.perf_counter()
            best = [min(best[0], t1 - t0), min(best[1], t2 - t1)]
        saved = sum(ev.member_steps_saved for ev in cut) / sum(ev.member_steps for ev in cut)
        rows.append({
            "threshold_quantile": q, "threshold": threshold,
            "stopped": sum(ev.aborted for ev in cut), "members": batch * len(scenarios),
            "full_s": round(best[0], 2), "abort_s": round(best[1], 2),
            "member_steps_saved": round(saved, 4), "time_saved": round(1 - best[1] / best[0], 4),
        })  # fmt: skip
        print(
            f"{controller}, {batch} random gain sets x {len(scenarios)} paper scenarios, threshold"
            f" = the {q:g} quantile: {rows[-1]['stopped']} stopped, {100 * saved:.1f} % of the"
            f" member-steps and {100 * rows[-1]['time_saved']:.1f} % of the simulation time"
            f" saved ({best[0]:.2f} s -> {best[1]:.2f} s)"
        )
    print(json.dumps({"rows": rows, "load_average": [round(x, 2) for x in os.getloadavg()]}))


def _sampler_direct(controller: str, trials: int, batch: int, seed: int, gc_off: bool) -> None:
    import gc

    import optuna

    from tunebench.controllers import get_controller
    from tunebench.model.scenario import PAPER_SCENARIOS, load_scenario
    from tunebench.tuning.samplers import CachedTPESampler
    from tunebench.tuning.spaces import search_space

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    model = load_scenario(PAPER_SCENARIOS[0]).model
    space = search_space(controller, model)
    paper = space.encode(get_controller(controller).defaults(model))

    def cheap(params: dict[str, float]) -> float:  # a bowl half a decade from the paper's gains
        return sum((math.log(params[k] / paper[k]) - 0.5) ** 2 for k in paper)

    def run(cls: Any) -> tuple[list[Any], list[float]]:
        study = optuna.create_study(sampler=cls(seed=seed, constant_liar=True, multivariate=True))
        study.enqueue_trial(paper)
        per_batch = []
        while len(study.trials) < trials:
            if gc_off:
                gc.disable()
            c0 = time.process_time()
            asked = [study.ask(space.distributions) for _ in range(batch)]
            for trial in asked:
                study.tell(trial, cheap(trial.params))
            per_batch.append((time.process_time() - c0) / batch)  # per trial
            gc.enable()
        return [(t.number, t.params, t.values) for t in study.trials], per_batch

    runs: dict[str, list[tuple[list[Any], list[float]]]] = {}
    for cls in (CachedTPESampler, optuna.samplers.TPESampler) * 2:  # alternately
        runs.setdefault(cls.__name__, []).append(run(cls))
    first = runs["CachedTPESampler"][0][0]
    same = all(history == first for both in runs.values() for history, _ in both)
    figures: dict[str, Any] = {
        "controller": controller, "trials": len(first), "batch": batch, "gc_off": gc_off,
        "same_trials": same, "load_average": [round(x, 2) for x in os.getloadavg()],
    }  # fmt: skip
    for name, both in runs.items():
        best = [min(pair) for pair in zip(*(p for _, p in both), strict=True)]  # best of 2
        ms = [round(1e3 * b, 1) for b in best]
        figures[name] = {"cpu_s": round(batch * sum(best), 2), "ms_per_trial_by_batch": ms}
        print(
            f"{name:<16} {batch * sum(best):5.1f} s CPU for {len(first)} asks + tells (best of 2);"
            f" ms per trial, batch by batch: {', '.join(map(str, ms))}"
        )
    print(f"same trials: {same}")
    print(json.dumps(figures))


def _saved_by_batch(result, storage: str, batch: int) -> list[float]:
    """The fraction of member-steps saved per ``batch`` trials in trial order (each aborted
    trial records its saving; a trial's full cost is its loops' steps)."""
    import optuna

    from tunebench.tuning.storage import open_storage

    study = optuna.load_study(study_name=result.study, storage=open_storage(storage))
    trials = sorted((t for t in study.get_trials() if t.params), key=lambda t: t.number)
    full = sum(sc.n_steps for sc in result.objective.loops)
    saved = [t.user_attrs.get("member_steps_saved", 0) for t in trials]
    return [
        round(sum(saved[i : i + batch]) / (len(saved[i : i + batch]) * full), 3)
        for i in range(0, len(saved), batch)
    ]


if __name__ == "__main__":
    main()
