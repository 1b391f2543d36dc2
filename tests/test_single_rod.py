"""The single-rod (differential) cylinder: A2 = alpha A1 on the rod side (docs/modelling.md, "The
single-rod cylinder"). HopsanCLI's check of it is in tests/test_hopsan.py."""

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import bad_plant_error
from scipy.integrate import solve_ivp

import tunebench as tb
from tunebench.model.plant import load_force, plant_rhs, reduced_model_drift, valve_input_gain
from tunebench.model.scenario import ScenarioError, parse_scenario
from tunebench.tuning.objective import Objective

ALPHA = 0.5  # a 2:1 cylinder
SCALE = np.array([1e-2, 1e-2, 1e6, 1e6])  # 1 cm, 1 cm/s, 1 MPa


def single_rod(duration: float = 1.0, **plant: float) -> tb.Scenario:
    data = {"duration": duration, "plant": {"area_ratio": ALPHA, **plant}}
    return parse_scenario(data, "single-rod.toml", "single-rod")


def rhs(t, x, u, p: tb.PlantParams):
    """The single-rod plant written out from docs/modelling.md in plain Python."""
    x1, x2, p1, p2 = x

    def root(dp):
        return math.copysign(math.sqrt(abs(dp)), dp)

    a1, a2 = p.piston_area, p.piston_area * p.area_ratio
    if u >= 0:
        r1, r2 = root(p.supply_pressure - p1), root(p2 - p.return_pressure)
    else:
        r1, r2 = root(p1 - p.return_pressure), root(p.supply_pressure - p2)
    v1, v2 = p.volume_1 + a1 * x1, p.volume_2 - a2 * x1
    leak = p.leakage * (p1 - p2)
    sf = 2 / math.pi * math.atan(p.friction_slope * x2)
    return [
        x2,
        (a1 * p1 - a2 * p2 - p.viscous_damping * x2 - p.coulomb_friction * sf) / p.mass,
        p.bulk_modulus / v1 * (-a1 * x2 - leak + p.flow_gain * r1 * u),
        p.bulk_modulus / v2 * (a2 * x2 + leak - p.flow_gain * r2 * u),
    ]


def test_rest_pressures_balance_the_piston():
    p = tb.PlantParams(area_ratio=ALPHA)
    p1, p2 = p.rest_pressures()
    assert p1 + p2 == pytest.approx(p.supply_pressure, rel=1e-15)
    assert p.piston_area * p1 == pytest.approx(p.annulus_area * p2, rel=1e-15)
    assert tb.PlantParams().rest_pressures() == (3.0e6, 3.0e6)  # p_s / 2 exactly


def test_open_loop_matches_solve_ivp():
    """A 1 V, 1 Hz open loop from rest against DOP853 at rtol 1e-12, u held over each period."""
    sc = single_rod(duration=0.5, coulomb_friction=0.0)
    res = tb.simulate(sc, "openloop", {"amplitude": 1.0, "frequency": 1.0})
    x = sc.initial_state()[:4]
    for k in range(sc.n_steps):
        u = math.sin(2 * math.pi * k * sc.dt)
        sol = solve_ivp(rhs, (k * sc.dt, (k + 1) * sc.dt), x, args=(u, sc.plant),
                        method="DOP853", rtol=1e-12, atol=SCALE * 1e-12)  # fmt: skip
        x = sol.y[:, -1]
    # RK4's global error at dt = 0.2 ms, measured the same way as the symmetric cylinder's
    np.testing.assert_allclose(res.final_state[0][:4] / SCALE, x / SCALE, atol=1e-6)
    assert abs(x[0]) > 1e-3  # it moved


def test_the_controllers_reduced_model_is_the_derivative_of_the_load_force():
    """x3 = A1 p1 - A2 p2 differentiated along the plant (A1 p1' - A2 p2') is g3 u - f_c - C_t
    f_u of the controllers' model, at random states inside the valid region, in both of its
    forms (exact and the fast kernel's one-division form)."""
    rng = np.random.default_rng(4)
    p = tb.PlantParams(area_ratio=ALPHA)
    rec = p.to_record()
    for _ in range(40):
        x1, x2 = rng.uniform(-4.0, 4.0), rng.uniform(-0.5, 0.5)
        p1, p2 = rng.uniform(0.1e6, 5.9e6, size=2)
        u = rng.uniform(-10.0, 10.0)
        d = plant_rhs(x1, x2, p1, p2, u, 0.0, rec)
        x3_dot = p.piston_area * d[2] - p.annulus_area * d[3]
        for fast in (False, True):
            fc, fu = reduced_model_drift(x1, x2, p1, p2, rec, fast)
            g3 = valve_input_gain(u >= 0.0, x1, p1, p2, rec, fast)
            model = g3 * u - fc - p.leakage * fu
            assert model == pytest.approx(x3_dot, rel=1e-9, abs=1e-9 * abs(fc)), (fast, x1, p1)
    assert load_force(p1, p2, rec) == pytest.approx(p.piston_area * p1 - p.annulus_area * p2)


@pytest.mark.slow  # compiles the lane kernel with the machine's code (about 60 s cold)
def test_the_lane_kernel_gives_the_scalar_kernels_numbers():
    """Exact lanes: the scalar kernel's numbers bit for bit (fast mode: tests/test_machine.py,
    slow)."""
    sc = single_rod(duration=0.5)
    gains = [{"kp": 200.0 * (1 + 0.1 * i)} for i in range(8)]
    scalar = tb.simulate(sc, "pid", gains, mode="scalar").metrics
    exact = tb.simulate(sc, "pid", gains, mode="exact").metrics
    columns = ["rms", "max_abs", "u_rms"]
    np.testing.assert_array_equal(exact[columns].to_numpy(), scalar[columns].to_numpy())


@pytest.mark.parametrize("controller", ["abca", "bsmca"])
def test_a_model_that_knows_the_rod_tracks_better(controller):
    """The model-based laws with the single-rod terms against the same laws believing the
    cylinder symmetrical (x3 = A (p1 - p2): off by (A1 - A2) p2, hundreds of N). Measured over
    3 s of paper-table2 on a 2:1 cylinder: ABCA 2.5e-9 against 2.5e-2 m rms, BSMCA 2.0e-9
    against 9.6e-2 (PID, which has no model, 1.7e-2 either way)."""
    knows = single_rod(duration=3.0)
    symmetric = dataclasses.replace(knows, model=knows.model.replace(area_ratio=1.0))
    rms = [tb.simulate(sc, controller).metrics["rms"].iloc[0] for sc in (knows, symmetric)]
    assert rms[0] < 1e-4 * rms[1], rms


def test_catalogue_keys_give_the_areas():
    sc = parse_scenario({"plant": {"bore_diameter": 0.063, "rod_diameter": 0.036}}, "s", "s")
    assert sc.plant.piston_area == pytest.approx(math.pi / 4 * 0.063**2)
    assert sc.plant.annulus_area == pytest.approx(math.pi / 4 * (0.063**2 - 0.036**2))
    sc = parse_scenario({"plant": {"annulus_area": 1.0e-4}}, "s", "s")
    assert sc.plant.area_ratio == pytest.approx(0.5)
    assert sc.model.area_ratio == pytest.approx(0.5)  # [model] starts from [plant]
    # the piston at x_p = 0 with chamber 2 empty at V02 / A2, not V02 / A1
    with pytest.raises(ScenarioError, match=r"initial.position.*< position < 20 m"):
        parse_scenario({"plant": {"area_ratio": 0.5}, "initial": {"position": 25.0}}, "s", "s")


@pytest.mark.parametrize(
    "plant, key",
    [
        ({"area_ratio": 0.0}, "plant.area_ratio"),
        ({"annulus_area": -1.0e-4}, "plant.annulus_area"),
        ({"bore_diameter": 0.05, "rod_diameter": 0.05}, "plant.bore_diameter"),
        ({"rod_diameter": 0.02}, "plant.rod_diameter"),
        ({"bore_diameter": 0.05, "piston_area": 2e-3}, "plant.bore_diameter"),
        ({"annulus_area": 1e-4, "area_ratio": 0.5}, "plant.annulus_area"),
    ],
)
def test_an_impossible_cylinder_is_one_line_naming_the_file_and_the_key(work, plant, key):
    line = bad_plant_error(work, plant)
    assert "bad.toml" in line and f"'{key}'" in line, line


def test_the_area_ratio_can_be_uncertain(tmp_path):
    path = tmp_path / "spread-rod.toml"
    path.write_text(
        "duration = 0.5\n[plant]\narea_ratio = 0.5\n[uncertainty]\nsamples = 4\nseed = 1\n"
        "[uncertainty.plant]\narea_ratio = { uniform = [0.9, 1.1] }\n"
    )
    sc = tb.load_scenario(path)
    ratios = [sc.draw(i).plant.area_ratio for i in range(4)]
    assert all(0.45 <= r <= 0.55 for r in ratios) and len(set(ratios)) == 4
    assert all(sc.draw(i).model.area_ratio == 0.5 for i in range(4))  # the model is not drawn


@pytest.mark.parametrize("gains", ["abca.toml", "rig/abca.toml"])
def test_the_committed_studies_keep_their_identity(gains):
    """The fields added for the user's machine leave a plant that does not use them as it was:
    the scenario digest in the committed gains files' objective identity (written when they
    were tuned) is what the objective gives today, so their studies resume."""
    path = Path(__file__).parent.parent / "results" / "gains" / gains
    recorded = tomllib.loads(path.read_text())["provenance"]["objective_id"]
    scenarios = tuple(tb.load_scenario(name) for name in recorded["scenarios"])
    assert Objective("abca", scenarios).describe()["scenario_digest"] == recorded["scenario_digest"]
