"""The velocity observer (tunebench/model/observer.py): its error dynamics against their
closed-form poles on the exact linear plant, its estimate at the rig's noise against the filtered
difference's, and the kernels with it (member i of a batch = the single run i, both kernels)."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

import tunebench as tb
from tunebench.controllers import GainError
from tunebench.model.observer import N_OBS_STATE, error_matrix, observe, observer_row
from tunebench.model.scenario import ScenarioError, parse_scenario
from tunebench.model.sensors import Sensor, measure

DT = 2e-4


@pytest.mark.parametrize("bandwidth", [10.0, 50.0, 300.0])
def test_the_error_map_has_its_three_poles_at_exp_minus_omega_dt(bandwidth):
    """The characteristic polynomial of (I - L C) Phi (numpy's, from its eigenvalues: the
    coefficients are well conditioned where a triple root is not) is (z - z_o)^3."""
    pole = math.exp(-2 * math.pi * bandwidth * DT)
    coeffs = np.poly(error_matrix(tb.PlantParams(), bandwidth, DT))
    np.testing.assert_allclose(coeffs, [1.0, -3 * pole, 3 * pole**2, -(pole**3)], atol=1e-9)


def _linear_plant_run(bandwidth, steps, kick, damping=80.0):
    """The observer on the exact discretisation (scipy's expm) of m v' = F - b v + d: F held at
    a constant measured hydraulic force, d = -F until step 40, then -F + kick (N). Returns the
    error sequences (x - xhat, v - vhat, d - dhat) and the plant's states."""
    model = dataclasses.replace(tb.PlantParams(), viscous_damping=damping)
    m, b = model.mass, model.viscous_damping
    row = observer_row(model, bandwidth, DT)
    p1, p2 = 3.2e6, 2.9e6
    force = model.piston_area * p1 - model.annulus_area * p2
    continuous = np.array([[0.0, 1.0, 0.0], [0.0, -b / m, 1.0 / m], [0.0, 0.0, 0.0]])
    phi = expm(continuous * DT)  # state (x, v, F + d): F + d is constant over each period
    x = np.array([0.01, 0.0, 0.0])
    state = np.zeros(N_OBS_STATE)
    errors, states = [], []
    for n in range(steps):
        d = -force + (kick if n >= 40 else 0.0)
        x[2] = force + d
        x_hat, v_hat = observe(n, x[0], p1, p2, row, 0, state, 0, 1)
        errors.append((x[0] - x_hat, x[1] - v_hat, d - state[2]))
        states.append(x.copy())
        x = phi @ x
    return np.array(errors), np.array(states)


@pytest.mark.parametrize("bandwidth", [20.0, 80.0])
def test_the_estimation_error_after_a_force_step_is_the_closed_form_response(bandwidth):
    """At rest the observer is exact (errors 0 to round-off); after a step in the lumped force
    every error sequence obeys the recurrence of (z - z_o)^3, e_k = 3 z_o e_{k-1} - 3 z_o^2
    e_{k-2} + z_o^3 e_{k-3}, so it is (c0 + c1 k + c2 k^2) z_o^k, and dies out; the disturbance
    estimate then holds the step."""
    kick, steps = 200.0, 1500
    errors, _ = _linear_plant_run(bandwidth, steps, kick)
    assert np.abs(errors[:40]).max(axis=0) == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    pole = math.exp(-2 * math.pi * bandwidth * DT)
    e = errors[42:]
    predicted = 3 * pole * e[2:-1] - 3 * pole**2 * e[1:-2] + pole**3 * e[:-3]
    scale = np.abs(e).max(axis=0)
    np.testing.assert_allclose(e[3:], predicted, rtol=0, atol=1e-9 * scale.max())
    # the step is seen, with the error's sign and the closed form's size: its peak velocity
    # error is of the order kick / (m omega_o) (kick / m over the time 1 / omega_o)
    omega = 2 * math.pi * bandwidth
    assert 0.05 < scale[1] / (kick / (80.0 * omega)) < 2.0
    assert np.abs(errors[-1]) == pytest.approx([0.0, 0.0, 0.0], abs=1e-6 * kick)


def test_the_closed_form_does_not_hold_for_a_wrong_pole():
    """The recurrence test above can fail: with the poles of another bandwidth it does."""
    errors, _ = _linear_plant_run(20.0, 600, 200.0)
    wrong = math.exp(-2 * math.pi * 25.0 * DT)
    e = errors[42:, 1]
    predicted = 3 * wrong * e[2:-1] - 3 * wrong**2 * e[1:-2] + wrong**3 * e[:-3]
    assert np.abs(e[3:] - predicted).max() > 1e-6 * np.abs(e).max()  # 1000x the tolerance


def _estimates(sensor, bandwidth=None, seconds=5.0):
    """The rig's position (the paper's 0.2 sin(2 t) reference: amplitude, omega) through
    ``sensor`` and, with ``bandwidth``, the observer; the hydraulic force the motion needs
    (m x'' + b x', no other load) through the sensor's noisy pressures. Returns the velocity
    estimate and the true velocity."""
    model = tb.PlantParams()
    a, w = 0.2, 2.0
    row, seeds = sensor.as_array(DT), sensor.stream_seeds()
    obs_row = observer_row(model, bandwidth, DT) if bandwidth else None
    vel, state = np.zeros(2), np.zeros(N_OBS_STATE)
    estimate, truth = [], []
    for n in range(round(seconds / DT)):
        t = n * DT
        x, v, acc = a * math.sin(w * t), a * w * math.cos(w * t), -a * w * w * math.sin(w * t)
        force = model.mass * acc + model.viscous_damping * v
        p2 = 3e6
        p1 = (force + model.annulus_area * p2) / model.piston_area
        y1, y2, y3, y4 = measure(n, np.array([x, v, p1, p2, 0.0, 0.0, 6e6]), row, seeds, DT, vel)
        if obs_row is not None:
            y1, y2 = observe(n, y1, y3, y4, obs_row, 0, state, 0, 1)
        estimate.append(y2)
        truth.append(v)
    return np.array(estimate)[1000:], np.array(truth)[1000:]


def test_at_the_rigs_noise_the_observer_estimates_velocity_better_than_the_difference():
    """rig-table2's sensors (2 um noise, 1 um steps, 5 kPa / 1 kPa pressures): the rms velocity
    error of the 100 Hz filtered difference against the observer's at 50 Hz (measured: 1.5e-3
    vs 2.1e-4 m/s; 5.5e-5 at 20 Hz, 5.9e-4 at 100 Hz: the difference's noise gain grows with
    its cutoff, the observer's with its bandwidth, and its model carries the motion where the
    difference has only the samples)."""
    rig = tb.load_scenario("rig-table2").sensor
    diff, truth = _estimates(rig)
    obs, _ = _estimates(rig, bandwidth=50.0)
    rms_diff = float(np.sqrt(np.mean((diff - truth) ** 2)))
    rms_obs = float(np.sqrt(np.mean((obs - truth) ** 2)))
    assert rms_obs < 0.25 * rms_diff
    # without noise both follow the velocity (0.4 m/s peak) closely
    ideal = dataclasses.replace(rig, noise_std=0.0, resolution=0.0, pressure_noise_std=0.0,
                                pressure_resolution=0.0)  # fmt: skip
    clean, truth = _estimates(ideal, bandwidth=50.0)
    assert np.abs(clean - truth).max() < 1e-5


def test_a_gain_sets_observer_runs_in_both_kernels_member_by_member():
    """The observer from a gain set and from the scenario's [sensor]: member i of a batch (a
    block of several bandwidths) is the single run i, in exact (= the scalar kernel) and fast
    mode; its estimate reaches the trace's v_measured."""
    sc = dataclasses.replace(tb.load_scenario("rig-table2"), duration=0.4)
    gains = [{"observer_bandwidth": bw} for bw in (20.0, 35.0, 50.0, 80.0, 120.0)] + [{}]
    exact = tb.simulate(sc, "abca", gains, samples=0)
    scalar = tb.simulate(sc, "abca", gains, samples=0, mode="scalar")
    for key in tb.METRICS:
        assert exact.metrics[key].to_numpy().tobytes() == scalar.metrics[key].to_numpy().tobytes()
    fast = tb.simulate(sc, "abca", gains, samples=0, mode="fast")
    for i in (0, 3, 5):
        single = tb.simulate_batch([fast.members[i]], mode="fast")
        for key in tb.METRICS:
            assert fast.metrics.loc[i, key].tobytes() == single.metrics.loc[0, key].tobytes()
    # the last member has no observer: the scenario's filtered difference, as before
    before = tb.simulate(sc, "abca", samples=0, trace=True, trace_every=1)
    assert exact.metrics.rms[5] == before.metrics.rms[0]
    assert exact.metrics.rms[0] != exact.metrics.rms[5]
    obs_sensor = dataclasses.replace(sc.sensor, velocity="observer", observer_bandwidth=50.0)
    in_file = tb.simulate(dataclasses.replace(sc, sensor=obs_sensor), "abca", samples=0,
                          trace=True, trace_every=1)  # fmt: skip
    assert in_file.metrics.rms[0] == exact.metrics.rms[2]

    def velocity_error(run):  # rms of v_measured against the true x_p' (central differences)
        tr = run.trace_frame(0)
        true_v = np.gradient(tr.x_p.to_numpy(), DT)
        return float(np.sqrt(np.mean((tr.v_measured.to_numpy() - true_v)[100:-1] ** 2)))

    assert velocity_error(in_file) < 0.3 * velocity_error(before)


def test_observer_settings_are_checked():
    with pytest.raises(
        ScenarioError, match=r"x.toml: key 'sensor.observer_bandwidth' must be given"
    ):
        parse_scenario({"sensor": {"velocity": "observer"}}, "x.toml", "x")
    with pytest.raises(ScenarioError, match=r"key 'sensor.observer_bandwidth' must be >= 0"):
        parse_scenario({"sensor": {"observer_bandwidth": -1.0}}, "x.toml", "x")
    with pytest.raises(GainError, match="gain 'observer_bandwidth' must be > 0 Hz"):
        tb.get_controller("pid").resolve({"observer_bandwidth": 0.0}, tb.PlantParams())
    assert Sensor(velocity="observer", observer_bandwidth=40.0).velocity == "observer"
