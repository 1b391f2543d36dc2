"""Runners, chunk by chunk: how a batch is stepped, whichever kernel steps its members.

A runner holds some members of a batch in one kernel (the scalar kernel's threads,
:class:`tunebench.sim.scalar.ScalarRun`, or blocks of lanes of one width and controller,
:class:`tunebench.sim.blocks.Blocks`) and is resumable: ``members`` (the batch members it
runs, the order of what it returns), ``advance(n0, n1)`` (steps n0 .. n1 - 1),
``status(n1)`` (accumulators, steps done, divergence code), ``stop(mask, n1)`` (stop those
members after step n1 - 1) and ``results()`` (accumulators, final state, reason, step, trace
rows, trace). :func:`drive` steps every runner of a batch to the end, consulting an abort rule
between chunks; :func:`collect` gathers their results per member.
"""

from __future__ import annotations

import numpy as np

from tunebench.sim import metrics
from tunebench.sim.common import ABORTED, STATE_SIZE

__all__ = ["collect", "drive", "steps_done"]


def drive(runners, n_steps, chunk, abort=None) -> None:
    """Step every runner chunk by chunk to the longest member's end, or until no member runs
    (a batch that diverged early costs its divergence, not its nominal length); after each
    chunk ``abort`` (if any) sees the whole batch and names the members to stop."""
    batch = n_steps.shape[0]
    end = int(n_steps.max())
    for n0 in range(0, end, chunk):
        n1 = n0 + chunk
        for runner in runners:
            runner.advance(n0, n1)
        if n1 >= end:
            break
        acc = np.empty((batch, metrics.N_ACC))
        done = np.empty(batch, dtype=np.int64)
        reason = np.empty(batch, dtype=np.int64)
        for runner in runners:
            i = runner.members
            acc[i], done[i], reason[i] = runner.status(n1)
        if not ((reason == 0) & (done < n_steps)).any():
            break  # every member diverged, was stopped or is done: nothing left to step
        if abort is None:
            continue
        stop = np.asarray(abort(acc, done, reason), dtype=bool)
        stop &= (reason == 0) & (done < n_steps)
        if stop.any():
            for runner in runners:
                runner.stop(stop[runner.members], n1)


def collect(runners, batch, trace_out, trace_every) -> tuple:
    """The runners' results per member: (accumulators, state, reason, step, trace rows), and
    their traces written into ``trace_out``."""
    acc_out = np.empty((batch, metrics.N_ACC))
    state = np.empty((batch, STATE_SIZE))
    reason = np.zeros(batch, dtype=np.int64)
    step = np.full(batch, -1, dtype=np.int64)
    rows_out = np.zeros(batch, dtype=np.int64)
    for runner in runners:
        i = runner.members
        acc_out[i], state[i], reason[i], step[i], rows_out[i], trace = runner.results()
        if trace_every:
            trace_out[i] = trace
    return acc_out, state, reason, step, rows_out


def steps_done(reason: np.ndarray, step: np.ndarray, n1: int, n_steps: np.ndarray) -> np.ndarray:
    """Steps a member has run after the chunk ending at n1: to n1 (or its end) while running,
    to its divergence (step + 1), or to where it was stopped (its step)."""
    return np.where(
        reason == 0, np.minimum(n1, n_steps), np.where(reason == ABORTED, step, step + 1)
    )
