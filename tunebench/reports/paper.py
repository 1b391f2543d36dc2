"""The paper's published numbers, as data: what tunebench tries to reproduce.

Source: H. Chen, "Adaptive backstepping control for electro-hydraulic servo system in extension
sleeve press-fitting process of bearing pressing machine", Sec. 5, Table 2, Figs. 3-5 and the
abstract. Only numbers are copied here; the paper's text is not.

Table 2's fourth column is titled "Rms" but holds the standard deviation of the error, so its
values are stored under our metric name ``std`` (see :data:`tunebench.sim.metrics.TABLE2_COLUMNS`).
"""

from __future__ import annotations

import dataclasses

from tunebench.sim.metrics import TABLE2_COLUMNS

__all__ = [
    "CITATION",
    "FIG3_CLAIMS",
    "FIG3_CONTROLLER",
    "FIG3_MAX_INPUT",
    "FIG3_MAX_INPUT_TIME",
    "FIG4_MAX_ERROR",
    "FIG5_ZOOM_WINDOWS",
    "HEADLINE_REDUCTION",
    "PAPER_TABLE2",
    "SIMULATION_STEP",
    "TABLE2_SCENARIO",
    "Fig3Claim",
]

CITATION = (
    'H. Chen, "Adaptive backstepping control for electro-hydraulic servo system in extension'
    ' sleeve press-fitting process of bearing pressing machine"'
)

# The shipped scenario that sets up Table 2: f = 20 sin(4 pi t) N, A_f = 10 N (Sec. 5).
TABLE2_SCENARIO = "paper-table2"
SIMULATION_STEP = 2.0e-4  # s, the paper's fixed step (Sec. 5)

# Table 2: displacement error e = x_p - x_d in m, controller -> our metric name -> value.
# Columns in the paper's order: Max, Min, Mean, Rms (= std), Peak to peak.
PAPER_TABLE2: dict[str, dict[str, float]] = {
    name: dict(zip(TABLE2_COLUMNS.values(), row, strict=True))
    for name, row in {
        "pid": (6.472e-02, -6.463e-02, -4.255e-04, 3.518e-02, 1.293e-01),
        "bsmca": (3.267e-04, -3.266e-04, -9.060e-07, 1.657e-04, 6.533e-04),
        "abca": (1.688e-04, -1.653e-04, 2.078e-07, 6.522e-05, 3.341e-04),
    }.items()
}

# Headline (abstract, Sec. 5 and Sec. 6): ABCA's maximum displacement error is this fraction
# below the other controller's.
HEADLINE_REDUCTION: dict[str, float] = {"bsmca": 0.4833, "pid": 0.9476}

# Sec. 5 on Fig. 4: the approximate maximum displacement error read off each panel, m.
# (The BSMCA value repeats the PID one; Table 2 gives 3.267e-4 for BSMCA.)
FIG4_MAX_ERROR: dict[str, float] = {"pid": 6.250e-02, "bsmca": 6.250e-02, "abca": 1.600e-04}

# Fig. 5: the zoomed windows, s.
FIG5_ZOOM_WINDOWS: tuple[tuple[float, float], ...] = ((19.0, 19.156), (22.943, 22.951))


@dataclasses.dataclass(frozen=True)
class Fig3Claim:
    """One panel of Fig. 3: ABCA's largest output displacement under one disturbance.

    ``relative_error`` is |max x_p - max x_d| / max x_d, a fraction; the paper's four values
    all follow from this definition and the maximum input of 0.2000 m.
    """

    scenario: str
    disturbance: str
    max_output: float  # m
    relative_error: float  # 1


FIG3_CONTROLLER = "abca"
FIG3_MAX_INPUT = 0.2000  # m
FIG3_MAX_INPUT_TIME = 22.771  # s
FIG3_CLAIMS: tuple[Fig3Claim, ...] = (
    Fig3Claim("paper-fig3-cosine", "cosine, 20 cos(4 pi t) N", 0.1990, 0.005),
    Fig3Claim("paper-fig3-step", "step", 0.1994, 0.003),
    Fig3Claim("paper-fig3-ramp", "ramp", 0.2008, 0.004),
    Fig3Claim("paper-fig3-pulse", "pulse", 0.1993, 0.0035),
)
