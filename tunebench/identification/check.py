"""Does an identified scenario predict the machine? One gain set simulated on the identified
scenario's Monte Carlo draws (its ``[uncertainty.plant]``: the 95 % intervals) and on the true
plant, the controller believing the estimates in both; the true plant's metric should lie in
the draws' range (issue 23)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from tunebench.model.scenario import Scenario
from tunebench.sim.batch import simulate

__all__ = ["GainsCheck", "check_gains_on_identified"]


@dataclasses.dataclass(frozen=True)
class GainsCheck:
    """The metric on the true plant and on each draw of the identified scenario."""

    metric: str
    true: float
    draws: np.ndarray

    @property
    def inside(self) -> bool:
        return bool(self.draws.min() <= self.true <= self.draws.max())

    def line(self) -> str:
        return (
            f"{self.metric}: true plant {self.true:.6g}; identified scenario's {self.draws.size}"
            f" draws {self.draws.min():.6g} .. {self.draws.max():.6g} (median"
            f" {np.median(self.draws):.6g}); inside: {'yes' if self.inside else 'no'}"
        )


def check_gains_on_identified(
    identified: Scenario,
    controller: str,
    gains: Mapping[str, Any],
    truth: Mapping[str, float],
    *,
    samples: int | None = None,
    metric: str = "rms",
) -> GainsCheck:
    """``gains`` of ``controller`` on ``identified``'s draws (``samples``, default the file's)
    and on its nominal scenario with the true plant ``truth`` (plant keys -> values) put in
    (the controller's belief stays the estimate); ``metric`` a column of the metrics."""
    drawn = simulate(identified, controller, dict(gains), samples=samples)
    true = simulate(identified, controller, dict(gains), samples=0, plants=[dict(truth)])
    draws = drawn.metrics[metric].to_numpy(dtype=float)
    return GainsCheck(metric, float(true.metrics[metric].iloc[0]), draws)
