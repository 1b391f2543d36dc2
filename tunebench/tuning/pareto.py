"""Pareto fronts: tracking error against valve effort, one front per controller, compared.

    front = non_dominated(points)            # minimisation, one row per trial
    k = knee(points[front])                  # the default point of a multi-objective tune
    i = pick(points, names, parse_pick("u_tv<=2000"))

All objectives are minimised. The filter, the knee, ``--pick``, the hypervolume and the
dominance statement are pure functions of arrays (numpy). The front file is a CSV
(:func:`write_front`, :func:`read_front`), the figure a log-log PNG (:func:`plot_fronts`,
matplotlib's Agg backend); ``tunebench front`` is :func:`front_report` and
:func:`render_fronts`, and only :func:`mark_points` simulates (the paper's gains and gains
files as marked points, through :class:`tunebench.tuning.objective.Objective`).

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
import io
import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tunebench.errors import TunebenchError, TunebenchWarning
from tunebench.sim.metrics import METRICS

__all__ = [
    "Bound",
    "Dominance",
    "Front",
    "FrontFileError",
    "FrontReport",
    "Mark",
    "PickError",
    "Stretch",
    "attained",
    "compare_fronts",
    "dominance",
    "front_report",
    "front_table",
    "hypervolume",
    "knee",
    "load_fronts",
    "log_scaled",
    "mark_points",
    "non_dominated",
    "parse_pick",
    "pick",
    "plot_fronts",
    "read_front",
    "reference_point",
    "render_fronts",
    "write_front",
]

# Units of the metrics a front may hold (tunebench.sim.metrics), for the statement's numbers.
UNITS = {
    "rms": "m", "max_abs": "m", "std": "m", "peak_to_peak": "m", "iae": "m s",
    "u_tv": "V/s", "u_rms": "V", "u_max_abs": "V", "u_demand_max_abs": "V", "sat_fraction": "",
}  # fmt: skip
GRID_POINTS = 256  # effort grid of the dominance statement
REF_MARGIN = 0.1  # the reference point lies 10 % of each objective's range beyond its worst
# The columns of a front file before the objectives; the gains follow the objectives.
META_COLUMNS: tuple[str, ...] = ("controller", "trial")
META_PREFIX = "# tunebench-front "  # the optional first line: JSON metadata


class FrontFileError(TunebenchError):
    """A front file that cannot be used; the message names the file and the column."""


class PickError(TunebenchError):
    """A ``--pick`` bound that cannot be read or that no point of the front meets."""


# --- the front ---------------------------------------------------------------------------------


def _points(points: Any) -> np.ndarray:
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
    p = _points(points)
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
    p = _points(columns)
    return (p > 0.0).all(axis=0)


def _scale(points: np.ndarray, log: np.ndarray) -> np.ndarray:
    out = points.astype(float, copy=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        out[:, log] = np.log10(out[:, log])
    return out


def _extreme(z: np.ndarray, j: int) -> int:
    """The row that minimises objective j; ties go to the lexicographically smaller rest."""
    order = np.lexsort([z[:, i] for i in reversed(range(z.shape[1])) if i != j] + [z[:, j]])
    return int(order[0])


def knee(points: Any) -> int:
    """Index of the knee of a front (rows: its points, columns: 2 or 3 objectives).

    See the module docstring. The rows should be non-dominated (:func:`non_dominated`); one
    row is its own knee.
    """
    p = _points(points)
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
        extremes = z[[_extreme(z, j) for j in range(k)]]
        try:
            plane = np.linalg.solve(extremes, np.ones(k))  # plane . z = 1 through the extremes
        except np.linalg.LinAlgError:
            plane = None
        if plane is not None and np.all(np.isfinite(plane)) and np.all(plane > 0.0):
            normal = plane
    distance = (1.0 - z @ normal) / np.linalg.norm(normal)  # > 0: on the ideal point's side
    best = distance.max()
    if not best > 1e-12:  # nothing below the hyperplane: the extreme of the first objective
        return _extreme(z, 0)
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
    p = _points(points)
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
    p = _points(points)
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
    z = np.vstack([_scale(_points(f), log) for f in fronts])
    lo, hi = z.min(axis=0), z.max(axis=0)
    span = hi - lo
    flat = np.where(np.abs(hi) > 0, 0.01 * np.abs(hi), 1.0)
    return hi + np.where(span > 0, REF_MARGIN * span, flat)


# --- front files -------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Front:
    """One controller's front: ``table`` has META_COLUMNS, the objectives, then the gains."""

    controller: str
    objectives: tuple[str, ...]
    table: pd.DataFrame
    path: str = ""
    label: str = ""
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)  # study, scenarios, ...

    @property
    def points(self) -> np.ndarray:
        return self.table[list(self.objectives)].to_numpy(dtype=float)

    @property
    def gain_columns(self) -> list[str]:
        skip = {*META_COLUMNS, *self.objectives}
        return [c for c in self.table.columns if c not in skip]


def flat_gains(gains: Mapping[str, Any]) -> dict[str, float]:
    """A gains dict as CSV columns: a vector gain ``gamma`` becomes ``gamma[0]``, ..."""
    out: dict[str, float] = {}
    for name, value in gains.items():
        if isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                out[f"{name}[{i}]"] = float(v)
        else:
            out[name] = float(value)
    return out


def front_table(
    controller: str,
    objectives: Sequence[str],
    trials: Sequence[int],
    values: Any,
    gains: Sequence[Mapping[str, Any]],
) -> pd.DataFrame:
    """The rows of a front file, sorted by the first objective."""
    values = _points(values)
    rows = []
    for number, vals, g in zip(trials, values, gains, strict=True):
        row: dict[str, Any] = {"controller": controller, "trial": int(number)}
        row.update({m: float(v) for m, v in zip(objectives, vals, strict=True)})
        row.update(flat_gains(g))
        rows.append(row)
    table = pd.DataFrame(rows, columns=None if rows else [*META_COLUMNS, *objectives])
    if rows:
        table = table.sort_values([*objectives, "trial"], kind="stable").reset_index(drop=True)
    return table


def write_front(
    path: str | Path, table: pd.DataFrame, meta: Mapping[str, Any] | None = None
) -> None:
    """Write a front file atomically (never half-written); floats round-trip exactly.

    ``meta`` (JSON-able: study, scenarios, aggregate, limits, version) goes in a first line
    ``# tunebench-front {...}``, which :func:`read_front` returns as ``Front.meta``.
    """
    from tunebench.controllers.gains import write_atomic

    buf = io.StringIO()
    if meta:
        buf.write(f"{META_PREFIX}{json.dumps(dict(meta), sort_keys=True)}\n")
    table.to_csv(buf, index=False, float_format="%.17g", lineterminator="\n")
    write_atomic(path, buf.getvalue().encode())


def read_front(path: str | Path) -> Front:
    """Read and validate a front file; one-line :class:`FrontFileError` naming the file and
    the column. The objectives are the columns after ``trial`` that name metrics."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FrontFileError(f"{source}: no such front file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FrontFileError(f"{source}: cannot read: {exc}") from None
    meta: dict[str, Any] = {}
    if text.startswith(META_PREFIX):
        first, _, text = text.partition("\n")
        try:
            meta = json.loads(first[len(META_PREFIX) :])
        except json.JSONDecodeError as exc:
            raise FrontFileError(
                f"{source}: line 1: not JSON after {META_PREFIX!r}: {exc}"
            ) from None
        if not isinstance(meta, dict):
            raise FrontFileError(f"{source}: line 1: the metadata must be a JSON object")
    try:
        table = pd.read_csv(io.StringIO(text), dtype={"controller": str})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise FrontFileError(f"{source}: not a CSV front file: {first}") from None
    columns = list(table.columns)
    if len(set(columns)) != len(columns):
        dup = next(c for c in columns if columns.count(c) > 1)
        raise FrontFileError(f"{source}: column {dup!r} appears twice")
    for i, name in enumerate(META_COLUMNS):
        if i >= len(columns) or columns[i] != name:
            raise FrontFileError(
                f"{source}: column {i + 1} must be {name!r} (a front file starts with"
                f" {', '.join(META_COLUMNS)}, then the objectives)"
            )
    objectives = []
    for c in columns[len(META_COLUMNS) :]:
        if c not in METRICS:
            break
        objectives.append(c)
    if not 2 <= len(objectives) <= 3:
        raise FrontFileError(
            f"{source}: needs 2 or 3 objective columns after 'trial' (metrics:"
            f" {', '.join(METRICS)}), found {len(objectives)}"
        )
    if table.empty:
        raise FrontFileError(f"{source}: the front has no rows")
    controllers = table["controller"].dropna().unique()
    if table["controller"].isna().any() or len(controllers) != 1:
        raise FrontFileError(f"{source}: column 'controller' must name one controller in every row")
    for c in ("trial", *objectives, *columns[len(META_COLUMNS) + len(objectives) :]):
        values = pd.to_numeric(table[c], errors="coerce")
        bad = ~np.isfinite(values.to_numpy(dtype=float))
        if c in objectives:
            bad |= values.to_numpy(dtype=float) < 0
        if c == "trial":
            bad |= values.to_numpy(dtype=float) % 1 != 0
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            what = {"trial": "a trial number"}.get(
                c, "a finite number >= 0" if c in objectives else "a finite number"
            )
            raise FrontFileError(
                f"{source}: column {c!r} row {row + 1}: {table[c].iloc[row]!r} is not {what}"
            )
        table[c] = values.astype(int) if c == "trial" else values.astype(float)
    points = table[objectives].to_numpy(dtype=float)
    if not non_dominated(points).all():
        row = int(np.flatnonzero(~non_dominated(points))[0])
        raise FrontFileError(
            f"{source}: row {row + 1} (trial {table['trial'].iloc[row]}) is dominated by"
            " another row: not a Pareto front"
        )
    return Front(str(controllers[0]), tuple(objectives), table, source, str(controllers[0]), meta)


# --- comparing fronts ----------------------------------------------------------------------------


def attained(front: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The lowest error (column 0) the front reaches at effort (column 1) <= each grid value;
    inf below its cheapest point."""
    f = _points(front)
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
    fronts = [_points(f) for f in fronts]
    labels = tuple(labels)
    if len(fronts) < 2:
        raise ValueError("a dominance statement needs at least two fronts")
    if len(set(labels)) != len(labels):
        raise ValueError(f"front labels repeat: {', '.join(labels)}")
    err, eff = objectives[0], objectives[1]
    log = log_scaled(np.vstack(fronts))
    efforts = np.concatenate([f[:, 1] for f in fronts])
    lo, hi = efforts.min(), efforts.max()
    if log[1] and hi > lo:
        grid = np.logspace(math.log10(lo), math.log10(hi), GRID_POINTS)
        grid[0], grid[-1] = lo, hi  # exactly the cheapest and the dearest point
    else:
        grid = np.linspace(lo, hi, GRID_POINTS)
    curves = np.vstack([attained(f, grid) for f in fronts])  # (fronts, grid)
    lines: list[str] = []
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
        seg = curves[:, start:i]
        others = np.delete(seg, lead, axis=0)
        second = np.argmin(others, axis=0)
        runner_vals = others[second, np.arange(seg.shape[1])]
        reach = np.isfinite(runner_vals)
        if reach.any():
            counts = np.bincount(second[reach], minlength=len(others))
            runner_idx = int(np.argmax(counts))
            runner = labels[[j for j in range(len(labels)) if j != lead][runner_idx]]
            with np.errstate(divide="ignore"):
                ratios = runner_vals[reach] / seg[lead, reach]
            finite = ratios[np.isfinite(ratios)]
            if finite.size:
                ratio = float(np.exp(np.mean(np.log(finite))))
                rmin, rmax = float(finite.min()), float(finite.max())
            else:  # the leader reaches 0 error there
                ratio = rmin = rmax = math.inf
        else:
            runner, ratio, rmin, rmax = None, math.inf, math.inf, math.inf
        stretches.append(
            Stretch(labels[lead], float(grid[start]), float(grid[i - 1]), runner, ratio, rmin, rmax)
        )
        start = i
    for s in stretches:
        where = f"{eff} {s.low:.4g}" if s.low == s.high else f"{eff} {s.low:.4g}–{s.high:.4g}"
        where += f" {UNITS[eff]}" if UNITS.get(eff) else ""
        if s.runner_up is None:
            lines.append(f"at {where}: only {s.leader} has a point (the others need more {eff})")
        elif s.ratio_max <= 1.005 * s.ratio_min:  # one ratio over the range
            lines.append(
                f"at {where}: {s.leader} reaches {s.ratio:.3g}× lower {err} than {s.runner_up}"
            )
        else:
            lines.append(
                f"at {where}: {s.leader} reaches {s.ratio:.3g}× lower {err} than"
                f" {s.runner_up} (from {s.ratio_min:.3g}× to {s.ratio_max:.3g}×)"
            )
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
    for b in labels:
        if dominated_by[b]:
            lines.append(f"{b}'s front is dominated everywhere by {', '.join(dominated_by[b])}'s")
        elif b in everywhere:
            lines.append(f"{b}'s front is dominated everywhere by the others together")
    ref = reference_point(fronts, log)
    volumes = {lab: hypervolume(_scale(f, log), ref) for lab, f in zip(labels, fronts, strict=True)}
    units = ", ".join(f"log10 {m}" if lg else m for m, lg in zip(objectives, log, strict=True))
    shown = ", ".join(
        f"{m} {10**r if lg else r:.4g}" for m, r, lg in zip(objectives, ref, log, strict=True)
    )
    lines.append(
        "hypervolume ("
        + units
        + f"; reference {shown}): "
        + ", ".join(f"{lab} {v:.4g}" for lab, v in volumes.items())
    )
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


# --- the figure --------------------------------------------------------------------------------


def plot_fronts(
    path: str | Path,
    fronts: Sequence[np.ndarray],
    labels: Sequence[str],
    objectives: Sequence[str],
    marks: Sequence[tuple[str, float, float]] = (),
    knees: Sequence[int | None] = (),
) -> None:
    """A PNG (log-log where the values allow) of error (first objective) against effort
    (second): each front as the step function the dominance statement reads, its points, its
    knee; ``marks`` (label, effort, error) as single marked points. Written atomically."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from tunebench.controllers.gains import write_atomic

    fig = Figure(figsize=(7.0, 5.0), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    knees = list(knees) + [None] * (len(fronts) - len(knees))
    for f, label, k in zip(fronts, labels, knees, strict=True):
        f = _points(f)
        order = np.argsort(f[:, 1], kind="stable")
        x, y = f[order, 1], np.minimum.accumulate(f[order, 0])
        (line,) = ax.step(x, y, where="post", label=f"{label} ({len(f)} points)")
        ax.plot(f[:, 1], f[:, 0], "o", ms=3, color=line.get_color())
        if k is not None:
            ax.plot(f[k, 1], f[k, 0], "*", ms=12, color=line.get_color(), mec="k")
    for label, effort, error in marks:
        ax.plot(effort, error, "X", ms=9, mec="k", label=label)
    allp = np.vstack([_points(f)[:, :2] for f in fronts] + [[[err, eff]] for _, eff, err in marks])
    if (allp[:, 1] > 0).all():
        ax.set_xscale("log")
    if (allp[:, 0] > 0).all():
        ax.set_yscale("log")
    ax.set_xlabel(objectives[1])
    ax.set_ylabel(objectives[0])
    ax.set_title(f"Pareto fronts: {objectives[0]} vs {objectives[1]} (★ knee)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    write_atomic(path, buf.getvalue())


# --- tunebench front ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Mark:
    """A single marked point of the figure and the table: the paper's gains, a gains file."""

    label: str
    values: tuple[float, ...]  # the fronts' objectives, in their order
    front: str = ""  # the front whose scenarios it was simulated on


@dataclasses.dataclass(frozen=True)
class FrontReport:
    """What ``tunebench front`` prints: the fronts, their knees, the comparison, the marks."""

    fronts: tuple[Front, ...]
    knees: tuple[int, ...]
    dominance: Dominance | None  # None for a single front
    marks: tuple[Mark, ...] = ()
    png: str | None = None


def _labels(fronts: Sequence[Front]) -> list[str]:
    """Controller names; file stems where a controller repeats, paths where stems repeat."""
    names = [f.controller for f in fronts]
    if len(set(names)) == len(names):
        return names
    names = [Path(f.path).stem for f in fronts]
    if len(set(names)) == len(names):
        return names
    return [f.path for f in fronts]


def load_fronts(paths: Sequence[str | Path]) -> list[Front]:
    """Read front files that share their objectives; labelled for the comparison. Fronts
    recorded for other scenarios or another aggregate are compared with a warning."""
    import warnings

    from tunebench.errors import TunebenchWarning

    if not paths:
        raise FrontFileError("no front file given")
    fronts = [read_front(p) for p in paths]
    first = fronts[0]
    for f in fronts[1:]:
        if f.objectives != first.objectives:
            raise FrontFileError(
                f"{f.path}: objectives {', '.join(f.objectives)} differ from"
                f" {first.path}'s {', '.join(first.objectives)}; fronts compare on the same ones"
            )
        for key in ("scenarios", "aggregate"):
            if key in f.meta and key in first.meta and f.meta[key] != first.meta[key]:
                warnings.warn(
                    f"{f.path} and {first.path} were tuned for different {key}"
                    f" ({f.meta[key]} vs {first.meta[key]}); the comparison mixes them",
                    TunebenchWarning,
                    stacklevel=2,
                )
    return [
        dataclasses.replace(f, label=lab) for f, lab in zip(fronts, _labels(fronts), strict=True)
    ]


def compare_fronts(
    fronts: Sequence[Front], marks: Sequence[Mark] = (), png: str | Path | None = None
) -> FrontReport:
    """Knees, the dominance statement (two fronts or more) and the figure of ``fronts``."""
    knees = tuple(knee(f.points) for f in fronts)
    objectives = fronts[0].objectives
    stated = None
    if len(fronts) >= 2:
        stated = dominance([f.points for f in fronts], [f.label for f in fronts], objectives)
    if png is not None:
        plot_fronts(
            png,
            [f.points for f in fronts],
            [f.label for f in fronts],
            objectives,
            [(m.label, m.values[1], m.values[0]) for m in marks],
            knees,
        )
    return FrontReport(
        tuple(fronts), knees, stated, tuple(marks), None if png is None else str(png)
    )


def render_fronts(report: FrontReport, console: Any) -> None:
    """One table of every front's extremes and knee and the marked points, then the
    dominance statement, a sentence a line."""
    from rich.table import Table

    from tunebench.display import text

    objectives = report.fronts[0].objectives
    table = Table(title=f"Pareto fronts: {', '.join(objectives)} (lower is better)")
    table.add_column("front")
    table.add_column("point")
    table.add_column("trial", justify="right")
    for m in objectives:
        table.add_column(m, justify="right")
    for f, k in zip(report.fronts, report.knees, strict=True):
        p = f.points
        rows = [("lowest " + objectives[0], int(np.argmin(p[:, 0])))]
        rows.append(("knee", k))
        rows.append(("lowest " + objectives[1], _extreme(p[:, [1, 0, *range(2, p.shape[1])]], 0)))
        for i, (what, r) in enumerate(rows):
            table.add_row(
                f"{text(f.label)} ({len(p)} points)" if i == 0 else "",
                what,
                str(int(f.table["trial"].iloc[r])),
                *(f"{v:.4g}" for v in p[r]),
            )
        table.add_section()
    for m in report.marks:
        table.add_row(text(m.label), f"on {m.front}'s scenarios" if m.front else "", "",
                      *(f"{v:.4g}" for v in m.values))  # fmt: skip
    console.print(table)
    if report.dominance is not None:
        for line in report.dominance.lines:
            console.print(line, markup=False, highlight=False)
    if report.png:
        console.print(f"figure written to {text(report.png)}", markup=False, highlight=False)


def mark_points(
    fronts: Sequence[Front], gains_files: Sequence[str | Path] = (), paper: bool = False
) -> list[Mark]:
    """The paper's gains of each front's controller (``paper``) and gains files, simulated
    as points in the fronts' objectives on the loops its own controller's front records (its
    line 1: scenarios, aggregate, effort limits, allowed fail rate, Monte Carlo samples), or
    the first front's for a controller without one. A point over the limits says which in
    its label."""
    import warnings

    from tunebench.controllers import get_controller
    from tunebench.controllers.gains import read_gains_file

    if not gains_files and not paper:
        return []
    wanted: list[tuple[str, str, dict[str, Any] | None]] = []
    if paper:  # the paper's gains are a function of the model: filled in below
        for name in dict.fromkeys(f.controller for f in fronts):
            wanted.append((f"{get_controller(name).name} paper gains", name, None))
    for path in gains_files:
        gs = read_gains_file(path)
        wanted.append((gs.label, gs.controller, gs.gains))
    marks = []
    for label, controller, gains in wanted:
        ref = next((f for f in fronts if f.controller == controller), fronts[0])
        objective = _recorded_objective(ref, controller)
        if gains is None:
            gains = get_controller(controller).defaults(objective.scenarios[0].model)
        (ev,) = objective.evaluate([gains])
        if ev.value is None:
            warnings.warn(
                f"{label}: not marked, no point on {ref.label}'s scenarios: {ev.reason}",
                TunebenchWarning,
                stacklevel=2,
            )
            continue
        over = [_LIMIT_NAMES.get(k, k) for k, v in ev.constraints.items() if v > 0]
        if over:
            label += f" (over the limits: {', '.join(over)})"
        marks.append(Mark(label, tuple(ev.values), ref.label))
    return marks


# what an Evaluation's constraints say, in a mark's label
_LIMIT_NAMES = {
    "u_demand_over_limit": "|u_demand|",
    "sat_fraction_over_limit": "time at the limit",
    "fail_rate_over_limit": "loops that lose tracking",
}


def _recorded_objective(front: Front, controller: str) -> Any:
    """The objective ``front``'s line 1 records (its scenarios and arguments), for
    ``controller``'s gains."""
    from tunebench.model.scenario import load_scenario
    from tunebench.tuning.objective import Objective

    meta = front.meta
    if not isinstance(meta.get("scenarios"), list) or not meta["scenarios"]:
        raise FrontFileError(
            f"{front.path}: line 1 records no scenarios; --paper and --gains simulate on them"
        )
    files = meta.get("scenario_files") or [""] * len(meta["scenarios"])
    scenarios = tuple(
        load_scenario(file if file and Path(file).is_file() else name)
        for name, file in zip(meta["scenarios"], files, strict=True)
    )
    # the objective's arguments (aggregate, limits, Monte Carlo samples); older files: the
    # aggregate and limits of its identity
    args = dict(meta.get("objective_args") or {})
    if not args:
        ident = meta.get("objective_id", {})
        args = {k: ident[k] for k in ("u_limit", "max_sat_fraction") if k in ident}
        args["aggregate"] = meta.get("aggregate", "mean")
    if "u_limit" in args:
        args["u_limit"] = float(args["u_limit"])  # "inf" reads as inf
    try:
        return Objective(controller, scenarios, objectives=front.objectives, **args)
    except TypeError as exc:
        raise FrontFileError(f"{front.path}: line 1: key 'objective_args': {exc}") from None


def front_report(
    paths: Sequence[str | Path],
    gains_files: Sequence[str | Path] = (),
    paper: bool = False,
    png: str | Path | None = None,
) -> FrontReport:
    """``tunebench front``: read the fronts, simulate the marked points, compare, plot."""
    loaded = load_fronts(paths)
    return compare_fronts(loaded, mark_points(loaded, gains_files, paper), png)
