"""PFF: the industrial position loop, P or PI on position with velocity and acceleration
feed-forward, optional dynamic pressure feedback, and area-ratio compensation.

    u = kp e + ki int(e) dt + kv(x_d') x_d' + ka x_d'' - kpf HP(F_L),   e = x_d - y1,

with kv(x_d') = kv_extend for x_d' >= 0 (the piston moving out, chamber 1 fed), kv_retract
otherwise: the inverse of the valve-cylinder velocity gain in each direction, which differ
for a single-rod cylinder (docs/modelling.md, "The industrial position loop"); F_L = A1 p1 - A2
p2 the measured load force (load_force of the model) and HP its high-pass
tau s / (tau s + 1) (a first-order low-pass subtracted; backward Euler, so no exponential per
step). The integral is held while the demand is at the command limit and the error would drive
it further (conditional integration, as a drive's PI does).

=============  ====================================================  ==============
symbol         meaning                                               unit
=============  ====================================================  ==============
K_ext, K_ret   no-load velocity gain extending / retracting          m/(s V)
omega_h        hydraulic natural frequency at x_p = 0                rad/s
kv_extend      1 / K_ext (default): velocity feed-forward out        V s/m
kv_retract     1 / K_ret (default): velocity feed-forward in         V s/m
ka             acceleration feed-forward                             V s^2/m
kpf, tau_pf    dynamic pressure feedback gain, its high-pass time    V/N, s
=============  ====================================================  ==============

Defaults follow the controllers' model (no paper gains exist for this loop), from its hydraulic
resonance omega_h, zeta_h (:func:`resonance`): the P loop K_ext kp / s on the resonance is
stable for K_ext kp < 2 zeta_h omega_h, so kp = zeta_h omega_h / K_ext (half of it: a 6 dB gain
margin); ki = kp zeta_h omega_h / 10 (a decade below that crossover); ka = 2 zeta_h / (omega_h
K_ext), the inverse of the resonance's damping term; kpf = 0 (off), tau_pf = 3 / omega_h.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numba as nb
import numpy as np

from tunebench.controllers.base import Controller, Gain, GainError, require_positive
from tunebench.model.plant import PlantParams, load_force

ID = 4
KP, KI, KV_EXTEND, KV_RETRACT, KA, KPF, TAU_PF = range(7)


def velocity_gains(model: PlantParams) -> tuple[float, float]:
    """(K_ext, K_ret), m/(s V): the piston's no-load speed per volt of valve input, out and in.

    At a constant speed with no load the force balance A1 p1 = A2 p2 (alpha = A2/A1) and the
    two chambers' flows fix the pressures: out (P->A, B->T), g u sqrt(p_s - p1) = A1 v and
    g u sqrt(p2 - p_r) = A2 v give p2 = (p_s + p_r / alpha^2) / (alpha + 1 / alpha^2) and
    K_ext = g sqrt(p2 - p_r) / A2; in (P->B, A->T), g |u| sqrt(p_s - p2) = A2 |v| and
    g |u| sqrt(p1 - p_r) = A1 |v| give p2 = (p_s + alpha^2 p_r) / (1 + alpha^3) and
    K_ret = g sqrt(p_s - p2) / A2. The symmetrical cylinder: both g sqrt((p_s - p_r)/2) / A.
    """
    a = model.area_ratio
    a2 = model.annulus_area
    ps, pr, g = model.supply_pressure, model.return_pressure, model.flow_gain
    p2_out = (ps + pr / a**2) / (a + 1.0 / a**2)
    p2_in = (ps + a**2 * pr) / (1.0 + a**3)
    return g * math.sqrt(p2_out - pr) / a2, g * math.sqrt(ps - p2_in) / a2


def linearised_plant(model: PlantParams) -> np.ndarray:
    """The 4x4 matrix of Eq. (1) linearised at rest (x_p = 0, v = 0, the rest pressures, u = 0;
    no Coulomb friction, whose smooth sign has no slope a linear model can use): states
    (x_p, v, p1, p2). With a zero-lapped valve at u = 0 no orifice term enters."""
    a1, a2, m, beta = model.piston_area, model.annulus_area, model.mass, model.bulk_modulus
    b, ct, v1, v2 = model.viscous_damping, model.leakage, model.volume_1, model.volume_2
    return np.array([
        [0.0, 1.0, 0.0, 0.0],
        [0.0, -b / m, a1 / m, -a2 / m],
        [0.0, -beta / v1 * a1, -beta / v1 * ct, beta / v1 * ct],
        [0.0, beta / v2 * a2, beta / v2 * ct, -beta / v2 * ct],
    ])  # fmt: skip


def resonance(model: PlantParams) -> tuple[float, float]:
    """(omega_h, zeta_h): the hydraulic resonance at rest, rad/s and its damping ratio, from
    the eigenvalues of :func:`linearised_plant` (the oscillatory pair; Merritt's
    omega_h = sqrt(4 beta A^2 / (V_t m)) for the symmetrical cylinder at mid-stroke)."""
    eig = np.linalg.eigvals(linearised_plant(model))
    pole = eig[np.argmax(eig.imag)]
    omega = float(abs(pole))
    return omega, float(-pole.real / omega)


def model_defaults(model: PlantParams) -> dict[str, float]:
    """The default gains for the controllers' model (the module's docstring says the rules)."""
    k_ext, k_ret = velocity_gains(model)
    w_h, zeta = resonance(model)
    kp = zeta * w_h / k_ext
    return {
        "kp": kp,
        "ki": kp * zeta * w_h / 10.0,
        "kv_extend": 1.0 / k_ext,
        "kv_retract": 1.0 / k_ret,
        "ka": 2.0 * zeta / (w_h * k_ext),
        "kpf": 0.0,
        "tau_pf": 3.0 / w_h,
    }


_PAPER = model_defaults(PlantParams())  # the defaults the paper's plant gives (the listings')


class PFF(Controller):
    name = "pff"
    id = ID
    title = "P/PI on position + velocity/acceleration feed-forward (industrial)"
    gains = (
        Gain("kp", _PAPER["kp"], "V/m", "proportional gain (default zeta_h omega_h / K_ext)"),
        Gain("ki", _PAPER["ki"], "V/(m s)", "integral gain; 0: a P loop (kp zeta_h w_h / 10)"),
        Gain("kv_extend", _PAPER["kv_extend"], "V s/m", "velocity feed-forward out (1 / K_ext)"),
        Gain("kv_retract", _PAPER["kv_retract"], "V s/m", "velocity feed-forward in (1 / K_ret)"),
        Gain("ka", _PAPER["ka"], "V s^2/m", "acceleration feed-forward (2 zeta_h / (w_h K_ext))"),
        Gain("kpf", 0.0, "V/N", "dynamic pressure feedback on the load force (0: off)"),
        Gain("tau_pf", _PAPER["tau_pf"], "s", "its high-pass time constant (3 / omega_h)"),
    )
    state_size = 2  # the integral of e (m s); the low-passed load force (N)

    @classmethod
    def defaults(cls, model: PlantParams) -> dict[str, Any]:
        return dict(model_defaults(model))

    @classmethod
    def check(cls, values: Mapping[str, Any]) -> None:
        require_positive(cls, values, "kp", "tau_pf")
        for name in ("ki", "kv_extend", "kv_retract", "ka", "kpf"):
            if values[name] < 0.0:
                raise GainError(f"gain {name!r} of pff must be >= 0, got {values[name]!r}")

    @classmethod
    def initial_state(cls, values: Mapping[str, Any]) -> np.ndarray:
        return np.array([0.0, np.nan])  # the filter starts at the first measured load force


@nb.njit(cache=True, inline="always")
def control_lane(
    t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt, u_max, sf, fast=False
):
    """Gain j and state j of the member are at ``g[j * w + gcol]``, ``s[j * w + scol]``."""
    e = xd0 - y1
    integral = s[scol]
    force = load_force(y3, y4, mp)
    low = s[w + scol]
    low = force if low != low else low  # NaN before the first sample
    kv = g[KV_EXTEND * w + gcol] if xd1 >= 0.0 else g[KV_RETRACT * w + gcol]
    u = (
        g[KP * w + gcol] * e
        + g[KI * w + gcol] * integral
        + kv * xd1
        + g[KA * w + gcol] * xd2
        - g[KPF * w + gcol] * (force - low)
    )
    hold = (abs(u) >= u_max) & (u * e > 0.0)
    s[scol] = integral if hold else integral + dt * e
    s[w + scol] = low + dt / (g[TAU_PF * w + gcol] + dt) * (force - low)
    return u
