"""The fast mode's own elementary functions against libm and long double, over their ranges."""

import math

import numba as nb
import numpy as np

from tunebench.model import signals, vecmath

PI = np.longdouble("3.14159265358979323846264338327950288")


@nb.njit
def _map(kind, x, out):
    for i in range(x.shape[0]):
        if kind == 0:
            out[i] = vecmath.atan(x[i])
        elif kind == 1:
            out[i] = vecmath.log(x[i])
        else:
            out[i] = vecmath.cos_2pi(x[i])


# fast mode compiles them with fused multiply-adds (fastmath "contract"): test both builds
_map_fma = nb.njit(fastmath={"contract"}, error_model="numpy")(_map.py_func)


def _apply(kind, x, fma=False):
    out = np.empty_like(x)
    (_map_fma if fma else _map)(kind, x, out)
    return out


def test_the_own_arctangent_is_within_two_ulp_of_libm_over_the_whole_range():
    """Random magnitudes over all finite exponents (subnormal to 1e308, both signs), dense
    samples around the reduction thresholds 0.66 and tan(3 pi/8), and the special values."""
    rng = np.random.default_rng(12)
    wide = np.sign(rng.standard_normal(400_000)) * 10.0 ** rng.uniform(-320.0, 308.0, 400_000)
    near = np.concatenate([np.linspace(t - 1e-3, t + 1e-3, 20_001) for t in (0.66, 1 + 2**0.5)])
    special = np.array([0.0, -0.0, np.inf, -np.inf, 5e-324, 1.0, -1.0, 1e300, 0.66, 1e20, 1e21])
    friction = rng.uniform(-3000.0, 3000.0, 200_000)  # c x2: slope 1000 s/m, |x2| < 3 m/s
    x = np.concatenate([wide, near, -near, rng.uniform(-4.0, 4.0, 200_000), friction, special])
    ref = np.array([math.atan(v) for v in x])
    for fma in (False, True):
        got = _apply(0, x, fma)
        ulp = np.abs(got - ref) / np.spacing(np.abs(ref))
        assert ulp.max() <= 2.0, fma
    assert np.signbit(got[x == 0.0]).tolist() == np.signbit(x[x == 0.0]).tolist()
    assert np.isnan(_apply(0, np.array([np.nan]))[0])


def test_the_own_log_is_within_one_ulp_of_libm_on_positive_normal_numbers():
    """(0, 1] densely (Box-Muller's u1, down to its smallest value 2^-53), every binade of
    the normal range, and the mantissa's switch at sqrt(2)."""
    rng = np.random.default_rng(3)
    unit = np.concatenate([rng.random(500_000), 1.0 - rng.random(100_000) * 1e-6])
    unit = unit[unit > 0.0]
    wide = 2.0 ** rng.uniform(-1022.0, 1023.0, 300_000)
    near = np.linspace(math.sqrt(2) - 1e-6, math.sqrt(2) + 1e-6, 20_001)
    special = np.array([1.0, 2.0, 0.5, 2.0**-53, 2.0**-1022, 1.7976931348623157e308])
    x = np.concatenate([unit, wide, near, near / 2.0, special])
    ref = np.log(x)
    for fma in (False, True):
        got = _apply(1, x, fma)
        ulp = np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), 5e-324))
        assert ulp.max() <= 1.0, fma
    assert got[x == 1.0].tolist() == [0.0] * int((x == 1.0).sum())


def test_cos_2pi_is_within_2e16_of_the_true_cosine_on_the_unit_interval():
    """Against cos(2 pi u) in long double (libm's cos(2 pi u) in double is off by up to 6e-16:
    the rounding of 2 pi u; the own reduction to quarter turns is exact)."""
    rng = np.random.default_rng(5)
    u = np.concatenate([rng.random(500_000), np.arange(0.0, 1.0, 1.0 / 4096.0)])
    ref = np.cos(2.0 * PI * u.astype(np.longdouble))
    for fma in (False, True):
        got = _apply(2, u, fma)
        assert float(np.abs(got.astype(np.longdouble) - ref).max()) < 2e-16, fma
    assert got[u == 0.0].tolist() == [1.0] and got[u == 0.25].tolist() == [0.0]


@nb.njit
def _gaussians(seed, n, fast, out):
    for k in range(n):
        out[k] = signals.gaussian_fast(seed, k) if fast else signals.gaussian(seed, k)


def test_the_fast_gaussian_is_the_same_stream_within_round_off():
    a, b = np.empty(200_000), np.empty(200_000)
    _gaussians(np.uint64(12345), a.size, False, a)
    _gaussians(np.uint64(12345), b.size, True, b)
    assert np.abs(a - b).max() < 1e-14
    assert abs(a.mean()) < 0.01 and abs(a.std() - 1.0) < 0.01  # it is a standard normal
