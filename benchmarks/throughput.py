"""Throughput, start-up and memory of the batch simulator (issue: simulation core).

    python benchmarks/throughput.py            # full run, about a minute on 2 cores
    python benchmarks/throughput.py --quick    # smaller batches, for a smoke test
    python benchmarks/throughput.py --lanes    # only the kernels table: scalar vs lanes
        [--modes exact fast] [--seconds 25] [--repeats 3]
        [--controllers abca bsmca pid pff adrc] [--observer]

Prints one table: time per 25 s closed loop (125,000 steps at dt = 0.2 ms) at batch 1 and at
large batches, on paper-table2 and on rig-table2 (the valve spool, delay and sensor chain on),
with the rig's cost relative to the paper's; the same PID loop under scipy's solve_ivp
(LSODA, rtol 1e-8), the compile cost (cold cache vs. warm cache, each in a fresh process)
and the peak resident memory of a batch of 4096 closed loops. Nothing here is asserted; the
figures go to benchmarks/README.md.

The kernels table (``--lanes``, also printed by the full run) times the same closed loops under
each ``mode`` of ``simulate`` -- "scalar" (one member per thread, the kernel before issue 12),
"exact" (blocks of 8 members in SIMD lanes, bit for bit the same numbers) and "fast" (the lanes
with vecmath's functions, one division per plant stage and FMA, within 1e-9) -- on batches of
perturbed gain sets (and, on the rig, Monte Carlo samples: a robust tuning batch), alternately in
one process, best of ``--repeats`` rounds, with the load average before and after: on a shared
machine only figures measured side by side compare. The loops are the scenarios' whole 25 s
(``--seconds`` cuts them and scales the time to 25 s: quicker, but ``simulate``'s setup per
member, about 25 us of Python, is then counted 25 / seconds times over).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy.integrate import solve_ivp

import tunebench as tb

SCENARIO = "paper-table2"
RIG = "rig-table2"


def per_loop(controller: str, batch: int, repeats: int, scenario: str = SCENARIO) -> float:
    """Best-of-``repeats`` wall time per closed loop, s."""
    sc = tb.load_scenario(scenario)
    gains = [{}] * batch
    tb.simulate(sc, controller, gains[:1], samples=0)  # warm-up (compile or load the cache)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        tb.simulate(sc, controller, gains, samples=0)
        best = min(best, time.perf_counter() - t0)
    return best / batch


MODES = ("scalar", "exact", "fast")
GAINS = {
    "abca": ("k1", "k2", "k3"), "bsmca": ("k1", "k2", "k3"), "pid": ("kp", "ki", "kd"),
    "pff": ("kp", "ki", "ka"), "adrc": ("omega_c", "omega_o", "b0"),
}  # fmt: skip


def perturbed(controller: str, model: tb.PlantParams, n: int, seed: int = 0) -> list[dict]:
    """n gain sets: the paper's, each main gain times a log-uniform factor in [0.5, 1.5] (the
    issue's prototype batch: what a tuning batch looks like to the kernel)."""
    rng = np.random.default_rng(seed)
    paper = tb.get_controller(controller).defaults(model)
    keys = GAINS[controller]
    factors = np.exp(rng.uniform(np.log(0.5), np.log(1.5), (n, len(keys))))
    return [{k: paper[k] * f for k, f in zip(keys, row, strict=True)} for row in factors]


def kernels_table(
    batches: tuple[int, ...],
    repeats: int,
    seconds: float = 25.0,
    modes: tuple[str, ...] = MODES,
    controllers: tuple[str, ...] = tb.PAPER_CONTROLLERS,
    observer: bool = False,
) -> None:
    """ms per 25 s closed loop under every mode, measured alternately (see the docstring).

    Cases: paper-table2 and rig-table2 (nominal plant) with ``batch`` gain sets; rig-table2 as
    a robust tuning batch, batch / 16 gain sets x 16 Monte Carlo samples (its own plants and
    noise streams). Each cell is wall ms per loop, and the process CPU time per loop in
    brackets (on a shared machine the CPU time is the steadier figure). ``observer``: on the
    rig, each controller also with the velocity observer (its gain observer_bandwidth, 50 Hz).
    """
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"{'case':46s} " + " ".join(f"{m:>15s}" for m in modes))
    for scenario, samples in ((SCENARIO, 0), (RIG, 0), (RIG, 16)):
        sc = dataclasses.replace(tb.load_scenario(scenario), duration=seconds)
        scale = tb.load_scenario(scenario).duration / seconds
        variants = [(n, False) for n in controllers]
        if observer and scenario == RIG:
            variants += [(n, True) for n in controllers]
        for name, with_observer in variants:
            for batch in batches:
                if samples and batch < samples:
                    continue
                gains = perturbed(name, sc.model, batch // max(samples, 1)) if batch > 1 else [{}]
                if with_observer:
                    gains = [{**g, "observer_bandwidth": 50.0} for g in gains]
                for mode in modes:  # warm-up: compile or load the cache, a block and a lone member
                    tb.simulate(sc, name, [{}] * 16, samples=0, mode=mode)
                    tb.simulate(sc, name, [{}], samples=0, mode=mode)
                best = dict.fromkeys(modes, math.inf)
                cpu = dict.fromkeys(modes, math.inf)
                for _ in range(repeats):
                    for mode in modes:
                        t0, c0 = time.perf_counter(), time.process_time()
                        tb.simulate(sc, name, gains, samples=samples, mode=mode)
                        best[mode] = min(best[mode], time.perf_counter() - t0)
                        cpu[mode] = min(cpu[mode], time.process_time() - c0)
                ms = {m: 1e3 * scale * best[m] / batch for m in modes}
                cells = " ".join(
                    f"{ms[m]:6.2f} [{1e3 * scale * cpu[m] / batch:6.2f}]" for m in modes
                )
                what = f"{len(gains)} x {samples} samples" if samples else f"{batch}"
                label = f"{name}{'+observer' if with_observer else ''}, batch {what}, {scenario}"
                print(f"{label:46s} {cells}", flush=True)
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


def lsoda_pid() -> float:
    """The paper's PID loop as one ODE (plant + integral state) under LSODA, s per loop."""
    sc = tb.load_scenario(SCENARIO)
    p = sc.plant
    kp, ki, kd = 20.0, 5.0, 3.0
    g = p.flow_gain
    a = p.piston_area

    def root(dp):
        return math.copysign(math.sqrt(abs(dp)), dp)

    def rhs(t, x):
        x1, x2, p1, p2, z = x
        s, c, e = math.sin(2 * t), math.cos(2 * t), math.exp(-0.01 * t**3)
        xd = 0.2 * s * (1 - e)
        dxd = 0.4 * c * (1 - e) + 0.2 * s * 0.03 * t * t * e
        err = xd - x1
        u = kp * err + ki * z + kd * (dxd - x2)
        if u >= 0:
            r1, r2 = root(p.supply_pressure - p1), root(p2 - p.return_pressure)
        else:
            r1, r2 = root(p1 - p.return_pressure), root(p.supply_pressure - p2)
        v1, v2 = p.volume_1 + a * x1, p.volume_2 - a * x1
        sf = 2 / math.pi * math.atan(p.friction_slope * x2)
        f = 20 * math.sin(4 * math.pi * t)
        return [
            x2,
            (a * (p1 - p2) - p.viscous_damping * x2 - p.coulomb_friction * sf - f) / p.mass,
            p.bulk_modulus / v1 * (-a * x2 - p.leakage * (p1 - p2) + g * r1 * u),
            p.bulk_modulus / v2 * (a * x2 + p.leakage * (p1 - p2) - g * r2 * u),
            err,
        ]

    x0 = [*sc.initial_state()[:4], 0.0]
    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0, sc.duration), x0, method="LSODA", rtol=1e-8, atol=1e-10)
    elapsed = time.perf_counter() - t0
    assert sol.success
    return elapsed


_CHILD = """
import time, resource, sys
t0 = time.perf_counter()
import tunebench as tb
sc = tb.load_scenario("paper-table2")
batch = int(sys.argv[1])
tb.simulate(sc, "abca", [{}] * batch)
print(time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def fresh_process(batch: int, cache_dir: str | None) -> tuple[float, float]:
    """(wall s incl. import + compile-or-load, peak RSS MiB) of one run in a new process."""
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(batch)], env=env, capture_output=True, text=True
    )
    if out.returncode:
        raise RuntimeError(out.stderr)
    wall, rss = out.stdout.split()
    return float(wall), float(rss)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small batches (smoke test)")
    parser.add_argument("--lanes", action="store_true", help="only the kernels table")
    parser.add_argument("--repeats", type=int, default=3, help="rounds of the kernels table")
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument(
        "--seconds", type=float, default=25.0, help="cut the loops of the kernels table to this"
    )
    parser.add_argument("--controllers", nargs="+", default=list(tb.PAPER_CONTROLLERS))
    parser.add_argument("--observer", action="store_true", help="the rig also with the observer")
    args = parser.parse_args()
    big = 64 if args.quick else 1024
    huge = 128 if args.quick else 4096
    repeats = 1 if args.quick else 3

    import numba

    print(f"cores: {os.cpu_count()}, numba threads: {numba.config.NUMBA_NUM_THREADS}")
    kernels_table(
        (1, big),
        1 if args.quick else args.repeats,
        1.0 if args.quick else args.seconds,
        tuple(args.modes),
        tuple(args.controllers),
        args.observer,
    )
    if args.lanes:
        return

    rows = []
    for name in tb.PAPER_CONTROLLERS:
        rows.append((f"{name}, batch 1", per_loop(name, 1, 5)))
    for name in ("pid", "abca", "bsmca"):
        rows.append((f"{name}, batch {big}", per_loop(name, big, repeats)))
    for name in ("pid", "abca", "bsmca"):
        rows.append((f"{name}, batch {big}, {RIG}", per_loop(name, big, repeats, RIG)))
    lsoda = lsoda_pid()
    rows.append(("pid, solve_ivp LSODA rtol 1e-8", lsoda))
    for label, seconds in rows:
        print(f"{label:36s} {1e3 * seconds:9.2f} ms per 25 s closed loop")
    for name in ("pid", "abca", "bsmca"):
        ratio = dict(rows)[f"{name}, batch {big}, {RIG}"] / dict(rows)[f"{name}, batch {big}"]
        print(f"{f'{name}: {RIG} / {SCENARIO}':36s} {ratio:9.2f} x")
    pid1 = dict(rows)["pid, batch 1"]
    print(f"{'speed-up over LSODA (pid, batch 1)':36s} {lsoda / pid1:9.1f} x")
    pidb = dict(rows)[f"pid, batch {big}"]
    print(f"{f'speed-up over LSODA (pid, batch {big})':36s} {lsoda / pidb:9.1f} x")

    with tempfile.TemporaryDirectory() as cold:
        wall_cold, _ = fresh_process(1, cold)
        wall_warm, _ = fresh_process(1, cold)
    print(f"{'start-up, cold cache (compile)':36s} {wall_cold:9.2f} s")
    print(f"{'start-up, warm cache':36s} {wall_warm:9.2f} s")
    wall, rss = fresh_process(huge, None)
    print(f"{f'abca batch {huge}: wall, peak RSS':36s} {wall:9.2f} s  {rss:7.0f} MiB")
    print(f"{'':36s} ({1e3 * wall / huge:.2f} ms per loop incl. start-up)")
    np.set_printoptions()


if __name__ == "__main__":
    main()
