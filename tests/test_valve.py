"""The 4/3 valve edge by edge (tunebench/model/valve.py) against Hopsan's own validation trace.

Hopsan's ``Hydraulic43ValveTest``: an underlapped valve (every lap -0.1 mm: all four edges open
near centre) between four fixed pressures, P = 20 MPa, T = 0.1 MPa, A = B = 10 MPa, its spool
demand a ramp from -1 mm to +1 mm over 1 s through Hopsan's second-order spool (omega 1000
rad/s, delta 1, bilinear transform at dt = 1 ms, reproduced below as Hopsan writes it). The
flows at A, B, P and T must agree within Hopsan's own tolerance, |1 - ours/theirs| <= 1 %
at every sample (samples with |theirs| < 1e-10 skipped, as Hopsan's check does).
"""

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import bad_plant_error

import tunebench as tb
from tunebench.model.plant import plant_rhs
from tunebench.model.scenario import parse_scenario
from tunebench.model.valve import edge_root, flow_gain_from_rating, valve_flows

DATA = Path(__file__).parent / "data"
CQ, RHO, D = 0.67, 890.0, 0.01  # the test model's valve: discharge coefficient, oil, spool d
LAP = -1e-4  # m, every edge
P_P, P_T, P_A, P_B = 2e7, 1e5, 1e7, 1e7


def _hopsan_spool(dt: float, n: int) -> np.ndarray:
    """x_v at steps 1..n: HopsanCore's SecondOrderTransferFunction (bilinear) of the ramp."""
    omega, delta = 1000.0, 1.0
    num, den = (1.0, 0.0, 0.0), (1.0, 2.0 * delta / omega, 1.0 / omega**2)
    cu = [num[0] * dt**2 + 2 * num[1] * dt + 4 * num[2], 2 * num[0] * dt**2 - 8 * num[2],
          num[0] * dt**2 - 2 * num[1] * dt + 4 * num[2]]  # fmt: skip
    cy = [den[0] * dt**2 + 2 * den[1] * dt + 4 * den[2], 2 * den[0] * dt**2 - 8 * den[2],
          den[0] * dt**2 - 2 * den[1] * dt + 4 * den[2]]  # fmt: skip
    u1 = u2 = y1 = y2 = -1e-3  # the model's start value
    out = np.empty(n)
    for k in range(1, n + 1):
        u = -1e-3 + 2e-3 * min(k * dt, 1.0)
        y = (cu[0] * u + cu[1] * u1 + cu[2] * u2 - cy[1] * y1 - cy[2] * y2) / cy[0]
        u2, u1, y2, y1 = u1, u, y1, y
        out[k - 1] = y
    return out


def test_the_valve_agrees_with_hopsans_43_valve_trace_within_its_one_percent():
    ref = np.genfromtxt(DATA / "hopsan_Hydraulic43ValveTest.csv", delimiter=",", names=True,
                        skip_header=1)  # fmt: skip
    dt = 1e-3
    g = CQ * math.pi * D * math.sqrt(2.0 / RHO)  # per metre of spool travel
    xv = _hopsan_spool(dt, 1000)
    ours = np.array([valve_flows(x, P_P, P_T, P_A, P_B, g, LAP, LAP, LAP, LAP, 0.0) for x in xv])
    # A Hopsan sensor logs at step k what the valve wrote at step k - 1; rows 0 and 1 hold start
    # values. Hopsan's P flow is into the valve (negative), ours drawn from the supply.
    k = np.rint(ref["time_s"] / dt).astype(int)[2:]
    theirs = {"q_A_m3s": 0, "q_B_m3s": 1, "q_P_m3s": 2, "q_T_m3s": 3}
    for column, j in theirs.items():
        sign = -1.0 if column == "q_P_m3s" else 1.0
        r = ref[column][2:]
        s = sign * ours[k - 2, j]
        keep = np.abs(r) >= 1e-10
        worst = np.max(np.abs(1.0 - s[keep] / r[keep]))
        assert worst <= 0.01, f"{column}: |1 - ours/Hopsan| up to {worst:.3g}"
    # the trace crosses the underlap band: all four edges open at centre, each closes by +-0.1 mm
    assert np.count_nonzero(np.abs(xv) < 1e-4) > 50


def test_a_zero_lapped_valve_is_the_papers_orifice_law():
    """Laps 0: Eq. (2)-(4), q1 = g sqrt(p_s - p1) u for u >= 0, g sqrt(p1 - p_r) u below."""
    g, p_s, p_r, p1, p2 = 2.3e-8, 6e6, 0.0, 3.5e6, 2.5e6
    for u in (-1.5, -0.2, 0.0, 0.3, 2.0):
        q_a, q_b, q_p, q_t = valve_flows(u, p_s, p_r, p1, p2, g, 0.0, 0.0, 0.0, 0.0, 0.0)
        if u >= 0.0:
            assert q_a == pytest.approx(g * math.sqrt(p_s - p1) * u, abs=1e-18)
            assert q_b == pytest.approx(-g * math.sqrt(p2 - p_r) * u, abs=1e-18)
        else:
            assert q_a == pytest.approx(g * math.sqrt(p1 - p_r) * u, abs=1e-18)
            assert q_b == pytest.approx(-g * math.sqrt(p_s - p2) * u, abs=1e-18)
        assert q_p - q_t == pytest.approx(q_a + q_b, abs=1e-18)  # what goes in comes out


def test_an_overlap_is_a_dead_band():
    g, lap = 2.3e-8, 0.1
    for u in (-0.1, -0.05, 0.0, 0.05, 0.1):
        assert valve_flows(u, 6e6, 0.0, 3e6, 3e6, g, lap, lap, lap, lap, 0.0) == (
            0.0,
            0.0,
            0.0,
            0.0,
        )
    q_a = valve_flows(0.3, 6e6, 0.0, 3e6, 3e6, g, lap, lap, lap, lap, 0.0)[0]
    assert q_a == pytest.approx(g * 0.2 * math.sqrt(3e6))


def test_the_regularised_root_is_smooth_and_the_root_far_from_zero():
    dp_t = 1e4
    for dp in (-1e7, -7e4, 7e4, 3e6):
        assert edge_root(dp, dp_t) == pytest.approx(
            math.copysign(math.sqrt(abs(dp)), dp), rel=0.011
        )
    slope = (edge_root(1.0, dp_t) - edge_root(-1.0, dp_t)) / 2.0
    assert slope == pytest.approx(1.0 / math.sqrt(dp_t), rel=1e-6)  # finite at dp = 0
    assert edge_root(-2.5e5, 0.0) == -500.0  # transition 0: the signed root itself


def test_a_data_sheet_rating_gives_the_flow_gain():
    """A valve rated 40 L/min at 35 bar per land (70 bar total) and 10 V passes 40 L/min
    through one fully open land at 35 bar."""
    q_n = 40e-3 / 60.0
    g = flow_gain_from_rating(q_n, 35e5, 10.0, "land")
    assert g * 10.0 * math.sqrt(35e5) == pytest.approx(q_n)
    assert flow_gain_from_rating(q_n, 70e5, 10.0, "total") == pytest.approx(g)
    with pytest.raises(ValueError, match="per 'land' or 'total'"):
        flow_gain_from_rating(q_n, 70e5, 10.0, "both")
    with pytest.raises(ValueError, match="rated_flow must be > 0"):
        flow_gain_from_rating(0.0, 70e5, 10.0)


# --- the valve in the plant -----------------------------------------------------------------


def _plant_flows(u, p1, p2, p):
    """(q1, q2) the plant's valve delivers at spool position u: the plant's chamber equations
    with the piston still and no leakage, so that the flows are the valve's alone."""
    rec = p.replace(leakage=0.0).to_record()
    d = plant_rhs(0.0, 0.0, p1, p2, u, 0.0, rec)
    return d[2] * p.volume_1 / p.bulk_modulus, -d[3] * p.volume_2 / p.bulk_modulus


def test_the_plants_valve_is_the_edge_law_with_overlaps():
    """The plant's flows are valve_flows' (the edge-by-edge law checked against Hopsan above)
    for overlapped edges and a stroke limit, at random spools and pressures."""
    p = tb.PlantParams(lap_pa=2e-6, lap_pb=1e-6, lap_at=3e-6, lap_bt=0.5e-6, spool_limit=3e-4)
    k_i, g = p.valve_gain, p.flow_gain
    rng = np.random.default_rng(5)
    for _ in range(300):
        u = rng.uniform(-10.0, 10.0) * rng.choice([1.0, 0.01])  # near centre too
        p1, p2 = rng.uniform(0.0, 6.0e6, size=2)
        v = min(max(u, -p.spool_limit / k_i), p.spool_limit / k_i)
        laps = [lap / k_i for lap in (p.lap_pa, p.lap_pb, p.lap_at, p.lap_bt)]
        q_a, q_b, _, _ = valve_flows(v, p.supply_pressure, p.return_pressure, p1, p2, g, *laps, 0.0)
        q1, q2 = _plant_flows(u, p1, p2, p)
        assert q1 == pytest.approx(q_a, rel=1e-12, abs=1e-18)
        assert q2 == pytest.approx(-q_b, rel=1e-12, abs=1e-18)  # q2: out of chamber 2


def test_a_data_sheet_valve_passes_its_rated_flow():
    """40 L/min at 35 bar per land (70 bar total) at 10 V: the plant's valve, at 10 V across
    one land at 35 bar, passes 40 L/min; quoted in total, the same valve."""
    rated = {"rated_flow": 40.0, "rated_pressure_drop_land": 35.0, "rated_input": 10.0}
    land = parse_scenario({"plant": rated}, "s", "s").plant
    total = parse_scenario(
        {"plant": {"rated_flow": 40.0, "rated_pressure_drop_total": 70.0}}, "s", "s"
    ).plant
    assert total.flow_gain == pytest.approx(land.flow_gain, rel=1e-15)
    p1 = land.supply_pressure - 35e5
    q1, _ = _plant_flows(10.0, p1, 0.0, land)
    assert q1 * 60000.0 == pytest.approx(40.0, rel=1e-12)


@pytest.mark.parametrize(
    "plant, key, words",
    [
        ({"lap_pa": -1e-3, "spool_limit": 5e-4}, "plant.lap_pa", "never close"),
        ({"lap_at": 1e-3, "spool_limit": 5e-4}, "plant.lap_at", "never open"),
        ({"spool_limit": 0.0}, "plant.spool_limit", "> 0"),
        ({"rated_flow": 40.0}, "plant.rated_flow", "needs rated_flow and one of"),
        ({"rated_flow": 40.0, "rated_pressure_drop_land": 35.0, "orifice_gradient": 0.02},
         "plant.rated_flow", "give one"),
        ({"rated_flow": -1.0, "rated_pressure_drop_land": 35.0}, "plant.rated_flow", "> 0"),
    ],
)  # fmt: skip
def test_an_impossible_valve_is_one_line_naming_the_file_and_the_key(work, plant, key, words):
    line = bad_plant_error(work, plant)
    assert "bad.toml" in line and f"'{key}'" in line and words in line, line


@pytest.mark.slow  # compiles the lane kernel with the machine's code (about 60 s cold)
def test_the_lane_kernel_gives_the_scalar_kernels_numbers_with_an_overlapped_valve():
    plant = {"lap_pa": 4e-6, "lap_pb": 4e-6, "lap_at": 4e-6, "lap_bt": 4e-6, "spool_limit": 2e-4}
    sc = parse_scenario({"duration": 0.5, "plant": plant}, "s", "s")
    gains = [{"kp": 200.0 * (1 + 0.1 * i)} for i in range(8)]
    runs = {m: tb.simulate(sc, "pid", gains, mode=m).metrics for m in ("scalar", "exact")}
    cols = ["rms", "max_abs", "u_rms"]
    np.testing.assert_array_equal(runs["exact"][cols].to_numpy(), runs["scalar"][cols].to_numpy())
    # the overlap is a dead band: the loop tracks worse than with the paper's valve
    paper = tb.simulate(parse_scenario({"duration": 0.5}, "s", "s"), "pid", gains[0]).metrics
    assert runs["scalar"]["rms"].iloc[0] > paper["rms"].iloc[0]
