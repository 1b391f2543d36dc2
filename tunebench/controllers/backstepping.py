"""What the two backstepping designs (ABCA, BSMCA) share: Step 1 and the valve inversion.

Step 1 (paper Sec. 3): e1 = x1 - x_d, virtual velocity x2d = x_d' - k1 e1, e2 = x2 - x2d. Step 2
needs x2d' and x2d''; x2d'' contains x2', which each design estimates from its own model.
"""

from __future__ import annotations

import numba as nb

from tunebench.model.plant import valve_input_gain


@nb.njit(cache=True, inline="always")
def step1(k1, y1, y2, xd0, xd1, xd2, xd3, dx2):
    """(e1, e1', e2, x2d', x2d'') given the measured x1, x2 and an estimate ``dx2`` of x2'."""
    e1 = y1 - xd0
    de1 = y2 - xd1
    x2d = xd1 - k1 * e1
    e2 = y2 - x2d
    dx2d = xd2 - k1 * de1
    ddx2d = xd3 - k1 * (dx2 - xd2)
    return e1, de1, e2, dx2d, ddx2d


@nb.njit(cache=True, inline="always")
def invert_valve(num, y1, y3, y4, mp, fast=False):
    """u = num / g3 as in Eq. (20): g3 > 0, so the sign of u is the sign of ``num``, and that
    picks s(u) of Eq. (3) inside g3. ``fast``: see plant.valve_input_gain."""
    return num / valve_input_gain(num >= 0.0, y1, y3, y4, mp, fast)
