"""What ``tunebench identify`` and ``tunebench experiment`` write: the identified scenario file
(the base scenario's TOML with the estimates as its ``[plant]`` and their 95 % intervals as
``[uncertainty.plant]`` factors, ready for ``tune --samples``), and identification inputs and
simulated records as CSV. Everything is computed and checked before anything is written; a file
is written whole or not at all."""

from __future__ import annotations

import dataclasses
import math
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from tunebench.controllers.gains import write_atomic
from tunebench.display import text as display_text
from tunebench.identification.estimate import (
    ACTUATOR_PARAMS,
    Identification,
    identify,
    replay_scenario,
    search_delay,
)
from tunebench.identification.experiment import input_signal, write_record
from tunebench.identification.records import IdentifyError, Record, read_record
from tunebench.model.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from tunebench.model.uncertainty import Uncertainty
from tunebench.sim.batch import Member, simulate_batch
from tunebench.sim.common import TRACE_COLUMNS

__all__ = [
    "DEFAULT_SAMPLES",
    "identified_toml",
    "parse_bounds",
    "parse_noise",
    "run_experiment",
    "run_identify",
]

DEFAULT_SAMPLES = 32  # [uncertainty] samples when the base scenario sets none


def identified_toml(ident: Identification, base: Scenario, records: Sequence[str]) -> str:
    """The base scenario file's text with the estimates in ``[plant]`` and, for each parameter
    the data determine, ``[uncertainty.plant] key = { loguniform = [f_lo, f_hi] }``: the 95 %
    interval (the covariance's, or the bootstrap's) as factors on the estimate (an
    undetermined one keeps the base's entry, if any: its Gauss-Newton interval means nothing).
    A relative ``[reference] file`` is made absolute (the new file may live elsewhere)."""
    if not base.source:
        raise IdentifyError(f"--scenario {base.name}: not read from a file; nothing to copy")
    raw: dict[str, Any] = tomllib.loads(Path(base.source).read_text(encoding="utf-8"))
    raw["name"] = f"{base.name}-identified"
    raw["description"] = (
        f"{base.name} with {', '.join(ident.params)} identified from {', '.join(records)}"
        " (tunebench identify)"
    )
    valve = {p: v for p, v in ident.estimate.items() if p in ACTUATOR_PARAMS}
    raw.setdefault("plant", {}).update(
        {p: v for p, v in ident.estimate.items() if p not in ACTUATOR_PARAMS}
    )
    if ident.scenario.actuator.delay != base.actuator.delay:  # found by search_delay
        valve["delay"] = ident.scenario.actuator.delay
    if valve:
        raw.setdefault("actuator", {}).update(valve)
    ref = raw.get("reference", {})
    if isinstance(ref, dict) and isinstance(ref.get("file"), str):
        ref["file"] = str((Path(base.source).parent / ref["file"]).resolve())
    unc = raw.setdefault("uncertainty", {})
    unc.setdefault("samples", base.uncertainty.samples or DEFAULT_SAMPLES)
    factors = unc.setdefault("plant", {})
    for p in ident.params:
        s = ident.log_std[p]
        if p in ident.undetermined or not math.isfinite(s):
            continue
        lo, hi = ident.interval[p]
        if p in ACTUATOR_PARAMS:  # [uncertainty.actuator] takes absolute values
            unc.setdefault("actuator", {})[p] = {"uniform": [lo, hi]}
        else:
            factors[p] = {"loguniform": [lo / ident.estimate[p], hi / ident.estimate[p]]}
    return tomli_w.dumps(raw)


def _number(option: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise IdentifyError(f"{option}: not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise IdentifyError(f"{option}: must be finite and > 0, got {text!r}")
    return value


def parse_bounds(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    """``--bound KEY=LOW:HIGH`` (repeatable; the key's unit) -> {key: (low, high)}."""
    out: dict[str, tuple[float, float]] = {}
    for item in items:
        key, eq, rest = item.partition("=")
        low, colon, high = rest.partition(":")
        if not (eq and colon and key.strip()):
            raise IdentifyError(f"--bound {item!r}: write KEY=LOW:HIGH, e.g. mass=40:200")
        where = f"--bound {key.strip()}"
        out[key.strip()] = (_number(where, low.strip()), _number(where, high.strip()))
    return out


def parse_noise(items: Sequence[str]) -> dict[str, float]:
    """``--noise x=2e-6`` (m) / ``--noise p=2e4`` (Pa) -> {channel: level}."""
    out: dict[str, float] = {}
    for item in items:
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or key not in ("x", "p"):
            raise IdentifyError(f"--noise {item!r}: write x=LEVEL (m) or p=LEVEL (Pa)")
        out[key] = _number(f"--noise {key}", value.strip())
    return out


def _progress_line():
    """A printer of one line to stderr (rich), or None when stderr is not a terminal."""
    if not sys.stderr.isatty():
        return None
    from rich.console import Console

    console = Console(stderr=True, highlight=False)
    return lambda line: console.print(line, markup=False, soft_wrap=True)


def run_identify(
    data: Sequence[str | Path],
    scenario: str | Path,
    params: Sequence[str],
    out: str | Path,
    *,
    use_pressures: bool = True,
    bounds: Sequence[str] = (),
    noise: Sequence[str] = (),
    covariance: str = "white",
    report: str | Path | None = None,
    progress: bool = True,
    delay_search: int | None = None,
    segment: float | None = None,
    bootstrap: int = 0,
    seed: int = 0,
) -> tuple[Identification, str]:
    """Read the records, identify ``params`` on ``scenario``'s plant, write the identified
    scenario to ``out`` (checked to load first); (the identification, its table). ``bounds``,
    ``noise``: the command line's ``--bound`` and ``--noise`` items (:func:`parse_bounds`,
    :func:`parse_noise`); ``covariance``: :func:`identify`'s; ``report``: a directory for
    :func:`tunebench.identification.report.write_report`'s Markdown report and figures;
    ``progress``: a line per stage and iteration on stderr (rich), only when it is a terminal;
    ``delay_search``: D, the valve's delay by :func:`search_delay` over 0..D (None: the base's);
    ``segment``, ``bootstrap``, ``seed``: :func:`identify`'s."""
    limits, sigma = parse_bounds(bounds), parse_noise(noise)
    for key in limits:
        if key not in params:
            raise IdentifyError(f"--bound {key}: not a --param ({', '.join(params)})")
    base = load_scenario(scenario)
    records = [read_record(path) for path in data]
    if report is not None:  # refused before the fit and before anything is written
        where = display_text(str(report))
        if Path(report).exists() and not Path(report).is_dir():
            raise IdentifyError(f"--report {where}: exists and is not a directory")
        try:
            Path(report).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise IdentifyError(f"--report {where}: cannot make the directory: {exc}") from None
    options = dict(
        use_pressures=use_pressures, bounds=limits, sigma=sigma or None, covariance=covariance,
        segment=segment, bootstrap=bootstrap, seed=seed,
        progress=_progress_line() if progress else None,
    )  # fmt: skip
    crit: dict[int, float] = {}
    if delay_search is None:
        ident = identify(records, base, params, **options)
    else:
        ident, crit = search_delay(records, base, params, delay_search, **options)
    text = identified_toml(ident, base, [display_text(str(p)) for p in data])
    try:  # the file must be one that load_scenario reads back
        parse_scenario(tomllib.loads(text), str(out), display_text(Path(out).stem))
    except ScenarioError as exc:
        raise IdentifyError(f"{display_text(str(out))}: the identified scenario: {exc}") from None
    write_atomic(out, text.encode())
    if report is not None:
        from tunebench.identification.report import write_report  # matplotlib: only if asked

        try:
            write_report(ident, records, report)
        except OSError as exc:
            raise IdentifyError(f"--report {display_text(str(report))}: {exc}") from None
    table = ident.table()
    if crit:
        kept = ident.scenario.actuator.delay
        rise = ", ".join(f"{d}: {v - crit[kept]:.3g}" for d, v in crit.items())
        table += f"\ndelay: {kept} control periods kept; V(d) - V({kept}) by delay: {rise}"
    return ident, table


def _simulated_record(base: Scenario, member: Member, seed: int, where: str, command: str):
    """``member`` simulated, its trace's ``command`` column as u and the response with the
    scenario's sensor noise (numpy's generator seeded with ``seed``) as a record; refused
    where it diverges or leaves the stroke."""
    res = simulate_batch([member], trace=True, trace_every=1)
    if res.metrics["diverged"].iloc[0]:
        raise IdentifyError(
            f"--simulate: the response diverges ({res.metrics['diverged_reason'].iloc[0]})"
        )
    tr = res.trace[0, : res.trace_rows[0]]
    t, u, x, p1, p2 = (tr[:, TRACE_COLUMNS.index(c)] for c in ("t", command, "x_p", "p1", "p2"))
    rng = np.random.default_rng(seed)
    x = x + base.sensor.noise_std * rng.standard_normal(x.size)
    p1 = p1 + base.sensor.pressure_noise_std * rng.standard_normal(x.size)
    p2 = p2 + base.sensor.pressure_noise_std * rng.standard_normal(x.size)
    record = Record(t, u, x, p1, p2, file=where)
    try:
        record.check_stroke(base.plant)
    except IdentifyError as exc:
        raise IdentifyError(f"--simulate: {exc}; lower --amplitude") from None
    return record


def _closed_loop_experiment(base, kind, duration, amplitude, out, seed, gains_path, around):
    """:func:`run_experiment` with ``closed_loop``: the reference x_d = around + s(t) through
    a prefilter 10 x faster than the signal's top line (4th order; it passes the signal), the
    file's controller tracking it on the scenario from rest at ``around``."""
    from tunebench.controllers.gains import read_gains_file
    from tunebench.identification.experiment import F_HIGH
    from tunebench.model.references import CsvReference

    gains = read_gains_file(gains_path)
    t, s = input_signal(kind, duration, base.dt, amplitude)
    where = display_text(str(out))
    ref = CsvReference(where, tuple(t.tolist()), tuple((around + s).tolist()),
                       prefilter_omega=2.0 * math.pi * 10.0 * F_HIGH)  # fmt: skip
    n_steps = math.ceil(t[-1] / base.dt - 1e-9) + 1
    sc = dataclasses.replace(
        base, duration=n_steps * base.dt, reference=ref, disturbances=(),
        initial=(float(around), 0.0, None, None), uncertainty=Uncertainty(),
    )  # fmt: skip
    try:
        Record(t, t, around + s).check_stroke(base.plant)
    except IdentifyError as exc:
        raise IdentifyError(f"--around {around:g}, --amplitude {amplitude:g}: {exc}") from None
    member = Member(sc, gains.controller, gains.gains)
    record = _simulated_record(base, member, seed, where, "u_demand")
    rows = min(record.t.size, t.size)
    record = Record(*(a[:rows] for a in (record.t, record.u, record.x, record.p1, record.p2)),
                    file=where)  # fmt: skip
    write_record(out, record)
    return (
        f"{where}: {kind} on the reference about {around:g} m (+-{amplitude:g} m),"
        f" {gains.controller} of {display_text(str(gains_path))} in the loop, {duration:g} s at"
        f" {base.dt:g} s; its command |u| <= {np.max(np.abs(record.u)):.3g} V, x in"
        f" [{record.x.min():.4g}, {record.x.max():.4g}] m"
    )


def run_experiment(
    scenario: str | Path,
    kind: str,
    duration: float,
    amplitude: float,
    out: str | Path,
    *,
    simulate: bool = False,
    seed: int = 0,
    closed_loop: str | Path | None = None,
    around: float = 0.0,
) -> str:
    """An identification input of ``kind`` on ``scenario``'s grid written to ``out`` as CSV
    (``time [s], u [V]``); with ``simulate``, the scenario's true plant's response replayed
    from rest with its sensor noise (Gaussian, ``[sensor]`` noise_std and pressure_noise_std,
    numpy's generator seeded with ``seed``) as a record (``x [m], p1 [Pa], p2 [Pa]`` too). A
    response that leaves the stroke is refused. One line saying what was written.

    ``closed_loop``: a gains file; the experiment is then made around the operating point
    ``around`` (m) in closed loop: the signal (``amplitude`` in m) is added to the position
    reference x_d = around + s(t), the controller of the file holds the axis, and the record is
    its valve command u with the response (simulated: ``simulate`` is implied; the loop runs
    on the scenario's sensor, the record's position noise is drawn here as above). Replay
    such a record with ``identify --segment`` (docs/identification.md)."""
    base = load_scenario(scenario)
    if closed_loop is not None:
        return _closed_loop_experiment(base, kind, duration, amplitude, out, seed, closed_loop,
                                       around)  # fmt: skip
    t, u = input_signal(kind, duration, base.dt, amplitude, base.u_max)
    where = display_text(str(out))
    if not simulate:
        rows = "\n".join(f"{a!r},{b!r}" for a, b in zip(t.tolist(), u.tolist(), strict=True))
        write_atomic(out, ("time [s],u [V]\n" + rows + "\n").encode())
        return f"{where}: {kind} input, {duration:g} s at {base.dt:g} s, |u| <= {amplitude:g} V"
    sc = replay_scenario(base, Record(t, u, np.zeros_like(t)))
    record = _simulated_record(base, Member(sc, "replay"), seed, where, "u")
    x = record.x
    write_record(out, record)
    return (
        f"{where}: {kind} input and the response of {base.name}, {duration:g} s at"
        f" {base.dt:g} s, |u| <= {amplitude:g} V, x in [{x.min():.4g}, {x.max():.4g}] m"
    )
