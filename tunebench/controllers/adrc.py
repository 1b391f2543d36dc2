"""ADRC: linear active disturbance rejection control of the position loop, with an extended
state observer (Gao 2003's bandwidth parametrisation, Herbst 2013's discrete observer).

The position loop is modelled as a chain of three integrators,

    x_p''' = f + b0 u,

f the lumped unknown dynamics (the hydraulic resonance's stiffness and damping, friction, the
load and disturbance, the valve's nonlinearity, whatever b0 gets wrong) and b0 the input gain.
An extended state observer (ESO) estimates z = (x_p, x_p', x_p'', f) from the measured position
y1 alone (no velocity signal), and the law cancels the estimate of f and puts the three poles of
the loop at -omega_c:

    u = (omega_c^3 (r - z1) + 3 omega_c^2 (r' - z2) + 3 omega_c (r'' - z3) + r''' - z4) / b0,

r .. r''' the reference and its derivatives (xd0 .. xd3).

The ESO is the current estimator of the chain discretised exactly (zero-order hold) at the
control period dt (Herbst 2013's discrete ESO):

    zbar_k = Phi z_(k-1) + Gamma u_(k-1),   z_k = zbar_k + L (y1_k - zbar_k,1),

Phi = expm(A dt), upper triangular Toeplitz with 1, dt, dt^2/2, dt^3/6, Gamma = b0 (dt^3/6,
dt^2/2, dt, 0), u_(k-1) the previous demand clipped to +-u_max (the command the valve was given).
Its error obeys eps_k = (I - L C) Phi eps_(k-1); L (:func:`observer_gain`, Ackermann's formula,
computed when the gains are packed: it needs dt) puts all four of its poles at
z_o = exp(-omega_o dt), the continuous observer's -omega_o (Gao's bandwidth parametrisation)
mapped by the sample. At the first sample z = (y1, 0, 0, 0).

=============  ====================================================  ==============
symbol         meaning                                               unit
=============  ====================================================  ==============
z1 .. z3       the ESO's x_p, x_p', x_p''                            m, m/s, m/s^2
z4             its f, the lumped dynamics                            m/s^3
b0             input gain: x_p''' per volt at rest                   m/(s^3 V)
b_ext, b_ret   b0 for u > 0 (P->A, B->T) and for u < 0 (P->B, A->T)  m/(s^3 V)
omega_c        controller bandwidth: the loop's triple pole          rad/s
omega_o        observer bandwidth: the ESO's quadruple pole          rad/s
L              the ESO's gain (derived from omega_o and dt)          1, 1/s, ...
omega_h        hydraulic natural frequency at x_p = 0                rad/s
=============  ====================================================  ==============

Defaults follow the controllers' model (no paper gains exist for this loop). b0 differentiates
m x_p'' = A1 p1 - A2 p2 - ... once at rest (x_p = x_p' = x_p'' = 0, the rest pressures p1_0,
p2_0 of PlantParams.rest_pressures, which the scenarios start at): with p_i' = beta / V_i
(+-q_i - ...) and q_i = g R_i u,

    b_ext = (g beta / m) (A1 sqrt(p_s - p1_0) / V1 + A2 sqrt(p2_0 - p_r) / V2),
    b_ret = (g beta / m) (A1 sqrt(p1_0 - p_r) / V1 + A2 sqrt(p_s - p2_0) / V2),

V_i at x_p = 0 (:func:`input_gains`), and b0 their mean: one number, as the chain of integrators
has one input gain; they coincide for the symmetrical cylinder (p1_0 = p2_0 = p_s/2, V1 = V2
= V; with p_r = 0, b0 = 2 g beta A sqrt(p_s/2) / (V m), which is 4 beta A k_q sqrt(p_s) /
(V_t m) with V_t = 2 V and Merritt's k_q = g / sqrt(2) of Q_L = k_q x_v sqrt(p_s - p_L):
18.9 m/(s^3 V) for the paper's plant); a 2:1 single-rod cylinder's differ by a factor 1.41 and
the ESO takes up the difference. omega_o = 5 omega_c (Gao's rule of thumb, 3 to 10).
omega_c = 3 omega_h, from the hydraulic resonance omega_h (pff.resonance): the ESO, which lumps
the resonance into f, can only cancel it if it is faster than the resonance, omega_o =
15 omega_h here; the P loop's rule, omega_c = omega_h / 3, leaves omega_o = 1.7 omega_h and
the loop lags the paper's 2 rad/s sine by 0.12 m rms (linearised). The upper limit is what the
model does not hold: on the rig's 100 Hz valve with a sample of delay the linearised loop loses
stability at omega_c = 8.7 omega_h, and at 4.5 omega_h for the stiffest plant of the rig's
Monte Carlo spread (bulk modulus x 1.1, mass x 0.8) on an 80 Hz valve (docs/modelling.md,
"Linear ADRC"). The defaults do not see the valve: where it is slower than omega_o (Hopsan's
200 rad/s spool against the 3000 rad/s its machine's omega_h gives), choose omega_o below it.

References: Z. Gao, "Scaling and bandwidth-parameterization based controller tuning", Proc.
American Control Conference 2003, 4989-4996; G. Herbst, "A simulative study on active
disturbance rejection control (ADRC) as a control tool for practitioners", Electronics 2(3)
(2013) 246-279.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numba as nb
import numpy as np

from tunebench.controllers.base import Controller, Gain, GainError, require_positive
from tunebench.controllers.pff import resonance
from tunebench.model import vecmath
from tunebench.model.plant import PlantParams

ID = 5
OMEGA_C, OMEGA_O, B0, L1, L2, L3, L4 = range(7)  # L1 .. L4: derived at pack time
Z1, Z2, Z3, Z4, U_PREV = range(5)
CONTROLLER_BANDWIDTH = 3.0  # omega_c / omega_h
OBSERVER_RATIO = 5.0  # omega_o / omega_c


def input_gains(model: PlantParams) -> tuple[float, float]:
    """(b_ext, b_ret), m/(s^3 V): d x_p''' / du at rest (x_p = 0, the rest pressures) for
    u > 0 (P->A, B->T) and u < 0 (P->B, A->T); the module's docstring has the formula."""
    p1, p2 = model.rest_pressures()
    a1, a2, v1, v2 = model.piston_area, model.annulus_area, model.volume_1, model.volume_2
    ps, pr = model.supply_pressure, model.return_pressure
    k = model.flow_gain * model.bulk_modulus / model.mass
    b_ext = k * (a1 * math.sqrt(ps - p1) / v1 + a2 * math.sqrt(p2 - pr) / v2)
    b_ret = k * (a1 * math.sqrt(p1 - pr) / v1 + a2 * math.sqrt(ps - p2) / v2)
    return b_ext, b_ret


def model_defaults(model: PlantParams) -> dict[str, float]:
    """The default gains for the controllers' model (the module's docstring says the rules)."""
    b_ext, b_ret = input_gains(model)
    omega_c = CONTROLLER_BANDWIDTH * resonance(model)[0]
    return {"omega_c": omega_c, "omega_o": OBSERVER_RATIO * omega_c, "b0": 0.5 * (b_ext + b_ret)}


def observer_gain(omega_o: float, dt: float) -> np.ndarray:
    """L (4,) of the current-estimator ESO: all poles of (I - L C) Phi at exp(-omega_o dt).

    Ackermann's formula for the current estimator, L = q(Phi) [C Phi; C Phi^2; C Phi^3;
    C Phi^4]^-1 e_4 with q(z) = (z - z_o)^4, evaluated for the chain scaled to a unit step,
    T z with T = diag(1, dt, dt^2, dt^3) (there Phi is the Toeplitz matrix of 1, 1, 1/2, 1/6,
    free of dt, and the observability matrix well conditioned), then L = T^-1 L_T."""
    phi = np.array([
        [1.0, 1.0, 0.5, 1.0 / 6.0],
        [0.0, 1.0, 1.0, 0.5],
        [0.0, 0.0, 1.0, 1.0],
        [0.0, 0.0, 0.0, 1.0],
    ])  # fmt: skip
    z_o = math.exp(-omega_o * dt)
    q = np.linalg.matrix_power(phi - z_o * np.eye(4), 4)
    obs = np.array([np.linalg.matrix_power(phi, k)[0] for k in range(1, 5)])
    l_unit = q @ np.linalg.solve(obs, np.eye(4)[:, 3])
    return l_unit / dt ** np.arange(4.0)


_PAPER = model_defaults(PlantParams())  # the defaults the paper's plant gives (the listings')


class ADRC(Controller):
    name = "adrc"
    id = ID
    title = "linear ADRC: extended state observer + pole placement (Gao 2003)"
    gains = (
        Gain("omega_c", _PAPER["omega_c"], "rad/s", "controller bandwidth (3 omega_h)"),
        Gain("omega_o", _PAPER["omega_o"], "rad/s", "observer bandwidth (5 omega_c)"),
        Gain("b0", _PAPER["b0"], "m/(s^3 V)", "input gain (mean of b_ext, b_ret at rest)"),
    )
    derived_size = 4  # the ESO's gain L, from omega_o and dt (not a gain: never in a file)
    state_size = 5  # z1 .. z4 (m, m/s, m/s^2, m/s^3); the last command u_prev (V)

    @classmethod
    def defaults(cls, model: PlantParams) -> dict[str, Any]:
        return dict(model_defaults(model))

    @classmethod
    def check(cls, values: Mapping[str, Any]) -> None:
        for name in cls.gain_names():
            if not math.isfinite(values[name]):
                raise GainError(f"gain {name!r} of adrc must be finite, got {values[name]!r}")
        require_positive(cls, values, "omega_c", "omega_o", "b0")

    @classmethod
    def pack(cls, values: Mapping[str, Any], dt: float) -> np.ndarray:
        """[omega_c, omega_o, b0, L1, L2, L3, L4]: the gains and the ESO's gain at ``dt``."""
        return np.concatenate([super().pack(values, dt), observer_gain(values["omega_o"], dt)])

    @classmethod
    def initial_state(cls, values: Mapping[str, Any]) -> np.ndarray:
        return np.array([np.nan, 0.0, 0.0, 0.0, 0.0])  # z1: the first measured position


@nb.njit(cache=True, inline="always")
def control_lane(
    t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt, u_max, sf, fast=False
):
    """Gain j and state j of the member are at ``g[j * w + gcol]``, ``s[j * w + scol]``."""
    b0 = g[B0 * w + gcol]
    z1 = s[Z1 * w + scol]
    z1 = y1 if z1 != z1 else z1  # NaN before the first sample: z = (y1, 0, 0, 0)
    z2 = s[Z2 * w + scol]
    z3 = s[Z3 * w + scol]
    z4 = s[Z4 * w + scol]
    # predict: the chain's third derivative f + b0 u held over the period (Phi z + Gamma u)
    jerk = z4 + b0 * s[U_PREV * w + scol]
    h2 = 0.5 * dt * dt
    h3 = h2 * dt / 3.0
    p1 = z1 + dt * z2 + h2 * z3 + h3 * jerk
    p2 = z2 + dt * z3 + h2 * jerk
    p3 = z3 + dt * jerk
    # correct with the measured position
    innovation = y1 - p1
    z1 = p1 + g[L1 * w + gcol] * innovation
    z2 = p2 + g[L2 * w + gcol] * innovation
    z3 = p3 + g[L3 * w + gcol] * innovation
    z4 = z4 + g[L4 * w + gcol] * innovation
    wc = g[OMEGA_C * w + gcol]
    u = (
        wc * wc * wc * (xd0 - z1) + 3.0 * wc * wc * (xd1 - z2) + 3.0 * wc * (xd2 - z3) + xd3 - z4
    ) / b0
    s[Z1 * w + scol] = z1
    s[Z2 * w + scol] = z2
    s[Z3 * w + scol] = z3
    s[Z4 * w + scol] = z4
    s[U_PREV * w + scol] = vecmath.fmin(vecmath.fmax(u, -u_max), u_max)
    return u
