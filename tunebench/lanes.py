"""The lane kernel: a block of W closed loops that share a scenario, stepped together.

A block's members differ in their gains, controller state, true plant, actuator and sensor
levels and noise streams, and share the controller, the reference, the disturbance, dt, the
number of steps, the controllers' believed model, the delay and the branches of the loop
(instant valve or spool, velocity estimate, which noise is on). Per step the block computes
the shared signals once (x_d and its derivatives, f at the Runge-Kutta nodes), then runs short
loops over its lanes: one that measures, computes the control, clips, delays and accumulates
the metrics; one per Runge-Kutta stage; one that takes the step or stops a diverged member.

Member data lives structure-of-arrays: entry j of member ``col`` of a quantity is at
``j * stride + col`` of one flat array (``stride`` = the batch), so a lane loop reads
consecutive members, which the compiler turns into vector loads. The physics is not copied
here: each lane calls the same compiled functions as the scalar kernel (plant.py, actuator.py,
sensors.py, the controllers' ``control_lane``, metrics.py), inlined (``inline="always"``) so
that they vectorise and take this module's ``error_model="numpy"`` (the default "python"
model's zero-division checks keep a loop scalar). The loops are written with selects, not
branches, wherever a member's data decides.

Exact mode (the only one so far) does the arithmetic as written, in the order the scalar kernel
does it, with libm's functions: every member's numbers are bit for bit those of
``simulate_batch(..., mode="scalar")``, the member-per-thread kernel (tests/test_lanes.py).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tunebench import metrics
from tunebench.actuator import loop_rhs
from tunebench.controllers import abca, bsmca, openloop, pid
from tunebench.integrators import _shift
from tunebench.plant import lane_plant
from tunebench.sensors import measure_lane
from tunebench.signals import disturbance, reference

__all__ = ["W_EXACT", "block_layout", "run_blocks"]

W_EXACT = 8  # lanes per block: 8 doubles are one 512-bit vector
_N_BASE_TRACE = 12  # trace columns before the controller's state (simulator.TRACE_COLUMNS)
_NOT_FINITE, _PRESSURE, _STROKE = 1, 2, 3  # simulator.DIVERGENCE_REASONS


def block_layout(keys: list, width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group members by ``keys`` (equal keys may share a block) into blocks of <= ``width``.

    Returns (order, starts, widths): member ``order[c]`` sits in column c of the
    structure-of-arrays; block k is columns starts[k] .. starts[k] + widths[k] - 1. A group of
    g members is split into ceil(g / width) blocks of nearly equal size, so a small batch gets
    narrow blocks.
    """
    groups: dict = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    order: list[int] = []
    starts, widths = [], []
    for members in groups.values():
        n_blocks = -(-len(members) // width)
        base, extra = divmod(len(members), n_blocks)
        taken = 0
        for k in range(n_blocks):
            w = base + (1 if k < extra else 0)
            starts.append(len(order))
            widths.append(w)
            order.extend(members[taken : taken + w])
            taken += w
    return np.array(order, np.int64), np.array(starts, np.int64), np.array(widths, np.int64)


@nb.njit(cache=True, inline="always")
def _divergence(x0, x1, x2, x3, x4, x5, u, lo, hi, x_lo, x_hi):
    """simulator's divergence test as selects: 0, or the first reason that holds."""
    finite = (
        math.isfinite(x0)
        & math.isfinite(x1)
        & math.isfinite(x2)
        & math.isfinite(x3)
        & math.isfinite(x4)
        & math.isfinite(x5)
        & math.isfinite(u)
    )
    pressure = (lo <= x2) & (x2 <= hi) & (lo <= x3) & (x3 <= hi)
    stroke = (x_lo < x0) & (x0 < x_hi)
    return (
        0
        if finite & pressure & stroke
        else (_NOT_FINITE if not finite else (_PRESSURE if not pressure else _STROKE))
    )


@nb.njit(cache=True, inline="always")
def _apply(n, col, N, lane, X, ACT, ACC, LINE, slot, delay, xd0, demand, dem, cmd, app):
    """Clip the demand, pass it through the delay line, accumulate the metrics."""
    u_max = ACT[col]
    u = min(max(demand, -u_max), u_max)
    old = LINE[slot * N + col]  # the command of step n - delay (0 before the first)
    LINE[slot * N + col] = u
    applied = u if delay == 0 else old
    e = X[col] - xd0
    metrics.accumulate_lane(ACC, col, N, e, u, demand, u_max, applied)
    dem[lane] = demand
    cmd[lane] = u
    app[lane] = applied


@nb.njit(cache=True, inline="always")
def _load(X, col, N):
    return (
        X[col],
        X[N + col],
        X[2 * N + col],
        X[3 * N + col],
        X[4 * N + col],
        X[5 * N + col],
    )


@nb.njit(cache=True, inline="always")
def _store(K, i, lane, w, k):
    base = 6 * i * w + lane
    K[base] = k[0]
    K[base + w] = k[1]
    K[base + 2 * w] = k[2]
    K[base + 3 * w] = k[3]
    K[base + 4 * w] = k[4]
    K[base + 5 * w] = k[5]


@nb.njit(cache=True, inline="always")
def _stage_k(K, i, lane, w):
    base = 6 * i * w + lane
    return (
        K[base],
        K[base + w],
        K[base + 2 * w],
        K[base + 3 * w],
        K[base + 4 * w],
        K[base + 5 * w],
    )


@nb.njit(cache=True, inline="always")
def _rhs(xi, col, N, lane, app, f, P, ACT):
    return loop_rhs(
        xi[0], xi[1], xi[2], xi[3], xi[4], xi[5],
        app[lane], f, lane_plant(P, col, N), ACT[N + col], ACT[2 * N + col],
    )  # fmt: skip


@nb.njit(cache=True, error_model="numpy")
def _run_block(
    c0, w, N, cid, ref, dist, dt, n_steps, mp, delay, traced, a, b, c,
    X, G, S, P, ACT, SEN, SEEDS, VEL, ACC, LINE, REASON, STEP, ROWS, trace_every, TRACE, n0, n1,
):  # fmt: skip
    """Steps n0 .. n1 - 1 of block columns c0 .. c0 + w - 1 (resumable, like the scalar
    kernel's ``_run_member``; a stopped member's state stays as it was when it stopped)."""
    ns = b.shape[0]
    K = np.empty(6 * ns * w)  # the stages' derivatives, lane-minor
    out = np.empty(6 * w)
    dem = np.empty(w)
    cmd = np.empty(w)
    app = np.empty(w)
    y2s = np.empty(w)
    lo = np.empty(w)
    hi = np.empty(w)
    x_lo = np.empty(w)
    x_hi = np.empty(w)
    for lane in range(w):
        p = lane_plant(P, c0 + lane, N)
        lo[lane] = p.return_pressure - (p.supply_pressure - p.return_pressure)
        hi[lane] = p.supply_pressure + (p.supply_pressure - p.return_pressure)
        x_lo[lane] = -p.volume_1 / p.piston_area
        x_hi[lane] = p.volume_2 / p.piston_area
    h_a = dt * a
    h_b = dt * b
    running = 0
    for lane in range(w):
        running += 1 if REASON[c0 + lane] == 0 else 0
    if running == 0:
        return
    for n in range(n0, min(n1, n_steps)):
        t = n * dt
        xd0, xd1, xd2, xd3 = reference(t, ref[0], ref[1], ref[2])
        slot = n % delay if delay > 0 else 0

        # 1. measure, control, clip, delay, accumulate
        if cid == abca.ID:
            for lane in range(w):
                col = c0 + lane
                y1, y2, y3, y4 = measure_lane(n, X, SEN, SEEDS, VEL, col, N, dt)
                demand = abca.control_lane(
                    t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, G, S, col, N, mp, dt, ACT[col]
                )
                _apply(n, col, N, lane, X, ACT, ACC, LINE, slot, delay, xd0, demand, dem, cmd, app)
                y2s[lane] = y2
        elif cid == bsmca.ID:
            for lane in range(w):
                col = c0 + lane
                y1, y2, y3, y4 = measure_lane(n, X, SEN, SEEDS, VEL, col, N, dt)
                demand = bsmca.control_lane(
                    t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, G, S, col, N, mp, dt, ACT[col]
                )
                _apply(n, col, N, lane, X, ACT, ACC, LINE, slot, delay, xd0, demand, dem, cmd, app)
                y2s[lane] = y2
        elif cid == pid.ID:
            for lane in range(w):
                col = c0 + lane
                y1, y2, y3, y4 = measure_lane(n, X, SEN, SEEDS, VEL, col, N, dt)
                demand = pid.control_lane(
                    t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, G, S, col, N, mp, dt, ACT[col]
                )
                _apply(n, col, N, lane, X, ACT, ACC, LINE, slot, delay, xd0, demand, dem, cmd, app)
                y2s[lane] = y2
        else:
            for lane in range(w):
                col = c0 + lane
                y1, y2, y3, y4 = measure_lane(n, X, SEN, SEEDS, VEL, col, N, dt)
                demand = openloop.control_lane(
                    t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, G, S, col, N, mp, dt, ACT[col]
                )
                _apply(n, col, N, lane, X, ACT, ACC, LINE, slot, delay, xd0, demand, dem, cmd, app)
                y2s[lane] = y2

        if trace_every > 0 and n % trace_every == 0:
            f_t = disturbance(t, dist)
            for lane in range(w):
                col = c0 + lane
                if REASON[col] == 0 and ROWS[col] < TRACE.shape[1]:
                    row = TRACE[col, ROWS[col]]
                    row[0] = t
                    row[1] = xd0
                    row[2] = X[col]
                    row[3] = X[col] - xd0
                    row[4] = cmd[lane]
                    row[5] = f_t
                    row[6] = X[2 * N + col]
                    row[7] = X[3 * N + col]
                    row[8] = dem[lane]
                    row[9] = app[lane]
                    row[10] = app[lane] if ACT[N + col] == 0.0 else X[4 * N + col]
                    row[11] = y2s[lane]
                    for j in range(traced):
                        row[_N_BASE_TRACE + j] = S[j * N + col]
                    ROWS[col] += 1

        # 2. one lane loop per Runge-Kutta stage, as integrators.rk_step forms them
        f = disturbance(t + c[0] * dt, dist)
        for lane in range(w):
            x = _load(X, c0 + lane, N)
            k = _rhs(x, c0 + lane, N, lane, app, f, P, ACT)
            _store(K, 0, lane, w, k)
            _store(out, 0, lane, w, _shift(x, k, h_b[0]))
        if ns > 1:
            f = f if c[1] == c[0] else disturbance(t + c[1] * dt, dist)
            for lane in range(w):
                x = _load(X, c0 + lane, N)
                k = _rhs(
                    _shift(x, _stage_k(K, 0, lane, w), h_a[1, 0]),
                    c0 + lane,
                    N,
                    lane,
                    app,
                    f,
                    P,
                    ACT,
                )
                _store(K, 1, lane, w, k)
                _store(out, 0, lane, w, _shift(_stage_k(out, 0, lane, w), k, h_b[1]))
        if ns > 2:
            f = f if c[2] == c[1] else disturbance(t + c[2] * dt, dist)
            for lane in range(w):
                x = _load(X, c0 + lane, N)
                xi = _shift(
                    _shift(x, _stage_k(K, 0, lane, w), h_a[2, 0]),
                    _stage_k(K, 1, lane, w),
                    h_a[2, 1],
                )
                k = _rhs(xi, c0 + lane, N, lane, app, f, P, ACT)
                _store(K, 2, lane, w, k)
                _store(out, 0, lane, w, _shift(_stage_k(out, 0, lane, w), k, h_b[2]))
        if ns > 3:
            f = f if c[3] == c[2] else disturbance(t + c[3] * dt, dist)
            for lane in range(w):
                x = _load(X, c0 + lane, N)
                xi = _shift(
                    _shift(x, _stage_k(K, 0, lane, w), h_a[3, 0]),
                    _stage_k(K, 1, lane, w),
                    h_a[3, 1],
                )
                xi = _shift(xi, _stage_k(K, 2, lane, w), h_a[3, 2])
                k = _rhs(xi, c0 + lane, N, lane, app, f, P, ACT)
                _store(out, 0, lane, w, _shift(_stage_k(out, 0, lane, w), k, h_b[3]))

        # 3. take the step; a member that leaves the valid region stops where it is
        running = 0
        for lane in range(w):
            col = c0 + lane
            active = REASON[col] == 0
            xn = _stage_k(out, 0, lane, w)
            reason = _divergence(
                xn[0],
                xn[1],
                xn[2],
                xn[3],
                xn[4],
                xn[5],
                cmd[lane],
                lo[lane],
                hi[lane],
                x_lo[lane],
                x_hi[lane],
            )
            x = _load(X, col, N)
            X[col] = xn[0] if active else x[0]
            X[N + col] = xn[1] if active else x[1]
            X[2 * N + col] = xn[2] if active else x[2]
            X[3 * N + col] = xn[3] if active else x[3]
            X[4 * N + col] = xn[4] if active else x[4]
            X[5 * N + col] = xn[5] if active else x[5]
            REASON[col] = reason if active else REASON[col]
            STEP[col] = n if active and reason != 0 else STEP[col]
            running += 1 if active and reason == 0 else 0
        if running == 0:
            break


@nb.njit(cache=True, parallel=True)
def run_blocks(
    starts, widths, cid, ref, dist, dt, n_steps, model, delay, traced, a, b, c,
    X, G, S, P, ACT, SEN, SEEDS, VEL, ACC, LINE, REASON, STEP, ROWS, trace_every, TRACE, n0, n1,
):  # fmt: skip
    """Steps n0 .. n1 - 1 of every block, the blocks in parallel over the cores."""
    N = REASON.shape[0]
    for k in nb.prange(starts.shape[0]):
        if n0 < n_steps[k]:
            _run_block(
                starts[k], widths[k], N, cid[k], ref[k], dist[k], dt[k], n_steps[k], model[k],
                delay[k], traced[k], a, b, c, X, G, S, P, ACT, SEN, SEEDS, VEL, ACC, LINE,
                REASON, STEP, ROWS, trace_every, TRACE, n0, n1,
            )  # fmt: skip
