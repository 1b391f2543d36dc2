"""References beyond the sine: a prefiltered staircase, a point-to-point motion profile, a
recorded position through the same prefilter; tabulated on the simulation grid.

The backstepping controllers need x_d and its first three derivatives. The sine
(:class:`tunebench.model.signals.Reference`) is an analytic function the kernels evaluate at
each control instant; these kinds are computed here, in numpy and scipy, once per scenario, as
a table (n_steps + 1, 4) of x_d, x_d', x_d'', x_d''' at t_n = n dt, which both kernels read at
step n (the controllers sample x_d at t_n only: zero-order hold). 4 floats a step: 4 MB for a
25 s run at dt = 0.2 ms, shared by every member of the scenario.

=============  ===========================================================  =========
symbol         meaning                                                      unit
=============  ===========================================================  =========
n, w_f         prefilter order and corner, F(s) = (w_f / (s + w_f))^n       1, rad/s
t_k, H_k       the staircase's step times and heights (level changes)      s, m
P(n, x)        regularised lower gamma function, 1 - e^-x sum_{j<n} x^j/j!  1
v, a, j        a move's speed, acceleration and jerk limits                 m/s, m/s^2, m/s^3
=============  ===========================================================  =========

- steps: x_d = x_0 + sum_k H_k P(n, w_f (t - t_k)) for t >= t_k, the exact response of F to
  the staircase; its derivatives are those of the gamma CDF (:func:`gamma_cdf_derivatives`).
  With n >= 4 x_d''' is continuous; with n = 3 it jumps by H_k w_f^3 at each step (bounded).
- profile: rest-to-rest moves, each a 7-segment jerk-limited S-curve (jerk +-j, acceleration
  at most a, speed at most v; short moves reach neither), or without a jerk limit a trapezoid
  (x_d'' jumps, x_d''' = 0): x_d is piecewise cubic, exactly (:func:`move_segments`).
- csv: the linear interpolation u(t) of recorded samples through F, exactly on the grid: the
  chain of n first-order lags z_i' = w_f (z_{i-1} - z_i), z_0 = u, y = z_n, stepped with the
  exponential of its (augmented, piecewise-linear-input) matrix; y^(k) = w_f^k sum_i C(k, i)
  (-1)^(k-i) z_{n-i}. It lags the recording by about n / w_f.
- samples (:class:`Samples`): a recorded signal that is not a position, a valve input (V) for
  the ``replay`` controller (tunebench/controllers/replay.py) to apply: linearly interpolated at
  t_n, no prefilter (a prefilter would delay and smooth the input the valve got), derivatives
  0. Built in code (tunebench.identification), not from a scenario file.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import math
from pathlib import Path

import numba as nb
import numpy as np

__all__ = [
    "PREFILTER_ORDERS",
    "CsvReference",
    "Move",
    "Profile",
    "Samples",
    "Steps",
    "gamma_cdf_derivatives",
    "lag_chain_table",
    "move_segments",
    "read_samples",
    "reference_table",
]

PREFILTER_ORDERS = range(3, 9)  # n: x_d''' needs n >= 3, and is continuous from n = 4


def _half(extent: tuple[float, float]) -> float:
    return 0.5 * (extent[1] - extent[0])


def _check_prefilter(order: int, omega: float) -> None:
    if order not in PREFILTER_ORDERS:
        raise ValueError(f"prefilter_order must be an integer in 3..8, got {order!r}")
    if not omega > 0.0:
        raise ValueError(f"prefilter_omega must be > 0 rad/s, got {omega!r}")


def gamma_cdf_derivatives(x: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
    """P(n, x) and its first three derivatives in x (0 for x < 0; right-continuous at 0,
    where for n = 3 the third jumps to 1): the unit step response of (1 / (s + 1))^n at
    time x, and its derivatives."""
    x = np.asarray(x, dtype=float)
    xp = np.maximum(x, 0.0)
    e = np.exp(-xp)
    term, partial = np.ones_like(xp), np.zeros_like(xp)
    for j in range(n):  # sum_{j<n} x^j / j!
        partial += term
        term = term * xp / (j + 1)
    fact = math.factorial(n - 1)
    # x^(n-1) e^-x / (n-1)! and its derivatives, the powers written out (n >= 3)
    p1 = xp ** (n - 1) * e / fact
    p2 = xp ** (n - 2) * (n - 1 - xp) * e / fact
    p3 = xp ** (n - 3) * ((n - 1) * (n - 2) - 2 * (n - 1) * xp + xp * xp) * e / fact
    on = x >= 0.0
    return (
        np.where(on, 1.0 - e * partial, 0.0),
        np.where(on, p1, 0.0),
        np.where(on, p2, 0.0),
        np.where(on, p3, 0.0),
    )


@dataclasses.dataclass(frozen=True)
class Steps:
    """A staircase x_0 -> levels[k] at times[k], through F(s) = (w_f / (s + w_f))^n; SI units."""

    times: tuple[float, ...]  # s, strictly increasing, >= 0
    levels: tuple[float, ...]  # m
    prefilter_omega: float  # rad/s
    prefilter_order: int = 4
    initial: float = 0.0  # m

    kind = "steps"

    def __post_init__(self) -> None:
        if len(self.levels) != len(self.times):
            raise ValueError(
                f"levels must have one level per time: {len(self.levels)} levels,"
                f" {len(self.times)} times"
            )
        if any(t < 0.0 for t in self.times) or any(
            b <= a for a, b in zip(self.times, self.times[1:], strict=False)
        ):
            raise ValueError(f"times must be >= 0 and strictly increasing, got {self.times!r}")
        _check_prefilter(self.prefilter_order, self.prefilter_omega)

    @property
    def extent(self) -> tuple[float, float]:
        """(lowest, highest) x_d, m: the levels with the initial one (the prefilter, whose step
        response rises monotonically, stays inside them)."""
        values = (self.initial, *self.levels)
        return min(values), max(values)

    @property
    def amplitude(self) -> float:
        """m, half the :attr:`extent`."""
        return _half(self.extent)

    @property
    def peak_speed(self) -> float:
        """m/s, the largest step's peak speed |H| w_f (n-1)^(n-1) e^-(n-1) / (n-1)!."""
        n, heights = self.prefilter_order, np.diff((self.initial, *self.levels))
        peak = (n - 1) ** (n - 1) * math.exp(-(n - 1)) / math.factorial(n - 1)
        return float(np.max(np.abs(heights), initial=0.0)) * self.prefilter_omega * peak

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """(len(t), 4): x_d, x_d', x_d'', x_d''' at the times t (s)."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, 4))
        out[:, 0] = self.initial
        w, n = self.prefilter_omega, self.prefilter_order
        before = self.initial
        for t_k, level in zip(self.times, self.levels, strict=True):
            height, before = level - before, level
            derivs = gamma_cdf_derivatives(w * (t - t_k), n)
            for k in range(4):
                out[:, k] += height * w**k * derivs[k]
        return out


@dataclasses.dataclass(frozen=True)
class Move:
    """One rest-to-rest move of a profile: to ``target`` (m) within the speed, acceleration and
    jerk limits (m/s, m/s^2, m/s^3; jerk inf: a trapezoid), then ``dwell`` s at the target."""

    target: float
    speed: float
    acceleration: float
    jerk: float = math.inf
    dwell: float = 0.0

    def __post_init__(self) -> None:
        for key in ("speed", "acceleration", "jerk"):
            if not getattr(self, key) > 0.0:
                raise ValueError(f"{key} must be > 0, got {getattr(self, key)!r}")
        if not self.dwell >= 0.0:
            raise ValueError(f"dwell must be >= 0, got {self.dwell!r}")


def _accel_time(v: float, a: float, j: float) -> float:
    """How long a rest-to-speed-v phase lasts with limits a and j (the S-curve's first half)."""
    if math.isinf(j):
        return v / a
    return v / a + a / j if v >= a * a / j else 2.0 * math.sqrt(v / j)


def move_segments(x0: float, move: Move) -> list[tuple[float, float]]:
    """The move from rest at x0 as (duration s, jerk m/s^3) segments, in order: the 7 of an
    S-curve (jerk +-j, 0) or, without a jerk limit, the 3 of a trapezoid as (duration s,
    acceleration m/s^2). A move too short to reach v peaks at the v_p < v that covers its
    distance, v_p T_a(v_p) = distance (scipy's brentq; T_a: :func:`_accel_time`), and one too
    short to reach a at a_p = sqrt(v_p j) < a: the standard reduced cases."""
    distance = abs(move.target - x0)
    if distance == 0.0:
        return []
    sign = 1.0 if move.target > x0 else -1.0
    v, a, j = move.speed, move.acceleration, move.jerk
    if v * _accel_time(v, a, j) > distance:  # v not reached: the speed that covers it
        import scipy.optimize  # here: a quarter second to import, for the scenarios that move

        v_p = scipy.optimize.brentq(
            lambda s: s * _accel_time(s, a, j) - distance, 0.0, v, xtol=1e-300, rtol=1e-15
        )
        cruise = 0.0
    else:
        v_p = v
        cruise = (distance - v * _accel_time(v, a, j)) / v
    if math.isinf(j):  # trapezoid: (duration, acceleration) with jerk absent
        t_a = v_p / a
        return [(t_a, sign * a), (cruise, 0.0), (t_a, -sign * a)]
    t_j = min(a / j, math.sqrt(v_p / j))
    a_p = j * t_j
    t_c = max(v_p / a_p - t_j, 0.0)  # 0 when a is not reached (up to rounding)
    return [
        (t_j, sign * j), (t_c, 0.0), (t_j, -sign * j), (cruise, 0.0),
        (t_j, -sign * j), (t_c, 0.0), (t_j, sign * j),
    ]  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Profile:
    """Rest-to-rest moves from ``initial`` (m) starting at ``start`` (s), one after another,
    each held ``dwell`` s at its target; SI units."""

    moves: tuple[Move, ...]
    initial: float = 0.0  # m
    start: float = 0.0  # s

    kind = "profile"

    def __post_init__(self) -> None:
        if not self.start >= 0.0:
            raise ValueError(f"start must be >= 0, got {self.start!r}")

    @property
    def extent(self) -> tuple[float, float]:
        """(lowest, highest) x_d, m: the initial position and the targets (a rest-to-rest move
        never overshoots its target)."""
        values = (self.initial, *(m.target for m in self.moves))
        return min(values), max(values)

    @property
    def amplitude(self) -> float:
        """m, half the :attr:`extent`."""
        return _half(self.extent)

    @property
    def peak_speed(self) -> float:
        """m/s, the largest speed of the moves (a move's v, or the lower peak of a short one)."""
        return float(np.max(np.abs(self.pieces()[:, 2]), initial=0.0))

    def arrivals(self) -> list[float]:
        """s, when each move reaches its target."""
        return [t for t, _ in self._schedule()]

    def _schedule(self) -> list[tuple[float, list]]:
        t, x, out = self.start, self.initial, []
        for move in self.moves:
            segments = move_segments(x, move)
            t += sum(d for d, _ in segments)
            out.append((t, segments))
            t += move.dwell
            x = move.target
        return out

    @functools.cache  # noqa: B019 (frozen and hashable: the cache is per profile)
    def pieces(self) -> np.ndarray:
        """(pieces, 5): start time, x, x', x'' at it, and x''' (or, for a trapezoid's
        acceleration phases, x'' held): the profile piecewise cubic from t = -inf."""
        rows = [(-math.inf, self.initial, 0.0, 0.0, 0.0)]
        t, x = self.start, self.initial
        for move, (_, segments) in zip(self.moves, self._schedule(), strict=True):
            v = a = 0.0
            trapezoid = math.isinf(move.jerk)
            for duration, value in segments:
                jerk, a = (0.0, value) if trapezoid else (value, a)
                rows.append((t, x, v, a, jerk))
                x += v * duration + a * duration**2 / 2 + jerk * duration**3 / 6
                v += a * duration + jerk * duration**2 / 2
                a += jerk * duration
                t += duration
            x = move.target  # arrive exactly, at rest
            rows.append((t, x, 0.0, 0.0, 0.0))
            t += move.dwell
        return np.array(rows)

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """(len(t), 4): x_d, x_d', x_d'', x_d''' at the times t (s)."""
        t = np.asarray(t, dtype=float)
        p = self.pieces()
        k = np.searchsorted(p[:, 0], t, side="right") - 1
        tau = np.where(k > 0, t - p[k, 0], 0.0)
        x, v, a, j = p[k, 1], p[k, 2], p[k, 3], p[k, 4]
        return np.stack(
            [
                x + v * tau + a * tau**2 / 2 + j * tau**3 / 6,
                v + a * tau + j * tau**2 / 2,
                a + j * tau,
                j,
            ],
            axis=1,
        )


@dataclasses.dataclass(frozen=True)
class CsvReference:
    """Recorded positions (``times`` s, strictly increasing; ``positions`` m), linearly
    interpolated (the first position before the first sample, the last after the last) and
    passed through F(s) = (w_f / (s + w_f))^n; ``file``: where they were read from."""

    file: str
    times: tuple[float, ...]
    positions: tuple[float, ...]
    prefilter_omega: float  # rad/s
    prefilter_order: int = 4

    kind = "csv"

    def __post_init__(self) -> None:
        _check_prefilter(self.prefilter_order, self.prefilter_omega)

    @property
    def extent(self) -> tuple[float, float]:
        """(lowest, highest) recorded position, m."""
        return min(self.positions), max(self.positions)

    @property
    def amplitude(self) -> float:
        """m, half the :attr:`extent`."""
        return _half(self.extent)

    @property
    def peak_speed(self) -> float:
        """m/s, the recording's steepest slope: F averages the slope, so |x_d'| stays below."""
        slopes = np.diff(self.positions) / np.diff(self.times)
        return float(np.max(np.abs(slopes), initial=0.0))


@dataclasses.dataclass(frozen=True)
class Samples:
    """A recorded signal (``times`` s, strictly increasing; ``values`` in its own unit, V for a
    valve input) linearly interpolated at t_n = n dt (the first value before the first sample,
    the last after the last), without a prefilter; its "derivatives" are 0. The x_d a
    ``replay`` controller reads as its demand; ``file``: where it was read from."""

    times: tuple[float, ...]
    values: tuple[float, ...]
    file: str = ""

    kind = "samples"

    def __post_init__(self) -> None:
        if len(self.times) != len(self.values) or not self.times:
            raise ValueError("samples need as many values as times, at least one")
        if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ValueError("times must be strictly increasing")

    @property
    def extent(self) -> tuple[float, float]:
        """(lowest, highest) value."""
        return min(self.values), max(self.values)

    @property
    def amplitude(self) -> float:
        """Half the :attr:`extent`."""
        return _half(self.extent)

    @property
    def peak_speed(self) -> float:
        """The steepest slope of the samples (unit/s)."""
        slopes = np.diff(self.values) / np.diff(self.times)
        return float(np.max(np.abs(slopes), initial=0.0))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """(len(t), 4): the interpolated value at the times t (s), then three zeros."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, 4))
        out[:, 0] = np.interp(t, np.asarray(self.times), np.asarray(self.values))
        return out


def read_samples(path: Path) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(times s, positions m) of a CSV file whose header names ``time`` and ``position``
    columns (optionally with their unit: ``time [s]``, ``position [m]``; other columns are
    ignored). A ValueError says what is wrong: the row (the file's line) and the column."""
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
    except FileNotFoundError:
        raise ValueError("no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read: {exc}") from None
    if not rows:
        raise ValueError("empty file: it needs a header naming 'time' and 'position'")
    columns = {}
    for i, name in enumerate(rows[0]):
        name, _, unit = name.strip().partition("[")
        columns[name.strip()] = (i, unit.rstrip("] ").strip())
    found = []
    for name, unit in (("time", "s"), ("position", "m")):
        if name not in columns:
            raise ValueError(f"no column '{name}' in the header (columns: {', '.join(columns)})")
        index, given = columns[name]
        if given not in ("", unit):
            raise ValueError(f"column '{name}' must be in [{unit}], got [{given}]")
        found.append(index)
    values: list[list[float]] = [[], []]
    for line, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue  # a blank line
        for out, index, name in zip(values, found, ("time", "position"), strict=True):
            cell = row[index].strip() if index < len(row) else ""
            try:
                value = float(cell)
            except ValueError:
                raise ValueError(f"row {line}, column '{name}': not a number: {cell!r}") from None
            if not math.isfinite(value):
                raise ValueError(f"row {line}, column '{name}': must be finite, got {cell!r}")
            out.append(value)
    times, positions = values
    if not times:
        raise ValueError("no samples below the header")
    for k in range(1, len(times)):
        if not times[k] > times[k - 1]:
            raise ValueError(
                f"column 'time' must be strictly increasing: {times[k]!r} after {times[k - 1]!r}"
                f" (sample {k + 1})"
            )
    return tuple(times), tuple(positions)


def _chain_matrix(n: int, w: float) -> np.ndarray:
    """The augmented chain (z_1 .. z_n, u, s, 1) under a piecewise-linear input u' = s."""
    m = np.zeros((n + 3, n + 3))
    for i in range(n):
        m[i, i] = -w
        m[i, i - 1 if i > 0 else n] = w  # z_i' = w (z_{i-1} - z_i), z_0 = u
    m[n, n + 1] = 1.0  # u' = s; s' = 0; 1' = 0
    return m


@nb.njit(cache=True)
def _step_chain(state, step, special_at, special, out):
    """Row n of ``out``: the chain's state at t_n; one matrix a grid step (``step``), or
    ``special[k]`` for the step that starts at t_{special_at[k]} (it holds breakpoints)."""
    d = state.shape[0]
    state = state.copy()
    new = np.empty(d)
    k = 0
    for n in range(out.shape[0]):
        out[n] = state
        m = step
        if k < special_at.shape[0] and special_at[k] == n:
            m = special[k]
            k += 1
        for i in range(d):
            acc = 0.0
            for c in range(d):
                acc += m[i, c] * state[c]
            new[i] = acc
        state[:] = new


def lag_chain_table(ref: CsvReference, dt: float, n_steps: int) -> np.ndarray:
    """(n_steps + 1, 4): x_d, x_d', x_d'', x_d''' at t_n = n dt of the recording through F."""
    n, w = ref.prefilter_order, ref.prefilter_omega
    times, pos = np.array(ref.times), np.array(ref.positions)
    slopes = np.append(np.diff(pos) / np.diff(times), 0.0)  # the slope after each breakpoint
    mat = _chain_matrix(n, w)
    d = n + 3
    import scipy.linalg  # here: a fifth of a second to import, for the recorded references

    def flow(h: float) -> np.ndarray:
        return scipy.linalg.expm(mat * h)

    def reset(s: float) -> np.ndarray:
        r = np.eye(d)
        r[n + 1, :] = 0.0
        r[n + 1, n + 2] = s  # s := the new slope
        return r

    # at rest at the first position up to the first sample (or t = 0, if that is earlier)
    state = np.zeros(d)
    state[: n + 1] = pos[0]
    state[n + 2] = 1.0
    t = min(0.0, times[0])
    k = 0
    while k < times.size and times[k] <= 0.0:  # breakpoints at or before t = 0
        state = reset(slopes[k]) @ flow(times[k] - t) @ state
        t = times[k]
        k += 1
    state = flow(-t) @ state
    grid_step = flow(dt)
    special_at, special = [], []
    while k < times.size:
        cell = int(times[k] // dt)
        while (cell + 1) * dt <= times[k]:  # rounding: the cell whose end is past t_k
            cell += 1
        if cell >= n_steps:
            break
        m, t = np.eye(d), cell * dt
        while k < times.size and times[k] < (cell + 1) * dt:
            m = reset(slopes[k]) @ flow(times[k] - t) @ m
            t = times[k]
            k += 1
        special_at.append(cell)
        special.append(flow((cell + 1) * dt - t) @ m)
    z = np.empty((n_steps + 1, d))
    _step_chain(
        state, grid_step, np.array(special_at, dtype=np.int64),
        np.array(special).reshape(len(special), d, d), z,
    )  # fmt: skip
    out = np.empty((n_steps + 1, 4))
    chain = np.concatenate([z[:, n : n + 1], z[:, :n]], axis=1)  # z_0 = u, z_1, .., z_n
    for order in range(4):
        out[:, order] = w**order * sum(
            math.comb(order, i) * (-1) ** (order - i) * chain[:, n - i] for i in range(order + 1)
        )
    return out


@functools.lru_cache(maxsize=16)
def reference_table(
    ref: Steps | Profile | CsvReference | Samples, dt: float, n_steps: int
) -> np.ndarray:
    """(n_steps + 1, 4): x_d, x_d', x_d'', x_d''' at t_n = n dt, n = 0 .. n_steps (read only:
    cached, a tuning run packs its batches over and over)."""
    if isinstance(ref, CsvReference):
        table = lag_chain_table(ref, dt, n_steps)
    else:
        table = ref.evaluate(np.arange(n_steps + 1) * dt)
    table.flags.writeable = False
    return table
