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
diverged member. Its Python side is :mod:`tunebench.sim.blocks`.

A block is one flat array (:data:`R_X` ... :data:`R_LINE`: row r of lane j at r W + j, W a
compile-time constant, the length of the ``lanes`` tuple), so a lane loop reads consecutive
members (vector loads) and the compiler sees constant distances between the rows, no alias
checks. The shared functions get that one array and column offsets (the controllers' gains
at ``R_G W + j``, state at ``R_S W + j``; the sensors' state, sensor and filter rows), never
views of it: two views are two pointers the compiler cannot prove apart, and that kept
ABCA's control loop scalar (measured: fast ABCA 43.6 -> 30.9 ns per member-step, one thread,
when the views went). The physics is not copied here: each lane calls the same compiled
functions as the scalar kernel (plant.py, actuator.py, sensors.py, the controllers' laws
through :func:`tunebench.controllers.control_lane`, metrics.py), inlined (``inline="always"``)
so that they vectorise and take this module's ``error_model="numpy"`` (the default "python"
model's zero-division checks keep a loop scalar). Where a member's data decides, the shared
functions use selects, not branches (``&`` on booleans: Python's ``and`` is a branch). libm's
arctangent is a call no loop around it vectorises past, so in exact mode the friction shape
S_f gets loops of its own (``loop_rhs_given_friction``, the laws' ``sf``); fast mode's
arctangent is straight-line code and runs in the stage's loop.

One body (:func:`_block_of`) gives a kernel per controller (``ctrl``,
:func:`tunebench.controllers.static_id`: the control loop, written once, holds that law alone,
so it vectorises, and a run compiles only the controllers it uses), per width and per mode;
the Runge-Kutta stages, which no controller changes, are compiled once per width and mode and
shared (:func:`_runge_kutta_exact`, :func:`_runge_kutta_fast`). The modes:

- exact: the arithmetic as written, in the scalar kernel's order, libm's functions: every
  member's numbers are bit for bit those of ``simulate_batch(..., mode="scalar")``, the
  member-per-thread kernel (tests/test_lanes.py);
- fast: blocks of :data:`W_FAST` lanes; :mod:`tunebench.model.vecmath`'s functions for the
  friction shape and the noise (no libm call: they vectorise), one division per plant stage
  (the shared functions' ``fast=`` branches) and fused multiply-adds (fastmath "contract"
  only), within 1e-9 relative of exact.

In both, member i of a batch is the single run i bit for bit: a block of lanes and a run of
one lane do the same operations on each member. (The kernel alone, a little over 500 lines:
the row layout and the steps that index it read best in one file.)
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from tunebench.controllers import REGISTRY, control_lane, reads_friction_shape
from tunebench.model.actuator import loop_rhs_given_friction
from tunebench.model.integrators import shift6 as _shift
from tunebench.model.observer import N_OBS, N_OBS_STATE, observe
from tunebench.model.plant import N_PAPER, N_PLANT, friction_shape, lane_plant
from tunebench.model.sensors import (
    N_SLOTS,
    NOISE_STD,
    OBSERVER,
    P_NOISE_STD,
    POSITION,
    PRESSURE_1,
    PRESSURE_2,
    VELOCITY,
    measure_given_noise,
)
from tunebench.model.signals import disturbance, gaussian, gaussian_fast, reference_at
from tunebench.model.vecmath import fmax, fmin
from tunebench.sim import metrics
from tunebench.sim.common import N_BASE_TRACE, TRACE_SUPPLY, divergence

__all__ = [
    "MACHINE_OFF",
    "MACHINE_ON",
    "W_EXACT",
    "W_FAST",
    "BlockArrays",
    "block_layout",
    "noise_table",
    "run_blocks_exact",
    "run_blocks_fast",
    "signal_table",
]

# Whether a block's kernel has what the paper's plant does not (the single-rod terms, the
# machine's loads, cavitation, the valve's edges: PlantParams.has_machine) compiled in: a
# tuple whose length the kernels see as a constant, like static_id's
MACHINE_OFF: tuple[int, ...] = ()
MACHINE_ON: tuple[int, ...] = (0,)

W_EXACT = 8  # lanes per block in exact mode: 8 doubles are two 256-bit vectors
# Fast mode's blocks are twice as wide: a block's step is a chain of dependent divisions and
# square roots, and 16 lanes keep twice as many of them in flight (measured, one thread, 1024
# perturbed gain sets: PID 3.9 against 4.6 ms per loop, ABCA 6.8 against 7.4; exact mode, whose
# libm calls run lane by lane, gains nothing from 16: 6.3 / 10.8 ms either way). 32 lanes
# (issue 26) changed where LLVM fuses multiplies and adds: one PID gain set on rig-step, whose
# quantised position reading turns a last-bit difference into 1.4e-8, left fast mode's 1e-9 of
# exact (benchmarks/README.md, seventh sitting of 2026-12-21).
W_FAST = 16


def block_layout(keys: list, width: int, narrow: bool = True) -> list[tuple[int, list[list[int]]]]:
    """Group members by ``keys`` (equal keys may share a block) into blocks of lanes.

    Returns [(block width, [[member index per lane] per block])] for widths ``width`` and 1:
    each group fills blocks of ``width`` lanes; what is left, r members, runs in one more
    block of ``width`` lanes (the spare lanes -1, padding) if r > width / 2 or not
    ``narrow``, else in r blocks of one lane, so that a small batch costs what a single run
    costs (exact mode runs those on the scalar kernel; fast mode pads them, so that it
    compiles one width, W_FAST, and a single run goes through the batch's code).
    """
    groups: dict = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    wide: list[list[int]] = []
    lone: list[list[int]] = []
    for members in groups.values():
        full = len(members) // width * width
        wide.extend(members[j : j + width] for j in range(0, full, width))
        rest = members[full:]
        if rest and (2 * len(rest) > width or not narrow):
            wide.append(rest + [-1] * (width - len(rest)))
        else:
            lone.extend([m] for m in rest)
    return [(w, blocks) for w, blocks in ((width, wide), (1, lone)) if blocks]


# Columns of the signal table: what every block of one scenario shares at a step, computed once
# per scenario and window of steps (not once per block): x_d and its three derivatives, f at the
# control instant (for the trace) and f at the Runge-Kutta nodes t + c_i dt.
SIG_XD = 0
SIG_F = 4
SIG_F_STAGE = 5
N_SIG = SIG_F_STAGE + 4
SIGNAL_WINDOW = 4096  # steps per table (the tables of a call: scenarios x window x N_SIG)


@nb.njit(cache=True)
def signal_table(ref, ref_table, dist, dt, c, n0, out):
    """Fill ``out`` (steps, N_SIG) with the shared signals of steps n0, n0 + 1, ...: the same
    calls, in the same order, as the scalar kernel makes (the reference, or its row of
    ``ref_table``, and the disturbance once per distinct node, as integrators.rk_step), so
    the numbers are the same bit for bit."""
    ns = c.shape[0]
    for j in range(out.shape[0]):
        t = (n0 + j) * dt
        xd0, xd1, xd2, xd3 = reference_at(n0 + j, t, ref, ref_table)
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


# Rows of a block's one flat array (row j of lane l at j * W + l): the state and everything
# the lane loops read or write, so that the compiler sees one array with constant distances
# between rows (W is a compile-time constant) and needs no alias checks to vectorise.
G_ROWS = max(c.width() for c in REGISTRY.values())
S_ROWS = max(1, *(c.state_size for c in REGISTRY.values()))
N_X = 6  # the rig state's rows at R_X: all but the supply pressure (its rows: R_SUP)
R_X = 0  # x_p, x_p', p1, p2, x_v, x_v'
R_S = R_X + N_X  # the controller's state
R_G = R_S + S_ROWS  # the gains
R_P = R_G + G_ROWS  # the true plant: its first N_PAPER PLANT_DTYPE fields (the rest: N_REST)
R_ACT = R_P + N_PAPER  # u_max, omega, zeta, delay
R_SEN = R_ACT + 4  # the sensor row
R_VEL = R_SEN + N_SLOTS  # the velocity estimator's state
R_ACC = R_VEL + 2  # the metrics' accumulators
R_K = R_ACC + metrics.N_ACC  # the Runge-Kutta stages' derivatives, 6 rows per stage
R_OUT = R_K + 6 * 4  # the state after the step
R_Y = R_OUT + N_X  # y1 .. y4 measured
R_DEM = R_Y + 4  # the demand, the command (clipped), the applied input
R_LIM = R_DEM + 3  # lo, hi (chamber pressures), x_lo, x_hi (stroke)
R_XI = R_LIM + 4  # a stage's state
R_SF = R_XI + N_X  # the friction shape S_f at the stage's velocity
R_SFY = R_SF + 1  # the model's S_f at the measured velocity (ABCA, BSMCA)
R_NOISE = R_SFY + 1  # the step's standard normal samples: position, p1, p2
R_REASON = R_NOISE + 3  # why the member stopped (0: running), and at which step
# The true plant's other fields, N_REST rows, here: what the paper's plant needs keeps the
# offsets it was measured with (one more row in the middle cost exact PID 15 %), and their
# offset is a constant (a run-time one, after the delay line, cost 1.7x: alias checks)
N_REST = N_PLANT - N_PAPER
R_REST = R_REASON + 2
# The supply pressure p_s, the rig's 7th state, which only a kernel with the machine's code
# integrates (MACHINE_ON; the paper's plant has an ideal source): the state, a stage's state,
# the state after the step, the four stages' derivatives (the R_X, R_XI, R_OUT, R_K of p_s)
R_SUP = R_REST + N_REST
SUP_XI, SUP_OUT, SUP_K = 1, 2, 3
# The velocity observer's row and state (model/observer.py), read only in blocks that run it
R_OBS = R_SUP + SUP_K + 4
R_OBS_ST = R_OBS + N_OBS
R_LINE = R_OBS_ST + N_OBS_STATE  # the delay line, as many rows as the longest delay (>= one)


@nb.njit(cache=True, inline="always")
def _plant(B, W, lane):
    """Lane ``lane``'s true plant (a PlantLane) from its block's rows."""
    return lane_plant(B, R_P * W + lane, W, R_REST * W + lane)


class BlockArrays(NamedTuple):
    """The blocks of one kernel call, block k at row k of each array (blocks.Blocks packs
    them): what its lanes share, then its lanes' own arrays, which the kernel updates."""

    dt: np.ndarray  # (blocks,)
    n_steps: np.ndarray  # (blocks,) int64
    model: np.ndarray  # (blocks, N_PLANT): the believed plant's PLANT_DTYPE fields
    delay: np.ndarray  # (blocks,) int64: control periods
    true_state: np.ndarray  # (blocks,) bool: the sensors read the true state
    traced: np.ndarray  # (blocks,) int64: controller states recorded in the trace
    table_of: np.ndarray  # (blocks,) int64: the block's signal table (signal_table)
    noise_of: np.ndarray  # (blocks, W) int64: each lane's noise stream (noise_table)
    B: np.ndarray  # (blocks, rows x W): the block's one flat array, rows R_X ... R_LINE
    trace: np.ndarray  # (blocks, W, trace rows, trace columns)
    rows: np.ndarray  # (blocks, W) int64: trace rows written per lane


@nb.njit(cache=True, inline="always")
def _get6(B, row, lane, W):
    at = row * W + lane
    return B[at], B[at + W], B[at + 2 * W], B[at + 3 * W], B[at + 4 * W], B[at + 5 * W]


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
def _measure(B, W, n, k, dt, true_state, position_noise, pressure_noise, observer, noise,
             noise_of):  # fmt: skip
    """Rows R_Y: y1 .. y4 of every lane at step n (row k of the call's noise tables); with the
    velocity observer (the block's members share it), y1, y2 its estimates, in a loop of
    its own."""
    if true_state:  # what measure_given_noise returns for such sensors: rows R_X .. + 3
        for j in range(4 * W):  # one run of 4 W doubles (row by row, lane by lane)
            B[R_Y * W + j] = B[R_X * W + j]
        return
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
    if observer:
        for lane in range(W):
            y = R_Y * W + lane
            x_hat, v_hat = observe(
                n, B[y], B[y + 2 * W], B[y + 3 * W], B, R_OBS * W + lane, B,
                R_OBS_ST * W + lane, W,
            )  # fmt: skip
            B[y] = x_hat
            B[y + W] = v_hat


@nb.njit(cache=True, inline="always")
def _control(ctrl, B, W, t, xd0, xd1, xd2, xd3, mp, dt, fast):
    """Rows R_DEM, R_DEM + 1: every lane's demand and its command (clipped to u_max). The
    law (gain j at row R_G + j, state j at R_S + j of the block's one array, passed as both
    the gains and the state: no aliasing to rule out) in one loop, the model's S_f(y2) it
    reads (row R_SFY) in a loop before it (an arctangent: see the module's docstring)."""
    if reads_friction_shape(ctrl):
        slope = mp.friction_slope
        for lane in range(W):
            B[R_SFY * W + lane] = friction_shape(B[(R_Y + 1) * W + lane], slope, fast)
    for lane in range(W):
        y = R_Y * W + lane
        u_max = B[R_ACT * W + lane]
        demand = control_lane(
            ctrl, t, B[y], B[y + W], B[y + 2 * W], B[y + 3 * W], xd0, xd1, xd2, xd3, B, B,
            R_G * W + lane, R_S * W + lane, W, mp, dt, u_max, B[R_SFY * W + lane], fast,
        )  # fmt: skip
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
def _trace(B, W, trace, rows, traced, t, xd0, f_t):
    """A trace row (common.TRACE_COLUMNS) for every lane still running."""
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
                row[N_BASE_TRACE + j] = B[(R_S + j) * W + lane]
            row[TRACE_SUPPLY] = B[R_SUP * W + lane]
            rows[lane] += 1


@nb.njit(cache=True, inline="always")
def _stage(B, W, i, xi_row, f, h_b, fast, given_sf, machine):
    """Stage i of the step from the stage state (row ``xi_row``: R_X for stage 0, else
    R_XI): the friction shape in a loop of its own (the arctangent is a libm call), then the
    derivatives, added into the step's sum (row R_OUT) with weight h_b[i] as
    integrators.rk_step does. In fast mode the arctangent vectorises: one loop.

    ``given_sf`` (a literal): the friction shape at the stage's velocity is already in row
    R_SFY, and is read from there instead of computed again (see :func:`_same_friction`).
    ``machine``: :data:`MACHINE_ON` where the block's lanes go beyond the paper's plant (they
    share it: blocks.block_keys), else :data:`MACHINE_OFF`, with which none of that code is
    compiled in (model.plant.plant_rhs_given_friction): the paper's plant runs the loop it
    always ran."""
    if not fast and not given_sf:
        for lane in range(W):
            p = _plant(B, W, lane)
            B[R_SF * W + lane] = friction_shape(B[(xi_row + 1) * W + lane], p.friction_slope)
    sf_row = R_SFY if given_sf else R_SF
    base = R_X if i == 0 else R_OUT
    # the supply pressure's rows (read and written only with the machine's code)
    sup_xi = R_SUP if i == 0 else R_SUP + SUP_XI
    sup_base = R_SUP if i == 0 else R_SUP + SUP_OUT
    h = h_b[i]  # a scalar: a load from another array in the loop would need alias checks
    for lane in range(W):
        xi = _get6(B, xi_row, lane, W)
        p = _plant(B, W, lane)
        if fast and not given_sf:
            sf = friction_shape(xi[1], p.friction_slope, True)
        else:
            sf = B[sf_row * W + lane]
        ps = B[sup_xi * W + lane] if len(machine) else p.supply_pressure
        k = loop_rhs_given_friction(
            xi[0], xi[1], xi[2], xi[3], xi[4], xi[5], ps, B[(R_DEM + 2) * W + lane], f, p,
            B[(R_ACT + 1) * W + lane], B[(R_ACT + 2) * W + lane], sf, fast, machine,
        )  # fmt: skip
        _put6(B, R_K + 6 * i, lane, W, k)
        _put6(B, R_OUT, lane, W, _shift(_get6(B, base, lane, W), k, h))
        if len(machine):
            B[(R_SUP + SUP_K + i) * W + lane] = k[6]
            B[(R_SUP + SUP_OUT) * W + lane] = B[sup_base * W + lane] + h * k[6]


@nb.njit(cache=True, inline="always")
def _same_friction(ctrl, B, W, true_state, mp):
    """Whether stage 0 may read the friction shape the controller's model computed (row
    R_SFY, S_f(y2) with the model's slope) instead of computing S_f(x2) with the member's
    own: the law reads it (ABCA, BSMCA), the sensors read the true state (y2 is x2, copied)
    and every lane's true plant has the model's friction slope. Then both are the same
    function of the same two numbers, so the same double bit for bit (the paper's
    scenarios: one arctangent of five a step saved for ABCA)."""
    if not true_state or not reads_friction_shape(ctrl):
        return False
    same = True
    for lane in range(W):
        same = same & (_plant(B, W, lane).friction_slope == mp.friction_slope)
    return same


@nb.njit(cache=True, inline="always")
def _runge_kutta(lanes, B, sig, k, h_a, h_b, fast, same_friction, feature):
    """The step's Runge-Kutta stages (row k of the signal table: f at their nodes), their
    states formed as integrators.rk_step forms them; the new state into rows R_OUT.
    ``feature``: :data:`MACHINE_ON` or :data:`MACHINE_OFF`, whose length is a compile-time
    constant: a kernel with the machine's code and one without (the paper's)."""
    W = len(lanes)
    machine = feature
    ns = h_b.shape[0]
    if same_friction:  # two copies of the stage, each with its literal
        _stage(B, W, 0, R_X, sig[k, SIG_F_STAGE], h_b, fast, True, machine)
    else:
        _stage(B, W, 0, R_X, sig[k, SIG_F_STAGE], h_b, fast, False, machine)
    if ns > 1:
        h10 = h_a[1, 0]
        for lane in range(W):
            x = _get6(B, R_X, lane, W)
            _put6(B, R_XI, lane, W, _shift(x, _get6(B, R_K, lane, W), h10))
        if len(machine):
            _supply_stage_state(B, W, h10, 0.0, 0.0, 1)
        _stage(B, W, 1, R_XI, sig[k, SIG_F_STAGE + 1], h_b, fast, False, machine)
    if ns > 2:
        h20, h21 = h_a[2, 0], h_a[2, 1]
        for lane in range(W):
            xi = _shift(_get6(B, R_X, lane, W), _get6(B, R_K, lane, W), h20)
            xi = _shift(xi, _get6(B, R_K + 6, lane, W), h21)
            _put6(B, R_XI, lane, W, xi)
        if len(machine):
            _supply_stage_state(B, W, h20, h21, 0.0, 2)
        _stage(B, W, 2, R_XI, sig[k, SIG_F_STAGE + 2], h_b, fast, False, machine)
    if ns > 3:
        h30, h31, h32 = h_a[3, 0], h_a[3, 1], h_a[3, 2]
        for lane in range(W):
            xi = _shift(_get6(B, R_X, lane, W), _get6(B, R_K, lane, W), h30)
            xi = _shift(xi, _get6(B, R_K + 6, lane, W), h31)
            xi = _shift(xi, _get6(B, R_K + 12, lane, W), h32)
            _put6(B, R_XI, lane, W, xi)
        if len(machine):
            _supply_stage_state(B, W, h30, h31, h32, 3)
        _stage(B, W, 3, R_XI, sig[k, SIG_F_STAGE + 3], h_b, fast, False, machine)


@nb.njit(cache=True, inline="always")
def _supply_stage_state(B, W, h0, h1, h2, stages):
    """The supply pressure's stage state (row R_SUP + SUP_XI) from the ``stages`` stages
    before it, formed as integrators.rk_step forms it (((x + h0 k1) + h1 k2) + h2 k3)."""
    for lane in range(W):
        x = B[R_SUP * W + lane] + h0 * B[(R_SUP + SUP_K) * W + lane]
        if stages > 1:
            x = x + h1 * B[(R_SUP + SUP_K + 1) * W + lane]
        if stages > 2:
            x = x + h2 * B[(R_SUP + SUP_K + 2) * W + lane]
        B[(R_SUP + SUP_XI) * W + lane] = x


# The stages do not depend on the controller: compiled once per width and mode (with the
# kernel's flags, below), not once per controller's kernel
@nb.njit(cache=True, error_model="numpy")
def _runge_kutta_exact(lanes, B, sig, k, h_a, h_b, same_friction, feature):
    _runge_kutta(lanes, B, sig, k, h_a, h_b, False, same_friction, feature)


@nb.njit(cache=True, error_model="numpy", fastmath={"contract"})
def _runge_kutta_fast(lanes, B, sig, k, h_a, h_b, same_friction, feature):
    _runge_kutta(lanes, B, sig, k, h_a, h_b, True, same_friction, feature)


@nb.njit(cache=True, inline="always")
def _take_step(B, W, n, machine):
    """Every running lane takes the step (rows R_OUT into R_X, and with the machine's code
    the supply's), or stops where it is if the new state leaves the valid region (its reason
    and step n in rows R_REASON). Returns the lanes still running."""
    running = 0
    for lane in range(W):
        active = B[R_REASON * W + lane] == 0.0
        xn = _get6(B, R_OUT, lane, W)
        lim = R_LIM * W + lane
        ps = B[(R_SUP + SUP_OUT) * W + lane] if len(machine) else xn[2]
        reason = divergence(
            xn[0], xn[1], xn[2], xn[3], xn[4], xn[5], ps, B[(R_DEM + 1) * W + lane],
            B[lim], B[lim + W], B[lim + 2 * W], B[lim + 3 * W],
        )  # fmt: skip
        if len(machine):
            B[R_SUP * W + lane] = ps if active else B[R_SUP * W + lane]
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
    return running


def _block_of(fast):
    """The block kernel of one mode (``fast``, a constant of the function returned)."""

    def block(lanes, ctrl, feature, blocks, blk, sig, noise, a, b, c, trace_every, n0, n1):
        """Steps n0 .. n1 - 1 of block ``blk`` of ``blocks`` (:class:`BlockArrays`; resumable, like
        the scalar kernel; a stopped member's state stays as it was when it stopped). ``lanes``
        is a tuple of W zeros and ``ctrl`` the controller's static_id: their lengths, part of
        their types, make W and the controller compile-time constants. ``sig``: the block's
        :func:`signal_table` rows for steps n0 .. n1 - 1; lane j's noise samples are
        ``noise[noise_of[j]]`` (:func:`noise_table`, steps n0 .. n1 - 1)."""
        W = len(lanes)
        B, trace, rows = blocks.B[blk], blocks.trace[blk], blocks.rows[blk]
        dt, n_steps, delay = blocks.dt[blk], blocks.n_steps[blk], blocks.delay[blk]
        true_state, traced = blocks.true_state[blk], blocks.traced[blk]
        noise_of = blocks.noise_of[blk]
        # the believed plant as a value (no loads in the loops)
        mp = lane_plant(blocks.model[blk], 0, 1, N_PAPER)
        h_a = dt * a
        h_b = dt * b
        running = 0
        for lane in range(W):
            running += 1 if B[R_REASON * W + lane] == 0.0 else 0
        if running == 0:
            return
        # the block's members share which noise is on (blocks.block_keys); lane 0 is a real member
        position_noise = B[(R_SEN + NOISE_STD) * W] > 0.0
        pressure_noise = B[(R_SEN + P_NOISE_STD) * W] > 0.0
        observer = B[(R_SEN + VELOCITY) * W] == OBSERVER
        same_friction = _same_friction(ctrl, B, W, true_state, mp)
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
            _measure(
                B, W, n, k, dt, true_state, position_noise, pressure_noise, observer, noise,
                noise_of,
            )  # fmt: skip
            _control(ctrl, B, W, t, xd0, xd1, xd2, xd3, mp, dt, fast)
            _delay_and_accumulate(B, W, n % delay if delay > 0 else 0, delay, xd0)
            if trace_every > 0 and n % trace_every == 0:
                _trace(B, W, trace, rows, traced, t, xd0, sig[k, SIG_F])
            if fast:
                _runge_kutta_fast(lanes, B, sig, k, h_a, h_b, same_friction, feature)
            else:
                _runge_kutta_exact(lanes, B, sig, k, h_a, h_b, same_friction, feature)
            if _take_step(B, W, n, feature) == 0:
                break

    return block


# The two modes are two compiled kernels from the one body above: ``fast`` is a constant in
# each, so the compiler drops the other arithmetic; fast mode also lets it fuse a * b + c into
# one FMA (fastmath "contract", nothing else of fastmath). Compiled on their own, not inlined
# into the parallel loops below: numba copies an inlined function's IR, whole, at every level
# it is inlined into, and this one is the largest.
_run_block_exact = nb.njit(cache=True, error_model="numpy")(_block_of(False))
_run_block_fast = nb.njit(cache=True, error_model="numpy", fastmath={"contract"})(_block_of(True))


@nb.njit(cache=True, parallel=True)
def run_blocks_exact(lanes, ctrl, feature, blocks, tables, noise, a, b, c, trace_every, n0, n1):
    """Steps n0 .. n1 - 1 of every block of ``blocks`` (:class:`BlockArrays`, width
    W = len(lanes), controller ``ctrl``), the blocks in parallel over the cores; block k
    reads the signal table ``tables[table_of[k]]`` (steps n0 .. n1 - 1), lane j of block k
    the noise ``noise[noise_of[k, j]]`` (:func:`noise_table`)."""
    for k in nb.prange(blocks.B.shape[0]):
        if n0 < blocks.n_steps[k]:
            sig = tables[blocks.table_of[k]]
            # an int64, as numba types k before the parfor (the loop's k is unsigned): one
            # compiled block, not two
            blk = np.int64(k)
            _run_block_exact(
                lanes, ctrl, feature, blocks, blk, sig, noise, a, b, c, trace_every, n0, n1
            )


@nb.njit(cache=True, parallel=True)
def run_blocks_fast(lanes, ctrl, feature, blocks, tables, noise, a, b, c, trace_every, n0, n1):
    """:func:`run_blocks_exact` in fast mode."""
    for k in nb.prange(blocks.B.shape[0]):
        if n0 < blocks.n_steps[k]:
            sig = tables[blocks.table_of[k]]
            blk = np.int64(k)  # see run_blocks_exact
            _run_block_fast(
                lanes, ctrl, feature, blocks, blk, sig, noise, a, b, c, trace_every, n0, n1
            )
