"""What the controllers measure: position, velocity and chamber pressures through real sensors.

All controllers get the same measurements, taken once per control period t_k = k dt:

- position y1 = Q(x_p + n_x), n_x Gaussian with std ``noise_std``, Q the quantiser of step
  ``resolution`` (round to nearest; 0 = none);
- velocity y2 = x_p' (``velocity = "ideal"``, the paper), ``"observer"`` (the model-based
  estimate of :mod:`tunebench.model.observer`, from the measured position and pressures at
  ``observer_bandwidth`` Hz; it gives the position estimate as y1 too), or ``"difference"``:
  the backward difference of the measured position through a first-order low-pass,

      v_k = (y1_k - y1_{k-1}) / dt,   y2_k = y2_{k-1} + alpha (v_k - y2_{k-1}),
      alpha = 1 - exp(-2 pi f_c dt)   (the pole of 1 / (1 + s / (2 pi f_c)), matched),

  i.e. H(z) = (1 - z^-1) / dt * alpha / (1 - (1 - alpha) z^-1), started at y2 = 0 with
  y1_{-1} = y1_0 (a rig starts at rest);
- pressures y3, y4 = Q(p_i + n_i), each channel with its own noise stream.

The noise is counter-based (:func:`tunebench.model.signals.gaussian`): sample k of stream s is a
pure function of (s, k), so a run draws the same noise wherever it sits in a batch.
"""

from __future__ import annotations

import dataclasses
import math

import numba as nb
import numpy as np

from tunebench.model.signals import gaussian, stream_seed

__all__ = [
    "OBSERVER",
    "VELOCITY_MODES",
    "Sensor",
    "measure",
    "measure_lane",
    "quantise",
    "reads_true_state",
    "velocity_filter_alpha",
]

VELOCITY_MODES = ("ideal", "difference", "observer")
IDEAL, DIFFERENCE, OBSERVER = range(len(VELOCITY_MODES))
# Noise streams per channel: position keeps the sensor seed itself (as before pressures
# were measured), the pressures get their own.
POSITION, PRESSURE_1, PRESSURE_2 = range(3)
# Slots of the compiled sensor row.
(
    NOISE_STD,
    RESOLUTION,
    VELOCITY,
    ALPHA,
    P_NOISE_STD,
    P_RESOLUTION,
) = range(6)
N_SLOTS = 6


@dataclasses.dataclass(frozen=True)
class Sensor:
    """Position noise std (m) and resolution (m), velocity estimate, pressure noise (Pa).

    0 means ideal; the defaults are the paper's ideal measurements of the full state.
    """

    noise_std: float = 0.0
    resolution: float = 0.0
    seed: int = 0
    velocity: str = "ideal"
    velocity_cutoff: float = math.inf  # Hz, the low-pass of the "difference" estimate
    observer_bandwidth: float = 0.0  # Hz, the poles of the "observer" (required with it)
    pressure_noise_std: float = 0.0
    pressure_resolution: float = 0.0

    def __post_init__(self) -> None:
        for key in ("noise_std", "resolution", "pressure_noise_std", "pressure_resolution"):
            value = getattr(self, key)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{key} must be >= 0 and finite, got {value!r}")
        if isinstance(self.seed, bool) or not 0 <= self.seed < 2**63:
            raise ValueError(f"seed must be an integer in [0, 2^63), got {self.seed!r}")
        if self.velocity not in VELOCITY_MODES:
            raise ValueError(
                f"velocity must be one of {', '.join(VELOCITY_MODES)}, got {self.velocity!r}"
            )
        if not self.velocity_cutoff > 0.0:
            raise ValueError(f"velocity_cutoff must be > 0 Hz, got {self.velocity_cutoff!r}")
        bandwidth = self.observer_bandwidth
        if not (bandwidth >= 0.0 and math.isfinite(bandwidth)):
            raise ValueError(f"observer_bandwidth must be >= 0 Hz and finite, got {bandwidth!r}")
        if self.velocity == "observer" and bandwidth == 0.0:
            raise ValueError("observer_bandwidth must be given (> 0 Hz) with velocity = 'observer'")

    def __repr__(self) -> str:
        """The fields, but ``observer_bandwidth`` only where it is set: a study's identity
        digests its scenarios' repr, so a sensor without the observer keeps the identity its
        studies (and committed gains files) were made with (PlantParams does the same)."""
        shown = [
            f"{f.name}={getattr(self, f.name)!r}"
            for f in dataclasses.fields(self)
            if f.name != "observer_bandwidth" or self.observer_bandwidth != f.default
        ]
        return f"Sensor({', '.join(shown)})"

    def as_array(self, dt: float) -> np.ndarray:
        """The compiled sensor row (slots above) for control period ``dt``."""
        row = np.zeros(N_SLOTS)
        row[NOISE_STD] = self.noise_std
        row[RESOLUTION] = self.resolution
        row[VELOCITY] = VELOCITY_MODES.index(self.velocity)
        row[ALPHA] = velocity_filter_alpha(self.velocity_cutoff, dt)
        row[P_NOISE_STD] = self.pressure_noise_std
        row[P_RESOLUTION] = self.pressure_resolution
        return row

    def stream_seeds(self) -> np.ndarray:
        """One noise stream per channel: position, p1, p2."""
        return np.array([stream_seed(self.seed, ch) for ch in range(3)], dtype=np.uint64)


def velocity_filter_alpha(cutoff: float, dt: float) -> float:
    """alpha = 1 - exp(-2 pi f_c dt) of the velocity low-pass; 1 (no filter) for f_c = inf."""
    return 1.0 if math.isinf(cutoff) else -math.expm1(-2.0 * math.pi * cutoff * dt)


@nb.njit(cache=True, inline="always")
def quantise(y, step):
    """Round y to the nearest multiple of ``step``; 0 = no quantisation."""
    if step > 0.0:
        return step * math.floor(y / step + 0.5)
    return y


@nb.njit(cache=True)
def measure(n, x, row, seeds, dt, vel):
    """(y1, y2, y3, y4) at control instant n from the true state ``x``.

    ``vel`` = [previous y1, filtered velocity] is the velocity estimator's state, updated in
    place (unused for the ideal velocity).
    """
    return measure_lane(n, x, row, seeds, vel, 0, 1, dt)


@nb.njit(cache=True, inline="always")
def measure_lane(n, x, row, seeds, vel, col, stride, dt):
    """:func:`measure` for member ``col`` of arrays laid out structure-of-arrays: entry j of
    the member's ``x``, ``row``, ``seeds`` and ``vel`` is at ``j * stride + col`` (a single
    member is col = 0, stride = 1)."""
    g1 = gaussian(seeds[POSITION * stride + col], n) if row[NOISE_STD * stride + col] > 0.0 else 0.0
    noisy_p = row[P_NOISE_STD * stride + col] > 0.0
    g3 = gaussian(seeds[PRESSURE_1 * stride + col], n) if noisy_p else 0.0
    g4 = gaussian(seeds[PRESSURE_2 * stride + col], n) if noisy_p else 0.0
    return measure_given_noise(n, x, col, row, col, vel, col, stride, dt, g1, g3, g4)


def reads_true_state(row: np.ndarray) -> bool:
    """Whether a sensor row (:meth:`Sensor.as_array`) measures the true state as it is: no
    noise, no quantisation, the ideal velocity (the paper's sensing). Then :func:`measure`
    returns (x_p, x_p', p1, p2) unchanged and leaves the velocity estimator alone, and the
    lane kernel skips it for blocks whose members all read so."""
    return bool(
        row[NOISE_STD] == 0.0
        and row[RESOLUTION] == 0.0
        and row[P_NOISE_STD] == 0.0
        and row[P_RESOLUTION] == 0.0
        and row[VELOCITY] == IDEAL
    )


@nb.njit(cache=True, inline="always")
def measure_given_noise(n, x, xcol, row, rcol, vel, vcol, stride, dt, g1, g3, g4):
    """:func:`measure_lane` with the standard normal samples of the position and the two
    pressure channels given (the lane kernel draws them in loops of their own); a channel
    whose noise std is 0 ignores its sample; entry j of the member's ``x``, ``row``, ``vel``
    at ``j * stride`` + ``xcol``, ``rcol``, ``vcol`` (the lane kernel passes its block's one
    array as all three: one array, no aliasing for the compiler to rule out). Selects, not
    branches, where a member's data decides, so that a lane loop over members vectorises."""
    std = row[NOISE_STD * stride + rcol]
    y1 = x[xcol] + std * g1 if std > 0.0 else x[xcol]
    y1 = quantise(y1, row[RESOLUTION * stride + rcol])
    difference = row[VELOCITY * stride + rcol] == DIFFERENCE
    prev = y1 if n == 0 else vel[vcol]  # y1_{-1} = y1_0: a rig starts at rest
    filtered = vel[stride + vcol]
    filtered += row[ALPHA * stride + rcol] * ((y1 - prev) / dt - filtered)
    vel[vcol] = y1 if difference else vel[vcol]
    vel[stride + vcol] = filtered if difference else vel[stride + vcol]
    y2 = filtered if difference else x[stride + xcol]
    p_std = row[P_NOISE_STD * stride + rcol]
    noisy_p = p_std > 0.0
    y3 = x[2 * stride + xcol] + p_std * g3 if noisy_p else x[2 * stride + xcol]
    y4 = x[3 * stride + xcol] + p_std * g4 if noisy_p else x[3 * stride + xcol]
    y3 = quantise(y3, row[P_RESOLUTION * stride + rcol])
    y4 = quantise(y4, row[P_RESOLUTION * stride + rcol])
    return y1, y2, y3, y4
