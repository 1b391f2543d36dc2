"""What every controller declares: its gains (names, defaults, units) and its compiled law.

A controller is a Python description (this class) plus one compiled function in its module,
its ``law``, with the common signature

    control_lane(t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt, u_max, sf,
                 fast) -> u_demand

where ``y1..y4`` are the measured x_p, x_p', p1, p2; ``xd0..xd3`` the reference and its
derivatives; ``g`` the packed gains (:meth:`Controller.pack`: the gains, then what a
controller derives from them at the control period, ADRC's observer gain) and ``s`` the
controller's state (updated in place, one
sample later), laid out structure-of-arrays: gain j of the member at ``g[j * w + gcol]``, state
j at ``s[j * w + scol]`` (a single member: gcol = scol = 0, w = 1; the lane kernel passes its
block's one array as both ``g`` and ``s``, so that the compiler sees a single array and no
aliasing); ``mp`` the controller's *believed* plant (a
:data:`~tunebench.model.plant.PLANT_DTYPE` record, or a lane's
:class:`~tunebench.model.plant.PlantLane`); ``dt`` the control period; ``u_max`` the command
limit (V, inf for none), which a controller may use against windup; ``sf`` the model's friction
shape S_f(y2), given when the class sets ``reads_friction_shape`` (the lane kernel evaluates it
in a loop of its own; 0 otherwise); ``fast`` the lane kernel's fast mode. It returns the demand
u in V; the simulator clips it to +-u_max, delays it and holds it over the period (see
:mod:`tunebench.model.actuator`).

Both kernels reach the law through the registry's one dispatch,
:func:`tunebench.controllers.control_lane`, which picks it when the kernel is compiled.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import numpy as np

from tunebench.errors import TunebenchError
from tunebench.model.plant import PlantParams

# What every controller's gain set may carry besides its own gains: the bandwidth (Hz) of the
# velocity observer its software runs (tunebench.model.observer), which replaces the scenario's
# velocity estimate for that gain set; absent, the scenario's [sensor] decides.
OBSERVER_BANDWIDTH = "observer_bandwidth"


class GainError(TunebenchError):
    """A gain set names a gain the controller lacks, or gives it an impossible value."""


@dataclasses.dataclass(frozen=True)
class Gain:
    name: str
    default: float | tuple[float, ...]
    unit: str
    doc: str
    switch: bool = False  # 0/1 design choice, not a tunable number (the tuner leaves it)

    @property
    def size(self) -> int:
        return len(self.default) if isinstance(self.default, tuple) else 1


class _ModuleLaw:
    """``Controller.law``: the ``control_lane`` its class's module defines (each controller
    module writes its law once, under that name, below the class that describes it)."""

    def __get__(self, obj: object, owner: type) -> Callable[..., float]:
        return sys.modules[owner.__module__].control_lane


class Controller:
    """Base class: subclasses set the class attributes and implement :meth:`check`."""

    name: ClassVar[str]
    id: ClassVar[int]  # 0, 1, ...: its place in the compiled dispatch, controllers/__init__.py
    title: ClassVar[str]
    gains: ClassVar[tuple[Gain, ...]]
    state_size: ClassVar[int] = 0
    traced_state: ClassVar[int] = 0  # leading state entries recorded in traces as theta_hat
    law: ClassVar[Callable[..., float]] = _ModuleLaw()  # its module's compiled control_lane
    reads_friction_shape: ClassVar[bool] = False  # the law reads sf = S_f(y2) of its model
    derived_size: ClassVar[int] = 0  # numbers packed after the gains, derived from them and dt

    @classmethod
    def defaults(cls, model: PlantParams) -> dict[str, Any]:
        """The paper's gains (the default gain set), given the controller's believed plant."""
        return {g.name: g.default for g in cls.gains}

    @classmethod
    def gain_names(cls) -> tuple[str, ...]:
        return tuple(g.name for g in cls.gains)

    @classmethod
    def width(cls) -> int:
        """The length of the packed vector: the gains' sizes and :attr:`derived_size`."""
        return sum(g.size for g in cls.gains) + cls.derived_size

    @classmethod
    def resolve(cls, gains: Mapping[str, Any] | None, model: PlantParams) -> dict[str, Any]:
        """Defaults overridden by ``gains``; unknown names and wrong sizes raise GainError."""
        values = cls.defaults(model)
        for key, value in (gains or {}).items():
            spec = next((g for g in cls.gains if g.name == key), None)
            if key == OBSERVER_BANDWIDTH:
                values[key] = _number(key, value)
                if not values[key] > 0.0:
                    raise GainError(f"gain {key!r} must be > 0 Hz, got {value!r}")
                continue
            if spec is None:
                raise GainError(
                    f"unknown gain {key!r} for {cls.name}"
                    f" (gains: {', '.join(cls.gain_names())}, {OBSERVER_BANDWIDTH})"
                )
            if spec.size > 1:
                if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != spec.size:
                    raise GainError(f"gain {key!r} of {cls.name} needs {spec.size} numbers")
                value = tuple(_number(key, v) for v in value)
            else:
                value = _number(key, value)
            values[key] = value
        cls.check(values)
        return values

    @classmethod
    def check_alone(cls, gains: Mapping[str, Any]) -> None:
        """Validate a gain set without the model it is for (a gains file read on its own):
        names, sizes, numbers and ranges, against the paper's model; a controller whose
        defaults follow the model relaxes what depends on it (ABCA). Its use resolves it
        against its scenario's model (:meth:`resolve`), which checks everything."""
        cls.resolve(gains, PlantParams())

    @classmethod
    def pack(cls, values: Mapping[str, Any], dt: float) -> np.ndarray:
        """Flatten resolved gains into the vector the compiled law reads, at the control period
        ``dt`` (s; unused here: a controller that derives numbers from its gains and dt, of
        :attr:`derived_size`, appends them). What is derived is never a gain: gains files hold
        the gains alone."""
        flat: list[float] = []
        for g in cls.gains:
            value = values[g.name]
            if g.size > 1:
                flat.extend(value)
            else:
                flat.append(value)
        return np.array(flat, dtype=float)

    @classmethod
    def initial_state(cls, values: Mapping[str, Any]) -> np.ndarray:
        return np.zeros(cls.state_size)

    @classmethod
    def check(cls, values: Mapping[str, Any]) -> None:
        """Raise GainError for impossible values."""


def _number(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise GainError(f"gain {key!r} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise GainError(f"gain {key!r} must be finite, got {value!r}")
    return float(value)


def require_positive(cls: type[Controller], values: Mapping[str, Any], *names: str) -> None:
    for name in names:
        if values[name] <= 0.0:
            raise GainError(f"gain {name!r} of {cls.name} must be > 0, got {values[name]!r}")
