"""The batch simulator: many closed loops (gain sets x scenarios x plant samples) in one call.

Each batch member is one closed loop: a 5 kHz digital controller (u computed once per step from
the measured signals, :mod:`tunebench.model.sensors`) whose demand is clipped, delayed and held over
the step (:mod:`tunebench.model.actuator`), driving the valve spool and the plant of Eq. (1),
integrated together with an explicit Runge-Kutta step. Members are independent; those that
share a scenario are stepped together in blocks of SIMD lanes (:mod:`tunebench.sim.lanes`), the
blocks in parallel over the cores; a single run is a batch of one through the same compiled
code, so member i of a batch reproduces the single run of member i bit for bit. Metrics are
accumulated on the fly (memory O(batch)); a decimated trace can be asked for.

A member diverges when its state is not finite, a chamber pressure leaves
[p_r - (p_s - p_r), p_s + (p_s - p_r)], or the piston leaves the cylinder (a chamber volume
<= 0). It is then stopped, flagged with when and why (``diverged_t``, ``diverged_reason``),
and its metrics are +inf; the others are untouched.

An :class:`Abort` rule, consulted between chunks of steps with every member's accumulators,
may stop members early (the tuner's ``--early-abort``): they are flagged (``aborted``,
``aborted_step``) with NaN metrics, and the survivors are regrouped (full blocks of lanes, or
the scalar kernel's threads over the survivors) with their numbers bit for bit unchanged.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numba as nb
import numpy as np
import pandas as pd

from tunebench.controllers import Controller, GainError, control, get_controller
from tunebench.model.actuator import largest_stable_bandwidth
from tunebench.model.integrators import RK4, TABLEAUS, Tableau, rk_step
from tunebench.model.plant import PLANT_DTYPE, PlantParams
from tunebench.model.scenario import Scenario, ScenarioError, load_scenario, plant_overrides
from tunebench.model.sensors import N_SLOTS, measure
from tunebench.model.signals import disturbance, disturbance_table, reference
from tunebench.model.vecmath import fmax, fmin
from tunebench.sim import lanes, metrics

__all__ = [
    "ABORTED",
    "DIVERGENCE_REASONS",
    "MODES",
    "TRACE_COLUMNS",
    "Abort",
    "Member",
    "Result",
    "simulate",
    "simulate_batch",
]

TRACE_COLUMNS: tuple[str, ...] = (
    "t",
    "x_d",
    "x_p",
    "e",
    "u",
    "f",
    "p1",
    "p2",
    "u_demand",
    "u_applied",
    "x_v",
    "v_measured",
    "theta_hat_1",
    "theta_hat_2",
    "theta_hat_3",
    "theta_hat_4",
)
_N_BASE_TRACE = 12
STATE_SIZE = 6  # x_p, x_p', p1, p2 (Eq. 1), then the spool x_v, x_v' (actuator.py)
# Why a member stopped (column "diverged_reason" of the metrics table).
DIVERGENCE_REASONS = (
    "-",
    "state not finite",
    "chamber pressure out of range",
    "piston left the cylinder",
)
_NOT_FINITE, _PRESSURE, _STROKE = 1, 2, 3
ABORTED = lanes.ABORTED  # stopped early by an Abort (reason code 4; not a divergence)
# How a batch is stepped (simulate_batch's ``mode``). "exact" (the default): blocks of members
# in SIMD lanes (tunebench/sim/lanes.py), bit for bit the numbers of "scalar", the member-per-thread
# kernel below, which stays as the independent reference the lane kernel is tested against.
# "fast": the lane kernel with its own arctangent and FMA, within 1e-9 relative of "exact" on
# every metric (not bit for bit: committed results and studies are in exact numbers).
MODES = ("exact", "fast", "scalar")


@nb.njit(cache=True)
def _divergence(x, u, lo, hi, x_lo, x_hi):
    """0 while the member is in the plant's valid region, else the reason's code."""
    for j in range(x.shape[0]):
        if not math.isfinite(x[j]):
            return _NOT_FINITE
    if not math.isfinite(u):
        return _NOT_FINITE
    if not (lo <= x[2] <= hi and lo <= x[3] <= hi):
        return _PRESSURE
    if not x_lo < x[0] < x_hi:
        return _STROKE
    return 0


@nb.njit(cache=True)
def _run_member(
    cid, g, s, plant, model, x, ref, dist, dt, n0, n1, act, sensor, seeds,
    a, b, c, traced_state, trace_every, acc, line, vel, trace_out, rows,
):  # fmt: skip
    """Steps n0 .. n1 - 1 of one closed loop, resumable: ``x`` (the rig state), ``s`` (the
    controller's), ``acc`` (the metrics'), ``line`` (the delay line: commands computed, not
    yet applied) and ``vel`` (the velocity estimator's) carry it from one call to the next.

    Returns (divergence reason or 0, the step it happened at or -1, trace rows written).
    """
    u_max = act[0]
    delay = int(act[3])
    lo = plant.return_pressure - (plant.supply_pressure - plant.return_pressure)
    hi = plant.supply_pressure + (plant.supply_pressure - plant.return_pressure)
    x_lo = -plant.volume_1 / plant.piston_area
    x_hi = plant.volume_2 / plant.piston_area
    for n in range(n0, n1):
        t = n * dt
        xd0, xd1, xd2, xd3 = reference(t, ref[0], ref[1], ref[2])
        y1, y2, y3, y4 = measure(n, x, sensor, seeds, dt, vel)
        demand = control(cid, t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, model, dt, u_max)
        u = fmin(fmax(demand, -u_max), u_max)
        if delay == 0:
            applied = u
        else:
            applied = line[n % delay]  # computed at step n - delay (0 before the first)
            line[n % delay] = u
        e = x[0] - xd0
        metrics.accumulate(acc, e, u, demand, u_max, applied)
        if trace_every > 0 and n % trace_every == 0 and rows < trace_out.shape[0]:
            row = trace_out[rows]
            row[0] = t
            row[1] = xd0
            row[2] = x[0]
            row[3] = e
            row[4] = u
            row[5] = disturbance(t, dist)
            row[6] = x[2]
            row[7] = x[3]
            row[8] = demand
            row[9] = applied
            row[10] = applied if act[1] == 0.0 else x[4]
            row[11] = y2
            for j in range(traced_state):
                row[_N_BASE_TRACE + j] = s[j]
            rows += 1
        rk_step(t, x, applied, dt, a, b, c, dist, plant, act)
        reason = _divergence(x, u, lo, hi, x_lo, x_hi)
        if reason:
            return reason, n, rows
    return 0, -1, rows


@nb.njit(cache=True, parallel=True)
def _run_batch(
    cid, gains, cstate, plant, model, state, ref, dist, dt, n_steps, act, sensor, seeds,
    a, b, c, traced_state, trace_every, acc, line, vel, trace_out, reason, step, rows, n0, n1,
):  # fmt: skip
    """Steps n0 .. n1 - 1 of every member still running (a member stops at its n_steps or
    when it diverges); the per-member arrays carry each loop between calls."""
    for i in nb.prange(cid.shape[0]):
        end = min(n1, n_steps[i])
        if reason[i] == 0 and n0 < end:
            reason[i], step[i], rows[i] = _run_member(
                cid[i], gains[i], cstate[i], plant[i], model[i], state[i], ref[i], dist[i],
                dt[i], n0, end, act[i], sensor[i], seeds[i], a, b, c, traced_state[i],
                trace_every, acc[i], line[i], vel[i], trace_out[i], rows[i],
            )  # fmt: skip


@nb.njit(cache=True)
def _finish(acc, dt, reason, metrics_out):
    """The metrics of every member; +inf for a diverged one, NaN for one stopped early."""
    for i in range(acc.shape[0]):
        if reason[i] == ABORTED:
            metrics_out[i, :] = np.nan
        elif reason[i]:
            metrics_out[i, :] = np.inf
        else:
            metrics.finalize(acc[i], dt[i], metrics_out[i])


@nb.njit(cache=True)
def _new_accumulators(batch):
    acc = np.zeros((batch, metrics.new_accumulator().shape[0]))
    for i in range(batch):
        acc[i] = metrics.new_accumulator()
    return acc


# Member-steps per compiled call: a long batch runs in chunks of steps so that Ctrl-C is
# answered between two chunks (~0.1-0.5 s apart on 2 cores) instead of after the whole run.
CHUNK_MEMBER_STEPS = 2_000_000


@dataclasses.dataclass(frozen=True)
class Abort:
    """Stop members early: ``stop(acc, done, reason)`` is called between chunks of steps with
    every member's metric accumulators (batch, metrics.N_ACC), the steps it has run (batch,)
    and its divergence code (batch,; 0 while running, ``ABORTED`` once stopped) and returns a
    boolean mask (batch,) of the members to stop; a member that is no longer running (at its
    end, diverged, stopped) is left as it is. ``every``: at most that many steps between two
    calls (default: the chunk, ``CHUNK_MEMBER_STEPS // batch`` steps).

    A stopped member is flagged in the metrics table (``aborted``, ``aborted_step``: the steps
    it ran, ``aborted_t`` = aborted_step dt) and its metrics are NaN (a diverged one's are
    +inf); the others are bit for bit what they are without an Abort.
    """

    stop: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    every: int | None = None


@dataclasses.dataclass(frozen=True)
class Member:
    """One closed loop of a batch: a scenario, a controller and its (partial) gains.

    ``controller``: a registered controller, or its name, resolved here once (a bad name raises
    GainError); the member carries the controller, not its name.
    """

    scenario: Scenario
    controller: type[Controller]
    gains: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    plant: Mapping[str, float] = dataclasses.field(default_factory=dict)  # true-plant overrides
    label: str = ""  # names the gain set in tables; default "paper" for no overrides

    def __post_init__(self) -> None:
        object.__setattr__(self, "controller", get_controller(self.controller))


@dataclasses.dataclass
class Result:
    """What a batch returns; row i of every array belongs to member i."""

    members: list[Member]
    metrics: pd.DataFrame  # identification, METRICS, diverged, diverged_t, diverged_reason
    final_state: np.ndarray  # (batch, 6): x_p, x_p', p1, p2, x_v, x_v' at the end/divergence
    trace: np.ndarray | None  # (batch, rows, len(TRACE_COLUMNS)), NaN past each member's rows
    trace_rows: np.ndarray  # (batch,) rows written per member

    def trace_frame(self, i: int) -> pd.DataFrame:
        """Member i's decimated trace as a DataFrame with TRACE_COLUMNS."""
        if self.trace is None:
            raise ValueError("simulated without trace=True")
        return pd.DataFrame(self.trace[i, : self.trace_rows[i]], columns=list(TRACE_COLUMNS))


def true_plant_of(member: Member, index: int) -> PlantParams:
    """The member's true plant: its scenario's ``[plant]`` with the member's overrides, checked
    like a scenario file's ``[plant]`` table (one-line error naming the member and the key)."""
    if not member.plant:
        return member.scenario.plant
    if not isinstance(member.plant, Mapping):
        raise ScenarioError(f"plants[{index}]: must be a dict of plant field -> value")
    return plant_overrides(member.scenario.plant, member.plant, f"plants[{index}]")


@functools.lru_cache(maxsize=64)
def _stable_bandwidth(damping: float, dt: float, tableau: str) -> float:
    tab = TABLEAUS[tableau]
    return largest_stable_bandwidth(damping, dt, tab.a, tab.b)


def _check_spool(sc: Scenario, tableau: Tableau) -> None:
    """The scenario's spool must be stable under ``tableau`` (files are checked for RK4)."""
    limit = _stable_bandwidth(sc.actuator.damping, sc.dt, tableau.name)
    if sc.actuator.bandwidth > limit:
        raise ScenarioError(
            f"{sc.source or sc.name}: key 'actuator.bandwidth' = {sc.actuator.bandwidth:g} Hz"
            f" is unstable under {tableau.name} at dt = {sc.dt:g} s (largest stable:"
            f" {limit:.6g} Hz)"
        )


def simulate_batch(
    members: Sequence[Member],
    *,
    trace: bool = False,
    trace_every: int = 10,
    tableau: Tableau = RK4,
    mode: str = "exact",
    abort: Abort | None = None,
) -> Result:
    """Simulate every member in one compiled, parallel call.

    ``trace_every``: record the trace every that many steps (10 = every 2 ms at dt = 0.2 ms).
    ``mode``: one of :data:`MODES`: "exact" and "scalar" give the same numbers bit for bit,
    "fast" agrees with them to 1e-9 relative. ``abort``: stop members early (:class:`Abort`);
    in every mode the survivors are regrouped (full blocks of lanes, or the scalar kernel's
    threads over the survivors only) and their numbers stay bit for bit.
    """
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} (modes: {', '.join(MODES)})")
    if not members:
        raise ValueError("empty batch")
    batch = len(members)
    resolved = []
    for m in members:
        ctrl = m.controller
        resolved.append((ctrl, ctrl.resolve(m.gains, m.scenario.model)))
    width = max(ctrl.width() for ctrl, _ in resolved)
    state_size = max(1, *(ctrl.state_size for ctrl, _ in resolved))
    n_dist = max(1, *(len(m.scenario.disturbances) for m in members))

    cid = np.array([ctrl.id for ctrl, _ in resolved], dtype=np.int64)
    gains = np.zeros((batch, width))
    cstate = np.zeros((batch, state_size))
    traced = np.zeros(batch, dtype=np.int64)
    plant = np.zeros(batch, dtype=PLANT_DTYPE)
    model = np.zeros(batch, dtype=PLANT_DTYPE)
    x0 = np.zeros((batch, STATE_SIZE))
    ref = np.zeros((batch, 3))
    dist = np.zeros((batch, n_dist, 5))
    dt = np.zeros(batch)
    n_steps = np.zeros(batch, dtype=np.int64)
    act = np.zeros((batch, 4))
    sensor = np.zeros((batch, N_SLOTS))
    seeds = np.zeros((batch, 3), dtype=np.uint64)
    # what a scenario or a plant gives is packed once per distinct object, not once per member
    # (a tuning batch is many gain sets on a few scenarios); ``members`` keeps them alive
    scenario_rows: dict[int, tuple] = {}
    plant_rows: dict[tuple[int, int], tuple] = {}
    for i, (m, (ctrl, values)) in enumerate(zip(members, resolved, strict=True)):
        sc = m.scenario
        vec = ctrl.pack(values)
        gains[i, : vec.size] = vec
        st = ctrl.initial_state(values)
        cstate[i, : st.size] = st
        traced[i] = ctrl.traced_state
        rows = scenario_rows.get(id(sc))
        if rows is None:
            if not sc.actuator.instant:
                _check_spool(sc, tableau)
            rows = scenario_rows[id(sc)] = (
                sc.model.to_record(),
                sc.reference.as_array(),
                disturbance_table(sc.disturbances, n_dist),
                sc.actuator.as_array(),
                sc.sensor.as_array(sc.dt),
                sc.sensor.stream_seeds(),
            )
        model[i], ref[i], dist[i], act[i], sensor[i], seeds[i] = rows
        dt[i] = sc.dt
        n_steps[i] = sc.n_steps
        true_plant = true_plant_of(m, i)
        key = id(true_plant), id(sc)
        if key not in plant_rows:
            plant_rows[key] = (true_plant, true_plant.to_record(), sc.initial_state(true_plant))
        plant[i], x0[i] = plant_rows[key][1:]

    if trace:
        if trace_every < 1:
            raise ValueError("trace_every must be >= 1")
        n_rows = int(max(-(-n // trace_every) for n in n_steps))
        trace_out = np.full((batch, n_rows, len(TRACE_COLUMNS)), np.nan)
    else:
        trace_out = np.zeros((batch, 0, len(TRACE_COLUMNS)))
    metrics_out = np.zeros((batch, len(metrics.METRICS)))
    n_delay = max(1, int(act[:, 3].max()))
    chunk = max(1, CHUNK_MEMBER_STEPS // batch)
    if abort is not None and abort.every is not None:
        if isinstance(abort.every, bool) or not int(abort.every) >= 1:
            raise ValueError(f"abort.every must be >= 1 step, got {abort.every!r}")
        chunk = min(chunk, int(abort.every))
    stop = None if abort is None else abort.stop
    args = (cid, gains, cstate, plant, model, x0, ref, dist, dt, n_steps, act, sensor, seeds)
    every = trace_every if trace else 0
    if mode == "scalar":
        acc, final_out, reason, step, rows = _scalar(
            *args, traced, tableau, every, trace_out, n_delay, chunk, stop
        )
    else:

        def narrow(i: np.ndarray) -> _ScalarRun:
            """Members on their own: the scalar kernel (exact mode's numbers, bit for bit)."""
            return _ScalarRun(*(a[i] for a in args), traced[i], tableau, every, trace_out[i],
                              n_delay, members=i)  # fmt: skip

        acc, final_out, reason, step, rows = lanes.run(
            *args,
            traced,
            tableau,
            every,
            trace_out,
            n_delay,
            chunk,
            _new_accumulators(batch),
            fast=mode == "fast",
            narrow=None if mode == "fast" else narrow,
            abort=stop,
        )
    _finish(acc, dt, reason, metrics_out)

    table = pd.DataFrame(
        {
            "scenario": [m.scenario.name for m in members],
            "controller": [m.controller.name for m in members],
            "gains": [m.label or ("paper" if not m.gains else "custom") for m in members],
        }
    )
    table = pd.concat([table, pd.DataFrame(metrics_out, columns=list(metrics.METRICS))], axis=1)
    aborted = reason == ABORTED
    diverged = (reason > 0) & ~aborted
    table["diverged"] = diverged
    # when (s, the control instant after which the state left the valid region) and why
    table["diverged_t"] = np.where(diverged, (step + 1) * dt, np.nan)
    table["diverged_reason"] = [DIVERGENCE_REASONS[r] if d else "-" for r, d in zip(
        reason, diverged, strict=True)]  # fmt: skip
    if abort is not None:  # the columns exist only when asked for: other tables stay as they were
        table["aborted"] = aborted
        table["aborted_step"] = np.where(aborted, step, -1)
        table["aborted_t"] = np.where(aborted, step * dt, np.nan)
    table["sample"] = [m.scenario.sample for m in members]
    return Result(
        members=list(members),
        metrics=table,
        final_state=final_out,
        trace=trace_out if trace else None,
        trace_rows=rows,
    )


def _scalar(
    cid, gains, cstate, plant, model, x0, ref, dist, dt, n_steps, act, sensor, seeds,
    traced, tableau, trace_every, trace_out, n_delay, chunk, abort=None,
):  # fmt: skip
    """The member-per-thread kernel: (accumulators, final state, reason, step, trace rows)."""
    runner = _ScalarRun(
        cid, gains, cstate, plant, model, x0, ref, dist, dt, n_steps, act, sensor, seeds,
        traced, tableau, trace_every, trace_out, n_delay,
    )  # fmt: skip
    lanes.drive([runner], n_steps, chunk, abort)
    return runner.results()[:5]


class _ScalarRun:
    """The member-per-thread kernel over ``members`` (default 0..batch-1), resumable chunk by
    chunk (:func:`tunebench.sim.lanes.drive`); members stopped early drop out of the kernel's
    batch, so that the threads share the survivors (the same numbers bit for bit: every
    member is its own loop)."""

    def __init__(
        self, cid, gains, cstate, plant, model, x0, ref, dist, dt, n_steps, act, sensor, seeds,
        traced, tableau, trace_every, trace_out, n_delay, members=None,
    ):  # fmt: skip
        batch = cid.shape[0]
        self.members = np.arange(batch) if members is None else members
        self.inputs = [cid, gains, cstate, plant, model]
        self.signals = [ref, dist, dt, n_steps, act, sensor, seeds]
        self.n_steps = n_steps
        self.tableau, self.traced, self.trace_every = tableau, traced, trace_every
        self.state = x0.copy()  # the rig state of every member, carried from chunk to chunk
        self.acc = _new_accumulators(batch)
        self.line = np.zeros((batch, n_delay))
        self.vel = np.zeros((batch, 2))
        self.trace = trace_out  # filled in place
        self.reason = np.zeros(batch, dtype=np.int64)
        self.step = np.full(batch, -1, dtype=np.int64)
        self.rows = np.zeros(batch, dtype=np.int64)
        self.live: np.ndarray | None = None  # the members still in the kernel; None: all

    def _mutable(self) -> list[np.ndarray]:
        # cstate (the controllers' state) is carried too: the kernel updates it in place
        return [self.inputs[2], self.state, self.acc, self.line, self.vel, self.trace,
                self.reason, self.step, self.rows]  # fmt: skip

    def advance(self, n0, n1) -> None:
        if self.live is not None and self.live.size == 0:
            return
        pick = (lambda a: a) if self.live is None else (lambda a: a[self.live])
        cid, gains, cstate, plant, model = (pick(a) for a in self.inputs)
        ref, dist, dt, n_steps, act, sensor, seeds = (pick(a) for a in self.signals)
        _, state, acc, line, vel, trace, reason, step, rows = (pick(a) for a in self._mutable())
        tab = self.tableau
        _run_batch(
            cid, gains, cstate, plant, model, state, ref, dist, dt, n_steps, act, sensor, seeds,
            tab.a, tab.b, tab.c, pick(self.traced), self.trace_every,
            acc, line, vel, trace, reason, step, rows, n0, n1,
        )  # fmt: skip
        if self.live is not None:  # copies in, copies out
            parts = (cstate, state, acc, line, vel, trace, reason, step, rows)
            for whole, part in zip(self._mutable(), parts, strict=True):
                whole[self.live] = part

    def status(self, n1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(accumulators, steps done, divergence code) after step n1 - 1."""
        return self.acc, lanes._done(self.reason, self.step, n1, self.n_steps), self.reason

    def stop(self, stop: np.ndarray, n1) -> None:
        """Stop the members ``stop`` (a mask) after step n1 - 1."""
        done = lanes._done(self.reason, self.step, n1, self.n_steps)
        self.reason[stop] = ABORTED
        self.step[stop] = done[stop]
        self.live = np.flatnonzero((self.reason == 0) & (done < self.n_steps))

    def results(self) -> tuple:
        """(accumulators, final state, reason, step, trace rows, trace)."""
        return self.acc, self.state, self.reason, self.step, self.rows, self.trace


def simulate(
    scenario: str | Scenario | Sequence[str | Scenario],
    controller: str,
    gains: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
    *,
    plants: Sequence[Mapping[str, float]] | None = None,
    samples: int | None = None,
    sample_seed: int | None = None,
    trace: bool = False,
    trace_every: int = 10,
    tableau: Tableau = RK4,
    mode: str = "exact",
) -> Result:
    """Closed loops of one controller over gain sets x scenarios x plant samples, in one batch.

    ``gains``: None for the paper's gains, one (partial) dict, or a list of them. ``samples``:
    Monte Carlo samples of each scenario's ``[uncertainty]`` (default the file's ``samples``;
    0 = the nominal scenario), drawn with ``sample_seed`` (default the file's). ``plants``:
    true-plant overrides, crossed with everything else. The members are ordered gain set
    (outer), scenario, Monte Carlo sample, plant override (inner); column ``sample`` of the
    metrics says which sample a row is (-1: nominal).
    """
    scenarios = (
        [load_scenario(scenario)]
        if isinstance(scenario, (str, Scenario))
        else [load_scenario(s) for s in scenario]
    )
    gain_sets = [gains or {}] if gains is None or isinstance(gains, Mapping) else list(gains)
    if not all(isinstance(g, Mapping) for g in gain_sets):
        raise GainError("gains must be a dict of gain name -> value, or a list of such dicts")
    plant_sets = list(plants) if plants else [{}]
    drawn = [sc.samples(samples, sample_seed) for sc in scenarios]
    members = [
        Member(sample, controller, g, p, label="paper" if not g else f"gains[{j}]")
        for j, g in enumerate(gain_sets)
        for draws in drawn
        for sample in draws
        for p in plant_sets
    ]
    return simulate_batch(members, trace=trace, trace_every=trace_every, tableau=tableau, mode=mode)
