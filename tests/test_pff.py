"""The industrial position loop (controllers/pff.py): its model-derived velocity gains against
the plant's steady state, and the loop on the linearised plant against scipy.signal."""

import dataclasses
import math

import numpy as np
import pytest
from scipy import signal
from scipy.optimize import fsolve

import tunebench as tb
from tunebench.controllers.pff import resonance, velocity_gains
from tunebench.model.scenario import parse_scenario


def _plant_scenario(duration: float, dt: float, **plant) -> tb.Scenario:
    data = {"duration": duration, "dt": dt, "plant": {"coulomb_friction": 0.0, **plant}}
    return parse_scenario(data, "pff.toml", "pff")


@pytest.mark.parametrize("alpha", [1.0, 0.5])
@pytest.mark.parametrize("u", [0.2, -0.2])
def test_the_velocity_gains_are_the_plants_no_load_steady_state(alpha, u):
    """K_ext, K_ret against the steady state solved numerically from the flow and force
    equations (fsolve), and the simulator started there stays there (its velocity moves by
    less than 1e-9 of itself in 1 s: a wrong pressure pair would oscillate at omega_h)."""
    sc = _plant_scenario(1.0, 1e-4, viscous_damping=0.0, leakage=0.0, area_ratio=alpha)
    p = sc.plant
    a1, a2, g, ps, pr = p.piston_area, p.annulus_area, p.flow_gain, p.supply_pressure, 0.0

    def steady(z):
        p1, p2, v = z[0] * 1e6, z[1] * 1e6, z[2]
        if u > 0:  # P->A feeds chamber 1, B->T drains chamber 2
            flows = (g * u * math.sqrt(ps - p1) - a1 * v, g * u * math.sqrt(p2 - pr) - a2 * v)
        else:  # P->B feeds chamber 2, A->T drains chamber 1
            flows = (g * u * math.sqrt(p1 - pr) - a1 * v, g * u * math.sqrt(ps - p2) - a2 * v)
        return [flows[0] * 1e4, flows[1] * 1e4, (a1 * p1 - a2 * p2) / a1 / 1e6]

    p1, p2, v = fsolve(steady, [3.0, 3.0, 0.05 * np.sign(u)], xtol=1e-14)
    k_ext, k_ret = velocity_gains(p)
    assert v / u == pytest.approx(k_ext if u > 0 else k_ret, rel=1e-9)
    start = dataclasses.replace(sc, initial=(0.0, v, p1 * 1e6, p2 * 1e6))
    run = tb.simulate(start, "openloop", {"offset": u}, trace=True, trace_every=100)
    frame = run.trace_frame(0)
    velocity = np.diff(frame["x_p"].to_numpy()) / 0.01
    np.testing.assert_allclose(velocity, v, rtol=1e-9)


def _linearised_loop(p: tb.PlantParams, kp: float) -> signal.StateSpace:
    """x_d -> x_p of u = kp (x_d - x_p) on Eq. (1) linearised at rest (p1 = p2 = p_s/2): the
    flow gain K_q = g sqrt(p_s / 2), no flow-pressure coefficient at u = 0 (zero lap)."""
    a, m, beta = p.piston_area, p.mass, p.bulk_modulus
    kq = p.flow_gain * math.sqrt(0.5 * (p.supply_pressure - p.return_pressure))
    b, ct, v1, v2 = p.viscous_damping, p.leakage, p.volume_1, p.volume_2
    # states x, v, p1, p2; u = kp (x_d - x)
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [0.0, -b / m, a / m, -a / m],
        [-beta / v1 * kq * kp, -beta / v1 * a, -beta / v1 * ct, beta / v1 * ct],
        [beta / v2 * kq * kp, beta / v2 * a, beta / v2 * ct, -beta / v2 * ct],
    ])  # fmt: skip
    B = np.array([[0.0], [0.0], [beta / v1 * kq * kp], [-beta / v2 * kq * kp]])
    return signal.StateSpace(A, B, np.array([[1.0, 0.0, 0.0, 0.0]]), np.zeros((1, 1)))


def test_a_p_loop_on_the_linearised_plant_is_its_transfer_function_step_response():
    """The P loop (no integral, no feed-forward) on the paper's plant without Coulomb friction,
    a 1 mm prefiltered step, against scipy.signal.lsim of the linearised closed loop driven by
    the same x_d. What separates them: the held input (first order in dt: dt = 10 us here) and
    the orifice roots' curvature, relative (dp / p_s) ~ 1e-4 at this step: 1e-7 m. Measured
    5.4e-8 m; held to 1e-3 of the step, 40x below what a loop gain off by 10 % gives (4e-5 m)."""
    dt = 1e-5
    sc = _plant_scenario(3.0, dt)
    sc = dataclasses.replace(
        sc, reference=tb.model.references.Steps(times=(0.1,), levels=(1e-3,), prefilter_omega=20.0)
    )
    kp = 4.0  # K kp = 1 1/s, below the P loop's stability bound 2 zeta_h omega_h = 2.35 1/s
    gains = {"kp": kp, "ki": 0.0, "kv_extend": 0.0, "kv_retract": 0.0, "ka": 0.0}
    frame = tb.simulate(sc, "pff", gains, trace=True, trace_every=100).trace_frame(0)
    t, xd = frame["t"].to_numpy(), frame["x_d"].to_numpy()
    _, x, _ = signal.lsim(_linearised_loop(sc.plant, kp), xd, t)
    assert np.abs(frame["x_p"].to_numpy()).max() > 0.9e-3  # it moved to the step
    np.testing.assert_allclose(frame["x_p"].to_numpy(), x, rtol=0, atol=1e-3 * 1e-3)
    wrong = signal.lsim(_linearised_loop(sc.plant, 1.1 * kp), xd, t)[1]
    assert np.abs(frame["x_p"].to_numpy() - wrong).max() > 2e-2 * 1e-3  # 10 % of gain: 4 %


def test_the_feed_forward_and_its_area_ratio_compensation_track_a_profile():
    """A 2:1 single-rod cylinder (A1 = 10 cm^2, 1 L a chamber: omega_h = 48 rad/s, zeta_h
    0.035) out and back on a jerk-limited profile: the defaults (velocity and acceleration
    feed-forward, kv per direction) against the same P gain alone, and against one kv for both
    directions (no area-ratio compensation). Measured: rms 9.1, 50 and 18.8 mm."""
    sc = _plant_scenario(5.0, 2e-4, area_ratio=0.5, piston_area=1e-3, volume_1=1e-3, volume_2=1e-3)
    move = tb.model.references.Move
    profile = tb.model.references.Profile(
        moves=(move(target=0.2, speed=0.1, acceleration=0.5, jerk=5.0),
               move(target=0.0, speed=0.1, acceleration=0.5, jerk=5.0)),
    )  # fmt: skip
    sc = dataclasses.replace(sc, reference=profile)
    d = tb.get_controller("pff").defaults(sc.model)
    k_ext, k_ret = velocity_gains(sc.model)
    assert (d["kv_extend"], d["kv_retract"]) == (1.0 / k_ext, 1.0 / k_ret) and k_ext != k_ret
    w_h, zeta = resonance(sc.model)
    assert d["kp"] == pytest.approx(zeta * w_h / k_ext)
    p_only = {"kv_extend": 0.0, "kv_retract": 0.0, "ka": 0.0, "ki": 0.0}
    one_kv = {"kv_retract": d["kv_extend"]}
    rms = tb.simulate(sc, "pff", [{}, p_only, one_kv], samples=0).metrics.rms
    assert rms[0] < 0.3 * rms[1] and rms[0] < 0.7 * rms[2], list(rms)


@pytest.mark.slow  # compiles pff's two lane kernels (exact, fast): about two minutes cold
def test_the_lane_kernels_give_the_scalar_kernels_numbers():
    """A block of 16 perturbed gain sets on rig-table2's single draw and a single-rod press
    cycle: exact lanes bit for bit the scalar kernel, fast mode within 1e-9."""
    rig = dataclasses.replace(tb.load_scenario("rig-table2"), duration=2.0)
    press = dataclasses.replace(tb.load_scenario("press-fit"), duration=2.0)
    d = tb.get_controller("pff").defaults(rig.model)
    gains = [{"kp": d["kp"] * (0.8 + 0.03 * i), "kpf": 1e-4 * (i % 3)} for i in range(16)]
    for sc in (rig, press):
        runs = {m: tb.simulate(sc, "pff", gains, samples=0, mode=m) for m in ("scalar", "exact")}
        cols = ["rms", "max_abs", "u_rms", "u_demand_max_abs"]
        np.testing.assert_array_equal(runs["exact"].metrics[cols], runs["scalar"].metrics[cols])
        assert runs["exact"].final_state.tobytes() == runs["scalar"].final_state.tobytes()
        fast = tb.simulate(sc, "pff", gains, samples=0, mode="fast").metrics[cols]
        np.testing.assert_allclose(fast, runs["scalar"].metrics[cols], rtol=1e-9)
