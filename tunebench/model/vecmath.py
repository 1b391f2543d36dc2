"""Elementary functions without a libm call, for the lane kernel's fast mode.

A libm call (``atan``, ``log``, ``cos``) is a call the compiler cannot vectorise: in exact mode
the lane kernel evaluates each in a loop of its own, one lane after the other. Fast mode uses
the functions below instead: straight-line code with selects, which vectorises with the rest of
the loop. Each is measured against libm in tests/test_vecmath.py (max ulp over its range).

:func:`atan` (the friction shape S_f) is Cephes' ``atan`` (S. L. Moshier, Cephes Math Library
2.8, ``atan.c``), in the branch-free arrangement of A. Fog's vector class library
(``vectormath_trig.h``):

- reduce t = |x| to |z| <= 0.66 with atan t = pi/4 + atan((t - 1) / (t + 1)) for
  0.66 <= t <= tan(3 pi/8), and atan t = pi/2 + atan(-1 / t) above; the three cases are
  one quotient z = a / b with a, b picked by selects;
- atan z = z + z^3 P(z^2) / Q(z^2), Cephes' degree 4 / 5 rational approximation (peak
  relative error 2.6e-18 on [0, 0.66]), two divisions as Cephes has them; <= 1 ulp against
  libm measured (tests/test_vecmath.py holds it to 2). An earlier version folded a / b into
  the fraction, one division but 20 more multiplications (powers of b): measured, the
  stages of a fast block are not bound by the divider, and the folded form cost 2 ns more
  per lane-step (benchmarks/stage_floor.py: 17.3 against 15.2 ns);
- add pi/4 or pi/2 in two parts (the second, MOREBITS, is what pi/2 loses to rounding), and
  give the result the sign of x.

:func:`log` and :func:`cos_2pi` are what the sensor noise's Box-Muller transform needs
(:func:`tunebench.model.signals.gaussian_fast`): Cephes' ``log.c`` (x = m 2^e, m in
[sqrt(1/2), sqrt(2)), log(1 + z) = z - z^2/2 + z^3 P(z)/Q(z), degree 5 / 5; e log 2 added in two
parts) and ``sin.c``'s polynomials on [-pi/4, pi/4] after an exact reduction of u to the
nearest quarter turn (cos(2 pi u) for u in [0, 1) without forming 2 pi u, so without its
rounding).
"""

from __future__ import annotations

import math

import numba as nb
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["atan", "cos_2pi", "fmax", "fmin", "log"]


@nb.njit(cache=True, inline="always")
def fmax(a, b):
    """max(a, b) written as the select it compiles to (b if b > a else a): the same double
    bit for bit, NaN and signed zeros included. Numba's builtin ``max`` is a call of its own,
    and one in a lane loop whose body passes the block's array to an inlined function keeps
    the loop scalar (the array's reference count is still counted around the call when the
    loop vectoriser runs); the select does not. Used where that was the case (the metrics'
    accumulators, the command limit, ABCA's projection). Not everywhere: where a select lets
    a loop vectorise that stayed scalar, its 16-lane code may fuse multiply-adds differently
    from the one-lane code of a member run alone, and fast mode's member i would no longer be
    its single run bit for bit (measured for BSMCA with the arctangent's clip as a select;
    tests/test_lanes.py holds every use)."""
    return b if b > a else a


@nb.njit(cache=True, inline="always")
def fmin(a, b):
    """min(a, b) as a select (b if b < a else a), bit for bit; see :func:`fmax`."""
    return b if b < a else a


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
    """arctan x in radians, for every double x (NaN for NaN), within 2 ulp (1 measured).

    Cephes' order of operations: z = a / b, then z + z (z^2 P(z^2) / Q(z^2)). |x| is first
    clipped to 1e20 (above it atan x rounds to pi/2: 1/|x| is below half an ulp of pi/2).
    """
    t = min(abs(x), 1e20)  # the builtin: see plant.valve_input_gain
    big = t > _T3P8
    small = t < 0.66
    a = -1.0 if big else (t if small else t - 1.0)
    b = t if big else (1.0 if small else t + 1.0)
    z = a / b
    zz = z * z
    p = (((_P0 * zz + _P1) * zz + _P2) * zz + _P3) * zz + _P4
    q = ((((zz + _Q0) * zz + _Q1) * zz + _Q2) * zz + _Q3) * zz + _Q4
    r = z * (zz * p / q) + z
    base = 0.0 if small else (0.5 * math.pi if big else 0.25 * math.pi)
    extra = 0.0 if small else (_MOREBITS if big else 0.5 * _MOREBITS)
    return math.copysign(base + (r + extra), x)


@intrinsic
def _bits(typingctx, x):
    """The IEEE 754 bits of a float64 as an int64 (a bitcast: no instruction)."""
    if x is not types.float64:
        return None
    return types.int64(types.float64), lambda ctx, b, sig, args: b.bitcast(args[0], ir.IntType(64))


@intrinsic
def _from_bits(typingctx, i):
    """The float64 whose IEEE 754 bits are the int64 ``i``."""
    if i is not types.int64:
        return None
    return types.float64(types.int64), lambda ctx, b, sig, args: b.bitcast(args[0], ir.DoubleType())


_SQRT2 = 1.41421356237309504880
_LN2_HI, _LN2_LO = 0.693359375, -2.121944400546905827679e-4  # log 2 in two parts
_LP0, _LP1, _LP2, _LP3, _LP4, _LP5 = (
    1.01875663804580931796e-4,
    4.97494994976747001425e-1,
    4.70579119878881725854e0,
    1.44989225341610930846e1,
    1.79368678507819816313e1,
    7.70838733755885391666e0,
)
_LQ0, _LQ1, _LQ2, _LQ3, _LQ4 = (
    1.12873587189167450590e1,
    4.52279145837532221105e1,
    8.29875266912776603211e1,
    7.11544750618563894466e1,
    2.31251620126765340583e1,
)
_MANTISSA = (1 << 52) - 1
_ONE = 1023 << 52  # the bits of 1.0


@nb.njit(cache=True, inline="always")
def log(x):
    """Natural logarithm of a positive normal double x (what Box-Muller's u in (0, 1] is)."""
    bits = _bits(x)
    e = float((bits >> 52) - 1023)
    m = _from_bits((bits & _MANTISSA) | _ONE)  # x = m 2^e, m in [1, 2)
    high = m > _SQRT2
    m = 0.5 * m if high else m  # m in [sqrt(1/2), sqrt(2)], exact
    e = e + 1.0 if high else e
    z = m - 1.0  # exact (Sterbenz)
    zz = z * z
    p = ((((_LP0 * z + _LP1) * z + _LP2) * z + _LP3) * z + _LP4) * z + _LP5
    q = ((((z + _LQ0) * z + _LQ1) * z + _LQ2) * z + _LQ3) * z + _LQ4
    y = z * (zz * (p / q))
    y = y + e * _LN2_LO
    y = y - 0.5 * zz
    return (z + y) + e * _LN2_HI


_S0, _S1, _S2, _S3, _S4, _S5 = (
    1.58962301576546568060e-10,
    -2.50507477628578072866e-8,
    2.75573136213857245213e-6,
    -1.98412698295895385996e-4,
    8.33333333332211858878e-3,
    -1.66666666666666307295e-1,
)
_C0, _C1, _C2, _C3, _C4, _C5 = (
    -1.13585365213876817300e-11,
    2.08757008419747316778e-9,
    -2.75573141792967388112e-7,
    2.48015872888517045348e-5,
    -1.38888888888730564116e-3,
    4.16666666666665929218e-2,
)


@nb.njit(cache=True, inline="always")
def cos_2pi(u):
    """cos(2 pi u) for u in [0, 1): u = (q + f) / 4 with q the nearest quarter turn (exact),
    then cos(pi/2 q + x), x = pi/2 f in [-pi/4, pi/4], from Cephes' sin and cos polynomials."""
    v = 4.0 * u
    q = math.floor(v + 0.5)  # 0 .. 4
    x = (v - q) * (0.5 * math.pi)  # v - q is exact (Sterbenz)
    z = x * x
    s = x + x * z * (((((_S0 * z + _S1) * z + _S2) * z + _S3) * z + _S4) * z + _S5)
    c = 1.0 - 0.5 * z + z * z * (((((_C0 * z + _C1) * z + _C2) * z + _C3) * z + _C4) * z + _C5)
    k = q - 4.0 if q == 4.0 else q  # the quarter turn mod 4
    odd = (k == 1.0) | (k == 3.0)
    r = s if odd else c
    return -r if (k == 1.0) | (k == 2.0) else r
