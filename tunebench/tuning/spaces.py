"""Search spaces: which gains ``tune`` searches, and the map between trial parameters and gains.

Every gain is log-uniform over two decades either side of the paper's value (ADRC's bandwidth:
one decade; its observer searched as a ratio to it, its b0 as a factor on the model's). ABCA's
bounds on theta_hat are searched as gaps below and above the model's nominal theta
(theta_min = theta_n - gap_min, theta_max = theta_n + gap_max, both gaps > 0), so
theta_min < theta_n < theta_max holds by construction and theta_hat(0) = theta_n is always
admissible. The paper's gains are a point of every space (``tune`` evaluates them first), so the
tuned objective is never worse than the paper's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from optuna.distributions import FloatDistribution

from tunebench.controllers import ABCA, ADRC, BSMCA, PFF, PID, Controller, get_controller
from tunebench.controllers.abca import SIGN_LIMITED
from tunebench.controllers.base import OBSERVER_BANDWIDTH
from tunebench.controllers.pff import resonance, velocity_gains
from tunebench.errors import TuneError
from tunebench.model.plant import PlantParams

__all__ = [
    "DECADES",
    "OBSERVER_DEFAULT",
    "OBSERVER_RANGE",
    "SPACES",
    "SearchSpace",
    "search_space",
    "tunable",
]

DECADES = 2.0  # each search range spans the paper's value / 10^2 .. * 10^2
# The velocity observer's bandwidth (Hz), searched log-uniform with the gains of a controller
# tuned with it (``tune --observer``), and the value its paper point starts from: between the
# 100 Hz valve and the loops' 5-20 Hz, where at the rig's noise it halves the filtered
# difference's velocity error at least (tests/test_observer.py).
OBSERVER_RANGE = (5.0, 500.0)
OBSERVER_DEFAULT = 50.0


@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """Optuna parameters of one controller and the map between them and its gains.

    ``decode`` turns trial parameters into a (partial) gains dict the controller resolves;
    ``encode`` is its inverse on gains that lie in the space (used to enqueue the paper's).
    ``anchor`` records what decoding depends on besides the parameters (ABCA's nominal theta).
    """

    controller: str
    distributions: dict[str, FloatDistribution]
    decode: Callable[[Mapping[str, float]], dict[str, Any]]
    encode: Callable[[Mapping[str, Any]], dict[str, float]]
    anchor: dict[str, Any] = dataclasses.field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        """JSON-able identity of the space; a study may only be resumed with an equal one."""
        return {
            "controller": self.controller,
            "params": {
                name: [d.low, d.high, d.log] for name, d in sorted(self.distributions.items())
            },
            "anchor": self.anchor,
        }

    def contains(self, params: Mapping[str, float]) -> bool:
        return set(params) == set(self.distributions) and all(
            d.low <= params[n] <= d.high for n, d in self.distributions.items()
        )


def _around(value: float, decades: float = DECADES) -> FloatDistribution:
    """Log-uniform over ``decades`` (default two) either side of ``value`` (> 0)."""
    return FloatDistribution(value * 10.0**-decades, value * 10.0**decades, log=True)


def _exact_ratio(num: float, den: float) -> float:
    """num / den, or its neighbour one ulp away where only that gives num back when multiplied
    by den: decode(encode(gains)) must be the gains bit for bit (the enqueued defaults are
    simulated as they are), and in floating point (num / den) den need not be num."""
    ratio = num / den
    for candidate in (ratio, np.nextafter(ratio, np.inf), np.nextafter(ratio, -np.inf)):
        if float(candidate) * den == num:
            return float(candidate)
    return ratio


def _scalar_space(ctrl: type[Controller], model: PlantParams) -> SearchSpace:
    """Every gain a positive scalar searched around its paper value (BSMCA, PID)."""
    paper = ctrl.defaults(model)
    names = [g.name for g in ctrl.gains if not g.switch]
    return SearchSpace(
        controller=ctrl.name,
        distributions={n: _around(float(paper[n])) for n in names},
        decode=lambda params: {n: float(params[n]) for n in names},
        encode=lambda gains: {n: float(gains[n]) for n in names},
    )


def _bsmca_space(model: PlantParams) -> SearchSpace:
    """k1, k2, k3, eta (switching gain, N/s), phi (boundary layer, N)."""
    return _scalar_space(BSMCA, model)


def _pid_space(model: PlantParams) -> SearchSpace:
    """kp, ki, kd."""
    return _scalar_space(PID, model)


def _abca_space(model: PlantParams) -> SearchSpace:
    """k1, k2, k3, Gamma (4) and the projection bounds as gaps around the nominal theta.

    theta = [B, A_f, d_n, C_t] (abca.py); the nominal theta_n is the model's
    [B, A_f, 0, C_t]. Each gap range spans two decades either side of the default gap for this
    model (the paper's bounds moved to the model, abca.model_bounds: for the paper's plant
    theta_min = [60, 0, -30, 4e-12], theta_max = [100, 20, 30, 1e-11] around
    [80, 10, 0, 9e-12]), so theta3, whose nominal is 0, gets 0.3 .. 3000 N either side. The
    lower gaps of B, A_f and C_t stop at the nominal itself: theta_min >= 0, their physical
    sign. A gap whose default is 0 (a model without friction, say) is not searched.
    """
    base = ABCA.defaults(model)
    nominal = tuple(float(v) for v in base["theta0"])
    gap_min = np.asarray(nominal) - np.asarray(base["theta_min"])
    gap_max = np.asarray(base["theta_max"]) - np.asarray(nominal)
    dists = {n: _around(float(base[n])) for n in ("k1", "k2", "k3")}
    for j in range(4):
        dists[f"gamma_{j + 1}"] = _around(float(base["gamma"][j]))
    for j in range(4):
        if gap_min[j] > 0.0:
            low = _around(float(gap_min[j]))
            high = min(low.high, nominal[j]) if SIGN_LIMITED[j] else low.high
            dists[f"theta_min_gap_{j + 1}"] = FloatDistribution(low.low, high, log=True)
    for j in range(4):
        if gap_max[j] > 0.0:
            dists[f"theta_max_gap_{j + 1}"] = _around(float(gap_max[j]))

    def bound(params: Mapping[str, float], key: str, j: int, sign: float) -> float:
        name = f"{key}_gap_{j + 1}"
        return nominal[j] + sign * params[name] if name in params else float(base[key][j])

    def decode(params: Mapping[str, float]) -> dict[str, Any]:
        return {
            "k1": float(params["k1"]),
            "k2": float(params["k2"]),
            "k3": float(params["k3"]),
            "gamma": [float(params[f"gamma_{j + 1}"]) for j in range(4)],
            "theta_min": [bound(params, "theta_min", j, -1.0) for j in range(4)],
            "theta_max": [bound(params, "theta_max", j, +1.0) for j in range(4)],
        }

    def encode(gains: Mapping[str, Any]) -> dict[str, float]:
        params = {n: float(gains[n]) for n in ("k1", "k2", "k3")}
        for j in range(4):
            params[f"gamma_{j + 1}"] = float(gains["gamma"][j])
            params[f"theta_min_gap_{j + 1}"] = nominal[j] - float(gains["theta_min"][j])
            params[f"theta_max_gap_{j + 1}"] = float(gains["theta_max"][j]) - nominal[j]
        return {k: v for k, v in params.items() if k in dists}

    return SearchSpace("abca", dists, decode, encode, anchor={"theta_nominal": list(nominal)})


def _pff_space(model: PlantParams) -> SearchSpace:
    """kp, ki, ka log-uniform around the model's defaults (controllers/pff.py), kp up to
    10^4 x its default; one factor kv in [0.5, 1.5] on both velocity feed-forwards (the
    model's 1/K_ext, 1/K_ret: it scales them together, their ratio is the cylinder's); the
    pressure feedback kpf uniform over [0, 100 / (K_ext m omega_h)] (0, off, is the default
    and a point of the space) and its time constant tau_pf log-uniform around 3 / omega_h.

    Why kp reaches so far above its default: the default is the bare P loop's margin on the
    resonance (kp < 2 zeta_h omega_h / K_ext), and the pressure feedback damps that resonance;
    robust-tuned on the rig over the earlier 10^2 x and 10 / (K_ext m omega_h) (2026-12-21),
    kp and kpf ended on their upper edges (456 of 466, 0.0564 of 0.0568 V/N)."""
    base = PFF.defaults(model)
    k_ext, _ = velocity_gains(model)
    scale = 1.0 / (k_ext * model.mass * resonance(model)[0])  # V/N
    dists = {n: _around(float(base[n])) for n in ("ki", "ka", "tau_pf")}
    dists["kp"] = FloatDistribution(base["kp"] * 1e-2, base["kp"] * 1e4, log=True)
    dists["kv"] = FloatDistribution(0.5, 1.5)
    dists["kpf"] = FloatDistribution(0.0, 100.0 * scale)

    def decode(params: Mapping[str, float]) -> dict[str, Any]:
        gains = {n: float(params[n]) for n in ("kp", "ki", "ka", "tau_pf", "kpf")}
        gains["kv_extend"] = float(params["kv"]) * base["kv_extend"]
        gains["kv_retract"] = float(params["kv"]) * base["kv_retract"]
        return gains

    def encode(gains: Mapping[str, Any]) -> dict[str, float]:
        params = {n: float(gains[n]) for n in ("kp", "ki", "ka", "tau_pf", "kpf")}
        params["kv"] = float(gains["kv_extend"]) / base["kv_extend"]
        return params

    anchor = {"kv_extend": base["kv_extend"], "kv_retract": base["kv_retract"]}
    return SearchSpace("pff", dists, decode, encode, anchor=anchor)


def _adrc_space(model: PlantParams) -> SearchSpace:
    """omega_c log-uniform one decade either side of the model's default 3 omega_h
    (controllers/adrc.py), the observer as the ratio omega_o_ratio = omega_o / omega_c uniform
    in [2, 10] (Gao's 3 to 10, and a little slower), and b0 as b0_factor, log-uniform in
    [0.3, 3], on the model's b0 (the mean of its two directions).

    One decade, not two: a bandwidth's useful range is bounded on both sides well inside two.
    At omega_c = omega_h / 3 the ESO (omega_o <= 10 omega_c) is no faster than the resonance it
    must cancel and the loop lags the paper's sine by 0.1 m rms (linearised); at 10 times the
    default the observer (ratio 10) reaches omega_o dt = 0.5 at the paper's 5 kHz, far beyond
    any servo valve's bandwidth. Two decades would spend most trials on loops that cannot work:
    at 100 times, omega_o = 26000 rad/s is faster than the sample (omega_o dt = 5)."""
    base = ADRC.defaults(model)
    dists = {
        "omega_c": _around(float(base["omega_c"]), decades=1.0),
        "omega_o_ratio": FloatDistribution(2.0, 10.0),
        "b0_factor": FloatDistribution(0.3, 3.0, log=True),
    }

    def decode(params: Mapping[str, float]) -> dict[str, Any]:
        omega_c = float(params["omega_c"])
        return {
            "omega_c": omega_c,
            "omega_o": float(params["omega_o_ratio"]) * omega_c,
            "b0": float(params["b0_factor"]) * base["b0"],
        }

    def encode(gains: Mapping[str, Any]) -> dict[str, float]:
        return {
            "omega_c": float(gains["omega_c"]),
            "omega_o_ratio": _exact_ratio(float(gains["omega_o"]), float(gains["omega_c"])),
            "b0_factor": _exact_ratio(float(gains["b0"]), base["b0"]),
        }

    return SearchSpace("adrc", dists, decode, encode, anchor={"b0": base["b0"]})


# The tunable controllers, name -> space builder given the controllers' believed plant.
SPACES: dict[str, Callable[[PlantParams], SearchSpace]] = {
    "abca": _abca_space,
    "bsmca": _bsmca_space,
    "pid": _pid_space,
    "pff": _pff_space,
    "adrc": _adrc_space,
}


def tunable(controller: str | type[Controller]) -> type[Controller]:
    """The registered controller (a name is resolved here), refused unless it has a space."""
    ctrl = get_controller(controller)
    if ctrl.name not in SPACES:
        raise TuneError(
            f"controller {ctrl.name!r} has no search space (tunable: {', '.join(SPACES)})"
        )
    return ctrl


def with_observer(space: SearchSpace) -> SearchSpace:
    """``space`` and the velocity observer's bandwidth (the gain ``observer_bandwidth``, Hz,
    log-uniform over OBSERVER_RANGE); a gain set without one encodes as OBSERVER_DEFAULT."""
    dists = {
        **space.distributions,
        OBSERVER_BANDWIDTH: FloatDistribution(*OBSERVER_RANGE, log=True),
    }

    def decode(params: Mapping[str, float]) -> dict[str, Any]:
        return {**space.decode(params), OBSERVER_BANDWIDTH: float(params[OBSERVER_BANDWIDTH])}

    def encode(gains: Mapping[str, Any]) -> dict[str, float]:
        bandwidth = float(gains.get(OBSERVER_BANDWIDTH, OBSERVER_DEFAULT))
        return {**space.encode(gains), OBSERVER_BANDWIDTH: bandwidth}

    return dataclasses.replace(space, distributions=dists, decode=decode, encode=encode)


def search_space(
    controller: str | type[Controller], model: PlantParams | None = None, observer: bool = False
) -> SearchSpace:
    """The search space of a tunable controller for the believed plant ``model``; with
    ``observer``, the velocity observer's bandwidth besides its gains (:func:`with_observer`)."""
    space = SPACES[tunable(controller).name](model or PlantParams())
    return with_observer(space) if observer else space
