"""The ``scenarios`` command: every scenario that can be named, and what each one simulates.

:func:`scenario_overview` reads every shipped scenario and every ``./scenarios/*.toml`` (see
:func:`tunebench.model.scenario.available_scenarios`) into one row each: duration, step, the
reference (:func:`reference_text`), the disturbance (:func:`disturbance_text`) and what
departs from the paper's ideal set-up
(:func:`realism_text`); :func:`list_scenarios` prints the rows as a table or JSON. It simulates
nothing, so it is apart from the bench; the reproduction report names its Fig. 3 disturbances
with :func:`disturbance_text`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

from rich import box
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from tunebench.display import fits, output_console, text
from tunebench.model.scenario import (
    Scenario,
    ScenarioError,
    available_scenarios,
    load_scenario,
    shadowed_scenarios,
)
from tunebench.reports.preflight import BenchError

__all__ = [
    "disturbance_text",
    "list_scenarios",
    "realism_text",
    "reference_text",
    "scenario_overview",
]


def _values(values: tuple[float, ...], unit: str, most: int = 4) -> str:
    shown = ", ".join(f"{v:g}" for v in values[:most])
    return f"{shown}{', ...' if len(values) > most else ''} {unit}"


def reference_text(sc: Scenario) -> str:
    """The scenario's reference x_d in a few words, e.g. ``sine 0.2 m 2 rad/s``, ``steps to
    0.1, 0 m at 1, 3 s (prefilter 4 x 20 rad/s)``."""
    ref = sc.reference
    if ref.kind == "sine":
        return f"sine {ref.amplitude:g} m {ref.omega:g} rad/s, ramp {ref.ramp:g} /s^3"
    if ref.kind == "profile":
        targets = tuple(m.target for m in ref.moves)
        shapes = {"jerk-limited" if math.isfinite(m.jerk) else "trapezoid" for m in ref.moves}
        limit = " and ".join(sorted(shapes))
        return (
            f"profile {len(targets)} moves ({limit}) from {ref.initial:g} to"
            f" {_values(targets, 'm')}, at most {ref.peak_speed:g} m/s"
        )
    prefilter = f"prefilter {ref.prefilter_order} x {ref.prefilter_omega:g} rad/s"
    if ref.kind == "steps":
        return f"steps to {_values(ref.levels, 'm')} at {_values(ref.times, 's')} ({prefilter})"
    return f"csv {Path(ref.file).name}, {len(ref.times)} samples ({prefilter})"


def disturbance_text(sc: Scenario) -> str:
    """The scenario's disturbance f in a few words, e.g. ``sine 20 N 2 Hz + step 5 N at 1 s``."""
    terms = []
    for d in sc.disturbances:
        if d.kind in ("sine", "cosine"):
            terms.append(f"{d.kind} {d.amplitude:g} N {d.frequency:g} Hz")
        elif d.kind == "step":
            terms.append(f"step {d.amplitude:g} N at {d.start:g} s")
        elif d.kind == "ramp":
            terms.append(f"ramp {d.amplitude:g} N/s from {d.start:g} s")
        else:
            terms.append(f"pulse {d.amplitude:g} N, {d.start:g}-{d.start + d.width:g} s")
    return " + ".join(terms) or "none"


def _changed(obj: Any, base: Any) -> list[str]:
    return [
        f"{f.name}={getattr(obj, f.name):g}"
        for f in dataclasses.fields(obj)
        if getattr(obj, f.name) != getattr(base, f.name)
    ]


def realism_text(sc: Scenario) -> str:
    """What makes the scenario depart from the paper's ideal set-up."""
    from tunebench.model.plant import PlantParams
    from tunebench.model.signals import Reference

    parts = []
    if changed := _changed(sc.plant, PlantParams()):
        parts.append("plant " + ", ".join(changed))
    if changed := _changed(sc.model, sc.plant):
        parts.append("model " + ", ".join(changed))
    if sc.reference.kind == "sine" and (changed := _changed(sc.reference, Reference())):
        parts.append("reference " + ", ".join(changed))
    if math.isfinite(sc.u_max):
        parts.append(f"u_max {sc.u_max:g} V")
    if not sc.actuator.instant:
        parts.append(f"valve {sc.actuator.bandwidth:g} Hz, zeta {sc.actuator.damping:g}")
    if sc.actuator.delay:
        parts.append(f"delay {sc.actuator.delay} periods")
    if sc.sensor.noise_std > 0.0:
        parts.append(f"noise {sc.sensor.noise_std:g} m (seed {sc.sensor.seed})")
    if sc.sensor.resolution > 0.0:
        parts.append(f"resolution {sc.sensor.resolution:g} m")
    if sc.sensor.velocity == "observer":
        parts.append(f"velocity by observer at {sc.sensor.observer_bandwidth:g} Hz")
    elif sc.sensor.velocity != "ideal":
        parts.append(f"velocity by {sc.sensor.velocity} at {sc.sensor.velocity_cutoff:g} Hz")
    if sc.sensor.pressure_noise_std > 0.0 or sc.sensor.pressure_resolution > 0.0:
        parts.append(
            f"pressure noise {sc.sensor.pressure_noise_std:g} Pa,"
            f" resolution {sc.sensor.pressure_resolution:g} Pa"
        )
    if sc.uncertainty.draws:
        parts.append(
            f"uncertainty {', '.join(f'{d.table}.{d.name}' for d in sc.uncertainty.draws)}"
            f" ({sc.uncertainty.samples} samples)"
        )
    x_p, v, p1, p2 = sc.initial
    if x_p or v or p1 is not None or p2 is not None:
        parts.append(f"initial state {', '.join(f'{x:g}' for x in sc.initial_state()[:4])}")
    return "; ".join(parts) or "none (paper plant, ideal sensor)"


def scenario_overview() -> list[dict[str, Any]]:
    """Every scenario that can be named: name, duration, dt, disturbance, realism, source;
    ``shadows``: the shipped file a ./scenarios file hides; ``error``: why a file cannot be
    loaded (its other fields are then None), so one broken file does not hide the rest."""
    rows = []
    local = (Path.cwd() / "scenarios").resolve()
    hidden = shadowed_scenarios()
    for name, path in available_scenarios().items():
        row: dict[str, Any] = {
            "name": name,
            "duration": None,
            "dt": None,
            "reference": None,
            "disturbance": None,
            "realism": None,
            "source": "./scenarios" if path.resolve().parent == local else "shipped",
            "shadows": text(hidden[name]) if name in hidden else None,
            "path": text(path),
            "description": None,
            "error": None,
        }
        try:
            sc = load_scenario(path)
        except ScenarioError as exc:
            row["error"] = str(exc)
        else:
            row |= {
                "duration": sc.duration,
                "dt": sc.dt,
                "reference": reference_text(sc),
                "disturbance": disturbance_text(sc),
                "realism": realism_text(sc),
                "description": sc.description,
            }
        rows.append(row)
    return rows


def list_scenarios(fmt: str = "table", console: Console | None = None) -> list[dict[str, Any]]:
    """The ``scenarios`` command: :func:`scenario_overview` as a table or JSON."""
    if fmt not in ("table", "json"):
        raise BenchError(f"unknown format {fmt!r} (formats: table, json)")
    console = console or output_console()
    rows = scenario_overview()
    if fmt == "json":
        console.file.write(json.dumps(rows, indent=2) + "\n")
        return rows
    title = "Scenarios (name them with --scenario)"
    table = Table(box=box.SIMPLE_HEAD, title=title)
    columns = ("Name", "Duration (s)", "dt (s)", "Reference x_d", "Disturbance f", "Realism")
    for column in (*columns, "Source"):
        table.add_column(column, no_wrap=True)
    for row in rows:
        source = row["source"] + (", shadows the shipped file" if row["shadows"] else "")
        if row["error"]:
            table.add_row(
                row["name"], "-", "-", "", f"BROKEN: {escape(row['error'])}", "", source,
                style="red",
            )  # fmt: skip
            continue
        table.add_row(
            row["name"],
            f"{row['duration']:g}",
            f"{row['dt']:g}",
            row["reference"],
            row["disturbance"],
            row["realism"],
            source,
        )
    if fits(console, table):
        console.print(table)
    else:
        _blocks(rows, title, console)
    return rows


def _blocks(rows: list[dict[str, Any]], title: str, console: Console) -> None:
    """The scenarios one block each, for a terminal too narrow for the table: the name whole
    on a line of its own, then what it runs, wrapped under an indent."""
    from rich.padding import Padding
    from rich.text import Text

    console.print(title, markup=False, highlight=False)
    for row in rows:
        source = row["source"] + (", shadows the shipped file" if row["shadows"] else "")
        console.print()
        console.print(Text(row["name"], style="bold"), f" ({source})", crop=False)
        if row["error"]:
            said = [f"BROKEN: {row['error']}"]
        else:
            said = [
                f"{row['duration']:g} s at dt = {row['dt']:g} s",
                f"x_d: {row['reference']}",
                f"f: {row['disturbance']}",
                f"realism: {row['realism']}" if row["realism"] else "realism: the paper's plant",
            ]
        for line in said:
            console.print(Padding(Text(line, style="red" if row["error"] else ""), (0, 0, 0, 2)))
