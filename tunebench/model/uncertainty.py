"""Plant uncertainty: the ``[uncertainty]`` section of a scenario and its Monte Carlo draws.

A control engineer does not ship gains tuned on one nominal plant: the bulk modulus drifts with
entrained air, friction with seal wear, the mass with the payload. A scenario's
``[uncertainty]`` section describes the spread; each *sample* is the scenario with its TRUE
plant, actuator and sensor drawn from it, and its own noise streams::

    [uncertainty]
    samples = 32            # default number of draws
    seed = 1                # draws depend only on (seed, sample index, parameter)
    [uncertainty.plant]     # factors: true plant = nominal x factor
    mass = { uniform = [0.8, 1.2] }
    leakage = { loguniform = [0.5, 2.0] }
    [uncertainty.actuator]  # absolute values: bandwidth (Hz), damping, delay (periods)
    bandwidth = { normal = [100.0, 10.0] }
    [uncertainty.sensor]    # absolute values: noise_std, resolution, pressure_* levels
    noise_std = { uniform = [1e-6, 1e-5] }

How the sections combine (written once, here): ``[plant]`` is the nominal plant, which the
controllers know; ``[model]`` overrides what they believe on top of it; ``[uncertainty]`` and
the API's ``plants=`` move the true plant only, never the model. So a file with only
``[uncertainty]`` leaves every controller on the nominal plant, and each sample adds mismatch.

Common random numbers: a draw is a pure function of (seed, sample index, parameter name), never
of the gains, the batch layout or the controller, so every candidate of a study and every rerun
meets the same plants and noise.

Distributions: ``uniform = [low, high]``, ``loguniform = [low, high]`` (0 < low),
``normal = [mean, std]`` (truncated to positive values, for every parameter here is positive;
a mean <= 0 is refused). ``delay`` draws are rounded to whole control periods.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["DISTRIBUTIONS", "Draw", "Uncertainty", "sample_seed", "uniform01"]

DISTRIBUTIONS = ("uniform", "loguniform", "normal")
# What [uncertainty.*] may name, per table; plant keys are factors on the nominal value.
ACTUATOR_KEYS = ("bandwidth", "damping", "delay")
SENSOR_KEYS = ("noise_std", "resolution", "pressure_noise_std", "pressure_resolution")


@dataclasses.dataclass(frozen=True)
class Draw:
    """One uncertain parameter: its table (plant, actuator, sensor), name and distribution."""

    table: str
    name: str
    kind: str
    a: float  # uniform/loguniform: low; normal: mean
    b: float  # uniform/loguniform: high; normal: std

    def __post_init__(self) -> None:
        if self.kind not in DISTRIBUTIONS:
            raise ValueError(f"must be one of {', '.join(DISTRIBUTIONS)}, got {self.kind!r}")
        if not (math.isfinite(self.a) and math.isfinite(self.b)):
            raise ValueError("needs finite numbers")
        if self.kind in ("uniform", "loguniform") and self.a > self.b:
            raise ValueError(f"low {self.a!r} > high {self.b!r}")
        if self.kind == "uniform" and self.a < 0.0:
            raise ValueError(f"low {self.a!r} < 0 (every uncertain parameter is >= 0)")
        if self.kind == "loguniform" and self.a <= 0.0:
            raise ValueError(f"low {self.a!r} must be > 0 for loguniform")
        if self.kind == "normal" and not (self.a > 0.0 and self.b >= 0.0):
            raise ValueError(f"needs mean > 0 and std >= 0, got [{self.a!r}, {self.b!r}]")

    def value(self, u: float) -> float:
        """The draw for a uniform number u in (0, 1) (inverse transform, so one u per draw)."""
        if self.kind == "uniform":
            return self.a + (self.b - self.a) * u
        if self.kind == "loguniform":
            return math.exp(math.log(self.a) + (math.log(self.b) - math.log(self.a)) * u)
        if self.b == 0.0:
            return self.a
        from scipy.special import ndtr, ndtri  # here: scipy.special takes 0.15 s to import

        lo = float(ndtr(-self.a / self.b))  # truncation at 0: draw within (P(X <= 0), 1)
        return self.a + self.b * float(ndtri(lo + (1.0 - lo) * u))


@dataclasses.dataclass(frozen=True)
class Uncertainty:
    """The spread of a scenario's true plant, actuator and sensor (see the module docstring)."""

    samples: int = 0
    seed: int = 0
    draws: tuple[Draw, ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.samples, bool) or not 0 <= self.samples <= 1_000_000:
            raise ValueError(f"samples must be an integer in [0, 1e6], got {self.samples!r}")
        if isinstance(self.seed, bool) or not 0 <= self.seed < 2**63:
            raise ValueError(f"seed must be an integer in [0, 2^63), got {self.seed!r}")

    def values(self, index: int, seed: int | None = None) -> dict[str, dict[str, float]]:
        """Sample ``index``'s drawn values, table -> name -> value (plant: factors)."""
        seed = self.seed if seed is None else seed
        out: dict[str, dict[str, float]] = {"plant": {}, "actuator": {}, "sensor": {}}
        for d in self.draws:
            value = d.value(uniform01(seed, index, f"{d.table}.{d.name}"))
            out[d.table][d.name] = round(value) if d.name == "delay" else value
        return out

    def describe(self) -> dict[str, Any]:
        """JSON-able identity (for provenance and a study's identity)."""
        return {
            "samples": self.samples,
            "seed": self.seed,
            "draws": [dataclasses.astuple(d) for d in self.draws],
        }


def uniform01(seed: int, index: int, name: str) -> float:
    """A uniform number in (0, 1): a pure function of (seed, sample index, parameter name)."""
    key = zlib.crc32(name.encode())
    state = np.random.SeedSequence([int(seed), int(index), key]).generate_state(2, np.uint32)
    bits = (int(state[0]) << 21) ^ int(state[1])  # 53 random bits
    return ((bits & ((1 << 53) - 1)) + 0.5) / 2.0**53


def sample_seed(sensor_seed: int, index: int) -> int:
    """The noise seed of Monte Carlo sample ``index``: its own streams, in [0, 2^63)."""
    state = np.random.SeedSequence([int(sensor_seed), int(index), 0x5A3]).generate_state(
        1, np.uint64
    )
    return int(state[0]) >> 1


def parse_uncertainty(raw: Any, plant_fields: tuple[str, ...]) -> Uncertainty:
    """The ``[uncertainty]`` table -> Uncertainty; an error is ValueError("key: message"),
    which the scenario loader prefixes with the file."""
    if not isinstance(raw, Mapping):
        raise ValueError("uncertainty: must be a table")
    allowed = {"samples", "seed", "plant", "actuator", "sensor"}
    for key in raw:
        if key not in allowed:
            allowed_text = ", ".join(sorted(allowed))
            raise ValueError(f"uncertainty.{key}: unknown key (allowed: {allowed_text})")
    scalars = {}
    for key in ("samples", "seed"):
        if key in raw:
            value = raw[key]
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"uncertainty.{key}: must be int, got {value!r}")
            scalars[key] = value
    names = {"plant": plant_fields, "actuator": ACTUATOR_KEYS, "sensor": SENSOR_KEYS}
    draws = []
    for table, allowed_names in names.items():
        entries = raw.get(table, {})
        if not isinstance(entries, Mapping):
            raise ValueError(f"uncertainty.{table}: must be a table")
        for name, spec in entries.items():
            key = f"uncertainty.{table}.{name}"
            if name not in allowed_names:
                raise ValueError(f"{key}: unknown parameter (allowed: {', '.join(allowed_names)})")
            if not isinstance(spec, Mapping) or len(spec) != 1:
                raise ValueError(
                    f"{key}: must be one distribution, e.g. {{ uniform = [0.8, 1.2] }}"
                )
            ((kind, args),) = spec.items()
            if kind not in DISTRIBUTIONS:
                raise ValueError(
                    f"{key}: unknown distribution {kind!r} (distributions:"
                    f" {', '.join(DISTRIBUTIONS)})"
                )
            if (
                not isinstance(args, list)
                or len(args) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in args)
            ):
                raise ValueError(f"{key}: {kind} needs two numbers, got {args!r}")
            try:
                draws.append(Draw(table, name, kind, float(args[0]), float(args[1])))
            except ValueError as exc:
                raise ValueError(f"{key}: {kind} {exc}") from None
    try:
        return Uncertainty(draws=tuple(draws), **scalars)
    except ValueError as exc:
        field, _, rest = str(exc).partition(" ")
        raise ValueError(f"uncertainty.{field}: {rest}") from None
