"""The member-per-thread kernel ("scalar" mode): every member its own closed loop, the members
in parallel over the cores.

It is the independent reference the lane kernel is tested against (exact mode gives its
numbers bit for bit, tests/test_lanes.py), and exact mode runs the members that would get a
block of one lane through it (:func:`tunebench.sim.blocks.run`'s ``narrow``). Unlike the lane
kernel it takes the controller as a run-time id, each member its own (the dispatch then holds
every law, one branch each): it needs no vector loop, and one kernel with every law compiles in
less than one per controller does, so a bench of three controllers compiles it once.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from tunebench.controllers import control_by_id, reads_friction_shape
from tunebench.model.integrators import Tableau, rk_step
from tunebench.model.observer import N_OBS_STATE, observe
from tunebench.model.plant import friction_shape
from tunebench.model.sensors import OBSERVER, VELOCITY, measure
from tunebench.model.signals import disturbance, reference_at
from tunebench.model.vecmath import fmax, fmin
from tunebench.sim import metrics
from tunebench.sim.common import (
    ABORTED,
    N_BASE_TRACE,
    TRACE_SUPPLY,
    Packed,
    divergence,
    valid_region_compiled,
)
from tunebench.sim.driver import drive, steps_done

__all__ = ["Carry", "ScalarRun", "run"]


class Carry(NamedTuple):
    """What the scalar kernel carries from one chunk of steps to the next, row i member i."""

    state: np.ndarray  # (batch, STATE_SIZE): the rig state
    cstate: np.ndarray  # (batch, largest state): the controller's state
    acc: np.ndarray  # (batch, metrics.N_ACC): the metrics' accumulators
    line: np.ndarray  # (batch, delay slots): the commands computed, not yet applied
    vel: np.ndarray  # (batch, 2): the velocity estimator's state
    obs: np.ndarray  # (batch, observer.N_OBS_STATE): the velocity observer's state
    trace: np.ndarray  # (batch, rows, columns): filled in place
    reason: np.ndarray  # (batch,) int64: divergence code, 0 while running
    step: np.ndarray  # (batch,) int64: the step it happened at, or -1
    rows: np.ndarray  # (batch,) int64: trace rows written

    def take(self, index: np.ndarray) -> Carry:
        return Carry(*(a[index] for a in self))

    def put(self, index: np.ndarray, part: Carry) -> None:
        for whole, values in zip(self, part, strict=True):
            whole[index] = values


@nb.njit(cache=True, inline="always")
def _trace_row(row, t, xd0, x, e, u, f, demand, applied, act, y2, s, traced):
    """One row of the trace (common.TRACE_COLUMNS)."""
    row[0] = t
    row[1] = xd0
    row[2] = x[0]
    row[3] = e
    row[4] = u
    row[5] = f
    row[6] = x[2]
    row[7] = x[3]
    row[8] = demand
    row[9] = applied
    row[10] = applied if act[1] == 0.0 else x[4]
    row[11] = y2
    for j in range(traced):
        row[N_BASE_TRACE + j] = s[j]
    row[TRACE_SUPPLY] = x[6]


@nb.njit(cache=True)
def _run_member(ctrl, p, carry, i, a, b, c, trace_every, n0, n1):
    """Steps n0 .. n1 - 1 of member i (of ``p``, a Packed), resumable: its row of ``carry``
    carries the loop from one call to the next.

    Returns (divergence reason or 0, the step it happened at or -1, trace rows written).
    """
    g, s, x, acc = p.gains[i], carry.cstate[i], carry.state[i], carry.acc[i]
    plant, model, act, dist, ref = p.plant[i], p.model[i], p.act[i], p.dist[i], p.ref[i]
    line, vel, trace_out, rows = carry.line[i], carry.vel[i], carry.trace[i], carry.rows[i]
    dt, sensor, seeds = p.dt[i], p.sensor[i], p.seeds[i]
    observer, obs = sensor[VELOCITY] == OBSERVER, carry.obs[i]
    u_max = act[0]
    delay = int(act[3])
    lo, hi, x_lo, x_hi = valid_region_compiled(
        plant.pressure_low, plant.pressure_high, plant.volume_1, plant.volume_2,
        plant.piston_area, plant.piston_area * plant.area_ratio,
    )  # fmt: skip
    for n in range(n0, n1):
        t = n * dt
        xd0, xd1, xd2, xd3 = reference_at(n, t, ref, p.ref_table)
        y1, y2, y3, y4 = measure(n, x, sensor, seeds, dt, vel)
        if observer:
            y1, y2 = observe(n, y1, y3, y4, p.observer[i], 0, obs, 0, 1)
        sf = friction_shape(y2, model.friction_slope) if reads_friction_shape(ctrl) else 0.0
        demand = control_by_id(
            ctrl, t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, 0, 0, 1, model, dt, u_max, sf,
            False,
        )  # fmt: skip
        u = fmin(fmax(demand, -u_max), u_max)
        if delay == 0:
            applied = u
        else:
            applied = line[n % delay]  # computed at step n - delay (0 before the first)
            line[n % delay] = u
        e = x[0] - xd0
        metrics.accumulate(acc, e, u, demand, u_max, applied)
        if trace_every > 0 and n % trace_every == 0 and rows < trace_out.shape[0]:
            f = disturbance(t, dist)
            _trace_row(trace_out[rows], t, xd0, x, e, u, f, demand, applied, act, y2, s,
                       p.traced[i])  # fmt: skip
            rows += 1
        rk_step(t, x, applied, dt, a, b, c, dist, plant, act)
        reason = divergence(x[0], x[1], x[2], x[3], x[4], x[5], x[6], u, lo, hi, x_lo, x_hi)
        if reason:
            return reason, n, rows
    return 0, -1, rows


@nb.njit(cache=True, parallel=True)
def _run_batch(p, carry, a, b, c, trace_every, n0, n1):
    """Steps n0 .. n1 - 1 of every member of ``p`` still running (a member stops at its
    n_steps or when it diverges), each with its controller ``p.cid[i]``; ``carry`` carries
    each loop between calls."""
    # the arrays it writes as variables of their own: numba's parfors drop a write to
    # ``carry.reason[i]`` inside the prange loop (measured: the array keeps its
    # old values, numba 0.68); _run_member, not parallel, writes through ``carry`` as it should
    reason, step, rows = carry.reason, carry.step, carry.rows
    for i in nb.prange(p.cid.shape[0]):
        end = min(n1, p.n_steps[i])
        if reason[i] == 0 and n0 < end:
            # i as an int64: numba types the call before the parfor with an int64 i and in
            # it with an unsigned one, and would compile _run_member twice
            reason[i], step[i], rows[i] = _run_member(
                p.cid[i], p, carry, np.int64(i), a, b, c, trace_every, n0, end
            )


def run(packed: Packed, tableau: Tableau, trace_every: int, trace_out: np.ndarray, chunk: int,
        abort=None) -> tuple:  # fmt: skip
    """The member-per-thread kernel over the whole batch: (accumulators, final state, reason,
    step, trace rows) per member; fills ``trace_out``."""
    runner = ScalarRun(packed, tableau, trace_every, trace_out)
    drive([runner], packed.n_steps, chunk, abort)
    return runner.results()[:5]


class ScalarRun:
    """The member-per-thread kernel over ``packed`` (batch members ``members``, default
    0..batch-1), resumable chunk by chunk (a runner of :mod:`tunebench.sim.driver`); members
    stopped early drop out of the kernel's batch, so that the threads share the survivors
    (the same numbers bit for bit: every member is its own loop)."""

    def __init__(self, packed: Packed, tableau: Tableau, trace_every: int,
                 trace_out: np.ndarray, members: np.ndarray | None = None):  # fmt: skip
        batch = packed.cid.shape[0]
        self.members = np.arange(batch) if members is None else members
        self.packed, self.tableau, self.trace_every = packed, tableau, trace_every
        self.carry = Carry(
            state=packed.x0.copy(),
            cstate=packed.cstate.copy(),
            acc=metrics.new_accumulators(batch),
            line=np.zeros((batch, packed.n_delay)),
            vel=np.zeros((batch, 2)),
            obs=np.zeros((batch, N_OBS_STATE)),
            trace=trace_out,  # filled in place
            reason=np.zeros(batch, dtype=np.int64),
            step=np.full(batch, -1, dtype=np.int64),
            rows=np.zeros(batch, dtype=np.int64),
        )
        self.live: np.ndarray | None = None  # the members still in the kernel; None: all

    def advance(self, n0, n1) -> None:
        tab, which = self.tableau, self.live
        if which is not None and which.size == 0:
            return
        if which is None:
            p, carry = self.packed, self.carry
        else:  # copies in, copies out
            p, carry = self.packed.take(which), self.carry.take(which)
        _run_batch(p, carry, tab.a, tab.b, tab.c, self.trace_every, n0, n1)
        if which is not None:
            self.carry.put(which, carry)

    def status(self, n1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(accumulators, steps done, divergence code) after step n1 - 1."""
        c = self.carry
        return c.acc, steps_done(c.reason, c.step, n1, self.packed.n_steps), c.reason

    def stop(self, stop: np.ndarray, n1) -> None:
        """Stop the members ``stop`` (a mask) after step n1 - 1."""
        c = self.carry
        done = steps_done(c.reason, c.step, n1, self.packed.n_steps)
        c.reason[stop] = ABORTED
        c.step[stop] = done[stop]
        self.live = np.flatnonzero((c.reason == 0) & (done < self.packed.n_steps))

    def results(self) -> tuple:
        """(accumulators, final state, reason, step, trace rows, trace)."""
        c = self.carry
        return c.acc, c.state, c.reason, c.step, c.rows, c.trace
