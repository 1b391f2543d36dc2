"""Compile the kernels a run will need before it needs them.

The first batch of a controller in a mode compiles its kernel (tens of seconds, see
docs/architecture.md, "The two kernels") and writes it to numba's on-disk cache; every later
process loads it from there in about a second. :func:`compile_kernels` runs one tiny batch
per kernel, so that the compile happens here, where the caller chose it (the test session
splits the kernels over the cores: tests/conftest.py), and not inside the first loop that
would have triggered it.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence

from tunebench.controllers import get_controller
from tunebench.model.scenario import load_scenario
from tunebench.sim.batch import Member, simulate_batch
from tunebench.sim.lanes import W_EXACT, W_FAST

__all__ = ["compile_kernels"]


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


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=compile_kernels.__doc__)
    parser.add_argument("--mode", action="append", required=True)
    parser.add_argument("--machine", action="store_true")
    parser.add_argument("controllers", nargs="+")
    args = parser.parse_args(argv)
    compile_kernels(args.controllers, args.mode, args.machine)


if __name__ == "__main__":
    main()
