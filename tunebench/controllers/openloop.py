"""Open loop: u(t) = offset + amplitude sin(2 pi frequency t), ignoring the measurements.

For valve and plant identification, and for checking the plant against an ODE solver.
"""

from __future__ import annotations

import math

import numba as nb

from tunebench.controllers.base import Controller, Gain

ID = 3
OFFSET, AMPLITUDE, FREQUENCY = range(3)


class OpenLoop(Controller):
    name = "openloop"
    id = ID
    title = "open-loop valve input (identification)"
    gains = (
        Gain("offset", 0.0, "V", "constant part of u"),
        Gain("amplitude", 0.0, "V", "sine amplitude"),
        Gain("frequency", 1.0, "Hz", "sine frequency"),
    )


@nb.njit(cache=True, inline="always")
def control_lane(
    t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt, u_max, sf, fast=False
):
    """Gain j of the member is at ``g[j * w + gcol]`` (structure of arrays)."""
    offset = g[OFFSET * w + gcol]
    amplitude = g[AMPLITUDE * w + gcol]
    return offset + amplitude * math.sin(2.0 * math.pi * g[FREQUENCY * w + gcol] * t)
