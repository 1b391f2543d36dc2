"""Identification inputs: a multisine with Schroeder phases or a linear chirp, on a time grid,
within the command limit; and a record written as the CSV :mod:`.records` reads.

A multisine u(t) = a sum_k sin(2 pi f_k t + phi_k) / crest, f_k = k f_0 for the harmonics of
f_0 = 1 / duration between ``f_low`` and ``f_high`` (at most ``lines`` of them, log-spaced),
Schroeder's phases phi_k = -pi k (k - 1) / K (a low crest factor), scaled so that max |u| = a.
Every line is periodic in the duration, so the mean of u over the record is 0 and the
position, its integral, returns near its start (a position axis is an integrator).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from tunebench.controllers.gains import write_atomic
from tunebench.identification.records import IdentifyError, Record

__all__ = ["KINDS", "chirp", "input_signal", "multisine", "write_record"]

KINDS = ("multisine", "chirp")


def multisine(t: np.ndarray, duration: float, amplitude: float, f_low: float = 0.5,
              f_high: float = 20.0, lines: int = 12) -> np.ndarray:  # fmt: skip
    """The multisine of the module docstring at the times t (s); V."""
    f0 = 1.0 / duration
    harmonics = np.unique(np.round(np.geomspace(max(1.0, f_low / f0), f_high / f0, lines)))
    k = np.arange(1, harmonics.size + 1)
    phases = -math.pi * k * (k - 1) / harmonics.size
    u = np.sin(2.0 * math.pi * f0 * np.outer(t, harmonics) + phases).sum(axis=1)
    return amplitude * u / np.max(np.abs(u))


def chirp(t: np.ndarray, duration: float, amplitude: float, f_low: float = 0.5,
          f_high: float = 20.0) -> np.ndarray:  # fmt: skip
    """A linear chirp from f_low to f_high over the duration (s), amplitude V."""
    rate = (f_high - f_low) / duration
    return amplitude * np.sin(2.0 * math.pi * (f_low * t + 0.5 * rate * t * t))


def input_signal(
    kind: str, duration: float, dt: float, amplitude: float, u_max: float = math.inf, **options
) -> tuple[np.ndarray, np.ndarray]:
    """(t, u): the input of ``kind`` on the grid n dt, n = 0 .. duration / dt; refuses an
    amplitude beyond the command limit ``u_max``."""
    if kind not in KINDS:
        raise IdentifyError(f"--kind: unknown input {kind!r} (kinds: {', '.join(KINDS)})")
    if not (duration > 0.0 and dt > 0.0 and amplitude > 0.0):
        raise IdentifyError("--duration and --amplitude must be > 0")
    if amplitude > u_max:
        raise IdentifyError(
            f"--amplitude {amplitude:g} V exceeds the command limit u_max {u_max:g} V"
        )
    t = np.arange(round(duration / dt) + 1) * dt
    make = multisine if kind == "multisine" else chirp
    return t, make(t, duration, amplitude, **options)


def write_record(path: str | Path, record: Record) -> None:
    """``record`` as a CSV in SI units (``time [s], u [V], x [m]`` and ``p1 [Pa], p2 [Pa]``),
    written whole or not at all; every number as Python's repr (read back bit for bit)."""
    header = ["time [s]", "u [V]", "x [m]"]
    cols = [record.t, record.u, record.x]
    if record.has_pressures:
        header += ["p1 [Pa]", "p2 [Pa]"]
        cols += [record.p1, record.p2]
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    out.writerow(header)
    out.writerows(zip(*(map(repr, np.asarray(c, dtype=float).tolist()) for c in cols), strict=True))
    write_atomic(path, buf.getvalue().encode())
