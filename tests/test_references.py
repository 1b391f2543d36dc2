"""References beyond the sine (steps, motion profile, CSV recording) against independent
solutions: the prefilter as a chain of lags integrated by solve_ivp, the S-curve's limits and
closed-form peak speeds, the kernels against each other; bad files give one line."""

import dataclasses
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import invoke, one_error_line
from scipy.integrate import cumulative_trapezoid, solve_ivp
from test_lanes import assert_same, fast_gain_sets, gain_sets

import tunebench as tb
from tunebench.model.references import (
    CsvReference,
    Move,
    Profile,
    Steps,
    lag_chain_table,
    read_samples,
    reference_table,
)
from tunebench.sim import lanes
from tunebench.sim.batch import Member, pack


def chain_solution(u, breaks, n, w, t_eval, t0, constant=False):
    """The chain of n lags z_i' = w (z_{i-1} - z_i), z_0 = u(t), at rest at u(t0) from t0,
    integrated by solve_ivp (DOP853, rtol 1e-12) from one breakpoint of the input to the next
    (``constant``: u is constant between them, a right-continuous staircase), at ``t_eval``;
    y = z_n and its first three derivatives from the chain: y^(k) = w^k (S - 1)^k z_n with
    S z_i = z_{i-1}."""
    end = t_eval[-1]
    edges = np.unique([t0, *(b for b in breaks if t0 < b < end), end])
    z = np.full(n, u(t0))
    out = np.empty((t_eval.size, 4))
    for a, b in itertools.pairwise(edges):
        level = u(0.5 * (a + b))

        def rhs(t, z, level=level):
            return w * (np.concatenate([[level if constant else u(t)], z[:-1]]) - z)

        inside = (t_eval >= a) & ((t_eval < b) | (b == end))
        sol = solve_ivp(rhs, (a, b), z, method="DOP853", rtol=1e-12, atol=1e-16,
                        dense_output=True)  # fmt: skip
        z = sol.y[:, -1]
        t_in = t_eval[inside]
        if not t_in.size:
            continue
        inputs = np.full(t_in.size, level) if constant else u(t_in)
        chain = np.vstack([inputs, sol.sol(t_in)])  # z_0 .. z_n
        for k in range(4):
            out[inside, k] = w**k * sum(
                math.comb(k, i) * (-1) ** (k - i) * chain[n - i] for i in range(k + 1)
            )
    return out


@pytest.mark.parametrize("order", [3, 4, 8])
def test_steps_closed_form_is_the_lag_chain(order):
    """x_d and three derivatives of the prefiltered staircase at 400 times (between and on
    the steps) against solve_ivp of the chain of n lags, to 1e-10."""
    ref = Steps(times=(0.3, 1.0, 1.05, 2.5), levels=(0.1, -0.05, 0.02, 0.02),
                prefilter_omega=15.0, prefilter_order=order, initial=0.01)  # fmt: skip
    rng = np.random.default_rng(order)
    t = np.sort(np.concatenate([rng.uniform(0.0, 4.0, 396), [0.3, 1.0, 1.05, 2.5]]))
    levels = np.array([ref.initial, *ref.levels])

    def u(s):
        return levels[np.searchsorted(ref.times, s, side="right")]

    expected = chain_solution(u, ref.times, order, ref.prefilter_omega, t, 0.0, constant=True)
    got = ref.evaluate(t)
    for k in range(4):  # to 1e-10 of the terms the chain's derivative sums, w^k 2^k max |z|
        scale = ref.prefilter_omega**k * 2**k * np.abs(levels).max()
        np.testing.assert_allclose(got[:, k], expected[:, k], rtol=0, atol=1e-10 * scale)
    # x_d''' is continuous from n = 4 and jumps by H w^3 at a step for n = 3
    jump = ref.evaluate([0.3, 0.3 - 1e-9])[:, 3]
    assert abs(jump[0] - jump[1]) == pytest.approx(0.09 * 15.0**3 if order == 3 else 0.0,
                                                   abs=1e-3)  # fmt: skip
    assert ref.amplitude == pytest.approx(0.075)  # half of [-0.05, 0.1]


def test_steps_stay_inside_the_levels_and_settle_on_the_last():
    """F's impulse response is positive with unit area: x_d averages the levels it has seen."""
    ref = Steps(times=(0.2, 0.4), levels=(0.1, -0.05), prefilter_omega=30.0)
    x = ref.evaluate(np.linspace(0.0, 5.0, 20001))
    assert x[:, 0].min() >= -0.05 - 1e-15 and x[:, 0].max() <= 0.1
    assert x[-1, 0] == pytest.approx(-0.05, abs=1e-15)
    assert np.abs(x[:, 1]).max() <= ref.peak_speed * 1.5


def profile_grid(ref: Profile, end: float, dt: float = 1e-5):
    t = np.arange(0.0, end, dt)
    return t, ref.evaluate(t)


def test_profile_reaches_every_target_within_its_limits():
    """approach - press - retract: each target exactly, at rest, held over its dwell; |v|,
    |a|, |j| within the move's limits; x_d''' integrates to x_d'', x_d'' to x_d', x_d' to x_d
    (cumulative trapezoid, to the rule's error at the jerk's jumps)."""
    moves = (
        Move(target=0.15, speed=0.3, acceleration=2.0, jerk=40.0, dwell=0.4),
        Move(target=0.17, speed=0.01, acceleration=0.5, jerk=20.0, dwell=0.5),
        Move(target=-0.02, speed=0.5, acceleration=3.0, jerk=60.0),
    )
    ref = Profile(moves=moves, initial=0.0, start=0.25)
    arrivals = ref.arrivals()
    t, x = profile_grid(ref, arrivals[-1] + 0.2)
    for move, arrival in zip(moves, arrivals, strict=True):
        until = arrival + move.dwell if move is not moves[-1] else math.inf  # then held
        held = (t >= arrival) & (t < until)
        assert held.any()
        assert (x[held, 0] == move.target).all() and (x[held, 1:] == 0.0).all()
    assert (x[t < 0.25, 0] == 0.0).all()
    starts = [0.25, *(a + m.dwell for a, m in zip(arrivals[:-1], moves, strict=False))]
    for move, begin, arrival in zip(moves, starts, arrivals, strict=True):
        inside = (t >= begin) & (t < arrival)
        tiny = 1 + 1e-12
        assert np.abs(x[inside, 1]).max() <= move.speed * tiny
        assert np.abs(x[inside, 2]).max() <= move.acceleration * tiny
        assert np.abs(x[inside, 3]).max() <= move.jerk * tiny
    assert np.abs(x[:, 1]).max() == pytest.approx(0.5, rel=1e-3)  # the retract's speed
    dt = t[1] - t[0]
    for k, scale in ((3, 60.0), (2, 3.0), (1, 0.5)):
        integral = x[0, k - 1] + cumulative_trapezoid(x[:, k], t, initial=0.0)
        assert np.abs(integral - x[:, k - 1]).max() <= 20 * scale * dt, k


@pytest.mark.parametrize(
    "distance, v, a, j, peak",
    [
        # a reached, v reached: v
        (0.2, 0.3, 2.0, 40.0, 0.3),
        # a reached, v not: v_p^2 / a + v_p a / j = D
        (0.05, 0.3, 2.0, 40.0, 1.0 * (-2.0 / 40.0 + math.sqrt((2.0 / 40.0) ** 2 + 4 * 0.05 / 2.0))),
        # neither: D = 2 j t_j^3, v_p = j t_j^2
        (1e-4, 0.3, 2.0, 40.0, 40.0 * (1e-4 / 80.0) ** (2 / 3)),
        # v reached, a not (v < a^2 / j): a_p = sqrt(v j)
        (0.2, 0.05, 2.0, 40.0, 0.05),
    ],
)
def test_short_moves_take_the_reduced_s_curves(distance, v, a, j, peak):
    """The peak speed of each reduced case against its closed form (brentq finds it in the
    code), the peak acceleration min(a, sqrt(v_p j)), and the target reached."""
    ref = Profile(moves=(Move(target=distance, speed=v, acceleration=a, jerk=j),))
    (arrival,) = ref.arrivals()
    _, x = profile_grid(ref, arrival + 0.01, dt=arrival / 200_000)
    assert ref.peak_speed == pytest.approx(peak, rel=1e-12)
    assert np.abs(x[:, 1]).max() == pytest.approx(peak, rel=1e-6)
    a_peak = min(a, math.sqrt(peak * j))  # reached at t = a_peak / j
    assert np.abs(x[:, 2]).max() <= a_peak * (1 + 1e-12)
    assert ref.evaluate([a_peak / j])[0, 2] == pytest.approx(a_peak, rel=1e-12)
    assert x[-1, 0] == distance
    if peak == v == 0.3:  # the whole S-curve: T = D / v + v / a + a / j
        assert arrival == pytest.approx(distance / v + v / a + a / j, rel=1e-14)


@pytest.mark.parametrize("distance, peak", [(0.2, 0.3), (0.02, math.sqrt(0.02 * 2.0))])
def test_a_move_without_jerk_is_a_trapezoid(distance, peak):
    """No jerk key: the acceleration jumps between 0 and +-a, x_d''' = 0 (a triangle when v
    is not reached: v_p = sqrt(D a))."""
    ref = Profile(moves=(Move(target=-distance, speed=0.3, acceleration=2.0),), initial=0.0)
    (arrival,) = ref.arrivals()
    _, x = profile_grid(ref, arrival + 0.01)
    assert (x[:, 3] == 0.0).all()
    assert set(np.unique(np.abs(x[:, 2]))) <= {0.0, 2.0}
    assert np.abs(x[:, 1]).max() == pytest.approx(peak, rel=1e-4)
    assert x[-1, 0] == -distance


def write_csv(folder: Path, rows: list[str], name: str = "rec.csv") -> Path:
    path = folder / name
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("first", [0.1, -0.2])
def test_csv_through_the_prefilter_is_the_lag_chain(tmp_path, first):
    """The linear interpolation of samples off the grid (one before t = 0, or the first
    after it: the first position until then) through F, on the grid, against solve_ivp of
    the chain driven by np.interp, x_d and three derivatives."""
    times = (first, 0.3333, 0.71, 0.7101, 1.2, 1.9)
    pos = (0.02, 0.06, 0.06, 0.08, -0.01, 0.0)
    rows = [f"{k},{t!r},{p!r}" for k, (t, p) in enumerate(zip(times, pos, strict=True))]
    path = write_csv(tmp_path, ["step,time [s],position [m]", *rows])
    got_times, got_pos = read_samples(path)
    assert (got_times, got_pos) == (times, pos)
    ref = CsvReference(str(path), times, pos, prefilter_omega=25.0, prefilter_order=4)
    dt, n_steps = 2e-4, 12_500
    table = lag_chain_table(ref, dt, n_steps)
    assert table.shape == (n_steps + 1, 4)
    grid = np.arange(n_steps + 1) * dt
    pick = np.sort(np.random.default_rng(3).choice(n_steps + 1, 300, replace=False))

    def u(s):
        return np.interp(s, times, pos)

    expected = chain_solution(u, times, 4, 25.0, grid[pick], min(0.0, first))
    for k in range(4):  # to 1e-10 of the terms the chain's derivative sums, w^k 2^k max |z|
        scale = 25.0**k * 2**k * 0.08
        np.testing.assert_allclose(table[pick, k], expected[:, k], rtol=0, atol=1e-10 * scale)
    assert table[-1, 0] == pytest.approx(0.0, abs=1e-6)  # settled on the last position


# --- both kernels -----------------------------------------------------------------------------
STEPS = """
duration = {duration}
[reference]
kind = "steps"
times = [0.1, 0.6]
levels = [0.02, -0.01]
prefilter_omega = 20.0
"""
PROFILE = """
duration = 1.0
[reference]
kind = "profile"
start = 0.05
[[reference.move]]
target = 0.03
speed = 0.1
acceleration = 1.0
jerk = 30.0
dwell = 0.1
[[reference.move]]
target = 0.0
speed = 0.15
acceleration = 1.0
"""
CSV = """
duration = 1.0
[reference]
kind = "csv"
file = "rec.csv"
prefilter_omega = 30.0
prefilter_order = 5
"""


def scenarios(folder: Path) -> list[tb.Scenario]:
    write_csv(folder, ["time,position", "0,0", "0.2,0.02", "0.5,0.02", "0.8,-0.01"])
    out = []
    for name, text in (("steps", STEPS.format(duration=1.0)), ("profile", PROFILE),
                       ("csv", CSV)):  # fmt: skip
        (folder / f"{name}.toml").write_text(text)
        out.append(tb.load_scenario(folder / f"{name}.toml"))
    return out


@pytest.mark.parametrize("controller", ["abca", "pid"])
def test_exact_mode_is_the_scalar_kernel_bit_for_bit_on_tabulated_references(tmp_path, controller):
    """Six gain sets on each of a steps, a profile and a CSV scenario (three tables, blocks of
    8 lanes, and a member alone) traced: exact mode is the scalar kernel bit for bit, and its
    x_d is the table's."""
    scs = scenarios(tmp_path)
    members = [tb.Member(sc, controller, g) for sc in scs for g in gain_sets(controller)]
    members.append(tb.Member(scs[0], controller, gain_sets(controller)[1]))
    lane = tb.simulate_batch(members, trace=True, trace_every=7)
    scalar = tb.simulate_batch(members, trace=True, trace_every=7, mode="scalar")
    assert_same(lane, scalar)
    assert not lane.metrics.diverged.any()
    for k, sc in enumerate(scs):
        table = reference_table(sc.reference, sc.dt, sc.n_steps)
        rows = lane.trace_rows[6 * k]
        assert np.array_equal(lane.trace[6 * k, :rows, 1], table[: 7 * rows : 7, 0])


@pytest.mark.parametrize("controller", ["abca", "pid"])
def test_fast_mode_is_close_to_exact_on_tabulated_references(tmp_path, controller):
    """A full block of W_FAST lanes per scenario: within 1e-9 relative of the scalar kernel."""
    scs = scenarios(tmp_path)
    gains = fast_gain_sets(controller, lanes.W_FAST)
    members = [tb.Member(sc, controller, g) for sc in scs for g in gains]
    exact = tb.simulate_batch(members, mode="scalar").metrics
    fast = tb.simulate_batch(members, mode="fast").metrics
    for key in ("rms", "max_abs", "u_rms", "u_max_abs"):
        np.testing.assert_allclose(fast[key], exact[key], rtol=1e-9, atol=0, err_msg=key)


def test_pid_tracking_slow_steps_ends_on_the_last_level(tmp_path):
    """PID (the paper's gains) under a staircase slow for its loop ends within 0.1 mm of the
    last level, and of the prefiltered x_d; the same loop under the level's negative does not."""
    path = tmp_path / "slow.toml"
    path.write_text(STEPS.format(duration=3.0).replace("prefilter_omega = 20.0",
                                                       "prefilter_omega = 5.0"))  # fmt: skip
    sc = tb.load_scenario(path)
    result = tb.simulate(sc, "pid", trace=True)
    assert abs(result.final_state[0, 0] - -0.01) < 1e-4
    assert result.metrics.loc[0, "max_abs"] < 0.01
    away = dataclasses.replace(sc.reference, levels=(0.02, 0.01))
    other = dataclasses.replace(sc, reference=away)
    assert abs(tb.simulate(other, "pid").final_state[0, 0] - -0.01) > 0.01


def test_one_table_per_scenario_shared_by_its_members_and_kept_by_take(tmp_path):
    """Members of one scenario point into one table (4 floats a step); the sine gets -1 and
    the analytic x_d; Packed.take keeps the tables whole."""
    steps, profile, _ = scenarios(tmp_path)
    sine = tb.load_scenario("paper-table2")
    members = [Member(sc, "pid") for sc in (steps, sine, profile, steps, profile)]
    p = pack(members)
    assert p.ref[:, 3].tolist() == [0.0, -1.0, 1.0, 0.0, 1.0]
    assert p.ref[1, :3].tolist() == [0.2, 2.0, 0.01]
    assert p.ref_table.shape == (2, steps.n_steps + 1, 4)
    assert np.array_equal(p.ref_table[1], reference_table(profile.reference, 2e-4, 5000))
    part = p.take(np.array([2, 4]))
    assert part.ref_table is p.ref_table and part.ref[:, 3].tolist() == [1.0, 1.0]


# --- the scenario file -----------------------------------------------------------------------
def test_the_keys_of_every_kind_load(tmp_path):
    steps, profile, csv_ref = (sc.reference for sc in scenarios(tmp_path))
    assert steps == Steps((0.1, 0.6), (0.02, -0.01), 20.0, 4, 0.0)
    assert profile.moves[1] == Move(0.0, 0.15, 1.0) and math.isinf(profile.moves[1].jerk)
    assert profile.start == 0.05 and profile.amplitude == 0.015
    assert csv_ref.file == str(tmp_path / "rec.csv") and csv_ref.prefilter_order == 5
    assert csv_ref.times == (0.0, 0.2, 0.5, 0.8)
    assert tb.load_scenario("paper-table2").reference.kind == "sine"


def test_the_scenarios_command_lists_the_reference(work):
    (work / "scenarios").mkdir()
    (work / "scenarios" / "stairs.toml").write_text(STEPS.format(duration=1.0))
    result = invoke("scenarios", "-f", "json")
    assert result.exit_code == 0, result.stderr
    rows = {r["name"]: r for r in json.loads(result.stdout)}
    assert rows["stairs"]["reference"] == (
        "steps to 0.02, -0.01 m at 0.1, 0.6 s (prefilter 4 x 20 rad/s)"
    )
    assert rows["paper-table2"]["reference"].startswith("sine 0.2 m 2 rad/s")


REF = '[reference]\nkind = "steps"\nprefilter_omega = 20.0\n'
MOVE = '[reference]\nkind = "profile"\n[[reference.move]]\ntarget = 0.1\n'
CSV_REF = '[reference]\nkind = "csv"\nprefilter_omega = 20.0\nfile = "{file}"\n'
BAD = {
    "unknown kind": ('[reference]\nkind = "square"\n', "'reference.kind' must be one of"),
    "key of another kind": ("[reference]\ntimes = [1.0]\n", "unknown key 'reference.times'"),
    "times not increasing": (
        REF + "times = [1.0, 0.5]\nlevels = [0.1, 0.0]\n",
        "'reference.times' must be >= 0 and strictly increasing",
    ),
    "times not an array": (REF + "times = 1.0\nlevels = [0.1]\n", "'reference.times' must be an"),
    "a time not a number": (
        REF + 'times = [1.0, "x"]\nlevels = [0.1, 0.2]\n',
        "'reference.times[1]' must be a number",
    ),
    "levels mismatch": (
        REF + "times = [0.5, 1.0]\nlevels = [0.1]\n",
        "'reference.levels' must have one level per time",
    ),
    "no levels": (REF + "times = [0.5]\n", "'reference.levels' is needed by kind 'steps'"),
    "order too low": (
        REF + "times = [0.5]\nlevels = [0.1]\nprefilter_order = 2\n",
        "'reference.prefilter_order' must be an integer in 3..8",
    ),
    "order too high": (
        REF + "times = [0.5]\nlevels = [0.1]\nprefilter_order = 9\n",
        "'reference.prefilter_order' must be an integer in 3..8",
    ),
    "omega": (
        REF.replace("20.0", "0.0") + "times = [0.5]\nlevels = [0.1]\n",
        "'reference.prefilter_omega' must be > 0",
    ),
    "speed": (MOVE + "speed = 0.0\nacceleration = 1.0\n", "'reference.move[0].speed' must be > 0"),
    "acceleration": (
        MOVE + "speed = 0.1\nacceleration = -1.0\n",
        "'reference.move[0].acceleration' must be > 0",
    ),
    "jerk": (
        MOVE + "speed = 0.1\nacceleration = 1.0\njerk = 0.0\n",
        "'reference.move[0].jerk' must be > 0",
    ),
    "no speed": (MOVE + "acceleration = 1.0\n", "'reference.move[0].speed' is needed"),
    "no moves": ('[reference]\nkind = "profile"\n', "'reference.move' is needed"),
    "bad move key": (
        MOVE + "speed = 0.1\nacceleration = 1.0\nvelocity = 1.0\n",
        "unknown key 'reference.move[0].velocity'",
    ),
    "too slow": (
        MOVE + "speed = 0.01\nacceleration = 1.0\n",
        "'reference.move[0].target': the profile cannot reach its target in its time",
    ),
    "csv missing": (CSV_REF.format(file="none.csv"), "'reference.file': none.csv: no such file"),
    "csv column": (CSV_REF.format(file="nocol.csv"), "no column 'position'"),
    "csv time": (CSV_REF.format(file="back.csv"), "column 'time' must be strictly increasing"),
    "csv cell": (CSV_REF.format(file="cell.csv"), "cell.csv: row 3, column 'position': not a"),
    "csv unit": (CSV_REF.format(file="mm.csv"), "column 'position' must be in [m], got [mm]"),
}
CSV_FILES = {
    "nocol.csv": "time,pos\n0,0\n",
    "back.csv": "time,position\n0,0\n1,0.1\n1,0.2\n",
    "cell.csv": "time,position\n0,0\n1,abc\n",
    "mm.csv": "time,position [mm]\n0,0\n",
}


@pytest.mark.parametrize("case", BAD)
def test_a_bad_reference_is_one_line_naming_file_and_key(work, case):
    """``tunebench simulate pid`` on a bad [reference] (or its CSV file) exits 2 with one
    line naming the scenario file and the key."""
    text, message = BAD[case]
    for name, content in CSV_FILES.items():
        (work / name).write_text(content)
    (work / "bad.toml").write_text("duration = 0.5\n" + text)
    result = invoke("simulate", "pid", "-s", "bad.toml")
    assert result.exit_code == 2, result.stderr
    line = one_error_line(result.stderr)
    assert "bad.toml" in line and message in line, line
