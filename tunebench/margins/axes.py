"""What a margin axis is: one direction away from the tuning conditions, and how a level along
it is applied to a scenario's Monte Carlo sample.

=================  ======  =====================================  =================  ======
axis               kind    level applied to every sample          unit               sides
=================  ======  =====================================  =================  ======
any plant field    factor  true plant field x level               x nominal          both
(mass, leakage,            (the sample's drawn factor kept:
bulk_modulus,              sample = nominal x draw x level)
supply_pressure, ...)
bandwidth          factor  the spool's natural frequency x level  x nominal          both
u_max              factor  the command limit x level              x nominal          low
delay              value   the actuator delay = level             control periods    high
noise_std          value   the position noise std = level         m                  high
=================  ======  =====================================  =================  ======

A factor axis multiplies what each sample has (nominal level 1); a value axis sets the value on
every sample, replacing a drawn one (nominal level the scenario file's own value). Only the
true plant, actuator and sensor move: the controllers' model (``[model]``) stays what the gains
were designed for, which is the point of a margin. ``low`` is the smallest level at which the
gains still hold, ``high`` the largest; a side is searched over its part of the range, from the
nominal to the range's end (:mod:`tunebench.margins.search`).

Default ranges: factors [1/4, 4]; delay nominal + [0, 64] periods; noise_std [nominal,
nominal + 50 um]; ``NAME=LO:HI`` on the command line gives another, which must contain the
nominal.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

from tunebench.errors import TunebenchError
from tunebench.model.plant import PLANT_FIELDS
from tunebench.model.scenario import Scenario

__all__ = [
    "DEFAULT_AXES", "Axis", "Demand", "MarginError", "demanded_axes", "parse_axis", "scenario_axes",
]  # fmt: skip

FACTOR, VALUE = "factor", "value"
LOW, HIGH = "low", "high"
DEFAULT_FACTOR_RANGE = (0.25, 4.0)
DEFAULT_DELAY_SPAN = 64  # control periods above the nominal
DEFAULT_NOISE_SPAN = 50e-6  # m above the nominal
# The actuator and sensor axes (the plant's are its fields); supply_pressure is a plant field.
OTHER_AXES = ("bandwidth", "u_max", "delay", "noise_std")
# Axes searched when none is named: the scenario's [uncertainty.plant] keys, then these.
DEFAULT_AXES = ("delay", "noise_std", "u_max", "supply_pressure")


class MarginError(TunebenchError):
    """Bad margins input: an unknown axis, a range without the nominal, an axis the scenario
    cannot move."""


@dataclasses.dataclass(frozen=True)
class Axis:
    """One margin axis with its range (``low`` <= nominal <= ``high``) on a scenario."""

    name: str
    kind: str  # FACTOR or VALUE
    nominal: float  # the level of the tuning conditions: 1 for a factor
    low: float
    high: float
    sides: tuple[str, ...]  # which limits make sense: LOW, HIGH
    integer: bool = False  # delay: whole control periods

    @property
    def unit(self) -> str:
        if self.kind == FACTOR:
            return "x nominal"
        return "control periods" if self.name == "delay" else "m"

    @property
    def quantity(self) -> str:
        """The axis label of the figure: quantity (unit)."""
        if self.name == "delay":
            return "actuator delay (control periods)"
        if self.name == "noise_std":
            return "position noise std (m)"
        what = {"bandwidth": "spool bandwidth", "u_max": "command limit u_max"}
        return f"{what.get(self.name, self.name)} (x nominal)"

    def end(self, side: str) -> float:
        """The range's end on ``side``."""
        return self.low if side == LOW else self.high

    def apply(self, sample: Scenario, level: float) -> Scenario:
        """``sample`` moved to ``level`` on this axis (see the module docstring)."""
        try:
            if self.name == "delay":
                actuator = dataclasses.replace(sample.actuator, delay=round(level))
                return dataclasses.replace(sample, actuator=actuator)
            if self.name == "noise_std":
                sensor = dataclasses.replace(sample.sensor, noise_std=level)
                return dataclasses.replace(sample, sensor=sensor)
            if self.name in ("bandwidth", "u_max"):
                value = getattr(sample.actuator, self.name) * level
                actuator = dataclasses.replace(sample.actuator, **{self.name: value})
                return dataclasses.replace(sample, actuator=actuator)
            return sample.with_plant(**{self.name: getattr(sample.plant, self.name) * level})
        except ValueError as exc:
            raise MarginError(f"--axis {self.name}: cannot apply level {level:g}: {exc}") from None

    def midpoint(self, good: float, bad: float) -> float:
        """The next level between a holding ``good`` and a failing ``bad``: geometric on a
        factor (resolution relative), arithmetic on a value, a whole period on the delay."""
        if self.integer:
            return float(math.floor((good + bad) / 2.0))
        if self.kind == FACTOR:
            return math.sqrt(good * bad)
        return 0.5 * (good + bad)

    def resolved(self, good: float, bad: float) -> bool:
        """No level is left between ``good`` and ``bad`` (the delay's whole periods)."""
        return self.integer and abs(bad - good) <= 1.0


def _factor_base(scenario: Scenario, name: str) -> float:
    if name in ("bandwidth", "u_max"):
        return getattr(scenario.actuator, name)
    return getattr(scenario.plant, name)


def parse_axis(spec: str, scenario: Scenario, option: str = "--axis") -> Axis:
    """``NAME`` or ``NAME=LO:HI`` -> the Axis on ``scenario``; a one-line MarginError naming the
    option when the name is unknown, the range excludes the nominal, or the scenario has nothing
    to move (no command limit, an instant valve, a plant field at 0 or inf); ``option``: the
    command-line option the message names."""
    name, _, span = spec.partition("=")
    name = name.strip()
    if name not in PLANT_FIELDS and name not in OTHER_AXES:
        allowed = ", ".join([*OTHER_AXES, "or a plant field: " + ", ".join(PLANT_FIELDS)])
        raise MarginError(f"{option} {name!r}: unknown axis (axes: {allowed})")
    if name in ("delay", "noise_std"):
        nominal = float(scenario.actuator.delay if name == "delay" else scenario.sensor.noise_std)
        span_default = DEFAULT_DELAY_SPAN if name == "delay" else DEFAULT_NOISE_SPAN
        low, high = nominal, nominal + span_default
        kind, sides = VALUE, (HIGH,)
    else:
        base = _factor_base(scenario, name)
        if not (math.isfinite(base) and base > 0.0):
            why = {"u_max": "no command limit ([actuator] u_max)",
                   "bandwidth": "an instant valve ([actuator] bandwidth)"}  # fmt: skip
            raise MarginError(
                f"{option} {name}: the scenario {scenario.name!r} has "
                + why.get(name, f"{name} = {base:g}, which a factor does not move")
            )
        nominal = 1.0
        low, high = DEFAULT_FACTOR_RANGE
        kind, sides = FACTOR, ((LOW,) if name == "u_max" else (LOW, HIGH))
    if span:
        low, high = _range(name, span, nominal, kind, option)
    if name == "u_max":
        high = nominal
    integer = name == "delay"
    if integer:
        low, high = float(math.ceil(low)), float(math.floor(high))
    sides = tuple(s for s in sides if (low < nominal if s == LOW else high > nominal))
    if not sides:
        raise MarginError(
            f"{option} {spec}: the range has no side away from the nominal {nominal:g}"
        )
    return Axis(name, kind, nominal, low, high, sides, integer)


def _range(name: str, span: str, nominal: float, kind: str, option: str) -> tuple[float, float]:
    lo_text, sep, hi_text = span.partition(":")
    try:
        low, high = float(lo_text), float(hi_text)
    except ValueError:
        raise MarginError(
            f"{option} {name}={span}: the range must be LO:HI, two numbers (e.g. {name}=0.5:2)"
        ) from None
    if not sep or not (math.isfinite(low) and math.isfinite(high)) or low > high:
        raise MarginError(f"{option} {name}={span}: the range must be LO:HI with LO <= HI, finite")
    if kind == FACTOR and low <= 0.0:
        raise MarginError(f"{option} {name}={span}: a factor range must be > 0")
    if low < 0.0:
        raise MarginError(f"{option} {name}={span}: a {name} cannot be negative")
    if not low <= nominal <= high:
        raise MarginError(
            f"{option} {name}={span}: the range excludes the nominal {nominal:g}"
            f" ({'the factor of the tuning conditions' if kind == FACTOR else 'the scenario'}'s)"
        )
    return low, high


def scenario_axes(scenario: Scenario, specs: Sequence[str] = ()) -> list[Axis]:
    """The axes asked for, or by default the scenario's ``[uncertainty.plant]`` keys and
    :data:`DEFAULT_AXES` that it can move (no u_max axis without a command limit)."""
    if specs:
        axes = [parse_axis(s, scenario) for s in specs]
        names = [a.name for a in axes]
        if len(set(names)) != len(names):
            raise MarginError(f"--axis: an axis repeats: {', '.join(names)}")
        return axes
    planted = [d.name for d in scenario.uncertainty.draws if d.table == "plant"]
    axes = []
    for name in dict.fromkeys([*planted, *DEFAULT_AXES]):
        try:
            axes.append(parse_axis(name, scenario))
        except MarginError:
            continue  # a default axis this scenario cannot move (no u_max): left out
    return axes


@dataclasses.dataclass(frozen=True)
class Demand:
    """A margin the gate demands (``check --margin AXIS=VALUE``): the gains must hold from the
    nominal out to ``value`` on ``axis`` (``side``: LOW for a value below the nominal)."""

    axis: str
    side: str
    value: float

    @property
    def text(self) -> str:
        return f"{self.axis}={self.value:g}"


def demanded_axes(specs: Sequence[str], scenario: Scenario) -> tuple[list[Axis], list[Demand]]:
    """``AXIS=VALUE`` demands -> the axes to search, each ranging from its nominal to the
    demanded values (so the search answers "does it hold there?" and, if not, where it stops),
    and the demands. A value on a side the axis has not (a u_max factor above 1), or at the
    nominal, is a one-line MarginError naming the option."""
    demands: list[Demand] = []
    ranges: dict[str, tuple[Axis, float, float]] = {}
    for spec in specs:
        name, sep, value_text = spec.partition("=")
        try:
            value = float(value_text)
        except ValueError:
            value = math.nan
        if not sep or not math.isfinite(value):
            raise MarginError(f"--margin {spec}: must be AXIS=VALUE, e.g. noise_std=5e-6")
        base = parse_axis(name.strip(), scenario, "--margin")
        if value == base.nominal:
            raise MarginError(f"--margin {spec}: {value:g} is the nominal; demand a level away")
        side = HIGH if value > base.nominal else LOW
        if side not in base.sides:
            raise MarginError(
                f"--margin {spec}: {base.name} has no {side} side"
                f" (its sides: {', '.join(base.sides)})"
            )
        if base.kind == FACTOR and value <= 0.0:
            raise MarginError(f"--margin {spec}: a factor must be > 0")
        _, low, high = ranges.get(base.name, (base, base.nominal, base.nominal))
        ranges[base.name] = (base, min(low, value), max(high, value))
        demands.append(Demand(base.name, side, value))
    axes = []
    for base, low, high in ranges.values():
        if base.integer:
            low, high = float(math.floor(low)), float(math.ceil(high))
        sides = tuple(
            s for s in (LOW, HIGH) if (low < base.nominal if s == LOW else high > base.nominal)
        )
        axes.append(dataclasses.replace(base, low=low, high=high, sides=sides))
    return axes, demands
