"""Identification against records of known plants: tunebench's own replay of an open-loop
multisine with plant parameters different from the base scenario's, plus Gaussian sensor noise
drawn here (numpy, its own seed); and the record reader's one-line errors."""

import dataclasses
import math
import tomllib

import numpy as np
import pytest

import tunebench as tb
from tunebench.identification import IdentifyError, Record, identify, read_record
from tunebench.identification.estimate import replay_scenario, search_delay, shortest_record
from tunebench.identification.experiment import _TAPS, input_signal, prbs, write_record

TRUE = {"mass": 100.0, "viscous_damping": 120.0, "bulk_modulus": 1.2e8, "valve_gain": 4.4e-5}
SIGMA_X, SIGMA_P = 2e-6, 2e4  # m, Pa: the sensors' noise
DURATION, AMPLITUDE = 2.0, 1.0  # s, V: the multisine (0.5 .. 20 Hz); x stays within 5 cm


@pytest.fixture(scope="module")
def base():
    """The paper's plant without its disturbance: the identification's starting point."""
    return dataclasses.replace(tb.load_scenario("paper-table2"), disturbances=())


@pytest.fixture(scope="module")
def clean(base):
    """The TRUE plant's response to the multisine: (t, u, x, p1, p2) without noise."""
    t, u = input_signal("multisine", DURATION, base.dt, AMPLITUDE)
    sc = replay_scenario(base, Record(t, u, np.zeros_like(t)))
    res = tb.simulate_batch([tb.Member(sc, "replay", plant=TRUE)], trace=True, trace_every=1)
    tr = res.trace[0, : res.trace_rows[0]]
    cols = [tb.TRACE_COLUMNS.index(c) for c in ("x_p", "p1", "p2")]
    assert tr.shape[0] == t.size
    return (t, u, *(tr[:, c] for c in cols))


def noisy(clean, seed: int, pressures: bool = True) -> Record:
    t, u, x, p1, p2 = clean
    rng = np.random.default_rng(seed)
    x = x + SIGMA_X * rng.standard_normal(t.size)
    if not pressures:
        return Record(t, u, x, file=f"seed{seed}")
    p1 = p1 + SIGMA_P * rng.standard_normal(t.size)
    p2 = p2 + SIGMA_P * rng.standard_normal(t.size)
    return Record(t, u, x, p1, p2, file=f"seed{seed}")


@pytest.mark.parametrize("pressures", [True, False])
def test_identify_recovers_the_true_plant_within_its_intervals(base, clean, pressures):
    ident = identify([noisy(clean, 1, pressures)], base, list(TRUE))
    assert ident.converged, ident.message
    for p, truth in TRUE.items():
        assert getattr(base.plant, p) != truth  # the search had somewhere to go
        lo, hi = ident.interval[p]
        assert lo < truth < hi, (p, ident.estimate[p], lo, hi)
        assert abs(ident.estimate[p] / truth - 1.0) < 0.01, p
    assert not ident.undetermined
    assert ident.sigma["x"] == pytest.approx(SIGMA_X, rel=0.05)  # the RMS residual is the noise
    if pressures:
        assert ident.sigma["p"] == pytest.approx(SIGMA_P, rel=0.05)
        assert ident.s2 == pytest.approx(1.0, rel=0.05)  # weights from the residuals
    assert ident.scenario.plant.mass == ident.estimate["mass"]
    assert "95 % interval" in ident.table()


def test_the_coloured_covariance_of_white_noise_is_gauss_newtons(base, clean):
    """On white noise the sandwich (3) finds no correlation length and gives (2)'s intervals:
    it widens intervals for correlated residuals only (tests/test_identify_hopsan.py)."""
    rec = noisy(clean, 1)
    white = identify([rec], base, list(TRUE))
    coloured = identify([rec], base, list(TRUE), covariance="coloured")
    assert coloured.lag <= 3
    for p in TRUE:
        assert coloured.log_std[p] == pytest.approx(white.log_std[p], rel=0.2), p
    assert "Bartlett lag" in coloured.table()


def _known_but_valve(base):
    """The base scenario with the true plant but for the valve (the parameters left out of a
    fit must be right, or the fit's parameters absorb their error)."""
    others = {k: v for k, v in TRUE.items() if k != "valve_gain"}
    return dataclasses.replace(base, plant=base.plant.replace(**others))


def test_two_records_at_once(base, clean):
    records = [noisy(clean, 2, False), noisy(clean, 3, False)]
    ident = identify(records, _known_but_valve(base), ["valve_gain"])
    lo, hi = ident.interval["valve_gain"]
    assert lo < TRUE["valve_gain"] < hi
    assert ident.n_residuals == 2 * clean[0].size
    one = identify(records[:1], _known_but_valve(base), ["valve_gain"])
    assert one.log_std["valve_gain"] > 1.3 * ident.log_std["valve_gain"]  # ~sqrt(2) narrower


def test_parameters_the_data_cannot_separate_are_flagged(base, clean):
    # valve_gain and oil_density enter the valve flow only as K_i / sqrt(rho): one direction
    # of J is (numerically) null, and both are flagged, with infinite intervals
    ident = identify(
        [noisy(clean, 4, False)], _known_but_valve(base), ["valve_gain", "oil_density"]
    )
    assert set(ident.undetermined) == {"valve_gain", "oil_density"}
    assert all(math.isinf(ident.log_std[p]) for p in ident.params)
    assert "warning: valve_gain: not determined" in ident.table()
    # the combination they share is found: K_i / sqrt(rho) of the truth
    ratio = ident.estimate["valve_gain"] / math.sqrt(ident.estimate["oil_density"])
    assert ratio == pytest.approx(TRUE["valve_gain"] / math.sqrt(850.0), rel=1e-3)


def test_unknown_or_impossible_parameters_are_one_line_errors(base, clean):
    rec = noisy(clean, 5, False)
    with pytest.raises(IdentifyError, match=r"--param 'masss': unknown plant key"):
        identify([rec], base, ["masss"])
    with pytest.raises(IdentifyError, match=r"--param 'return_pressure'.*> 0"):
        identify([rec], base, ["return_pressure"])
    with pytest.raises(IdentifyError, match=r"bounds of 'mass'"):
        identify([rec], base, ["mass"], bounds={"mass": (90.0, 70.0)})


def test_the_shortest_record_is_a_period_of_the_slowest_mode(base, clean):
    # the paper's plant: Merritt's omega_h = sqrt(4 beta A^2 / (V_t m)) (symmetrical cylinder
    # at mid-stroke; 8.66 rad/s, the linearisation's 8.74 has the damping in it)
    pl = base.plant
    merritt = math.sqrt(4 * pl.bulk_modulus * pl.piston_area**2 / (2 * pl.volume_1 * pl.mass))
    shortest, why = shortest_record(base)
    assert shortest == pytest.approx(2 * math.pi / merritt, rel=0.02)
    assert "hydraulic resonance" in why
    # a spool slower than the resonance sets it, and the delay adds to it
    slow = dataclasses.replace(
        base, actuator=dataclasses.replace(base.actuator, bandwidth=0.5, delay=3)
    )
    assert shortest_record(slow)[0] == pytest.approx(2.0 + 3 * base.dt)
    assert "spool" in shortest_record(slow)[1]
    t, u, x, *_ = clean
    n = int(0.9 * shortest / base.dt)  # 0.9 of a period: refused, naming the file
    with pytest.raises(IdentifyError, match=r"^short\.csv: column 'time': the record lasts"):
        identify([Record(t[:n], u[:n], x[:n], file="short.csv")], base, ["mass"])


# --- the inputs ----------------------------------------------------------------------------------


@pytest.mark.parametrize("n", sorted(k for k in _TAPS if k <= 12))
def test_prbs_is_a_maximum_length_sequence(n):
    """A primitive register repeats after 2^n - 1 bits, not before, with 2^(n-1) ones."""
    period = 2**n - 1
    t = np.arange(2 * period - 1, dtype=float)  # 2 periods' bits, one grid step each (n fixed)
    bits = prbs(t[:period], 0.0, 1.0, f_high=0.5, dt=1.0) > 0
    assert bits.sum() == 2 ** (n - 1)
    twice = np.concatenate([bits, bits])
    shorter = [
        d
        for d in range(1, period)
        if period % d == 0 and np.array_equal(bits, twice[d : d + period])
    ]
    assert not shorter


@pytest.mark.parametrize("kind", ["multisine", "chirp", "prbs"])
def test_inputs_stay_within_their_amplitude(kind):
    t, u = input_signal(kind, 2.0, 2e-4, 1.5)
    assert t.size == 10001 and t[-1] == pytest.approx(2.0)
    assert np.max(np.abs(u)) <= 1.5 + 1e-12 and np.max(np.abs(u)) > 1.4
    with pytest.raises(IdentifyError, match="exceeds the command limit"):
        input_signal(kind, 2.0, 2e-4, 1.5, u_max=1.0)
    with pytest.raises(IdentifyError, match="--kind: unknown input 'sweep'"):
        input_signal("sweep", 2.0, 2e-4, 1.0)


# --- the record reader -------------------------------------------------------------------------


def _csv(tmp_path, text: str, name: str = "rec.csv"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _rows(n: int = 25, bad: dict | None = None) -> str:
    """n rows of time (s), u (V), x (m); ``bad``: row index -> cells to replace."""
    lines = []
    for k in range(n):
        row = {"t": f"{k * 1e-3:.6g}", "u": "0.5", "x": f"{k * 1e-5:.6g}"}
        row.update((bad or {}).get(k, {}))
        lines.append(f"{row['t']},{row['u']},{row['x']}")
    return "\n".join(lines) + "\n"


def test_a_record_round_trips_in_si_units(tmp_path, clean):
    t, u, x, p1, p2 = clean
    rec = Record(t[:50], u[:50], x[:50], p1[:50], p2[:50])
    write_record(tmp_path / "r.csv", rec)
    back = read_record(tmp_path / "r.csv")
    for a, b in zip((rec.t, rec.u, rec.x, rec.p1, rec.p2), (back.t, back.u, back.x, back.p1,
                                                           back.p2), strict=True):  # fmt: skip
        assert np.array_equal(a, b)


def test_units_are_converted(tmp_path):
    text = "t [ms],input [mV],position [mm],p1 [bar],p2 [MPa]\n"
    text += "".join(f"{k},{500},{2 * k},{30},{3}\n" for k in range(25))
    rec = read_record(_csv(tmp_path, text))
    assert rec.t[1] == pytest.approx(1e-3) and rec.u[0] == pytest.approx(0.5)
    assert rec.x[1] == pytest.approx(2e-3)
    assert rec.p1[0] == pytest.approx(3e6) and rec.p2[0] == pytest.approx(3e6)


@pytest.mark.parametrize(
    ("header", "body", "message"),
    [
        ("time [s],u [V],x", _rows(), r"rec\.csv: column 'x': no unit"),
        ("time [s],u [A],x [m]", _rows(), r"rec\.csv: column 'u \[A\]': unknown unit \[A\]"),
        ("time [s],x [m]", _rows(), r"rec\.csv: no u column"),
        ("time [s],u [V],x [m]", _rows().replace("0.5", "nan", 1),
         r"rec\.csv: column 'u \[V\]', row 2: must be finite"),
        ("time [s],u [V],x [m]", _rows(bad={3: {"x": "abc"}}),
         r"rec\.csv: column 'x \[m\]', row 5: not a number"),
        ("time [s],u [V],x [m]", _rows(bad={4: {"t": "0.001"}}),
         r"rec\.csv: column 'time \[s\]' must be strictly increasing"),
        ("time [s],u [V],x [m]", _rows(5), r"rec\.csv: column 'time \[s\]': 5 samples, too short"),
        ("time [s],u [V],x [m],p1 [Pa]", _rows(), r"rec\.csv: column 'p2' missing"),
    ],
)  # fmt: skip
def test_bad_records_are_one_line_errors_naming_file_and_column(tmp_path, header, body, message):
    with pytest.raises(IdentifyError, match=message) as err:
        read_record(_csv(tmp_path, header + "\n" + body))
    assert "\n" not in str(err.value)


def test_positions_outside_the_stroke_are_refused(tmp_path):
    plant = tb.PlantParams(stop_min=-0.01, stop_max=0.01)
    rec = read_record(_csv(tmp_path, "time [s],u [V],x [m]\n" + _rows(bad={7: {"x": "0.02"}})))
    with pytest.raises(IdentifyError, match=r"rec\.csv: column 'x', sample 8: position 0\.02"):
        rec.check_stroke(plant)
    with pytest.raises(IdentifyError, match=r"no such file"):
        read_record(tmp_path / "missing.csv")


@pytest.mark.slow
def test_interval_coverage_over_noise_seeds(base, clean):
    """The 95 % intervals contain the truth in most of 20 noise seeds (the issue asks 90-99 %
    over >= 50; 20 seeds x 4 parameters is 80 trials: at 95 % coverage, fewer than 70 hits has
    a probability below 0.3 %)."""
    hits = trials = 0
    for seed in range(100, 120):
        ident = identify([noisy(clean, seed, True)], base, list(TRUE))
        for p, truth in TRUE.items():
            lo, hi = ident.interval[p]
            hits += lo < truth < hi
            trials += 1
    print(f"coverage {hits}/{trials}")
    assert hits >= 70


def test_tuned_pid_gains_on_the_identified_draws_bracket_the_true_plant(base, clean, tmp_path):
    """Identify from a noisy record, write the scenario (paper-table2's file: its disturbance
    back in), then results/gains/pid.toml (tuned on paper-table2) on its draws and on the TRUE
    plant, 5 s: the true plant's RMS error lies within the draws' range, and the base plant's
    does not (the check can fail)."""
    from pathlib import Path

    from tunebench.controllers.gains import read_gains_file
    from tunebench.identification.check import check_gains_on_identified
    from tunebench.identification.output import identified_toml

    ident = identify([noisy(clean, 5)], base, list(TRUE))
    path = tmp_path / "identified.toml"
    path.write_text(identified_toml(ident, base, ["seed5"]), encoding="utf-8")
    sc = dataclasses.replace(tb.load_scenario(path), duration=5.0)
    gains = read_gains_file(Path(__file__).parent.parent / "results/gains/pid.toml").gains
    check = check_gains_on_identified(sc, "pid", gains, TRUE, samples=16)
    assert check.draws.size == 16 and np.ptp(check.draws) > 0
    assert check.inside, check.line()
    nominal = {p: getattr(base.plant, p) for p in TRUE}
    wrong = check_gains_on_identified(sc, "pid", gains, nominal, samples=16)
    assert not wrong.inside, wrong.line()


def test_progress_gets_a_line_per_stage_and_evaluation(base, clean):
    lines: list[str] = []
    ident = identify(
        [noisy(clean, 6, False)], _known_but_valve(base), ["valve_gain"], progress=lines.append
    )
    stages = [ln for ln in lines if ln.startswith("identify: fitting")]
    assert stages[0] == "identify: fitting 25 % of the record, pass 1/1" and len(stages) == 3
    evaluations = [ln for ln in lines if ", cost " in ln]
    assert evaluations and "valve_gain" in evaluations[-1]
    assert lines[-1] == "identify: covariance (white) at the estimate"
    assert ident.evaluations >= len(evaluations)


def test_the_progress_printer_only_on_a_terminal(monkeypatch, capsys):
    import io
    import sys

    from tunebench.identification.output import _progress_line

    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert _progress_line() is None

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr(sys, "stderr", Tty())
    printer = _progress_line()
    printer("identify: fitting [x]")
    assert "identify: fitting [x]" in sys.stderr.getvalue()


# --- the valve's bandwidth -----------------------------------------------------------------------


def _spool_record(truth, seed: int):
    """The multisine replayed on ``truth`` (its spool and delay), its position with SIGMA_X of
    noise (seed ``seed``): (t, u, x)."""
    t, u = input_signal("multisine", DURATION, truth.dt, AMPLITUDE)
    sc = replay_scenario(truth, Record(t, u, np.zeros_like(t)))
    res = tb.simulate_batch([tb.Member(sc, "replay")], trace=True, trace_every=1)
    x = res.trace[0, : res.trace_rows[0], tb.TRACE_COLUMNS.index("x_p")]
    return t, u, x + SIGMA_X * np.random.default_rng(seed).standard_normal(t.size)


def test_the_spool_bandwidth_is_identified_within_its_interval(base, tmp_path):
    """A rig-like base (a 100 Hz / 0.7 spool) and a record of the TRUE plant with an 80 Hz
    spool: bandwidth and valve gain, fitted together, each within its 95 % interval; the
    output scenario carries the bandwidth in [actuator] and its interval as a uniform draw."""
    from tunebench.identification.output import identified_toml

    rig = dataclasses.replace(
        base,
        plant=base.plant.replace(**TRUE),
        actuator=dataclasses.replace(base.actuator, bandwidth=100.0, damping=0.7),
    )
    truth = dataclasses.replace(rig, actuator=dataclasses.replace(rig.actuator, bandwidth=80.0))
    t, u, x = _spool_record(truth, 6)
    wrong = dataclasses.replace(rig, plant=rig.plant.replace(valve_gain=4.0e-5))
    ident = identify([Record(t, u, x, file="rig.csv")], wrong, ["bandwidth", "valve_gain"])
    assert ident.converged, ident.message
    assert ident.base["bandwidth"] == 100.0
    for p, value in (("bandwidth", 80.0), ("valve_gain", TRUE["valve_gain"])):
        lo, hi = ident.interval[p]
        assert lo < value < hi, (p, ident.estimate[p], lo, hi)
    assert not ident.undetermined
    assert ident.scenario.actuator.bandwidth == ident.estimate["bandwidth"]
    assert ident.scenario.plant.valve_gain == ident.estimate["valve_gain"]
    src = tmp_path / "rig.toml"
    src.write_text('name = "rig"\nduration = 2.0\ndt = 2.0e-4\n[actuator]\nbandwidth = 100.0\n')
    out = tmp_path / "id.toml"
    out.write_text(identified_toml(ident, tb.load_scenario(src), ["rig.csv"]))
    loaded = tb.load_scenario(out)
    assert loaded.actuator.bandwidth == pytest.approx(ident.estimate["bandwidth"])
    raw = tomllib.loads(out.read_text())
    assert "bandwidth" not in raw["plant"]  # an [actuator] key
    drawn = raw["uncertainty"]["actuator"]["bandwidth"]["uniform"]
    assert drawn == pytest.approx(list(ident.interval["bandwidth"]))
    lo, hi = ident.interval["bandwidth"]
    assert lo <= loaded.uncertainty.values(0)["actuator"]["bandwidth"] <= hi  # a draw in it


def test_the_spool_damping_with_its_bandwidth(base):
    """Bandwidth and damping together (80 Hz / 0.7 from a 100 Hz / 0.9 base): both within
    their intervals, correlated beyond 0.99 (both set the spool's phase lag) and reported so."""
    rig = dataclasses.replace(
        base,
        plant=base.plant.replace(**TRUE),
        actuator=dataclasses.replace(base.actuator, bandwidth=100.0, damping=0.9),
    )
    truth = dataclasses.replace(
        rig, actuator=dataclasses.replace(rig.actuator, bandwidth=80.0, damping=0.7)
    )
    t, u, x = _spool_record(truth, 6)
    ident = identify([Record(t, u, x)], rig, ["bandwidth", "damping", "valve_gain"])
    for p, value in (("bandwidth", 80.0), ("damping", 0.7), ("valve_gain", TRUE["valve_gain"])):
        lo, hi = ident.interval[p]
        assert lo < value < hi, (p, ident.estimate[p], lo, hi)
    assert ident.correlated["bandwidth"] == ["damping"]
    assert ident.scenario.actuator.damping == ident.estimate["damping"]


def test_the_delay_search_rejects_a_wrong_delay(base):
    """A record of the TRUE plant through an 80 Hz spool and 3 control periods of delay, fitted
    (bandwidth, valve gain) at each delay 0..5 from a base with none: the base's wrong delay
    is rejected by the profiled likelihood (4), the true one kept."""
    rig = dataclasses.replace(
        base,
        plant=base.plant.replace(**TRUE),
        actuator=dataclasses.replace(base.actuator, bandwidth=100.0, damping=0.7),
    )
    truth = dataclasses.replace(
        rig, actuator=dataclasses.replace(rig.actuator, bandwidth=80.0, delay=3)
    )
    t, u, x = _spool_record(truth, 7)
    rec = Record(t, u, x, file="rig.csv")
    ident, crit = search_delay([rec], rig, ["bandwidth", "valve_gain"], 5)
    kept = min(crit, key=crit.__getitem__)
    assert ident.scenario.actuator.delay == kept
    # the delays a likelihood-ratio test keeps at 95 % (chi^2_1: 2 dV < 3.84): the truth in,
    # the base's 0 out; the spool's lag trades with a period or two of delay (docs)
    likely = {d for d, v in crit.items() if 2.0 * (v - crit[kept]) < 3.84}
    assert 3 in likely and 0 not in likely and 1 not in likely, crit
    with pytest.raises(IdentifyError, match=r"--delay-search: need an integer"):
        search_delay([rec], rig, ["valve_gain"], -1)


def test_a_bandwidth_needs_a_spool(base, clean):
    t, u, x, *_ = clean
    with pytest.raises(IdentifyError, match=r"--param 'bandwidth': the base scenario's valve"):
        identify([Record(t, u, x)], base, ["bandwidth"])


# --- segment-wise re-initialisation, starts other than rest, the bootstrap ------------------

CUT = 0.7  # s: where the mid-motion record begins (the multisine is moving the piston)


@pytest.fixture(scope="module")
def moving(base):
    """The TRUE plant's multisine response from CUT on, as a record that does not start at
    rest: (t, u, x, p1, p2) from CUT, and the true state (velocity, p1, p2) at CUT."""
    t, u = input_signal("multisine", DURATION, base.dt, AMPLITUDE)
    sc = replay_scenario(base, Record(t, u, np.zeros_like(t)))
    res = tb.simulate_batch([tb.Member(sc, "replay", plant=TRUE)], trace=True, trace_every=1)
    tr = res.trace[0, : res.trace_rows[0]]
    k = int(np.searchsorted(t, CUT))
    cols = [tb.TRACE_COLUMNS.index(c) for c in ("x_p", "p1", "p2")]
    v = np.gradient(tr[:, cols[0]], base.dt)[k]  # the trace has no velocity column
    return (t[k:], u[k:], *(tr[k:, c] for c in cols)), (v, tr[k, cols[1]], tr[k, cols[2]])


def test_a_record_in_motion_needs_its_start_estimated(base, moving):
    """Replayed from rest, a record cut mid-motion fits wrong with confident intervals; as one
    segment (its velocity and pressures estimated) it finds the plant, and its start is the
    true state at the cut."""
    data, (v, p1, p2) = moving
    rec = noisy(data, 2, True)
    rest = identify([rec], base, list(TRUE))
    missed = [p for p, v_ in TRUE.items() if not rest.interval[p][0] < v_ < rest.interval[p][1]]
    assert missed, "replayed from rest, the fit should miss: the test below means nothing"
    ident = identify([rec], base, list(TRUE), segment=10.0)
    for p, truth in TRUE.items():
        lo, hi = ident.interval[p]
        assert lo < truth < hi, (p, ident.estimate[p], lo, hi)
    (seg,) = ident.segments
    v0, dp, pm = seg.start
    rest1, rest2 = base.plant.rest_pressures()
    assert v0 == pytest.approx(v, rel=1e-3)
    assert rest1 + pm + 0.5 * dp == pytest.approx(p1, abs=3e2)  # Pa, of a 2e4 Pa noise
    assert rest2 + pm - 0.5 * dp == pytest.approx(p2, abs=3e2)
    assert "segments: 1 replayed from the data" in ident.table()


def test_a_long_closed_loop_record_in_segments(base):
    """10 s of the PID holding the paper's sine on the TRUE plant (the valve command it
    recorded, the position with noise), replayed open loop in five 2 s segments, one batch per
    evaluation: the truth within the intervals, each segment's own start, and the joined
    replay of the report within the noise of the record."""
    from tunebench.identification.report import simulated_at_estimate

    loop = dataclasses.replace(base, duration=10.0)
    res = tb.simulate_batch([tb.Member(loop, "pid", plant=TRUE)], trace=True, trace_every=1)
    tr = res.trace[0, : res.trace_rows[0]]
    t, u, x = (tr[:, tb.TRACE_COLUMNS.index(c)] for c in ("t", "u_demand", "x_p"))
    x = x + SIGMA_X * np.random.default_rng(3).standard_normal(t.size)
    rec = Record(t, u, x, file="closed-loop")
    ident = identify([rec], base, list(TRUE), segment=2.0)
    assert ident.converged, ident.message
    for p, truth in TRUE.items():
        lo, hi = ident.interval[p]
        assert lo < truth < hi, (p, ident.estimate[p], lo, hi)
    assert len(ident.segments) == 5 and sum(s.record.t.size for s in ident.segments) == t.size
    assert len({s.start for s in ident.segments}) == 5
    (sim,) = simulated_at_estimate(ident, [rec])
    assert np.std(sim["x"] - x) == pytest.approx(SIGMA_X, rel=0.05)


@pytest.mark.slow
def test_bootstrap_intervals_agree_with_gauss_newton_on_white_noise(base, clean, tmp_path):
    """On white noise and a quadratic cost both intervals estimate the same spread: the
    bootstrap's 40 refits give half-widths within a factor 1.6 of (2)'s, hold the truth, and
    go into the identified scenario's [uncertainty.plant]."""
    from tunebench.identification.output import identified_toml

    rec = noisy(clean, 8, False)
    gn = identify([rec], base, list(TRUE))
    boot = identify([rec], base, list(TRUE), bootstrap=40, seed=1)
    assert boot.bootstrap == 40 and boot.estimate == gn.estimate
    for p, truth in TRUE.items():
        lo, hi = boot.interval[p]
        assert lo < truth < hi, (p, lo, hi)
        assert 1 / 1.6 < boot.half_width(p) / gn.half_width(p) < 1.6, p
    factors = tomllib.loads(identified_toml(boot, tb.load_scenario("paper-table2"), ["r"]))
    lo, hi = factors["uncertainty"]["plant"]["mass"]["loguniform"]
    assert lo == pytest.approx(boot.interval["mass"][0] / boot.estimate["mass"], rel=1e-12)
    assert hi == pytest.approx(boot.interval["mass"][1] / boot.estimate["mass"], rel=1e-12)
