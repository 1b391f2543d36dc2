"""What the controllers measure (tunebench/model/sensors.py): the filtered-difference velocity
against its transfer function, the pressure channels' own noise streams, one measured velocity
for every controller."""

import cmath
import math

import numpy as np
import pytest

import tunebench as tb
from tunebench.model.sensors import Sensor, measure
from tunebench.model.signals import gaussian


@pytest.mark.parametrize("freq", [1.0, 30.0, 100.0, 400.0])
def test_velocity_filter_gain_and_phase(freq):
    """Position sin(W t) in, velocity estimate out: steady state against
    H(z) = (1 - z^-1) / dt * alpha / (1 - (1 - alpha) z^-1) at z = e^(j W dt)."""
    dt, cutoff = 2e-4, 100.0
    sensor = Sensor(velocity="difference", velocity_cutoff=cutoff)
    row, seeds = sensor.as_array(dt), sensor.stream_seeds()
    big_w = 2 * math.pi * freq
    n = np.arange(round(2.0 / dt))
    t = n * dt
    vel = np.zeros(2)
    state = np.array([0.0, 0.0, 3e6, 3e6, 0.0, 0.0])
    y2 = []
    for k, tk in zip(n, t, strict=True):
        state[0] = math.sin(big_w * tk)
        y2.append(measure(k, state, row, seeds, dt, vel)[1])
    y2 = np.array(y2)
    late = t >= 1.0
    basis = np.column_stack([np.sin(big_w * t[late]), np.cos(big_w * t[late])])
    (a, b), *_ = np.linalg.lstsq(basis, y2[late], rcond=None)
    measured = complex(a, b)
    alpha = 1 - math.exp(-2 * math.pi * cutoff * dt)
    z = cmath.exp(1j * big_w * dt)
    expected = (1 - 1 / z) / dt * alpha / (1 - (1 - alpha) / z)
    assert abs(measured) == pytest.approx(abs(expected), rel=1e-6)
    assert cmath.phase(measured) == pytest.approx(cmath.phase(expected), abs=1e-6)
    # and the filter is what it says at low frequency: the derivative, lagging like 1/(1+s/wc)
    if freq == 1.0:
        assert abs(measured) == pytest.approx(big_w, rel=1e-3)


def test_pressure_channels_have_their_own_noise_streams():
    dt = 2e-4
    sensor = Sensor(noise_std=1e-6, seed=5, pressure_noise_std=5e3, pressure_resolution=1e3)
    row, seeds = sensor.as_array(dt), sensor.stream_seeds()
    x = np.array([0.01, 0.0, 3e6, 2e6, 0.0, 0.0])
    ys = np.array([measure(k, x, row, seeds, dt, np.zeros(2)) for k in range(20000)])
    n1, n2 = ys[:, 2] - 3e6, ys[:, 3] - 2e6
    assert np.std(n1) == pytest.approx(5e3, rel=0.03) and np.std(n2) == pytest.approx(5e3, rel=0.03)
    assert abs(np.corrcoef(n1, n2)[0, 1]) < 0.03
    assert np.all(np.mod(ys[:, 2:], 1e3) == 0.0)  # quantised to 1 kPa
    # position noise is the stream of the seed itself, as before pressures were measured
    expected = 0.01 + 1e-6 * np.array([gaussian(5, k) for k in range(20000)])
    np.testing.assert_array_equal(ys[:, 0], expected)
    assert abs(np.corrcoef(ys[:, 0] - 0.01, n1)[0, 1]) < 0.03


def test_every_controller_gets_the_same_measured_velocity(short):
    """With velocity = "difference", PID's derivative term uses the estimate, not x_p'."""
    noisy = Sensor(noise_std=2e-6, seed=1, velocity="difference", velocity_cutoff=100.0)
    sc = short(duration=0.5, sensor=noisy)
    ideal = tb.simulate(short(duration=0.5), "pid", {"kd": 30.0}).metrics.rms[0]
    real = tb.simulate(sc, "pid", {"kd": 30.0}, trace=True, trace_every=1)
    tr = real.trace_frame(0)
    assert real.metrics.rms[0] != ideal
    assert not np.allclose(tr.v_measured, np.gradient(tr.x_p, 2e-4), atol=1e-6)
