"""The batch simulator: batch == single runs bit for bit, determinism, divergence, metrics."""

import dataclasses
import json
from pathlib import Path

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


# --- the paper's world is what it was before the rig, chunks, plant overrides ---------------------


BEFORE = Path(__file__).parent / "data" / "before_rig.json"


def test_paper_scenarios_are_bit_for_bit_what_they_were():
    """Every shipped pre-rig scenario x controller x (paper, then-committed tuned) gains gives
    the metrics main gave before the rig existed (recorded as float.hex in tests/data)."""
    before = json.loads(BEFORE.read_text())
    members = [
        tb.Member(
            tb.load_scenario(r["scenario"]),
            r["controller"],
            {} if r["gains"] == "paper" else before["gains"][r["controller"]],
        )
        for r in before["rows"]
    ]
    res = tb.simulate_batch(members)
    for i, row in enumerate(before["rows"]):
        got = res.metrics.iloc[i]
        for key in tb.METRICS:
            if key in row:
                assert float(got[key]).hex() == row[key], (row["scenario"], row["controller"], key)
        assert [float(v).hex() for v in res.final_state[i][:4]] == row["final_state"]


def test_a_batch_run_in_chunks_of_steps_is_bit_for_bit_the_whole_run(short, monkeypatch):
    """Chunks (so Ctrl-C is answered between them) carry every state: plant, spool, delay line,
    velocity filter, controller, metrics, trace rows; a member that diverges mid-chunk stops."""
    from tunebench.sim import batch as simulator

    rig = short("rig-table2", duration=0.6)
    members = [
        tb.Member(rig, "abca"),
        tb.Member(rig, "pid", {"kp": 50.0, "anti_windup": 1.0}),
        tb.Member(short(duration=0.4), "bsmca"),
        tb.Member(short(duration=0.5), "abca", {"k3": 1e5}),  # k3 dt = 20: diverges
    ]
    whole = tb.simulate_batch(members, trace=True, trace_every=7)
    monkeypatch.setattr(simulator, "CHUNK_MEMBER_STEPS", 4 * 113)  # 113 steps a chunk
    parts = tb.simulate_batch(members, trace=True, trace_every=7)
    assert whole.metrics.diverged.tolist() == [False, False, False, True]
    assert whole.metrics.equals(parts.metrics)
    np.testing.assert_array_equal(whole.final_state, parts.final_state)
    np.testing.assert_array_equal(whole.trace, parts.trace)
    # when and why: 8 steps in, the chamber pressures left [p_r - dp, p_s + dp]
    assert whole.metrics.diverged_reason[3] == "chamber pressure out of range"
    assert whole.metrics.diverged_t[3] == pytest.approx(0.0016, abs=1e-12)
    assert whole.trace_rows[3] == 2  # rows at steps 0 and 7, then it stopped


def test_plants_get_the_scenario_file_checks_and_their_own_pressures(short):
    with pytest.raises(tb.ScenarioError, match=r"^plants\[1\]: unknown key 'plant.mas'"):
        tb.simulate(short(), "pid", plants=[{}, {"mas": 90.0}])
    with pytest.raises(tb.ScenarioError, match=r"^plants\[0\]: key 'plant.mass'"):
        tb.simulate(short(), "pid", plants=[{"mass": -1.0}])
    res = tb.simulate(short(), "pid", plants=[{"supply_pressure": 8e6}], trace=True, trace_every=1)
    assert res.trace_frame(0).p1[0] == 4e6 and res.trace_frame(0).p2[0] == 4e6
