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
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numba as nb
import numpy as np
import pandas as pd

from tunebench import phases
from tunebench.controllers import Controller, GainError, get_controller
from tunebench.controllers.base import OBSERVER_BANDWIDTH
from tunebench.model.actuator import largest_stable_bandwidth
from tunebench.model.integrators import RK4, TABLEAUS, Tableau
from tunebench.model.observer import N_OBS, observer_row
from tunebench.model.plant import PLANT_DTYPE, PlantParams
from tunebench.model.references import reference_table
from tunebench.model.scenario import Scenario, ScenarioError, load_scenario, plant_overrides
from tunebench.model.sensors import N_SLOTS, OBSERVER, VELOCITY
from tunebench.model.signals import disturbance_table
from tunebench.sim import blocks, metrics, scalar
from tunebench.sim.common import (
    ABORTED,
    DIVERGENCE_REASONS,
    STATE_SIZE,
    TRACE_COLUMNS,
    Packed,
)

__all__ = [
    "ABORTED",
    "DIVERGENCE_REASONS",
    "MODES",
    "STATE_SIZE",
    "TRACE_COLUMNS",
    "Abort",
    "Member",
    "Packed",
    "Result",
    "pack",
    "simulate",
    "simulate_batch",
]

# How a batch is stepped (simulate_batch's ``mode``). "exact" (the default): blocks of members
# in SIMD lanes (tunebench/sim/lanes.py), bit for bit the numbers of "scalar", the
# member-per-thread kernel (tunebench/sim/scalar.py), which stays as the independent reference
# the lane kernel is tested against. "fast": the lane kernel with its own arctangent and FMA,
# within 1e-9 relative of "exact" on every metric (not bit for bit: committed results and
# studies are in exact numbers).
MODES = ("exact", "fast", "scalar")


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
    final_state: np.ndarray  # (batch, 7): x_p, x_p', p1, p2, x_v, x_v', p_s at the end/divergence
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


def pack(members: Sequence[Member], tableau: Tableau = RK4) -> Packed:
    """The members' per-member arrays for the kernels (gains resolved and checked, spools
    checked against ``tableau``). What a scenario or a plant gives is packed once per distinct
    object, not once per member (a tuning batch is many gain sets on a few scenarios)."""
    batch = len(members)
    ctrls = [m.controller for m in members]
    values = [c.resolve(m.gains, m.scenario.model) for c, m in zip(ctrls, members, strict=True)]
    n_dist = max(1, *(len(m.scenario.disturbances) for m in members))
    p = Packed(
        cid=np.array([c.id for c in ctrls], dtype=np.int64),
        gains=np.zeros((batch, max(c.width() for c in ctrls))),
        cstate=np.zeros((batch, max(1, *(c.state_size for c in ctrls)))),
        traced=np.array([c.traced_state for c in ctrls], dtype=np.int64),
        plant=np.zeros(batch, dtype=PLANT_DTYPE),
        model=np.zeros(batch, dtype=PLANT_DTYPE),
        x0=np.zeros((batch, STATE_SIZE)),
        ref=np.zeros((batch, 4)),
        ref_table=np.zeros((0, 1, 4)),  # filled below, if a scenario has a tabulated reference
        dist=np.zeros((batch, n_dist, 5)),
        dt=np.array([m.scenario.dt for m in members], dtype=float),
        n_steps=np.array([m.scenario.n_steps for m in members], dtype=np.int64),
        act=np.zeros((batch, 4)),
        sensor=np.zeros((batch, N_SLOTS)),
        seeds=np.zeros((batch, 3), dtype=np.uint64),
        observer=np.zeros((batch, N_OBS)),
    )
    # ``members`` keeps the scenarios and plants alive while their ids key these
    scenario_rows: dict[int, tuple] = {}
    plant_rows: dict[tuple[int, int], tuple] = {}
    tables: dict[tuple, int] = {}  # (reference, dt, n_steps) -> its table in ref_table
    observers: dict[tuple[int, float], np.ndarray] = {}  # (scenario, bandwidth) -> its row
    for i, (m, ctrl, v) in enumerate(zip(members, ctrls, values, strict=True)):
        sc = m.scenario
        vec = ctrl.pack(v, sc.dt)
        p.gains[i, : vec.size] = vec
        st = ctrl.initial_state(v)
        p.cstate[i, : st.size] = st
        if id(sc) not in scenario_rows:
            scenario_rows[id(sc)] = _scenario_rows(sc, tableau, n_dist, tables)
        p.model[i], p.ref[i], p.dist[i], p.act[i], p.sensor[i], p.seeds[i] = scenario_rows[id(sc)]
        bandwidth = v.get(OBSERVER_BANDWIDTH, sc.sensor.observer_bandwidth)
        if OBSERVER_BANDWIDTH in v or sc.sensor.velocity == "observer":
            key = id(sc), bandwidth
            if key not in observers:
                observers[key] = observer_row(sc.model, bandwidth, sc.dt)
            p.observer[i] = observers[key]
            p.sensor[i, VELOCITY] = OBSERVER  # the gain set's observer replaces the scenario's
        true_plant = true_plant_of(m, i)
        key = id(true_plant), id(sc)
        if key not in plant_rows:
            plant_rows[key] = (true_plant, true_plant.to_record(), sc.initial_state(true_plant))
        p.plant[i], p.x0[i] = plant_rows[key][1:]
    if tables:
        p = p._replace(ref_table=_stack_tables(list(tables)))
    return p


def _stack_tables(keys: list[tuple]) -> np.ndarray:
    """The tabulated references (reference, dt, n_steps) as one array (tables, rows, 4), each
    padded with its last row to the longest."""
    parts = [reference_table(*key) for key in keys]
    rows = max(part.shape[0] for part in parts)
    out = np.empty((len(parts), rows, 4))
    for k, part in enumerate(parts):
        out[k, : part.shape[0]] = part
        out[k, part.shape[0] :] = part[-1]
    return out


def _scenario_rows(sc: Scenario, tableau: Tableau, n_dist: int, tables: dict) -> tuple:
    """What a scenario gives every member of it: (model, reference, disturbances, actuator,
    sensor, noise seeds), its spool checked against ``tableau``. The reference row is the
    sine's (a, w, r, -1), or (0, 0, 0, k) for table k, which a tabulated reference gets in
    ``tables`` (one per distinct reference and grid, however many members share it)."""
    if not sc.actuator.instant:
        _check_spool(sc, tableau)
    ref = sc.reference
    if ref.kind == "sine":
        ref_row = np.array([*ref.as_array(), -1.0])
    else:
        key = (ref, sc.dt, sc.n_steps)
        ref_row = np.array([0.0, 0.0, 0.0, tables.setdefault(key, len(tables))])
    return (
        sc.model.to_record(),
        ref_row,
        disturbance_table(sc.disturbances, n_dist),
        sc.actuator.as_array(),
        sc.sensor.as_array(sc.dt),
        sc.sensor.stream_seeds(),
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
    packed = pack(members, tableau)
    if phases.COMPILE_SHOW[0] is not None:  # the command line's compile phase
        from tunebench.sim.warmup import compile_missing

        mode = compile_missing(packed, mode, phases.COMPILE_SHOW[0])
    trace_out = _trace_array(packed.n_steps, trace, trace_every)
    chunk = _chunk(len(members), abort)
    stop = None if abort is None else abort.stop
    every = trace_every if trace else 0
    if mode == "scalar":
        acc, final, reason, step, rows = scalar.run(packed, tableau, every, trace_out, chunk, stop)
    else:

        def narrow(i: np.ndarray) -> scalar.ScalarRun:
            """Members on their own: the scalar kernel (exact mode's numbers, bit for bit)."""
            return scalar.ScalarRun(packed.take(i), tableau, every, trace_out[i], members=i)

        acc, final, reason, step, rows = blocks.run(
            packed, tableau, every, trace_out, chunk, fast=mode == "fast",
            narrow=None if mode == "fast" else narrow, abort=stop,
        )  # fmt: skip
    metrics_out = np.zeros((len(members), len(metrics.METRICS)))
    _finish(acc, packed.dt, reason, metrics_out)
    return Result(
        members=list(members),
        metrics=_table(members, metrics_out, reason, step, packed.dt, abort is not None),
        final_state=final,
        trace=trace_out if trace else None,
        trace_rows=rows,
    )


def _trace_array(n_steps: np.ndarray, trace: bool, trace_every: int) -> np.ndarray:
    """The trace every member fills: NaN rows enough for the longest member (none without
    ``trace``)."""
    batch = n_steps.shape[0]
    if not trace:
        return np.zeros((batch, 0, len(TRACE_COLUMNS)))
    if trace_every < 1:
        raise ValueError("trace_every must be >= 1")
    n_rows = int(max(-(-n // trace_every) for n in n_steps))
    return np.full((batch, n_rows, len(TRACE_COLUMNS)), np.nan)


def _chunk(batch: int, abort: Abort | None) -> int:
    """Steps per compiled call: CHUNK_MEMBER_STEPS a call, at most ``abort.every``."""
    chunk = max(1, CHUNK_MEMBER_STEPS // batch)
    if abort is not None and abort.every is not None:
        if isinstance(abort.every, bool) or not int(abort.every) >= 1:
            raise ValueError(f"abort.every must be >= 1 step, got {abort.every!r}")
        chunk = min(chunk, int(abort.every))
    return chunk


def _table(members, metrics_out, reason, step, dt, aborts: bool) -> pd.DataFrame:
    """The metrics table: identification, METRICS, divergence (and abort) columns, sample."""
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
    if aborts:  # the columns exist only when asked for: other tables stay as they were
        table["aborted"] = aborted
        table["aborted_step"] = np.where(aborted, step, -1)
        table["aborted_t"] = np.where(aborted, step * dt, np.nan)
    table["sample"] = [m.scenario.sample for m in members]
    return table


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
