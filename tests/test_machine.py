"""The machine around the cylinder: end stops, a press-fit contact, a spring, cavitation
(docs/modelling.md, "The machine's loads" and "Cavitation")."""

import math

import numpy as np
import pytest
from conftest import bad_plant_error, invoke, one_error_line

import tunebench as tb
from tunebench.model.plant import load_force, machine_load
from tunebench.model.scenario import parse_scenario


def scenario(duration: float = 2.0, initial: dict | None = None, **plant: float) -> tb.Scenario:
    data = {"duration": duration, "plant": {"coulomb_friction": 0.0, **plant}}
    if initial:
        data["initial"] = initial
    return parse_scenario(data, "machine.toml", "machine")


def settle(sc: tb.Scenario, volts: float) -> np.ndarray:
    """The state after a constant valve input of ``volts`` for the scenario's duration."""
    return tb.simulate(sc, "openloop", {"offset": volts}).final_state[0]


def test_the_paper_plant_has_no_machine_load():
    p = tb.PlantParams().to_record()
    for x1, x2 in ((0.0, 0.0), (5.0, 1.0), (-9.0, -3.0)):
        assert machine_load(x1, x2, p) == 0.0


def test_an_end_stop_holds_the_piston_where_the_hydraulic_force_balances_its_spring():
    """Driven into the upper stop at a constant 1 V, the piston comes to rest beyond it where
    the stop balances the hydraulic force F = A1 p1 - A2 p2: F = k d + (c + B) v, d the
    penetration. (It creeps at 0.3 um/s after 3 s, as the leakage settles the pressures; the
    damping term is then 6e-3 N of 712 N.)"""
    sc = scenario(duration=3.0, stop_max=0.05, stop_stiffness=1.0e7, stop_damping=2.0e4)
    x = settle(sc, 1.0)
    force = load_force(x[2], x[3], sc.plant.to_record())
    assert abs(x[1]) < 1e-6
    assert force > 500.0  # the valve pushes: the pressures have built up
    damping = 2.0e4 + sc.plant.viscous_damping
    assert force == pytest.approx(1.0e7 * (x[0] - 0.05) + damping * x[1], rel=1e-7)


def test_an_end_stop_pushes_and_never_pulls():
    p = tb.PlantParams(stop_min=-0.1, stop_max=0.1, stop_stiffness=1e7, stop_damping=1e5)
    rec = p.to_record()
    assert machine_load(0.101, 0.0, rec) == pytest.approx(-1e7 * 0.001)  # spring pushes back
    assert machine_load(0.101, 1.0, rec) == pytest.approx(-1e7 * 0.001 - 1e5)  # and damps
    assert machine_load(0.101, -1.0, rec) == 0.0  # leaving fast: no pull
    assert machine_load(-0.101, 0.0, rec) == pytest.approx(1e7 * 0.001)
    assert machine_load(0.0, 5.0, rec) == 0.0


def test_a_press_fit_contact_and_a_spring_balance_the_hydraulic_force():
    """Against a contact (stiffness k_c from x_c, preload F_0) and a spring k to ground, the
    piston rests where A1 p1 - A2 p2 = k_c (x - x_c) + F_0 + k x (damped: B = 1e4 N s/m makes
    the contact's 8 Hz mode settle within the 3 s)."""
    plant = {"contact_position": 0.02, "contact_stiffness": 2.0e5, "contact_preload": 300.0,
             "spring_stiffness": 1.0e3, "viscous_damping": 1.0e4}  # fmt: skip
    sc = scenario(duration=3.0, **plant)
    x = settle(sc, 0.5)
    force = load_force(x[2], x[3], sc.plant.to_record())
    assert abs(x[1]) < 1e-4 and x[0] > 0.02  # creeping as the leakage settles the pressures
    expected = 2.0e5 * (x[0] - 0.02) + 300.0 + 1.0e3 * x[0] + 1.0e4 * x[1]
    # within 1.4e-5: the rest is the creeping load's inertia, m a = 6e-3 N of the 439 N
    assert force == pytest.approx(expected, rel=1e-4)


def test_cavitation_holds_a_chamber_at_the_vapour_pressure():
    """The piston coasting at 1 m/s into a closed valve, both chambers at 0.5 MPa: chamber 1
    expands and its pressure falls. Without a floor it falls to -0.9 MPa (the oil "pulls" the
    load to a stop); with p_v = 0 it stays at p_v or above, and the piston coasts further."""
    coast = {"velocity": 1.0, "pressure_1": 0.5e6, "pressure_2": 0.5e6}
    free = tb.simulate(scenario(0.2, coast), "openloop", trace=True, trace_every=1)
    held = tb.simulate(scenario(0.2, coast, vapour_pressure=0.0, cavitation_band=5.0e4),
                       "openloop", trace=True, trace_every=1)  # fmt: skip
    p1_free = free.trace_frame(0)["p1"].to_numpy()
    p1_held = held.trace_frame(0)["p1"].to_numpy()
    assert p1_free.min() < -0.5e6
    assert p1_held.min() >= 0.0 and p1_held.min() < 5.0e4  # it reached the band
    assert held.trace_frame(0)["x_p"].max() > free.trace_frame(0)["x_p"].max()


@pytest.mark.parametrize(
    "plant, key, words",
    [
        ({"stop_max": 20.0}, "plant.stop_max", "inside the cylinder"),
        ({"stop_min": -20.0}, "plant.stop_min", "inside the cylinder"),
        ({"stop_min": 0.1, "stop_max": -0.1}, "plant.stop_min", "must be < stop_max"),
        ({"stop_max": 0.1, "stop_stiffness": 1e13}, "plant.stop_stiffness", "too stiff"),
        ({"stop_max": 0.1, "stop_damping": 1e7}, "plant.stop_damping", "too strong"),
        ({"contact_position": 0.1, "contact_stiffness": 1e13}, "plant.contact_stiffness",
         "too stiff"),
        ({"contact_preload": -1.0}, "plant.contact_preload", ">= 0"),
        ({"cavitation_band": 0.0}, "plant.cavitation_band", "> 0"),
        ({"stop_max": 0.1, "stop_min": -0.1, "spring_stiffness": -1.0}, "plant.spring_stiffness",
         ">= 0"),
    ],
)  # fmt: skip
def test_an_impossible_machine_is_one_line_naming_the_file_and_the_key(work, plant, key, words):
    line = bad_plant_error(work, plant)
    assert "bad.toml" in line and f"'{key}'" in line and words in line, line


def test_the_start_must_be_between_the_stops(work):
    (work / "bad.toml").write_text(
        "duration = 0.5\n[plant]\nstop_max = 0.1\n[initial]\nposition = 0.2\n"
    )
    line = one_error_line(invoke("simulate", "pid", "-s", "bad.toml").stderr)
    assert "'initial.position'" in line and "between the end stops" in line, line


@pytest.mark.slow  # compiles the lane kernel with the machine's code (about 60 s cold)
def test_the_lane_kernel_gives_the_scalar_kernels_numbers_against_a_stop():
    """A batch of 8 pushed into a stop, a contact and the vapour floor: exact lanes bit for bit
    the scalar kernel."""
    runs = {
        m: tb.simulate(_everything(), "pid", EIGHT, mode=m).metrics for m in ("scalar", "exact")
    }
    np.testing.assert_array_equal(runs["exact"][COLS].to_numpy(), runs["scalar"][COLS].to_numpy())
    assert math.isfinite(runs["scalar"]["rms"].max())


@pytest.mark.slow
def test_fast_mode_is_within_1e9_of_the_scalar_kernel_beyond_the_papers_plant():
    """Fast mode with everything the paper's plant lacks (a single-rod cylinder, an overlapped
    valve with a stroke limit, a stop, a contact, the vapour floor): within 1e-9 relative of
    the scalar kernel. Slow: it compiles the fast kernel with that code (the default run compiles
    no kernel with it)."""
    fast = tb.simulate(_everything(), "pid", EIGHT, mode="fast").metrics
    scalar = tb.simulate(_everything(), "pid", EIGHT, mode="scalar").metrics
    np.testing.assert_allclose(fast[COLS].to_numpy(), scalar[COLS].to_numpy(), rtol=1e-9)


EIGHT = [{"kp": 200.0 * (1 + 0.1 * i)} for i in range(8)]
COLS = ["rms", "max_abs", "u_rms"]


def _everything() -> tb.Scenario:
    return scenario(
        0.5, stop_max=0.01, stop_stiffness=1e7, stop_damping=1e4, vapour_pressure=0.0,
        contact_position=0.005, contact_stiffness=1e5, area_ratio=0.6, lap_pa=2e-6,
        lap_bt=1e-6, spool_limit=3e-4,
    )  # fmt: skip
