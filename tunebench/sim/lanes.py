"""The lane kernel: a block of W closed loops that share a scenario, stepped together.

A block's members differ in their gains, controller state, true plant, actuator and sensor
levels and noise streams, and share the controller, the reference, the disturbance, dt, the
number of steps, the controllers' believed model, the delay and the branches of the loop
(instant valve or spool, velocity estimate, which noise is on, sensors that read the true
state). Per step the block computes the shared signals once (x_d and its derivatives, f at
the Runge-Kutta nodes), then runs short loops over its W lanes: measure (a copy of the state
when the sensors read it as it is); the model's friction shape; control, clip, delay (none at
delay 0) and accumulate the metrics; per Runge-Kutta stage, form the stage's state (stage 0
reads the state itself), the friction shape, the derivatives; then take the step or stop a
diverged member.

A block is one flat array (:data:`R_X` ... :data:`R_LINE`: row r of lane j at r W + j, W a
compile-time constant, the length of the ``lanes`` tuple), so a lane loop reads consecutive
members (vector loads) and the compiler sees constant distances between the rows, no alias
checks. The shared functions get that one array and column offsets (the controllers' gains
at ``R_G W + j``, state at ``R_S W + j``; the sensors' state, sensor and filter rows), never
views of it: two views are two pointers the compiler cannot prove apart, and that kept
ABCA's control loop scalar (measured: fast ABCA 43.6 -> 30.9 ns per member-step, one thread,
when the views went). The physics is not copied here: each lane calls the same compiled
functions as the scalar kernel (plant.py, actuator.py, sensors.py, the controllers'
``control_lane``, metrics.py), inlined (``inline="always"``) so that they vectorise and take
this module's ``error_model="numpy"`` (the default "python" model's zero-division checks keep
a loop scalar). Where a member's data decides, the shared functions use selects, not branches
(``&`` on booleans: Python's ``and`` is a branch). libm's arctangent is a call no loop around
it vectorises past, so in exact mode the friction shape S_f gets loops of its own
(``plant_rhs_given_friction``, ``control_lane(..., sf)``); fast mode's arctangent is
straight-line code and runs in the stage's loop.

Two kernels come from the one body (:func:`_block`):

- exact: the arithmetic as written, in the scalar kernel's order, libm's functions: every
  member's numbers are bit for bit those of ``simulate_batch(..., mode="scalar")``, the
  member-per-thread kernel (tests/test_lanes.py);
- fast: blocks of :data:`W_FAST` lanes; :mod:`tunebench.model.vecmath`'s functions for the
  friction shape and the noise (no libm call: they vectorise), one division per plant stage
  (the shared functions' ``fast=`` branches) and fused multiply-adds (fastmath "contract"
  only), within 1e-9 relative of exact.

In both, member i of a batch is the single run i bit for bit: a block of lanes and a run of
one lane do the same operations on each member.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tunebench.controllers import REGISTRY, abca, bsmca, openloop, pid
from tunebench.model.actuator import loop_rhs_given_friction
from tunebench.model.integrators import _shift
from tunebench.model.plant import N_PLANT, friction_shape, lane_plant
from tunebench.model.sensors import (
    N_SLOTS,
    NOISE_STD,
    P_NOISE_STD,
    POSITION,
    PRESSURE_1,
    PRESSURE_2,
    VELOCITY,
    measure_given_noise,
    reads_true_state,
)
from tunebench.model.signals import disturbance, gaussian, gaussian_fast, reference
from tunebench.model.vecmath import fmax, fmin
from tunebench.sim import metrics

__all__ = ["W_EXACT", "W_FAST", "block_layout", "run", "run_blocks_exact", "run_blocks_fast"]

W_EXACT = 8  # lanes per block in exact mode: 8 doubles are two 256-bit vectors
# Fast mode's blocks are twice as wide: a block's step is a chain of dependent divisions and
# square roots, and 16 lanes keep twice as many of them in flight (measured, one thread, 1024
# perturbed gain sets: PID 3.9 against 4.6 ms per loop, ABCA 6.8 against 7.4; exact mode, whose
# libm calls run lane by lane, gains nothing from 16: 6.3 / 10.8 ms either way).
W_FAST = 16
_N_BASE_TRACE = 12  # trace columns before the controller's state (simulator.TRACE_COLUMNS)
_NOT_FINITE, _PRESSURE, _STROKE = 1, 2, 3  # simulator.DIVERGENCE_REASONS
STATE_SIZE = 6  # simulator.STATE_SIZE


def block_layout(keys: list, width: int) -> list[tuple[int, list[list[int]]]]:
    """Group members by ``keys`` (equal keys may share a block) into blocks of lanes.

    Returns [(block width, [[member index per lane] per block])] for widths ``width`` and 1:
    each group fills blocks of ``width`` lanes; what is left, r members, runs in one more
    block of ``width`` lanes (the spare lanes -1, padding) if r > width / 2, else in r blocks
    of one lane, so that a small batch costs what a single run costs.
    """
    groups: dict = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    wide: list[list[int]] = []
    narrow: list[list[int]] = []
    for members in groups.values():
        full = len(members) // width * width
        wide.extend(members[j : j + width] for j in range(0, full, width))
        rest = members[full:]
        if 2 * len(rest) > width:
            wide.append(rest + [-1] * (width - len(rest)))
        else:
            narrow.extend([m] for m in rest)
    return [(w, blocks) for w, blocks in ((width, wide), (1, narrow)) if blocks]


# Columns of the signal table: what every block of one scenario shares at a step, computed once
# per scenario and window of steps (not once per block): x_d and its three derivatives, f at the
# control instant (for the trace) and f at the Runge-Kutta nodes t + c_i dt.
SIG_XD = 0
SIG_F = 4
SIG_F_STAGE = 5
N_SIG = SIG_F_STAGE + 4
SIGNAL_WINDOW = 4096  # steps per table (the tables of a call: scenarios x window x N_SIG)


@nb.njit(cache=True)
def signal_table(ref, dist, dt, c, n0, out):
    """Fill ``out`` (steps, N_SIG) with the shared signals of steps n0, n0 + 1, ...: the same
    calls, in the same order, as the scalar kernel makes (reference, and the disturbance once
    per distinct node, as integrators.rk_step), so the numbers are the same bit for bit."""
    ns = c.shape[0]
    for j in range(out.shape[0]):
        t = (n0 + j) * dt
        xd0, xd1, xd2, xd3 = reference(t, ref[0], ref[1], ref[2])
        out[j, SIG_XD] = xd0
        out[j, SIG_XD + 1] = xd1
        out[j, SIG_XD + 2] = xd2
        out[j, SIG_XD + 3] = xd3
        out[j, SIG_F] = disturbance(t, dist)
        f = disturbance(t + c[0] * dt, dist)
        out[j, SIG_F_STAGE] = f
        for i in range(1, ns):
            f = f if c[i] == c[i - 1] else disturbance(t + c[i] * dt, dist)
            out[j, SIG_F_STAGE + i] = f


@nb.njit(cache=True, parallel=True)
def noise_table(seeds, on, n0, fast, out):
    """Fill ``out`` (streams, 3, steps) with the standard normal samples of steps n0, n0 + 1, ...
    of each member's three noise streams (``seeds`` (streams, 3): position, p1, p2; ``on``
    (streams, 2): position noise, pressure noise; a stream that is off stays 0).

    The noise of a stream is a pure function of its seed and the step (signals.gaussian), and
    the members of a tuning batch share their scenarios' streams (every gain set meets the same
    sensor): drawn once per stream, not once per member, with the same calls as the scalar
    kernel makes (libm's log and cos), or in fast mode with :func:`signals.gaussian_fast`,
    whose loop over the steps vectorises.
    """
    steps = out.shape[2]
    for i in nb.prange(seeds.shape[0]):
        for ch in range(3):
            if on[i, 0 if ch == POSITION else 1]:
                seed = seeds[i, ch]
                row = out[i, ch]
                if fast:
                    for j in range(steps):
                        row[j] = gaussian_fast(seed, n0 + j)
                else:
                    for j in range(steps):
                        row[j] = gaussian(seed, n0 + j)
            else:
                out[i, ch, :] = 0.0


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


# Rows of a block's one flat array (row j of lane l at j * W + l): the state and everything
# the lane loops read or write, so that the compiler sees one array with constant distances
# between rows (W is a compile-time constant) and needs no alias checks to vectorise.
G_ROWS = max(c.width() for c in REGISTRY.values())
S_ROWS = max(1, *(c.state_size for c in REGISTRY.values()))
R_X = 0  # x_p, x_p', p1, p2, x_v, x_v'
R_S = R_X + STATE_SIZE  # the controller's state
R_G = R_S + S_ROWS  # the gains
R_P = R_G + G_ROWS  # the true plant, PLANT_DTYPE fields
R_ACT = R_P + N_PLANT  # u_max, omega, zeta, delay
R_SEN = R_ACT + 4  # the sensor row
R_VEL = R_SEN + N_SLOTS  # the velocity estimator's state
R_ACC = R_VEL + 2  # the metrics' accumulators
R_K = R_ACC + metrics.N_ACC  # the Runge-Kutta stages' derivatives, 6 rows per stage
R_OUT = R_K + 6 * 4  # the state after the step
R_Y = R_OUT + STATE_SIZE  # y1 .. y4 measured
R_DEM = R_Y + 4  # the demand, the command (clipped), the applied input
R_LIM = R_DEM + 3  # lo, hi (chamber pressures), x_lo, x_hi (stroke)
R_XI = R_LIM + 4  # a stage's state
R_SF = R_XI + STATE_SIZE  # the friction shape S_f at the stage's velocity
R_SFY = R_SF + 1  # the model's S_f at the measured velocity (ABCA, BSMCA)
R_NOISE = R_SFY + 1  # the step's standard normal samples: position, p1, p2
R_REASON = R_NOISE + 3  # why the member stopped (0: running), and at which step
R_LINE = R_REASON + 2  # the delay line, as many rows as the longest delay (at least one)


@nb.njit(cache=True, inline="always")
def _clip(lane, W, B, demand):
    """Clip the demand to the command limit."""
    u_max = B[R_ACT * W + lane]
    B[R_DEM * W + lane] = demand
    B[(R_DEM + 1) * W + lane] = fmin(fmax(demand, -u_max), u_max)


@nb.njit(cache=True, inline="always")
def _delay_and_accumulate(B, W, slot, delay, xd0):
    """Pass the commands through the delay line (in a loop of its own: its row, picked by
    the step, is no compile-time distance from the others), then accumulate the metrics."""
    if delay == 0:  # the block's members share the delay: applied is the command
        for lane in range(W):
            B[(R_DEM + 2) * W + lane] = B[(R_DEM + 1) * W + lane]
    else:
        for lane in range(W):
            u = B[(R_DEM + 1) * W + lane]
            at = (R_LINE + slot) * W + lane
            B[(R_DEM + 2) * W + lane] = B[at]  # the command of step n - delay (0 before)
            B[at] = u
    for lane in range(W):
        e = B[R_X * W + lane] - xd0
        demand = B[R_DEM * W + lane]
        u = B[(R_DEM + 1) * W + lane]
        applied = B[(R_DEM + 2) * W + lane]
        u_max = B[R_ACT * W + lane]
        metrics.accumulate_lane(B, R_ACC * W + lane, W, e, u, demand, u_max, applied)


@nb.njit(cache=True, inline="always")
def _get6(B, row, lane, W):
    at = row * W + lane
    return (
        B[at],
        B[at + W],
        B[at + 2 * W],
        B[at + 3 * W],
        B[at + 4 * W],
        B[at + 5 * W],
    )


@nb.njit(cache=True, inline="always")
def _put6(B, row, lane, W, v):
    at = row * W + lane
    B[at] = v[0]
    B[at + W] = v[1]
    B[at + 2 * W] = v[2]
    B[at + 3 * W] = v[3]
    B[at + 4 * W] = v[4]
    B[at + 5 * W] = v[5]


@nb.njit(cache=True, inline="always")
def _stage(B, W, i, xi_row, f, h_b, fast, given_sf):
    """Stage i of the step from the stage state (row ``xi_row``: R_X for stage 0, else
    R_XI): the friction shape in a loop of its own (the arctangent is a libm call), then the
    derivatives, added into the step's sum (row R_OUT) with weight h_b[i] as
    integrators.rk_step does. In fast mode the arctangent vectorises: one loop.

    ``given_sf`` (a literal): the friction shape at the stage's velocity is already in row
    R_SFY, and is read from there instead of computed again (see :func:`_same_friction`)."""
    if not fast and not given_sf:
        for lane in range(W):
            p = lane_plant(B, R_P * W + lane, W)
            B[R_SF * W + lane] = friction_shape(B[(xi_row + 1) * W + lane], p.friction_slope)
    sf_row = R_SFY if given_sf else R_SF
    base = R_X if i == 0 else R_OUT
    h = h_b[i]  # a scalar: a load from another array in the loop would need alias checks
    for lane in range(W):
        xi = _get6(B, xi_row, lane, W)
        p = lane_plant(B, R_P * W + lane, W)
        if fast and not given_sf:
            sf = friction_shape(xi[1], p.friction_slope, True)
        else:
            sf = B[sf_row * W + lane]
        k = loop_rhs_given_friction(
            xi[0], xi[1], xi[2], xi[3], xi[4], xi[5], B[(R_DEM + 2) * W + lane], f, p,
            B[(R_ACT + 1) * W + lane], B[(R_ACT + 2) * W + lane], sf, fast,
        )  # fmt: skip
        _put6(B, R_K + 6 * i, lane, W, k)
        _put6(B, R_OUT, lane, W, _shift(_get6(B, base, lane, W), k, h))


@nb.njit(cache=True, inline="always")
def _same_friction(B, W, cid, true_state, mp):
    """Whether stage 0 may read the friction shape the controller's model computed (row
    R_SFY, S_f(y2) with the model's slope) instead of computing S_f(x2) with the member's
    own: ABCA and BSMCA compute it, their sensors read the true state (y2 is x2, copied) and
    every lane's true plant has the model's friction slope. Then both are the same function
    of the same two numbers, so the same double bit for bit (the paper's scenarios: one
    arctangent of five a step saved for ABCA)."""
    if not true_state or not (cid == abca.ID or cid == bsmca.ID):
        return False
    same = True
    for lane in range(W):
        same = same & (lane_plant(B, R_P * W + lane, W).friction_slope == mp.friction_slope)
    return same


@nb.njit(cache=True, inline="always")
def _control(cid, t, lane, W, B, xd0, xd1, xd2, xd3, mp, dt, fast):
    """The controller's demand for one lane: gain j at row R_G + j, state j at R_S + j of the
    block's one array (passed as both the gains and the state: no aliasing to rule out)."""
    y = R_Y * W + lane
    y1, y2, y3, y4 = B[y], B[y + W], B[y + 2 * W], B[y + 3 * W]
    u_max = B[R_ACT * W + lane]
    sf = B[R_SFY * W + lane]
    g, s = R_G * W + lane, R_S * W + lane
    if cid == abca.ID:
        return abca.control_lane(
            t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, B, B, g, s, W, mp, dt, u_max, sf, fast
        )
    if cid == bsmca.ID:
        return bsmca.control_lane(
            t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, B, B, g, s, W, mp, dt, u_max, sf, fast
        )
    if cid == pid.ID:
        return pid.control_lane(
            t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, B, B, g, s, W, mp, dt, u_max, sf, fast
        )
    return openloop.control_lane(
        t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, B, B, g, s, W, mp, dt, u_max, sf, fast
    )


@nb.njit(cache=True, inline="always")
def _block(
    lanes, fast, cid, sig, dt, n_steps, model, delay, true_state, traced, a, b, c, B, noise,
    noise_of, trace_every, trace, rows, n0, n1,
):  # fmt: skip
    """Steps n0 .. n1 - 1 of one block of W lanes (resumable, like the scalar kernel's
    ``_run_member``; a stopped member's state stays as it was when it stopped). ``lanes`` is a
    tuple of W zeros: its length, part of its type, makes W a compile-time constant.
    ``sig``: the block's :func:`signal_table` rows for steps n0 .. n1 - 1; lane j's noise
    samples are ``noise[noise_of[j]]`` (:func:`noise_table`, steps n0 .. n1 - 1);
    ``true_state``: the members' sensors read the true state (sensors.reads_true_state)."""
    W = len(lanes)
    mp = lane_plant(model, 0, 1)  # the believed plant as a value (no loads in the loops)
    ns = b.shape[0]
    h_a = dt * a
    h_b = dt * b
    running = 0
    for lane in range(W):
        running += 1 if B[R_REASON * W + lane] == 0.0 else 0
    if running == 0:
        return
    # the block's members share which noise is on (lanes._block_keys); lane 0 is a real member
    position_noise = B[(R_SEN + NOISE_STD) * W] > 0.0
    pressure_noise = B[(R_SEN + P_NOISE_STD) * W] > 0.0
    same_friction = _same_friction(B, W, cid, true_state, mp)
    for n in range(n0, min(n1, n_steps)):
        t = n * dt
        k = n - n0  # the row of this step in the call's tables (index them whole: a row view
        # would cost a reference count in and out at every step)
        xd0, xd1, xd2, xd3 = (
            sig[k, SIG_XD],
            sig[k, SIG_XD + 1],
            sig[k, SIG_XD + 2],
            sig[k, SIG_XD + 3],
        )
        slot = n % delay if delay > 0 else 0

        # 1. measure; control, clip, delay, accumulate
        if true_state:  # what measure_given_noise returns for such sensors: rows R_X .. + 3
            for j in range(4 * W):  # one run of 4 W doubles (row by row, lane by lane)
                B[R_Y * W + j] = B[R_X * W + j]
        else:
            if position_noise or pressure_noise:  # this step's samples of the lanes' streams
                for lane in range(W):
                    src = noise_of[lane]
                    B[R_NOISE * W + lane] = noise[src, POSITION, k]
                    B[(R_NOISE + 1) * W + lane] = noise[src, PRESSURE_1, k]
                    B[(R_NOISE + 2) * W + lane] = noise[src, PRESSURE_2, k]
            for lane in range(W):
                at = R_NOISE * W + lane
                y1, y2, y3, y4 = measure_given_noise(
                    n, B, R_X * W + lane, B, R_SEN * W + lane, B, R_VEL * W + lane, W, dt,
                    B[at], B[at + W], B[at + 2 * W],
                )  # fmt: skip
                y = R_Y * W + lane
                B[y] = y1
                B[y + W] = y2
                B[y + 2 * W] = y3
                B[y + 3 * W] = y4
        if cid == abca.ID or cid == bsmca.ID:  # the model's S_f(y2), in a loop of its own
            slope = mp.friction_slope
            for lane in range(W):
                y2 = B[(R_Y + 1) * W + lane]
                B[R_SFY * W + lane] = friction_shape(y2, slope, fast)
        if cid == abca.ID:
            for lane in range(W):
                demand = _control(abca.ID, t, lane, W, B, xd0, xd1, xd2, xd3, mp, dt, fast)
                _clip(lane, W, B, demand)
        elif cid == bsmca.ID:
            for lane in range(W):
                demand = _control(bsmca.ID, t, lane, W, B, xd0, xd1, xd2, xd3, mp, dt, fast)
                _clip(lane, W, B, demand)
        elif cid == pid.ID:
            for lane in range(W):
                demand = _control(pid.ID, t, lane, W, B, xd0, xd1, xd2, xd3, mp, dt, fast)
                _clip(lane, W, B, demand)
        else:
            for lane in range(W):
                demand = _control(openloop.ID, t, lane, W, B, xd0, xd1, xd2, xd3, mp, dt, fast)
                _clip(lane, W, B, demand)

        _delay_and_accumulate(B, W, slot, delay, xd0)

        if trace_every > 0 and n % trace_every == 0:
            f_t = sig[k, SIG_F]
            for lane in range(W):
                if B[R_REASON * W + lane] == 0.0 and rows[lane] < trace.shape[1]:
                    row = trace[lane, rows[lane]]
                    x = _get6(B, R_X, lane, W)
                    row[0] = t
                    row[1] = xd0
                    row[2] = x[0]
                    row[3] = x[0] - xd0
                    row[4] = B[(R_DEM + 1) * W + lane]
                    row[5] = f_t
                    row[6] = x[2]
                    row[7] = x[3]
                    row[8] = B[R_DEM * W + lane]
                    row[9] = B[(R_DEM + 2) * W + lane]
                    row[10] = row[9] if B[(R_ACT + 1) * W + lane] == 0.0 else x[4]
                    row[11] = B[(R_Y + 1) * W + lane]
                    for j in range(traced):
                        row[_N_BASE_TRACE + j] = B[(R_S + j) * W + lane]
                    rows[lane] += 1

        # 2. the Runge-Kutta stages, their states formed as integrators.rk_step forms them
        if same_friction:  # two copies of the stage, each with its literal
            _stage(B, W, 0, R_X, sig[k, SIG_F_STAGE], h_b, fast, True)
        else:
            _stage(B, W, 0, R_X, sig[k, SIG_F_STAGE], h_b, fast, False)
        if ns > 1:
            h10 = h_a[1, 0]
            for lane in range(W):
                x = _get6(B, R_X, lane, W)
                _put6(B, R_XI, lane, W, _shift(x, _get6(B, R_K, lane, W), h10))
            _stage(B, W, 1, R_XI, sig[k, SIG_F_STAGE + 1], h_b, fast, False)
        if ns > 2:
            h20, h21 = h_a[2, 0], h_a[2, 1]
            for lane in range(W):
                xi = _shift(_get6(B, R_X, lane, W), _get6(B, R_K, lane, W), h20)
                xi = _shift(xi, _get6(B, R_K + 6, lane, W), h21)
                _put6(B, R_XI, lane, W, xi)
            _stage(B, W, 2, R_XI, sig[k, SIG_F_STAGE + 2], h_b, fast, False)
        if ns > 3:
            h30, h31, h32 = h_a[3, 0], h_a[3, 1], h_a[3, 2]
            for lane in range(W):
                xi = _shift(_get6(B, R_X, lane, W), _get6(B, R_K, lane, W), h30)
                xi = _shift(xi, _get6(B, R_K + 6, lane, W), h31)
                xi = _shift(xi, _get6(B, R_K + 12, lane, W), h32)
                _put6(B, R_XI, lane, W, xi)
            _stage(B, W, 3, R_XI, sig[k, SIG_F_STAGE + 3], h_b, fast, False)

        # 3. take the step; a member that leaves the valid region stops where it is
        running = 0
        for lane in range(W):
            active = B[R_REASON * W + lane] == 0.0
            xn = _get6(B, R_OUT, lane, W)
            lim = R_LIM * W + lane
            reason = _divergence(
                xn[0], xn[1], xn[2], xn[3], xn[4], xn[5], B[(R_DEM + 1) * W + lane],
                B[lim], B[lim + W], B[lim + 2 * W], B[lim + 3 * W],
            )  # fmt: skip
            x = _get6(B, R_X, lane, W)
            _put6(
                B, R_X, lane, W,
                (
                    xn[0] if active else x[0],
                    xn[1] if active else x[1],
                    xn[2] if active else x[2],
                    xn[3] if active else x[3],
                    xn[4] if active else x[4],
                    xn[5] if active else x[5],
                ),
            )  # fmt: skip
            stops = active & (reason != 0)
            B[R_REASON * W + lane] = float(reason) if active else B[R_REASON * W + lane]
            B[(R_REASON + 1) * W + lane] = n if stops else B[(R_REASON + 1) * W + lane]
            running += 1 if active & (reason == 0) else 0
        if running == 0:
            break


# The two modes are two compiled kernels from the one body above: ``fast`` is a constant in
# each, so the compiler drops the other arithmetic; fast mode also lets it fuse a * b + c into
# one FMA (fastmath "contract", nothing else of fastmath).
@nb.njit(cache=True, error_model="numpy")
def _run_block_exact(
    lanes, cid, sig, dt, n_steps, model, delay, true_state, traced, a, b, c, B, noise,
    noise_of, trace_every, trace, rows, n0, n1,
):  # fmt: skip
    _block(
        lanes, False, cid, sig, dt, n_steps, model, delay, true_state, traced, a, b, c, B,
        noise, noise_of, trace_every, trace, rows, n0, n1,
    )  # fmt: skip


@nb.njit(cache=True, error_model="numpy", fastmath={"contract"})
def _run_block_fast(
    lanes, cid, sig, dt, n_steps, model, delay, true_state, traced, a, b, c, B, noise,
    noise_of, trace_every, trace, rows, n0, n1,
):  # fmt: skip
    _block(
        lanes, True, cid, sig, dt, n_steps, model, delay, true_state, traced, a, b, c, B,
        noise, noise_of, trace_every, trace, rows, n0, n1,
    )  # fmt: skip


@nb.njit(cache=True, parallel=True)
def run_blocks_exact(
    lanes, cid, tables, table_of, dt, n_steps, model, delay, true_state, traced, a, b, c, B,
    noise, noise_of, trace_every, trace, rows, n0, n1,
):  # fmt: skip
    """Steps n0 .. n1 - 1 of every block of width W = len(lanes) (one row of ``B``,
    ``seeds``, ``trace``, ``rows`` each), the blocks in parallel over the cores; block k reads
    the signal table ``tables[table_of[k]]`` (steps n0 .. n1 - 1), lane j of block k the noise
    ``noise[noise_of[k, j]]`` (:func:`noise_table`)."""
    for k in nb.prange(B.shape[0]):
        if n0 < n_steps[k]:
            _run_block_exact(
                lanes, cid[k], tables[table_of[k]], dt[k], n_steps[k], model[k], delay[k],
                true_state[k], traced[k], a, b, c, B[k], noise, noise_of[k], trace_every,
                trace[k], rows[k], n0, n1,
            )  # fmt: skip


@nb.njit(cache=True, parallel=True)
def run_blocks_fast(
    lanes, cid, tables, table_of, dt, n_steps, model, delay, true_state, traced, a, b, c, B,
    noise, noise_of, trace_every, trace, rows, n0, n1,
):  # fmt: skip
    """:func:`run_blocks_exact` in fast mode."""
    for k in nb.prange(B.shape[0]):
        if n0 < n_steps[k]:
            _run_block_fast(
                lanes, cid[k], tables[table_of[k]], dt[k], n_steps[k], model[k], delay[k],
                true_state[k], traced[k], a, b, c, B[k], noise, noise_of[k], trace_every,
                trace[k], rows[k], n0, n1,
            )  # fmt: skip


def _block_keys(cid, ref, dist, dt, n_steps, model, act, sensor, true_state) -> list[tuple]:
    """What a block's members must share: the controller, the signals, dt, the number of
    steps, the believed model, the delay and the loop's branches (instant valve or spool,
    velocity estimate, position and pressure noise on, sensors that read the true state)."""
    return [
        (
            cid[i],
            ref[i].tobytes(),
            dist[i].tobytes(),
            dt[i],
            n_steps[i],
            model[i].tobytes(),
            act[i, 3],
            act[i, 1] == 0.0,
            sensor[i, VELOCITY],
            sensor[i, NOISE_STD] > 0.0,
            sensor[i, P_NOISE_STD] > 0.0,
            true_state[i],
        )
        for i in range(cid.shape[0])
    ]


def _signal_sources(ref, dist, dt) -> tuple[list[tuple], np.ndarray]:
    """The distinct (reference, disturbance, dt) of the blocks, and which one each block has."""
    index: dict = {}
    table_of = np.array(
        [
            index.setdefault((r.tobytes(), d.tobytes(), h), len(index))
            for r, d, h in zip(ref, dist, dt, strict=True)
        ],
        dtype=np.int64,
    )
    _, first = np.unique(table_of, return_index=True)
    return [(ref[k], dist[k], dt[k]) for k in first], table_of


def _noise_sources(seeds, sensor) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """The distinct noise streams of the blocks' lanes (``seeds``, ``sensor``: (blocks, width,
    ...)): ((seeds, on) per stream, for :func:`noise_table`), and each lane's stream (blocks,
    width). Lanes without noise get stream 0 and never read it."""
    on = np.stack([sensor[..., NOISE_STD] > 0.0, sensor[..., P_NOISE_STD] > 0.0], axis=-1)
    noisy = on.any(axis=-1)
    keys = np.concatenate([seeds.view(np.int64), on.astype(np.int64)], axis=-1)[noisy]
    unique, index = np.unique(keys, axis=0, return_inverse=True)
    noise_of = np.zeros(seeds.shape[:2], dtype=np.int64)
    noise_of[noisy] = index.ravel()
    stream_seeds = np.ascontiguousarray(unique[:, :3]).view(np.uint64)
    return (stream_seeds, unique[:, 3:].astype(np.bool_)), noise_of


def run(
    cid, gains, cstate, plant, model, x0, ref, dist, dt, n_steps, act, sensor, seeds,
    traced, tableau, trace_every, trace_out, n_delay, chunk, accumulators, fast=False,
    narrow=None, abort=None,
):  # fmt: skip
    """Simulate the batch (the simulator's per-member arrays) in blocks of lanes; ``fast``:
    fast mode (the own arctangent, FMA), else exact. ``narrow(members)``: how to run the
    members that would get a block of one lane each: a runner like :class:`_Blocks`
    (``members``, ``advance``, ``status``, ``stop``, ``results``) for those members; exact mode
    passes the scalar kernel, which gives the same numbers bit for bit, so that small batches
    never compile the one-lane kernel (a minute cold).

    ``abort(acc, done, reason)``, consulted after every chunk of steps with every member's
    accumulators, steps done and divergence code (see ``simulator.Abort``), returns which
    members to stop; those still running stop (reason :data:`ABORTED`, their step the steps
    done) and the survivors are regrouped into full blocks (:meth:`_Blocks.stop`).

    Returns (accumulators, final state, divergence reason, its step or -1, trace rows) per
    member, and fills ``trace_out``: what simulator._scalar returns.
    """
    true_state = np.array([reads_true_state(row) for row in sensor], dtype=np.bool_)
    keys = _block_keys(cid, ref, dist, dt, n_steps, model, act, sensor, true_state)
    per_member = dict(
        cid=cid,
        ref=ref,
        dist=dist,
        dt=dt,
        n_steps=n_steps,
        model=model,
        act=act,
        traced=traced,
        true_state=true_state,
    )
    rows_in = _rows_in(gains, cstate, plant, x0, act, sensor, accumulators)
    runners = []
    for width, lanes in block_layout(keys, W_FAST if fast else W_EXACT):
        if width == 1 and narrow is not None:
            runners.append(narrow(np.array([lane[0] for lane in lanes], dtype=np.int64)))
        else:
            blocks = _Blocks(
                width, lanes, keys, rows_in, R_LINE + n_delay, seeds, sensor, trace_out,
                trace_every, per_member, tableau, fast,
            )  # fmt: skip
            runners.append(blocks)
    drive(runners, n_steps, chunk, abort)
    return collect(runners, accumulators, x0, trace_out, trace_every)


def drive(runners, n_steps, chunk, abort=None) -> None:
    """Step every runner chunk by chunk to the longest member's end; after each chunk
    ``abort`` (if any) sees the whole batch and names the members to stop."""
    batch = n_steps.shape[0]
    for n0 in range(0, int(n_steps.max()), chunk):
        n1 = n0 + chunk
        for runner in runners:
            runner.advance(n0, n1)
        if abort is None or n1 >= int(n_steps.max()):
            continue
        acc = np.empty((batch, metrics.N_ACC))
        done = np.empty(batch, dtype=np.int64)
        reason = np.empty(batch, dtype=np.int64)
        for runner in runners:
            i = runner.members
            acc[i], done[i], reason[i] = runner.status(n1)
        stop = np.asarray(abort(acc, done, reason), dtype=bool)
        stop &= (reason == 0) & (done < n_steps)
        if stop.any():
            for runner in runners:
                runner.stop(stop[runner.members], n1)


def collect(runners, accumulators, x0, trace_out, trace_every) -> tuple:
    """The runners' results per member: (accumulators, state, reason, step, trace rows)."""
    batch = x0.shape[0]
    acc_out = np.empty_like(accumulators)
    state = np.empty_like(x0)
    reason = np.zeros(batch, dtype=np.int64)
    step = np.full(batch, -1, dtype=np.int64)
    rows_out = np.zeros(batch, dtype=np.int64)
    for runner in runners:
        i = runner.members
        acc_out[i], state[i], reason[i], step[i], rows_out[i], trace = runner.results()
        if trace_every:
            trace_out[i] = trace
    return acc_out, state, reason, step, rows_out


def _rows_in(gains, cstate, plant, x0, act, sensor, accumulators) -> dict[int, np.ndarray]:
    """Row -> per-member values: what a lane starts with (the other rows start at 0)."""
    plant_rows = np.stack([plant[name] for name in plant.dtype.names], axis=1)
    s_p, r_p = plant["supply_pressure"], plant["return_pressure"]
    limits = np.stack(
        [
            r_p - (s_p - r_p),
            s_p + (s_p - r_p),
            -plant["volume_1"] / plant["piston_area"],
            plant["volume_2"] / plant["piston_area"],
        ],
        axis=1,
    )
    return {
        R_X: x0,
        R_S: cstate,
        R_G: gains,
        R_P: plant_rows,
        R_ACT: act,
        R_SEN: sensor,
        R_ACC: accumulators,
        R_LIM: limits,
    }


ABORTED = 4  # simulator.ABORTED: stopped early by an abort rule, not diverged


class _Blocks:
    """The blocks of one width in flight, resumable chunk by chunk.

    Every lane's state is its column of its block's array (``B``, (blocks, rows x width)), its
    trace and trace-row count, its noise stream and its signal table (:func:`noise_table`,
    :func:`signal_table`, shared); a lane's arithmetic never reads another lane's, so
    moving a lane to another block (:meth:`stop`, which regroups the survivors into full
    blocks) leaves its numbers bit for bit as they were. ``members``: the batch members of
    these blocks, the order of :meth:`status` and :meth:`results`.
    """

    def __init__(
        self, width, layout, keys, rows_in, n_rows, seeds, sensor, trace_out, trace_every,
        per_member, tableau, fast,
    ):  # fmt: skip
        self.width, self.keys, self.n_rows = width, keys, n_rows
        self.trace_every, self.tableau, self.fast = trace_every, tableau, fast
        self.per_member = per_member
        lane_member = np.array(layout, dtype=np.int64).ravel()  # -1: a padding lane
        self.members = lane_member[lane_member >= 0]
        pos = np.full(len(keys), -1, dtype=np.int64)
        pos[self.members] = np.arange(self.members.size)
        # a padding lane runs a copy of the last real member of its block (the same key)
        take = np.array(layout, dtype=np.int64)
        take = np.where(take >= 0, take, take.max(axis=1, keepdims=True)).ravel()
        lanes = np.zeros((take.size, n_rows))
        for r, values in rows_in.items():
            lanes[:, r : r + values.shape[1]] = values[take]
        lanes[:, R_REASON + 1] = -1.0
        trace = trace_out[take] if trace_every else np.zeros((take.size, 0, trace_out.shape[2]))
        # the shared signal tables and noise streams, and each lane's (kept through regroups)
        pm = per_member
        self.signals, lane_signal = _signal_sources(pm["ref"][take], pm["dist"][take],
                                                    pm["dt"][take])  # fmt: skip
        self.streams, noise_of = _noise_sources(seeds[take][None], sensor[take][None])
        self.tables = self.noise = None
        self._pack(
            np.where(lane_member >= 0, pos[np.maximum(lane_member, 0)], -1), take, lanes,
            trace, np.zeros(take.size, dtype=np.int64), lane_signal, noise_of[0],
        )  # fmt: skip
        m = self.members.size
        self.acc = np.empty((m, metrics.N_ACC))
        self.state = np.empty((m, STATE_SIZE))
        self.reason = np.zeros(m, dtype=np.int64)
        self.step = np.full(m, -1, dtype=np.int64)
        self.rows = np.zeros(m, dtype=np.int64)
        self.trace = np.zeros((m, *trace.shape[1:]))

    def _pack(self, lane_pos, lane_member, lanes, trace, rows, lane_signal, lane_noise) -> None:
        """Lane-major arrays (lane, ...) -> the kernel's block arrays, width lanes a block."""
        w, nb_ = self.width, lane_pos.size // self.width
        self.lane_pos = lane_pos  # position in ``members`` of each lane, -1: padding
        self.lane_member = lane_member  # the batch member each lane runs (padding: a copy)
        blocks = lanes.reshape(nb_, w, self.n_rows).transpose(0, 2, 1)
        self.B = np.ascontiguousarray(blocks).reshape(nb_, self.n_rows * w)
        self.lane_signal, self.lane_noise = lane_signal, lane_noise
        self.table_of = np.ascontiguousarray(lane_signal.reshape(nb_, w)[:, 0])
        self.noise_of = np.ascontiguousarray(lane_noise.reshape(nb_, w))
        self.trace_b = trace.reshape(nb_, w, *trace.shape[1:])
        self.rows_b = rows.reshape(nb_, w)
        first = lane_member.reshape(nb_, w)[:, 0]
        pm = self.per_member
        self.block_args = (
            pm["cid"][first], pm["dt"][first], pm["n_steps"][first],
            np.stack([pm["model"][first][name] for name in pm["model"].dtype.names], axis=1),
            pm["act"][first, 3].astype(np.int64), pm["true_state"][first], pm["traced"][first],
        )  # fmt: skip

    def _lanes(self) -> np.ndarray:
        """The block arrays as lane-major rows: (lanes, rows)."""
        nb_, w = self.B.shape[0], self.width
        by_lane = self.B.reshape(nb_, self.n_rows, w).transpose(0, 2, 1)
        return by_lane.reshape(nb_ * w, self.n_rows)

    def advance(self, n0, n1) -> None:
        """Steps n0 .. n1 - 1, in windows of the shared signal and noise tables (none past
        the blocks' last step: a chunk of a small batch is millions of steps long)."""
        if self.B.shape[0] == 0:
            return
        n1 = min(n1, int(self.block_args[2].max()))
        if n1 <= n0:
            return
        window = min(n1 - n0, SIGNAL_WINDOW)
        if self.tables is None or self.tables.shape[1] != window:
            self.tables = np.empty((len(self.signals), window, N_SIG))
            self.noise = np.zeros((len(self.streams[0]), 3, window))
        kernel = run_blocks_fast if self.fast else run_blocks_exact
        t = self.tableau
        cid, dt, n_steps, models, delay, true_state, traced = self.block_args
        for w0 in range(n0, n1, window):
            for table, (r, d, h) in zip(self.tables, self.signals, strict=True):
                signal_table(r, d, h, t.c, w0, table)
            if len(self.noise):
                noise_table(*self.streams, w0, self.fast, self.noise)
            kernel(
                (0,) * self.width, cid, self.tables, self.table_of, dt, n_steps, models, delay,
                true_state, traced, t.a, t.b, t.c, self.B, self.noise, self.noise_of,
                self.trace_every, self.trace_b, self.rows_b, w0, min(w0 + window, n1),
            )  # fmt: skip

    def _harvest(self, which: np.ndarray) -> None:
        """Copy the lanes ``which`` (real lanes, a mask over lanes) into the outputs."""
        lanes = self._lanes()[which]
        pos = self.lane_pos[which]
        self.acc[pos] = lanes[:, R_ACC : R_ACC + metrics.N_ACC]
        self.state[pos] = lanes[:, R_X : R_X + STATE_SIZE]
        keep = self.reason[pos] != ABORTED  # an aborted member keeps its reason and step
        self.reason[pos[keep]] = lanes[keep, R_REASON].astype(np.int64)
        self.step[pos[keep]] = lanes[keep, R_REASON + 1].astype(np.int64)
        self.rows[pos] = self.rows_b.ravel()[which]
        if self.trace_every:
            self.trace[pos] = self._lane_trace()[which]

    def status(self, n1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(accumulators, steps done, divergence code) of ``members`` after step n1 - 1."""
        real = self.lane_pos >= 0
        lanes = self._lanes()[real]
        pos = self.lane_pos[real]
        self.acc[pos] = lanes[:, R_ACC : R_ACC + metrics.N_ACC]
        self.reason[pos] = lanes[:, R_REASON].astype(np.int64)
        self.step[pos] = lanes[:, R_REASON + 1].astype(np.int64)
        n_steps = self.per_member["n_steps"][self.members]
        return self.acc, _done(self.reason, self.step, n1, n_steps), self.reason

    def stop(self, stop: np.ndarray, n1) -> None:
        """Stop the members ``stop`` (a mask over ``members``) after step n1 - 1; the lanes
        still running are regrouped: by key, ``width`` a block, the last block of a key padded
        with copies of its last lane (any member the kernel no longer runs is harvested)."""
        real = self.lane_pos >= 0
        if not stop.any() or not real.any():
            return
        n_steps = self.per_member["n_steps"][self.members]
        done = _done(self.reason, self.step, n1, n_steps)
        self.reason[stop] = ABORTED
        self.step[stop] = done[stop]
        lanes = self._lanes()
        pos = np.maximum(self.lane_pos, 0)
        running = real & (lanes[:, R_REASON] == 0.0) & (self.reason[pos] == 0)
        running &= done[pos] < n_steps[pos]  # a member at its end stays as it is
        self._harvest(real & ~running)
        groups: dict = {}
        for lane in np.flatnonzero(running):
            groups.setdefault(self.keys[self.lane_member[lane]], []).append(lane)
        order, lane_pos = [], []
        for group in groups.values():
            pad = -len(group) % self.width
            order += group + [group[-1]] * pad
            lane_pos += [int(self.lane_pos[g]) for g in group] + [-1] * pad
        order = np.array(order, dtype=np.int64)
        self._pack(
            np.array(lane_pos, dtype=np.int64), self.lane_member[order], lanes[order],
            self._lane_trace()[order], self.rows_b.ravel()[order], self.lane_signal[order],
            self.lane_noise[order],
        )  # fmt: skip

    def _lane_trace(self) -> np.ndarray:
        return self.trace_b.reshape(self.lane_pos.size, *self.trace_b.shape[2:])

    def results(self) -> tuple:
        """(accumulators, final state, reason, step, trace rows, trace) of ``members``."""
        self._harvest(self.lane_pos >= 0)
        return self.acc, self.state, self.reason, self.step, self.rows, self.trace


def _done(reason, step, n1, n_steps) -> np.ndarray:
    """Steps a member has run after the chunk ending at n1: to n1 (or its end) while running,
    to its divergence (step + 1), or to where it was stopped (its step)."""
    return np.where(
        reason == 0, np.minimum(n1, n_steps), np.where(reason == ABORTED, step, step + 1)
    )
