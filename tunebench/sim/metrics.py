"""Error statistics of one closed loop, accumulated while simulating (memory O(1) per run).

e = x_p - x_d (the paper's e1), sampled at every control instant t_k = k dt, k = 0..N-1,
together with the controller's demand u_demand,k, the command u_k (the demand clipped to
+-u_max) and the input u_a,k that reaches the valve over [t_k, t_k+1) (the command of
``delay`` periods earlier; see :mod:`tunebench.model.actuator`).

================  ====================================================  =====
metric            definition                                            unit
================  ====================================================  =====
max, min          max_k e_k, min_k e_k                                  m
mean              mean of e                                             m
rms               sqrt(mean(e^2))                                       m
std               standard deviation of e (Table 2's "Rms" column)      m
peak_to_peak      max - min                                             m
max_abs           max_k |e_k|                                           m
iae               sum_k |e_k| dt                                        m s
u_max_abs         max_k |u_k|, the command after the limit              V
u_rms             sqrt(mean(u^2)), the command after the limit          V
u_demand_max_abs  max_k |u_demand,k|: what the controller asked for     V
sat_fraction      fraction of steps with |u_demand,k| >= u_max          1
u_tv              sum_k |u_a,k - u_a,k-1| / (N dt), u_a,-1 = 0: total   V/s
                  variation of the applied input per second (chatter)
diverged          the run left the plant's valid region (all above inf)
================  ====================================================  =====

The paper's Table 2 labels its fourth column "standard deviation (Rms)"; its values match the
standard deviation, so :data:`TABLE2_COLUMNS` maps that column to ``std``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tunebench.defaults import DEFAULT_LOST_FRACTION, DEFAULT_MAX_SAT_FRACTION, DEFAULT_U_LIMIT
from tunebench.model.vecmath import fmax, fmin

__all__ = [
    "AGGREGATES",
    "BOUNDED_METRICS",
    "DEFAULT_LOST_FRACTION",
    "DEFAULT_MAX_SAT_FRACTION",
    "DEFAULT_U_LIMIT",
    "EFFORT_METRICS",
    "METRICS",
    "TABLE2_COLUMNS",
    "UNITS",
    "accumulate",
    "accumulate_lane",
    "aggregate",
    "effort_violations",
    "finalize",
    "lost_tracking",
    "lower_bounds",
    "metric_label",
    "new_accumulator",
    "over_limits",
    "wilcoxon_less",
]

# DEFAULT_LOST_FRACTION (tracking lost) and the effort limits DEFAULT_U_LIMIT (V) and
# DEFAULT_MAX_SAT_FRACTION are set, and their values argued, in tunebench.defaults (the command
# line's help shows them without importing numba).

METRICS: tuple[str, ...] = (
    "max",
    "min",
    "mean",
    "rms",
    "std",
    "peak_to_peak",
    "max_abs",
    "iae",
    "u_max_abs",
    "u_rms",
    "u_demand_max_abs",
    "sat_fraction",
    "u_tv",
)
# The metrics that measure effort rather than error.
EFFORT_METRICS: tuple[str, ...] = (
    "u_max_abs",
    "u_rms",
    "u_demand_max_abs",
    "sat_fraction",
    "u_tv",
)
# Each metric's unit (the table above; 1: a fraction) and what it is, as a figure's axis says.
UNITS: dict[str, str] = {
    "max": "m", "min": "m", "mean": "m", "rms": "m", "std": "m", "peak_to_peak": "m",
    "max_abs": "m", "iae": "m s", "u_max_abs": "V", "u_rms": "V", "u_demand_max_abs": "V",
    "sat_fraction": "1", "u_tv": "V/s",
}  # fmt: skip
_QUANTITIES = {
    "max": "max tracking error e",
    "min": "min tracking error e",
    "mean": "mean tracking error e",
    "rms": "rms tracking error e",
    "std": "standard deviation of the tracking error e",
    "peak_to_peak": "peak-to-peak tracking error e",
    "max_abs": "max |e|, largest tracking error",
    "iae": "integral of |e| over time, IAE",
    "u_max_abs": "max |u|, valve command after the limit",
    "u_rms": "rms valve command u",
    "u_demand_max_abs": "max |u demand|, valve command asked for",
    "sat_fraction": "fraction of steps at the command limit",
    "u_tv": "valve input total variation u TV",
}


def metric_label(metric: str) -> str:
    """An axis label: the metric's quantity and unit, ``rms tracking error e (m)``."""
    return f"{_QUANTITIES.get(metric, metric)} ({UNITS[metric]})"


# Table 2 column title -> our metric.
TABLE2_COLUMNS = {
    "Max": "max",
    "Min": "min",
    "Mean": "mean",
    "Rms": "std",
    "Peak to peak": "peak_to_peak",
}

# Accumulator slots (N_ACC of them).
_N, _MAX, _MIN, _MEAN, _M2, _SUM_E2, _SUM_ABS, _U_MAX, _SUM_U2 = range(9)
_DEMAND_MAX, _N_SAT, _TV, _U_PREV = range(9, 13)
N_ACC = 13


@nb.njit(cache=True)
def new_accumulator():
    acc = np.zeros(13)
    acc[_MAX] = -np.inf
    acc[_MIN] = np.inf
    return acc


def new_accumulators(batch: int) -> np.ndarray:
    """(batch, N_ACC): a fresh accumulator per member."""
    return np.tile(new_accumulator(), (batch, 1))


@nb.njit(cache=True)
def accumulate(acc, e, u, u_demand, u_max, u_applied):
    """Add one sample; Welford's update keeps std accurate when |mean| >> std."""
    accumulate_lane(acc, 0, 1, e, u, u_demand, u_max, u_applied)


@nb.njit(cache=True, inline="always")
def accumulate_lane(acc, col, stride, e, u, u_demand, u_max, u_applied):
    """:func:`accumulate` into member ``col`` of accumulators laid out structure-of-arrays
    (slot j at ``j * stride + col``)."""
    n = acc[_N * stride + col] + 1.0
    acc[_N * stride + col] = n
    acc[_MAX * stride + col] = fmax(acc[_MAX * stride + col], e)
    acc[_MIN * stride + col] = fmin(acc[_MIN * stride + col], e)
    mean = acc[_MEAN * stride + col]
    delta = e - mean
    mean += delta / n
    acc[_MEAN * stride + col] = mean
    acc[_M2 * stride + col] += delta * (e - mean)
    acc[_SUM_E2 * stride + col] += e * e
    acc[_SUM_ABS * stride + col] += abs(e)
    acc[_U_MAX * stride + col] = fmax(acc[_U_MAX * stride + col], abs(u))
    acc[_SUM_U2 * stride + col] += u * u
    acc[_DEMAND_MAX * stride + col] = fmax(acc[_DEMAND_MAX * stride + col], abs(u_demand))
    # a select, not a branch: adds exactly 1.0 or 0.0 to a whole number
    acc[_N_SAT * stride + col] += 1.0 if abs(u_demand) >= u_max else 0.0
    acc[_TV * stride + col] += abs(u_applied - acc[_U_PREV * stride + col])
    acc[_U_PREV * stride + col] = u_applied


@nb.njit(cache=True)
def finalize(acc, dt, out):
    """Write the METRICS of an accumulator into ``out`` (len(METRICS),)."""
    n = acc[_N]
    out[0] = acc[_MAX]
    out[1] = acc[_MIN]
    out[2] = acc[_MEAN]
    out[3] = math.sqrt(acc[_SUM_E2] / n)
    out[4] = math.sqrt(acc[_M2] / n)
    out[5] = acc[_MAX] - acc[_MIN]
    out[6] = max(acc[_MAX], -acc[_MIN])
    out[7] = acc[_SUM_ABS] * dt
    out[8] = acc[_U_MAX]
    out[9] = math.sqrt(acc[_SUM_U2] / n)
    out[10] = acc[_DEMAND_MAX]
    out[11] = acc[_N_SAT] / n
    out[12] = acc[_TV] / (n * dt)


# How a set of per-loop values (scenarios x Monte Carlo samples) becomes one number.
AGGREGATES: tuple[str, ...] = ("mean", "max", "p90", "p95", "cvar90", "worst")


def aggregate(values: np.ndarray, how: str) -> float:
    """Aggregate per-loop metric values; ``inf`` (a diverged loop) propagates where it counts.

    mean; max and worst (the same: the largest); p90, p95: the 90th / 95th percentile
    (numpy's linear interpolation between order statistics); cvar90: the mean of the worst
    10 % of the values, ceil(0.1 n) of them (the conditional value at risk: unlike p90 it sees
    how bad the tail is).
    """
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 0:
        raise ValueError("nothing to aggregate")
    if how == "mean":
        return float(np.mean(v))
    if how in ("max", "worst"):
        return float(np.max(v))
    if how in ("p90", "p95"):
        q = 0.9 if how == "p90" else 0.95
        # numpy's linear rule, written out: np.quantile turns inf - inf into nan
        s = np.sort(v)
        pos = q * (v.size - 1)
        lo, hi = s[math.floor(pos)], s[math.ceil(pos)]
        frac = pos - math.floor(pos)
        if math.isinf(hi):
            return float(hi if frac > 0.0 or math.isinf(lo) else lo)
        return float(lo + (hi - lo) * frac)
    if how == "cvar90":
        k = math.ceil(0.1 * v.size)
        return float(np.mean(np.sort(v)[-k:]))
    raise ValueError(f"unknown aggregate {how!r} (aggregates: {', '.join(AGGREGATES)})")


# Metrics with a lower bound while the loop runs (an early abort can use them); std and mean
# have none (a later sample can lower them).
BOUNDED_METRICS: tuple[str, ...] = ("rms", "max_abs", "iae", "peak_to_peak")


def lower_bounds(acc: np.ndarray, n_total: np.ndarray, dt: np.ndarray, metric: str) -> np.ndarray:
    """Per loop, a lower bound on ``metric``'s final value from its accumulators after k of its
    ``n_total`` steps (acc: (loops, N_ACC)); at k = n_total it is the final value.

    With S_k = sum of e^2, M_k = max e, m_k = min e, A_k = sum |e| over the first k samples:
    rms_final = sqrt(S_N / N) >= sqrt(S_k / N); max_abs_final >= max(M_k, -m_k, 0);
    iae_final = A_N dt >= A_k dt; peak_to_peak_final = M_N - m_N >= max(M_k - m_k, 0). Each
    holds in floating point too: the sums add terms >= 0 (a rounded sum never falls) and
    sqrt, the division, the product and the difference are correctly rounded, so monotone.
    """
    acc = np.asarray(acc, dtype=float)
    if metric == "rms":
        return np.sqrt(acc[:, _SUM_E2] / np.asarray(n_total, dtype=float))
    if metric == "max_abs":
        return np.maximum(np.maximum(acc[:, _MAX], -acc[:, _MIN]), 0.0)
    if metric == "iae":
        return acc[:, _SUM_ABS] * np.asarray(dt, dtype=float)
    if metric == "peak_to_peak":
        return np.maximum(acc[:, _MAX] - acc[:, _MIN], 0.0)  # no sample yet: -inf - inf
    bounded = ", ".join(BOUNDED_METRICS)
    raise ValueError(f"metric {metric!r} has no lower bound while it runs (bounded: {bounded})")


# --- pass or fail: lost tracking and the effort limits, per loop ---------------------------


def lost_tracking(
    diverged: np.ndarray,
    rms: np.ndarray,
    amplitude: np.ndarray | float,
    lost_fraction: float = DEFAULT_LOST_FRACTION,
) -> np.ndarray:
    """Per loop, True where tracking is lost: the loop diverged, or rms(e) is not finite or
    above ``lost_fraction`` x the reference ``amplitude`` (m)."""
    rms = np.asarray(rms, dtype=float)
    limit = lost_fraction * np.asarray(amplitude, dtype=float)
    return np.asarray(diverged, dtype=bool) | ~(rms <= limit)


def over_limits(
    u_demand: np.ndarray,
    sat_fraction: np.ndarray,
    u_limit: float = DEFAULT_U_LIMIT,
    max_sat_fraction: float = DEFAULT_MAX_SAT_FRACTION,
) -> np.ndarray:
    """Per loop, True where the effort breaks a limit: max |u_demand| above ``u_limit`` (V) or
    the fraction of steps at the command limit above ``max_sat_fraction`` (a diverged loop's
    +inf metrics break both)."""
    u_demand = np.asarray(u_demand, dtype=float)
    sat_fraction = np.asarray(sat_fraction, dtype=float)
    return ~(u_demand <= u_limit) | ~(sat_fraction <= max_sat_fraction)


def effort_violations(
    u_demand: float, sat_fraction: float, u_limit: float, max_sat_fraction: float
) -> str:
    """'' when within both effort limits, else what is over which limit."""
    parts = []
    if not u_demand <= u_limit:
        parts.append(f"asks for |u| up to {u_demand:.4g} V > u_limit {u_limit:.4g} V")
    if not sat_fraction <= max_sat_fraction:
        parts.append(
            f"at the command limit in {100 * sat_fraction:.3g} % of the steps"
            f" > max_sat_fraction {100 * max_sat_fraction:.3g} %"
        )
    return "; ".join(parts)


def wilcoxon_less(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """One-sided Wilcoxon signed-rank test of a < b on paired samples (the same Monte Carlo
    draws), and the effect size: ``{"p", "median_ratio", "n"}``. The gate's test (``check
    --samples``) and the page's (the winner against the runner-up).

    A diverged loop (+inf) ranks above every finite value: it is replaced by a number larger
    than all of them, so the ranks, which are all the test uses, are right.
    """
    both = np.concatenate([a, b])
    finite = both[np.isfinite(both)]
    big = 2.0 * (np.max(np.abs(finite)) if finite.size else 1.0) + 1.0
    a2, b2 = np.where(np.isfinite(a), a, big), np.where(np.isfinite(b), b, big)
    if np.all(a2 == b2):
        p = 1.0
    else:
        from scipy import stats  # slow to import: only when testing

        p = float(stats.wilcoxon(a2, b2, alternative="less").pvalue)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = float(np.median(a2 / b2))
    return {"p": p, "median_ratio": ratio, "n": float(len(a))}
