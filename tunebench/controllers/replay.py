"""Replay: u(t_n) = offset + gain r(t_n), a recorded valve input applied as it was recorded.

For identification (tunebench/identification): the record's valve input u(t) is the scenario's
reference, a :class:`~tunebench.model.references.Samples` table on the control grid that both
kernels already read at step n (``Packed.ref_table``, ``signals.reference_at``), and this law
returns it as its demand, ignoring the measurements. So a recorded input needs no new kernel
argument, no per-member table and no change to the other laws: the "reference" of a replay
scenario is a voltage, and its tracking metrics (e = x_p - x_d) mean nothing.

The simulator clips the demand to +-u_max and delays it (tunebench/model/actuator.py) as for
every controller; a record of the valve's input as applied wants a scenario without either.
"""

from __future__ import annotations

import numba as nb

from tunebench.controllers.base import Controller, Gain

ID = 6
GAIN, OFFSET = range(2)


class Replay(Controller):
    name = "replay"
    id = ID
    title = "replay of a recorded valve input (identification)"
    gains = (
        Gain("gain", 1.0, "V/V", "factor on the recorded input"),
        Gain("offset", 0.0, "V", "added to the recorded input"),
    )


@nb.njit(cache=True, inline="always")
def control_lane(
    t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt, u_max, sf, fast=False
):
    """The tabulated input at step n (``xd0``), scaled and offset; gain j at ``g[j * w + gcol]``."""
    return g[OFFSET * w + gcol] + g[GAIN * w + gcol] * xd0
