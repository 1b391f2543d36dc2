"""tune's TPE sampler: the same points as Optuna's own TPESampler, bit for bit.

:class:`~tunebench.tuning.samplers.CachedTPESampler` keeps finished trials' parameters converted
between asks. It is run here side by side with the installed Optuna's ``TPESampler`` on the tune
loop's ask-and-tell (batches asked at once under constant liar, an enqueued first trial, trials told
COMPLETE, FAIL, PRUNED with a bound, over a constraint, and a trial with only some of the
parameters); every trial's parameters and values must be equal, not close. A cache that mixed up two
studies, or reordered or dropped a trial, changes the points drawn after it.

End to end, a small seeded ``tune`` on SQLite must give every trial of the study recorded at
3e94c04 (before this sampler and the bulk storage writes): the same parameters and values. The
values come from the simulator too: a change of its exact arithmetic fails this test as well.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import optuna
import pytest
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState

from tunebench.tuning.loop import tune_controller
from tunebench.tuning.samplers import CachedTPESampler, log_ndtr, make_sampler

REFERENCE = Path(__file__).parent / "data" / "tune_reference.json"

SPACE = {
    f"g{i}": FloatDistribution(10.0 ** -(2 + i % 3), 10.0 ** (2 + i % 2), log=True)
    for i in range(6)
}


def _run(sampler: optuna.samplers.BaseSampler, n_objectives: int, trials: int = 96, batch=16):
    """The tune loop's use of a sampler on an in-memory study, with a cheap objective."""
    study = optuna.create_study(directions=["minimize"] * n_objectives, sampler=sampler)
    study.enqueue_trial({k: 1.0 for k in SPACE}, user_attrs={"paper": True})
    study.add_trial(  # a finished trial with only some of the parameters: left out by TPE
        optuna.trial.create_trial(
            params={"g0": 2.0}, distributions={"g0": SPACE["g0"]}, values=[0.5] * n_objectives
        )
    )
    while len(study.trials) < trials:
        asked = [study.ask(SPACE) for _ in range(batch)]
        for trial in asked:
            x = np.log([trial.params[k] for k in SPACE])
            values = [float(np.sum((x - 0.3 * j) ** 2)) for j in range(n_objectives)]
            if trial.number % 17 == 5:
                study.tell(trial, state=TrialState.FAIL)
            elif trial.number % 13 == 3 and n_objectives == 1:
                trial.report(values[0], 7)
                study.tell(trial, state=TrialState.PRUNED)
            else:
                if trial.number % 7 == 2:
                    trial.set_constraint("u", values[0] / 10)
                study.tell(trial, values)
    return [(t.number, t.state, t.params, t.values) for t in study.get_trials(deepcopy=False)]


@pytest.mark.parametrize("n_objectives", [1, 2])
@pytest.mark.parametrize("seed", [0, 3])
def test_the_cached_sampler_draws_what_optuna_draws(n_objectives, seed):
    options = {"seed": seed, "constant_liar": True, "multivariate": True}
    ours = _run(CachedTPESampler(**options), n_objectives)
    theirs = _run(optuna.samplers.TPESampler(**options), n_objectives)
    assert len(ours) >= 96
    assert ours == theirs
    # the comparison has teeth: TPE drew these (not the random start), and another seed differs
    assert ours != _run(optuna.samplers.TPESampler(**{**options, "seed": seed + 1}), n_objectives)


def test_tune_uses_the_cached_sampler():
    sampler = make_sampler("tpe", 0, 64)
    assert isinstance(sampler, CachedTPESampler)
    assert (sampler._constant_liar, sampler._multivariate) == (True, True)


def test_the_cache_follows_the_study():
    """One sampler on two studies: the second's trials are not taken for the first's."""
    sampler = CachedTPESampler(seed=0, constant_liar=True, multivariate=True)
    first = _run(sampler, 1, trials=32)
    second = _run(sampler, 1, trials=32)
    plain = optuna.samplers.TPESampler(seed=0, constant_liar=True, multivariate=True)
    assert (first, second) == (_run(plain, 1, trials=32), _run(plain, 1, trials=32))


def test_a_seeded_tune_gives_the_trials_recorded_before_the_speed_ups(short_files, tmp_path):
    url = f"sqlite:///{tmp_path / 'r.db'}"
    tune_controller(
        "abca", scenarios=short_files, trials=48, batch=16, seed=0, storage=url, study="s",
        out=tmp_path / "g.toml",
    )  # fmt: skip
    trials = optuna.load_study(study_name="s", storage=url).get_trials(deepcopy=False)
    got = [
        {
            "number": t.number,
            "state": t.state.name,
            "params": {k: float(v).hex() for k, v in t.params.items()},
            "values": None if t.values is None else [float(v).hex() for v in t.values],
        }
        for t in trials
    ]
    recorded = json.loads(REFERENCE.read_text())["trials"]
    assert len(got) == len(recorded) == 48
    assert sum(t["state"] == "COMPLETE" for t in got) > 40
    assert got == recorded


def test_log_ndtr_gives_optunas_double_for_every_input():
    """tune's compiled log Phi against the function it stands in for (Optuna's, one element at
    a time in Python): equal bits on each of its branches, their edges and special values."""
    from optuna.samplers._tpe import _truncnorm

    rng = np.random.default_rng(0)
    edges = np.array([6.0, -20.0, -1.0, 1.0, 0.0, -0.0, 38.0, -38.0, -1e10, 5e-324])
    a = np.concatenate(
        [
            rng.uniform(-60.0, 12.0, 200_000),  # the asymptotic series below -20, erfc, erf
            rng.normal(0.0, 3.0, 100_000),
            rng.uniform(-20.5, -19.5, 20_000),
            rng.uniform(5.5, 6.5, 20_000),
            edges,
            np.nextafter(edges, np.inf),
            np.nextafter(edges, -np.inf),
            [np.inf, -np.inf, np.nan],
        ]
    )
    _truncnorm._log_ndtr_single.cache_clear()
    with np.errstate(invalid="ignore"):
        theirs = _truncnorm._log_ndtr(a)
    ours = log_ndtr(a)
    assert ours.dtype == np.float64 and ours.shape == a.shape
    same = (ours.view(np.int64) == theirs.view(np.int64)) | (np.isnan(ours) & np.isnan(theirs))
    assert same.all(), a[~same][:5]
    # every branch taken: the series below -20, -Phi(-a) above 6 (negative, not log's 0)
    assert np.isfinite(theirs[a < -20]).any() and (theirs[(a > 6) & (a < 8)] < 0).all()
    grid = a[: 40 * 1000].reshape(40, 1000)[:, ::3]  # a strided 2-d view keeps its shape
    assert np.array_equal(log_ndtr(grid), _truncnorm._log_ndtr(grid))


def test_the_sampler_puts_optunas_functions_back():
    """The swap lasts while the sampler draws: afterwards Optuna's own TPESampler, and its
    truncated normal, run Optuna's code."""
    from optuna.samplers._tpe import _truncnorm
    from optuna.samplers._tpe import sampler as tpe

    before = (_truncnorm._log_ndtr, tpe._get_infeasible_trial_score)
    _run(CachedTPESampler(seed=0, constant_liar=True, multivariate=True), 1, trials=32)
    assert (_truncnorm._log_ndtr, tpe._get_infeasible_trial_score) == before
    assert before[0].__module__ == _truncnorm.__name__
