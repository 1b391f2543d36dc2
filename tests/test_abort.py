"""Early abort (issue 12): exact against brute force, survivors bit for bit, the tuner's record.

The reference is the same batch run in full: every gain set's true value is known, so "a
stopped gain set could never have been the best" is checked, not argued.
"""

import dataclasses
import math

import numpy as np
import optuna
import pytest
from optuna.trial import TrialState
from typer.testing import CliRunner

import tunebench as tb
from tunebench.cli import app
from tunebench.controllers.gains import read_gains_file
from tunebench.errors import TuneError
from tunebench.sim import metrics
from tunebench.sim.batch import Abort
from tunebench.tuning.objective import EarlyAbort, Objective
from tunebench.tuning.storage import open_storage

PAPER = {"abca": {"k1": 500.0, "k2": 300.0, "k3": 50.0}, "pid": {"kp": 20.0, "ki": 5.0, "kd": 3.0}}


def perturbed(controller: str, n: int, seed: int) -> list[dict]:
    """n gain sets: the paper's main gains each times 10^U(-1, 1) (some will be poor)."""
    rng = np.random.default_rng(seed)
    return [
        {k: v * 10.0 ** rng.uniform(-1.0, 1.0) for k, v in PAPER[controller].items()}
        for _ in range(n)
    ]


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()


def assert_survivors_unchanged(full: tb.Result, cut: tb.Result) -> np.ndarray:
    """Every member not stopped: metrics, divergence columns, final state, trace, bit for bit;
    every stopped one: NaN metrics, flagged with the steps it ran. Returns the stopped mask."""
    stopped = cut.metrics["aborted"].to_numpy()
    kept = ~stopped
    for key in [*tb.METRICS, "diverged", "diverged_t"]:
        a, b = full.metrics[key].to_numpy()[kept], cut.metrics[key].to_numpy()[kept]
        assert same_bits(a, b), key
    assert (full.metrics["diverged_reason"][kept] == cut.metrics["diverged_reason"][kept]).all()
    assert same_bits(full.final_state[kept], cut.final_state[kept])
    assert (full.trace_rows[kept] == cut.trace_rows[kept]).all()
    if full.trace is not None:
        assert same_bits(np.nan_to_num(full.trace[kept], nan=7.0),
                         np.nan_to_num(cut.trace[kept], nan=7.0))  # fmt: skip
    assert np.isnan(cut.metrics.loc[stopped, list(tb.METRICS)].to_numpy()).all()
    steps = cut.metrics["aborted_step"].to_numpy()
    n_steps = np.array([m.scenario.n_steps for m in cut.members])
    assert ((steps[stopped] > 0) & (steps[stopped] < n_steps[stopped])).all()
    assert (steps[kept] == -1).all()
    assert not cut.metrics["diverged"][stopped].any()
    return stopped


def every_other(acc, done, reason):
    """Stop the odd members at the first look."""
    return np.arange(acc.shape[0]) % 2 == 1


@pytest.mark.parametrize("mode", ["exact", "fast", "scalar"])
def test_survivors_are_bit_for_bit_the_full_run(short, mode):
    """14 ABCA members of one scenario (a block of 8 and one of 6, padded) and
    3 PID members of another (narrow: the scalar kernel in exact mode, a padded block of 16
    in fast mode), two of them diverging; the odd members stop after 500 steps, the survivors
    regroup; traced, so that the trace rows move with their lanes too."""
    sc = short(duration=0.4)
    pulse = short("paper-fig3-pulse", duration=0.3)
    gains = perturbed("abca", 14, 1)
    gains[2] = {"k3": 1e5}  # k3 dt = 20: the discrete loop diverges (tests/test_lanes.py)
    gains[3] = {"k3": 2e5}
    members = [tb.Member(sc, "abca", g) for g in gains]
    members += [tb.Member(pulse, "pid", g) for g in perturbed("pid", 3, 2)]
    kw = {"trace": True, "trace_every": 37, "mode": mode}
    full = tb.simulate_batch(members, **kw)
    cut = tb.simulate_batch(members, abort=Abort(every_other, every=500), **kw)
    stopped = assert_survivors_unchanged(full, cut)
    assert full.metrics["diverged"].tolist()[2:4] == [True, True]
    # odd members stop, except one that diverged before the first look (member 3, k3 = 2e5)
    diverged_first = full.metrics["diverged_t"].to_numpy() < 500 * sc.dt
    assert stopped.tolist() == [i % 2 == 1 and not diverged_first[i] for i in range(17)]
    assert (cut.metrics["aborted_step"][stopped] == 500).all()


def test_a_rule_that_stops_nobody_changes_nothing(short):
    sc = short(duration=0.3)
    members = [tb.Member(sc, "pid", g) for g in perturbed("pid", 9, 3)]
    full = tb.simulate_batch(members)
    cut = tb.simulate_batch(members, abort=Abort(lambda a, d, r: np.zeros(len(a), bool), 100))
    assert not cut.metrics["aborted"].any()
    for key in tb.METRICS:
        assert same_bits(full.metrics[key].to_numpy(), cut.metrics[key].to_numpy())
    assert "aborted" not in full.metrics  # without an abort the table is what it was


@pytest.mark.parametrize("metric", metrics.BOUNDED_METRICS)
def test_bounds_never_exceed_the_final_values(short, metric):
    """At every look of a run the bound of every member is <= its final value (brute force:
    the full run), and at the end it is the final value."""
    sc = short(duration=0.5)
    members = [tb.Member(sc, "pid", g) for g in perturbed("pid", 10, 4)]
    final = tb.simulate_batch(members).metrics[metric].to_numpy()
    n_total = np.full(len(members), sc.n_steps)
    dt = np.full(len(members), sc.dt)
    seen = []

    def look(acc, done, reason):
        seen.append((done.copy(), metrics.lower_bounds(acc, n_total, dt, metric)))
        return np.zeros(len(acc), dtype=bool)

    tb.simulate_batch(members, abort=Abort(look, every=200))
    assert len(seen) == sc.n_steps // 200
    for done, bound in seen:
        assert (done < sc.n_steps).all()
        assert (bound <= final).all(), (metric, done[0], np.max(bound - final))
    assert seen[-1][1].max() > 0.0
    # with every step done the bound is the final value
    last = tb.simulate_batch(members, abort=Abort(look, every=sc.n_steps - 1))
    assert same_bits(last.metrics[metric].to_numpy(), final)


@pytest.mark.parametrize("how", metrics.AGGREGATES)
def test_the_aggregate_of_bounds_is_below_the_aggregate_of_values(how):
    """Random values with random lower bounds (some exact, some far below, some +inf values):
    aggregate(bounds) <= aggregate(values) for every aggregate, as the docstring of
    objective.EarlyAbort argues."""
    rng = np.random.default_rng(0)
    for _ in range(2000):
        n = int(rng.integers(1, 40))
        values = 10.0 ** rng.uniform(-7, -2, n)
        if rng.random() < 0.1:
            values[rng.integers(n)] = math.inf
        shrink = np.where(rng.random(n) < 0.3, 1.0, rng.random(n))
        bounds = np.where(np.isinf(values), rng.choice([1.0, math.inf]), values * shrink)
        assert metrics.aggregate(bounds, how) <= metrics.aggregate(values, how), (how, n)


def test_lower_bounds_refuse_a_metric_without_one():
    with pytest.raises(ValueError, match="'std' has no lower bound"):
        metrics.lower_bounds(np.zeros((1, metrics.N_ACC)), np.ones(1), np.ones(1), "std")


@pytest.fixture(scope="module")
def brute_force():
    """20 perturbed ABCA gain sets (one diverging), 0.6 s loops: on three paper scenarios
    (nominal) or on the two rigs x 2 Monte Carlo samples."""

    def objective(metric: str, aggregate: str, monte_carlo: bool) -> Objective:
        names = ("rig-table2", "rig-step") if monte_carlo else (
            "paper-table2", "paper-fig3-step", "paper-fig3-pulse")  # fmt: skip
        scenarios = tuple(dataclasses.replace(tb.load_scenario(n), duration=0.6) for n in names)
        samples = 2 if monte_carlo else 0
        return Objective("abca", scenarios, metric, aggregate, math.inf, 1.0, samples, 1, 1.0)

    gains = perturbed("abca", 20, 5)
    gains[7] = {"k3": 1e5}  # a gain set that diverges
    return objective, gains


@pytest.mark.parametrize(
    ("metric", "aggregate", "monte_carlo", "mode"),
    [("rms", "mean", False, "exact"), ("max_abs", "max", True, "exact"),
     ("iae", "p90", True, "fast"), ("peak_to_peak", "cvar90", True, "exact"),
     ("rms", "worst", False, "fast")],
)  # fmt: skip
def test_early_abort_never_stops_the_best(brute_force, metric, aggregate, monte_carlo, mode):
    """Brute force: every gain set in full, then with abort at 1.0x and 1.5x the median value.
    (a) every stopped gain set's full value is above the threshold, (b) the best gain set is
    never stopped, (c) the others' values are bit for bit the full run's."""
    objective_of, gains = brute_force
    obj = dataclasses.replace(objective_of(metric, aggregate, monte_carlo), mode=mode)
    full = obj.evaluate(gains)
    values = np.array([math.inf if ev.value is None else ev.value for ev in full])
    best = int(np.argmin(values))
    if not monte_carlo:  # the rigs' 10 V command limit keeps it bounded
        assert full[7].reason.startswith("diverged")
    for factor in (1.0, 1.5):
        threshold = factor * float(np.median(values))
        cut = obj.evaluate(gains, abort_above=threshold, check_every=250)
        stopped = [i for i, ev in enumerate(cut) if ev.aborted]
        assert 0 < len(stopped) < len(gains) - 1
        assert best not in stopped
        for i, ev in enumerate(cut):
            if ev.aborted:
                assert values[i] > threshold, i
                assert ev.bound <= values[i] and ev.bound > threshold and ev.value is None
                assert 0 < ev.aborted_step < 3000 and ev.member_steps_saved > 0
            else:
                assert ev.value == full[i].value or (ev.value is None and full[i].value is None)
                assert ev.reason == full[i].reason and ev.member_steps_saved == 0
                assert list(ev.constraints) == list(full[i].constraints)
                assert same_bits(np.array([*ev.constraints.values()]),
                                 np.array([*full[i].constraints.values()]))  # fmt: skip
                assert same_bits(np.array(ev.scores), np.array(full[i].scores))


def test_the_rule_on_hand_made_accumulators():
    """Three gain sets of two loops, rms with N = 100: bounds (10, 10), (0.71, 0) and (0, a
    diverged loop); the threshold is 1."""
    rule = EarlyAbort("rms", "mean", 1.0, 2, np.full(6, 100), np.full(6, 1e-3))
    acc = np.zeros((6, metrics.N_ACC))
    acc[:, 5] = [1e4, 1e4, 50.0, 0.0, 0.0, 0.0]  # sum e^2
    reason = np.array([0, 0, 0, 0, 0, 1])
    stop = rule(acc, np.array([10, 10, 10, 10, 10, 4]), reason)
    assert stop.tolist() == [True, True, False, False, True, True]
    assert rule.stopped == {0: (10.0, 10), 2: (math.inf, 10)}
    # at their end the loops are not running: nothing to stop
    rule = EarlyAbort("rms", "mean", 1.0, 2, np.full(6, 100), np.full(6, 1e-3))
    assert rule(acc, np.full(6, 100), reason).tolist() == [False] * 6


runner = CliRunner()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--early-abort", "0.5"], "--early-abort must be"),
        (["--early-abort", "nan"], "--early-abort must be"),
        (["--early-abort", "2", "--metric", "std"], "metric 'std' has no lower bound"),
        (["--early-abort", "2", "--objective", "rms", "--objective", "u_tv"], "multi-objective"),
    ],
)
def test_cli_refuses_an_early_abort_that_could_not_be_exact(tmp_path, args, message):
    storage = tmp_path / "studies.log"
    result = runner.invoke(
        app, ["tune", "pid", "--trials", "4", "--storage", f"journal:{storage}", *args]
    )
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
    assert "Traceback" not in result.output
    assert not storage.exists()  # refused before the storage is touched


@pytest.mark.parametrize("storage", ["sqlite", "journal"])
def test_a_tune_with_early_abort_records_its_aborted_trials(tmp_path, short_files, storage):
    """Random search from a poor start: trials far worse than the best are stopped, told as
    PRUNED with their bound as intermediate value, count in the budget, and the run records
    the saved member-steps; the study's name and identity carry the factor."""
    url = (
        f"sqlite:///{tmp_path / 'studies.db'}" if storage == "sqlite"
        else f"journal:{tmp_path / 'studies.log'}"
    )  # fmt: skip
    out = tmp_path / "pid.toml"
    kw = {"scenarios": short_files, "sampler": "random", "batch": 8, "seed": 3, "storage": url}
    result = tb.tune_controller("pid", trials=24, early_abort=1.0, out=out, **kw)
    assert result.study == "pid-rms-mean-short-sine+short-step-abort1"
    study = optuna.load_study(study_name=result.study, storage=open_storage(url))
    trials = study.get_trials()
    assert len(trials) == 24 and result.trials == 24
    pruned = [t for t in trials if t.state == TrialState.PRUNED]
    assert pruned and result.aborted == len(pruned)
    best = min(t.value for t in trials if t.state == TrialState.COMPLETE)
    for t in pruned:
        attrs = t.user_attrs
        assert attrs["aborted"] is True and t.params
        assert 0 < attrs["aborted_step"] < 10_000
        assert attrs["aborted_bound"] > attrs["aborted_threshold"] >= best
        assert t.intermediate_values == {attrs["aborted_step"]: attrs["aborted_bound"]}
    run = next(v for k, v in study.user_attrs.items() if k.startswith("run:"))
    assert run["early_abort"] == 1.0 and run["aborted"] == len(pruned)
    assert 0 < run["member_steps_saved"] < run["member_steps"] == 24 * 2 * 10_000
    assert result.member_steps_saved == run["member_steps_saved"]
    prov = read_gains_file(out, "pid").provenance
    assert prov["early_abort"] == 1.0 and prov["trial"] == result.best_number
    assert study.user_attrs["tunebench"]["early_abort"] == 1.0
    # the same study without the factor is refused: trials tuned with and without never mix
    with pytest.raises(TuneError, match="without --early-abort"):
        tb.tune_controller("pid", trials=32, study=result.study, out=out, force=True, **kw)
    # resumed with it: the aborted trials are read back (they count in the budget)
    again = tb.tune_controller("pid", trials=32, early_abort=1.0, out=out, force=True, **kw)
    assert again.trials == 32 and again.new_trials == 8
    assert again.aborted >= len(pruned)


def test_a_fast_mode_study_is_its_own_and_says_so(tmp_path, short_files):
    """tune --mode fast: values within 1e-9 of the exact study's for the same trials, its own
    identity and name (-fast), the mode in the provenance; an exact resume is refused."""
    url = f"journal:{tmp_path / 'studies.log'}"
    kw = {"scenarios": short_files, "sampler": "random", "batch": 8, "seed": 5, "storage": url}
    exact = tb.tune_controller("pid", trials=16, out=tmp_path / "exact.toml", **kw)
    fast = tb.tune_controller("pid", trials=16, mode="fast", out=tmp_path / "fast.toml", **kw)
    assert fast.study == exact.study + "-fast"
    a = optuna.load_study(study_name=exact.study, storage=open_storage(url)).get_trials()
    b = optuna.load_study(study_name=fast.study, storage=open_storage(url)).get_trials()
    assert [t.params for t in a] == [t.params for t in b]  # the same seeded random trials
    values = [(t.value, u.value) for t, u in zip(a, b, strict=True) if t.value is not None]
    assert values and all(abs(u - v) <= 1e-9 * abs(v) for v, u in values)
    assert any(u != v for v, u in values)  # fast arithmetic, not the exact one
    assert read_gains_file(tmp_path / "fast.toml", "pid").provenance["mode"] == "fast"
    assert "mode" not in read_gains_file(tmp_path / "exact.toml", "pid").provenance
    with pytest.raises(TuneError):
        tb.tune_controller("pid", trials=24, study=fast.study, out=tmp_path / "x.toml", **kw)
    result = runner.invoke(app, ["tune", "pid", "--mode", "quick", "--storage", url])
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [
        "error: --mode must be one of exact, fast, got 'quick'"
    ]
