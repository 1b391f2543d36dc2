"""Plant parameters from records: weighted nonlinear least squares on simulated trajectories.

Each record is replayed through its valve input (the ``replay`` controller, its input a
:class:`~tunebench.model.references.Samples` table on the control grid) from the record's first
position (at rest), on the base scenario's plant with the
parameters' trial values as true-plant overrides (``Member.plant``). The residuals are the
simulated minus the measured signals at the record's samples, each channel divided by its noise
level sigma_c (the position; the pressures when recorded):

    r_j(theta) = (y_sim(t_j; exp(theta)) - y_j) / sigma_c,    theta = log(p)      (1)

minimised by ``scipy.optimize.least_squares`` (trust-region reflective) over theta within
bounds (default: one decade either side of the base value). The log makes every parameter
positive and the problem's scale 1 per e-fold. The Jacobian is forward differences of step
:data:`LOG_STEP` in theta, the base point and one perturbed point per parameter simulated as ONE
batch of (n + 1) x records members (``simulate_batch``): the batch simulator steps them together.

The replay starts at the record's first position, one noisy sample; the constant offset that
leaves between the replay and the record (the first sample's noise, a sensor's zero) is a
nuisance parameter per record, projected out in closed form: each record's position residuals
are centred (variable projection of an additive offset; the Jacobian's columns are centred with
them). This is exact where the dynamics do not depend on the position (the paper's plant away
from its ends: the chamber volumes V +- A x change by A |x| / V, 2e-3 over 2 cm) and otherwise
approximate. Without it, a 2e-6 m offset biased the estimates by 2e-4 relative, four times
their interval's half-width (measured on the test record of tests/test_identify.py).

Gauss-Newton covariance at the estimate, with s^2 = sum r^2 / (N - n - records):

    C = s^2 (J^T J)^-1   (in theta = log p)                                            (2)
    95 % interval: p_hat exp(+-1.96 sqrt(C_ii));  correlation C_ij / sqrt(C_ii C_jj)

(2) holds for independent residuals. Where the residual is model error (a record of another
simulator, or of a machine), it is correlated over many samples and (2) is too narrow;
``covariance="coloured"`` uses instead the sandwich with a Bartlett (Newey-West) estimate of
the scores' covariance, lagged over the residuals' correlation length L (:func:`_coloured`):

    C = (J^T J)^-1 S (J^T J)^-1,  S = sum_series [G_0 + sum_{j<=L} (1 - j/(L+1)) (G_j + G_j^T)],
    G_j = sum_i g_i g_{i+j}^T,  g_i = J_i r_i                                           (3)

When the noise levels are not given, each channel's sigma_c starts at a guess (the base
scenario's sensor noise, else :data:`SIGMA_GUESS`), and after the fit is set to the RMS of its
residuals and the fit repeated once from the estimate (a second pass only matters with several
channels: with one, sigma cancels out of the estimate, and s^2 rescales (2)).

A parameter is flagged as not determined by the data (``Identification.undetermined``) when:
its 95 % interval spans more than a factor 2 above the estimate (1.96 sqrt(C_ii) > ln 2), or
the estimate sits on a bound (the quadratic model of (2) does not hold there), or J^T J is
numerically singular (a singular value of J below 1e-6 of the largest) in a direction the
parameter takes part in (a component above 0.1; its interval is then infinite). A correlation
beyond 0.99 in magnitude is reported (``Identification.correlated``) but is not by itself a
flag: mass and bulk modulus correlate at 0.997 on the test record (both set the hydraulic
natural frequency) and are still found within 5e-5 of the truth; where the data cannot
separate them, the interval rule flags them.

Besides plant keys, the spool's ``bandwidth`` (Hz) and ``damping`` (:data:`ACTUATOR_PARAMS`)
can be parameters: each member then carries its own scenario with those [actuator] values, in
the same batch. The delay, whole control periods, is found by enumeration
(:func:`search_delay`, the profiled likelihood (4)).

A record shorter than one period of the model's slowest mode (:func:`shortest_record`) is
refused: over less than one oscillation the fit can converge wrong with narrow intervals.

Segment-wise re-initialisation (``segment``, s): each record is cut into pieces of about
that length, each replayed as its own member of the same batch from the record's position at
its start, with its initial velocity v0 and chamber pressures (p1 = p1_rest + pm0 + dp0 / 2,
p2 = p2_rest + pm0 - dp0 / 2: a load-pressure and a mean-pressure shift) as nuisance
parameters estimated with the plant's, and its own position offset projected out as above.
The position is the integral of the velocity, so an open-loop replay of a long record drifts
from the data as it integrates any model error (a closed-loop record's controller held it;
the replay runs open): re-started from the data every segment, the drift never exceeds one
segment's. The same holds for a record that does not start at rest (one segment: ``segment``
>= its duration). The parameters' covariance is that of the profiled problem: the Jacobian's
parameter columns with the nuisance columns projected out (variable projection, (2) and (3)
on it),

    J_p' = J_p - J_z (J_z^+ J_p)                                                      (5)

A segment's initial states move only its own residuals, so all segments' v0 (or dp0, or pm0)
are perturbed in one batch of members: the Jacobian costs (n + 4) x segments members per
batch. (Measured, a 10 s closed-loop PID record in 2 s segments: with the mean pressure held
at rest's, its 4e4 Pa drift in the loop left a misfit and biased the damping by 3e-4 outside
its interval.)
Continuity between segments is not imposed (their states are independent nuisances): each
segment must then hold its own oscillation, and is refused below :func:`shortest_record`.

Bootstrap (``bootstrap`` = B replicates, :func:`bootstrap`): the residuals at the estimate
resampled in blocks of the residuals' correlation length (a moving-block bootstrap, per series)
and added to the simulated fit, B records refitted from the estimate; the 95 % intervals are
the 2.5 and 97.5 % quantiles of the refitted log p. It does not assume the quadratic model of
(2) holds, and with blocks it keeps the residuals' colour; it costs B fits.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import scipy.optimize

from tunebench.controllers.pff import resonance
from tunebench.identification.records import MIN_SAMPLES, IdentifyError, Record
from tunebench.model.actuator import MAX_DELAY, largest_stable_bandwidth
from tunebench.model.integrators import RK4
from tunebench.model.plant import PLANT_FIELDS
from tunebench.model.references import Samples
from tunebench.model.scenario import Scenario, ScenarioError, plant_overrides
from tunebench.model.sensors import Sensor
from tunebench.model.uncertainty import Uncertainty
from tunebench.sim.batch import Member, simulate_batch
from tunebench.sim.common import TRACE_COLUMNS

__all__ = [
    "ACTUATOR_PARAMS",
    "LOG_STEP",
    "MIN_PERIODS",
    "SIGMA_GUESS",
    "Identification",
    "Segment",
    "identify",
    "replay_scenario",
    "search_delay",
    "shortest_record",
]

LOG_STEP = 1e-5  # forward-difference step in log p (relative 1e-5)
SIGMA_GUESS = {"x": 1.0e-6, "p": 1.0e4}  # m, Pa: the first pass's noise levels, when unknown
HORIZONS = (0.25, 0.5, 1.0)  # fractions of the records fitted in turn (continuation)
COVARIANCES = ("white", "coloured")
ACTUATOR_PARAMS = ("bandwidth", "damping")  # [actuator] keys that can be parameters (Hz, 1)
MIN_PERIODS = 1.0  # a record spans this many periods of the model's slowest mode, at least
ACF_CUT = 0.05  # "coloured": the residual autocorrelation below which lags are not counted
START_STEP = 1e-4  # forward-difference step of a segment's scaled initial state
START_STATES = ("velocity", "load pressure", "mean pressure")  # a segment's estimated start
Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile
_X, _P1, _P2 = (TRACE_COLUMNS.index(c) for c in ("x_p", "p1", "p2"))


@dataclasses.dataclass(frozen=True, eq=False)
class Segment:
    """A piece of record ``index`` replayed on its own: its samples, and where its start was
    estimated (``segment``), its initial velocity (m/s), load- and mean-pressure shifts (Pa) at
    the estimate; ``start`` None: at rest."""

    index: int
    record: Record
    start: tuple[float, float, float] | None = None


@dataclasses.dataclass(frozen=True)
class Identification:
    """What :func:`identify` found: per parameter (in ``params`` order) the estimate, its 95 %
    interval and standard deviation of log p; their correlation; the fit's statistics."""

    params: tuple[str, ...]
    base: dict[str, float]  # the base scenario's values, where the search started
    estimate: dict[str, float]
    interval: dict[str, tuple[float, float]]  # 95 %
    log_std: dict[str, float]  # sqrt(C_ii) of (2), in log p
    correlation: np.ndarray  # (n, n)
    undetermined: dict[str, str]  # parameter -> why the data do not determine it
    correlated: dict[str, list[str]]  # parameter -> those it correlates with beyond 0.99
    sigma: dict[str, float]  # the noise level each channel was weighted with (x: m, p: Pa)
    s2: float  # sum r^2 / (N - n), of the weighted residuals
    n_residuals: int
    condition: float  # of J^T J
    evaluations: int  # simulated batches (residual calls + Jacobian calls)
    converged: bool  # least_squares met a tolerance (not its evaluation budget)
    message: str  # least_squares' last word
    wall_s: float
    scenario: Scenario  # the base scenario with the estimates as its plant
    covariance: str = "white"  # "white": s^2 (J^T J)^-1; "coloured": the sandwich of (3)
    lag: int = 0  # "coloured": the Bartlett window's lag, samples
    segments: tuple[Segment, ...] = ()  # what was replayed, with the estimated starts
    caveats: tuple[str, ...] = ()  # what makes the intervals less than they say
    bootstrap: int = 0  # replicates behind ``interval`` (0: the covariance's interval)

    def half_width(self, p: str) -> float:
        """The 95 % interval's half-width of ``p``, % of the estimate: sqrt(hi / lo) - 1 (for
        the covariance's interval exp(1.96 sqrt(C_ii)) - 1; inf where unbounded)."""
        lo, hi = self.interval[p]
        if not (lo > 0.0 and math.isfinite(hi)):
            return math.inf
        return 100.0 * math.expm1(0.5 * (math.log(hi) - math.log(lo)))

    def table(self) -> str:
        """The parameter table with 95 % intervals, the correlation matrix and the warnings."""
        width = max(len(p) for p in self.params)
        lines = [
            f"{'parameter':<{width}}  {'base':>11}  {'estimate':>11}  {'95 % interval':>25}"
            f"  {'+-%':>8}",
        ]
        for p in self.params:
            lo, hi = self.interval[p]
            half = self.half_width(p)
            flag = "  (not determined)" if p in self.undetermined else ""
            lines.append(
                f"{p:<{width}}  {self.base[p]:11.5g}  {self.estimate[p]:11.5g}"
                f"  [{lo:11.5g}, {hi:11.5g}]  {half:8.3g}{flag}"
            )
        lines.append("correlation:")
        for p, row in zip(self.params, self.correlation, strict=True):
            lines.append(f"  {p:<{width}} " + " ".join(f"{c:+6.3f}" for c in row))
        sig = ", ".join(f"{c} {v:.3g} {'m' if c == 'x' else 'Pa'}" for c, v in self.sigma.items())
        lines.append(
            f"noise (RMS residual): {sig}; s^2 = {self.s2:.3g}, {self.n_residuals} residuals,"
            f" cond(J^T J) = {self.condition:.3g}, {self.evaluations} batches, {self.wall_s:.1f} s"
        )
        if self.covariance == "coloured":
            lines.append(f"covariance: coloured residuals (sandwich, Bartlett lag {self.lag})")
        if self.bootstrap:
            lines.append(f"intervals: {self.bootstrap} block-bootstrap replicates (quantiles)")
        starts = [sg for sg in self.segments if sg.start is not None]
        if starts:
            lines.append(
                f"segments: {len(starts)} replayed from the data, their initial velocity and"
                " pressures estimated"
            )
        lines += [f"warning: {p}: {why}" for p, why in self.undetermined.items()]
        lines += [f"warning: {c}" for c in self.caveats]
        lines += [
            f"note: {p}: correlation > 0.99 with {', '.join(o)} (the data fix a combination"
            " better than each)"
            for p, o in self.correlated.items()
        ]
        return "\n".join(lines)


def replay_scenario(
    base: Scenario, record: Record, start: tuple[float, float, float] | None = None
) -> Scenario:
    """The base scenario replaying ``record``: its input as the reference of the ``replay``
    controller, on a grid of the base's dt from the record's first sample (time 0) to its last,
    from the first position, at rest (``start`` None) or with the initial velocity (m/s) and
    load- and mean-pressure shifts (Pa) ``start`` about the rest pressures of the base's plant
    (:class:`Segment`); not from
    the first pressure samples: one noisy sample as the initial state biases the fit,
    measured: 2e4 Pa of noise on it moved the mass's estimate by a factor 2; no disturbance (a
    record's load is unknown), no sensor (the simulated states are compared with the
    measurements), no [uncertainty]. The actuator (limit, spool, delay) is the base's."""
    initial = _initial(float(record.x[0]), start, base.plant)
    t = record.t - record.t[0]
    n_steps = math.ceil(t[-1] / base.dt - 1e-9) + 1  # the trace's row n_steps - 1 at t[-1]
    return dataclasses.replace(
        base,
        name=f"{base.name}-replay",
        duration=n_steps * base.dt,
        reference=Samples(tuple(t.tolist()), tuple(record.u.tolist()), record.file),
        disturbances=(),
        sensor=Sensor(),
        initial=initial,
        uncertainty=Uncertainty(),
    )


def _initial(x0: float, start: tuple[float, float, float] | None, plant) -> tuple:
    """The replay's [initial] (x, v, p1, p2) from x0 and a :class:`Segment` start (v0, dp0,
    pm0) about ``plant``'s rest pressures: p1,2 = rest1,2 + pm0 +- dp0 / 2 (None: at rest)."""
    if start is None:
        return (x0, 0.0, None, None)
    rest1, rest2 = plant.rest_pressures()
    v0, dp, pm = start
    return (x0, float(v0), rest1 + pm + 0.5 * dp, rest2 + pm - 0.5 * dp)


def shortest_record(base: Scenario) -> tuple[float, str]:
    """The shortest record ``identify`` takes on ``base``, s, and what sets it:
    :data:`MIN_PERIODS` periods of the slowest of the hydraulic resonance 2 pi / omega_h (of
    the base plant linearised at rest, :func:`~tunebench.controllers.pff.resonance`) and the
    spool's 1 / f_v (where the base has one), plus the valve's delay (control periods x dt).
    Shorter, the record holds less than one oscillation of the mode that sets the mass and
    the bulk modulus apart (docs/identification.md says what was measured)."""
    omega_h, _ = resonance(base.plant)
    periods = {"the hydraulic resonance's period 2 pi / omega_h": 2.0 * math.pi / omega_h}
    if not base.actuator.instant:
        periods["the spool's period 1 / f_v"] = 1.0 / base.actuator.bandwidth
    periods = {k: v for k, v in periods.items() if math.isfinite(v) and v > 0.0}
    which = max(periods, key=periods.__getitem__)
    shortest = MIN_PERIODS * periods[which] + base.actuator.delay * base.dt
    many = "" if MIN_PERIODS == 1 else f"{MIN_PERIODS:g} x "
    delay = " plus the valve's delay" if base.actuator.delay else ""
    return shortest, f"{many}{which}{delay}"


def _value(base: Scenario, p: str) -> float:
    """The base scenario's value of parameter ``p``: an [actuator] key or a plant key."""
    return float(getattr(base.actuator if p in ACTUATOR_PARAMS else base.plant, p))


def _check_params(base: Scenario, params: Sequence[str]) -> tuple[str, ...]:
    if not params:
        raise IdentifyError("--param: name at least one plant key to identify")
    for p in params:
        if p not in PLANT_FIELDS and p not in ACTUATOR_PARAMS:
            raise IdentifyError(
                f"--param {p!r}: unknown plant key (keys: {', '.join(PLANT_FIELDS)}; and the"
                f" valve's {', '.join(ACTUATOR_PARAMS)})"
            )
        if p in ACTUATOR_PARAMS and base.actuator.instant:
            raise IdentifyError(
                f"--param {p!r}: the base scenario's valve is instant; give it a spool"
                " ([actuator] bandwidth, Hz) to identify its bandwidth or damping"
            )
        value = _value(base, p)
        if not (math.isfinite(value) and value > 0.0):
            raise IdentifyError(
                f"--param {p!r}: the base value {value!r} must be finite and > 0 (parameters"
                " are searched in log space)"
            )
    if len(set(params)) != len(params):
        raise IdentifyError("--param: a key given twice")
    return tuple(params)


def _bounds(base: Scenario, params: tuple[str, ...], bounds) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = [], []
    for p in params:
        value = _value(base, p)
        top = value * 10.0
        if p == "bandwidth":  # a faster spool than RK4 resolves at dt would diverge
            stable = largest_stable_bandwidth(base.actuator.damping, base.dt, RK4.a, RK4.b)
            top = min(top, 0.99 * stable)
        b = (bounds or {}).get(p, (value / 10.0, top))
        if not (len(b) == 2 and 0.0 < b[0] < value < b[1] and math.isfinite(b[1])):
            raise IdentifyError(
                f"bounds of {p!r}: need 0 < low < base value {value:g} < high, got {b!r}"
            )
        lo.append(math.log(b[0]))
        hi.append(math.log(b[1]))
    return np.array(lo), np.array(hi)


class _Problem:
    """Residuals (1) and their Jacobian, every record simulated in one batch per call. The
    vector searched is theta (log p, one per parameter), then, with ``starts``, each record's
    scaled initial velocity v0 / v_ref, then each one's load-pressure shift dp0 / p_ref, then
    each one's mean-pressure shift pm0 / p_ref (:attr:`n_z` of them; the module docstring's
    segment-wise re-initialisation)."""

    def __init__(self, base, records, params, channels, sigma, mode, starts=False):
        self.scenarios = [replay_scenario(base, r) for r in records]
        self.records, self.params, self.channels, self.mode = records, params, channels, mode
        self.sigma = dict(sigma)
        self.base = base
        self.n_z = len(START_STATES) * len(records) if starts else 0
        self.v_ref = 1e-2  # m/s, the scale of a segment's initial velocity
        self.p_ref = 1e-2 * base.plant.supply_pressure  # Pa, of its pressure shifts
        self.batches = 0
        self._cache: tuple[bytes, np.ndarray] | None = None
        self.progress: Callable[[str], None] | None = None
        self.stage = ""
        sizes = [rec.t.size * (1 if ch == "x" else 2) for rec in records for ch in channels]
        ends = np.cumsum([0, *sizes])[:: len(channels)]  # each record's rows, x then p1, p2
        self.rows = [slice(int(a), int(b)) for a, b in itertools.pairwise(ends)]

    def starts(self, z: np.ndarray) -> list[tuple[float, float, float] | None]:
        """Each record's (v0 m/s, dp0 Pa, pm0 Pa) from the scaled nuisances z (None: at rest)."""
        if not self.n_z:
            return [None] * len(self.records)
        v, dp, pm = z.reshape(len(START_STATES), len(self.records))
        return [
            (float(a) * self.v_ref, float(b) * self.p_ref, float(c) * self.p_ref)
            for a, b, c in zip(v, dp, pm, strict=True)
        ]

    def members(self, theta: np.ndarray) -> list[Member]:
        n = len(self.params)
        values = {p: float(math.exp(v)) for p, v in zip(self.params, theta[:n], strict=True)}
        valve = {p: values.pop(p) for p in ACTUATOR_PARAMS if p in values}
        try:  # checked as a [plant] table is (an impossible combination: one line)
            plant = plant_overrides(self.base.plant, values, "identify")
        except ScenarioError as exc:
            raise IdentifyError(str(exc)) from None
        scenarios = self.scenarios
        if valve:  # the valve's values per member: its own scenario, in the same batch
            scenarios = [
                dataclasses.replace(sc, actuator=dataclasses.replace(sc.actuator, **valve))
                for sc in scenarios
            ]
        if self.n_z:  # about the rest pressures of this member's plant
            scenarios = [
                dataclasses.replace(sc, initial=_initial(sc.initial[0], start, plant))
                for sc, start in zip(scenarios, self.starts(theta[n:]), strict=True)
            ]
        return [Member(sc, "replay", plant=values) for sc in scenarios]

    def simulate(self, thetas: list[np.ndarray]) -> list[np.ndarray]:
        """The residual vectors of each theta (every theta x record in one batch)."""
        members = [m for theta in thetas for m in self.members(theta)]
        res = simulate_batch(members, trace=True, trace_every=1, mode=self.mode)
        self.batches += 1
        out, k = [], 0
        for _ in thetas:
            parts = []
            for sc, rec in zip(self.scenarios, self.records, strict=True):
                grid = np.arange(res.trace_rows[k]) * sc.dt
                tr = res.trace[k, : res.trace_rows[k]]
                t = rec.t - rec.t[0]
                for ch in self.channels:
                    if ch == "x":  # centred: the record's offset projected out (docstring)
                        r = (_interp(t, grid, tr[:, _X]) - rec.x) / self.sigma["x"]
                        parts.append(r - np.mean(r) if np.all(np.isfinite(r)) else r)
                    else:
                        for col, meas in ((_P1, rec.p1), (_P2, rec.p2)):
                            sim = _interp(t, grid, tr[:, col])
                            parts.append((sim - meas) / self.sigma["p"])
                k += 1
            r = np.concatenate(parts)
            out.append(np.where(np.isfinite(r), r, 1e6))  # diverged: past its last row
        return out

    def fun(self, theta: np.ndarray) -> np.ndarray:
        if self._cache is not None and self._cache[0] == theta.tobytes():
            return self._cache[1]
        (r,) = self.simulate([theta])
        self._cache = (theta.tobytes(), r)
        if self.progress is not None:
            values = ", ".join(
                f"{p} {math.exp(v):.6g}" for p, v in zip(self.params, theta, strict=False)
            )
            self.progress(
                f"identify: {self.stage}: batch {self.batches}, cost {0.5 * float(r @ r):.6g};"
                f" {values}"
            )
        return r

    def jac(self, theta: np.ndarray) -> np.ndarray:
        """Forward differences; the parameters one point each, every record's v0 in one point,
        its dp0 in another, its pm0 in a third (a start moves only its own record's residuals)."""
        n, k = len(self.params), len(self.records)
        eye = np.eye(theta.size)
        points = [theta] + [theta + LOG_STEP * eye[i] for i in range(n)]
        if self.n_z:
            for j in range(len(START_STATES)):
                block = slice(n + j * k, n + (j + 1) * k)
                step = np.zeros(theta.size)
                step[block] = START_STEP
                points.append(theta + step)
        rs = self.simulate(points)
        self._cache = (theta.tobytes(), rs[0])
        jac = np.zeros((rs[0].size, theta.size))
        for i in range(n):
            jac[:, i] = (rs[1 + i] - rs[0]) / LOG_STEP
        if self.n_z:
            for j, r in enumerate(rs[1 + n :]):
                d = (r - rs[0]) / START_STEP
                for rec, rows in enumerate(self.rows):
                    jac[rows, n + j * k + rec] = d[rows]
        return jac

    def projected(self, jac: np.ndarray) -> np.ndarray:
        """(5): the parameters' columns with the starts' columns projected out."""
        n = len(self.params)
        if not self.n_z:
            return jac
        jz = jac[:, n:]
        return jac[:, :n] - jz @ np.linalg.lstsq(jz, jac[:, :n], rcond=None)[0]


def _interp(t: np.ndarray, grid: np.ndarray, y: np.ndarray) -> np.ndarray:
    """y on the grid at the times t; NaN beyond the grid's last row (a diverged member)."""
    return np.where(t <= grid[-1] + 1e-12, np.interp(t, grid, y), np.nan)


def identify(
    records: Sequence[Record],
    scenario: Scenario,
    params: Sequence[str],
    *,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    sigma: Mapping[str, float] | None = None,
    use_pressures: bool = True,
    mode: str = "exact",
    max_nfev: int = 200,
    horizons: Sequence[float] | None = None,
    covariance: str = "white",
    segment: float | None = None,
    bootstrap: int = 0,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> Identification:
    """The plant keys ``params`` of ``scenario``'s true plant from ``records`` (module docstring).
    ``bounds``: key -> (low, high) in its unit (default base / 10, base x 10); ``sigma``: the
    noise levels {"x": m, "p": Pa} (default: estimated, a second pass); ``use_pressures``: fit
    recorded pressures too; ``mode``: the simulator's (``simulate_batch``); ``max_nfev``:
    residual evaluations per pass; ``horizons``: the fractions of each record fitted in turn,
    each from the last one's estimate (the last 1; default :data:`HORIZONS`, and whole segments
    with ``segment``: a segment is short already, and its head shorter than the resonance's
    period; measured, a 10 s closed-loop record in 2 s segments: 619 batches with the three
    horizons, 48 with the whole segments, same estimate); ``covariance``: "white" (Gauss-Newton,
    residuals independent) or "coloured" (a sandwich with the residuals' own autocorrelation,
    for records whose residual is model error); ``segment``: s, replay the records in segments
    of about this length, each from the data with its start estimated (None: each record whole,
    from rest); ``bootstrap``: B > 0, the intervals from B block-bootstrap refits (``seed``
    their generator's); ``progress``: called with one line per stage and per residual evaluation
    (None: silent)."""
    start = time.perf_counter()
    if covariance not in COVARIANCES:
        raise IdentifyError(f"--covariance: {covariance!r} is not one of {', '.join(COVARIANCES)}")
    if not records:
        raise IdentifyError("identify: no record given")
    if isinstance(bootstrap, bool) or not isinstance(bootstrap, int) or bootstrap < 0:
        raise IdentifyError(f"--bootstrap: need a whole number >= 0, got {bootstrap!r}")
    if 0 < bootstrap < 20:
        raise IdentifyError(
            f"--bootstrap {bootstrap}: 95 % quantiles need at least 20 replicates (200 is usual)"
        )
    if segment is not None and not (math.isfinite(segment) and segment > 0.0):
        raise IdentifyError(f"--segment: need a length > 0 s, got {segment!r}")
    params = _check_params(scenario, params)
    lo, hi = _bounds(scenario, params, bounds)
    shortest, why = shortest_record(scenario)
    for rec in records:
        rec.check_stroke(scenario.plant)
        if rec.duration < 10 * scenario.dt:
            raise IdentifyError(
                f"{rec.file}: column 'time': the record lasts {rec.duration:g} s, shorter than"
                f" 10 control periods ({10 * scenario.dt:g} s)"
            )
        if rec.duration < shortest:
            raise IdentifyError(
                f"{rec.file}: column 'time': the record lasts {rec.duration:g} s, shorter than"
                f" {why} of the base scenario ({shortest:.3g} s)"
            )
    pieces = _segments(records, segment, shortest, why)
    with_p = use_pressures and all(r.has_pressures for r in records)
    channels = ("x", "p") if with_p else ("x",)
    guess = {
        "x": scenario.sensor.noise_std or SIGMA_GUESS["x"],
        "p": scenario.sensor.pressure_noise_std or SIGMA_GUESS["p"],
    }
    given = dict(sigma or {})
    starts = segment is not None
    theta = np.log([_value(scenario, p) for p in params])
    heads = [sg.record for sg in pieces]
    problem = _Problem(scenario, heads, params, channels, guess, mode, starts)
    if starts:
        theta = np.concatenate([theta, _start_guess(problem, with_p)])
        lo = np.concatenate([lo, np.full(problem.n_z, -np.inf)])
        hi = np.concatenate([hi, np.full(problem.n_z, np.inf)])
    passes = 1 if set(channels) <= set(given) or len(channels) == 1 else 2
    if horizons is None:
        horizons = (1.0,) if starts else HORIZONS
    theta, fit, problem = _fit(
        problem, pieces, theta, (lo, hi), horizons, passes, {**guess, **given}, max_nfev, progress
    )
    rms = _rms(problem, fit.fun)
    if progress is not None:
        progress(f"identify: covariance ({covariance}) at the estimate")
    jac = problem.jac(fit.x)  # at the estimate, with the final weights
    fitted = [
        Segment(sg.index, sg.record, st)
        for sg, st in zip(pieces, problem.starts(fit.x[len(params) :]), strict=True)
    ]
    ident = _summary(problem, fit, problem.projected(jac), lo, hi, rms, 0.0, covariance)
    ident = dataclasses.replace(ident, segments=tuple(fitted))
    if bootstrap:
        ident = _bootstrap(ident, problem, fit, (lo, hi), bootstrap, seed, max_nfev, progress)
    return dataclasses.replace(ident, wall_s=time.perf_counter() - start)


def _segments(
    records: Sequence[Record], length: float | None, shortest: float, why: str
) -> list[Segment]:
    """Each record whole (``length`` None), or cut into round(duration / length) pieces (at
    least one) of equal duration; a piece shorter than ``shortest`` is refused."""
    if length is None:
        return [Segment(i, rec) for i, rec in enumerate(records)]
    out = []
    for i, rec in enumerate(records):
        count = max(1, round(rec.duration / length))
        cuts = np.searchsorted(rec.t, rec.t[0] + rec.duration * np.arange(count + 1) / count)
        cuts[-1] = rec.t.size
        if rec.duration / count < shortest:
            raise IdentifyError(
                f"--segment {length:g}: {rec.file}'s segments would last"
                f" {rec.duration / count:.3g} s, shorter than {why} of the base scenario"
                f" ({shortest:.3g} s)"
            )
        for a, b in itertools.pairwise(cuts):
            cut = (None if c is None else c[a:b] for c in (rec.p1, rec.p2))
            out.append(Segment(i, Record(rec.t[a:b], rec.u[a:b], rec.x[a:b], *cut, file=rec.file)))
    return out


def _start_guess(problem: _Problem, with_p: bool) -> np.ndarray:
    """Each segment's scaled (v0, dp0, pm0) to start from: the slope of a line through its
    first 2 ms of positions (10 samples at least), and its first samples' mean load and mean
    pressure less the rest's (0 without pressures)."""
    rest1, rest2 = problem.base.plant.rest_pressures()
    v, dp, pm = [], [], []
    for rec in problem.records:
        m = min(rec.t.size, max(10, int(np.searchsorted(rec.t, rec.t[0] + 2e-3))))
        v.append(np.polyfit(rec.t[:m] - rec.t[0], rec.x[:m], 1)[0] / problem.v_ref)
        p1, p2 = (
            float(np.mean(p[:m])) if with_p else r for p, r in ((rec.p1, rest1), (rec.p2, rest2))
        )
        dp.append(((p1 - p2) - (rest1 - rest2)) / problem.p_ref)
        pm.append((0.5 * (p1 + p2) - 0.5 * (rest1 + rest2)) / problem.p_ref)
    return np.array(v + dp + pm)


def _fit(problem, pieces, theta, bounds, horizons, passes, sigma, max_nfev, progress):
    """The continuation of :func:`identify`: least squares on each horizon in turn (each a
    fresh problem on the heads of the pieces, from the last estimate), ``passes`` per horizon
    (the second with each channel's noise level from the first's residuals). Returns the
    estimate, least_squares' result and the last horizon's problem."""
    batches = problem.batches
    for fraction in horizons:
        part = [_head(sg.record, fraction) for sg in pieces]
        problem = _Problem(
            problem.base, part, problem.params, problem.channels, sigma, problem.mode,
            starts=problem.n_z > 0,
        )  # fmt: skip
        problem.batches = batches
        problem.progress = progress
        for k in range(passes):
            problem.stage = f"{100 * fraction:.0f} % of the record, pass {k + 1}/{passes}"
            if progress is not None:
                progress(f"identify: fitting {problem.stage}")
            fit = scipy.optimize.least_squares(
                problem.fun, theta, jac=problem.jac, bounds=bounds, method="trf",
                x_scale=1.0, max_nfev=max_nfev,
            )  # fmt: skip
            theta = fit.x
            if k + 1 < passes:  # the channels' noise levels from their residuals, then refit
                problem.sigma.update(_rms(problem, fit.fun))
                problem._cache = None
        batches = problem.batches
    return theta, fit, problem


def _head(record: Record, fraction: float) -> Record:
    """The record's samples up to ``fraction`` of its duration (at least MIN_SAMPLES)."""
    if fraction >= 1.0:
        return record
    end = record.t[0] + fraction * record.duration
    n = max(MIN_SAMPLES, int(np.searchsorted(record.t, end, side="right")))
    cut = (None if a is None else a[:n] for a in (record.p1, record.p2))
    return Record(record.t[:n], record.u[:n], record.x[:n], *cut, file=record.file)


def _rms(problem: _Problem, r: np.ndarray) -> dict[str, float]:
    """Each channel's RMS residual in its unit (r is weighted: times its sigma)."""
    sums = dict.fromkeys(problem.channels, 0.0)
    counts = dict.fromkeys(problem.channels, 0)
    k = 0
    for rec in problem.records:
        for ch in problem.channels:
            size = rec.t.size * (1 if ch == "x" else 2)
            part = r[k : k + size] * problem.sigma[ch]
            sums[ch] += float(part @ part)
            counts[ch] += size
            k += size
    return {ch: math.sqrt(sums[ch] / counts[ch]) for ch in problem.channels}


def _series(problem: _Problem) -> list[int]:
    """The lengths of the residual vector's time series, in order (per record: x, p1, p2)."""
    return [rec.t.size for rec in problem.records for ch in problem.channels
            for _ in ((0,) if ch == "x" else (1, 2))]  # fmt: skip


def _coloured(jac: np.ndarray, r: np.ndarray, sizes: list[int]) -> tuple[np.ndarray, int]:
    """(3): the covariance (J^T J)^-1 S (J^T J)^-1 of the estimate in log p, S the Bartlett
    (Newey-West) estimate of the covariance of J^T r from the scores g_i = J_i r_i of each
    series, lagged up to L: the first lag at which a series' residual autocorrelation falls
    below ``ACF_CUT``, the largest over the series, at most a quarter of the shortest. White
    residuals give L ~ 1 and C ~ s^2 (J^T J)^-1; model error, correlated over L samples,
    counts about N / L independent samples instead of N."""
    lag = _correlation_length(r, sizes)
    s = np.zeros((jac.shape[1], jac.shape[1]))
    k = 0
    for n in sizes:
        g = jac[k : k + n] * r[k : k + n, None]
        s += g.T @ g
        for j in range(1, lag + 1):
            c = g[:-j].T @ g[j:]
            s += (1.0 - j / (lag + 1.0)) * (c + c.T)
        k += n
    a = np.linalg.pinv(jac.T @ jac, rcond=1e-12)
    return a @ s @ a, lag


def _correlation_length(r: np.ndarray, sizes: list[int]) -> int:
    """The first lag at which a series' autocorrelation falls below ``ACF_CUT``, the largest
    over the series of ``r`` (lengths ``sizes``), at most a quarter of the shortest."""
    lag, k = 1, 0
    for n in sizes:
        rb = r[k : k + n] - np.mean(r[k : k + n])
        f = np.fft.rfft(rb, 2 * n)
        acf = np.fft.irfft(f * np.conj(f))[:n]
        below = np.flatnonzero(acf <= ACF_CUT * acf[0]) if acf[0] > 0 else np.array([1])
        lag = max(lag, int(below[0]) if below.size else n)
        k += n
    return min(lag, max(1, min(sizes) // 4))


def _bootstrap(ident, problem, fit, bounds, replicates, seed, max_nfev, progress):
    """The module docstring's block bootstrap: ``replicates`` records made of the simulated
    fit plus the residuals at the estimate resampled in blocks of their correlation length
    (per series, numpy's generator seeded with ``seed``), each refitted from the estimate
    with the estimate's noise levels; the intervals are the refits' 2.5 and 97.5 % quantiles
    (of log p, about the estimate). The standard deviations stay (2)'s or (3)'s."""
    sizes = _series(problem)
    block = _correlation_length(fit.fun, sizes)
    rng = np.random.default_rng(seed)
    n = len(problem.params)
    e = fit.fun.copy()  # weighted residuals, series after series
    draws = []
    for b in range(replicates):
        star, k = np.empty_like(e), 0
        for size in sizes:  # a moving-block resample of each series
            starts = rng.integers(0, size - block + 1, size=-(-size // block))
            idx = (starts[:, None] + np.arange(block)).ravel()[:size]
            star[k : k + size] = e[k + idx]
            k += size
        records = _shifted(problem, e + star)
        sub = _Problem(
            problem.base, records, problem.params, problem.channels, problem.sigma,
            problem.mode, starts=problem.n_z > 0,
        )  # fmt: skip
        if progress is not None:
            progress(f"identify: bootstrap replicate {b + 1}/{replicates}")
        refit = scipy.optimize.least_squares(
            sub.fun, fit.x, jac=sub.jac, bounds=bounds, method="trf", x_scale=1.0,
            max_nfev=max_nfev,
        )  # fmt: skip
        draws.append(refit.x[:n])
        problem.batches += sub.batches
    draws = np.array(draws)
    lo_q, hi_q = np.quantile(draws - fit.x[:n], [0.025, 0.975], axis=0)
    interval = {
        p: (ident.estimate[p] * math.exp(a), ident.estimate[p] * math.exp(c))
        for p, a, c in zip(problem.params, lo_q, hi_q, strict=True)
    }
    return dataclasses.replace(
        ident, interval=interval, bootstrap=replicates, evaluations=problem.batches
    )


def _shifted(problem: _Problem, dr: np.ndarray) -> list[Record]:
    """The problem's records with their measurements moved by the weighted residuals ``dr``
    (laid out as the residual vector: per record x, then p1, p2), times each channel's sigma."""
    out, k = [], 0
    for rec in problem.records:
        n = rec.t.size
        x = rec.x + dr[k : k + n] * problem.sigma["x"]
        k += n
        p1 = p2 = None
        if "p" in problem.channels:
            p1 = rec.p1 + dr[k : k + n] * problem.sigma["p"]
            p2 = rec.p2 + dr[k + n : k + 2 * n] * problem.sigma["p"]
            k += 2 * n
        out.append(Record(rec.t, rec.u, x, p1, p2, file=rec.file))
    return out


def _summary(problem, fit, jac, lo, hi, rms, wall, covariance="white") -> Identification:
    params, n = problem.params, len(problem.params)
    r, x = fit.fun, fit.x[:n]
    dof = max(1, r.size - n - len(problem.records) - problem.n_z)  # offsets and starts too
    s2 = float(r @ r) / dof
    _, sv, vt = np.linalg.svd(jac, full_matrices=False)
    tiny = sv <= 1e-6 * sv[0]  # J^T J's reciprocal condition number below 1e-12
    inv = np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, sv) ** 2)
    cov = s2 * (vt.T * inv) @ vt
    lag = 0
    caveats: list[str] = []
    if covariance == "coloured":
        cov, lag = _coloured(jac, r, _series(problem))
        if lag >= max(1, min(_series(problem)) // 4):
            caveats.append(
                f"the residuals stay correlated over {lag} samples, a quarter of the shortest"
                " series or more: the coloured intervals cannot count the independent samples"
                " and are likely too narrow; give more or longer records"
            )
    std = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    corr = np.nan_to_num(corr)
    np.fill_diagonal(corr, 1.0)
    condition = float((sv[0] / sv[-1]) ** 2) if sv[-1] > 0 else math.inf
    est = {p: float(math.exp(v)) for p, v in zip(params, x, strict=True)}
    why: dict[str, str] = {}
    correlated: dict[str, list[str]] = {}
    for i, p in enumerate(params):
        reasons = []
        if np.any(tiny & (np.abs(vt[:, i]) > 0.1)):
            reasons.append("J^T J is singular in a direction it takes part in")
            std[i] = math.inf
        if Z95 * std[i] > math.log(2.0):
            reasons.append(
                f"its 95 % interval spans more than a factor 2 (+-{Z95 * std[i]:.2g} in log)"
            )
        others = [params[j] for j in range(n) if j != i and abs(corr[i, j]) > 0.99]
        if others:
            correlated[p] = others
        if min(x[i] - lo[i], hi[i] - x[i]) < 1e-3:
            reasons.append("the estimate is on its bound")
        if reasons:
            why[p] = "not determined by the data: " + "; ".join(reasons)
    interval = {
        p: (est[p] * math.exp(-min(Z95 * s, 700.0)), est[p] * math.exp(min(Z95 * s, 700.0)))
        for p, s in zip(params, std, strict=True)
    }  # an infinite std: (0, inf), up to the float range
    base = problem.base
    return Identification(
        params=params,
        base={p: _value(base, p) for p in params},
        estimate=est,
        interval=interval,
        log_std={p: float(s) for p, s in zip(params, std, strict=True)},
        correlation=corr,
        undetermined=why,
        correlated=correlated,
        sigma=rms,
        s2=s2,
        n_residuals=int(r.size),
        condition=condition,
        evaluations=problem.batches,
        converged=bool(fit.status > 0),
        message=str(fit.message),
        wall_s=wall,
        scenario=dataclasses.replace(
            base,
            plant=base.plant.replace(**{p: v for p, v in est.items() if p not in ACTUATOR_PARAMS}),
            actuator=dataclasses.replace(
                base.actuator, **{p: v for p, v in est.items() if p in ACTUATOR_PARAMS}
            ),
        ),
        covariance=covariance,
        lag=lag,
        caveats=tuple(caveats),
    )


def search_delay(
    records: Sequence[Record],
    scenario: Scenario,
    params: Sequence[str],
    max_delay: int,
    **options,
) -> tuple[Identification, dict[int, float]]:
    """The valve's delay (whole control periods, not differentiable) by enumeration: the fit
    of :func:`identify` (``options`` passed on) at each delay 0..``max_delay`` on ``scenario``
    with that ``[actuator] delay``, and the one of least criterion kept:

        V(d) = sum_c N_c ln(rms_c(d))                                                  (4)

    the Gaussian negative log-likelihood with each channel's noise level profiled out (N_c
    residuals of RMS rms_c): the weighted cost itself is ~N at every delay once the noise
    levels are fitted to the residuals. Returns the kept fit (its scenario with that delay)
    and V by delay."""
    if isinstance(max_delay, bool) or not 0 <= max_delay <= MAX_DELAY:
        raise IdentifyError(
            f"--delay-search: need an integer in [0, {MAX_DELAY}], got {max_delay!r}"
        )
    fits: dict[int, Identification] = {}
    crit: dict[int, float] = {}
    samples = sum(r.t.size for r in records)
    for d in range(max_delay + 1):
        at = dataclasses.replace(scenario, actuator=dataclasses.replace(scenario.actuator, delay=d))
        fits[d] = identify(records, at, params, **options)
        crit[d] = sum(
            samples * (1 if c == "x" else 2) * math.log(s) for c, s in fits[d].sigma.items()
        )
    best = min(crit, key=crit.__getitem__)
    return fits[best], crit
