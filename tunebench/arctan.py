"""An arctangent without a libm call, for the lane kernel's fast mode.

libm's ``atan`` is a call the compiler cannot vectorise: in exact mode the lane kernel
evaluates it in a loop of its own, one lane after the other. Fast mode uses :func:`atan`
below instead, straight-line code with selects that vectorises with the rest of the stage.

The method is Cephes' ``atan`` (S. L. Moshier, Cephes Math Library 2.8, ``atan.c``), in the
branch-free arrangement of A. Fog's vector class library (``vectormath_trig.h``):

- reduce t = |x| to |z| <= 0.66 with atan t = pi/4 + atan((t - 1) / (t + 1)) for
  0.66 <= t <= tan(3 pi/8), and atan t = pi/2 + atan(-1 / t) above; the three cases are
  one division z = a / b with a, b picked by selects;
- atan z = z + z^3 P(z^2) / Q(z^2), Cephes' degree 4 / 5 rational approximation (peak
  relative error 2.6e-18 on [0, 0.66]);
- add pi/4 or pi/2 in two parts (the second, MOREBITS, is what pi/2 loses to rounding), and
  give the result the sign of x.

Measured against ``math.atan`` over the whole range in tests/test_lanes.py (max ulp).
Two divisions; under fast mode's FMA contraction the polynomials are fused multiply-adds.
"""

from __future__ import annotations

import math

import numba as nb

__all__ = ["atan"]

_T3P8 = 2.41421356237309504880  # tan(3 pi / 8)
_MOREBITS = 6.123233995736765886130e-17  # pi/2 - fl(pi/2)
_P0, _P1, _P2, _P3, _P4 = (
    -8.750608600031904122785e-1,
    -1.615753718733365076637e1,
    -7.500855792314704667340e1,
    -1.228866684490136173410e2,
    -6.485021904942025371773e1,
)
_Q0, _Q1, _Q2, _Q3, _Q4 = (
    2.485846490142306297962e1,
    1.650270098316988542046e2,
    4.328810604912902668951e2,
    4.853903996359136964868e2,
    1.945506571482613964425e2,
)


@nb.njit(cache=True, inline="always")
def atan(x):
    """arctan x in radians, for every double x (NaN for NaN)."""
    t = abs(x)
    big = t > _T3P8
    small = t < 0.66
    a = -1.0 if big else (t if small else t - 1.0)
    b = t if big else (1.0 if small else t + 1.0)
    z = a / b
    zz = z * z
    p = (((_P0 * zz + _P1) * zz + _P2) * zz + _P3) * zz + _P4
    q = ((((zz + _Q0) * zz + _Q1) * zz + _Q2) * zz + _Q3) * zz + _Q4
    r = z + z * zz * (p / q)
    base = 0.0 if small else (0.5 * math.pi if big else 0.25 * math.pi)
    extra = 0.0 if small else (_MOREBITS if big else 0.5 * _MOREBITS)
    return math.copysign(base + (r + extra), x)
