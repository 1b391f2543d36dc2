"""Identification inputs: a multisine with Schroeder phases or a linear chirp, on a time grid,
within the command limit; and a record written as the CSV :mod:`.records` reads.

A multisine u(t) = a sum_k sin(2 pi f_k t + phi_k) / crest, f_k = k f_0 for the harmonics of
f_0 = 1 / duration between ``f_low`` and ``f_high`` (at most ``lines`` of them, log-spaced),
Schroeder's phases phi_k = -pi k (k - 1) / K (a low crest factor), scaled so that max |u| = a.
Every line is periodic in the duration, so the mean of u over the record is 0 and the
position, its integral, returns near its start (a position axis is an integrator).

A PRBS holds +-a for bits of 1 / (2 f_high) (a whole number of grid steps, at least one), the
bits a maximum-length sequence of a shift register long enough not to repeat within the
record. Over a whole period its mean is a / (2^n - 1) (an m-sequence has one more 1 than 0);
a record shorter than the period is not balanced: 2 s at f_high = 20 Hz use 81 of 127 bits and
have a mean of -0.075 a, which the position integrates (a multisine's is 0).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from tunebench.controllers.gains import write_atomic
from tunebench.identification.records import IdentifyError, Record

__all__ = ["F_HIGH", "KINDS", "chirp", "input_signal", "multisine", "prbs", "write_record"]

KINDS = ("multisine", "chirp", "prbs")
F_HIGH = 20.0  # Hz, the inputs' top frequency (multisine's top line, chirp's end, PRBS bits)
# Feedback taps of maximum-length linear feedback shift registers, by register length (the
# polynomials of Xilinx XAPP052, Table 3): the sequence repeats after 2^n - 1 bits.
_TAPS = {3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4), 9: (9, 5),
         10: (10, 7), 11: (11, 9), 12: (12, 6, 4, 1), 13: (13, 4, 3, 1), 14: (14, 5, 3, 1),
         15: (15, 14), 16: (16, 15, 13, 4)}  # fmt: skip


def multisine(t: np.ndarray, duration: float, amplitude: float, f_low: float = 0.5,
              f_high: float = F_HIGH, lines: int = 12) -> np.ndarray:  # fmt: skip
    """The multisine of the module docstring at the times t (s); V."""
    f0 = 1.0 / duration
    harmonics = np.unique(np.round(np.geomspace(max(1.0, f_low / f0), f_high / f0, lines)))
    k = np.arange(1, harmonics.size + 1)
    phases = -math.pi * k * (k - 1) / harmonics.size
    u = np.sin(2.0 * math.pi * f0 * np.outer(t, harmonics) + phases).sum(axis=1)
    return amplitude * u / np.max(np.abs(u))


def chirp(t: np.ndarray, duration: float, amplitude: float, f_low: float = 0.5,
          f_high: float = F_HIGH) -> np.ndarray:  # fmt: skip
    """A linear chirp from f_low to f_high over the duration (s), amplitude V."""
    rate = (f_high - f_low) / duration
    return amplitude * np.sin(2.0 * math.pi * (f_low * t + 0.5 * rate * t * t))


def prbs(t: np.ndarray, duration: float, amplitude: float, f_high: float = F_HIGH,
         dt: float | None = None) -> np.ndarray:  # fmt: skip
    """The PRBS of the module docstring at the grid times t (s, from 0, step ``dt``); V."""
    dt = dt if dt is not None else float(t[1] - t[0])
    hold = max(1, round(1.0 / (2.0 * f_high * dt)))  # grid steps a bit
    bits = -(-t.size // hold)
    n = next((k for k in sorted(_TAPS) if 2**k - 1 >= bits), max(_TAPS))
    state = [1] * n
    seq = np.empty(bits)
    for i in range(bits):
        seq[i] = state[-1]
        feedback = 0
        for tap in _TAPS[n]:
            feedback ^= state[tap - 1]
        state = [feedback, *state[:-1]]
    return amplitude * (2.0 * np.repeat(seq, hold)[: t.size] - 1.0)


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
    make = {"multisine": multisine, "chirp": chirp, "prbs": prbs}[kind]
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
