"""PID: the paper's baseline, u = kp e + ki int(e) dt + kd e' on e = x_d - x_p.

The derivative uses the measured velocity (e' = x_d' - x_p'; on a rig with
``velocity = "difference"`` that is the filtered difference of the measured position); the
integral is a forward-Euler sum at the control rate. ``anti_windup``: 0 (the paper's, whose
scenarios do not saturate the valve) integrates always; 1 is conditional integration
(clamping): while the demand is at or beyond the command limit and the error would drive it
further out, the integral is held.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numba as nb

from tunebench.controllers.base import Controller, Gain, GainError

ID = 2
KP, KI, KD, ANTI_WINDUP = range(4)


class PID(Controller):
    name = "pid"
    id = ID
    title = "PID on position error (paper Sec. 5)"
    gains = (
        Gain("kp", 20.0, "V/m", "proportional gain"),
        Gain("ki", 5.0, "V/(m s)", "integral gain"),
        Gain("kd", 3.0, "V s/m", "derivative gain"),
        Gain(
            "anti_windup",
            0.0,
            "",
            "0: none (paper); 1: hold the integral at the limit",
            switch=True,
        ),
    )
    state_size = 1  # the integral of e, m s

    @classmethod
    def check(cls, values: Mapping[str, Any]) -> None:
        for name in ("kp", "ki", "kd"):
            if values[name] < 0.0:
                raise GainError(f"gain {name!r} of pid must be >= 0, got {values[name]!r}")
        if values["anti_windup"] not in (0.0, 1.0):
            raise GainError("gain 'anti_windup' of pid must be 0 or 1")


@nb.njit(cache=True, inline="always")
def control_lane(
    t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt, u_max, sf, fast=False
):
    """Gain j and state j of the member are at ``g[j * w + gcol]``, ``s[j * w + scol]``."""
    e = xd0 - y1
    integral = s[scol]
    u = g[KP * w + gcol] * e + g[KI * w + gcol] * integral + g[KD * w + gcol] * (xd1 - y2)
    hold = (g[ANTI_WINDUP * w + gcol] == 1.0) & (abs(u) >= u_max) & (u * e > 0.0)
    s[scol] = integral if hold else integral + dt * e
    return u
