"""Compile the kernels a run will need before it needs them.

The first batch of a controller in a mode compiles its kernel (tens of seconds, see
docs/architecture.md, "The two kernels") and writes it to numba's on-disk cache; every later
process loads it from there in about a second. :func:`compile_kernels` runs one tiny batch
per kernel, so that the compile happens here, where the caller chose it (the test session
splits the kernels over the cores: tests/conftest.py), and not inside the first loop that
would have triggered it.

The command line compiles apart (:func:`compile_missing`, when
:data:`tunebench.phases.COMPILE_SHOW` is set): before a batch whose kernels are not marked compiled
(:func:`missing`), a child process (``python -m tunebench.sim.warmup``) compiles them into
the cache while the command shows "compiling" with its elapsed time; Ctrl-C stops the child
at once (a compile in this process would answer it only when LLVM returns, tens of seconds
later), and the seconds are booked as compile time, not simulation
(:func:`tunebench.phases.compile_seconds`).
A kernel's marker (``__pycache__/kernel-*.nbm`` beside numba's files, dropped with them when a
source changes: tunebench._numba_cache) holds the size and time of the files numba keys its
cache on, so that a touched file (which numba recompiles) is not taken as compiled.
"""

from __future__ import annotations

import argparse
import atexit
import dataclasses
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from tunebench import phases
from tunebench._numba_cache import _PACKAGE
from tunebench.controllers import REGISTRY, get_controller
from tunebench.model.scenario import load_scenario
from tunebench.sim.batch import Member, simulate_batch
from tunebench.sim.lanes import W_EXACT, W_FAST

__all__ = [
    "Kernel",
    "compile_apart",
    "compile_in_background",
    "compile_kernels",
    "compile_missing",
    "missing",
]

# The files whose compiled functions a kernel holds (numba keys each cached function on its
# own file's size and modification time).
_KEYED = ("sim/lanes.py", "sim/scalar.py")
# A cold compile on 2 cores, s (measured: the scalar kernel 28 s, a lane kernel 75 s idle).
ESTIMATE_S = {"scalar": 30, "exact": 75, "fast": 75}
SAY_EVERY = 15.0  # s between "still compiling" lines


@dataclasses.dataclass(frozen=True, order=True)
class Kernel:
    """One compiled kernel: ``mode`` "exact" or "fast" (a controller's lane kernel, with or
    without the ``machine``'s code) or "scalar" (every controller's laws in one)."""

    mode: str
    controller: str = ""
    machine: bool = False

    @property
    def marker(self) -> Path:
        name = f"kernel-{self.mode}-{self.controller or 'all'}-{int(self.machine)}.nbm"
        return _PACKAGE / "__pycache__" / name

    def __str__(self) -> str:
        if self.mode == "scalar":
            return "the scalar kernel"
        return f"{self.controller} {self.mode}" + (" (machine)" if self.machine else "")


def _stamp() -> str:
    return ";".join(f"{(st := (_PACKAGE / f).stat()).st_size}:{st.st_mtime_ns}" for f in _KEYED)


def missing(kernels: Iterable[Kernel]) -> list[Kernel]:
    """The ``kernels`` not marked compiled for today's sources (see the module's text)."""
    stamp = _stamp()
    out = []
    for k in sorted(set(kernels)):
        try:
            if k.marker.read_text() == stamp:
                continue
        except OSError:
            pass
        out.append(k)
    return out


def _mark(kernels: Iterable[Kernel]) -> None:
    stamp = _stamp()
    for k in kernels:
        try:
            k.marker.parent.mkdir(exist_ok=True)
            k.marker.write_text(stamp)
        except OSError:  # a read-only install: every run then compiles apart first
            pass


def kernels_of(packed, mode: str) -> list[Kernel]:
    """The kernels ``simulate_batch`` runs ``packed`` on in ``mode``."""
    from tunebench.controllers import controller_by_id
    from tunebench.sim.blocks import kernels_used

    if mode == "scalar":
        return [Kernel("scalar")]
    used = kernels_used(packed, fast=mode == "fast", narrow=mode != "fast")
    return [
        Kernel("scalar") if cid < 0 else Kernel(mode, controller_by_id(cid).name, machine)
        for cid, machine in used
    ]


def compile_kernels(
    controllers: Sequence[str], modes: Sequence[str] = ("exact",), machine: bool = False
) -> None:
    """Compile (or load from the cache) the kernel of each controller in each mode.

    ``modes``: "exact" and "fast" are the lane kernels (a full block of lanes), "scalar" the
    member-per-thread kernel, which holds every controller's law (one kernel, whatever the
    controllers). ``machine``: the lane kernels with the code for plants beyond the paper's
    (sim/lanes.py, MACHINE_ON), not those without. Each batch is a few steps of the paper's
    scenario (with an end stop it never reaches, for ``machine``).
    """
    base = load_scenario("paper-table2")
    scenario = dataclasses.replace(base, duration=5 * base.dt)
    if machine:
        scenario = dataclasses.replace(scenario, plant=scenario.plant.replace(stop_max=9.0))
    for mode in modes:
        for name in controllers if mode != "scalar" else controllers[:1]:
            controller = get_controller(name)
            width = {"scalar": 1, "exact": W_EXACT, "fast": W_FAST}[mode]
            simulate_batch([Member(scenario, controller)] * width, mode=mode)
            scalar = mode == "scalar"  # one kernel, whatever the controllers and the plant
            _mark([Kernel(mode, "" if scalar else controller.name, machine and not scalar)])


def compile_apart(kernels: Sequence[Kernel], show: Callable[[str], None] = print) -> float:
    """Compile ``kernels`` in a child process; ``show(line)`` says what and for about how long
    when it starts, every :data:`SAY_EVERY` s, and when it is done. Returns the seconds waited
    (also added to :func:`tunebench.phases.compile_seconds`). Ctrl-C stops the child and raises
    KeyboardInterrupt within a second. A child that fails leaves the compile to the batch
    itself (its error is then the run's own)."""
    t0 = time.perf_counter()
    what = ", ".join(map(str, kernels))
    show(
        f"compiling the simulator (first run: {what}; about"
        f" {sum(ESTIMATE_S[k.mode] for k in kernels)} s on 2 cores; later runs load it from"
        " the cache)"
    )
    with tempfile.TemporaryFile() as log:
        child = _spawn(kernels, log)
        said = t0
        try:
            while True:
                try:
                    child.wait(timeout=0.5)
                    break
                except subprocess.TimeoutExpired:
                    if time.perf_counter() - said >= SAY_EVERY:
                        said = time.perf_counter()
                        show(f"still compiling: {said - t0:.0f} s so far")
        except BaseException:
            child.kill()
            child.wait()
            raise
        finally:
            waited = time.perf_counter() - t0
            phases.COMPILED[0] += waited
    if child.returncode == 0:
        show(f"compiled in {waited:.0f} s")
    return waited


def _command(kernels: Sequence[Kernel]) -> list[str]:
    """The child's command line: this module with the kernels to compile."""
    specs = [f"{k.mode}:{k.controller}:{int(k.machine)}" for k in kernels]
    return [sys.executable, "-m", "tunebench.sim.warmup", "--kernels", *specs]


def _spawn(kernels: Sequence[Kernel], log: Any) -> subprocess.Popen:
    """The child that compiles ``kernels`` (:func:`_command`), its output into ``log``: in a
    session of its own (a Ctrl-C reaches this process, which stops it), importing the
    tunebench this process imports (its ``sys.path``)."""
    return subprocess.Popen(
        _command(kernels), stdout=log, stderr=log, start_new_session=True,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)},
    )  # fmt: skip


# Lane kernels compiling in the background, while the scalar kernel runs their batches:
# kernel -> (child process, its log, when it started).
_BACKGROUND: dict[Kernel, tuple[subprocess.Popen, Any, float]] = {}


def compile_missing(packed, mode: str, show: Callable[[str], None]) -> str:
    """Before a batch (``packed``, ``mode``): compile apart the kernels it needs that are not
    compiled yet (:func:`missing`, :func:`compile_apart`). Returns the mode to run the batch
    in: ``mode``, or "scalar" while exact lane kernels compile in the background.

    Exact mode and the scalar kernel give the same numbers bit for bit, so an exact batch
    whose lane kernels are missing need not wait for them (75-90 s cold): the scalar kernel
    (30 s cold, and usually compiled by an earlier bench) runs it while they compile in a
    child of their own (:func:`compile_in_background`), and the batches after the child has
    marked them run on the lanes. A first ``tune`` then starts within the scalar kernel's
    compile. Fast mode's numbers differ from the scalar kernel's (within 1e-9): it waits."""
    todo = missing(kernels_of(packed, mode))
    if not todo:
        return mode
    lanes = [k for k in todo if k.mode == "exact"]
    if mode != "exact" or not lanes:
        compile_apart(todo, show)
        return mode
    if missing([Kernel("scalar")]):
        compile_apart([Kernel("scalar")], show)
    compile_in_background(lanes, show)
    return "scalar"


def compile_in_background(kernels: Sequence[Kernel], show: Callable[[str], None]) -> None:
    """Start compiling ``kernels`` in a child process (once per kernel and process), saying so;
    a child still compiling when this process exits is stopped (:func:`_stop_background`)."""
    start = [k for k in kernels if k not in _BACKGROUND]
    if not start:
        return
    log = tempfile.TemporaryFile()
    child = _spawn(start, log)
    for k in start:
        _BACKGROUND[k] = (child, log, time.perf_counter())
    what = ", ".join(map(str, start))
    show(
        f"compiling the lane kernel ({what}) in the background, about"
        f" {sum(ESTIMATE_S[k.mode] for k in start)} s; until it is ready the scalar kernel runs"
        " the loops (the same numbers bit for bit)"
    )
    if len(_BACKGROUND) == len(start):  # the first: stop them all when this process ends
        atexit.register(_stop_background, show)


def _stop_background(show: Callable[[str], None]) -> None:
    for k, (child, log, t0) in list(_BACKGROUND.items()):
        if child.poll() is None:
            child.kill()
            child.wait()
            show(
                f"stopped compiling {k} after {time.perf_counter() - t0:.0f} s (the run ended"
                " first); the next run compiles it again"
            )
        log.close()
        del _BACKGROUND[k]


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=compile_kernels.__doc__)
    parser.add_argument("--mode", action="append")
    parser.add_argument("--machine", action="store_true")
    parser.add_argument("--kernels", nargs="+", help="MODE:CONTROLLER:MACHINE (0 or 1) each")
    parser.add_argument("controllers", nargs="*")
    args = parser.parse_args(argv)
    if args.kernels:
        for spec in args.kernels:
            mode, controller, machine = spec.split(":")
            names = [controller] if controller else list(REGISTRY)[:1]
            compile_kernels(names, [mode], machine == "1")
    else:
        compile_kernels(args.controllers, args.mode, args.machine)


if __name__ == "__main__":
    main()
