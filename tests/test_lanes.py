"""The lane kernel against the member-per-thread scalar kernel (mode="scalar"), bit for bit."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import tunebench as tb
from tunebench.model.scenario import Sensor
from tunebench.sim import lanes

SCENARIOS = sorted(p.stem for p in (Path(tb.__file__).parents[1] / "scenarios").glob("*.toml"))
# the shipped machines beyond the paper's plant compile the lane kernels with the machine's code
# (about 60 s a controller, cold): in the slow run
SHIPPED = [
    pytest.param(n, marks=pytest.mark.slow) if tb.load_scenario(n).plant.has_machine else n
    for n in SCENARIOS
]
# a perturbed gain set per controller, so that a block holds members with different gains
OTHER = {"abca": {"k1": 350.0, "k3": 70.0}, "bsmca": {"k1": 45.0}, "pid": {"kp": 35.0, "ki": 9.0}}
# Not conftest.SPREAD (the Monte Carlo tests' scenario): for the lanes, a 1.5 V limit (the
# command saturates), noisy and quantised pressure sensors, a spread of spool dampings (not of
# leakage) and 11 samples (blocks of mixed sizes)
SATURATING_SPREAD = """
name = "spread"
duration = 0.6
[[disturbance]]
kind = "sine"
amplitude = 20.0
frequency = 2.0
[actuator]
u_max = 1.5
bandwidth = 100.0
delay = 1
[sensor]
noise_std = 2e-6
seed = 3
velocity = "difference"
velocity_cutoff = 100.0
pressure_noise_std = 5e3
pressure_resolution = 1e3
[uncertainty]
samples = 11
seed = 1
[uncertainty.plant]
mass = { uniform = [0.8, 1.2] }
bulk_modulus = { uniform = [0.6, 1.1] }
[uncertainty.sensor]
noise_std = { uniform = [1e-6, 1e-5] }
[uncertainty.actuator]
bandwidth = { normal = [100.0, 10.0] }
damping = { uniform = [0.5, 0.9] }
delay = { uniform = [0.0, 2.0] }
"""


def assert_same(lane: tb.Result, scalar: tb.Result) -> None:
    """Every metric, the final state, the divergence columns and the trace, bit for bit."""
    cols = [*tb.METRICS, "diverged", "diverged_t", "diverged_reason"]
    for key in cols:
        a, b = lane.metrics[key].to_numpy(), scalar.metrics[key].to_numpy()
        if a.dtype.kind == "f":
            assert a.tobytes() == b.tobytes(), key
        else:
            assert (a == b).all(), key
    assert lane.final_state.tobytes() == scalar.final_state.tobytes()
    assert (lane.trace_rows == scalar.trace_rows).all()
    if scalar.trace is not None:
        assert np.nan_to_num(lane.trace, nan=7.0).tobytes() == (
            np.nan_to_num(scalar.trace, nan=7.0).tobytes()
        )


# four more gain sets per controller: with the two above, 6 members fill a block of 8 lanes
SPREAD_GAINS = {"abca": ("k1", 500.0), "bsmca": ("k1", 30.0), "pid": ("kp", 20.0)}


def gain_sets(ctrl: str) -> list[dict]:
    name, value = SPREAD_GAINS[ctrl]
    return [{}, OTHER[ctrl], *({name: value * f} for f in (0.8, 0.9, 1.1, 1.2))]


@pytest.mark.parametrize("name", SHIPPED)
def test_exact_mode_is_the_scalar_kernel_bit_for_bit_on_every_shipped_scenario(name):
    """Full-length shipped scenarios, every controller, six gain sets each (one block of 8
    lanes, 2 spare), and an open loop (a block of one lane), in one batch."""
    sc = tb.load_scenario(name)
    members = [tb.Member(sc, ctrl, g) for ctrl in tb.PAPER_CONTROLLERS for g in gain_sets(ctrl)]
    members.append(tb.Member(sc, "openloop", {"amplitude": 0.05, "frequency": 2.0}))
    assert_same(tb.simulate_batch(members), tb.simulate_batch(members, mode="scalar"))


@pytest.mark.parametrize("controller", [*tb.PAPER_CONTROLLERS, "openloop"])
def test_monte_carlo_blocks_of_mixed_sizes_with_traces(tmp_path, controller):
    """11 samples (plants, spool bandwidths and dampings, noise levels differ per lane; the
    delay, drawn from 0..2, splits them into blocks) x 2 gain sets, traced, limited to 1.5 V
    (saturating); batch member i is the single run i."""
    path = tmp_path / "spread.toml"
    path.write_text(SATURATING_SPREAD)
    path = str(path)
    gains = [{}, OTHER.get(controller, {"offset": 0.1})]
    lane = tb.simulate(path, controller, gains, trace=True, trace_every=9)
    scalar = tb.simulate(path, controller, gains, trace=True, trace_every=9, mode="scalar")
    assert_same(lane, scalar)
    for i in (0, 5, 17):
        single = tb.simulate_batch([lane.members[i]], trace=True, trace_every=9)
        assert lane.metrics.loc[i, "rms"].tobytes() == single.metrics.loc[0, "rms"].tobytes()
        assert lane.final_state[i].tobytes() == single.final_state[0].tobytes()
        rows = single.trace_rows[0]
        assert np.array_equal(lane.trace[i, :rows], single.trace[0, :rows], equal_nan=True)


def test_a_diverging_member_leaves_its_block_untouched(short):
    """k3 dt = 20 makes ABCA's discrete loop unstable; it shares a block with 6 others."""
    sc = short(duration=1.5)
    gains = [{}, {"k1": 300.0}, {"k3": 1e5}, {"k2": 200.0}, {}, {"k3": 2e5}, {"k1": 600.0}]
    lane = tb.simulate(sc, "abca", gains, trace=True, trace_every=50)
    assert lane.metrics["diverged"].tolist() == [False, False, True, False, False, True, False]
    assert_same(lane, tb.simulate(sc, "abca", gains, trace=True, trace_every=50, mode="scalar"))
    alone = tb.simulate(sc, "abca", [g for g in gains if "k3" not in g])
    kept = lane.metrics[~lane.metrics.diverged].reset_index(drop=True)
    for key in tb.METRICS:
        assert kept[key].to_numpy().tobytes() == alone.metrics[key].to_numpy().tobytes(), key


def test_members_of_different_scenarios_and_controllers_in_one_batch(short):
    """Blocks are formed per (controller, scenario, ...) wherever the members sit."""
    noisy = short("paper-fig3-pulse", duration=0.8, sensor=Sensor(2e-5, 1e-6, 7))
    plain = short(duration=0.8)
    members = [
        tb.Member(plain, "abca"),
        tb.Member(noisy, "pid", {"kp": 30.0}),
        tb.Member(short("rig-step", duration=0.5), "bsmca", {"k1": 60.0}),
        tb.Member(noisy, "abca", {"k1": 300.0}, plant={"mass": 90.0}),
        tb.Member(plain, "abca", {"k2": 250.0}),
        tb.Member(noisy, "pid", {}, plant={"mass": 70.0}),
    ]
    assert_same(
        tb.simulate_batch(members, trace=True, trace_every=11),
        tb.simulate_batch(members, trace=True, trace_every=11, mode="scalar"),
    )


@pytest.mark.parametrize(
    ("size", "wide", "narrow"), [(1, 0, 1), (4, 0, 4), (5, 1, 0), (8, 1, 0), (21, 3, 0), (19, 2, 3)]
)
def test_block_layout_fills_blocks_and_runs_a_small_rest_lane_by_lane(size, wide, narrow):
    layout = dict(lanes.block_layout(["a"] * size + ["b"], 8))
    blocks = layout.get(8, [])
    assert len(blocks) == wide and all(len(b) == 8 for b in blocks)
    assert len(layout[1]) == narrow + 1  # the other group's member runs alone
    members = [m for b in blocks for m in b if m >= 0] + [b[0] for b in layout[1]]
    assert sorted(members) == list(range(size + 1))


def test_an_unknown_mode_is_a_one_line_error(short):
    with pytest.raises(ValueError, match=r"^unknown mode 'quick' \(modes: exact, fast, scalar\)$"):
        tb.simulate(short(duration=0.1), "pid", mode="quick")


def test_a_batch_of_one_is_a_block_of_one():
    sc = dataclasses.replace(tb.load_scenario("rig-table2"), duration=0.4)
    one = tb.simulate(sc, "abca")
    assert_same(one, tb.simulate(sc, "abca", mode="scalar"))


# --- fast mode: vecmath's functions and FMA (their accuracy: tests/test_vecmath.py) ----------
def fast_gain_sets(ctrl: str, n: int) -> list[dict]:
    """n gain sets: gain_sets' six, then the main gain times 0.7 .. 1.3."""
    name, value = SPREAD_GAINS[ctrl]
    more = np.linspace(0.7, 1.3, n - 6)
    return [*gain_sets(ctrl), *({name: value * f} for f in more)][:n]


# Scenarios whose loops amplify round-off, cut to the part before they do: Hopsan's Position
# Servo rings in its valve's overlap dead band after its first overshoot (71 ms), where fast
# mode's last-bit differences grow to 2e-7 of max |e| by 3 s (measured); its first 0.1 s is
# the transient docs/scenarios.md compares with Hopsan
CHAOTIC = {"hopsan-position-servo": 0.1}


@pytest.mark.parametrize("name", SHIPPED)
def test_fast_mode_is_within_1e9_relative_of_exact_on_every_metric(name):
    """A full block of W_FAST lanes per controller, and one member alone (one lane). The mean
    error cancels (BSMCA on rig-table2: 2e-7 m from errors of 7e-6 m), so it is held to 1e-9 of
    the largest error (measured: 9e-13 of it, 3e-9 of itself); every other metric to 1e-9 of
    itself (measured: <= 1.5e-12)."""
    sc = tb.load_scenario(name)
    if name in CHAOTIC:
        sc = dataclasses.replace(sc, duration=CHAOTIC[name])
    members = [
        tb.Member(sc, ctrl, g)
        for ctrl in tb.PAPER_CONTROLLERS
        for g in fast_gain_sets(ctrl, lanes.W_FAST)
    ]
    members.append(tb.Member(sc, "abca", {"k2": 280.0}))
    exact = tb.simulate_batch(members, mode="scalar").metrics
    fast = tb.simulate_batch(members, mode="fast").metrics
    assert not fast.diverged.any()
    for key in tb.METRICS:
        if key == "mean":  # a sum of signed errors that cancels: at the errors' scale
            scale = 1e-9 * exact["max_abs"]
            assert (np.abs(fast[key] - exact[key]) <= scale).all(), key
        else:
            np.testing.assert_allclose(fast[key], exact[key], rtol=1e-9, atol=0, err_msg=key)
    assert (fast[list(tb.METRICS)] != exact[list(tb.METRICS)]).any(axis=None)  # not exact


@pytest.mark.parametrize("controller", tb.PAPER_CONTROLLERS)
def test_fast_mode_member_i_of_a_full_block_is_the_single_run_i_bit_for_bit(controller):
    """W_FAST + 3 members on the rig (spool, delay, noise): a block of W_FAST lanes and three
    members on one lane each, against each member run alone."""
    sc = dataclasses.replace(tb.load_scenario("rig-step"), duration=0.5)
    gains = fast_gain_sets(controller, lanes.W_FAST + 3)
    batch = tb.simulate(sc, controller, gains, samples=0, mode="fast")
    for i in (0, 5, lanes.W_FAST - 1, lanes.W_FAST, lanes.W_FAST + 2):
        single = tb.simulate_batch([batch.members[i]], mode="fast")
        for key in tb.METRICS:
            assert batch.metrics.loc[i, key].tobytes() == single.metrics.loc[0, key].tobytes()
        assert batch.final_state[i].tobytes() == single.final_state[0].tobytes()


@pytest.mark.parametrize("controller", tb.PAPER_CONTROLLERS)
def test_fast_mode_member_i_is_the_single_run_i_bit_for_bit(tmp_path, controller):
    """A Monte Carlo batch (its members in blocks by delay and valve) against each member
    run alone (1 lane)."""
    path = tmp_path / "spread.toml"
    path.write_text(SATURATING_SPREAD)
    batch = tb.simulate(str(path), controller, [{}, OTHER[controller]], mode="fast")
    for i in range(len(batch.members)):
        single = tb.simulate_batch([batch.members[i]], mode="fast")
        for key in tb.METRICS:
            assert batch.metrics.loc[i, key].tobytes() == single.metrics.loc[0, key].tobytes()
        assert batch.final_state[i].tobytes() == single.final_state[0].tobytes()


@pytest.mark.parametrize("mode", ["exact", "fast"])
@pytest.mark.parametrize("controller", ["abca", "bsmca"])
def test_stage_0_reuses_the_models_friction_shape_only_where_it_is_the_same_number(
    mode, controller
):
    """ABCA and BSMCA compute the model's S_f(y2); on a paper scenario (sensors that read the
    true state) a block whose lanes all have the model's friction slope reads it in stage 0
    instead of computing S_f(x2) again (lanes._same_friction). A block with one lane of
    another slope computes its own. Every member is its single run (which reuses when its
    slope is the model's) bit for bit, and in exact mode the scalar kernel's numbers."""
    sc = dataclasses.replace(tb.load_scenario("paper-table2"), duration=0.3)
    n = lanes.W_FAST if mode == "fast" else lanes.W_EXACT
    gains = fast_gain_sets(controller, 2 * n)
    slope = sc.model.friction_slope
    members = [
        tb.Member(sc, controller, g, plant={"friction_slope": 0.5 * slope} if i == 3 else {})
        for i, g in enumerate(gains)
    ]  # block 0: lane 3 has its own slope; block 1: every lane the model's
    batch = tb.simulate_batch(members, mode=mode)
    assert batch.metrics["rms"].notna().all() and not batch.metrics["diverged"].any()
    for i in (0, 3, n - 1, n, 2 * n - 1):
        single = tb.simulate_batch([members[i]], mode=mode)
        for key in tb.METRICS:
            assert batch.metrics.loc[i, key].tobytes() == single.metrics.loc[0, key].tobytes()
        assert batch.final_state[i].tobytes() == single.final_state[0].tobytes()
    if mode == "exact":
        assert_same(batch, tb.simulate_batch(members, mode="scalar"))
    # the lane with half the slope is another closed loop than with the model's
    own = tb.simulate_batch([dataclasses.replace(members[3], plant={})], mode=mode)
    assert own.metrics.loc[0, "rms"] != batch.metrics.loc[3, "rms"]


def test_a_lone_member_builds_signal_tables_only_up_to_its_last_step(monkeypatch):
    """A batch of one runs in one chunk of millions of steps; the driver's windows of shared
    signals stop at the blocks' last step (they once ran to the chunk's end: 1 s a loop)."""
    calls = []
    real = lanes.signal_table

    def counted(ref, ref_table, dist, dt, c, n0, out):
        calls.append(n0)
        real(ref, ref_table, dist, dt, c, n0, out)

    monkeypatch.setattr(lanes, "signal_table", counted)
    sc = dataclasses.replace(tb.load_scenario("paper-table2"), duration=2.0)  # 10,000 steps
    tb.simulate(sc, "pid", mode="fast")
    assert calls == list(range(0, 10_000, lanes.SIGNAL_WINDOW))


@pytest.mark.parametrize(
    "sensor, true",
    [
        (Sensor(), True),
        (Sensor(noise_std=1e-6), False),
        (Sensor(resolution=1e-6), False),
        (Sensor(velocity="difference"), False),
        (Sensor(pressure_noise_std=1e3), False),
        (Sensor(pressure_resolution=1e3), False),
    ],
)
def test_sensors_that_read_the_true_state_measure_it_unchanged(sensor, true):
    """The lane kernel copies the state for blocks whose sensors read it as it is
    (sensors.reads_true_state); for those, measure returns the state and leaves the velocity
    estimator alone, at every step; any noise, resolution or estimate makes it False."""
    from tunebench.model.sensors import measure, reads_true_state

    row = sensor.as_array(2e-4)
    assert reads_true_state(row) is true
    if true:
        rng = np.random.default_rng(1)
        seeds = sensor.stream_seeds()
        for n in range(5):
            x = rng.normal(size=6) * np.array([0.1, 0.5, 1e6, 1e6, 1e-3, 1.0])
            vel = np.array([0.3, -0.7])
            y = measure(n, x, row, seeds, 2e-4, vel)
            assert y == tuple(x[:4]) and vel.tolist() == [0.3, -0.7]
