"""Scenario files: one TOML file = one experiment (time grid, reference, disturbance, plant).

Keys (SI units; a missing key takes its default)::

    name = "paper-table2"          # defaults to the file's stem
    description = "..."
    duration = 25.0                # s
    dt = 2.0e-4                    # s, control period = integration step; must divide duration
    [reference]                    # x_d; kind = "sine" (default), "steps", "profile", "csv"
    kind = "sine"                  # x_d = amplitude sin(omega t) (1 - exp(-ramp t^3))
    amplitude = 0.2                # m
    omega = 2.0                    # rad/s
    ramp = 0.01                    # 1/s^3
    # kind = "steps": a staircase through the prefilter F(s) = (w_f / (s + w_f))^n
    initial = 0.0                  # m, the level before the first step (default 0)
    times = [0.5, 2.0]             # s, strictly increasing, >= 0
    levels = [0.05, 0.0]           # m, the level from each time on (one per time)
    prefilter_order = 4            # n, 3..8 (default 4: x_d''' continuous; 3: it jumps)
    prefilter_omega = 20.0         # rad/s, w_f (needed by steps and csv)
    # kind = "profile": rest-to-rest moves from initial (m, default 0), from start (s, 0)
    [[reference.move]]             # one table a move, in order
    target = 0.08                  # m
    speed = 0.2                    # m/s, v_max
    acceleration = 2.0             # m/s^2, a_max
    jerk = 50.0                    # m/s^3, j_max (absent: a trapezoid, x_d'' jumps)
    dwell = 0.5                    # s held at the target after arrival (default 0)
    # kind = "csv": file = "motion.csv" (beside this file; columns time and position, or
    # "time [s]" and "position [m]"), linearly interpolated, through the prefilter above
    [[disturbance]]                # f(t) in N; several tables are summed
    kind = "sine"                  # sine | cosine | step | ramp | pulse
    amplitude = 20.0               # N (ramp: N/s)
    frequency = 2.0                # Hz (sine, cosine)
    start = 0.0                    # s (step, ramp, pulse)
    width = 0.5                    # s (pulse)
    [plant]                        # the true plant: any field of PlantParams, and
    bore_diameter = 0.063          # m: piston_area = pi D^2 / 4 (instead of piston_area)
    rod_diameter = 0.036           # m, rod on the chamber-2 side: area_ratio = 1 - (d/D)^2
    annulus_area = 2.1e-3          # m^2, A2 (instead of area_ratio = A2 / A1; default 1)
    stop_max = 0.1                 # m, end stops, a press-fit contact, a spring, cavitation,
                                   # valve laps: the fields of PlantParams (docs/modelling.md)
    rated_flow = 40.0              # L/min, a valve from its data sheet (instead of
    rated_pressure_drop_land = 35.0  # orifice_gradient): bar per land (or _total), at
    rated_input = 10.0             # V (default 10)
    pump_flow = 1.33e-4            # m^3/s, a pump + relief valve into supply_volume (m^3):
    relief_pressure = 16.0e6       # Pa; relief_gradient, supply_bulk_modulus (docs/modelling.md)
    supply_volume = 2.0e-3         # p_s is then a state that starts at supply_pressure
    [model]                        # the controllers' believed plant: overrides on top of [plant]
    [actuator]                     # all optional; absent = the paper's ideal actuator
    u_max = 10.0                   # V, command limit (absent = none)
    bandwidth = 100.0              # Hz, spool natural frequency (absent = instant valve)
    damping = 0.7                  # spool damping ratio (with bandwidth)
    delay = 1                      # control periods between computing u and applying it
    [sensor]                       # all optional; absent = ideal measurement of the state
    noise_std = 2.0e-6             # m, position noise (Gaussian, std)
    resolution = 1.0e-6            # m, position quantisation step
    seed = 1                       # noise streams (position, p1, p2)
    velocity = "difference"        # "ideal", the filtered difference of the position, or
    velocity_cutoff = 100.0        # Hz, low-pass of the "difference" estimate; "observer":
    observer_bandwidth = 50.0      # Hz, its poles (model/observer.py; a gain can override it)
    pressure_noise_std = 5.0e3     # Pa, on p1 and p2 (independent streams)
    pressure_resolution = 1.0e3    # Pa
    [initial]                      # position (m), velocity (m/s), pressure_1, pressure_2 (Pa;
                                   # default at rest: A1 p1 = A2 p2, p1 + p2 = p_s),
                                   # supply_pressure (Pa, a pump's; default supply_pressure)

Shipped scenarios live in the repository's ``scenarios/`` folder (packaged into the wheel);
files in ``./scenarios/`` of the working directory can be named too and take precedence (a
:class:`ScenarioShadowWarning` says so when one hides a different shipped file).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from tunebench.display import text as display_text
from tunebench.errors import TunebenchError, TunebenchWarning
from tunebench.model.actuator import Actuator, largest_stable_bandwidth
from tunebench.model.integrators import RK4
from tunebench.model.plant import PLANT_FIELDS, PlantParams, machine_load
from tunebench.model.references import CsvReference, Move, Profile, Samples, Steps, read_samples
from tunebench.model.scenario_files import (
    available_scenarios,
    shadowed_scenarios,
    shipped_scenario_dirs,
)
from tunebench.model.sensors import Sensor
from tunebench.model.signals import DISTURBANCE_KINDS, Disturbance, Reference
from tunebench.model.uncertainty import Uncertainty, parse_uncertainty, sample_seed
from tunebench.model.valve import flow_gain_from_rating

__all__ = [
    "Actuator",
    "Scenario",
    "ScenarioError",
    "ScenarioShadowWarning",
    "Sensor",
    "available_scenarios",
    "load_scenario",
    "plant_overrides",
    "shadowed_scenarios",
    "shipped_scenario_dirs",
]

PAPER_SCENARIOS: tuple[str, ...] = (
    "paper-table2",
    "paper-fig3-cosine",
    "paper-fig3-step",
    "paper-fig3-ramp",
    "paper-fig3-pulse",
)


class ScenarioError(TunebenchError):
    """A scenario file or name that cannot be used; the message names the file and the key."""


class ScenarioShadowWarning(TunebenchWarning):
    """A scenario name resolved to ./scenarios/<name>.toml, not the shipped file it hides."""


# x_d: the analytic sine, or one of the tabulated kinds (tunebench/model/references.py; Samples:
# a recorded valve input for the replay controller, built in code, never read from a file)
AnyReference = Reference | Steps | Profile | CsvReference | Samples


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str
    description: str = ""
    duration: float = 25.0  # s
    dt: float = 2.0e-4  # s
    reference: AnyReference = Reference()
    disturbances: tuple[Disturbance, ...] = ()
    plant: PlantParams = PlantParams()
    model: PlantParams = PlantParams()
    actuator: Actuator = Actuator()
    sensor: Sensor = Sensor()
    initial: tuple[float, float, float | None, float | None] = (0.0, 0.0, None, None)
    source: str = ""  # the file it was read from, for provenance
    uncertainty: Uncertainty = Uncertainty()
    sample: int = -1  # which Monte Carlo sample this is (-1: the nominal scenario)

    @property
    def n_steps(self) -> int:
        return round(self.duration / self.dt)

    @property
    def u_max(self) -> float:
        """The command limit, V (inf for none)."""
        return self.actuator.u_max

    def initial_state(self, plant: PlantParams | None = None) -> np.ndarray:
        """(x_p, x_p', p1, p2, x_v, x_v', p_s) at t = 0 for the true ``plant`` (default the
        file's).

        Pressures default to that plant's :meth:`~PlantParams.rest_pressures` (at rest, no
        load: p_s / 2 each for the symmetrical cylinder); the spool starts at 0, the supply
        at supply_pressure (where it is a state, a pump's: docs/modelling.md, "The supply").
        """
        x_p, v, p1, p2 = self.initial
        plant = plant or self.plant
        rest1, rest2 = plant.rest_pressures()
        p1 = rest1 if p1 is None else p1
        p2 = rest2 if p2 is None else p2
        p_s = plant.supply_start if math.isfinite(plant.supply_start) else plant.supply_pressure
        return np.array([x_p, v, p1, p2, 0, 0, p_s])

    def draw(self, index: int, seed: int | None = None) -> Scenario:
        """Monte Carlo sample ``index`` (draw seed ``seed``, default the file's): the true
        plant x the drawn factors, the drawn actuator and sensor levels, its own noise streams;
        the controllers' model is left as it is (see :mod:`tunebench.model.uncertainty`)."""
        where = f"{self.source or self.name}: [uncertainty] sample {index}"
        drawn = self.uncertainty.values(index, seed)
        factors = {k: getattr(self.plant, k) * v for k, v in drawn["plant"].items()}
        try:
            plant = self.plant.replace(**factors)
            actuator = dataclasses.replace(self.actuator, **drawn["actuator"])
            sensor = dataclasses.replace(
                self.sensor, **drawn["sensor"], seed=sample_seed(self.sensor.seed, index)
            )
        except ValueError as exc:
            raise ScenarioError(f"{where}: {exc}") from None
        return dataclasses.replace(
            self, plant=plant, actuator=actuator, sensor=sensor, sample=index
        )

    def draw_seed(self, seed: int | None = None) -> int:
        """The seed Monte Carlo samples are drawn with: ``seed``, else the file's."""
        return self.uncertainty.seed if seed is None else seed

    def samples(self, n: int | None = None, seed: int | None = None) -> list[Scenario]:
        """``n`` Monte Carlo samples (default the file's ``samples``); 0: the nominal only.
        A scenario that is itself a sample is one machine: its samples are itself."""
        n = self.uncertainty.samples if n is None else n
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ScenarioError(f"--samples must be an integer >= 0, got {n!r}")
        if self.sample >= 0:
            return [self]
        return [self.draw(k, seed) for k in range(n)] if n else [self]

    def with_plant(self, **changes: float) -> Scenario:
        """The same scenario with the true plant changed (the believed model is kept)."""
        return dataclasses.replace(self, plant=self.plant.replace(**changes))


_SCALAR_TYPES = {float: (int, float), int: (int,), str: (str,)}
# a key of type list is a TOML array of numbers, read as a tuple of floats
_ACTUATOR = {"u_max": float, "bandwidth": float, "damping": float, "delay": int}
_SENSOR = {
    "noise_std": float,
    "resolution": float,
    "seed": int,
    "velocity": str,
    "velocity_cutoff": float,
    "observer_bandwidth": float,
    "pressure_noise_std": float,
    "pressure_resolution": float,
}
# A cylinder as a catalogue gives it, converted to PlantParams' piston_area and area_ratio
GEOMETRY_KEYS = ("bore_diameter", "rod_diameter", "annulus_area")
# A valve as its data sheet gives it, converted to PlantParams' orifice_gradient
RATING_KEYS = (
    "rated_flow", "rated_pressure_drop_land", "rated_pressure_drop_total", "rated_input"
)  # fmt: skip
# Fewer control steps than this measure nothing: an rms over one sample is the initial error
# (0 at rest), and the effort rates (u_tv) need differences.
MIN_STEPS = 10

_TOP = {"name": str, "description": str, "duration": float, "dt": float}
# [plant] and [model] take PlantParams' fields, but where the supply starts is [initial]'s
PLANT_KEYS = tuple(name for name in PLANT_FIELDS if name != "supply_start")
# [reference]: the keys of each kind (``move``: the [[reference.move]] tables, _MOVE)
_PREFILTER = {"prefilter_order": int, "prefilter_omega": float}
_REFERENCE = {
    "sine": {"kind": str, "amplitude": float, "omega": float, "ramp": float},
    "steps": {"kind": str, "initial": float, "times": list, "levels": list, **_PREFILTER},
    "profile": {"kind": str, "initial": float, "start": float, "move": list},
    "csv": {"kind": str, "file": str, **_PREFILTER},
}
_REQUIRED = {
    "steps": ("times", "levels", "prefilter_omega"),
    "profile": ("move",),
    "csv": ("file", "prefilter_omega"),
}
_MOVE = {"target": float, "speed": float, "acceleration": float, "jerk": float, "dwell": float}
_TABLES = {
    "actuator": _ACTUATOR,
    "sensor": _SENSOR,
    "initial": {
        "position": float,
        "velocity": float,
        "pressure_1": float,
        "pressure_2": float,
        "supply_pressure": float,
    },
    "plant": dict.fromkeys((*PLANT_KEYS, *GEOMETRY_KEYS, *RATING_KEYS), float),
    "model": dict.fromkeys((*PLANT_KEYS, *GEOMETRY_KEYS, *RATING_KEYS), float),
}
_DISTURBANCE = {
    "kind": str,
    "amplitude": float,
    "frequency": float,
    "start": float,
    "width": float,
}


def _typed(source: str, key: str, value: Any, kind: type) -> Any:
    if kind is list:
        if not isinstance(value, list):
            raise ScenarioError(f"{source}: key '{key}' must be an array of numbers, got {value!r}")
        return tuple(_typed(source, f"{key}[{i}]", v, float) for i, v in enumerate(value))
    if isinstance(value, bool) or not isinstance(value, _SCALAR_TYPES[kind]):
        raise ScenarioError(
            f"{source}: key '{key}' must be {'a number' if kind is float else kind.__name__},"
            f" got {value!r}"
        )
    if kind is float:
        value = float(value)
        if not math.isfinite(value):
            raise ScenarioError(f"{source}: key '{key}' must be finite, got {value!r}")
    return value


def _table(source: str, prefix: str, raw: Any, schema: Mapping[str, type]) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise ScenarioError(f"{source}: key '{prefix}' must be a table")
    out = {}
    for key, value in raw.items():
        if key not in schema:
            raise ScenarioError(
                f"{source}: unknown key '{prefix}.{key}' (allowed: {', '.join(schema)})"
            )
        out[key] = _typed(source, f"{prefix}.{key}", value, schema[key])
    return out


def _geometry(source: str, prefix: str, base: PlantParams, values: dict[str, float]) -> None:
    """Replace a table's catalogue keys in ``values`` by piston_area and area_ratio: the bore
    D sets A1 = pi D^2 / 4, a rod d on the chamber-2 side alpha = 1 - (d / D)^2, an annulus
    area A2 alpha = A2 / A1; each may be given one way only."""
    given = [k for k in GEOMETRY_KEYS if k in values]
    if not given:
        return

    def refuse(message: str) -> None:
        raise ScenarioError(f"{source}: key '{prefix}.{given[0]}' {message}")

    for key in given:
        if values[key] <= 0.0:
            raise ScenarioError(f"{source}: key '{prefix}.{key}' must be > 0, got {values[key]!r}")
    bore = values.pop("bore_diameter", None)
    rod = values.pop("rod_diameter", None)
    annulus = values.pop("annulus_area", None)
    if bore is not None:
        if "piston_area" in values:
            refuse("and 'piston_area' give the same area: give one")
        values["piston_area"] = math.pi / 4.0 * bore * bore
    if rod is not None:
        if bore is None:
            refuse("needs 'bore_diameter' in the same table")
        if rod >= bore:
            refuse(f"= {rod!r} m must be smaller than bore_diameter = {bore!r} m")
    if rod is not None or annulus is not None:
        if "area_ratio" in values or (rod is not None and annulus is not None):
            refuse("and 'area_ratio' or 'annulus_area' give the same area: give one")
        a1 = values.get("piston_area", base.piston_area)
        values["area_ratio"] = 1.0 - (rod / bore) ** 2 if rod is not None else annulus / a1


def _rating(source: str, prefix: str, base: PlantParams, values: dict[str, float]) -> None:
    """Replace a table's data-sheet keys in ``values`` by orifice_gradient: rated flow Q_n
    (L/min) at a rated pressure drop (bar) per land or in total at the rated input u_n (V,
    default 10) gives g = Q_n / (u_n sqrt(dp per land)) (tunebench/model/valve.py), and so
    omega = g / (sqrt(2 / rho) C_d K_i) with the table's (or the base's) rho, C_d and K_i."""
    given = [k for k in RATING_KEYS if k in values]
    if not given:
        return
    for key in given:
        if values[key] <= 0.0:
            raise ScenarioError(f"{source}: key '{prefix}.{key}' must be > 0, got {values[key]!r}")
    drops = [k for k in ("rated_pressure_drop_land", "rated_pressure_drop_total") if k in values]
    if "rated_flow" not in values or len(drops) != 1:
        raise ScenarioError(
            f"{source}: key '{prefix}.{given[0]}': a valve rating needs rated_flow and one of"
            " rated_pressure_drop_land, rated_pressure_drop_total (and optionally rated_input)"
        )
    if "orifice_gradient" in values:
        raise ScenarioError(
            f"{source}: key '{prefix}.rated_flow' and 'orifice_gradient' give the same valve:"
            " give one"
        )
    quoted = drops[0].removeprefix("rated_pressure_drop_")
    g = flow_gain_from_rating(
        values.pop("rated_flow") / 60000.0, values.pop(drops[0]) * 1e5,
        values.pop("rated_input", 10.0), quoted,
    )  # fmt: skip
    rho = values.get("oil_density", base.oil_density)
    c_d = values.get("discharge_coefficient", base.discharge_coefficient)
    k_i = values.get("valve_gain", base.valve_gain)
    values["orifice_gradient"] = g / (math.sqrt(2.0 / rho) * c_d * k_i)


def _params(source: str, prefix: str, base: PlantParams, values: dict[str, float]) -> PlantParams:
    _geometry(source, prefix, base, values)
    _rating(source, prefix, base, values)
    try:
        return base.replace(**values)
    except ValueError as exc:
        field = str(exc).split(" ", 1)[0]
        raise ScenarioError(f"{source}: key '{prefix}.{field}': {exc}") from None


def _record(source: str, prefix: str, cls: type, values: dict[str, Any]) -> Any:
    """``cls(**values)``; its ValueError ("<field> must ...") becomes a keyed one-line error."""
    try:
        return cls(**values)
    except ValueError as exc:
        field, _, rest = str(exc).partition(" ")
        raise ScenarioError(f"{source}: key '{prefix}.{field}' {rest}") from None


def _reference(source: str, raw: Any, duration: float) -> AnyReference:
    """``[reference]``: the sine (default), a prefiltered staircase, a motion profile (its
    ``[[reference.move]]`` tables) or a recording (a CSV file beside the scenario file)."""
    if not isinstance(raw, dict):
        raise ScenarioError(f"{source}: key 'reference' must be a table")
    kind = _typed(source, "reference.kind", raw.get("kind", "sine"), str)
    if kind not in _REFERENCE:
        raise ScenarioError(
            f"{source}: key 'reference.kind' must be one of {', '.join(_REFERENCE)}, got {kind!r}"
        )
    schema = _REFERENCE[kind]
    for key in raw:
        if key not in schema:
            raise ScenarioError(
                f"{source}: unknown key 'reference.{key}' for kind {kind!r}"
                f" (allowed: {', '.join(schema)})"
            )
    for key in _REQUIRED.get(kind, ()):
        if key not in raw:
            raise ScenarioError(f"{source}: key 'reference.{key}' is needed by kind {kind!r}")
    values = {k: v for k, v in raw.items() if k not in ("kind", "move")}
    values = _table(source, "reference", values, schema)
    if kind == "sine":
        return _record(source, "reference", Reference, values)
    if kind == "steps":
        return _record(source, "reference", Steps, values)
    if kind == "csv":
        return _recording(source, values)
    parsed = []
    for prefix, move in _array_of_tables(source, "reference.move", raw["move"], _MOVE, 1):
        for key in ("target", "speed", "acceleration"):
            if key not in move:
                raise ScenarioError(f"{source}: key '{prefix}.{key}' is needed by every move")
        parsed.append(_record(source, prefix, Move, move))
    profile = _record(source, "reference", Profile, {**values, "moves": tuple(parsed)})
    for i, arrival in enumerate(profile.arrivals()):
        if arrival > duration:
            raise ScenarioError(
                f"{source}: key 'reference.move[{i}].target': the profile cannot reach its"
                f" target in its time: it arrives at {arrival:.6g} s, after the scenario's"
                f" duration {duration:g} s"
            )
    return profile


def _array_of_tables(
    source: str, key: str, raw: Any, schema: Mapping[str, type], least: int
) -> list[tuple[str, dict[str, Any]]]:
    """A TOML array of tables ``[[key]]`` (at least ``least``): (its prefix "key[i]", its
    checked values) for each."""
    if not isinstance(raw, list) or len(raw) < least:
        many = "one or more" if least else "an array of"
        raise ScenarioError(f"{source}: key '{key}' must be {many} tables [[{key}]]")
    return [(f"{key}[{i}]", _table(source, f"{key}[{i}]", t, schema)) for i, t in enumerate(raw)]


def _recording(source: str, values: dict[str, Any]) -> CsvReference:
    """``kind = "csv"``: the samples of ``file`` (relative to the scenario file's folder)."""
    path = Path(values.pop("file"))
    if not path.is_absolute():
        path = Path(source).parent / path
    try:
        times, positions = read_samples(path)
    except ValueError as exc:
        where = f"{source}: key 'reference.file': {display_text(path)}"
        raise ScenarioError(f"{where}: {exc}") from None
    return _record(
        source, "reference", CsvReference,
        {**values, "file": str(path), "times": times, "positions": positions},
    )  # fmt: skip


def _check_spool(source: str, actuator: Actuator, dt: float) -> None:
    """Refuse a spool the default integrator (RK4) cannot resolve at the control period."""
    limit = largest_stable_bandwidth(actuator.damping, dt, RK4.a, RK4.b)
    if actuator.bandwidth > limit:
        raise ScenarioError(
            f"{source}: key 'actuator.bandwidth' = {actuator.bandwidth:g} Hz is too fast for RK4"
            f" at dt = {dt:g} s (unstable; the largest stable bandwidth at damping"
            f" {actuator.damping:g} is {limit:.6g} Hz): lower it or the dt"
        )


def _check_machine(source: str, plant: PlantParams, dt: float, reference: AnyReference) -> None:
    """The end stops inside the cylinder, and every contact stiff or damped no more than RK4
    resolves at the control period: sqrt(k/m) dt <= 2 and (c/m) dt <= 2 (RK4 is stable to
    2.83 on the imaginary axis and 2.79 on the real one; 2 keeps a margin)."""
    x_lo = -plant.volume_1 / plant.piston_area
    x_hi = plant.volume_2 / plant.annulus_area
    if math.isfinite(plant.stop_min) and not x_lo < plant.stop_min:
        raise ScenarioError(
            f"{source}: key 'plant.stop_min' = {plant.stop_min!r} m must be inside the cylinder,"
            f" above -volume_1/A1 = {x_lo:g} m"
        )
    if math.isfinite(plant.stop_max) and not plant.stop_max < x_hi:
        raise ScenarioError(
            f"{source}: key 'plant.stop_max' = {plant.stop_max!r} m must be inside the cylinder,"
            f" below volume_2/A2 = {x_hi:g} m"
        )
    _check_stroke(source, reference, x_lo, x_hi)
    stops = math.isfinite(plant.stop_min) or math.isfinite(plant.stop_max)
    contacts = [("stop_stiffness", "stop_damping")] if stops else []
    if math.isfinite(plant.contact_position):
        contacts.append(("contact_stiffness", ""))
    contacts.append(("spring_stiffness", ""))
    for stiffness, damping in contacts:
        k, k_max = getattr(plant, stiffness), 4.0 * plant.mass / dt**2
        if k > k_max:
            raise ScenarioError(
                f"{source}: key 'plant.{stiffness}' = {k:g} N/m is too stiff for RK4 at"
                f" dt = {dt:g} s with mass {plant.mass:g} kg (at most {k_max:.3g} N/m):"
                " lower it or the dt"
            )
        c = getattr(plant, damping) if damping else 0.0
        if c / plant.mass * dt > 2.0:
            raise ScenarioError(
                f"{source}: key 'plant.{damping}' = {c:g} N s/m is too strong for RK4 at"
                f" dt = {dt:g} s with mass {plant.mass:g} kg (at most {2.0 * plant.mass / dt:.3g}"
                " N s/m): lower it or the dt"
            )
    _check_supply(source, plant, dt, reference)


# the key that sets each reference kind's positions, named when they leave the stroke
_POSITION_KEY = {"sine": "amplitude", "steps": "levels", "profile": "move", "csv": "file"}


def _check_stroke(source: str, reference: AnyReference, lo: float, hi: float) -> None:
    """The reference within the stroke, the cylinder's -volume_1/A1 .. volume_2/A2: beyond it
    no controller can track (beyond an end stop inside it a press-fit pushes on purpose)."""
    low, high = reference.extent
    if lo <= low and high <= hi:
        return
    key = f"reference.{_POSITION_KEY.get(reference.kind, 'kind')}"
    raise ScenarioError(
        f"{source}: key '{key}': the reference spans {low:g} .. {high:g} m, beyond the"
        f" cylinder's stroke {lo:g} .. {hi:g} m (-volume_1/A1 .. volume_2/A2)"
    )


def _check_supply(source: str, plant: PlantParams, dt: float, reference: AnyReference) -> None:
    """A pump's supply (docs/modelling.md, "The supply"): the relief valve's pressure-flow
    gradient no stiffer than RK4 resolves with the supply volume, (beta_s / V_s) G_r dt <= 2,
    and its cracking pressure above what the machine's static load needs where the reference
    goes (the spring and the press-fit contact against the cap side's area)."""
    if not math.isfinite(plant.supply_volume):
        return
    rate = plant.supply_bulk_modulus / plant.supply_volume * plant.relief_gradient * dt
    if rate > 2.0:
        most = 2.0 * plant.supply_volume / (plant.supply_bulk_modulus * dt)
        raise ScenarioError(
            f"{source}: key 'plant.relief_gradient' = {plant.relief_gradient:g} m^3/(s Pa) is"
            f" too steep for RK4 at dt = {dt:g} s with supply_volume {plant.supply_volume:g} m^3"
            f" (at most {most:.3g}): lower it, or raise the volume or lower the dt"
        )
    if not math.isfinite(plant.relief_pressure):
        return
    low, high = reference.extent
    ends = [min(max(x, plant.stop_min), plant.stop_max) for x in (low, high)]
    record = plant.to_record()
    push = max(0.0, *(-float(machine_load(x, 0.0, record)) for x in ends))  # N, on the cap side
    need = plant.return_pressure * plant.area_ratio + push / plant.piston_area
    if plant.relief_pressure < need:
        raise ScenarioError(
            f"{source}: key 'plant.relief_pressure' = {plant.relief_pressure:g} Pa is below the"
            f" load's need: the machine pushes back with {push:g} N where the reference goes"
            f" (x_d up to {high:g} m), which takes {need:g} Pa on A1 = {plant.piston_area:g} m^2"
        )


def plant_overrides(base: PlantParams, changes: Mapping[str, Any], source: str) -> PlantParams:
    """``base`` with ``changes`` (plant field -> value) applied, validated as a ``[plant]``
    table is: an unknown key or an impossible value is a one-line error naming ``source``."""
    values = _table(source, "plant", dict(changes), _TABLES["plant"])
    return _params(source, "plant", base, values)


def _initial_state(
    source: str, plant: PlantParams, ini: Mapping[str, float]
) -> tuple[float, float, float | None, float | None]:
    """``[initial]`` checked against the true plant: the piston strictly inside the cylinder
    (both chamber volumes > 0, else the first step divides by zero) and each given pressure
    in [p_r, p_s], the only pressures the valve can make."""
    x_lo = -plant.volume_1 / plant.piston_area  # m, chamber 1 empty
    x_hi = plant.volume_2 / plant.annulus_area  # m, chamber 2 empty
    position = ini.get("position", 0.0)
    if not plant.stop_min <= position <= plant.stop_max:
        raise ScenarioError(
            f"{source}: key 'initial.position' = {position!r} m must be between the end stops,"
            f" [{plant.stop_min:g}, {plant.stop_max:g}] m"
        )
    if not x_lo < position < x_hi:
        raise ScenarioError(
            f"{source}: key 'initial.position' must be inside the cylinder,"
            f" {x_lo:g} < position < {x_hi:g} m (-volume_1/A1, volume_2/A2),"
            f" got {position!r}"
        )
    p_r, p_s = plant.return_pressure, plant.supply_pressure
    for key in ("pressure_1", "pressure_2"):
        if key in ini and not p_r <= ini[key] <= p_s:
            raise ScenarioError(
                f"{source}: key 'initial.{key}' must be in [return_pressure, supply_pressure]"
                f" = [{p_r:g}, {p_s:g}] Pa, got {ini[key]!r}"
            )
    return (position, ini.get("velocity", 0.0), ini.get("pressure_1"), ini.get("pressure_2"))


def parse_scenario(data: Mapping[str, Any], source: str, default_name: str) -> Scenario:
    """Build a Scenario from parsed TOML; every error names ``source`` and the key."""
    sections = ("reference", "disturbance", "uncertainty")
    for key in data:
        if key not in _TOP and key not in _TABLES and key not in sections:
            allowed = ", ".join([*_TOP, "reference", *_TABLES, "disturbance", "uncertainty"])
            raise ScenarioError(f"{source}: unknown key '{key}' (allowed: {allowed})")
    top = {k: _typed(source, k, data[k], t) for k, t in _TOP.items() if k in data}
    if "name" in top and not top["name"].strip():
        raise ScenarioError(f"{source}: key 'name' must not be empty (or leave it out: the file's)")
    tables = {k: _table(source, k, data.get(k, {}), s) for k, s in _TABLES.items()}
    try:
        uncertainty = parse_uncertainty(data.get("uncertainty", {}), PLANT_FIELDS)
    except ValueError as exc:
        key, _, rest = str(exc).partition(": ")
        raise ScenarioError(f"{source}: key '{key}': {rest}") from None

    duration = top.get("duration", 25.0)
    dt = top.get("dt", 2.0e-4)
    if duration <= 0.0:
        raise ScenarioError(f"{source}: key 'duration' must be > 0, got {duration!r}")
    if dt <= 0.0:
        raise ScenarioError(f"{source}: key 'dt' must be > 0, got {dt!r}")
    steps = duration / dt
    if abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
        raise ScenarioError(f"{source}: key 'dt' ({dt!r}) must divide 'duration' ({duration!r})")
    if round(steps) < MIN_STEPS:
        raise ScenarioError(
            f"{source}: key 'duration' = {duration!r} s is {round(steps)} step(s) of dt ="
            f" {dt!r} s, too short to measure (at least {MIN_STEPS} steps)"
        )

    reference = _reference(source, data.get("reference", {}), duration)

    terms = []
    raw_terms = data.get("disturbance", [])
    for prefix, values in _array_of_tables(source, "disturbance", raw_terms, _DISTURBANCE, 0):
        kind = values.get("kind", "sine")
        if kind not in DISTURBANCE_KINDS:
            raise ScenarioError(
                f"{source}: key '{prefix}.kind' must be one of {', '.join(DISTURBANCE_KINDS)},"
                f" got {kind!r}"
            )
        if values.get("width", 0.0) < 0.0:
            raise ScenarioError(f"{source}: key '{prefix}.width' must be >= 0")
        terms.append(Disturbance(**values))

    plant = _params(source, "plant", PlantParams(), tables["plant"])
    model = _params(source, "model", plant, tables["model"])
    if "supply_pressure" in tables["initial"]:  # where a pump's supply starts
        start = tables["initial"]["supply_pressure"]
        if not math.isfinite(plant.supply_volume):
            raise ScenarioError(
                f"{source}: key 'initial.supply_pressure' needs a supply that is a state"
                ' ([plant] supply_volume and a pump: docs/modelling.md, "The supply")'
            )
        try:
            plant = plant.replace(supply_start=start)
        except ValueError as exc:
            raise ScenarioError(f"{source}: key 'initial.supply_pressure': {exc}") from None

    actuator = _record(source, "actuator", Actuator, tables["actuator"])
    if not actuator.instant:
        _check_spool(source, actuator, dt)
    sensor = _record(source, "sensor", Sensor, tables["sensor"])
    _check_machine(source, plant, dt, reference)
    initial = _initial_state(source, plant, tables["initial"])
    return Scenario(
        name=top.get("name", default_name),
        description=top.get("description", ""),
        duration=duration,
        dt=dt,
        reference=reference,
        disturbances=tuple(terms),
        plant=plant,
        model=model,
        actuator=actuator,
        sensor=sensor,
        initial=initial,
        source=source,
        uncertainty=uncertainty,
    )


def read_scenario_file(path: Path) -> Scenario:
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{source}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{source}: cannot read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: TOML syntax error: {exc}") from None
    return parse_scenario(data, source, display_text(path.stem))


def load_scenario(spec: str | Path | Scenario) -> Scenario:
    """A shipped scenario by name, or a scenario file by path (anything ending in .toml)."""
    if isinstance(spec, Scenario):
        return spec
    text = str(spec)
    if isinstance(spec, Path) or text.endswith(".toml") or "/" in text:
        return read_scenario_file(Path(text))
    known = available_scenarios()
    if text not in known:
        raise ScenarioError(f"unknown scenario {text!r} (scenarios: {', '.join(known) or 'none'})")
    if hidden := shadowed_scenarios().get(text):  # say so: CI would silently gate on it
        warnings.warn(
            f"scenario {text!r} is read from {display_text(known[text].absolute())},"
            f" which shadows the shipped {display_text(hidden)}",
            ScenarioShadowWarning,
            stacklevel=2,
        )
    return read_scenario_file(known[text])
