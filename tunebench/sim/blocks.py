"""The lane kernel's Python side: which members share a block, and the runner that steps the
blocks of one width and controller chunk by chunk (:mod:`tunebench.sim.driver`) and regroups
their survivors when an abort rule stops members.

The compiled kernel is :mod:`tunebench.sim.lanes`; ``simulate_batch`` calls :func:`run` with
the batch's packed arrays (:class:`tunebench.sim.common.Packed`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from tunebench.controllers import static_id
from tunebench.model.integrators import Tableau
from tunebench.model.plant import N_PAPER
from tunebench.model.sensors import NOISE_STD, P_NOISE_STD, VELOCITY, reads_true_state
from tunebench.sim import lanes, metrics
from tunebench.sim.common import ABORTED, STATE_SIZE, Packed, valid_region
from tunebench.sim.driver import collect, drive, steps_done
from tunebench.sim.lanes import (
    N_SIG,
    N_X,
    R_ACC,
    R_ACT,
    R_G,
    R_LIM,
    R_LINE,
    R_OBS,
    R_P,
    R_REASON,
    R_REST,
    R_S,
    R_SEN,
    R_SUP,
    R_X,
    SIGNAL_WINDOW,
    W_EXACT,
    W_FAST,
    BlockArrays,
    block_layout,
)

__all__ = ["Blocks", "block_keys", "kernels_used", "run"]


def run(
    packed: Packed,
    tableau: Tableau,
    trace_every: int,
    trace_out: np.ndarray,
    chunk: int,
    fast: bool = False,
    narrow: Callable[[np.ndarray], object] | None = None,
    abort: Callable | None = None,
) -> tuple:
    """Simulate the batch (``packed``) in blocks of lanes; ``fast``: fast mode (the own
    arctangent, FMA), else exact. ``narrow(members)``: how to run the members that would get a
    block of one lane each: a runner (:mod:`tunebench.sim.driver`) for those members; exact
    mode passes the scalar kernel, which gives the same numbers bit for bit, so that small
    batches never compile the one-lane kernel (minutes cold). Without it (fast mode) they run
    in padded blocks of the batch's width, which is then the one width compiled.

    ``abort(acc, done, reason)``, consulted after every chunk of steps with every member's
    accumulators, steps done and divergence code (see ``batch.Abort``), returns which members
    to stop; those still running stop (reason ``ABORTED``, their step the steps done) and the
    survivors are regrouped into full blocks (:meth:`Blocks.stop`).

    Returns (accumulators, final state, divergence reason, its step or -1, trace rows) per
    member, and fills ``trace_out``: what the scalar kernel returns.
    """
    true_state = np.array([reads_true_state(row) for row in packed.sensor], dtype=np.bool_)
    inputs = LaneInputs(packed, block_keys(packed, true_state), true_state, _rows_in(packed))
    runners = []
    for width, layout, kinds in _layout(packed, inputs.keys, fast, narrow is not None):
        if width == 1 and narrow is not None:  # members alone: the scalar kernel
            runners.append(narrow(np.array([block[0] for block in layout], dtype=np.int64)))
            continue
        for kind in sorted(set(kinds)):
            of_kind = [block for block, k in zip(layout, kinds, strict=True) if k == kind]
            runners.append(
                Blocks(width, kind, of_kind, inputs, trace_out, trace_every, tableau, fast)
            )
    drive(runners, packed.n_steps, chunk, abort)
    return collect(runners, packed.cid.shape[0], trace_out, trace_every)


def _layout(packed: Packed, keys: list[tuple], fast: bool, narrow: bool) -> list[tuple]:
    """:func:`~tunebench.sim.lanes.block_layout` of the batch, each width's blocks with their
    kinds: (controller id, machine's code or not) of each block (a block's lane 0 is a real
    member), one lane kernel per kind."""
    out = []
    for width, layout in block_layout(keys, W_FAST if fast else W_EXACT, narrow=narrow):
        kinds = [(int(packed.cid[b[0]]), bool(packed.plant[b[0]]["machine"])) for b in layout]
        out.append((width, layout, kinds))
    return out


def kernels_used(packed: Packed, fast: bool, narrow: bool) -> set[tuple[int, bool]]:
    """The compiled kernels :func:`run` calls for ``packed``: (controller id, machine's code)
    per lane kernel, and (-1, False) for the scalar kernel (members alone, ``narrow``)."""
    true_state = np.array([reads_true_state(row) for row in packed.sensor], dtype=np.bool_)
    used: set[tuple[int, bool]] = set()
    for width, _, kinds in _layout(packed, block_keys(packed, true_state), fast, narrow):
        used |= {(-1, False)} if width == 1 and narrow else set(kinds)
    return used


ALIGN = 64  # bytes: a cache line, and a 512-bit vector


def aligned(a: np.ndarray) -> np.ndarray:
    """A C-contiguous copy of ``a`` whose first element starts on an :data:`ALIGN`-byte
    boundary. numpy places a large array 16 bytes past a cache line's start more often than
    not; a block of 8 doubles then straddles two lines and every 512-bit load or store of
    the lane loops splits in two: 1.16x slower (issue 26), and a timing that varies run to
    run with where the allocator put the array. A block's row is W x rows doubles, a
    multiple of 64 bytes, so every block of an aligned array starts aligned."""
    buf = np.empty(a.nbytes + ALIGN, dtype=np.uint8)
    start = -buf.ctypes.data % ALIGN
    out = buf[start : start + a.nbytes].view(a.dtype).reshape(a.shape)
    out[...] = a
    return out


def block_keys(packed: Packed, true_state: np.ndarray) -> list[tuple]:
    """What a block's members must share: the controller, the signals, dt, the number of
    steps, the believed model, the delay and the loop's branches (instant valve or spool,
    velocity estimate, position and pressure noise on, sensors that read the true state, the
    machine's code)."""
    p = packed
    return [
        (
            p.cid[i],
            p.ref[i].tobytes(),
            p.dist[i].tobytes(),
            p.dt[i],
            p.n_steps[i],
            p.model[i].tobytes(),
            p.act[i, 3],
            p.act[i, 1] == 0.0,
            p.sensor[i, VELOCITY],
            p.sensor[i, NOISE_STD] > 0.0,
            p.sensor[i, P_NOISE_STD] > 0.0,
            true_state[i],
            p.plant[i]["machine"] != 0.0,
        )
        for i in range(p.cid.shape[0])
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
    ...)): ((seeds, on) per stream, for :func:`lanes.noise_table`), and each lane's stream
    (blocks, width). Lanes without noise get stream 0 and never read it."""
    on = np.stack([sensor[..., NOISE_STD] > 0.0, sensor[..., P_NOISE_STD] > 0.0], axis=-1)
    noisy = on.any(axis=-1)
    keys = np.concatenate([seeds.view(np.int64), on.astype(np.int64)], axis=-1)[noisy]
    unique, index = np.unique(keys, axis=0, return_inverse=True)
    noise_of = np.zeros(seeds.shape[:2], dtype=np.int64)
    noise_of[noisy] = index.ravel()
    stream_seeds = np.ascontiguousarray(unique[:, :3]).view(np.uint64)
    return (stream_seeds, unique[:, 3:].astype(np.bool_)), noise_of


def _rows_in(packed: Packed) -> dict[int, np.ndarray]:
    """Row -> per-member values: what a lane starts with (the other rows start at 0)."""
    plant = packed.plant
    batch = plant.shape[0]
    limits = valid_region(
        plant["pressure_low"], plant["pressure_high"], plant["volume_1"],
        plant["volume_2"], plant["piston_area"], plant["piston_area"] * plant["area_ratio"],
    )  # fmt: skip
    return {
        R_X: packed.x0[:, :N_X],
        R_SUP: packed.x0[:, N_X:],  # p_s (lanes.R_SUP)
        R_S: packed.cstate,
        R_G: packed.gains,
        R_P: np.stack([plant[name] for name in plant.dtype.names[:N_PAPER]], axis=1),
        R_REST: np.stack([plant[name] for name in plant.dtype.names[N_PAPER:]], axis=1),
        R_ACT: packed.act,
        R_SEN: packed.sensor,
        R_OBS: packed.observer,
        R_ACC: metrics.new_accumulators(batch),
        R_LIM: np.stack(limits, axis=1),
    }


class LaneInputs(NamedTuple):
    """What every runner of a batch's blocks starts from."""

    packed: Packed
    keys: list[tuple]  # block_keys: members with equal keys may share a block
    true_state: np.ndarray  # (batch,) bool: the member's sensors read the true state
    rows_in: dict[int, np.ndarray]  # _rows_in: a lane's first values, by row


class Blocks:
    """The blocks of one width and one controller in flight, resumable chunk by chunk (a
    runner of :mod:`tunebench.sim.driver`).

    Every lane's state is its column of its block's array (``B``, (blocks, rows x width)), its
    trace and trace-row count, its noise stream and its signal table
    (:func:`lanes.noise_table`, :func:`lanes.signal_table`, shared); a lane's arithmetic never
    reads another lane's, so moving a lane to another block (:meth:`stop`, which regroups the
    survivors into full blocks) leaves its numbers bit for bit as they were. ``members``: the
    batch members of these blocks, the order of :meth:`status` and :meth:`results`.
    """

    def __init__(self, width, kind, layout, inputs, trace_out, trace_every, tableau, fast):
        """``kind``: (controller id, whether its blocks have the machine's code)."""
        p = inputs.packed
        cid, machine = kind
        self.width, self.ctrl, self.keys = width, static_id(cid), inputs.keys
        self.feature = lanes.MACHINE_ON if machine else lanes.MACHINE_OFF
        self.n_rows = R_LINE + p.n_delay
        self.trace_every, self.tableau, self.fast = trace_every, tableau, fast
        self.packed, self.true_state = p, inputs.true_state
        lane_member = np.array(layout, dtype=np.int64).ravel()  # -1: a padding lane
        self.members = lane_member[lane_member >= 0]
        pos = np.full(len(self.keys), -1, dtype=np.int64)
        pos[self.members] = np.arange(self.members.size)
        # a padding lane runs a copy of the last real member of its block (the same key)
        take = np.array(layout, dtype=np.int64)
        take = np.where(take >= 0, take, take.max(axis=1, keepdims=True)).ravel()
        lanes_in = np.zeros((take.size, self.n_rows))
        for r, values in inputs.rows_in.items():
            lanes_in[:, r : r + values.shape[1]] = values[take]
        lanes_in[:, R_REASON + 1] = -1.0
        trace = trace_out[take] if trace_every else np.zeros((take.size, 0, trace_out.shape[2]))
        # the shared signal tables and noise streams, and each lane's (kept through regroups)
        self.signals, lane_signal = _signal_sources(p.ref[take], p.dist[take], p.dt[take])
        self.streams, noise_of = _noise_sources(p.seeds[take][None], p.sensor[take][None])
        self.tables = self.noise = None
        self._pack(
            np.where(lane_member >= 0, pos[np.maximum(lane_member, 0)], -1), take, lanes_in,
            trace, np.zeros(take.size, dtype=np.int64), lane_signal, noise_of[0],
        )  # fmt: skip
        m = self.members.size
        self.acc = np.empty((m, metrics.N_ACC))
        self.state = np.empty((m, STATE_SIZE))
        self.reason = np.zeros(m, dtype=np.int64)
        self.step = np.full(m, -1, dtype=np.int64)
        self.rows = np.zeros(m, dtype=np.int64)
        self.trace = np.zeros((m, *trace.shape[1:]))

    def _pack(self, lane_pos, lane_member, lanes_in, trace, rows, lane_signal, lane_noise):
        """Lane-major arrays (lane, ...) -> the kernel's BlockArrays, width lanes a block."""
        w, nb_ = self.width, lane_pos.size // self.width
        self.lane_pos = lane_pos  # position in ``members`` of each lane, -1: padding
        self.lane_member = lane_member  # the batch member each lane runs (padding: a copy)
        self.lane_signal, self.lane_noise = lane_signal, lane_noise
        first = lane_member.reshape(nb_, w)[:, 0]
        p = self.packed
        by_block = lanes_in.reshape(nb_, w, self.n_rows).transpose(0, 2, 1)
        self.blocks = BlockArrays(
            dt=p.dt[first],
            n_steps=p.n_steps[first],
            model=np.stack([p.model[first][name] for name in p.model.dtype.names], axis=1),
            delay=p.act[first, 3].astype(np.int64),
            true_state=self.true_state[first],
            traced=p.traced[first],
            table_of=np.ascontiguousarray(lane_signal.reshape(nb_, w)[:, 0]),
            noise_of=np.ascontiguousarray(lane_noise.reshape(nb_, w)),
            B=aligned(by_block.reshape(nb_, self.n_rows * w)),
            trace=trace.reshape(nb_, w, *trace.shape[1:]),
            rows=rows.reshape(nb_, w),
        )

    def _lanes(self) -> np.ndarray:
        """The block arrays as lane-major rows: (lanes, rows)."""
        B = self.blocks.B
        by_lane = B.reshape(B.shape[0], self.n_rows, self.width).transpose(0, 2, 1)
        return by_lane.reshape(B.shape[0] * self.width, self.n_rows)

    def _lane_trace(self) -> np.ndarray:
        return self.blocks.trace.reshape(self.lane_pos.size, *self.blocks.trace.shape[2:])

    def advance(self, n0, n1) -> None:
        """Steps n0 .. n1 - 1, in windows of the shared signal and noise tables (none past
        the blocks' last step: a chunk of a small batch is millions of steps long)."""
        blocks = self.blocks
        if blocks.B.shape[0] == 0:
            return
        n1 = min(n1, int(blocks.n_steps.max()))
        if n1 <= n0:
            return
        window = min(n1 - n0, SIGNAL_WINDOW)
        if self.tables is None or self.tables.shape[1] != window:
            self.tables = np.empty((len(self.signals), window, N_SIG))
            self.noise = np.zeros((len(self.streams[0]), 3, window))
        kernel = lanes.run_blocks_fast if self.fast else lanes.run_blocks_exact
        t, shape = self.tableau, (0,) * self.width
        for w0 in range(n0, n1, window):
            for table, (r, d, h) in zip(self.tables, self.signals, strict=True):
                lanes.signal_table(r, self.packed.ref_table, d, h, t.c, w0, table)
            if len(self.noise):
                lanes.noise_table(*self.streams, w0, self.fast, self.noise)
            kernel(
                shape, self.ctrl, self.feature, blocks, self.tables, self.noise, t.a, t.b, t.c,
                self.trace_every, w0, min(w0 + window, n1),
            )  # fmt: skip

    def _harvest(self, which: np.ndarray) -> None:
        """Copy the lanes ``which`` (real lanes, a mask over lanes) into the outputs."""
        lanes_now = self._lanes()[which]
        pos = self.lane_pos[which]
        self.acc[pos] = lanes_now[:, R_ACC : R_ACC + metrics.N_ACC]
        self.state[pos, :N_X] = lanes_now[:, R_X : R_X + N_X]
        self.state[pos, N_X:] = lanes_now[:, R_SUP : R_SUP + STATE_SIZE - N_X]
        keep = self.reason[pos] != ABORTED  # an aborted member keeps its reason and step
        self.reason[pos[keep]] = lanes_now[keep, R_REASON].astype(np.int64)
        self.step[pos[keep]] = lanes_now[keep, R_REASON + 1].astype(np.int64)
        self.rows[pos] = self.blocks.rows.ravel()[which]
        if self.trace_every:
            self.trace[pos] = self._lane_trace()[which]

    def status(self, n1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(accumulators, steps done, divergence code) of ``members`` after step n1 - 1."""
        real = self.lane_pos >= 0
        lanes_now = self._lanes()[real]
        pos = self.lane_pos[real]
        self.acc[pos] = lanes_now[:, R_ACC : R_ACC + metrics.N_ACC]
        self.reason[pos] = lanes_now[:, R_REASON].astype(np.int64)
        self.step[pos] = lanes_now[:, R_REASON + 1].astype(np.int64)
        n_steps = self.packed.n_steps[self.members]
        return self.acc, steps_done(self.reason, self.step, n1, n_steps), self.reason

    def stop(self, stop: np.ndarray, n1) -> None:
        """Stop the members ``stop`` (a mask over ``members``) after step n1 - 1; the lanes
        still running are regrouped: by key, ``width`` a block, the last block of a key padded
        with copies of its last lane (any member the kernel no longer runs is harvested)."""
        real = self.lane_pos >= 0
        if not stop.any() or not real.any():
            return
        n_steps = self.packed.n_steps[self.members]
        done = steps_done(self.reason, self.step, n1, n_steps)
        self.reason[stop] = ABORTED
        self.step[stop] = done[stop]
        lanes_now = self._lanes()
        pos = np.maximum(self.lane_pos, 0)
        running = real & (lanes_now[:, R_REASON] == 0.0) & (self.reason[pos] == 0)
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
            np.array(lane_pos, dtype=np.int64), self.lane_member[order], lanes_now[order],
            self._lane_trace()[order], self.blocks.rows.ravel()[order],
            self.lane_signal[order], self.lane_noise[order],
        )  # fmt: skip

    def results(self) -> tuple:
        """(accumulators, final state, reason, step, trace rows, trace) of ``members``."""
        self._harvest(self.lane_pos >= 0)
        return self.acc, self.state, self.reason, self.step, self.rows, self.trace
