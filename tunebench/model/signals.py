"""Signals around the loop: the reference x_d, the external disturbance f, sensor noise.

=========  ==================================================  ======
symbol     meaning                                             unit
=========  ==================================================  ======
x_d        reference x_d = a sin(w t) (1 - exp(-r t^3))        m
a, w, r    amplitude, angular frequency, ramp rate             m, rad/s, 1/s^3
f          disturbance, a sum of sine/cosine/step/ramp/pulse   N
=========  ==================================================  ======

The paper (Sec. 5) uses a = 0.2 m, w = 2 rad/s, r = 0.01 1/s^3, and f = 20 sin(4 pi t) N.
The reference's derivatives up to third order are analytic, because the backstepping
controllers differentiate x_d three times. The other kinds of reference (steps, a motion
profile, a recording: :mod:`tunebench.model.references`) are tables on the simulation grid,
which :func:`reference_at` reads where the sine is evaluated.
"""

from __future__ import annotations

import dataclasses
import math

import numba as nb
import numpy as np

from tunebench.model import vecmath

__all__ = [
    "DISTURBANCE_KINDS",
    "Disturbance",
    "Reference",
    "disturbance",
    "gaussian",
    "gaussian_fast",
    "reference",
    "reference_at",
    "stream_seed",
]

# Columns of one row of the compiled disturbance table.
DISTURBANCE_KINDS = ("sine", "cosine", "step", "ramp", "pulse")
SINE, COSINE, STEP, RAMP, PULSE = range(len(DISTURBANCE_KINDS))
NO_DISTURBANCE = -1


@dataclasses.dataclass(frozen=True)
class Reference:
    """x_d = amplitude sin(omega t) (1 - exp(-ramp t^3)); SI units.

    Like every kind of reference (:mod:`tunebench.model.references`) it has a ``kind``, an
    ``extent`` (the lowest and highest x_d), an ``amplitude`` (half of it: here a) and a
    ``peak_speed`` (here a omega)."""

    amplitude: float = 0.2  # m
    omega: float = 2.0  # rad/s
    ramp: float = 0.01  # 1/s^3

    kind = "sine"

    def __post_init__(self) -> None:
        if self.ramp < 0.0:
            raise ValueError(f"ramp must be >= 0, got {self.ramp!r}")
        if not self.omega > 0.0:  # a negative omega is a sign flip of a; 0 no reference
            raise ValueError(f"omega must be > 0 rad/s, got {self.omega!r}")

    @property
    def extent(self) -> tuple[float, float]:
        """(lowest, highest) x_d, m: +-a."""
        return -abs(self.amplitude), abs(self.amplitude)

    @property
    def peak_speed(self) -> float:
        """m/s, the largest |x_d'| once ramped in: a omega."""
        return self.amplitude * self.omega

    def as_array(self) -> np.ndarray:
        return np.array([self.amplitude, self.omega, self.ramp])


@dataclasses.dataclass(frozen=True)
class Disturbance:
    """One term of f(t), in N.

    sine/cosine: amplitude * sin|cos(2 pi frequency t);  step: amplitude for t >= start;
    ramp: amplitude * (t - start) for t >= start (amplitude in N/s);
    pulse: amplitude for start <= t < start + width.
    """

    kind: str = "sine"
    amplitude: float = 20.0
    frequency: float = 2.0  # Hz
    start: float = 0.0  # s
    width: float = 0.5  # s

    def __post_init__(self) -> None:
        if self.kind not in DISTURBANCE_KINDS:
            raise ValueError(
                f"kind must be one of {', '.join(DISTURBANCE_KINDS)}, got {self.kind!r}"
            )
        if self.width < 0.0:
            raise ValueError(f"width must be >= 0, got {self.width!r}")

    def as_row(self) -> np.ndarray:
        kind = DISTURBANCE_KINDS.index(self.kind)
        return np.array([kind, self.amplitude, self.frequency, self.start, self.width])


def disturbance_table(terms: tuple[Disturbance, ...], rows: int) -> np.ndarray:
    """Rows (kind, amplitude, frequency, start, width), padded to ``rows`` with no-ops."""
    table = np.zeros((rows, 5))
    table[:, 0] = NO_DISTURBANCE
    for i, term in enumerate(terms):
        table[i] = term.as_row()
    return table


@nb.njit(cache=True, inline="always")
def reference(t, amplitude, omega, ramp):
    """x_d and its first three time derivatives at t (m, m/s, m/s^2, m/s^3)."""
    # x_d = g h with g = a sin(w t) and h = 1 - E, E = exp(-r t^3); Leibniz rule for products.
    s = math.sin(omega * t)
    c = math.cos(omega * t)
    g0 = amplitude * s
    g1 = amplitude * omega * c
    g2 = -amplitude * omega * omega * s
    g3 = -amplitude * omega * omega * omega * c
    t2 = t * t
    t3 = t2 * t
    e = math.exp(-ramp * t3)
    h0 = 1.0 - e
    h1 = 3.0 * ramp * t2 * e
    h2 = (6.0 * ramp * t - 9.0 * ramp * ramp * t2 * t2) * e
    h3 = (6.0 * ramp - 54.0 * ramp * ramp * t3 + 27.0 * ramp**3 * t3 * t3) * e
    return (
        g0 * h0,
        g1 * h0 + g0 * h1,
        g2 * h0 + 2.0 * g1 * h1 + g0 * h2,
        g3 * h0 + 3.0 * g2 * h1 + 3.0 * g1 * h2 + g0 * h3,
    )


@nb.njit(cache=True, inline="always")
def reference_at(n, t, ref, tables):
    """x_d and its first three derivatives at step n, t = n dt, of a packed reference row
    ``ref`` (a, w, r, table): the sine of :func:`reference` for table -1, else row n of
    ``tables[table]`` (references.reference_table; a row past its end reads its last)."""
    k = int(ref[3])
    if k < 0:
        return reference(t, ref[0], ref[1], ref[2])
    row = min(n, tables.shape[1] - 1)
    return tables[k, row, 0], tables[k, row, 1], tables[k, row, 2], tables[k, row, 3]


@nb.njit(cache=True, inline="always")
def disturbance(t, table):
    """f(t) in N: the sum of the rows of a disturbance table (see :func:`disturbance_table`)."""
    f = 0.0
    for i in range(table.shape[0]):
        kind = table[i, 0]
        amplitude = table[i, 1]
        start = table[i, 3]
        if kind == SINE:
            f += amplitude * math.sin(2.0 * math.pi * table[i, 2] * t)
        elif kind == COSINE:
            f += amplitude * math.cos(2.0 * math.pi * table[i, 2] * t)
        elif kind == STEP:
            if t >= start:
                f += amplitude
        elif kind == RAMP:
            if t >= start:
                f += amplitude * (t - start)
        elif kind == PULSE:
            if start <= t < start + table[i, 4]:
                f += amplitude
    return f


@nb.njit(cache=True, inline="always")
def _splitmix64(x):
    # uint64 arithmetic wraps modulo 2^64, which is what the mixer needs.
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@nb.njit(cache=True, inline="always")
def _uniforms(seed, k):
    """The two uniforms of sample k of stream ``seed``: u1 in (0, 1], u2 in [0, 1)."""
    h1 = _splitmix64(np.uint64(seed) * np.uint64(0x100000001B3) ^ np.uint64(2 * k))
    h2 = _splitmix64(h1 ^ np.uint64(2 * k + 1))
    u1 = ((h1 >> np.uint64(11)) + np.uint64(1)) * (1.0 / 9007199254740993.0)  # (0, 1]
    u2 = (h2 >> np.uint64(11)) * (1.0 / 9007199254740992.0)  # [0, 1)
    return u1, u2


@nb.njit(cache=True, inline="always")
def gaussian(seed, k):
    """Standard normal sample number k of stream ``seed`` (counter-based, Box-Muller).

    A pure function of (seed, k): a batch member draws the same noise wherever it sits in
    the batch and on whichever thread it runs.
    """
    u1, u2 = _uniforms(seed, k)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@nb.njit(cache=True, inline="always")
def gaussian_fast(seed, k):
    """:func:`gaussian` with :mod:`tunebench.model.vecmath`'s log and cos (no libm call: it
    vectorises), for the lane kernel's fast mode; within a few 1e-16 of :func:`gaussian`."""
    u1, u2 = _uniforms(seed, k)
    return math.sqrt(-2.0 * vecmath.log(u1)) * vecmath.cos_2pi(u2)


def stream_seed(seed: int, channel: int) -> int:
    """The noise stream of measurement ``channel`` of a sensor seeded ``seed``.

    Channel 0 (position) is the seed itself, so position noise is what it was before other
    channels existed; channel c > 0 is a splitmix64 hash of (seed, c), an independent stream.
    """
    if channel == 0:
        return int(seed)
    mask = (1 << 64) - 1
    x = (int(seed) + channel * 0x9E3779B97F4A7C15) & mask
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & mask
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & mask
    return x ^ (x >> 31)
