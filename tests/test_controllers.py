"""Controllers: one contract over the whole registry, and ABCA against its own theory."""

import dataclasses

import numpy as np
import pytest
from scipy.linalg import expm

import tunebench as tb
from tunebench.controllers import GainError
from tunebench.model.actuator import Actuator


@pytest.mark.parametrize("name", list(tb.REGISTRY))
def test_contract_every_controller(short, name):
    ctrl = tb.get_controller(name)
    defaults = ctrl.defaults(tb.PlantParams())
    assert set(defaults) == set(ctrl.gain_names())
    assert ctrl.pack(ctrl.resolve({}, tb.PlantParams()), 2e-4).shape == (ctrl.width(),)
    # a batch of mixed gains: paper gains and each scalar gain scaled by 1.5 where allowed
    scaled = {g.name: 1.5 * g.default for g in ctrl.gains if g.size == 1 and g.default > 0}
    scenarios = [short(duration=0.5), short("paper-fig3-step", duration=0.5)]
    res = tb.simulate(scenarios, name, [{}, scaled], trace=True, trace_every=50)
    assert res.metrics.shape[0] == 4
    assert res.final_state.shape == (4, 7)  # x_p, x_p', p1, p2, x_v, x_v', p_s
    assert res.trace.shape == (4, 50, len(tb.TRACE_COLUMNS))
    assert list(res.metrics.columns[3 : 3 + len(tb.METRICS)]) == list(tb.METRICS)
    assert np.all(np.isfinite(res.final_state))
    assert not res.metrics.diverged.any()
    assert np.all(np.isfinite(res.metrics[list(tb.METRICS)].to_numpy()))
    assert np.all(np.isfinite(res.trace[:, :, :8]))


@pytest.mark.parametrize("name", list(tb.REGISTRY))
def test_unknown_gain_is_refused(name):
    with pytest.raises(GainError, match="unknown gain 'bogus'"):
        tb.get_controller(name).resolve({"bogus": 1.0}, tb.PlantParams())


def test_unknown_controller_lists_the_registry():
    with pytest.raises(GainError, match="abca, bsmca, pid"):
        tb.get_controller("lqr")


def test_vector_gain_needs_four_numbers():
    with pytest.raises(GainError, match="4 numbers"):
        tb.get_controller("abca").resolve({"gamma": [1.0, 2.0]}, tb.PlantParams())
    with pytest.raises(GainError, match=r"theta0\[1\] = 200 lies outside"):
        tb.get_controller("abca").resolve({"theta0": [200.0, 0, 0, 9e-12]}, tb.PlantParams())


def test_abca_defaults_are_the_papers():
    d = tb.get_controller("abca").defaults(tb.PlantParams())
    assert (d["k1"], d["k2"], d["k3"]) == (500.0, 300.0, 50.0)
    assert d["gamma"] == (90.0, 10.0, 1.0, 1e-25)
    assert d["theta_max"] == (100.0, 20.0, 30.0, 1e-11)
    # the paper's lower bounds with the sign limit A_f >= 0 (the paper prints -20)
    assert d["theta_min"] == (60.0, 0.0, -30.0, 4e-12)


@pytest.mark.parametrize("cross_term", [0.0, 1.0])
def test_abca_error_dynamics_are_exactly_linear(short, cross_term):
    """Matched model, no disturbance, frozen exact estimates: Eq. (20) makes the errors obey

        e1' = -k1 e1 + e2,   m e2' = -c k1^2 e1 - k2 e2 + e3,   e3' = -k3 e3

    (c = cross_term) for any reference, whatever the valve and volume nonlinearities. This
    checks x2d, x3d, the analytic x3d' and the inversion of g3 against a matrix exponential;
    the only gap is the zero-order hold, O(dt).
    """
    k1, k2, k3, m, e10 = 20.0, 300.0, 50.0, 80.0, 0.01
    gains = {"k1": k1, "k2": k2, "k3": k3, "gamma": [0, 0, 0, 0], "cross_term": cross_term}
    mat = np.array([[-k1, 1, 0], [-cross_term * k1**2 / m, -k2 / m, 1 / m], [0, 0, -k3]])
    # at t = 0: x_d = x_d' = x_d'' = 0, x_p = e10, at rest, p1 = p2 so x3 = 0
    e0 = np.array([e10, k1 * e10, (k2 * k1 + cross_term * k1**2) * e10])
    gaps = []
    for dt in (1e-4, 1e-5):
        sc = short(duration=0.5, dt=dt, disturbances=(), initial=(e10, 0.0, None, None))
        tr = tb.simulate(sc, "abca", gains, trace=True, trace_every=round(0.01 / dt)).trace_frame(0)
        exact = np.array([(expm(mat * t) @ e0)[0] for t in tr.t])
        gaps.append(np.abs(tr.e.to_numpy() - exact).max())
    assert gaps[1] < 2e-5 * e10
    assert 8 < gaps[0] / gaps[1] < 12  # first order in dt: the hold, nothing structural


def test_abca_theta_hat_stays_within_bounds(short):
    """Narrow bounds and large Gamma so that the projection is active."""
    lo, hi = (75.0, 5.0, -2.0, 8e-12), (85.0, 15.0, 2.0, 1e-11)
    gains = {"gamma": [1e5, 1e5, 1e5, 1e-22], "theta_min": lo, "theta_max": hi}
    res = tb.simulate(short(duration=3.0), "abca", gains, trace=True, trace_every=1)
    theta = res.trace_frame(0)[["theta_hat_1", "theta_hat_2", "theta_hat_3", "theta_hat_4"]]
    assert np.all(theta.to_numpy() >= np.array(lo)) and np.all(theta.to_numpy() <= np.array(hi))
    # the bounds were reached, so the test exercised the projection
    assert np.any(np.isclose(theta.to_numpy(), lo) | np.isclose(theta.to_numpy(), hi))


def test_abca_error_shrinks_as_gains_rise(short):
    sc = short(duration=5.0, disturbances=())
    scales = (0.25, 0.5, 1.0, 2.0)
    gains = [{"k1": 500 * s, "k2": 300 * s, "k3": 50 * s} for s in scales]
    rms = tb.simulate(sc, "abca", gains).metrics["rms"].to_numpy()
    assert np.all(np.diff(rms) < 0), rms


def test_paper_ranking_holds_at_paper_gains():
    """The paper's qualitative claim (Table 2): ABCA < BSMCA < PID in max |e|."""
    sc = tb.load_scenario("paper-table2")
    members = [tb.Member(sc, name) for name in ("abca", "bsmca", "pid")]
    worst = tb.simulate_batch(members).metrics["max_abs"].to_numpy()
    assert worst[0] < worst[1] < worst[2]


def test_table1_valve_gain_as_printed_cannot_track():
    """The finding behind our valve-gain default: at 4e-8 m/V the paper's PID does not track."""
    res = tb.simulate("table1-as-printed", "pid")
    assert res.metrics["max_abs"][0] > 0.15  # x_d itself peaks at 0.2 m
    assert tb.simulate("paper-table2", "pid").metrics["max_abs"][0] < 0.1


def test_scenario_model_mismatch_changes_only_the_controller(short):
    sc = short(duration=2.0)
    wrong = dataclasses.replace(sc, model=sc.model.replace(mass=60.0))
    a = tb.simulate([sc, wrong], "abca").metrics["rms"].to_numpy()
    p = tb.simulate([sc, wrong], "pid").metrics["rms"].to_numpy()
    assert a[0] != a[1]
    assert p[0] == p[1]  # PID uses no model


# --- ABCA's bounds follow the model; PID's anti-windup --------------------------------------------


def test_abca_default_bounds_give_the_papers_numbers_on_the_paper_plant():
    """Only theta_min,2 moved (-20 -> 0, its sign limit); theta_hat_2 never gets there."""
    paper_bounds = {
        "theta_min": [60.0, -20.0, -30.0, 4e-12],
        "theta_max": [100.0, 20.0, 30.0, 1e-11],
    }
    res = tb.simulate(list(tb.PAPER_SCENARIOS), "abca", [{}, paper_bounds])
    m = res.metrics[list(tb.METRICS)].to_numpy()
    n = len(tb.PAPER_SCENARIOS)
    np.testing.assert_array_equal(m[:n], m[n:])


def test_abca_bounds_follow_the_model(short):
    """B = 120 in the model: the default bounds scale with it and ABCA runs (it did not)."""
    model = tb.PlantParams(viscous_damping=120.0, coulomb_friction=25.0, leakage=2e-11)
    d = tb.get_controller("abca").defaults(model)
    assert d["theta0"] == (120.0, 25.0, 0.0, 2e-11)
    assert d["theta_min"] == pytest.approx((90.0, 0.0, -30.0, 2e-11 * 4 / 9), rel=1e-15)
    assert d["theta_max"] == pytest.approx((150.0, 50.0, 30.0, 2e-11 * 10 / 9), rel=1e-15)
    sc = short(duration=0.5, model=model)
    assert not tb.simulate(sc, "abca").metrics.diverged[0]
    with pytest.raises(GainError, match=r"theta0\[1\] = 120 lies outside .*\[model\]"):
        tb.get_controller("abca").resolve({"theta_max": [100.0, 50.0, 30.0, 1e-10]}, model)


def test_pid_anti_windup(short):
    """Without a limit the switch changes nothing; with one, clamping the integral cuts the
    overshoot that windup causes after the valve comes off the limit."""
    free = tb.simulate(short(duration=2.0), "pid", [{}, {"anti_windup": 1.0}]).metrics
    np.testing.assert_array_equal(free.iloc[0][list(tb.METRICS)], free.iloc[1][list(tb.METRICS)])
    # start 5 cm above a reference at 0: the valve sits at the limit on the way down
    sc = short(
        duration=3.0,
        reference=tb.Reference(amplitude=0.0),
        initial=(0.05, 0.0, None, None),
        actuator=Actuator(u_max=0.2),
    )
    gains = {"kp": 20.0, "ki": 50.0}
    res = tb.simulate(sc, "pid", [gains, {**gains, "anti_windup": 1.0}]).metrics
    assert (res.sat_fraction > 0.05).all()
    wound, clamped = -res["min"]  # the overshoot below the reference
    assert wound > 0.0 and clamped < 0.5 * wound
