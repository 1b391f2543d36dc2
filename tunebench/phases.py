"""What a command shows of the long phases of its run, in a module that imports nothing heavy.

- **Compiling.** The command line sets :data:`COMPILE_SHOW` before a command runs; from then
  on every batch whose kernels are not compiled yet compiles them apart, in a child process,
  and says so through it (:func:`tunebench.sim.warmup.compile_missing`). Unset (the library,
  the tests), a batch compiles what it needs itself, as numba does.
- **How long.** Before ``check`` or ``tune`` simulates, :func:`check_work` estimates the run
  (closed loops x steps = member-steps, at :data:`NS_PER_MEMBER_STEP`) and refuses one above
  ``--max-member-steps``, as bench and simulate refuse a trace above ``--max-trace-mb``;
  :func:`describe_work` is the estimate in words, :func:`say_if_long` says a long one.
- **Progress.** :func:`progress_steps`: a bar on stderr advanced stage by stage.
"""

from __future__ import annotations

import contextlib
import sys
import warnings
from collections.abc import Callable, Iterator

from tunebench.errors import TunebenchError, TunebenchWarning

__all__ = [
    "COMPILE_SHOW",
    "NS_PER_MEMBER_STEP",
    "SAY_ABOVE_S",
    "LongRunWarning",
    "check_work",
    "compile_seconds",
    "describe_work",
    "progress_steps",
    "say_if_long",
]

# show(line): how the compile phase speaks; None: no compile phase (compile in the batch).
COMPILE_SHOW: list[Callable[[str], None] | None] = [None]
COMPILED = [0.0]  # seconds this process has waited for the compile phase


def compile_seconds() -> float:
    """Seconds this process has waited for the compile phase so far: what a run books as
    compiling, apart from simulating (``tune``'s summary)."""
    return COMPILED[0]


# --- how long a run takes, before it runs ----------------------------------------------------

# Wall ns per member-step (a loop's step) on 2 cores at large batches: exact mode 4.5-6.5 ms,
# fast 1.8-3.1 ms per 125 000-step loop (benchmarks/README.md, "exact ms/loop"); an estimate,
# rounded up.
NS_PER_MEMBER_STEP = {"exact": 50.0, "scalar": 50.0, "fast": 25.0}
SAY_ABOVE_S = 30.0  # an estimate above this is also said on stderr (a log sees it)


def _duration(seconds: float) -> str:
    if seconds < 1:
        return "under a second"
    if seconds < 90:
        return f"about {seconds:.0f} s"
    if seconds < 5400:
        return f"about {seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"about {seconds / 3600:.1f} h"
    return f"about {seconds / 86400:.3g} days"


def describe_work(loops: int, member_steps: float, mode: str = "exact") -> str:
    """``N closed loops, X member-steps: about T on 2 cores``."""
    seconds = member_steps * NS_PER_MEMBER_STEP[mode] * 1e-9
    return f"{loops:,} closed loops, {member_steps:.3g} member-steps: {_duration(seconds)}"


def check_work(
    loops: int,
    member_steps: float,
    limit: float,
    mode: str = "exact",
    remedy: str = "shorten the scenarios or use fewer samples",
) -> str:
    """The estimate of a run (:func:`describe_work`); refused (TunebenchError) above
    ``limit`` member-steps, naming ``--max-member-steps``."""
    said = describe_work(loops, member_steps, mode)
    if member_steps > limit:
        raise TunebenchError(
            f"the run would take {said}, above --max-member-steps {limit:.3g}; {remedy}, or"
            " raise --max-member-steps"
        )
    return said


class LongRunWarning(TunebenchWarning):
    """A run estimated to take longer than :data:`SAY_ABOVE_S`: said before it starts."""


def say_if_long(what: str, loops: int, member_steps: float, mode: str = "exact") -> None:
    """Warn (one ``warning:`` line on the command line) when the run's estimate is long."""
    if member_steps * NS_PER_MEMBER_STEP[mode] * 1e-9 > SAY_ABOVE_S:
        warnings.warn(f"{what}: {describe_work(loops, member_steps, mode)}", LongRunWarning, 2)


# --- progress ----------------------------------------------------------------------------------


@contextlib.contextmanager
def progress_steps(enabled: bool, total: int | None) -> Iterator[Callable[[str], None]]:
    """A rich progress bar on stderr, advanced by calling ``step(description)`` per stage
    (``total`` of them, None: not known before); none when stderr is not a terminal (a CI
    log would get a stray blank line, nothing else)."""
    if not enabled or not sys.stderr.isatty():
        yield lambda description: None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
    )

    columns = (
        SpinnerColumn(),
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=Console(stderr=True), transient=True) as progress:
        task = progress.add_task("starting", total=total)
        started = False

        def step(description: str) -> None:
            nonlocal started
            if started:
                progress.advance(task)
            started = True
            progress.update(task, description=description)

        yield step
        progress.update(task, completed=progress.tasks[0].completed + 1 if total is None
                        else total)  # fmt: skip
