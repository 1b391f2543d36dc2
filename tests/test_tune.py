"""tune: search spaces, objective, batched ask-and-tell, storage, resume, the command line."""

from __future__ import annotations

import importlib.util
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import optuna
import pytest
from optuna.trial import TrialState
from typer.testing import CliRunner

import tunebench as tb
from tunebench.cli import app
from tunebench.controllers.gains import read_gains_file
from tunebench.tuning.loop import (
    SPACES,
    Objective,
    TuneError,
    _evaluate_and_tell,
    default_study_name,
    search_space,
    tune_controller,
)

runner = CliRunner()
REPO = Path(tb.__file__).resolve().parents[1]
FINISHED = (TrialState.COMPLETE, TrialState.FAIL)


def _objective(short_files, **kw) -> Objective:
    return Objective(
        kw.pop("controller", "abca"), tuple(tb.load_scenario(s) for s in short_files), **kw
    )


def _random_params(space, rng, n):
    """n points drawn in the space (log-uniformly where it is log), plus its two corners."""
    lows = {k: d.low for k, d in space.distributions.items()}
    highs = {k: d.high for k, d in space.distributions.items()}

    def draw(d):
        if d.log:
            return float(math.exp(rng.uniform(math.log(d.low), math.log(d.high))))
        return float(rng.uniform(d.low, d.high))

    draws = [{k: draw(d) for k, d in space.distributions.items()} for _ in range(n)]
    return [lows, highs, *draws]


def _trials(url: str, study: str) -> list[optuna.trial.FrozenTrial]:
    return optuna.load_study(study_name=study, storage=url).get_trials(deepcopy=False)


# --- search spaces: one contract over every tunable controller ---------------------------------


@pytest.mark.parametrize("name", sorted(SPACES))
def test_space_holds_the_paper_gains_exactly(name):
    ctrl = tb.get_controller(name)
    model = tb.PlantParams()
    space = search_space(name, model)
    paper = ctrl.defaults(model)
    params = space.encode(paper)
    assert space.contains(params)
    # the enqueued paper trial must simulate the paper's gains bit for bit
    assert ctrl.resolve(space.decode(params), model) == ctrl.resolve({}, model)


# the gains searched on a linear range
LINEAR = {("pff", "kv"), ("pff", "kpf"), ("adrc", "omega_o_ratio")}
# the gains searched log-uniformly over other ranges: (low, high) / the default, or absolute
SPANS = {("adrc", "omega_c"): (0.1, 10.0), ("pff", "kp"): (0.01, 1e4)}
ABSOLUTE = {("adrc", "b0_factor"): (0.3, 3.0)}


@pytest.mark.parametrize("name", sorted(SPACES))
def test_space_spans_two_decades_either_side(name):
    space = search_space(name)
    paper = space.encode(tb.get_controller(name).defaults(tb.PlantParams()))
    # ABCA's lower bounds on B, A_f and C_t stop at 0 (their sign): the gap at the nominal
    nominal = dict(zip(("1", "2", "4"), (80.0, 10.0, 9e-12), strict=True))
    for key, dist in space.distributions.items():
        if (name, key) in LINEAR:  # pff's factor on the velocity feed-forwards, its kpf from 0
            assert dist.low <= paper[key] <= dist.high and not dist.log, key
            continue
        assert dist.log, key
        if (name, key) in SPANS or (name, key) in ABSOLUTE:  # adrc: bandwidth, b0; pff: kp
            low, high = SPANS[name, key] if (name, key) in SPANS else ABSOLUTE[name, key]
            scale = paper[key] if (name, key) in SPANS else 1.0
            assert (dist.low, dist.high) == pytest.approx((low * scale, high * scale)), key
            assert dist.low < paper[key] < dist.high, key
            continue
        assert dist.low == pytest.approx(paper[key] / 100, rel=1e-12), key
        if key.startswith("theta_min_gap_") and key[-1] in nominal:
            assert dist.high == min(paper[key] * 100, nominal[key[-1]]), key
        else:
            assert dist.high == pytest.approx(paper[key] * 100, rel=1e-12), key


def test_abca_space_keeps_the_physical_signs_and_follows_the_model():
    """theta_min of B, A_f, C_t >= 0 over the whole space; a model with B = 120 moves it."""
    for model in (tb.PlantParams(), tb.PlantParams(viscous_damping=120.0)):
        space = search_space("abca", model)
        corner = {k: d.high for k, d in space.distributions.items()}
        lo = space.decode(corner)["theta_min"]
        assert lo[0] == 0.0 and lo[1] == 0.0 and lo[3] == 0.0 and lo[2] < 0.0
        tb.get_controller("abca").resolve(space.decode(corner), model)  # a valid gain set
    paper = space.encode(tb.get_controller("abca").defaults(model))
    assert space.decode(paper)["theta_min"][0] == 90.0  # 60 * 120 / 80


@pytest.mark.parametrize("name", sorted(SPACES))
def test_every_point_of_the_space_is_a_valid_gain_set(name):
    ctrl = tb.get_controller(name)
    space = search_space(name)
    for params in _random_params(space, np.random.default_rng(0), 50):
        ctrl.resolve(space.decode(params), tb.PlantParams())  # raises GainError if not


@pytest.mark.parametrize("damping", [80.0, 500.0])
def test_abca_bounds_straddle_the_nominal_theta_by_construction(damping):
    model = tb.PlantParams(viscous_damping=damping)
    space = search_space("abca", model)
    nominal = np.array([damping, model.coulomb_friction, 0.0, model.leakage])
    for params in _random_params(space, np.random.default_rng(1), 50):
        gains = space.decode(params)
        assert np.all(np.array(gains["theta_min"]) < nominal)
        assert np.all(np.array(gains["theta_max"]) > nominal)
        assert "theta0" not in gains and "cross_term" not in gains


def test_a_controller_without_search_space_is_refused():
    with pytest.raises(TuneError, match="tunable: abca, bsmca, pid"):
        search_space("openloop")


# --- objective ---------------------------------------------------------------------------------


def test_batched_evaluation_equals_one_by_one(short_files):
    objective = _objective(short_files)
    space = search_space("abca")
    sets = [space.decode(p) for p in _random_params(space, np.random.default_rng(2), 4)]
    together = objective.evaluate(sets)
    alone = [objective.evaluate([g])[0] for g in sets]
    assert together == alone
    assert any(ev.value is not None for ev in together)


@pytest.mark.parametrize("aggregate", ["mean", "max"])
@pytest.mark.parametrize("metric", ["rms", "max_abs", "iae"])
def test_objective_aggregates_the_simulated_metric(short_files, metric, aggregate):
    gains = {"k1": 800.0}
    ev = _objective(short_files, metric=metric, aggregate=aggregate).evaluate([gains])[0]
    per_scenario = tb.simulate(short_files, "abca", gains).metrics[metric].to_numpy()
    assert ev.scores == tuple(per_scenario)
    assert ev.value == (per_scenario.mean() if aggregate == "mean" else per_scenario.max())


def test_diverged_and_over_limit_trials_are_recorded(short_files):
    objective = _objective(short_files, u_limit=3.0)  # the paper's ABCA needs more than 3 V here
    space = search_space("abca")
    paper = space.encode(tb.get_controller("abca").defaults(tb.PlantParams()))
    wild = {**paper, "k1": 5e4, "k2": 3e4, "k3": 5e3}  # diverges
    timings = dict.fromkeys(("simulation", "sampler", "storage"), 0.0)
    for infeasible_fails in (False, True):
        study = optuna.create_study()
        study.enqueue_trial(paper)
        study.enqueue_trial(wild)
        asked = [study.ask(space.distributions) for _ in range(2)]
        _evaluate_and_tell(study, asked, space, objective, timings, infeasible_fails)
        over, diverged = study.trials
        assert diverged.state == TrialState.FAIL
        assert diverged.user_attrs["fail_reason"] == "diverged on short-sine, short-step"
        assert diverged.user_attrs["scores"] == {"short-sine": None, "short-step": None}
        assert over.user_attrs["u_demand_max_abs"] > 3.0
        if infeasible_fails:
            assert over.state == TrialState.FAIL
            assert over.user_attrs["fail_reason"].startswith("asks for |u| up to")
            assert over.constraints == {}
        else:
            assert over.state == TrialState.COMPLETE
            assert over.constraints["u_demand_over_limit"] == pytest.approx(
                over.user_attrs["u_demand_max_abs"] - 3.0
            )
            # no command limit in these scenarios, so no saturation: that constraint is met
            assert over.constraints["sat_fraction_over_limit"] == -0.01


def test_default_study_names():
    paper = tuple(tb.load_scenario(s) for s in tb.PAPER_SCENARIOS)
    assert default_study_name("abca", Objective("abca", paper)) == "abca-rms-mean-paper"
    other = Objective("pid", paper[:2], "iae", "max", u_limit=5.0)
    assert default_study_name("pid", other) == "pid-iae-max-paper-table2+paper-fig3-cosine-u5V"


# --- the loop ----------------------------------------------------------------------------------


def _tune(short_files, tmp_path, name, **kw):
    kw.setdefault("trials", 12)
    kw.setdefault("batch", 4)
    kw.setdefault("seed", 7)
    return tune_controller(
        kw.pop("controller", "abca"),
        scenarios=short_files,
        storage=f"sqlite:///{tmp_path / name}.db",
        study="s",
        out=tmp_path / f"{name}.toml",
        **kw,
    )


def _history(tmp_path, name):
    return [
        (t.number, t.state, t.params, t.value)
        for t in _trials(f"sqlite:///{tmp_path / name}.db", "s")
    ]


def test_a_seed_makes_a_run_reproducible(short_files, tmp_path):
    _tune(short_files, tmp_path, "a")
    _tune(short_files, tmp_path, "b")
    _tune(short_files, tmp_path, "c", seed=8)
    assert _history(tmp_path, "a") == _history(tmp_path, "b")
    assert _history(tmp_path, "a") != _history(tmp_path, "c")
    assert len(_history(tmp_path, "a")) == 12


@pytest.mark.parametrize("sampler", ["tpe", "cmaes", "random"])
def test_paper_gains_are_trial_zero_and_the_best_is_no_worse(short_files, tmp_path, sampler):
    result = _tune(short_files, tmp_path, sampler, sampler=sampler, trials=8)
    first = _trials(f"sqlite:///{tmp_path / sampler}.db", "s")[0]
    assert first.user_attrs["paper"] is True
    assert first.params == search_space("abca").encode(result.paper_gains)
    assert first.value == result.paper_value
    assert result.best_value <= result.paper_value


def test_trials_is_the_total_a_rerun_tops_up(short_files, tmp_path):
    assert _tune(short_files, tmp_path, "t", trials=6).new_trials == 6
    second = _tune(short_files, tmp_path, "t", trials=10)
    assert (second.trials, second.new_trials) == (10, 4)
    assert _tune(short_files, tmp_path, "t", trials=10).new_trials == 0
    history = _history(tmp_path, "t")
    assert [n for n, *_ in history] == list(range(10))
    params = [tuple(sorted(p.items())) for _, _, p, _ in history]
    assert len(set(params)) == len(params)  # the resumed sampler does not replay the first run


def test_timeout_stops_after_the_running_batch(short_files, tmp_path):
    result = _tune(short_files, tmp_path, "to", trials=1000, batch=3, timeout=1e-3)
    assert result.trials == 3


def test_a_small_real_tuning_beats_the_paper_gains(short_files, tmp_path):
    result = _tune(short_files, tmp_path, "real", trials=48, batch=16, seed=0)
    assert result.best_value < result.paper_value
    # the gains file reproduces the objective through its TOML round trip
    gs = read_gains_file(tmp_path / "real.toml", "abca")
    again = _objective(short_files).evaluate([gs.gains])[0]
    assert again.value == result.best_value
    assert again.u_demand_max_abs <= 10.0 and again.sat_fraction <= 0.01
    prov = gs.provenance
    assert prov["trial"] == result.best_number and prov["objective"] == result.best_value
    assert prov["seed"] == 0 and prov["scenarios"] == ["short-sine", "short-step"]
    assert set(prov) >= {"tunebench", "study", "metric", "aggregate", "sampler", "date"}


@pytest.mark.slow
def test_the_committed_abca_gains_are_reproduced(tmp_path):
    """results/gains/abca.toml is what its provenance says (same seed, budget, batch)."""
    committed = read_gains_file(REPO / "results" / "gains" / "abca.toml", "abca")
    prov = committed.provenance
    result = tune_controller(
        "abca",
        scenarios=prov["scenarios"],
        metric=prov["metric"],
        aggregate=prov["aggregate"],
        u_limit=prov["u_limit"],
        sampler=prov["sampler"],
        batch=prov["batch"],
        trials=prov["trials"],
        seed=prov["seed"],
        storage=f"sqlite:///{tmp_path / 'r.db'}",
        out=tmp_path / "abca.toml",
    )
    assert (result.best_number, result.best_value) == (prov["trial"], prov["objective"])
    assert result.best_gains == committed.gains


def test_journal_storage(short_files, tmp_path):
    path = tmp_path / "j" / "studies.log"
    path.parent.mkdir()  # a journal's folder is not created (issue 25, defect 11)
    tune_controller(
        "pid", scenarios=short_files[:1], trials=5, batch=2, seed=1, storage=f"journal:{path}",
        study="j", out=tmp_path / "pid.toml",
    )  # fmt: skip
    storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))
    trials = optuna.load_study(study_name="j", storage=storage).trials
    assert [t.number for t in trials] == list(range(5))


# --- the command line --------------------------------------------------------------------------


def _cli(*args: str):
    return runner.invoke(app, list(args))


def test_tune_command_writes_gains_and_shows_the_table(short_files, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = [
        "tune",
        "pid",
        "-s",
        short_files[0],
        "-s",
        short_files[1],
        "--trials",
        "6",
        "--batch",
        "3",
    ]
    result = _cli(*args, "--seed", "1")
    assert result.exit_code == 0, result.stderr
    assert "paper" in result.stdout and "tuned" in result.stdout
    assert "objective: rms (mean)" in result.stdout
    doc = tomllib.loads((tmp_path / "results" / "gains" / "pid.toml").read_text())
    assert doc["controller"] == "pid" and set(doc["gains"]) == {"kp", "ki", "kd"}
    assert doc["provenance"]["study"] == "pid-rms-mean-short-sine+short-step"
    assert (tmp_path / "results" / "studies.db").is_file()
    again = _cli(*args)
    assert again.exit_code == 0 and "(0 new" in again.stdout


BAD = [
    (["tune", "nope"], "unknown controller 'nope'"),
    (["tune", "openloop"], "has no search space"),
    (["tune", "abca", "--sampler", "sobol"], "unknown sampler 'sobol'"),
    (["tune", "abca", "--metric", "mean"], "unknown metric 'mean'"),
    (["tune", "abca", "--aggregate", "median"], "unknown aggregate 'median'"),
    (["tune", "abca", "--trials", "0"], "--trials must be > 0"),
    (["tune", "abca", "--batch", "-1"], "--batch must be > 0"),
    (["tune", "abca", "--timeout", "0"], "--timeout must be > 0"),
    (["tune", "abca", "--seed", "-3"], "--seed must be in"),
    (["tune", "abca", "--u-limit", "0"], "--u-limit must be > 0"),
    (["tune", "abca", "--lease", "0"], "--lease must be > 0"),
    (["tune", "abca", "--out", "."], "is a folder"),
    (["tune", "abca", "-s", "no-such-scenario"], "unknown scenario 'no-such-scenario'"),
    (["tune", "abca", "--storage", "nosuchdialect://x"], "cannot open storage"),
]


@pytest.mark.parametrize(("args", "message"), BAD)
def test_bad_input_is_one_line_exit_2_and_touches_nothing(args, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = _cli(*args)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
    assert "Traceback" not in result.output
    assert not (tmp_path / "results").exists()


def test_unopenable_sqlite_file_is_one_line(tmp_path):
    (tmp_path / "not-a-db").write_text("plain text, not SQLite\n" * 100)
    result = _cli("tune", "pid", "--storage", f"sqlite:///{tmp_path / 'not-a-db'}")
    assert result.exit_code == 2
    assert result.stderr.startswith("error: cannot") and len(result.stderr.splitlines()) == 1
    assert (tmp_path / "not-a-db").read_text() == "plain text, not SQLite\n" * 100


@pytest.mark.skipif(importlib.util.find_spec("torch") is not None, reason="torch is installed")
def test_gp_without_torch_says_what_is_missing():
    result = _cli("tune", "abca", "--sampler", "gp")
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        "error: sampler 'gp' needs PyTorch, which is not installed: pip install torch"
    )


def _study_state(url: str, name: str):
    study = optuna.load_study(study_name=name, storage=url)
    return study.user_attrs, [(t.number, t.params, t.value) for t in study.trials]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["abca"], "tunes 'pid', not 'abca'"),
        (
            ["pid", "--metric", "iae"],
            "optimises rms (mean) over short-sine with |u| <= 10.0 V, sat_fraction <= 0.01,"
            " nominal plant, not iae (mean)",
        ),
        (["pid", "--u-limit", "5"], "not rms (mean) over short-sine with |u| <= 5.0 V,"),
        (["pid", "--max-sat-fraction", "0.5"], "sat_fraction <= 0.5, nominal plant; use another"),
    ],
)
def test_an_existing_study_for_something_else_is_refused_untouched(
    short_files, tmp_path, args, message
):
    url = f"sqlite:///{tmp_path / 's.db'}"
    common = [
        "-s",
        short_files[0],
        "--storage",
        url,
        "--study",
        "x",
        "--out",
        str(tmp_path / "g.toml"),
    ]
    assert _cli("tune", "pid", *common, "--trials", "3", "--batch", "3").exit_code == 0
    before = _study_state(url, "x")
    result = _cli("tune", *args, *common, "--trials", "6")
    assert result.exit_code == 2 and message in result.stderr
    assert len(result.stderr.splitlines()) == 1
    assert _study_state(url, "x") == before


def test_another_search_space_is_refused_untouched(short_files, tmp_path):
    url = f"sqlite:///{tmp_path / 's.db'}"
    study = optuna.create_study(storage=url, study_name="x")
    attrs = {
        "search_space": {"controller": "pid", "params": {"kp": [1.0, 2.0, True]}, "anchor": {}},
        "objective": {},
        "created_by": "tunebench 0.0.1",
    }
    study.set_user_attr("tunebench", attrs)
    result = _cli("tune", "pid", "-s", short_files[0], "--storage", url, "--study", "x")
    assert result.exit_code == 2
    assert "has another search space for pid (made by tunebench 0.0.1)" in result.stderr
    assert _study_state(url, "x") == ({"tunebench": attrs}, [])


def test_a_foreign_study_with_trials_is_refused(short_files, tmp_path):
    url = f"sqlite:///{tmp_path / 's.db'}"
    study = optuna.create_study(storage=url, study_name="x")
    study.optimize(lambda t: t.suggest_float("a", 0, 1), n_trials=2)
    result = _cli("tune", "pid", "-s", short_files[0], "--storage", url, "--study", "x")
    assert result.exit_code == 2 and "was not made by tunebench tune" in result.stderr
    assert len(_trials(url, "x")) == 2


# --- interrupted runs: a killed process, Ctrl-C ------------------------------------------------


def _start(short_files, tmp_path, url):
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [
        sys.executable, "-m", "tunebench", "tune", "pid", "-s", short_files[0],
        "--trials", "100000", "--batch", "2", "--seed", "5", "--storage", url, "--study", "k",
        "--out", str(tmp_path / "g.toml"),
    ]  # fmt: skip
    # a pytest started in the background of a non-interactive shell hands SIGINT down ignored,
    # and the Ctrl-C test would then time out: give the CLI the disposition a terminal gives
    return subprocess.Popen(
        cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip


def _wait_for_trials(proc, url, n):
    deadline = time.monotonic() + 120
    while True:
        try:
            if len(_trials(url, "k")) >= n:
                return
        except KeyError:  # the study is not created yet
            pass
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "the tuning subprocess stored no trials"
        time.sleep(0.2)


def test_resume_after_the_process_is_killed(short_files, tmp_path):
    url = f"sqlite:///{tmp_path / 'k.db'}"
    proc = _start(short_files, tmp_path, url)
    _wait_for_trials(proc, url, 10)
    proc.kill()
    proc.wait()
    before = _trials(url, "k")
    kept = [t for t in before if t.state in FINISHED]
    open_claims = [t for t in before if t.state == TrialState.RUNNING]
    # what a kill leaves: finished trials, and the claims of the batch it was on (at most one
    # batch of 2), which have no parameters
    assert len(open_claims) <= 2 and all(not t.params for t in open_claims)
    n = len(kept) + 6
    result = _cli(
        "tune", "pid", "-s", short_files[0], "--trials", str(n), "--batch", "4", "--seed", "5",
        "--storage", url, "--study", "k", "--out", str(tmp_path / "g.toml"),
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    trials = _trials(url, "k")
    finished = [t for t in trials if t.state in FINISHED]
    assert len(finished) == n
    assert not [t for t in trials if t.state == TrialState.RUNNING]
    # the dead worker's claims were retired on the same host at once (no lease to wait out)
    retired = [t for t in trials if t.state == TrialState.PRUNED]
    assert [t.number for t in retired] == [t.number for t in open_claims]
    assert all(not t.params for t in retired)
    assert [(t.number, t.params) for t in finished[: len(kept)]] == [
        (t.number, t.params) for t in kept
    ]
    params = [tuple(sorted(t.params.items())) for t in finished]
    assert len(set(params)) == n
    assert sum(bool(t.user_attrs.get("paper")) for t in trials) == 1


def test_ctrl_c_keeps_the_finished_trials_and_says_so(short_files, tmp_path):
    url = f"sqlite:///{tmp_path / 'k.db'}"
    proc = _start(short_files, tmp_path, url)
    _wait_for_trials(proc, url, 4)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    trials = _trials(url, "k")
    kept = [t for t in trials if t.state in FINISHED]
    assert not [t for t in trials if t.state == TrialState.RUNNING]  # its claims given back
    assert err.decode().strip().splitlines()[-1] == (
        f"interrupted: study 'k' keeps {len(kept)} finished trials; run the same command to"
        f" resume; best so far written to {tmp_path / 'g.toml'}"
    )
    # the best-so-far file is the best finished trial, written atomically
    gains = read_gains_file(tmp_path / "g.toml", "pid")
    best = min((t for t in kept if t.state == TrialState.COMPLETE), key=lambda t: t.value)
    assert gains.provenance["trial"] == best.number
