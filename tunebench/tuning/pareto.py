"""Pareto fronts, the maths: the front of a set of points, its knee, ``--pick``, hypervolumes
and the dominance statement that compares fronts.

    front = non_dominated(points)            # minimisation, one row per trial
    k = knee(points[front])                  # the default point of a multi-objective tune
    i = pick(points, names, parse_pick("u_tv<=2000"))

All objectives are minimised. Everything here is a pure function of arrays (numpy); the front
file, the figure and ``tunebench front`` are :mod:`tunebench.tuning.fronts`.

**Scale.** Errors and efforts span decades, so distances and volumes are taken in log10 of
each objective. An objective that is 0 somewhere (``sat_fraction`` of a loop that never
saturates) has no logarithm there; it is taken linear instead (:func:`log_scaled`).


**Knee.** In the scaled objectives, each normalised to [0, 1] over the front, the knee is the
point farthest from the hyperplane through the extremes (the points that minimise one objective
each), on the side of the ideal point (all zeros). For two objectives the extremes are (0, 1)
and (1, 0), the line is z1 + z2 = 1 and the knee is the point with the smallest z1 + z2. For
three, the plane is the one through the three extremes; when they do not span a plane that
faces the ideal point (two objectives share an extreme, or the plane tilts away), the plane
z1 + z2 + z3 = 1 is used. No point below the line (a straight or concave front) gives the
extreme of the first objective; ties go to the lowest first objective, then to the first row.

**Dominance statement.** Each front is read as the step function "the lowest error reached at
or below this effort" (error = first objective, effort = second), on a common log-spaced grid
of the effort axis; between two tuned points the front offers the cheaper one's error, not an
interpolation no gains realise. Where one front is lowest over a range of the grid the
statement says so, with the error ratio to the next front there (geometric mean over the grid
points, and its range); a front all of whose points some other front's points dominate is
"dominated everywhere".

**Hypervolume.** The volume the front dominates up to a reference point, in the scaled
objectives (decades for a log10 objective): exact, by sweeping for two objectives and by
slicing along the third for three. Fronts are compared against one shared reference point: the
worst value of each objective over all fronts plus 10 % of that objective's range.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from tunebench.errors import TunebenchError
from tunebench.sim.metrics import UNITS

__all__ = [
    "Bound",
    "Dominance",
    "PickError",
    "Stretch",
    "as_points",
    "attained",
    "dominance",
    "extreme",
    "hypervolume",
    "knee",
    "log_scaled",
    "non_dominated",
    "parse_pick",
    "pick",
    "reference_point",
]

GRID_POINTS = 256  # effort grid of the dominance statement
REF_MARGIN = 0.1  # the reference point lies 10 % of each objective's range beyond its worst


class PickError(TunebenchError):
    """A ``--pick`` bound that cannot be read or that no point of the front meets."""


# --- the front ---------------------------------------------------------------------------------


def as_points(points: Any) -> np.ndarray:
    """``points`` as a float array of rows (points) x columns (objectives)."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2:
        raise ValueError(f"points must be a 2-D array (rows x objectives), got shape {p.shape}")
    return p


def non_dominated(points: Any) -> np.ndarray:
    """Boolean mask of the rows no other row dominates (minimisation).

    Row a dominates row b when a <= b in every objective and a < b in one. Of rows with equal
    objectives only the first is kept, so the front has no duplicate points. Rows with a NaN
    are never on the front. O(n^2) comparisons, in blocks of rows.
    """
    p = as_points(points)
    n = len(p)
    keep = ~np.isnan(p).any(axis=1)
    q = p[keep]
    idx = np.flatnonzero(keep)
    mask = np.zeros(n, dtype=bool)
    block = max(1, 2**22 // max(1, len(q) * max(1, p.shape[1])))
    for start in range(0, len(q), block):
        b = q[start : start + block, None, :]  # (block, 1, k) candidates
        le = (q[None, :, :] <= b).all(axis=2)  # (block, m): other row <= candidate
        lt = (q[None, :, :] < b).any(axis=2)
        dominated = (le & lt).any(axis=1)
        equal = (q[None, :, :] == b).all(axis=2)
        rows = np.arange(start, start + len(b))
        earlier_equal = (equal & (np.arange(len(q))[None, :] < rows[:, None])).any(axis=1)
        mask[idx[rows]] = ~dominated & ~earlier_equal
    return mask


def log_scaled(columns: Any) -> np.ndarray:
    """Per objective (column): True when it is taken in log10 (every value > 0)."""
    p = as_points(columns)
    return (p > 0.0).all(axis=0)


def _scale(points: np.ndarray, log: np.ndarray) -> np.ndarray:
    out = points.astype(float, copy=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        out[:, log] = np.log10(out[:, log])
    return out


def extreme(z: np.ndarray, j: int) -> int:
    """The row that minimises objective j; ties go to the lexicographically smaller rest."""
    order = np.lexsort([z[:, i] for i in reversed(range(z.shape[1])) if i != j] + [z[:, j]])
    return int(order[0])


def knee(points: Any) -> int:
    """Index of the knee of a front (rows: its points, columns: 2 or 3 objectives).

    See the module docstring. The rows should be non-dominated (:func:`non_dominated`); one
    row is its own knee.
    """
    p = as_points(points)
    n, k = p.shape
    if n == 0:
        raise ValueError("an empty front has no knee")
    if k not in (2, 3):
        raise ValueError(f"the knee is defined for 2 or 3 objectives, got {k}")
    z = _scale(p, log_scaled(p))
    lo, hi = z.min(axis=0), z.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    z = (z - lo) / span
    normal = np.ones(k)
    if k == 3:
        extremes = z[[extreme(z, j) for j in range(k)]]
        try:
            plane = np.linalg.solve(extremes, np.ones(k))  # plane . z = 1 through the extremes
        except np.linalg.LinAlgError:
            plane = None
        if plane is not None and np.all(np.isfinite(plane)) and np.all(plane > 0.0):
            normal = plane
    distance = (1.0 - z @ normal) / np.linalg.norm(normal)  # > 0: on the ideal point's side
    best = distance.max()
    if not best > 1e-12:  # nothing below the hyperplane: the extreme of the first objective
        return extreme(z, 0)
    ties = np.flatnonzero(distance >= best - 1e-12)
    return int(ties[np.lexsort((ties, p[ties, 0]))][0])


# --- --pick ------------------------------------------------------------------------------------

_BOUND = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|<|>=|>|==|=)\s*([^<>=\s].*?)\s*$")


@dataclasses.dataclass(frozen=True)
class Bound:
    """An upper bound on one objective: ``metric <= value`` (or ``<``)."""

    metric: str
    op: str  # "<=" or "<"
    value: float

    def holds(self, x: np.ndarray) -> np.ndarray:
        return x <= self.value if self.op == "<=" else x < self.value

    def __str__(self) -> str:
        shown = repr(self.value)  # exactly the bound given: 2000, 1e-05, 3.4567891
        return f"{self.metric}{self.op}{shown.removesuffix('.0')}"


def parse_pick(texts: Sequence[str] | str, objectives: Sequence[str]) -> tuple[Bound, ...]:
    """``"u_tv<=2000"``, several per text separated by commas, or several texts.

    Only upper bounds (``<=``, ``<``) on the study's objectives: the lowest first objective
    subject to upper bounds on the others is always a point of the front. A bad bound is a
    one-line :class:`PickError` naming its text.
    """
    if isinstance(texts, str):
        texts = [texts]
    bounds = []
    for text in texts:
        for part in text.split(","):
            m = _BOUND.match(part)
            if not m:
                raise PickError(
                    f"--pick {part.strip()!r}: not a bound like 'u_tv<=2000' (METRIC<=VALUE)"
                )
            metric, op, raw = m.groups()
            if op not in ("<=", "<"):
                raise PickError(
                    f"--pick {part.strip()!r}: only upper bounds (<=, <) pick a point of the front"
                )
            if metric not in objectives:
                raise PickError(
                    f"--pick {part.strip()!r}: {metric!r} is not an objective of this study"
                    f" (objectives: {', '.join(objectives)})"
                )
            try:
                value = float(raw)
            except ValueError:
                raise PickError(f"--pick {part.strip()!r}: {raw!r} is not a number") from None
            if math.isnan(value):
                raise PickError(f"--pick {part.strip()!r}: the bound is NaN")
            bounds.append(Bound(metric, op, value))
    if not bounds:
        raise PickError("--pick: no bound given")
    return tuple(bounds)


def pick(points: Any, objectives: Sequence[str], bounds: Sequence[Bound]) -> int:
    """Index of the row with the lowest first objective among the rows within every bound
    (ties: the lowest other objectives, then the first row); PickError when none is."""
    p = as_points(points)
    ok = np.ones(len(p), dtype=bool)
    for b in bounds:
        ok &= b.holds(p[:, list(objectives).index(b.metric)])
    rows = np.flatnonzero(ok)
    if rows.size == 0:
        spans = []
        for name in dict.fromkeys(b.metric for b in bounds):
            col = p[:, list(objectives).index(name)]
            spans.append(f"{name} from {col.min():.4g} to {col.max():.4g}" if len(col) else name)
        raise PickError(
            f"--pick {','.join(str(b) for b in bounds)}: no point of the front is within it"
            f" (the front spans {'; '.join(spans)})"
        )
    keys = [p[rows, j] for j in reversed(range(p.shape[1]))]
    return int(rows[np.lexsort([rows, *keys])][0])


# --- hypervolume -------------------------------------------------------------------------------


def _hv2(p: np.ndarray, ref: np.ndarray) -> float:
    p = p[(p < ref).all(axis=1)]
    if len(p) == 0:
        return 0.0
    p = p[np.lexsort((p[:, 1], p[:, 0]))]
    volume, best = 0.0, ref[1]
    for x, y in p:  # by increasing x: each new low y adds the strip [x, ref_x] x [y, best]
        if y < best:
            volume += (ref[0] - x) * (best - y)
            best = y
    return float(volume)


def hypervolume(points: Any, ref: Any) -> float:
    """The volume (minimisation) dominated by ``points`` and bounded by ``ref``: exact, for
    two objectives by a sweep, for three by slices along the third. Points not strictly
    better than ``ref`` in every objective add nothing."""
    p = as_points(points)
    r = np.asarray(ref, dtype=float)
    if p.shape[1] != r.size:
        raise ValueError(f"reference point has {r.size} objectives, points have {p.shape[1]}")
    if p.shape[1] == 2:
        return _hv2(p, r)
    if p.shape[1] != 3:
        raise ValueError(f"hypervolume is implemented for 2 or 3 objectives, got {p.shape[1]}")
    p = p[(p < r).all(axis=1)]
    if len(p) == 0:
        return 0.0
    levels = np.unique(p[:, 2])
    volume = 0.0
    for i, z in enumerate(levels):
        top = levels[i + 1] if i + 1 < len(levels) else r[2]
        volume += _hv2(p[p[:, 2] <= z, :2], r[:2]) * (top - z)
    return float(volume)


def reference_point(fronts: Sequence[np.ndarray], log: np.ndarray) -> np.ndarray:
    """The shared reference point, in scaled objectives: the worst value of each objective
    over all fronts plus :data:`REF_MARGIN` of its range (1 % of |worst|, or 1, if flat)."""
    z = np.vstack([_scale(as_points(f), log) for f in fronts])
    lo, hi = z.min(axis=0), z.max(axis=0)
    span = hi - lo
    flat = np.where(np.abs(hi) > 0, 0.01 * np.abs(hi), 1.0)
    return hi + np.where(span > 0, REF_MARGIN * span, flat)


# --- comparing fronts ----------------------------------------------------------------------------


def attained(front: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The lowest error (column 0) the front reaches at effort (column 1) <= each grid value;
    inf below its cheapest point."""
    f = as_points(front)
    order = np.argsort(f[:, 1], kind="stable")
    effort, best = f[order, 1], np.minimum.accumulate(f[order, 0])
    pos = np.searchsorted(effort, grid, side="right") - 1
    return np.where(pos >= 0, best[np.maximum(pos, 0)], np.inf)


def _dominates_all(a: np.ndarray, b: np.ndarray) -> bool:
    """Every point of b is dominated by some point of a (a <= b everywhere, < somewhere)."""
    le = (a[None, :, :] <= b[:, None, :]).all(axis=2)
    lt = (a[None, :, :] < b[:, None, :]).any(axis=2)
    return bool((le & lt).any(axis=1).all())


@dataclasses.dataclass(frozen=True)
class Stretch:
    """A range of the effort grid where one front reaches the lowest error."""

    leader: str
    low: float  # effort at the first grid point of the range
    high: float  # effort at its last grid point
    runner_up: str | None  # the next-lowest front over the range (None: no other reaches)
    ratio: float  # geometric mean over the grid points of runner-up error / leader error
    ratio_min: float
    ratio_max: float


@dataclasses.dataclass(frozen=True)
class Dominance:
    """What :func:`dominance` found; ``lines`` is the statement, one sentence a line."""

    labels: tuple[str, ...]
    objectives: tuple[str, ...]
    stretches: tuple[Stretch, ...]
    dominated_by: dict[str, tuple[str, ...]]  # label -> the labels whose front dominates it
    dominated_everywhere: tuple[str, ...]  # by the union of the other fronts
    hypervolume: dict[str, float]
    reference: tuple[float, ...]  # in scaled objectives
    log: tuple[bool, ...]
    lines: tuple[str, ...]


def dominance(
    fronts: Sequence[np.ndarray], labels: Sequence[str], objectives: Sequence[str]
) -> Dominance:
    """Compare two or more fronts (rows: points, columns: the same objectives; the first is
    the error, the second the effort axis). See the module docstring."""
    fronts = [as_points(f) for f in fronts]
    labels = tuple(labels)
    if len(fronts) < 2:
        raise ValueError("a dominance statement needs at least two fronts")
    if len(set(labels)) != len(labels):
        raise ValueError(f"front labels repeat: {', '.join(labels)}")
    err, eff = objectives[0], objectives[1]
    log = log_scaled(np.vstack(fronts))
    grid = _effort_grid(fronts, log)
    curves = np.vstack([attained(f, grid) for f in fronts])  # (fronts, grid)
    stretches = _stretches(curves, grid, labels)
    lines = [_stretch_line(s, err, eff) for s in stretches]
    dominated_by, everywhere = _dominated(fronts, labels)
    for b in labels:
        if dominated_by[b]:
            lines.append(f"{b}'s front is dominated everywhere by {', '.join(dominated_by[b])}'s")
        elif b in everywhere:
            lines.append(f"{b}'s front is dominated everywhere by the others together")
    ref = reference_point(fronts, log)
    volumes = {lab: hypervolume(_scale(f, log), ref) for lab, f in zip(labels, fronts, strict=True)}
    lines.append(_hypervolume_line(objectives, log, ref, volumes))
    return Dominance(
        labels,
        tuple(objectives),
        tuple(stretches),
        dominated_by,
        everywhere,
        volumes,
        tuple(float(r) for r in ref),
        tuple(bool(x) for x in log),
        tuple(lines),
    )


def _effort_grid(fronts: Sequence[np.ndarray], log: np.ndarray) -> np.ndarray:
    """GRID_POINTS efforts from the cheapest point of all fronts to the dearest, log-spaced
    when the effort is taken in log10."""
    efforts = np.concatenate([f[:, 1] for f in fronts])
    lo, hi = efforts.min(), efforts.max()
    if log[1] and hi > lo:
        grid = np.logspace(math.log10(lo), math.log10(hi), GRID_POINTS)
        grid[0], grid[-1] = lo, hi  # exactly the cheapest and the dearest point
    else:
        grid = np.linspace(lo, hi, GRID_POINTS)
    return grid


def _stretches(curves: np.ndarray, grid: np.ndarray, labels: tuple[str, ...]) -> list[Stretch]:
    """The ranges of the grid with one leader, from the fronts' step functions ``curves``."""
    stretches: list[Stretch] = []
    leader = np.argmin(curves, axis=0)
    # a range ends where the leader changes, or where a second front starts to reach
    reached = np.isfinite(np.sort(curves, axis=0)[1])
    key = 2 * leader + reached
    start = 0
    for i in range(1, GRID_POINTS + 1):
        if i < GRID_POINTS and key[i] == key[start]:
            continue
        lead = int(leader[start])
        runner, ratio, rmin, rmax = _runner_up(curves[:, start:i], lead, labels)
        stretches.append(
            Stretch(labels[lead], float(grid[start]), float(grid[i - 1]), runner, ratio, rmin, rmax)
        )
        start = i
    return stretches


def _runner_up(
    seg: np.ndarray, lead: int, labels: tuple[str, ...]
) -> tuple[str | None, float, float, float]:
    """Over one range (``seg``: the fronts' errors there) the front that is most often next
    to the leader, and the ratios of the next-lowest error to the leader's: their geometric
    mean, least and largest (inf where the leader reaches 0 error, or no other front reaches)."""
    others = np.delete(seg, lead, axis=0)
    second = np.argmin(others, axis=0)
    runner_vals = others[second, np.arange(seg.shape[1])]
    reach = np.isfinite(runner_vals)
    if not reach.any():
        return None, math.inf, math.inf, math.inf
    counts = np.bincount(second[reach], minlength=len(others))
    runner_idx = int(np.argmax(counts))
    runner = labels[[j for j in range(len(labels)) if j != lead][runner_idx]]
    with np.errstate(divide="ignore"):
        ratios = runner_vals[reach] / seg[lead, reach]
    finite = ratios[np.isfinite(ratios)]
    if not finite.size:  # the leader reaches 0 error there
        return runner, math.inf, math.inf, math.inf
    return runner, float(np.exp(np.mean(np.log(finite)))), float(finite.min()), float(finite.max())


def _stretch_line(s: Stretch, err: str, eff: str) -> str:
    """One sentence of the statement: who is lowest over a range of the effort."""
    where = f"{eff} {s.low:.4g}" if s.low == s.high else f"{eff} {s.low:.4g}–{s.high:.4g}"
    where += f" {UNITS[eff]}" if UNITS.get(eff, "1") != "1" else ""
    if s.runner_up is None:
        return f"at {where}: only {s.leader} has a point (the others need more {eff})"
    if s.ratio_max <= 1.0 + 1e-12:  # identical there: neither is lower
        return f"at {where}: {s.leader} and {s.runner_up} reach the same {err}"
    if s.ratio_max <= 1.005 * s.ratio_min:  # one ratio over the range
        return f"at {where}: {s.leader} reaches {s.ratio:.3g}× lower {err} than {s.runner_up}"
    return (
        f"at {where}: {s.leader} reaches {s.ratio:.3g}× lower {err} than"
        f" {s.runner_up} (from {s.ratio_min:.3g}× to {s.ratio_max:.3g}×)"
    )


def _dominated(
    fronts: Sequence[np.ndarray], labels: tuple[str, ...]
) -> tuple[dict[str, tuple[str, ...]], tuple[str, ...]]:
    """Label -> the labels whose front dominates all of its points; and the labels whose
    points the other fronts together dominate."""
    dominated_by = {
        b: tuple(
            a
            for ia, (a, fa) in enumerate(zip(labels, fronts, strict=True))
            if ia != ib and _dominates_all(fa, fb)
        )
        for ib, (b, fb) in enumerate(zip(labels, fronts, strict=True))
    }
    everywhere = tuple(
        b
        for ib, (b, fb) in enumerate(zip(labels, fronts, strict=True))
        if _dominates_all(np.vstack([f for j, f in enumerate(fronts) if j != ib]), fb)
    )
    return dominated_by, everywhere


def _hypervolume_line(
    objectives: Sequence[str], log: np.ndarray, ref: np.ndarray, volumes: dict[str, float]
) -> str:
    units = ", ".join(f"log10 {m}" if lg else m for m, lg in zip(objectives, log, strict=True))
    shown = ", ".join(
        f"{m} {10**r if lg else r:.4g}" for m, r, lg in zip(objectives, ref, log, strict=True)
    )
    return (
        "hypervolume ("
        + units
        + f"; reference {shown}): "
        + ", ".join(f"{lab} {v:.4g}" for lab, v in volumes.items())
    )
