"""Reference, disturbances and noise against independent evaluations."""

import math

import numpy as np
import pytest

from tunebench.model.signals import Disturbance, disturbance, disturbance_table, gaussian, reference


def xd(t, a=0.2, w=2.0, r=0.01):
    return a * np.sin(w * t) * (1 - np.exp(-r * t**3))


@pytest.mark.parametrize("t", [0.0, 0.7, 3.1, 9.4, 22.771])
def test_reference_derivatives_match_finite_differences(t):
    """Analytic derivatives vs. 8th-order-accurate central differences of x_d itself."""
    h = 1e-3
    c = np.array([1 / 280, -4 / 105, 1 / 5, -4 / 5, 0, 4 / 5, -1 / 5, 4 / 105, -1 / 280])

    def d(f):
        return np.vectorize(lambda s: np.dot(c, f(s + h * np.arange(-4, 5))) / h)

    d1 = d(xd)
    d2 = d(d1)
    d3 = d(d2)
    got = reference(t, 0.2, 2.0, 0.01)
    assert got[0] == pytest.approx(xd(t), abs=1e-15)
    assert got[1] == pytest.approx(d1(t), abs=1e-9)
    assert got[2] == pytest.approx(d2(t), abs=1e-7)
    assert got[3] == pytest.approx(d3(t), abs=1e-5)


def test_reference_peaks_where_the_paper_says():
    """Fig. 3: the input displacement reaches 0.2000 m near t = 22.771 s (a crest of sin 2t)."""
    t = np.arange(22.7, 22.85, 1e-4)
    x = np.array([reference(s, 0.2, 2.0, 0.01)[0] for s in t])
    assert x.max() == pytest.approx(0.2, abs=1e-9)
    assert t[x.argmax()] == pytest.approx(22.771, abs=0.01)


def test_disturbance_kinds_and_sum():
    terms = (
        Disturbance("sine", 20.0, 2.0),
        Disturbance("cosine", 5.0, 1.0),
        Disturbance("step", 3.0, start=1.0),
        Disturbance("ramp", 2.0, start=2.0),
        Disturbance("pulse", 7.0, start=0.5, width=0.25),
    )
    table = disturbance_table(terms, 6)
    for t in (0.0, 0.6, 0.75, 1.5, 3.0):
        expected = (
            20 * math.sin(4 * math.pi * t)
            + 5 * math.cos(2 * math.pi * t)
            + (3.0 if t >= 1.0 else 0.0)
            + (2.0 * (t - 2.0) if t >= 2.0 else 0.0)
            + (7.0 if 0.5 <= t < 0.75 else 0.0)
        )
        assert disturbance(t, table) == pytest.approx(expected, abs=1e-12)


def test_gaussian_is_standard_normal_and_counter_based():
    z = np.array([gaussian(11, k) for k in range(100_000)])
    assert abs(z.mean()) < 0.02
    assert abs(z.std() - 1.0) < 0.02
    assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 0.02
    assert gaussian(11, 5) == z[5]
    assert gaussian(12, 5) != z[5]
