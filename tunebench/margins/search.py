"""The margin search: how far along each axis the gains still hold, by bisection.

A gain set *holds* at a level when, on at least ``share`` of the scenario's Monte Carlo samples
moved to that level (:meth:`tunebench.margins.axes.Axis.apply`), the loop keeps tracking and
stays within the effort limits -- the tuner's and the gate's definitions, written once in
:mod:`tunebench.sim.metrics`: a sample fails when it diverges, its rms(e) exceeds
``lost_fraction`` x the reference amplitude (:func:`~tunebench.sim.metrics.lost_tracking`), its
valve demand exceeds ``u_limit`` or it is at the command limit in more than
``max_sat_fraction`` of the steps (:func:`~tunebench.sim.metrics.over_limits`).

Per gain set x axis x side the search keeps a level known to hold, g (the nominal at first), and
one known to fail, b (none yet), and asks about a level between them:

1. batch 0: every gain set on the unmoved samples (the nominal), and at each side's range end;
   a gain set that fails at the nominal has margin 0 on every axis ("fails at nominal"); a side
   that holds at its range end is done ("holds over the range": the limit is beyond it);
2. batch k = 1, 2, ...: every open side at m = the midpoint of (g, b) (geometric on a factor,
   arithmetic on a value, a whole control period on the delay); m holds: g = m, else b = m.
   A factor or value side stops after ``levels`` bisections (its bracket b / g, b - g is the
   resolution); the delay stops when b - g = 1 period, exact.

Every level of a batch, of every gain set, axis and side, is ONE :func:`simulate_batch` call
(all gain sets x samples x open sides together), and every level meets the same samples: the
scenario's Monte Carlo draws and noise seeds (common random numbers), moved along one axis
only. The limit found is ``g``: the gains hold there and fail at ``b``. The search assumes each
side is monotone (holding at a level, the gains hold at every level nearer the nominal): a
side that is not would hide a failing island the bisection does not visit, so the limit is one
threshold, the one nearest the far end that it brackets.

Cost: (1 + open sides' bisections) batches; batch 0 has (gain sets) x (1 + sides) x samples
loops, a bisection batch at most (gain sets) x (sides) x samples.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from tunebench.controllers.gains import GainSet
from tunebench.margins.axes import HIGH, LOW, Axis, MarginError
from tunebench.model.scenario import Scenario
from tunebench.sim.batch import Member, simulate_batch
from tunebench.sim.metrics import (
    DEFAULT_LOST_FRACTION,
    DEFAULT_MAX_SAT_FRACTION,
    DEFAULT_U_LIMIT,
    lost_tracking,
    over_limits,
)

__all__ = ["DEFAULT_LEVELS", "Limit", "MarginSearch", "search_margins"]

DEFAULT_LEVELS = 6  # bisections of a factor or value side: a factor range of 4 to within 2.2 %
DELAY_ROUNDS_MAX = 64  # the delay's integer bisection ends by itself; a guard

FOUND, BEYOND, NOMINAL_FAILS = "found", "holds over the range", "fails at nominal"


@dataclasses.dataclass
class Limit:
    """One gain set on one side of one axis: what the search knows and found."""

    gain_set: int  # index into the search's gain sets
    axis: Axis
    side: str  # LOW or HIGH
    good: float  # the level farthest from the nominal known to hold
    bad: float = math.nan  # the nearest level known to fail (nan: none)
    status: str = ""  # "" while searching, then FOUND, BEYOND or NOMINAL_FAILS
    rounds: int = 0  # bisections done
    tried: list[tuple[float, float]] = dataclasses.field(default_factory=list)  # (level, share)

    @property
    def limit(self) -> float:
        """The farthest level at which the gains hold (the nominal when they fail there)."""
        return self.axis.nominal if self.status == NOMINAL_FAILS else self.good

    @property
    def margin(self) -> float:
        """|limit - nominal| in the axis' unit; 0 for a gain set that fails at the nominal."""
        return abs(self.limit - self.axis.nominal)

    @property
    def resolution(self) -> float:
        """|fails at - holds at|: where the threshold lies (nan: held over the whole range)."""
        return abs(self.bad - self.good) if self.status == FOUND else math.nan

    def next_level(self) -> float | None:
        """The level to try next, or None when the side is done."""
        if self.status:
            return None
        return self.axis.midpoint(self.good, self.bad)


@dataclasses.dataclass
class MarginSearch:
    """A finished search: the scenario, its samples, the gain sets, every limit and the cost."""

    scenario: Scenario
    samples: list[Scenario]
    gain_sets: list[GainSet]
    axes: list[Axis]
    limits: list[Limit]
    nominal_share: list[float]  # per gain set: the share of samples it holds on, unmoved
    share: float
    levels: int
    u_limit: float
    max_sat_fraction: float
    lost_fraction: float
    sample_seed: int | None = None  # None: the scenario's own
    batches: int = 0
    loops: int = 0  # closed loops simulated
    member_steps: int = 0
    seconds: float = 0.0

    def holds_at_nominal(self, k: int) -> bool:
        return self.nominal_share[k] >= self.share

    def limit(self, gain_set: int, axis: str, side: str) -> Limit:
        for lim in self.limits:
            if (lim.gain_set, lim.axis.name, lim.side) == (gain_set, axis, side):
                return lim
        raise KeyError((gain_set, axis, side))

    def settings(self) -> dict[str, Any]:
        return {
            "share": self.share,
            "levels": self.levels,
            "u_limit": self.u_limit,
            "max_sat_fraction": self.max_sat_fraction,
            "lost_fraction": self.lost_fraction,
        }

    def cost(self) -> dict[str, Any]:
        return {
            "batches": self.batches,
            "loops": self.loops,
            "member_steps": self.member_steps,
            "seconds": self.seconds,
        }


def search_margins(
    gain_sets: Sequence[GainSet],
    scenario: Scenario,
    axes: Sequence[Axis],
    *,
    samples: int | None = None,
    sample_seed: int | None = None,
    share: float = 1.0,
    levels: int = DEFAULT_LEVELS,
    u_limit: float = DEFAULT_U_LIMIT,
    max_sat_fraction: float = DEFAULT_MAX_SAT_FRACTION,
    lost_fraction: float = DEFAULT_LOST_FRACTION,
    step: Callable[[str], None] = lambda description: None,
) -> MarginSearch:
    """Every gain set's limits on every side of every axis (the module docstring's search).

    ``samples``, ``sample_seed``: the scenario's Monte Carlo draws (default its file's; 0 or a
    scenario without ``[uncertainty]``: the nominal scenario, one loop). ``share``: the
    fraction of samples that must hold, in (0, 1]. ``levels``: bisections per factor or value
    side.
    """
    if not 0.0 < share <= 1.0:
        raise MarginError(f"--share must be in (0, 1], got {share!r}")
    if isinstance(levels, bool) or not isinstance(levels, int) or not 1 <= levels <= 30:
        raise MarginError(f"--levels must be an integer in [1, 30], got {levels!r}")
    if not gain_sets:
        raise MarginError("no gain set to search the margins of")
    if not axes:
        raise MarginError(f"no axis to search on {scenario.name!r} (give --axis)")
    start = time.perf_counter()
    drawn = scenario.samples(samples, sample_seed)
    search = MarginSearch(
        scenario, drawn, list(gain_sets), list(axes), [], [], share, levels, u_limit,
        max_sat_fraction, lost_fraction, sample_seed,
    )  # fmt: skip
    search.limits = [
        Limit(k, axis, side, axis.nominal)
        for k in range(len(gain_sets))
        for axis in axes
        for side in (LOW, HIGH)
        if side in axis.sides
    ]
    # batch 0: the nominal of every gain set, and every side's range end
    jobs: list[tuple[int, Axis | None, float]] = [(k, None, 0.0) for k in range(len(gain_sets))]
    jobs += [(lim.gain_set, lim.axis, lim.axis.end(lim.side)) for lim in search.limits]
    step(f"batch 1: the nominal and the range ends ({len(jobs) * len(drawn)} loops)")
    shares = _run(search, jobs)
    search.nominal_share = shares[: len(gain_sets)]
    for lim, held in zip(search.limits, shares[len(gain_sets) :], strict=True):
        end = lim.axis.end(lim.side)
        lim.tried.append((end, held))
        if not search.holds_at_nominal(lim.gain_set):
            lim.status = NOMINAL_FAILS
        elif held >= share:
            lim.good, lim.status = end, BEYOND
        else:
            lim.bad = end
            lim.status = FOUND if lim.axis.resolved(lim.good, lim.bad) else ""
    while open_ := [lim for lim in search.limits if not lim.status]:
        step(f"batch {search.batches + 1}: bisecting {len(open_)} limits")
        levels_now = [lim.next_level() for lim in open_]
        shares = _run(search, [(lim.gain_set, lim.axis, lv) for lim, lv in zip(
            open_, levels_now, strict=True)])  # fmt: skip
        for lim, level, held in zip(open_, levels_now, shares, strict=True):
            assert level is not None
            lim.tried.append((level, held))
            if held >= share:
                lim.good = level
            else:
                lim.bad = level
            lim.rounds += 1
            cap = DELAY_ROUNDS_MAX if lim.axis.integer else levels
            if lim.axis.resolved(lim.good, lim.bad) or lim.rounds >= cap:
                lim.status = FOUND
    search.seconds = time.perf_counter() - start
    return search


def _run(search: MarginSearch, jobs: Sequence[tuple[int, Axis | None, float]]) -> list[float]:
    """One batch: each job (gain set, axis or None for the unmoved samples, level) on every
    sample; per job the share of samples on which the gains hold."""
    members = []
    for k, axis, level in jobs:
        gs = search.gain_sets[k]
        moved = search.samples if axis is None else [axis.apply(s, level) for s in search.samples]
        members += [Member(s, gs.controller, gs.gains, label=gs.label) for s in moved]
    table = simulate_batch(members).metrics
    amplitude = np.array([m.scenario.reference.amplitude for m in members])
    lost = lost_tracking(table["diverged"].to_numpy(), table["rms"].to_numpy(), amplitude,
                         search.lost_fraction)  # fmt: skip
    over = over_limits(table["u_demand_max_abs"].to_numpy(), table["sat_fraction"].to_numpy(),
                       search.u_limit, search.max_sat_fraction)  # fmt: skip
    holds = ~(lost | over)
    search.batches += 1
    search.loops += len(members)
    search.member_steps += sum(m.scenario.n_steps for m in members)
    return [float(v) for v in holds.reshape(len(jobs), len(search.samples)).mean(axis=1)]
