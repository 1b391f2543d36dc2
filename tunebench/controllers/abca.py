"""ABCA: the paper's adaptive backstepping controller, Sec. 3, Eq. (6)-(24).

Built on the reduced model Eq. (5) with x3 = A (p1 - p2), the load force:

    x1' = x2,   m x2' = x3 - theta1 x2 - theta2 S_f - theta3,   x3' = g3 u - f_c - theta4 f_u

theta = [B, A_f, d_n, C_t]: viscous damping, Coulomb friction amplitude, a lumped constant
disturbance (the unknown f is absorbed here), leakage.

=============  ============================================  ===============
symbol         meaning                                       unit
=============  ============================================  ===============
e1             x1 - x_d                                      m
x2d, e2        virtual velocity x_d' - k1 e1; x2 - x2d       m/s
x3d, e3        virtual force (Step 2); x3 - x3d              N
k1, k2, k3     backstepping gains                            1/s, N s/m, 1/s
Gamma          adaptation gains of Eq. (24), one per theta   theta^2/(N m/s ...)
theta_hat      estimate of theta, kept in [theta_min, theta_max]
=============  ============================================  ===============

Choices where the paper is silent or inconsistent:

- x3d' is analytic: x_d derivatives are exact, x2' is taken from the model with the current
  estimates (the true x2' contains the unknown disturbance), and theta_hat' is the projected
  adaptation rate actually applied this sample.
- ``cross_term``: Eq. (14)-(15) leave +k1^2 e1 e2 in V2' uncancelled. With ``cross_term = 1``
  x3d also carries -k1^2 e1, which cancels it; the default 0 is the law as printed.
- ``x3d_derivative``: how x3d' is formed. 0 (default) is the analytic derivative above; 1 is
  the backward difference of x3d over one control period, as a discrete derivative block would
  give. The difference sees the true x2', disturbance included (the first sample is analytic).
- The adaptation (Eq. 24) is integrated by forward Euler at the control rate and clipped to
  [theta_min, theta_max] (projection).
- Default bounds follow the controller's model: the paper's spread around its nominal theta
  (theta_min = [60, -20, -30, 4e-12], theta_max = [100, 20, 30, 1e-11] around
  [80, 10, 0, 9e-12]) scaled by the model's B, A_f, C_t over the paper's (d_n keeps its
  absolute band of +-30 N), and clipped at the physical sign limits B, A_f, C_t >= 0. For the
  paper's plant that is [60, 0, -30, 4e-12] .. [100, 20, 30, 1e-11]: only theta_min,2 moves
  (from -20 to 0), and theta_hat_2 never falls below 2.7 on the paper's scenarios, so their
  numbers are unchanged (tests/test_rig.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numba as nb
import numpy as np

from tunebench.controllers.backstepping import invert_valve, step1
from tunebench.controllers.base import Controller, Gain, GainError, require_positive
from tunebench.model.plant import (
    PlantParams,
    friction_shape_slope,
    load_force,
    reduced_model_drift,
)
from tunebench.model.vecmath import fmax, fmin

ID = 0
# The paper's bounds and the nominal theta they were written around (Table 1: B = 80 N s/m,
# A_f = 10 N, C_t = 9e-12 m^5/(N s)); d_n's nominal is 0, its band absolute.
PAPER_THETA_NOMINAL = (80.0, 10.0, 0.0, 9e-12)
PAPER_THETA_MIN = (60.0, -20.0, -30.0, 4e-12)
PAPER_THETA_MAX = (100.0, 20.0, 30.0, 1e-11)
SIGN_LIMITED = (True, True, False, True)  # B, A_f, C_t >= 0; d_n takes either sign
# Offsets into the packed gain vector (order of ABCA.gains).
K1, K2, K3, GAMMA, THETA_MIN, THETA_MAX, THETA0, CROSS, DIFF = 0, 1, 2, 3, 7, 11, 15, 19, 20
PREV_X3D = 4  # controller state: theta_hat (0..3), then x3d of the previous sample


class ABCA(Controller):
    name = "abca"
    id = ID
    title = "adaptive backstepping (paper Sec. 3)"
    gains = (
        Gain("k1", 500.0, "1/s", "position error gain, Step 1"),
        Gain("k2", 300.0, "N s/m", "velocity error gain, Step 2"),
        Gain("k3", 50.0, "1/s", "force error gain, Eq. (20)"),
        Gain("gamma", (90.0, 10.0, 1.0, 1e-25), "", "adaptation gains Gamma, Eq. (24)"),
        Gain("theta_min", (60.0, 0.0, -30.0, 4e-12), "", "lower bounds; default from the model"),
        Gain("theta_max", PAPER_THETA_MAX, "", "upper bounds of theta_hat; default the model's"),
        Gain("theta0", (80.0, 10.0, 0.0, 9e-12), "", "theta_hat(0); default the model's"),
        Gain(
            "cross_term",
            0.0,
            "",
            "1 adds -k1^2 e1 to x3d (cancels Eq. 15's cross term)",
            switch=True,
        ),
        Gain(
            "x3d_derivative",
            0.0,
            "",
            "0: analytic x3d'; 1: backward difference of x3d",
            switch=True,
        ),
    )
    state_size = 5
    traced_state = 4
    reads_friction_shape = True

    @classmethod
    def defaults(cls, model: PlantParams) -> dict[str, Any]:
        values = super().defaults(model)
        nominal = model_theta(model)
        values["theta0"] = nominal
        values["theta_min"] = model_bounds(nominal, PAPER_THETA_MIN)
        values["theta_max"] = model_bounds(nominal, PAPER_THETA_MAX)
        return values

    @classmethod
    def check(cls, values: Mapping[str, Any]) -> None:
        require_positive(cls, values, "k1", "k2", "k3")
        lo, hi, th0 = (np.asarray(values[k]) for k in ("theta_min", "theta_max", "theta0"))
        if np.any(np.asarray(values["gamma"]) < 0.0):
            raise GainError("gain 'gamma' of abca must be >= 0")
        if np.any(lo > hi):
            raise GainError("gains 'theta_min' must not exceed 'theta_max' (abca)")
        outside = np.flatnonzero((th0 < lo) | (th0 > hi))
        if outside.size:
            j = int(outside[0])
            raise GainError(
                f"gains of abca: theta0[{j + 1}] = {th0[j]:.6g} lies outside"
                f" [theta_min, theta_max] = [{lo[j]:.6g}, {hi[j]:.6g}] (theta0 defaults to the"
                " [model] values [B, A_f, 0, C_t]; widen the bounds or change theta0)"
            )
        if values["cross_term"] not in (0.0, 1.0):
            raise GainError("gain 'cross_term' of abca must be 0 or 1")
        if values["x3d_derivative"] not in (0.0, 1.0):
            raise GainError("gain 'x3d_derivative' of abca must be 0 or 1")

    @classmethod
    def check_alone(cls, gains: Mapping[str, Any]) -> None:
        """As the base, but theta0, which defaults to the model's, is taken inside the given
        bounds when the gains do not set it: bounds tuned around another machine's model
        (press-fit's B = 2000 N s/m) are checked there, against its model."""
        given = dict(gains)
        if "theta0" not in given:
            paper = cls.defaults(PlantParams())
            lo = np.asarray(given.get("theta_min", paper["theta_min"]), float)
            hi = np.asarray(given.get("theta_max", paper["theta_max"]), float)
            if lo.shape == hi.shape == (4,):
                given["theta0"] = tuple(np.clip(paper["theta0"], lo, np.maximum(lo, hi)))
        super().check_alone(given)

    @classmethod
    def initial_state(cls, values: Mapping[str, Any]) -> np.ndarray:
        return np.append(np.asarray(values["theta0"], float), np.nan)  # no x3d yet


def model_theta(model: PlantParams) -> tuple[float, float, float, float]:
    """The nominal theta = [B, A_f, d_n = 0, C_t] of the controller's believed plant."""
    return (model.viscous_damping, model.coulomb_friction, 0.0, model.leakage)


def model_bounds(nominal: tuple[float, ...], paper: tuple[float, ...]) -> tuple[float, ...]:
    """A paper bound moved to the model: scaled by model / paper nominal, sign limits applied.

    The ratio is exactly 1 for the paper's plant, so its bounds are the paper's to the bit.
    """
    out = []
    for j, (value, bound, ref) in enumerate(zip(nominal, paper, PAPER_THETA_NOMINAL, strict=True)):
        moved = bound if ref == 0.0 else bound * (value / ref)
        out.append(max(moved, 0.0) if SIGN_LIMITED[j] else moved)
    return tuple(out)


@nb.njit(cache=True, inline="always")
def _project(s, scol, j, w, rate, g, gcol, dt):
    """theta_hat_j += dt rate, clipped to [theta_min_j, theta_max_j] (projection)."""
    s[j * w + scol] = fmin(
        fmax(s[j * w + scol] + dt * rate, g[(THETA_MIN + j) * w + gcol]),
        g[(THETA_MAX + j) * w + gcol],
    )


@nb.njit(cache=True, inline="always")
def control_lane(
    t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt, u_max, sf, fast=False
):
    """Eq. (20) with the adaptation law Eq. (24); updates theta_hat (the member's state) in
    place. Gain j at ``g[j * w + gcol]``, state j at ``s[j * w + scol]``; ``sf`` is
    the friction shape S_f(y2) of the model (the lane kernel evaluates it in its own loop);
    ``fast``: the lane kernel's fast mode (the divisions by the shared m and dt as products
    with their reciprocals, computed once per block; 1/V1, 1/V2 from one division)."""
    k1 = g[K1 * w + gcol]
    k2 = g[K2 * w + gcol]
    k3 = g[K3 * w + gcol]
    cross = g[CROSS * w + gcol]
    m = mp.mass
    inv_m = 1.0 / m  # loop-invariant: the lane kernel computes it once (fast mode)
    inv_dt = 1.0 / dt
    th1, th2, th3, th4 = s[scol], s[w + scol], s[2 * w + scol], s[3 * w + scol]

    x3 = load_force(y3, y4, mp)
    # Step 2 needs x2', here from the model with the current estimates, Eq. (9)
    dx2 = (x3 - th1 * y2 - th2 * sf - th3) * inv_m if fast else (x3 - th1 * y2 - th2 * sf - th3) / m
    e1, de1, e2, dx2d, ddx2d = step1(k1, y1, y2, xd0, xd1, xd2, xd3, dx2)
    x3d = m * dx2d + th1 * y2 + th2 * sf + th3 - k2 * e2 - cross * k1 * k1 * e1
    e3 = x3 - x3d

    # Eq. (24): theta_hat' = Gamma (phi2 e2 + phi3 e3), phi2 = -[x2, S_f, 1, 0], phi3 = -[0,0,0,f_u]
    fc, fu = reduced_model_drift(y1, y2, y3, y4, mp, fast)
    _project(s, scol, 0, w, -g[(GAMMA + 0) * w + gcol] * y2 * e2, g, gcol, dt)
    _project(s, scol, 1, w, -g[(GAMMA + 1) * w + gcol] * sf * e2, g, gcol, dt)
    _project(s, scol, 2, w, -g[(GAMMA + 2) * w + gcol] * e2, g, gcol, dt)
    _project(s, scol, 3, w, -g[(GAMMA + 3) * w + gcol] * fu * e3, g, gcol, dt)
    # the rate the projection let through, for x3d'
    r1 = (s[scol] - th1) * inv_dt if fast else (s[scol] - th1) / dt
    r2 = (s[w + scol] - th2) * inv_dt if fast else (s[w + scol] - th2) / dt
    r3 = (s[2 * w + scol] - th3) * inv_dt if fast else (s[2 * w + scol] - th3) / dt

    de2 = dx2 - dx2d
    dsf = friction_shape_slope(y2, mp.friction_slope) * dx2
    dx3d = (
        m * ddx2d
        + r1 * y2
        + th1 * dx2
        + r2 * sf
        + th2 * dsf
        + r3
        - k2 * de2
        - cross * k1 * k1 * de1
    )
    # x3d_derivative = 1: the backward difference, once there is a previous x3d (selects)
    difference = g[DIFF * w + gcol] == 1.0
    prev = s[PREV_X3D * w + scol]
    step = (x3d - prev) * inv_dt if fast else (x3d - prev) / dt
    dx3d = step if difference & (not math.isnan(prev)) else dx3d
    s[PREV_X3D * w + scol] = x3d if difference else prev
    return invert_valve(fc + th4 * fu + dx3d - k3 * e3, y1, y3, y4, mp, fast)  # Eq. (20)
