"""The batch simulator: batch == single runs bit for bit, determinism, divergence, metrics."""

import dataclasses

import numpy as np
import pytest

import tunebench as tb
from tunebench.model.scenario import Actuator, Sensor


@pytest.fixture
def mixed_batch(short):
    noisy = short("paper-fig3-pulse", duration=1.0, sensor=Sensor(2e-5, 1e-6, 7))
    return [
        tb.Member(short(duration=1.0), "abca"),
        tb.Member(noisy, "pid", {"kp": 30.0}),
        tb.Member(short("paper-fig3-step", duration=0.6), "bsmca", {"k1": 60.0}),
        tb.Member(noisy, "abca", {"k1": 300.0}, plant={"mass": 90.0}),
    ]


def test_batch_member_equals_single_run_bit_for_bit(mixed_batch):
    batch = tb.simulate_batch(mixed_batch, trace=True, trace_every=7)
    for i, member in enumerate(mixed_batch):
        single = tb.simulate_batch([member], trace=True, trace_every=7)
        m = [*tb.METRICS]
        np.testing.assert_array_equal(batch.metrics[m].iloc[i], single.metrics[m].iloc[0])
        np.testing.assert_array_equal(batch.final_state[i], single.final_state[0])
        rows = single.trace_rows[0]
        assert batch.trace_rows[i] == rows
        np.testing.assert_array_equal(batch.trace[i, :rows], single.trace[0, :rows])


def test_same_seed_same_numbers_other_seed_other_numbers(short):
    def run(seed):
        sc = short(duration=1.0, sensor=Sensor(noise_std=1e-5, seed=seed))
        return tb.simulate(sc, "abca").metrics["rms"][0]

    assert run(3) == run(3)
    assert run(3) != run(4)


@pytest.mark.parametrize("name", ["abca", "bsmca", "pid"])
def test_sensor_noise_reaches_every_controller(short, name):
    clean = tb.simulate(short(duration=1.0), name).metrics["rms"][0]
    sc = short(duration=1.0, sensor=Sensor(noise_std=1e-4, seed=1))
    assert tb.simulate(sc, name).metrics["rms"][0] != clean


def test_resolution_quantises_the_measurement(short):
    sc = short(duration=1.0, sensor=Sensor(resolution=1e-3))
    tr = tb.simulate(sc, "openloop", {"offset": 0.2}).metrics
    # open loop ignores the sensor: same plant, same numbers
    assert (
        tr["rms"][0]
        == tb.simulate(short(duration=1.0), "openloop", {"offset": 0.2}).metrics["rms"][0]
    )
    coarse = tb.simulate(sc, "pid").metrics["rms"][0]
    assert coarse != tb.simulate(short(duration=1.0), "pid").metrics["rms"][0]


def test_saturation_bounds_the_valve_input(short):
    sc = short(duration=1.0, actuator=Actuator(u_max=0.1))
    res = tb.simulate(sc, "abca", trace=True, trace_every=1)
    assert res.metrics["u_max_abs"][0] == pytest.approx(0.1)
    assert np.abs(res.trace_frame(0).u).max() <= 0.1


def test_diverging_member_is_flagged_and_isolated(short):
    """k3 dt = 20 makes ABCA's discrete loop unstable; its neighbours are unaffected."""
    sc = short(duration=2.0)
    gains = [{}, {"k3": 1e5}, {"k1": 300.0}]
    batch = tb.simulate(sc, "abca", gains)
    assert batch.metrics["diverged"].tolist() == [False, True, False]
    assert np.all(np.isinf(batch.metrics.loc[1, list(tb.METRICS)].to_numpy(float)))
    for i in (0, 2):
        single = tb.simulate(sc, "abca", gains[i])
        np.testing.assert_array_equal(batch.final_state[i], single.final_state[0])
        assert batch.metrics["rms"][i] == single.metrics["rms"][0]


def test_metrics_equal_numpy_statistics_of_the_full_trace(short):
    """The on-the-fly accumulators against numpy on every sample (trace_every = 1)."""
    sc = short(duration=2.0)
    res = tb.simulate(sc, "bsmca", trace=True, trace_every=1)
    tr = res.trace_frame(0)
    e, u = tr.e.to_numpy(), tr.u.to_numpy()
    assert len(e) == sc.n_steps
    expected = {
        "max": e.max(),
        "min": e.min(),
        "mean": e.mean(),
        "rms": np.sqrt(np.mean(e**2)),
        "std": e.std(),
        "peak_to_peak": np.ptp(e),
        "max_abs": np.abs(e).max(),
        "iae": np.abs(e).sum() * sc.dt,
        "u_max_abs": np.abs(u).max(),
        "u_rms": np.sqrt(np.mean(u**2)),
    }
    for key, value in expected.items():
        assert res.metrics[key][0] == pytest.approx(value, rel=1e-9, abs=1e-15), key


def test_trace_records_reference_and_disturbance(short):
    sc = short(duration=1.0)
    tr = tb.simulate(sc, "pid", trace=True, trace_every=100).trace_frame(0)
    t = tr.t.to_numpy()
    np.testing.assert_allclose(t, np.arange(0, 1.0, 100 * sc.dt), atol=1e-12)
    np.testing.assert_allclose(tr.x_d, 0.2 * np.sin(2 * t) * (1 - np.exp(-0.01 * t**3)), atol=1e-15)
    np.testing.assert_allclose(tr.f, 20 * np.sin(4 * np.pi * t), atol=1e-12)
    np.testing.assert_allclose(tr.e, tr.x_p - tr.x_d, atol=1e-15)
    assert tr.theta_hat_1.isna().all()  # PID has no estimates


def test_plant_samples_axis(short):
    sc = short(duration=1.0)
    res = tb.simulate(sc, "pid", [{}, {"kp": 30.0}], plants=[{}, {"mass": 100.0}, {"mass": 60.0}])
    assert len(res.members) == 6
    assert [m.plant.get("mass") for m in res.members[:3]] == [None, 100.0, 60.0]
    assert res.metrics["rms"].nunique() == 6


def test_api_as_documented():
    sc = tb.load_scenario("paper-table2")
    res = tb.simulate(dataclasses.replace(sc, duration=0.5), "abca", gains=[{"k1": 400}, {}])
    assert list(res.metrics.gains) == ["gains[0]", "paper"]
    assert {"max", "min", "mean", "rms", "std", "peak_to_peak", "max_abs", "iae"} <= set(
        res.metrics.columns
    )
