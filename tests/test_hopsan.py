"""tunebench against HopsanCLI, an independent fluid-power solver (Hopsan, Linköping University).

Hopsan integrates with transmission-line elements and bilinear transfer functions at a fixed
step; tunebench with RK4 at the control period, its valve input held over each period. The
traces in ``tests/data/`` came out of HopsanCLI (each file's first line names its source).
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import tunebench as tb
from tunebench.model.scenario import parse_scenario

DATA = Path(__file__).parent / "data"


def _hopsan(name: str) -> np.ndarray:
    return np.genfromtxt(DATA / name, delimiter=",", names=True, skip_header=1)  # line 1: source


def _open_loop(dt: float, **plant: float) -> tb.Scenario:
    """The circuit both tools express: tunebench's default plant without Coulomb friction (the
    model has none), a 100 Hz / zeta 0.7 spool, constant 6 MPa supply, open loop; ``plant``:
    more [plant] keys."""
    data = {
        "duration": 2.0,
        "dt": dt,
        "plant": {"coulomb_friction": 0.0, **plant},
        "actuator": {"bandwidth": 100.0, "damping": 0.7},
    }
    return parse_scenario(data, "hopsan-openloop.toml", "hopsan-openloop")


def _residuals(
    dt: float, name: str = "hopsan_cli_openloop_1V_1Hz.csv", **plant: float
) -> dict[str, tuple[float, float]]:
    """(max |tunebench - Hopsan|, swing) of x_p, p1, p2 over the 2 s, on Hopsan's 1 ms grid."""
    ref = _hopsan(name)
    every = round(1e-3 / dt)
    gains = {"amplitude": 1.0, "frequency": 1.0}  # 1 V, 1 Hz: Hopsan's 4e-5 m spool demand
    scenario = _open_loop(dt, **plant)
    trace = tb.simulate(scenario, "openloop", gains, trace=True, trace_every=every)
    frame = trace.trace_frame(0)
    k = np.rint(frame["t"].to_numpy() / 1e-3).astype(int)
    out = {}
    for ours, theirs, offset in (("x_p", "x_load_m", 1.0), ("p1", "p_A_Pa", 0.0),
                                 ("p2", "p_B_Pa", 0.0)):  # fmt: skip
        hopsan = ref[theirs][k] - offset  # Hopsan's stroke runs 0..2 m, tunebench's x_p = x - 1
        out[ours] = (np.abs(frame[ours].to_numpy() - hopsan).max(), np.ptp(hopsan))
    return out


def test_open_loop_agrees_with_hopsan_within_0p05_percent_of_the_swing():
    for name, (residual, swing) in _residuals(2.0e-4).items():
        assert residual <= 5e-4 * swing, f"{name}: {residual:.3g} of a {swing:.3g} swing"


def test_the_open_loop_residual_is_the_held_input_and_halves_with_dt():
    """What the residual is: tunebench holds u over each control period, so its input runs
    dt/2 late on average, and the position lags by about v_max dt / 2 (v_max from Hopsan's
    trace). The residual matches that estimate and is first order in dt."""
    v_max = np.abs(_hopsan("hopsan_cli_openloop_1V_1Hz.csv")["v_load_ms"]).max()
    coarse, fine = _residuals(2.0e-4), _residuals(1.0e-4)
    assert coarse["x_p"][0] == pytest.approx(v_max * 2.0e-4 / 2, rel=0.2)
    for name in coarse:
        assert coarse[name][0] / fine[name][0] == pytest.approx(2.0, rel=0.1), name


SINGLE_ROD = "hopsan_cli_singlerod_openloop_1V_1Hz.csv"  # A2 = A1 / 2 (scripts/hopsan_cases.py)


def test_a_single_rod_cylinder_agrees_with_hopsan_within_0p05_percent_of_the_swing():
    """The same circuit with a 2:1 single-rod cylinder, from rest (A1 p1 = A2 p2, p1 + p2 = p_s:
    2 and 4 MPa, Hopsan's start too). The tolerance is the symmetric case's, for the same
    reason: the held input (the test below)."""
    for name, (residual, swing) in _residuals(2.0e-4, SINGLE_ROD, area_ratio=0.5).items():
        assert residual <= 5e-4 * swing, f"{name}: {residual:.3g} of a {swing:.3g} swing"


def test_the_single_rod_residual_is_first_order_in_dt_too():
    """Were the single-rod terms wrong, the residual would stay as dt shrinks; it halves."""
    coarse = _residuals(2.0e-4, SINGLE_ROD, area_ratio=0.5)
    fine = _residuals(1.0e-4, SINGLE_ROD, area_ratio=0.5)
    for name in coarse:
        assert coarse[name][0] / fine[name][0] == pytest.approx(2.0, rel=0.1), name


# Hopsan's Position Servo (tunebench/scenarios/hopsan-position-servo.toml): its PI gains, from
# GainP = 0.0264249 m/m and GainI = 6.72426e-4 m/(m s) of spool demand, per mm (1 V) of spool
SERVO_GAINS = {"kp": 26.4249, "ki": 0.672426, "kd": 0.0}


def _servo_overshoot(dt: float) -> tuple[float, float]:
    """(x_p, t) of tunebench's first overshoot (before the step at 1 s), traced every 0.1 ms."""
    sc = dataclasses.replace(tb.load_scenario("hopsan-position-servo"), duration=0.5, dt=dt)
    frame = tb.simulate(
        sc, "pid", SERVO_GAINS, trace=True, trace_every=round(1e-4 / dt)
    ).trace_frame(0)
    i = int(frame["x_p"].to_numpy().argmax())
    return float(frame["x_p"].iloc[i]), float(frame["t"].iloc[i])


def _hopsan_overshoot(name: str) -> tuple[float, float]:
    ref = _hopsan(name)
    before = ref["time_s"] < 1.0
    i = int(ref["x_load_m"][before].argmax())
    return float(ref["x_load_m"][before][i]), float(ref["time_s"][before][i])


def test_the_position_servos_first_overshoot_agrees_with_hopsan_within_both_solvers_error():
    """Hopsan's example "Position Servo" (pump + relief supply, overlapped valve, spring, PI)
    run unchanged by HopsanCLI at its 0.1 ms and at 10 us, against tunebench at 10 us. The
    tolerance is the two solvers' own error at 10 us, each from its convergence in dt: both
    are first order here (Hopsan's transmission lines and bilinear transforms at a step that
    the pressure spikes do not resolve; tunebench's input held over each step), so Hopsan's
    error at 10 us is about |x(100 us) - x(10 us)| / 9 and tunebench's |x(10 us) - x(2 us)|
    x 5/4; the time to within Hopsan's 1 ms log. The first overshoot (0.29 m, at 71 ms, from
    the 0.2 m set point) is the loop's transient before the supply is drawn down; what
    happens after it is docs/scenarios.md's finding ("hopsan-position-servo")."""
    h4, _ = _hopsan_overshoot("hopsan_cli_PositionServo_dt1e-4.csv")
    h5, t_h5 = _hopsan_overshoot("hopsan_cli_PositionServo_dt1e-5.csv")
    o5, t_o5 = _servo_overshoot(1e-5)
    o1, _ = _servo_overshoot(2e-6)
    bound = abs(h4 - h5) / 9.0 + abs(o5 - o1) * 5.0 / 4.0
    assert 0.28 < h5 < 0.30 and bound < 5e-4  # the overshoot, and a bound that means something
    assert abs(o5 - h5) <= bound, f"{o5:.6f} against Hopsan's {h5:.6f}: bound {bound:.3g} m"
    assert abs(t_o5 - t_h5) <= 0.5e-3 + 1e-4, f"at {t_o5:.4f} s against Hopsan's {t_h5:.4f} s"
