"""ABCA's x3d_derivative option (added for the reproduction report's ABCA variant)."""

from __future__ import annotations

import pytest
from conftest import write_short

import tunebench as tb
from tunebench.controllers import GainError


@pytest.fixture
def short_file(tmp_path):
    return str(write_short(tmp_path))


def test_default_is_the_analytic_derivative(short_file):
    default = tb.simulate(short_file, "abca").metrics
    analytic = tb.simulate(short_file, "abca", {"x3d_derivative": 0.0}).metrics
    assert default["max_abs"].iloc[0] == analytic["max_abs"].iloc[0]
    assert default["std"].iloc[0] == analytic["std"].iloc[0]


def test_difference_sees_the_disturbance(short_file):
    # The analytic x3d' uses the model's x2', which lacks f; the difference of x3d does not,
    # so under a 20 N sine it tracks several times better (measured: ~10x on 25 s).
    analytic = tb.simulate(short_file, "abca").metrics.iloc[0]
    difference = tb.simulate(short_file, "abca", {"x3d_derivative": 1.0}).metrics.iloc[0]
    assert not difference["diverged"]
    assert difference["max_abs"] < 0.5 * analytic["max_abs"]


def test_only_zero_or_one():
    with pytest.raises(GainError, match="x3d_derivative"):
        tb.get_controller("abca").resolve({"x3d_derivative": 0.5}, tb.PlantParams())
