"""The supply: a fixed-displacement pump with a relief valve into a supply volume, whose
pressure is the rig's 7th state (docs/modelling.md, "The supply"), and the valve's underlap."""

import math

import numpy as np
import pytest
from conftest import bad_plant_error, invoke, one_error_line
from scipy.integrate import solve_ivp

import tunebench as tb
from tunebench.model.plant import edge_flows, supply_rhs
from tunebench.model.scenario import parse_scenario
from tunebench.model.valve import valve_flows

PUMP = {
    "pump_flow": 2.0e-4,  # m^3/s, 12 L/min
    "relief_pressure": 8.0e6,
    "relief_gradient": 1.0e-9,  # m^3/(s Pa): 2 bar over cracking at full pump flow
    "supply_volume": 1.0e-3,
    "supply_bulk_modulus": 1.0e9,
    "supply_pressure": 2.0e6,  # where p_s starts
}


def scenario(duration: float, dt: float = 2.0e-4, **plant: float) -> tb.Scenario:
    data = {"duration": duration, "dt": dt, "plant": {"coulomb_friction": 0.0, **plant}}
    return parse_scenario(data, "supply.toml", "supply")


def test_the_ideal_source_has_no_supply_dynamics():
    rec = tb.PlantParams().to_record()
    assert rec["supply_stiffness"] == 0.0
    assert supply_rhs(6e6, 1e-3, rec) == 0.0


def test_a_pump_against_a_closed_valve_charges_the_volume_to_the_relief_valves_balance():
    """Valve closed (u = 0, zero laps): V_s/beta_s p_s' = Q - G max(p_s - p_cr, 0), a ramp to
    the cracking pressure, then an exponential to p_cr + Q/G; the closed form against the
    simulator's p_s trace. RK4's error is the step that straddles the kink at p_cr, where
    p_s'' jumps by k G k Q (k = beta_s/V_s): at most about that jump x dt^2 / 2 (the
    first-order remainder of one step), then it decays with the exponential."""
    sc = scenario(0.05, dt=1e-5, **PUMP)
    out = tb.simulate(sc, "openloop", {"offset": 0.0}, trace=True, trace_every=10).trace_frame(0)
    k = PUMP["supply_bulk_modulus"] / PUMP["supply_volume"]
    q, g, p_cr, p0 = PUMP["pump_flow"], PUMP["relief_gradient"], PUMP["relief_pressure"], 2e6
    t1 = (p_cr - p0) / (k * q)
    t = out["t"].to_numpy()
    exact = np.where(
        t <= t1, p0 + k * q * t, p_cr + q / g * (1.0 - np.exp(-k * g * np.maximum(t - t1, 0.0)))
    )
    bound = 2.0 * (k * g) * (k * q) * 1e-5**2 / 2.0
    assert t1 < 0.04 and (t[-1] - t1) * k * g > 10  # both phases covered, the balance reached
    np.testing.assert_allclose(out["p_s"].to_numpy(), exact, rtol=0, atol=bound)
    assert out["p_s"].iloc[-1] == pytest.approx(p_cr + q / g, rel=1e-6)


def _independent_rhs(p: tb.PlantParams, u: float):
    """The symmetric cylinder on the pump (instant zero-lap valve, no friction), written
    again here from docs/modelling.md's equations, for solve_ivp."""
    g = math.sqrt(2.0 / p.oil_density) * p.discharge_coefficient * p.orifice_gradient
    g *= p.valve_gain

    def root(dp):
        return np.sign(dp) * np.sqrt(abs(dp))

    def rhs(_t, s):
        x, v, p1, p2, ps = s
        a = p.piston_area
        q_in = g * u * root(ps - p1)  # u > 0: P->A and B->T
        q_out = g * u * root(p2 - p.return_pressure)
        v1, v2 = p.volume_1 + a * x, p.volume_2 - a * x
        leak = p.leakage * (p1 - p2)
        relief = p.relief_gradient * max(ps - p.relief_pressure, 0.0)
        return [
            v,
            (a * (p1 - p2) - p.viscous_damping * v) / p.mass,
            p.bulk_modulus / v1 * (-a * v - leak + q_in),
            p.bulk_modulus / v2 * (a * v + leak - q_out),
            p.supply_bulk_modulus / p.supply_volume * (p.pump_flow - relief - q_in),
        ]

    return rhs


def test_a_cylinder_on_the_pump_matches_solve_ivp():
    """An open valve draws the supply down below the relief pressure (6 V asks for more than
    the pump gives); position, chamber and supply pressures against solve_ivp at rtol 1e-10.
    RK4 at dt = 1e-5 s against the stiffest eigenvalue here (the chambers', about 2e3 1/s):
    a relative error near (2e3 * 1e-5)^4 ~ 1e-7, so 1e-5 of each swing holds with margin."""
    sc = scenario(0.2, dt=1e-5, **{**PUMP, "supply_pressure": 8.0e6})
    run = tb.simulate(sc, "openloop", {"offset": 6.0}, trace=True, trace_every=100).trace_frame(0)
    x0 = sc.initial_state()
    ref = solve_ivp(
        _independent_rhs(sc.plant, 6.0), (0.0, 0.2), [x0[0], x0[1], x0[2], x0[3], x0[6]],
        t_eval=run["t"].to_numpy(), rtol=1e-11, atol=1e-12, method="DOP853",
    )  # fmt: skip
    assert ref.success
    for j, col in enumerate(("x_p", None, "p1", "p2", "p_s")):
        if col is None:
            continue
        swing = np.ptp(ref.y[j])
        assert swing > 0
        np.testing.assert_allclose(run[col].to_numpy(), ref.y[j], rtol=0, atol=1e-5 * swing)
    assert run["p_s"].min() < 0.8 * PUMP["relief_pressure"]  # the valve drew the supply down


def test_underlapped_edges_are_the_valves_four_edge_law():
    """With every lap negative all four edges pass flow at centre: the plant's edge flows
    are valve.valve_flows (tests/test_valve.py holds that against Hopsan's trace)."""
    lap = -4e-6  # m of spool travel: 0.1 V of input on the 4e-5 m/V valve
    p = tb.PlantParams(lap_pa=lap, lap_pb=lap, lap_at=lap, lap_bt=lap, valve_gain=4e-5)
    rec = p.to_record()
    g = rec["flow_gain"]
    lap_v = lap / p.valve_gain
    for u in (-0.3, -0.1, -0.05, 0.0, 0.02, 0.1, 0.5):
        for p1, p2 in ((2e6, 4e6), (5.9e6, 0.1e6), (3e6, 3e6)):
            q_pa, q_at, q_bt, q_pb = edge_flows(u, p1, p2, 6e6, rec)
            q_a, q_b, q_p, q_t = valve_flows(
                u, 6e6, 0.0, p1, p2, g, lap_v, lap_v, lap_v, lap_v, 0.0
            )
            np.testing.assert_allclose([q_pa - q_at, q_pb - q_bt, q_pa + q_pb, q_at + q_bt],
                                       [q_a, q_b, q_p, q_t], rtol=1e-14, atol=1e-20)  # fmt: skip
    assert all(q > 0 for q in edge_flows(0.0, 3e6, 3e6, 6e6, rec))  # open at centre


@pytest.mark.parametrize(
    "plant, key, words",
    [
        ({"pump_flow": 1e-4, "supply_volume": 1e-3}, "plant", "needs a relief_pressure"),
        ({"pump_flow": 1e-4, "relief_pressure": 8e6}, "plant", "needs a supply_volume"),
        ({"pump_flow": -1.0}, "plant.pump_flow", ">= 0"),
        ({"supply_volume": 0.0}, "plant.supply_volume", "> 0"),
        ({**PUMP, "relief_gradient": 1e-6}, "plant.relief_gradient", "too steep for RK4"),
        (
            {
                **PUMP,
                "stop_max": 0.1,
                "contact_position": 0.05,
                "contact_stiffness": 1e5,
                "contact_preload": 2e3,
            },
            "plant.relief_pressure",
            "below the load's need",
        ),
        ({"lap_pa": -2e-4, "spool_limit": 1e-4}, "plant.lap_pa", "never close"),
    ],
)
def test_an_impossible_supply_is_one_line_naming_the_file_and_the_key(work, plant, key, words):
    line = bad_plant_error(work, plant)
    assert "bad.toml" in line and f"'{key}" in line and words in line, line


EIGHT = [{"kp": 300.0 * (1 + 0.1 * i)} for i in range(8)]


@pytest.mark.slow  # compiles the lane kernels with the machine's code (about 60 s each, cold)
def test_the_lane_kernel_gives_the_scalar_kernels_numbers_on_the_pump():
    """A PID batch of 8 on the pump with an underlapped valve: exact lanes bit for bit the
    scalar kernel, final supply pressure included; fast mode within 1e-9."""
    lap = -2e-6
    sc = scenario(0.3, **PUMP, lap_pa=lap, lap_pb=lap, lap_at=lap, lap_bt=lap)
    runs = {m: tb.simulate(sc, "pid", EIGHT, mode=m) for m in ("scalar", "exact", "fast")}
    cols = ["rms", "max_abs", "u_rms"]
    scalar = runs["scalar"]
    np.testing.assert_array_equal(runs["exact"].metrics[cols], scalar.metrics[cols])
    np.testing.assert_array_equal(runs["exact"].final_state, scalar.final_state)
    np.testing.assert_allclose(runs["fast"].final_state, scalar.final_state, rtol=1e-9)
    assert np.all(scalar.final_state[:, 6] != PUMP["supply_pressure"])  # p_s moved


def test_the_supply_starts_where_initial_says_and_the_pump_leaks():
    """[initial] supply_pressure starts p_s (a system switched on at tank pressure); with the
    valve closed the pump's leakage C_lp (p_s - p_r) lowers the charging rate exactly."""
    data = {
        "duration": 0.001, "dt": 1e-5,
        "plant": {**PUMP, "pump_leakage": 1e-12, "return_pressure": 1e5},
        "initial": {"supply_pressure": 1e5},
    }  # fmt: skip
    sc = parse_scenario(data, "start.toml", "start")
    assert sc.initial_state()[6] == 1e5
    out = tb.simulate(sc, "openloop", {"offset": 0.0}).final_state[0]
    k = PUMP["supply_bulk_modulus"] / PUMP["supply_volume"]
    c = k * 1e-12  # p_s' = k (Q - C (p_s - p_r)): p_s - p_r = (Q/C)(1 - e^(-c t))
    exact = 1e5 + PUMP["pump_flow"] / 1e-12 * (1.0 - math.exp(-c * 0.001))
    assert out[6] == pytest.approx(exact, rel=1e-9)


def test_an_initial_supply_needs_a_supply_state(work):
    (work / "bad.toml").write_text("duration = 0.5\n[initial]\nsupply_pressure = 1e5\n")
    result = invoke("simulate", "pid", "-s", "bad.toml")
    line = one_error_line(result.stderr)
    assert result.exit_code == 2 and "'initial.supply_pressure'" in line, line
