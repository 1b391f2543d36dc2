"""Benchmark: the four Runge-Kutta stages of a fast-mode block alone, one thread.

    python benchmarks/stage_floor.py [--width 16] [--steps 200000] [--no-atan]

Steps a block of ``--width`` lanes of the paper's plant (paper-table2's, at rest, each lane
its own constant valve input) through the lane kernel's four RK4 stages and the formation of
their states (lanes._stage and the loops of lanes._block, the same compiled functions), with
no measurement, control or metrics, and pulls the state back towards where it started after
every step so that the plant stays at one operating point. Prints ns per lane-step (a member's
four stages). ``--no-atan`` replaces the friction shape's arctangent by a clip (not the
physics: a timing experiment, what the arctangent costs). Set ``NUMBA_CPU_FEATURES=<host>,
-prefer-256-bit`` for 512-bit vectors. It compiles in seconds, so it is the quick way to try
a change to the stage's arithmetic before timing the whole kernel (kernel_ab.py).
A speed goal lives here, never in a test.
"""

from __future__ import annotations

import argparse
import time

import numba as nb
import numpy as np

import tunebench as tb
from tunebench.model.actuator import loop_rhs_given_friction
from tunebench.model.integrators import RK4, _shift
from tunebench.sim import lanes as L


def make_kernel(no_atan: bool):
    @nb.njit(inline="always")
    def stage(B, W, i, xi_row, f, h_b):
        """lanes._stage in fast mode; ``no_atan``: a clip for the arctangent."""
        if not no_atan:
            L._stage(B, W, i, xi_row, f, h_b, True, False, False)
            return
        base = L.R_X if i == 0 else L.R_OUT
        h = h_b[i]
        for lane in range(W):
            xi = L._get6(B, xi_row, lane, W)
            p = L._plant(B, W, lane)
            sf = min(max(xi[1] * p.friction_slope, -1.0), 1.0)
            k = loop_rhs_given_friction(
                xi[0], xi[1], xi[2], xi[3], xi[4], xi[5], B[(L.R_DEM + 2) * W + lane], f, p,
                B[(L.R_ACT + 1) * W + lane], B[(L.R_ACT + 2) * W + lane], sf, True,
            )  # fmt: skip
            L._put6(B, L.R_K + 6 * i, lane, W, k)
            L._put6(B, L.R_OUT, lane, W, _shift(L._get6(B, base, lane, W), k, h))

    @nb.njit(error_model="numpy", fastmath={"contract"})
    def stages(lanes, B, n_steps, a, b, dt):
        W = len(lanes)
        h_a = dt * a
        h_b = dt * b
        for _ in range(n_steps):
            stage(B, W, 0, L.R_X, 0.0, h_b)
            h10 = h_a[1, 0]
            for lane in range(W):
                x = L._get6(B, L.R_X, lane, W)
                L._put6(B, L.R_XI, lane, W, _shift(x, L._get6(B, L.R_K, lane, W), h10))
            stage(B, W, 1, L.R_XI, 0.0, h_b)
            h20, h21 = h_a[2, 0], h_a[2, 1]
            for lane in range(W):
                xi = _shift(L._get6(B, L.R_X, lane, W), L._get6(B, L.R_K, lane, W), h20)
                xi = _shift(xi, L._get6(B, L.R_K + 6, lane, W), h21)
                L._put6(B, L.R_XI, lane, W, xi)
            stage(B, W, 2, L.R_XI, 0.0, h_b)
            h30, h31, h32 = h_a[3, 0], h_a[3, 1], h_a[3, 2]
            for lane in range(W):
                xi = _shift(L._get6(B, L.R_X, lane, W), L._get6(B, L.R_K, lane, W), h30)
                xi = _shift(xi, L._get6(B, L.R_K + 6, lane, W), h31)
                xi = _shift(xi, L._get6(B, L.R_K + 12, lane, W), h32)
                L._put6(B, L.R_XI, lane, W, xi)
            stage(B, W, 3, L.R_XI, 0.0, h_b)
            for lane in range(W):  # a step of 1e-9 of the way: the plant stays where it was
                out = L._get6(B, L.R_OUT, lane, W)
                x = L._get6(B, L.R_X, lane, W)
                L._put6(B, L.R_X, lane, W, (
                    x[0] + 1e-9 * (out[0] - x[0]), x[1] + 1e-9 * (out[1] - x[1]),
                    x[2] + 1e-9 * (out[2] - x[2]), x[3] + 1e-9 * (out[3] - x[3]), x[4], x[5],
                ))  # fmt: skip

    return stages


def block(width: int) -> np.ndarray:
    """A block of paper-table2's plant at its initial state, inputs 0.1 .. 0.5 V."""
    sc = tb.load_scenario("paper-table2")
    rec = sc.plant.to_record()
    B = np.zeros(L.R_LINE * width + width)
    for j, name in enumerate(rec.dtype.names):
        B[(L.R_P + j) * width : (L.R_P + j + 1) * width] = rec[name]
    for j, value in enumerate(sc.initial_state(sc.plant)):
        B[(L.R_X + j) * width : (L.R_X + j + 1) * width] = value
    B[(L.R_DEM + 2) * width : (L.R_DEM + 3) * width] = np.linspace(0.1, 0.5, width)
    return B


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=L.W_FAST)
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-atan", action="store_true")
    args = parser.parse_args()
    stages = make_kernel(args.no_atan)
    lanes, B = (0,) * args.width, block(args.width)
    dt = tb.load_scenario("paper-table2").dt
    t0 = time.perf_counter()
    stages(lanes, B.copy(), 10, RK4.a, RK4.b, dt)
    compile_s = time.perf_counter() - t0
    best = np.inf
    for _ in range(args.repeats):
        state = B.copy()
        t0 = time.perf_counter()
        stages(lanes, state, args.steps, RK4.a, RK4.b, dt)
        best = min(best, time.perf_counter() - t0)
    assert np.isfinite(state).all()
    what = "clip for the arctangent" if args.no_atan else "as the kernel"
    print(
        f"width {args.width}, {what}: {1e9 * best / (args.steps * args.width):.2f} ns per"
        f" lane-step (four stages), best of {args.repeats} (compile {compile_s:.1f} s)"
    )


if __name__ == "__main__":
    main()
