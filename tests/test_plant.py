"""The plant (Eq. 1-4) and its integrator against independent references."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import tunebench as tb
from tunebench.model.integrators import EULER, HEUN, RK4

# Scales that make the state's errors comparable: 1 cm, 1 cm/s, 1 MPa.
SCALE = np.array([1e-2, 1e-2, 1e6, 1e6])


def eq1_rhs(t, x, u, p: tb.PlantParams, f):
    """Eq. (1)-(4) written out again from the paper, in plain Python, for solve_ivp."""
    x1, x2, p1, p2 = x

    def root(dp):  # orifice flow reverses with its pressure drop
        return math.copysign(math.sqrt(abs(dp)), dp)

    g = math.sqrt(2 / p.oil_density) * p.discharge_coefficient * p.orifice_gradient * p.valve_gain
    if u >= 0:
        r11, r22 = root(p.supply_pressure - p1), root(p2 - p.return_pressure)
    else:
        r11, r22 = root(p1 - p.return_pressure), root(p.supply_pressure - p2)
    a = p.piston_area
    v1, v2 = p.volume_1 + a * x1, p.volume_2 - a * x1
    sf = 2 / math.pi * math.atan(p.friction_slope * x2)
    return [
        x2,
        (a * (p1 - p2) - p.viscous_damping * x2 - p.coulomb_friction * sf - f(t)) / p.mass,
        p.bulk_modulus / v1 * (-a * x2 - p.leakage * (p1 - p2) + g * r11 * u),
        p.bulk_modulus / v2 * (a * x2 + p.leakage * (p1 - p2) - g * r22 * u),
    ]


def reference_solution(sc: tb.Scenario, u_of_t, n_segments: int) -> np.ndarray:
    """solve_ivp (DOP853, rtol 1e-12) with u held constant over each control period."""
    x = sc.initial_state()[:4]
    dt = sc.duration / n_segments

    def f(t):
        return 20.0 * math.sin(4 * math.pi * t)

    for k in range(n_segments):
        u = u_of_t(k * dt)
        sol = solve_ivp(
            eq1_rhs,
            (k * dt, (k + 1) * dt),
            x,
            args=(u, sc.plant, f),
            method="DOP853",
            rtol=1e-12,
            atol=SCALE * 1e-12,
        )
        x = sol.y[:, -1]
    return x


def test_open_loop_matches_solve_ivp(short):
    """A sinusoidal valve input that reverses (exercises both branches of s(u))."""
    sc = short(duration=0.3, dt=1e-3)
    gains = {"offset": 0.1, "amplitude": 0.4, "frequency": 3.0}
    res = tb.simulate(sc, "openloop", gains)

    def u_of_t(t):
        return 0.1 + 0.4 * math.sin(2 * math.pi * 3.0 * t)

    expected = reference_solution(sc, u_of_t, sc.n_steps)
    assert not res.metrics.diverged[0]
    np.testing.assert_allclose(res.final_state[0][:4] / SCALE, expected / SCALE, rtol=0, atol=1e-8)
    assert abs(res.final_state[0][1]) > 1e-3  # the piston really moved


@pytest.mark.parametrize("tableau", [EULER, HEUN, RK4], ids=lambda t: t.name)
def test_convergence_order(short, tableau):
    """Constant input (the hold is exact): the global error falls as dt^order."""
    sc0 = short(duration=0.4)
    expected = reference_solution(dataclasses.replace(sc0, dt=0.4), lambda t: 0.3, 1)
    errors = []
    for dt in (2e-3, 1e-3, 5e-4):
        res = tb.simulate(
            dataclasses.replace(sc0, dt=dt), "openloop", {"offset": 0.3}, tableau=tableau
        )
        errors.append(np.abs((res.final_state[0][:4] - expected) / SCALE).max())
    observed = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    np.testing.assert_allclose(observed, tableau.order, atol=0.25)


def test_equilibrium_at_rest(short):
    """Balanced pressures, no input, no disturbance: the plant stays exactly at rest."""
    sc = short(disturbances=())
    res = tb.simulate(sc, "openloop", {"offset": 0.0})
    np.testing.assert_array_equal(res.final_state[0], sc.initial_state())


def test_signed_root_never_nan(short):
    """Chamber 1 starts above supply: flow reverses instead of producing NaN."""
    sc = short(duration=0.05, initial=(0.0, 0.0, 6.5e6, 1.0e6))
    res = tb.simulate(sc, "openloop", {"offset": 1.0})
    assert np.all(np.isfinite(res.final_state))
    assert not res.metrics.diverged[0]
    expected = reference_solution(sc, lambda t: 1.0, 50)
    np.testing.assert_allclose(res.final_state[0][:4] / SCALE, expected / SCALE, atol=1e-6)


def test_plant_params_reject_impossible_values():
    with pytest.raises(ValueError, match="mass"):
        tb.PlantParams(mass=-1.0)
    with pytest.raises(ValueError, match="supply_pressure"):
        tb.PlantParams(supply_pressure=0.0)


def test_flow_gain_is_eq4():
    p = tb.PlantParams()
    assert p.flow_gain == pytest.approx(math.sqrt(2 / 850) * 0.6 * 0.025 * 4e-5, rel=1e-15)
