"""What the reproduction report measures: the Table 2 set-up, its variants, Fig. 3.

:func:`build` measures everything in four batches: the Table 2 set-up and its variants (one
batch per integrator, :data:`VARIANTS`), and a full-resolution traced batch for the Fig. 3
scenarios and the start-up window (statistics over t >= :data:`WINDOW_START`); besides,
first-order estimates of the Table 2 plant (:class:`Estimates`: the valve's velocity gain,
PID's velocity lag, the hydraulic mode). All of it is one :class:`Reproduction`, which
:mod:`tunebench.reports.comparison` judges against the paper and
:mod:`tunebench.reports.reproduction` writes as Markdown (``tunebench report``).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tunebench.controllers import PAPER_CONTROLLERS, get_controller
from tunebench.model.integrators import EULER, HEUN, RK4, Tableau
from tunebench.model.scenario import Scenario, load_scenario
from tunebench.reports import paper
from tunebench.sim.batch import Member, simulate_batch

__all__ = [
    "VARIANTS",
    "WINDOW_START",
    "Estimates",
    "Fig3Result",
    "Reproduction",
    "Variant",
    "build",
    "estimates",
    "variant_title",
]

WINDOW_START = 5.0  # s: the "after start-up" statistics skip t < 5 s (or half a short run)


def _both(**changes: float) -> Callable[[Scenario], Scenario]:
    """Change the true plant and the controllers' model alike (the paper's plant was X)."""

    def apply(sc: Scenario) -> Scenario:
        return dataclasses.replace(
            sc, plant=sc.plant.replace(**changes), model=sc.model.replace(**changes)
        )

    return apply


def _same(sc: Scenario) -> Scenario:
    return sc


@dataclasses.dataclass(frozen=True)
class Variant:
    """One measured departure from our Table 2 set-up, and the gap it might explain."""

    key: str
    group: str  # which open point of the paper it probes
    title: str
    scenario: Callable[[Scenario], Scenario] = _same
    gains: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)
    controllers: tuple[str, ...] = PAPER_CONTROLLERS
    tableau: Tableau = RK4
    window: bool = False  # statistics after start-up only (from a full-resolution trace)


VARIANTS: tuple[Variant, ...] = (
    Variant("baseline", "as built", "ours: K_i 4e-5 m/V, rho 850, S_f(x2) c 1000, 25 s, RK4"),
    Variant(
        "ki-printed", "valve gain", "K_i = 4e-8 m/V (Table 1 as printed; scenario "
        "table1-as-printed)", _both(valve_gain=4.0e-8),
    ),
    Variant("ki-plus20", "valve gain", "K_i = 4.8e-5 m/V (+20 %)", _both(valve_gain=4.8e-5)),
    Variant("rho-700", "oil density", "rho = 700 kg/m^3", _both(oil_density=700.0)),
    Variant("rho-900", "oil density", "rho = 900 kg/m^3", _both(oil_density=900.0)),
    Variant(
        "rho-900-plant", "oil density", "rho = 900 kg/m^3 in the plant, 850 in the model",
        lambda sc: sc.with_plant(oil_density=900.0),
    ),
    Variant("slope-100", "friction shape", "S_f slope c = 100 s/m", _both(friction_slope=100.0)),
    Variant("slope-1e4", "friction shape", "S_f slope c = 1e4 s/m", _both(friction_slope=1e4)),
    Variant("no-friction", "friction shape", "A_f = 0 (no Coulomb friction)",
            _both(coulomb_friction=0.0)),
    Variant("t-23", "duration", "duration 23 s (the least the text allows)",
            lambda sc: dataclasses.replace(sc, duration=23.0)),
    Variant("t-30", "duration", "duration 30 s",
            lambda sc: dataclasses.replace(sc, duration=30.0)),
    Variant("window", "time window", f"statistics over t >= {WINDOW_START:g} s only (no start-up)",
            window=True),
    Variant("dt-1e-4", "integration step", "dt = 0.1 ms (control and integration)",
            lambda sc: dataclasses.replace(sc, dt=1.0e-4)),
    Variant("dt-5e-5", "integration step", "dt = 0.05 ms",
            lambda sc: dataclasses.replace(sc, dt=5.0e-5)),
    Variant("euler", "integration step", "forward Euler at dt = 0.2 ms", tableau=EULER),
    Variant("heun", "integration step", "Heun (RK2) at dt = 0.2 ms", tableau=HEUN),
    Variant("cross-term", "ABCA cross term", "ABCA with cross_term = 1 (cancels k1^2 e1 e2)",
            gains={"abca": {"cross_term": 1.0}}, controllers=("abca",)),
    Variant("x3d-difference", "ABCA reconstruction",
            "ABCA with x3d' as a backward difference (x3d_derivative = 1)",
            gains={"abca": {"x3d_derivative": 1.0}}, controllers=("abca",)),
    Variant("eta-0", "BSMCA reconstruction", "BSMCA switching gain eta = 0",
            gains={"bsmca": {"eta": 0.0}}, controllers=("bsmca",)),
    Variant("eta-1e4", "BSMCA reconstruction", "BSMCA eta = 1e4 N/s",
            gains={"bsmca": {"eta": 1.0e4}}, controllers=("bsmca",)),
    Variant("phi-0.1", "BSMCA reconstruction", "BSMCA boundary layer phi = 0.1 N",
            gains={"bsmca": {"phi": 0.1}}, controllers=("bsmca",)),
    Variant("no-disturbance", "disturbance", "f = 0 (how much of e is due to f)",
            lambda sc: dataclasses.replace(sc, disturbances=())),
)  # fmt: skip


def variant_title(key: str) -> str:
    """The title of the variant ``key`` in :data:`VARIANTS` (else the key itself)."""
    return next((v.title for v in VARIANTS if v.key == key), key)


@dataclasses.dataclass
class Fig3Result:
    claim: paper.Fig3Claim
    scenario: Scenario
    max_output: float  # m
    max_output_time: float  # s
    max_input: float  # m
    relative_error: float  # |max x_p - max x_d| / max x_d
    max_abs_error: float  # m, over the whole run


@dataclasses.dataclass(frozen=True)
class Estimates:
    """First-order numbers of the Table 2 set-up, from its plant and PID's paper gains alone.

    ===============  ===========================================================  =======
    field            meaning                                                      unit
    ===============  ===========================================================  =======
    ``kp``           PID's proportional gain k_p (the paper's)                    V/m
    ``k_v``          the valve's no-load velocity gain g sqrt((p_s - p_r)/2) / A  (m/s)/V
    ``peak_speed``   the reference's largest speed x_d' = A omega                 m/s
    ``lag``          PID's velocity lag x_d' / (k_p K_v): u = k_p e moves the     m
                     piston at k_p K_v e
    ``omega_h``      the hydraulic mode at mid-stroke,                            rad/s
                     sqrt(beta_e A^2 (1/V01 + 1/V02) / m)
    ``disturbance``  the frequencies of the sine and cosine disturbances          Hz
    ===============  ===========================================================  =======
    """

    kp: float
    k_v: float
    peak_speed: float
    lag: float
    omega_h: float
    disturbance: tuple[float, ...]

    @property
    def f_h(self) -> float:
        """The hydraulic mode in Hz."""
        return self.omega_h / (2 * math.pi)


def estimates(sc: Scenario) -> Estimates:
    """:class:`Estimates` of ``sc`` (its true plant, PID's gains on its model)."""
    p = sc.plant
    kp = get_controller("pid").defaults(sc.model)["kp"]
    # The valve's no-load velocity gain K_v = g sqrt((p_s - p_r)/2) / A turns u = k_p e into
    # x_p' ~ k_p K_v e, so e ~ x_d' / (k_p K_v).
    k_v = p.flow_gain * math.sqrt(0.5 * (p.supply_pressure - p.return_pressure)) / p.piston_area
    peak_speed = sc.reference.peak_speed
    # Hydraulic natural frequency at x_p = 0: K_h = beta_e (A1^2 / V01 + A2^2 / V02), the
    # paper's beta_e A^2 (1/V01 + 1/V02) when A2 = A1 (the rod side's term added to it, so
    # that it is that product bit for bit then). K_v above is the symmetrical cylinder's.
    a1, a2 = p.piston_area, p.annulus_area
    k_h = p.bulk_modulus * a1**2 * (1.0 / p.volume_1 + 1.0 / p.volume_2)
    k_h += p.bulk_modulus * (a2**2 - a1**2) / p.volume_2
    return Estimates(
        kp=kp,
        k_v=k_v,
        peak_speed=peak_speed,
        lag=peak_speed / (kp * k_v),
        omega_h=math.sqrt(k_h / p.mass),
        disturbance=tuple(d.frequency for d in sc.disturbances if d.kind in ("sine", "cosine")),
    )


@dataclasses.dataclass
class Reproduction:
    """Everything the report says, measured."""

    scenario: Scenario
    ours: pd.DataFrame  # Table 2 set-up at paper gains: index controller, all metrics
    variants: pd.DataFrame  # one row per variant x controller: variant, controller, metrics
    fig3: list[Fig3Result]
    max_input: float  # m, max of x_d in the Table 2 run
    last_crest: float  # s, the last time x_d reaches it
    theta3_range: float  # N, max |theta_hat_3| of ABCA over the Table 2 run
    estimates: Estimates  # of the Table 2 set-up
    created: str


def _window_metrics(frame: pd.DataFrame, start: float) -> dict[str, float]:
    """Error statistics of a full-resolution trace over t >= start (population std)."""
    e = frame.loc[frame["t"] >= start, "e"].to_numpy()
    return {
        "max": e.max(),
        "min": e.min(),
        "mean": e.mean(),
        "rms": math.sqrt(np.mean(e * e)),
        "std": e.std(),
        "peak_to_peak": e.max() - e.min(),
        "max_abs": np.abs(e).max(),
        "u_max_abs": np.abs(frame.loc[frame["t"] >= start, "u"].to_numpy()).max(),
        "diverged": False,
    }


def build(
    table2: str | Path | Scenario = paper.TABLE2_SCENARIO,
    fig3: Sequence[paper.Fig3Claim] = paper.FIG3_CLAIMS,
    fig3_scenarios: Mapping[str, str | Path | Scenario] | None = None,
    variants: Sequence[Variant] = VARIANTS,
    step: Callable[[str], None] = lambda description: None,
) -> Reproduction:
    """Measure the Table 2 set-up, its variants and the Fig. 3 claims.

    ``fig3_scenarios`` maps a claim's scenario name to the scenario to run (default: itself).
    """
    base = load_scenario(table2)
    fig3_sc = [load_scenario((fig3_scenarios or {}).get(c.scenario, c.scenario)) for c in fig3]
    rows = _variant_runs(base, variants, step)

    # Full-resolution traces: the Table 2 runs (start-up window, x_d, theta_hat) and Fig. 3.
    step("simulating traced runs (Table 2 and Fig. 3)")
    traced = [Member(base, c, label="baseline") for c in PAPER_CONTROLLERS]
    traced += [Member(sc, paper.FIG3_CONTROLLER, label="fig3") for sc in fig3_sc]
    result = simulate_batch(traced, trace=True, trace_every=1)
    frames = [result.trace_frame(i) for i in range(len(traced))]
    start = min(WINDOW_START, 0.5 * base.duration)
    for v in variants:
        if v.window:
            for i, c in enumerate(PAPER_CONTROLLERS):
                if c in v.controllers:
                    row = {"controller": c, "variant": v.key, **_window_metrics(frames[i], start)}
                    rows.append(pd.DataFrame([row]))
    table = pd.concat(rows, ignore_index=True)
    order = {v.key: i for i, v in enumerate(variants)}
    table = table.sort_values(
        ["variant", "controller"],
        key=lambda col: col.map(order if col.name == "variant" else PAPER_CONTROLLERS.index),
        kind="stable",
    ).reset_index(drop=True)

    ref = frames[0]
    max_input = ref["x_d"].max()
    crest = ref["t"][ref["x_d"] >= max_input - 1e-6].to_numpy()
    abca = frames[PAPER_CONTROLLERS.index("abca")]
    fig3_frames = frames[len(PAPER_CONTROLLERS) :]
    return Reproduction(
        scenario=base,
        ours=table[table["variant"] == "baseline"].set_index("controller"),
        variants=table,
        fig3=[_fig3_result(*run) for run in zip(fig3, fig3_sc, fig3_frames, strict=True)],
        max_input=float(max_input),
        last_crest=float(crest[-1]),
        theta3_range=float(abca["theta_hat_3"].abs().max()),
        estimates=estimates(base),
        created=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    )


def _variant_runs(
    base: Scenario, variants: Sequence[Variant], step: Callable[[str], None]
) -> list[pd.DataFrame]:
    """The metrics of every variant but the time windows, one batch per integrator."""
    rows = []
    tableaus = {v.tableau.name: v.tableau for v in variants if not v.window}
    for tableau in tableaus.values():
        todo = [v for v in variants if v.tableau.name == tableau.name and not v.window]
        step(f"simulating {sum(len(v.controllers) for v in todo)} variant runs ({tableau.name})")
        members = [
            Member(v.scenario(base), c, dict(v.gains.get(c, {})), label=v.key)
            for v in todo
            for c in v.controllers
        ]
        result = simulate_batch(members, tableau=tableau)
        frame = result.metrics.rename(columns={"gains": "variant"})
        rows.append(frame.drop(columns="scenario"))
    return rows


def _fig3_result(claim: paper.Fig3Claim, sc: Scenario, frame: pd.DataFrame) -> Fig3Result:
    """ABCA's largest output on a Fig. 3 scenario, from its full-resolution trace."""
    j = frame["x_p"].idxmax()
    peak_in = frame["x_d"].max()
    return Fig3Result(
        claim,
        sc,
        max_output=float(frame["x_p"][j]),
        max_output_time=float(frame["t"][j]),
        max_input=float(peak_in),
        relative_error=float(abs(frame["x_p"][j] - peak_in) / peak_in),
        max_abs_error=float(frame["e"].abs().max()),
    )
