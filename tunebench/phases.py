"""What a command shows of the long phases of its run, in a module that imports nothing heavy.

The command line sets :data:`COMPILE_SHOW` before a command runs; from then on every batch
whose kernels are not compiled yet compiles them apart, in a child process, and says so
through it (:func:`tunebench.sim.warmup.compile_missing`). Unset (the library, the tests),
a batch compiles what it needs itself, as numba does.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["COMPILE_SHOW", "compile_seconds"]

# show(line): how the compile phase speaks; None: no compile phase (compile in the batch).
COMPILE_SHOW: list[Callable[[str], None] | None] = [None]
COMPILED = [0.0]  # seconds this process has waited for the compile phase


def compile_seconds() -> float:
    """Seconds this process has waited for the compile phase so far: what a run books as
    compiling, apart from simulating (``tune``'s summary)."""
    return COMPILED[0]
