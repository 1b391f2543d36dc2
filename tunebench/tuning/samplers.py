"""The samplers ``tunebench tune`` offers, and the TPE it uses by default.

    make_sampler("tpe", seed, batch) -> CachedTPESampler

:class:`CachedTPESampler` is Optuna's multivariate TPE under constant liar, drawing Optuna's
points bit for bit, with three of its costs cut (tests/test_sampler.py runs it side by side with
``optuna.samplers.TPESampler``; ``python benchmarks/tuning.py --sampler-direct`` times both):

- a finished trial's parameters are converted to the estimators' representation once, not at
  every ask (:meth:`CachedTPESampler._get_internal_repr`);
- a finished trial's infeasibility score (the sum of its violated constraints, which Optuna
  reads back from the trial's system attributes at every ask) is computed once;
- ``log Phi(a)``, which Optuna's truncated normal evaluates one element at a time in Python
  (``_truncnorm._log_ndtr``: 1.8 million calls per 1000 trials, in the Newton steps that draw
  the candidates), is evaluated by :func:`log_ndtr`: Optuna's formula, the same libm ``erf``,
  ``erfc`` and ``log``, compiled; the same double for every input (tested on millions).

The last two replace a function of Optuna's private modules while this sampler draws (and
put it back after): a process-wide swap, so the replacements are pure functions that give
Optuna's numbers (the score falls back to Optuna's own outside the drawing thread). If a
later Optuna renames them, nothing is swapped and the sampler is Optuna's, only slower.
"""

from __future__ import annotations

import contextlib
import importlib.util
import math
import threading
from collections.abc import Iterator
from typing import Any

import numba as nb
import numpy as np
import optuna
from optuna.samplers._tpe import _truncnorm
from optuna.samplers._tpe import sampler as _tpe
from optuna.trial import FrozenTrial

from tunebench.errors import TuneError

__all__ = ["SAMPLERS", "CachedTPESampler", "log_ndtr", "make_sampler", "sampler_seed"]

SAMPLERS: tuple[str, ...] = ("tpe", "cmaes", "gp", "random", "nsga2")


def make_sampler(name: str, seed: int, batch: int) -> optuna.samplers.BaseSampler:
    """tpe: multivariate TPE with constant liar (a batch asked at once stays diverse), Optuna's
    with a cache that draws the same points (:class:`CachedTPESampler`);
    cmaes: CMA-ES with one generation per batch, centred on the paper's gains (every
    range is symmetric about them in log scale, and CMA-ES starts at the centre);
    gp: Gaussian-process BO (needs PyTorch); random: uniform in the (log) space;
    nsga2: NSGA-II with one generation per batch (for several objectives; it reads the
    constraints, so infeasible trials lose to feasible ones)."""
    if name == "tpe":
        return CachedTPESampler(seed=seed, constant_liar=True, multivariate=True)
    if name == "cmaes":
        if importlib.util.find_spec("cmaes") is None:
            raise TuneError("sampler 'cmaes' needs the cmaes package: pip install cmaes")
        return optuna.samplers.CmaEsSampler(seed=seed, popsize=max(batch, 2))
    if name == "gp":
        if importlib.util.find_spec("torch") is None:
            raise TuneError("sampler 'gp' needs PyTorch, which is not installed: pip install torch")
        return optuna.samplers.GPSampler(seed=seed, deterministic_objective=True)
    if name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if name == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=max(batch, 2))
    raise TuneError(f"unknown sampler {name!r} (samplers: {', '.join(SAMPLERS)})")


def sampler_seed(seed: int, first_claim: int) -> int:
    """A worker's sampler seed: ``seed`` for the study's first claim, else a stream of its own.

    ``first_claim`` is the number of the worker's first claimed trial, unique in the study and
    recorded in its run (``stream``). Re-seeding a second worker, or a resumed run, with the bare
    seed would replay the first run's random start and evaluate the same points again. For a
    single worker the first claim is the number of trials already stored, as before claims.
    """
    if first_claim == 0:
        return seed
    return int(np.random.SeedSequence([seed, first_claim]).generate_state(1)[0])


# --- log Phi, as Optuna's truncated normal computes it -----------------------------------------

_SQRT_HALF = 1 / 2**0.5  # Optuna's constants, formed as it forms them


@nb.njit(cache=True, inline="always")
def _ndtr(a):
    """Phi(a), Optuna's ``_truncnorm._ndtr_single``: erfc in the tails, erf in between."""
    x = a / 2**0.5
    if x < -_SQRT_HALF:
        return 0.5 * math.erfc(-x)
    if x < _SQRT_HALF:
        return 0.5 + 0.5 * math.erf(x)
    return 1.0 - 0.5 * math.erfc(x)


@nb.njit(cache=True)
def _log_ndtr_above_minus_20(a, out):
    """log Phi(a) for every a > -20 of a flat array, as Optuna's ``_log_ndtr_single``
    (-Phi(-a) above 6, log Phi(a) below); the others are left for Optuna's own function."""
    for j in range(a.size):
        v = a[j]
        if v > 6:
            out[j] = -_ndtr(-v)
        elif v > -20:
            out[j] = math.log(_ndtr(v))
    return out


def log_ndtr(a: np.ndarray) -> np.ndarray:
    """log Phi(a) elementwise, the double Optuna's ``_truncnorm._log_ndtr`` gives.

    Compiled for a > -20; at or below -20 (and NaN), where Optuna sums an asymptotic series
    with Python's ``**`` (libm's pow, which a compiler would turn into a product), each element
    goes to Optuna's own ``_log_ndtr_single``: rare (a candidate 20 standard deviations from a
    kernel's bound), and its numbers, errors included, stay Optuna's.
    """
    a = np.asarray(a, dtype=float)
    flat = np.ascontiguousarray(a).ravel()
    out = _log_ndtr_above_minus_20(flat, np.empty_like(flat))
    for j in np.flatnonzero(~(flat > -20)):
        out[j] = _truncnorm._log_ndtr_single(float(flat[j]))
    return out.reshape(a.shape)


# --- TPE -----------------------------------------------------------------------------------------

_NUMERICAL = (optuna.distributions.FloatDistribution, optuna.distributions.IntDistribution)
# Optuna's private functions swapped while CachedTPESampler draws: (module, name)
_LOG_NDTR = (_truncnorm, "_log_ndtr")
_INFEASIBILITY = (_tpe, "_get_infeasible_trial_score")


class CachedTPESampler(optuna.samplers.TPESampler):
    """Optuna's TPESampler, drawing the same points, with what a finished trial contributes
    to each ask (its parameters in the estimators' representation, its infeasibility score)
    kept between asks, and Optuna's ``log Phi`` compiled (:func:`log_ndtr`).

    Every ask rebuilds both Parzen estimators from all the trials (constant liar adds the
    running ones), and Optuna converts every parameter of every trial again for each: with
    1000 trials of 15 gains, 7.5 million conversions, a sixth of the sampler's time. A finished
    trial's parameters and constraints never change, so its row and score are computed once;
    a running trial's (the liar's, from its system attributes) at every ask, as Optuna does.
    The arrays hold the same floats in the same order, so the estimators, and the points
    drawn, are Optuna's bit for bit (tests/test_sampler.py runs both side by side). A space
    with a categorical parameter (Optuna keeps its choices as integers) is left to Optuna.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._rows: dict[tuple[Any, ...], dict[int, tuple[float, ...]]] = {}
        self._scores: dict[int, float] = {}
        self._rows_of: tuple[Any, int] | None = None  # the study the caches belong to
        self._drawing: int | None = None  # the thread in _sample

    def _caches_for(self, study: optuna.Study) -> None:
        owner = self._rows_of
        if owner is None or owner[0] is not study._storage or owner[1] != study._study_id:
            self._rows, self._scores = {}, {}
            self._rows_of = (study._storage, study._study_id)

    def _sample(
        self,
        study: optuna.Study,
        trial: FrozenTrial,
        search_space: dict[str, optuna.distributions.BaseDistribution],
    ) -> dict[str, Any]:
        self._caches_for(study)
        with _swapped({_LOG_NDTR: log_ndtr, _INFEASIBILITY: self._infeasibility}):
            self._drawing = threading.get_ident()
            try:
                return super()._sample(study, trial, search_space)
            finally:
                self._drawing = None

    def _infeasibility(self, trial: FrozenTrial) -> float:
        """Optuna's ``_get_infeasible_trial_score``, kept per finished trial of this study."""
        optunas = _ORIGINALS[_INFEASIBILITY]
        if self._drawing != threading.get_ident():  # another thread's Optuna, during the swap
            return optunas(trial)
        score = self._scores.get(trial._trial_id)
        if score is None:
            score = optunas(trial)
            if trial.state.is_finished():
                self._scores[trial._trial_id] = score
        return score

    def _get_internal_repr(
        self,
        trials: list[FrozenTrial],
        search_space: dict[str, optuna.distributions.BaseDistribution],
        study: optuna.Study,
    ) -> dict[str, np.ndarray]:
        if not all(isinstance(d, _NUMERICAL) for d in search_space.values()):
            return super()._get_internal_repr(trials, search_space, study)  # ints for choices
        self._caches_for(study)
        cached = self._rows.setdefault(tuple(search_space.items()), {})
        rows = []
        for trial in trials:
            row = cached.get(trial._trial_id)
            if row is None:
                params = self._get_params(trial, study)
                row = ()  # a trial without every parameter of the space is left out
                if search_space.keys() <= params.keys():
                    row = tuple(d.to_internal_repr(params[k]) for k, d in search_space.items())
                if trial.state.is_finished():
                    cached[trial._trial_id] = row
            if row:
                rows.append(row)
        if not rows:
            return {k: np.asarray([]) for k in search_space}
        columns = np.array(rows, dtype=float).T.copy()  # contiguous, as np.asarray(list) is
        return {k: columns[j] for j, k in enumerate(search_space)}


# Optuna's functions as imported, to call and to put back; a name this Optuna lacks is not
# swapped.
_ORIGINALS = {where: getattr(*where) for where in (_LOG_NDTR, _INFEASIBILITY) if hasattr(*where)}
_SWAP_LOCK = threading.RLock()


@contextlib.contextmanager
def _swapped(replacements: dict[tuple[Any, str], Any]) -> Iterator[None]:
    """Optuna's functions replaced by the given ones, and put back after (each name that
    Optuna still has; nested or concurrent uses put back Optuna's, never each other's)."""
    with _SWAP_LOCK:
        for (module, name), function in replacements.items():
            if (module, name) in _ORIGINALS:
                setattr(module, name, function)
        try:
            yield
        finally:
            for (module, name), optunas in _ORIGINALS.items():
                setattr(module, name, optunas)
