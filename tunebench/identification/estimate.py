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

Not built: segment-wise re-initialisation (multiple shooting) for long records; an open-loop
replay of a record drifts as the position integrates the model's error, so records should be
short (a few seconds) or made around a stable operating point.
"""

from __future__ import annotations

import dataclasses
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
Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile
_X, _P1, _P2 = (TRACE_COLUMNS.index(c) for c in ("x_p", "p1", "p2"))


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

    def table(self) -> str:
        """The parameter table with 95 % intervals, the correlation matrix and the warnings."""
        width = max(len(p) for p in self.params)
        lines = [
            f"{'parameter':<{width}}  {'base':>11}  {'estimate':>11}  {'95 % interval':>25}"
            f"  {'+-%':>8}",
        ]
        for p in self.params:
            lo, hi = self.interval[p]
            half = 100.0 * (math.exp(min(Z95 * self.log_std[p], 700.0)) - 1.0)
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
        lines += [f"warning: {p}: {why}" for p, why in self.undetermined.items()]
        lines += [
            f"note: {p}: correlation > 0.99 with {', '.join(o)} (the data fix a combination"
            " better than each)"
            for p, o in self.correlated.items()
        ]
        return "\n".join(lines)


def replay_scenario(base: Scenario, record: Record) -> Scenario:
    """The base scenario replaying ``record``: its input as the reference of the ``replay``
    controller, on a grid of the base's dt from the record's first sample (time 0) to its last,
    at rest at the first position, the chamber pressures at the plant's rest pressures (the
    record must start at rest; its first pressure samples are not used: one noisy sample as
    the initial state biases the fit, measured: 2e4 Pa of noise on it moved the mass's
    estimate by a factor 2); no disturbance (a record's load is unknown), no sensor (the
    simulated states are compared with the measurements), no [uncertainty]. The actuator
    (limit, spool, delay) is the base's."""
    t = record.t - record.t[0]
    n_steps = math.ceil(t[-1] / base.dt - 1e-9) + 1  # the trace's row n_steps - 1 at t[-1]
    return dataclasses.replace(
        base,
        name=f"{base.name}-replay",
        duration=n_steps * base.dt,
        reference=Samples(tuple(t.tolist()), tuple(record.u.tolist()), record.file),
        disturbances=(),
        sensor=Sensor(),
        initial=(float(record.x[0]), 0.0, None, None),
        uncertainty=Uncertainty(),
    )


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
    """Residuals (1) and their Jacobian, every record simulated in one batch per call."""

    def __init__(self, base, records, params, channels, sigma, mode):
        self.scenarios = [replay_scenario(base, r) for r in records]
        self.records, self.params, self.channels, self.mode = records, params, channels, mode
        self.sigma = dict(sigma)
        self.base = base
        self.batches = 0
        self._cache: tuple[bytes, np.ndarray] | None = None
        self.progress: Callable[[str], None] | None = None
        self.stage = ""

    def members(self, theta: np.ndarray) -> list[Member]:
        values = {p: float(math.exp(v)) for p, v in zip(self.params, theta, strict=True)}
        valve = {p: values.pop(p) for p in ACTUATOR_PARAMS if p in values}
        try:  # checked as a [plant] table is (an impossible combination: one line)
            plant_overrides(self.base.plant, values, "identify")
        except ScenarioError as exc:
            raise IdentifyError(str(exc)) from None
        scenarios = self.scenarios
        if valve:  # the valve's values per member: its own scenario, in the same batch
            scenarios = [
                dataclasses.replace(sc, actuator=dataclasses.replace(sc.actuator, **valve))
                for sc in scenarios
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
                f"{p} {math.exp(v):.6g}" for p, v in zip(self.params, theta, strict=True)
            )
            self.progress(
                f"identify: {self.stage}: batch {self.batches}, cost {0.5 * float(r @ r):.6g};"
                f" {values}"
            )
        return r

    def jac(self, theta: np.ndarray) -> np.ndarray:
        n = len(self.params)
        points = [theta] + [theta + LOG_STEP * np.eye(n)[i] for i in range(n)]
        rs = self.simulate(points)
        self._cache = (theta.tobytes(), rs[0])
        return np.stack([(r - rs[0]) / LOG_STEP for r in rs[1:]], axis=1)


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
    horizons: Sequence[float] = HORIZONS,
    covariance: str = "white",
    progress: Callable[[str], None] | None = None,
) -> Identification:
    """The plant keys ``params`` of ``scenario``'s true plant from ``records`` (module
    docstring). ``bounds``: key -> (low, high) in its unit (default base / 10, base x 10);
    ``sigma``: the noise levels {"x": m, "p": Pa} (default: estimated, a second pass);
    ``use_pressures``: fit recorded pressures too; ``mode``: the simulator's
    (``simulate_batch``); ``max_nfev``: residual evaluations per pass; ``horizons``: the
    fractions of each record fitted in turn, each from the last one's estimate (the last 1);
    ``covariance``: "white" (Gauss-Newton, residuals independent) or "coloured" (a sandwich
    with the residuals' own autocorrelation, for records whose residual is model error);
    ``progress``: called with one line per stage and per residual evaluation (None: silent)."""
    start = time.perf_counter()
    if covariance not in COVARIANCES:
        raise IdentifyError(f"--covariance: {covariance!r} is not one of {', '.join(COVARIANCES)}")
    if not records:
        raise IdentifyError("identify: no record given")
    params = _check_params(scenario, params)
    lo, hi = _bounds(scenario, params, bounds)
    for rec in records:
        rec.check_stroke(scenario.plant)
        if rec.duration < 10 * scenario.dt:
            raise IdentifyError(
                f"{rec.file}: column 'time': the record lasts {rec.duration:g} s, shorter than"
                f" 10 control periods ({10 * scenario.dt:g} s)"
            )
        shortest, why = shortest_record(scenario)
        if rec.duration < shortest:
            raise IdentifyError(
                f"{rec.file}: column 'time': the record lasts {rec.duration:g} s, shorter than"
                f" {why} of the base scenario ({shortest:.3g} s)"
            )
    with_p = use_pressures and all(r.has_pressures for r in records)
    channels = ("x", "p") if with_p else ("x",)
    guess = {
        "x": scenario.sensor.noise_std or SIGMA_GUESS["x"],
        "p": scenario.sensor.pressure_noise_std or SIGMA_GUESS["p"],
    }
    given = dict(sigma or {})
    theta = np.log([_value(scenario, p) for p in params])
    batches = 0
    # the horizon grows: a replay drifts further from the data the longer it runs, and the
    # cost of a long one has minima of its own; a short one's minimum starts the next
    for fraction in horizons:
        part = [_head(r, fraction) for r in records]
        problem = _Problem(scenario, part, params, channels, {**guess, **given}, mode)
        problem.batches = batches
        passes = 1 if set(channels) <= set(given) or len(channels) == 1 else 2
        problem.progress = progress
        for k in range(passes):
            problem.stage = f"{100 * fraction:.0f} % of the record, pass {k + 1}/{passes}"
            if progress is not None:
                progress(f"identify: fitting {problem.stage}")
            fit = scipy.optimize.least_squares(
                problem.fun, theta, jac=problem.jac, bounds=(lo, hi), method="trf",
                x_scale=1.0, max_nfev=max_nfev,
            )  # fmt: skip
            theta = fit.x
            if k + 1 < passes:  # the channels' noise levels from their residuals, then refit
                problem.sigma.update(_rms(problem, fit.fun))
                problem._cache = None
        batches = problem.batches
    rms = _rms(problem, fit.fun)
    if progress is not None:
        progress(f"identify: covariance ({covariance}) at the estimate")
    jac = problem.jac(fit.x)  # at the estimate, with the final weights
    return _summary(problem, fit, jac, lo, hi, rms, time.perf_counter() - start, covariance)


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
    lag, k = 1, 0
    for n in sizes:
        rb = r[k : k + n] - np.mean(r[k : k + n])
        f = np.fft.rfft(rb, 2 * n)
        acf = np.fft.irfft(f * np.conj(f))[:n]
        below = np.flatnonzero(acf <= ACF_CUT * acf[0]) if acf[0] > 0 else np.array([1])
        lag = max(lag, int(below[0]) if below.size else n)
        k += n
    lag = min(lag, max(1, min(sizes) // 4))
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


def _summary(problem, fit, jac, lo, hi, rms, wall, covariance="white") -> Identification:
    params, n = problem.params, len(problem.params)
    r = fit.fun
    dof = max(1, r.size - n - len(problem.records))  # the records' offsets too
    s2 = float(r @ r) / dof
    _, sv, vt = np.linalg.svd(jac, full_matrices=False)
    tiny = sv <= 1e-6 * sv[0]  # J^T J's reciprocal condition number below 1e-12
    inv = np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, sv) ** 2)
    cov = s2 * (vt.T * inv) @ vt
    lag = 0
    if covariance == "coloured":
        cov, lag = _coloured(jac, r, _series(problem))
    std = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    corr = np.nan_to_num(corr)
    np.fill_diagonal(corr, 1.0)
    condition = float((sv[0] / sv[-1]) ** 2) if sv[-1] > 0 else math.inf
    est = {p: float(math.exp(v)) for p, v in zip(params, fit.x, strict=True)}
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
        if min(fit.x[i] - lo[i], hi[i] - fit.x[i]) < 1e-3:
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
