"""The velocity observer: position, velocity and the lumped disturbance force estimated from the
measured position and chamber pressures through the piston's mechanical model.

The mechanical half of Eq. (1) with the hydraulic force measured, F_h = A1 y3 - A2 y4, and all
else (friction, load, spring, model error) lumped into one force d, modelled constant:

    x' = v,   m v' = F_h - b v + d,   d' = 0,

discretised exactly (ZOH) at the control period dt, and a current-estimator Luenberger
observer on it (Franklin, Powell & Workman, Digital Control of Dynamic Systems, Sec. 8.2):

    predict  xbar = Phi xhat_{k-1} + Gamma F_bar,   F_bar = (F_h,k-1 + F_h,k) / 2,
    correct  xhat_k = xbar + L (y1_k - xbar_1),

so the estimate uses the sample just taken (no one-period lag) and its error obeys
eps_k = (I - L C) Phi eps_{k-1}. All three poles sit at z_o = exp(-2 pi f_o dt): the bandwidth
f_o (Hz) is the one number to set, as a commissioning engineer sets it, and the tuner searches it
like a gain (the gain ``observer_bandwidth`` of any controller, or ``[sensor]
observer_bandwidth``). L follows from Ackermann's formula for the current estimator,
L = q(Phi) [C Phi; C Phi^2; C Phi^3]^-1 e_3, q(z) = (z - z_o)^3.

Why Luenberger with bandwidth-set poles and not a steady-state Kalman filter: the Kalman gain
needs the covariance of the process noise, here the unknown drift of friction and load, which
nobody knows on a machine (the position noise is on the data sheet; the force drift is not).
For a random-walk disturbance the steady-state Kalman filter *is* an observer of this structure
with its poles at places fixed by that unknown ratio; one bandwidth states the same trade-off
(noise through vs. disturbances tracked) in a number a person can reason about and a tuner can
search in one dimension.

Because d and the held F_h enter v' the same way, Gamma is the third column of Phi: the row
holds Phi_12, Phi_22, Gamma_1, Gamma_2, L, A1, A2 (slots below). The observer starts at rest,
consistent with the first sample: xhat = y1_0, vhat = 0, dhat = -F_h,0 (a rig starts at rest).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tunebench.model.plant import PlantParams

__all__ = [
    "N_OBS",
    "N_OBS_STATE",
    "discretised",
    "error_matrix",
    "observe",
    "observer_gain",
    "observer_row",
]

# Slots of the observer row: the discretised model (Phi_12, Phi_22, Gamma_1, Gamma_2), the gain
# L, the believed areas A1, A2 that form F_h from the measured pressures.
PHI_12, PHI_22, GAMMA_1, GAMMA_2, L_1, L_2, L_3, AREA_1, AREA_2 = range(9)
N_OBS = 9
# Its state: xhat, vhat, dhat, the hydraulic force of the previous sample.
X_HAT, V_HAT, D_HAT, F_PREV = range(4)
N_OBS_STATE = 4


def discretised(model: PlantParams, dt: float) -> np.ndarray:
    """Phi (3 x 3) of (x, v, d) over one period: exp of [[0, 1, 0], [0, -b/m, 1/m], [0, 0, 0]]
    dt in closed form (b -> 0 continuously: dt, 1, dt^2 / 2m, dt / m)."""
    m, a = model.mass, model.viscous_damping / model.mass
    x = a * dt
    phi_12 = -math.expm1(-x) / a if x > 0.0 else dt  # (1 - e^{-a dt}) / a
    if x > 1e-3:  # (dt - phi_12) / (a m), without its cancellation
        gamma_1 = (x + math.expm1(-x)) / (a * a * m)
    else:  # its series: dt^2 / 2m (1 - x/3 + x^2/12 - x^3/60 + x^4/360), x = a dt
        gamma_1 = dt * dt / (2.0 * m) * (1.0 - x / 3.0 + x * x / 12.0 - x**3 / 60.0 + x**4 / 360.0)
    return np.array([
        [1.0, phi_12, gamma_1],
        [0.0, math.exp(-x), phi_12 / m],
        [0.0, 0.0, 1.0],
    ])  # fmt: skip


def observer_gain(phi: np.ndarray, pole: float) -> np.ndarray:
    """L of the current estimator by Ackermann's formula: the poles of (I - L C) Phi at
    ``pole`` (all three), C = [1, 0, 0]."""
    c = np.array([1.0, 0.0, 0.0])
    rows = np.array([c @ np.linalg.matrix_power(phi, k) for k in (1, 2, 3)])
    eye = np.eye(3)
    q = (phi - pole * eye) @ (phi - pole * eye) @ (phi - pole * eye)
    return q @ np.linalg.solve(rows, eye[:, 2])


def error_matrix(model: PlantParams, bandwidth: float, dt: float) -> np.ndarray:
    """(I - L C) Phi: the estimation error's one-period map (its poles: exp(-2 pi f_o dt))."""
    phi = discretised(model, dt)
    gain = observer_gain(phi, math.exp(-2.0 * math.pi * bandwidth * dt))
    return (np.eye(3) - np.outer(gain, [1.0, 0.0, 0.0])) @ phi


def observer_row(model: PlantParams, bandwidth: float, dt: float) -> np.ndarray:
    """The compiled observer row (slots above) for the believed plant ``model``, bandwidth
    f_o (Hz) and control period ``dt``."""
    if not (bandwidth > 0.0 and math.isfinite(bandwidth)):
        raise ValueError(f"observer_bandwidth must be > 0 Hz and finite, got {bandwidth!r}")
    phi = discretised(model, dt)
    gain = observer_gain(phi, math.exp(-2.0 * math.pi * bandwidth * dt))
    row = np.empty(N_OBS)
    row[PHI_12], row[PHI_22] = phi[0, 1], phi[1, 1]
    row[GAMMA_1], row[GAMMA_2] = phi[0, 2], phi[1, 2]
    row[L_1 : L_3 + 1] = gain
    row[AREA_1], row[AREA_2] = model.piston_area, model.annulus_area
    return row


@nb.njit(cache=True, inline="always")
def observe(n, y1, y3, y4, row, rcol, st, scol, stride):
    """(xhat, vhat) at control instant n from the measured y1, y3, y4; the observer's state
    (xhat, vhat, dhat, F_h of the last sample) updated in place. Entry j of the member's
    ``row`` and ``st`` at ``j * stride`` + ``rcol``, ``scol`` (a single member: 0, 0, 1).
    Selects, not branches: the lane kernel's loop over members vectorises with it."""
    force = row[AREA_1 * stride + rcol] * y3 - row[AREA_2 * stride + rcol] * y4
    start = n == 0
    x = y1 if start else st[X_HAT * stride + scol]
    v = 0.0 if start else st[V_HAT * stride + scol]
    d = -force if start else st[D_HAT * stride + scol]
    previous = force if start else st[F_PREV * stride + scol]
    drive = d + 0.5 * (previous + force)
    x_bar = x + row[PHI_12 * stride + rcol] * v + row[GAMMA_1 * stride + rcol] * drive
    v_bar = row[PHI_22 * stride + rcol] * v + row[GAMMA_2 * stride + rcol] * drive
    r = 0.0 if start else y1 - x_bar
    x = x if start else x_bar + row[L_1 * stride + rcol] * r
    v = v if start else v_bar + row[L_2 * stride + rcol] * r
    d = d + row[L_3 * stride + rcol] * r
    st[X_HAT * stride + scol] = x
    st[V_HAT * stride + scol] = v
    st[D_HAT * stride + scol] = d
    st[F_PREV * stride + scol] = force
    return x, v
