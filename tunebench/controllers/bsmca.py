"""BSMCA: backstepping sliding-mode control on the reduced model Eq. (5).

The paper's Sec. 5 law is garbled, so this is the standard design on the same model, with the
controller's nominal parameters fixed (no adaptation) and the disturbance unknown:

    e1 = x1 - x_d,   x2d = x_d' - k1 e1,   e2 = x2 - x2d
    x3d = m x2d' + B x2 + A_f S_f - k2 e2 - e1            (-e1 cancels V2's cross term)
    s = e3 = x3 - x3d                                      (sliding surface, last step)
    u = (f_c + C_t f_u + x3d' - e2 - k3 s - eta sat(s / phi)) / g3

With V = e1^2/2 + m e2^2/2 + s^2/2 this gives V' = -k1 e1^2 - k2 e2^2 - k3 s^2 - eta |s| + (the
disturbance terms), |s| >= phi. The saturated switching term (boundary layer of width phi)
replaces sign(s) against chattering.

==========  ==================================  =========
gain        meaning                             unit
==========  ==================================  =========
k1          position error gain                 1/s
k2          velocity error gain                 N s/m
k3          sliding-surface gain                1/s
eta         switching gain                      N/s
phi         boundary-layer width                N
==========  ==================================  =========
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numba as nb

from tunebench.controllers.backstepping import invert_valve, step1
from tunebench.controllers.base import Controller, Gain, GainError, require_positive
from tunebench.model.plant import friction_shape_slope, load_force, reduced_model_drift

ID = 1
K1, K2, K3, ETA, PHI = range(5)


class BSMCA(Controller):
    name = "bsmca"
    id = ID
    title = "backstepping sliding mode (standard design)"
    gains = (
        Gain("k1", 30.0, "1/s", "position error gain"),
        Gain("k2", 100.0, "N s/m", "velocity error gain"),
        Gain("k3", 1000.0, "1/s", "sliding-surface gain"),
        Gain("eta", 1000.0, "N/s", "switching gain"),
        Gain("phi", 1.0, "N", "boundary-layer width"),
    )
    reads_friction_shape = True

    @classmethod
    def check(cls, values: Mapping[str, Any]) -> None:
        require_positive(cls, values, "k1", "k2", "k3", "phi")
        if values["eta"] < 0.0:
            raise GainError(f"gain 'eta' of bsmca must be >= 0, got {values['eta']!r}")


@nb.njit(cache=True, inline="always")
def control_lane(
    t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt, u_max, sf, fast=False
):
    """Gain j of the member is at ``g[j * w + gcol]`` (structure of arrays); no state. ``sf``
    is the friction shape S_f(y2) of the model; ``fast``: see abca.control_lane."""
    k1 = g[K1 * w + gcol]
    k2 = g[K2 * w + gcol]
    m = mp.mass
    b = mp.viscous_damping
    af = mp.coulomb_friction

    x3 = load_force(y3, y4, mp)
    force = x3 - b * y2 - af * sf
    dx2 = force * (1.0 / m) if fast else force / m  # nominal model, disturbance unknown
    e1, de1, e2, dx2d, ddx2d = step1(k1, y1, y2, xd0, xd1, xd2, xd3, dx2)
    x3d = m * dx2d + b * y2 + af * sf - k2 * e2 - e1
    sigma = x3 - x3d
    dsf = friction_shape_slope(y2, mp.friction_slope) * dx2
    dx3d = m * ddx2d + b * dx2 + af * dsf - k2 * (dx2 - dx2d) - de1

    fc, fu = reduced_model_drift(y1, y2, y3, y4, mp, fast)
    # the builtins, not vecmath.fmin/fmax: see plant.valve_input_gain
    switch = min(max(sigma / g[PHI * w + gcol], -1.0), 1.0)
    num = fc + mp.leakage * fu + dx3d - e2 - g[K3 * w + gcol] * sigma - g[ETA * w + gcol] * switch
    return invert_valve(num, y1, y3, y4, mp, fast)
