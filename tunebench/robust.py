"""Monte Carlo summaries: many samples of one scenario x controller x gains -> one row.

    summarise(metrics) -> DataFrame, one row per (scenario, controller, gains)

For every metric m of :data:`tunebench.metrics.METRICS`: ``m`` = the median over the samples,
``m_p95`` (95th percentile) and ``m_worst`` (largest; for ``min``, the most negative error is
not "worse", so every metric is summarised the same way and read with its definition). Then
``samples``, ``diverged_rate`` (fraction of samples whose loop diverged) and ``lost_rate``
(fraction whose rms error exceeds ``lost_fraction`` of the reference amplitude, or diverged:
tracking lost). A diverged sample's metrics are +inf, so they lift p95 and worst but leave the
median alone unless half the samples failed.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from tunebench.metrics import METRICS, aggregate

__all__ = ["DEFAULT_LOST_FRACTION", "SUMMARY_KEYS", "summarise"]

DEFAULT_LOST_FRACTION = 0.05  # tracking is lost when rms(e) > 5 % of the reference amplitude
GROUP = ("scenario", "controller", "gains")
SUMMARY_KEYS: tuple[str, ...] = (
    *GROUP,
    *(f"{m}{suffix}" for m in METRICS for suffix in ("", "_p95", "_worst")),
    "samples",
    "diverged_rate",
    "lost_rate",
)


def summarise(
    metrics: pd.DataFrame,
    amplitudes: dict[str, float],
    lost_fraction: float = DEFAULT_LOST_FRACTION,
) -> pd.DataFrame:
    """One row per (scenario, controller, gains) of a Monte Carlo metrics table.

    ``amplitudes``: scenario name -> reference amplitude (m), for the tracking-loss threshold.
    """
    if not lost_fraction > 0.0:
        raise ValueError(f"lost_fraction must be > 0, got {lost_fraction!r}")
    rows = []
    for key, group in metrics.groupby(list(GROUP), sort=False):
        row = dict(zip(GROUP, key, strict=True))
        for m in METRICS:
            v = group[m].to_numpy(dtype=float)
            row[m] = float(np.median(v))
            row[f"{m}_p95"] = aggregate(v, "p95")
            row[f"{m}_worst"] = aggregate(v, "worst")
        diverged = group["diverged"].to_numpy(dtype=bool)
        limit = lost_fraction * amplitudes[row["scenario"]]
        lost = diverged | (group["rms"].to_numpy(dtype=float) > limit)
        row["samples"] = len(group)
        row["diverged_rate"] = float(diverged.mean())
        row["lost_rate"] = float(lost.mean())
        rows.append(row)
    return pd.DataFrame(rows, columns=list(SUMMARY_KEYS))
