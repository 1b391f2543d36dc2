"""Several workers on one study: exact budgets, dead workers, the paper's trial once, seeds.

The in-process tests drive two :class:`~tunebench.tuning.workers.Worker` objects by hand through the
interleavings that broke the budget; the slow ones run real ``tunebench tune`` processes on
SQLite, a journal file and a throwaway PostgreSQL server, kill one with SIGKILL mid-run and
restart it.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import FrozenTrial, TrialState
from pgserver import find_pg_bin, throwaway_postgres

import tunebench as tb
from tunebench.tuning.loop import tune_controller
from tunebench.tuning.storage import open_storage
from tunebench.tuning.workers import CLAIM, PAPER, WORKER_PREFIX, Worker, read_view

REPO = Path(tb.__file__).resolve().parents[1]
FINISHED = (TrialState.COMPLETE, TrialState.FAIL)


def _study(url: str, name: str = "w"):
    storage = open_storage(url)
    study = optuna.create_study(storage=storage, study_name=name)
    return storage, study._study_id


# --- the claim rule, in process ----------------------------------------------------------------


def test_racing_claims_never_exceed_the_budget(tmp_path):
    storage, sid = _study(f"sqlite:///{tmp_path / 'c.db'}")
    a, b = Worker(storage, sid, budget=5), Worker(storage, sid, budget=5)
    stale = read_view(storage, sid)  # both read the empty study before either claims
    kept_a, paper_a, _ = a.claim(4, stale)
    kept_b, paper_b, _ = b.claim(4, stale)
    assert [t.number for t in kept_a] == [0, 1, 2, 3]
    assert [t.number for t in kept_b] == [4]  # the rest of B's claims were given back
    states = [t.state for t in storage.get_all_trials(sid)]
    assert states == [TrialState.RUNNING] * 5 + [TrialState.PRUNED] * 3
    # both asked for the paper's gains; the lower claim keeps it
    assert (paper_a, paper_b) == (True, False)
    assert storage.get_trial(kept_b[0]._trial_id).system_attrs[PAPER] is False


def test_a_finished_trial_counts_whatever_its_number(tmp_path):
    storage, sid = _study(f"sqlite:///{tmp_path / 'c.db'}")
    a, b = Worker(storage, sid, budget=3), Worker(storage, sid, budget=3)
    (first,), _, _ = a.claim(1, read_view(storage, sid))
    stale = read_view(storage, sid)  # sees A's running claim 0: 2 left
    _finish(a, first)
    kept, _, _ = b.claim(2, stale)
    assert [t.number for t in kept] == [1, 2]
    c = Worker(storage, sid, budget=3)
    assert c.claim(5, stale)[0] == []  # 1 finished + 2 claimed: nothing left


def _finish(worker: Worker, claim: FrozenTrial, value: float = 1.0) -> None:
    told = optuna.trial.create_trial(
        params={"x": value}, distributions={"x": optuna.distributions.FloatDistribution(0, 9)},
        value=value,
    )  # fmt: skip
    assert worker.finish([claim], [told]) == [True]


def _batch(worker: Worker, storage, sid: int) -> list[FrozenTrial]:
    """Claim up to four trials and finish them as a tune batch would: parameters, attributes, a
    constraint, a FAIL and an early abort's PRUNED with its bound; the stored trials."""
    claims, paper, _ = worker.claim(4, read_view(storage, sid))
    dist = optuna.distributions.FloatDistribution(1e-3, 1e3, log=True)
    told = []
    for i in range(len(claims)):
        kwargs = {"state": TrialState.COMPLETE, "value": 0.1 * i + 1 / 3}
        if i == 1:
            kwargs = {"state": TrialState.FAIL}
        if i == 2:
            kwargs = {"state": TrialState.PRUNED, "intermediate_values": {17: 2.5}}
        told.append(optuna.trial.create_trial(
            params={"b": 10.0 ** (i - 1), "a": 1 / 7}, distributions={"b": dist, "a": dist},
            user_attrs={"scores": {"s1": 1 / 3, "s2": None}, "paper": paper and i == 0,
                        "aborted": i == 2},
            system_attrs={"constraints": [0.5]} if i == 3 else {}, **kwargs,
        ))  # fmt: skip
    assert worker.finish(claims, told) == [True] * len(claims)
    return storage.get_all_trials(sid)


def test_the_bulk_rdb_path_stores_what_optunas_own_api_stores(tmp_path):
    """Claims and finished trials written in bulk on SQLite equal those written one call at a
    time through Optuna's storage API (the in-memory storage's path), numbers included."""
    results = []
    for storage in (
        open_storage(f"sqlite:///{tmp_path / 'b.db'}"),
        optuna.storages.InMemoryStorage(),
    ):
        sid = optuna.create_study(storage=storage, study_name="b")._study_id
        worker = Worker(storage, sid, budget=7)
        _batch(worker, storage, sid)
        trials = _batch(worker, storage, sid)  # the last 3 of the budget
        results.append([
            (t.number, t.state, t.values, t.params, t.distributions, t.user_attrs,
             {k: v for k, v in t.system_attrs.items() if k != CLAIM}, t.intermediate_values,
             t.constraints, t.datetime_start is None, t.datetime_complete is None)
            for t in trials
        ])  # fmt: skip
    bulk, plain = results
    C, F, P = TrialState.COMPLETE, TrialState.FAIL, TrialState.PRUNED
    assert [row[:2] for row in bulk] == list(enumerate([C, F, P, C, C, F, P]))
    assert bulk == plain


@pytest.mark.parametrize("kind", ["sqlite", "journal"])
def test_a_claim_of_a_silent_worker_elsewhere_is_retired_after_its_lease(tmp_path, kind):
    url = f"sqlite:///{tmp_path / 'c.db'}" if kind == "sqlite" else f"journal:{tmp_path / 'j'}"
    storage, sid = _study(url)
    ghost = Worker(storage, sid, budget=4, lease=0.2)
    storage.set_study_system_attr(  # as if it ran on another machine and went silent
        sid, WORKER_PREFIX + ghost.token, {"host": "elsewhere", "pid": 1, "lease": 0.2, "beat": 7}
    )
    (claim,), _, _ = ghost.claim(1, read_view(storage, sid))
    me = Worker(storage, sid, budget=4)
    assert me.retire_dead(read_view(storage, sid)) == 0  # first sight starts its clock
    while me.retire_dead(read_view(storage, sid)) == 0:
        time.sleep(0.05)
    assert storage.get_trial(claim._trial_id).state == TrialState.PRUNED
    # the ghost comes back: its late result is refused instead of overshooting
    told = optuna.trial.create_trial(
        params={"x": 1.0}, distributions={"x": optuna.distributions.FloatDistribution(0, 9)},
        value=1.0,
    )  # fmt: skip
    assert ghost.finish([claim], [told]) == [False]
    assert storage.get_trial(claim._trial_id).params == {}


def test_a_live_worker_elsewhere_keeps_its_claims(tmp_path):
    storage, sid = _study(f"sqlite:///{tmp_path / 'c.db'}")
    other = Worker(storage, sid, budget=4, lease=0.2)
    other.host = "elsewhere"
    other.beat()
    other.claim(1, read_view(storage, sid))
    me = Worker(storage, sid, budget=4)
    for _ in range(5):
        other.beat()
        assert me.retire_dead(read_view(storage, sid)) == 0
        time.sleep(0.1)


def test_tune_waits_out_a_dead_claim_and_fills_the_budget(short_files, tmp_path):
    url = f"sqlite:///{tmp_path / 'c.db'}"
    space = tb.search_space("pid")
    storage = open_storage(url)
    tune_controller(
        "pid", scenarios=short_files[:1], trials=3, batch=3, seed=1, storage=url, study="s",
        out=tmp_path / "g.toml",
    )  # fmt: skip
    sid = storage.get_study_id_from_name("s")
    ghost = Worker(storage, sid, budget=6, lease=0.3)
    storage.set_study_system_attr(
        sid, WORKER_PREFIX + ghost.token, {"host": "elsewhere", "pid": 1, "lease": 0.3, "beat": 1}
    )
    ghost.claim(2, read_view(storage, sid))
    result = tune_controller(
        "pid", scenarios=short_files[:1], trials=6, batch=3, seed=1, storage=url, study="s",
        out=tmp_path / "g.toml", poll=0.05,
    )  # fmt: skip
    trials = storage.get_all_trials(sid)
    assert len([t for t in trials if t.state in FINISHED]) == 6 == result.trials
    assert [t.state for t in trials if t.system_attrs.get(CLAIM) == ghost.token] == [
        TrialState.PRUNED
    ] * 2
    assert all(space.contains(t.params) for t in trials if t.state in FINISHED)


def test_two_workers_with_one_seed_draw_different_points(short_files, tmp_path):
    """The second run on a study gets its own stream (seed and the number of its first claim),
    recorded in the study; a single worker's stream is the bare seed, as before."""
    url = f"sqlite:///{tmp_path / 'c.db'}"
    kw = dict(scenarios=short_files[:1], batch=4, seed=3, storage=url, study="s",
              out=tmp_path / "g.toml", sampler="random")  # fmt: skip
    tune_controller("pid", trials=4, **kw)
    tune_controller("pid", trials=8, **kw)
    study = optuna.load_study(study_name="s", storage=url)
    runs = sorted(
        (v for k, v in study.user_attrs.items() if k.startswith("run:")), key=lambda r: r["stream"]
    )
    assert [(r["seed"], r["stream"], r["trials"]) for r in runs] == [(3, 0, 4), (3, 4, 4)]
    assert runs[0]["sampler_seed"] == 3 and runs[1]["sampler_seed"] != 3
    params = [tuple(sorted(t.params.items())) for t in study.trials]
    assert len(set(params)) == 8


# --- real processes ----------------------------------------------------------------------------


def _worker(
    url: str, scenario: str, out: Path, trials: int, log: Path, extra: tuple[str, ...] = ()
) -> subprocess.Popen:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [
        sys.executable, "-m", "tunebench", "tune", "pid", "-s", scenario, "--trials", str(trials),
        "--batch", "3", "--seed", "0", "--storage", url, "--study", "many", "--out", str(out),
        *extra,
    ]  # fmt: skip
    return subprocess.Popen(cmd, env=env, stdout=log.open("wb"), stderr=subprocess.STDOUT)


class _Watch:
    """The study as the workers write it, read through one storage opened once (opening one per
    look takes a good part of a second on PostgreSQL: longer than three workers take to finish
    the budget on a warm cache, which would kill a worker that has already finished)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.storage: optuna.storages.BaseStorage | None = None

    def _study_id(self) -> int | None:
        if self.storage is None:
            self.storage = open_storage(self.url)
        try:
            return self.storage.get_study_id_from_name("many")
        except KeyError:
            return None

    def finished(self) -> int:
        sid = self._study_id()
        if sid is None:
            return 0
        return len(self.storage.get_all_trials(sid, deepcopy=False, states=FINISHED))

    def streams(self) -> int:
        """Runs that have claimed trials (a run records its sampler stream at its first claim)."""
        sid = self._study_id()
        if sid is None:
            return 0
        attrs = self.storage.get_study_user_attrs(sid)
        return sum("sampler_seed" in v for k, v in attrs.items() if k.startswith("run:"))


def _six_seconds(short_files: list[str], tmp_path: Path) -> Path:
    """6 s loops (not the 2 s of short_files): slow enough that all three workers claim trials
    before the others have finished the budget, on an idle machine too."""
    scenario = tmp_path / "six.toml"
    text = Path(short_files[0]).read_text()
    scenario.write_text(text.replace("duration = 2.0", "duration = 6.0"))
    return scenario


def _run_many(url: str, short_files: list[str], tmp_path: Path, trials: int = 90) -> None:
    """Three workers started together on a fresh storage; one killed mid-run and restarted."""
    logs = [tmp_path / f"w{i}.log" for i in range(4)]
    scenario = _six_seconds(short_files, tmp_path)
    procs = [_worker(url, str(scenario), tmp_path / "g.toml", trials, logs[i]) for i in range(3)]
    deadline = time.monotonic() + 300
    watch = _Watch(url)
    # kill mid-run: once 9 trials are stored and all three workers have claimed trials (a
    # worker still starting up when the others reach 9 would otherwise die before it began)
    while watch.finished() < 9 or watch.streams() < 3:
        assert all(p.poll() is None for p in procs), [log.read_text() for log in logs]
        assert time.monotonic() < deadline, "the workers stored no trials"
        time.sleep(0.02)
    at_kill = watch.finished()
    procs[1].send_signal(signal.SIGKILL)
    # a kill mid-run, not of a worker that had already run out of work
    assert procs[1].wait() == -signal.SIGKILL and at_kill < trials, logs[1].read_text()
    procs.append(_worker(url, str(scenario), tmp_path / "g.toml", trials, logs[3]))
    for i, proc in enumerate(procs):
        if i != 1:
            assert proc.wait(timeout=300) == 0, logs[i].read_text()
    study = optuna.load_study(study_name="many", storage=open_storage(url))
    trials_ = study.get_trials(deepcopy=False)
    finished = [t for t in trials_ if t.state in FINISHED]
    assert len(finished) == trials
    assert not [t for t in trials_ if t.state in (TrialState.RUNNING, TrialState.WAITING)]
    params = [tuple(sorted(t.params.items())) for t in finished]
    assert len(set(params)) == trials
    assert sum(bool(t.user_attrs.get("paper")) for t in trials_) == 1
    assert all(not t.params for t in trials_ if t.state == TrialState.PRUNED)
    # four runs recorded, each with its own stream; the killed one never wrote its end
    runs = [v for k, v in study.user_attrs.items() if k.startswith("run:")]
    streams = [r["sampler_seed"] for r in runs if "sampler_seed" in r]
    assert len(runs) == 4 and len(streams) >= 3 and len(set(streams)) == len(streams)
    assert sum("ended" in r for r in runs) == 3


@pytest.mark.slow
def test_three_workers_on_sqlite(short_files, tmp_path):
    _run_many(f"sqlite:///{tmp_path / 'many.db'}", short_files, tmp_path)


@pytest.mark.slow
def test_three_workers_on_a_journal_file(short_files, tmp_path):
    _run_many(f"journal:{tmp_path / 'many.log'}", short_files, tmp_path)


@pytest.mark.slow
def test_three_workers_with_early_abort_never_stop_the_best(short_files, tmp_path):
    """``--early-abort 1`` with three workers on one study: a worker's threshold is the best it
    has read, which may be stale (another worker's better trial not yet read), never below
    the study's best. Checked, not argued: every stopped trial, simulated in full afterwards,
    is above its bound, its bound above its threshold, the threshold at or above the best."""
    url = f"sqlite:///{tmp_path / 'many.db'}"
    scenario = _six_seconds(short_files, tmp_path)
    logs = [tmp_path / f"w{i}.log" for i in range(3)]
    extra = ("--sampler", "random", "--early-abort", "1")
    procs = [_worker(url, str(scenario), tmp_path / "g.toml", 24, logs[i], extra) for i in range(3)]
    for proc, log in zip(procs, logs, strict=True):
        assert proc.wait(timeout=300) == 0, log.read_text()
    study = optuna.load_study(study_name="many", storage=open_storage(url))
    trials = study.get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    aborted = [t for t in trials if t.user_attrs.get("aborted")]
    assert len(complete) + len(aborted) + sum(t.state == TrialState.FAIL for t in trials) == 24
    assert aborted and all(t.state == TrialState.PRUNED for t in aborted)
    assert len({t.user_attrs["run"] for t in complete + aborted}) == 3  # all three worked
    best = min(t.value for t in complete)
    values = {t.value for t in complete}
    for t in aborted:
        a = t.user_attrs
        assert a["aborted_bound"] > a["aborted_threshold"] >= best
        assert a["aborted_threshold"] in values  # 1 x a best that was stored when it was read
    # the stopped trials in full, with the study's objective (a complete one gives its value)
    model = tb.load_scenario(str(scenario)).model
    space = tb.search_space("pid", model)
    objective = tb.Objective("pid", (tb.load_scenario(str(scenario)),))
    full = objective.evaluate([space.decode(t.params) for t in [complete[0], *aborted]])
    assert full[0].value == complete[0].value
    for t, ev in zip(aborted, full[1:], strict=True):
        assert ev.value is None or ev.value >= t.user_attrs["aborted_bound"] > best


@pytest.fixture(scope="module")
def postgres_url():
    """A throwaway server; skipped without the server binaries or psycopg, except in CI, where
    ``.ci/run`` sets TUNEBENCH_REQUIRE_POSTGRES=1 so that a missing server fails the run."""
    missing = ""
    if find_pg_bin() is None:
        missing = "no PostgreSQL server binaries (initdb, pg_ctl): apt-get install postgresql"
    elif importlib.util.find_spec("psycopg") is None:
        missing = "no psycopg: pip install -e '.[postgres]'"
    if missing and os.environ.get("TUNEBENCH_REQUIRE_POSTGRES") == "1":
        pytest.fail(missing)
    if missing:
        pytest.skip(missing)
    with throwaway_postgres() as url:
        yield url


@pytest.mark.slow
def test_three_workers_on_postgresql(postgres_url, short_files, tmp_path):
    _run_many(postgres_url, short_files, tmp_path)


@pytest.mark.slow
def test_three_controllers_start_together_on_a_fresh_sqlite_file(short_files, tmp_path):
    """`tune abca & tune bsmca & tune pid` on a fresh checkout: all three create the schema
    at once; each must start, and each study hold its budget."""
    url = f"sqlite:///{tmp_path / 'fresh.db'}"
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    procs = {
        name: subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tunebench",
                "tune",
                name,
                "-s",
                short_files[0],
                "--trials",
                "4",
                "--batch",
                "2",
                "--storage",
                url,
                "--out",
                str(tmp_path / f"{name}.toml"),
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        for name in ("abca", "bsmca", "pid")
    }
    for name, proc in procs.items():
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, f"{name}: {err.decode()}"
    storage = open_storage(url)
    for study in storage.get_all_studies():
        finished = storage.get_all_trials(study._study_id, states=FINISHED)
        assert len(finished) == 4, study.study_name
    assert len(storage.get_all_studies()) == 3
