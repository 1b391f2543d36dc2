"""The reproduction report: the paper's published numbers beside what our simulation gives.

:func:`build` measures everything (four batches: the Table 2 set-up and its variants, a
full-resolution traced batch for the Fig. 3 scenarios and the start-up window, and one batch
per alternative integrator); :func:`render` turns the measurements into Markdown, so every
number in ``results/reproduction.md`` comes from the code. Regenerate it with::

    tunebench report --out results/reproduction.md

A magnitude counts as reproduced when ours/paper lies in :data:`REPRODUCED`.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import hashlib
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tunebench.controllers import PAPER_CONTROLLERS, get_controller
from tunebench.controllers.gains import write_atomic
from tunebench.model.integrators import EULER, HEUN, RK4, Tableau
from tunebench.model.scenario import Scenario, load_scenario
from tunebench.reports import paper
from tunebench.reports.listing import disturbance_text
from tunebench.reports.preflight import BenchError, check_out_dir, progress_steps
from tunebench.sim.batch import Member, simulate_batch
from tunebench.sim.metrics import TABLE2_COLUMNS
from tunebench.version import __version__

__all__ = [
    "COMMAND",
    "DEFAULT_REPORT",
    "REPRODUCED",
    "VARIANTS",
    "Claim",
    "Reproduction",
    "Variant",
    "build",
    "render",
    "write_report",
]

DEFAULT_REPORT = Path("results/reproduction.md")
COMMAND = "tunebench report --out results/reproduction.md"
REPRODUCED = (0.9, 1.1)  # ours/paper inside this range: the magnitude is reproduced
HEADLINE_TOLERANCE = 0.01  # a stated percentage is supported within 1 percentage point
WINDOW_START = 5.0  # s: the "after start-up" statistics skip t < 5 s (or half a short run)
_NAMES = {"abca": "ABCA", "bsmca": "BSMCA", "pid": "PID"}


def _both(**changes: float) -> Callable[[Scenario], Scenario]:
    """Change the true plant and the controllers' model alike (the paper's plant was X)."""

    def apply(sc: Scenario) -> Scenario:
        return dataclasses.replace(
            sc, plant=sc.plant.replace(**changes), model=sc.model.replace(**changes)
        )

    return apply


def _same(sc: Scenario) -> Scenario:
    return sc


@dataclasses.dataclass(frozen=True)
class Variant:
    """One measured departure from our Table 2 set-up, and the gap it might explain."""

    key: str
    group: str  # which open point of the paper it probes
    title: str
    scenario: Callable[[Scenario], Scenario] = _same
    gains: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)
    controllers: tuple[str, ...] = PAPER_CONTROLLERS
    tableau: Tableau = RK4
    window: bool = False  # statistics after start-up only (from a full-resolution trace)


VARIANTS: tuple[Variant, ...] = (
    Variant("baseline", "as built", "ours: K_i 4e-5 m/V, rho 850, S_f(x2) c 1000, 25 s, RK4"),
    Variant(
        "ki-printed", "valve gain", "K_i = 4e-8 m/V (Table 1 as printed; scenario "
        "table1-as-printed)", _both(valve_gain=4.0e-8),
    ),
    Variant("ki-plus20", "valve gain", "K_i = 4.8e-5 m/V (+20 %)", _both(valve_gain=4.8e-5)),
    Variant("rho-700", "oil density", "rho = 700 kg/m^3", _both(oil_density=700.0)),
    Variant("rho-900", "oil density", "rho = 900 kg/m^3", _both(oil_density=900.0)),
    Variant(
        "rho-900-plant", "oil density", "rho = 900 kg/m^3 in the plant, 850 in the model",
        lambda sc: sc.with_plant(oil_density=900.0),
    ),
    Variant("slope-100", "friction shape", "S_f slope c = 100 s/m", _both(friction_slope=100.0)),
    Variant("slope-1e4", "friction shape", "S_f slope c = 1e4 s/m", _both(friction_slope=1e4)),
    Variant("no-friction", "friction shape", "A_f = 0 (no Coulomb friction)",
            _both(coulomb_friction=0.0)),
    Variant("t-23", "duration", "duration 23 s (the least the text allows)",
            lambda sc: dataclasses.replace(sc, duration=23.0)),
    Variant("t-30", "duration", "duration 30 s",
            lambda sc: dataclasses.replace(sc, duration=30.0)),
    Variant("window", "time window", f"statistics over t >= {WINDOW_START:g} s only (no start-up)",
            window=True),
    Variant("dt-1e-4", "integration step", "dt = 0.1 ms (control and integration)",
            lambda sc: dataclasses.replace(sc, dt=1.0e-4)),
    Variant("dt-5e-5", "integration step", "dt = 0.05 ms",
            lambda sc: dataclasses.replace(sc, dt=5.0e-5)),
    Variant("euler", "integration step", "forward Euler at dt = 0.2 ms", tableau=EULER),
    Variant("heun", "integration step", "Heun (RK2) at dt = 0.2 ms", tableau=HEUN),
    Variant("cross-term", "ABCA cross term", "ABCA with cross_term = 1 (cancels k1^2 e1 e2)",
            gains={"abca": {"cross_term": 1.0}}, controllers=("abca",)),
    Variant("x3d-difference", "ABCA reconstruction",
            "ABCA with x3d' as a backward difference (x3d_derivative = 1)",
            gains={"abca": {"x3d_derivative": 1.0}}, controllers=("abca",)),
    Variant("eta-0", "BSMCA reconstruction", "BSMCA switching gain eta = 0",
            gains={"bsmca": {"eta": 0.0}}, controllers=("bsmca",)),
    Variant("eta-1e4", "BSMCA reconstruction", "BSMCA eta = 1e4 N/s",
            gains={"bsmca": {"eta": 1.0e4}}, controllers=("bsmca",)),
    Variant("phi-0.1", "BSMCA reconstruction", "BSMCA boundary layer phi = 0.1 N",
            gains={"bsmca": {"phi": 0.1}}, controllers=("bsmca",)),
    Variant("no-disturbance", "disturbance", "f = 0 (how much of e is due to f)",
            lambda sc: dataclasses.replace(sc, disturbances=())),
)  # fmt: skip


# --- measuring ---------------------------------------------------------------------------


@dataclasses.dataclass
class Fig3Result:
    claim: paper.Fig3Claim
    scenario: Scenario
    max_output: float  # m
    max_output_time: float  # s
    max_input: float  # m
    relative_error: float  # |max x_p - max x_d| / max x_d
    max_abs_error: float  # m, over the whole run


@dataclasses.dataclass
class Reproduction:
    """Everything the report says, measured."""

    scenario: Scenario
    ours: pd.DataFrame  # Table 2 set-up at paper gains: index controller, all metrics
    variants: pd.DataFrame  # one row per variant x controller: variant, controller, metrics
    fig3: list[Fig3Result]
    max_input: float  # m, max of x_d in the Table 2 run
    last_crest: float  # s, the last time x_d reaches it
    theta3_range: float  # N, max |theta_hat_3| of ABCA over the Table 2 run
    created: str


def _window_metrics(frame: pd.DataFrame, start: float) -> dict[str, float]:
    """Error statistics of a full-resolution trace over t >= start (population std)."""
    e = frame.loc[frame["t"] >= start, "e"].to_numpy()
    return {
        "max": e.max(),
        "min": e.min(),
        "mean": e.mean(),
        "rms": math.sqrt(np.mean(e * e)),
        "std": e.std(),
        "peak_to_peak": e.max() - e.min(),
        "max_abs": np.abs(e).max(),
        "u_max_abs": np.abs(frame.loc[frame["t"] >= start, "u"].to_numpy()).max(),
        "diverged": False,
    }


def build(
    table2: str | Path | Scenario = paper.TABLE2_SCENARIO,
    fig3: Sequence[paper.Fig3Claim] = paper.FIG3_CLAIMS,
    fig3_scenarios: Mapping[str, str | Path | Scenario] | None = None,
    variants: Sequence[Variant] = VARIANTS,
    step: Callable[[str], None] = lambda description: None,
) -> Reproduction:
    """Measure the Table 2 set-up, its variants and the Fig. 3 claims.

    ``fig3_scenarios`` maps a claim's scenario name to the scenario to run (default: itself).
    """
    base = load_scenario(table2)
    fig3_sc = [load_scenario((fig3_scenarios or {}).get(c.scenario, c.scenario)) for c in fig3]

    # Variants, one batch per integrator.
    rows = []
    tableaus = {v.tableau.name: v.tableau for v in variants if not v.window}
    for tableau in tableaus.values():
        todo = [v for v in variants if v.tableau.name == tableau.name and not v.window]
        step(f"simulating {sum(len(v.controllers) for v in todo)} variant runs ({tableau.name})")
        members = [
            Member(v.scenario(base), c, dict(v.gains.get(c, {})), label=v.key)
            for v in todo
            for c in v.controllers
        ]
        result = simulate_batch(members, tableau=tableau)
        frame = result.metrics.rename(columns={"gains": "variant"})
        rows.append(frame.drop(columns="scenario"))

    # Full-resolution traces: the Table 2 runs (start-up window, x_d, theta_hat) and Fig. 3.
    step("simulating traced runs (Table 2 and Fig. 3)")
    traced = [Member(base, c, label="baseline") for c in PAPER_CONTROLLERS]
    traced += [Member(sc, paper.FIG3_CONTROLLER, label="fig3") for sc in fig3_sc]
    result = simulate_batch(traced, trace=True, trace_every=1)
    frames = [result.trace_frame(i) for i in range(len(traced))]
    start = min(WINDOW_START, 0.5 * base.duration)
    for v in variants:
        if v.window:
            for i, c in enumerate(PAPER_CONTROLLERS):
                if c in v.controllers:
                    rows.append(
                        pd.DataFrame(
                            [
                                {
                                    "controller": c,
                                    "variant": v.key,
                                    **_window_metrics(frames[i], start),
                                }
                            ]
                        )
                    )
    table = pd.concat(rows, ignore_index=True)
    order = {v.key: i for i, v in enumerate(variants)}
    table = table.sort_values(
        ["variant", "controller"],
        key=lambda col: col.map(order if col.name == "variant" else PAPER_CONTROLLERS.index),
        kind="stable",
    ).reset_index(drop=True)
    ours = table[table["variant"] == "baseline"].set_index("controller")

    ref = frames[0]
    max_input = ref["x_d"].max()
    crest = ref["t"][ref["x_d"] >= max_input - 1e-6].to_numpy()
    last_crest = float(crest[-1])
    abca = frames[PAPER_CONTROLLERS.index("abca")]
    theta3 = float(abca["theta_hat_3"].abs().max())

    fig3_results = []
    for claim, sc, frame in zip(fig3, fig3_sc, frames[len(PAPER_CONTROLLERS) :], strict=True):
        j = frame["x_p"].idxmax()
        peak_in = frame["x_d"].max()
        fig3_results.append(
            Fig3Result(
                claim,
                sc,
                max_output=float(frame["x_p"][j]),
                max_output_time=float(frame["t"][j]),
                max_input=float(peak_in),
                relative_error=float(abs(frame["x_p"][j] - peak_in) / peak_in),
                max_abs_error=float(frame["e"].abs().max()),
            )
        )
    created = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    return Reproduction(
        base, ours, table, fig3_results, float(max_input), last_crest, theta3, created
    )


# --- judging -----------------------------------------------------------------------------


def reproduced(ratio: float) -> bool:
    return REPRODUCED[0] <= ratio <= REPRODUCED[1]


def paper_max_abs(controller: str) -> float:
    row = paper.PAPER_TABLE2[controller]
    return max(abs(row["max"]), abs(row["min"]))


def reduction(best: float, other: float) -> float:
    """How far ``best`` lies below ``other``, as a fraction of ``other``: 1 - best/other."""
    return 1.0 - best / other


def _e(x: float) -> str:
    return f"{x:.3e}"


def _g(x: float) -> str:
    return f"{x:.3g}"


def _pct(x: float) -> str:
    return f"{100.0 * x:.2f} %"


def _md(text: str) -> str:
    """Text for a Markdown table cell: a bare | would end the cell."""
    return text.replace("|", "\\|")


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def _variant(rep: Reproduction, key: str, controller: str) -> pd.Series | None:
    rows = rep.variants[
        (rep.variants["variant"] == key) & (rep.variants["controller"] == controller)
    ]
    return None if rows.empty else rows.iloc[0]


# --- rendering ---------------------------------------------------------------------------


def _table2_section(rep: Reproduction) -> list[str]:
    lines = [
        "## 1. Table 2, cell by cell",
        "",
        f"Scenario `{rep.scenario.name}` ({rep.scenario.description}), the paper's gains, "
        f"duration {rep.scenario.duration:g} s, dt = {rep.scenario.dt * 1e3:g} ms, RK4. "
        'Table 2\'s "Rms" column holds the standard deviation, so it is compared with our '
        "`std`; our true root mean square is listed beside it. "
        f"A magnitude counts as reproduced when ours/paper lies in [{REPRODUCED[0]:g}, "
        f"{REPRODUCED[1]:g}].",
        "",
        "| Controller | Table 2 column | paper (m) | ours (m) | ours / paper | reproduced |",
        "|---|---|---:|---:|---:|---|",
    ]
    for c in ("pid", "bsmca", "abca"):
        for title, key in TABLE2_COLUMNS.items():
            ours = rep.ours.loc[c, key]
            theirs = paper.PAPER_TABLE2[c][key]
            ratio = ours / theirs
            verdict = _yes(reproduced(ratio))
            if key == "mean":
                verdict = "n/a (mean ~ 0)"
            label = f"{title} (std)" if key == "std" else title
            lines.append(
                f"| {_NAMES[c]} | {label} | {_e(theirs)} | {_e(ours)} | {_g(ratio)} | {verdict} |"
            )
    lines += [
        "",
        "Our other statistics on the same runs:",
        "",
        "| Controller | rms (m) | max abs e (m) | iae (m s) | max abs u (V) | rms u (V) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for c in ("pid", "bsmca", "abca"):
        r = rep.ours.loc[c]
        cells = [_e(r[k]) for k in ("rms", "max_abs", "iae", "u_max_abs", "u_rms")]
        lines.append(f"| {_NAMES[c]} | " + " | ".join(cells) + " |")
    share = max(
        max(abs(paper.PAPER_TABLE2[c]["mean"] / paper.PAPER_TABLE2[c]["std"]) for c in _NAMES),
        max(abs(rep.ours.loc[c, "mean"] / rep.ours.loc[c, "std"]) for c in _NAMES),
    )
    lines += [
        "",
        f"The means are at most {100 * share:.1f} % of the standard deviations, in the paper "
        "and in ours: they are the residue of a zero-mean oscillation and depend on where the "
        "run stops (see the duration variants), so their ratio carries little information.",
        "",
    ]
    return lines


def _variants_section(rep: Reproduction) -> list[str]:
    lines = [
        "## 2. Measured variants",
        "",
        "Each row changes one thing in our Table 2 set-up. Plant changes apply to the true plant "
        "and the controllers' model alike unless the row says otherwise. Columns: our max |e| "
        "(m), its ratio to the paper's max |e| (the larger of |Max| and |Min| in Table 2), our "
        "std and its ratio to Table 2's Rms, and the largest |u| (V).",
        "",
        "| Variant | probes | "
        + " | ".join(
            f"{_NAMES[c]} max abs e | / paper | std / paper | max abs u" for c in PAPER_CONTROLLERS
        )
        + " |",
        "|---|---|" + "---:|---:|---:|---:|" * len(PAPER_CONTROLLERS),
    ]
    keys = list(dict.fromkeys(rep.variants["variant"]))
    titles = {v.key: v for v in VARIANTS}
    for key in keys:
        v = titles.get(key)
        cells = []
        for c in PAPER_CONTROLLERS:
            r = _variant(rep, key, c)
            if r is None:
                cells += ["", "", "", ""]
            elif r["diverged"]:
                cells += ["diverged", "", "", ""]
            else:
                p = paper.PAPER_TABLE2[c]
                cells += [
                    _e(r["max_abs"]),
                    _g(r["max_abs"] / paper_max_abs(c)),
                    _g(r["std"] / p["std"]),
                    _g(r["u_max_abs"]),
                ]
        title = v.title if v else key
        group = v.group if v else ""
        lines.append(f"| {title} | {group} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines


def _effect(rep: Reproduction, key: str, c: str, metric: str = "max_abs") -> float | None:
    """Relative change of ``metric`` from the baseline under variant ``key``."""
    r = _variant(rep, key, c)
    if r is None or r["diverged"]:
        return None
    return r[metric] / rep.ours.loc[c, metric] - 1.0


def _closest(rep: Reproduction, c: str) -> tuple[str, float]:
    """The variant whose max |e| comes nearest the paper's (in log ratio)."""
    rows = rep.variants[(rep.variants["controller"] == c) & ~rep.variants["diverged"]]
    ratios = rows["max_abs"].to_numpy() / paper_max_abs(c)
    i = int(np.argmin(np.abs(np.log(ratios))))
    return str(rows["variant"].iloc[i]), float(ratios[i])


def _insensitive(rep: Reproduction, c: str, below: float = 0.01) -> list[str]:
    keys = []
    for key in dict.fromkeys(rep.variants["variant"]):
        if key == "baseline":
            continue
        change = _effect(rep, key, c)
        if change is not None and abs(change) < below:
            keys.append(key)
    return keys


def _largest(rep: Reproduction, c: str, exclude: Sequence[str] = ()) -> str | None:
    """The variant that moves ``c``'s max |e| the most (in log ratio)."""
    best, size = None, 0.0
    for key in dict.fromkeys(rep.variants["variant"]):
        change = _effect(rep, key, c)
        if key in exclude or change is None or change <= -1.0:
            continue
        if abs(math.log1p(change)) > size:
            best, size = key, abs(math.log1p(change))
    return best


def _change(rep: Reproduction, key: str, c: str, metric: str = "max_abs") -> str:
    change = _effect(rep, key, c, metric)
    if change is None:
        r = _variant(rep, key, c)
        return "not measured" if r is None else "diverges"
    return f"{100.0 * change:+.1f} %"


def _small(rep: Reproduction, c: str, *keys: str, below: float = 0.05) -> bool:
    """Every variant in ``keys`` moves max |e| by less than ``below`` (relative)."""
    changes = [_effect(rep, k, c) for k in keys]
    return all(x is not None and abs(x) < below for x in changes)


def _gaps_section(rep: Reproduction) -> list[str]:
    titles = {v.key: v.title for v in VARIANTS}
    p = rep.scenario.plant
    kp = get_controller("pid").defaults(rep.scenario.model)["kp"]
    # First-order estimate of PID's error: the valve's no-load velocity gain K_v =
    # g sqrt((p_s - p_r)/2) / A turns u = k_p e into x_p' ~ k_p K_v e, so e ~ x_d' / (k_p K_v).
    k_v = p.flow_gain * math.sqrt(0.5 * (p.supply_pressure - p.return_pressure)) / p.piston_area
    peak_speed = rep.scenario.reference.amplitude * rep.scenario.reference.omega
    lag = peak_speed / (kp * k_v)
    # Hydraulic natural frequency at mid-stroke: K_h = beta_e A^2 (1/V01 + 1/V02).
    k_h = p.bulk_modulus * p.piston_area**2 * (1.0 / p.volume_1 + 1.0 / p.volume_2)
    w_h = math.sqrt(k_h / p.mass)
    f_hz = ", ".join(
        f"{d.frequency:g}" for d in rep.scenario.disturbances if d.kind in ("sine", "cosine")
    )

    def ratio(c: str, metric: str = "max_abs") -> str:
        theirs = paper_max_abs(c) if metric == "max_abs" else paper.PAPER_TABLE2[c][metric]
        return _g(rep.ours.loc[c, metric] / theirs)

    def fell(key: str, c: str, by: float) -> bool:
        change = _effect(rep, key, c)
        return change is not None and change < -by

    lines = ["## 3. The gaps, and what we measured about each", ""]
    for c in ("pid", "bsmca", "abca"):
        closest, closest_ratio = _closest(rep, c)
        flat = _insensitive(rep, c)
        lines += [
            f"### {_NAMES[c]}: max |e| {ratio(c)}x, std {ratio(c, 'std')}x the paper's",
            "",
            f"- Closest measured variant: {titles.get(closest, closest)}, max |e| "
            f"{_g(closest_ratio)}x the paper's "
            f"({'within' if reproduced(closest_ratio) else 'outside'} the reproduced range).",
            "- Variants that move max |e| by less than 1 %: "
            + (", ".join(titles.get(k, k) for k in flat) or "none")
            + ".",
        ]
        if c == "pid":
            no_f = _variant(rep, "no-disturbance", c)
            g_helps = any(fell(k, c, 0.05) for k in ("ki-plus20", "rho-700"))
            printed = _variant(rep, "ki-printed", c)
            amplitude = rep.scenario.reference.amplitude
            lines += [
                f"- A first-order estimate: the valve's no-load velocity gain is "
                f"K_v = g sqrt((p_s - p_r)/2) / A = {_g(k_v)} (m/s)/V, so u = k_p e moves the "
                f"piston at k_p K_v e and the error at the reference's peak speed "
                f"{_g(peak_speed)} m/s is about x_d' / (k_p K_v) = {_e(lag)} m. With f = 0 we "
                f"measure {_e(no_f['max_abs']) if no_f is not None else 'n/a'} m: PID's error "
                "is mostly this velocity lag, set by the flow gain g = sqrt(2/rho) C_d omega K_i.",
                f"- The valve gain as printed (4e-8 m/V) makes g 1000 times smaller: max |e| "
                f"{_change(rep, 'ki-printed', c)}"
                + (
                    ", about the reference's amplitude: PID does not track at all. This is why "
                    "we use 4e-5 m/V."
                    if printed is not None and printed["max_abs"] > 0.9 * amplitude
                    else "."
                ),
                f"- A larger g {'lowers' if g_helps else 'does not lower'} PID's max |e| much: "
                "+20 % K_i "
                f"gives {_change(rep, 'ki-plus20', c)}, rho = 700 gives "
                f"{_change(rep, 'rho-700', c)}. The hydraulic mode at mid-stroke "
                f"(omega_h = sqrt(beta_e A^2 (1/V01 + 1/V02) / m) = {_g(w_h)} rad/s = "
                f"{_g(w_h / (2 * math.pi))} Hz) lies near the {f_hz or 'no'} Hz disturbance, "
                "and a stiffer valve loop rings rather than tracks better.",
                f"- Without Coulomb friction max |e| changes by {_change(rep, 'no-friction', c)}: "
                "friction damps that mode. The paper prints the friction shape as a function "
                "of x^2 (which never changes sign with the motion, so it cannot be a friction "
                "law); what the paper actually simulated is unknown and may account for part "
                "of the gap.",
                f"- Duration moves std by {_change(rep, 't-30', c, 'std')} (30 s) and "
                f"{_change(rep, 't-23', c, 'std')} (23 s) and changes the mean "
                f"({_e(rep.ours.loc[c, 'mean'])} at {rep.scenario.duration:g} s, "
                + ", ".join(
                    f"{_e(r['mean'])} at {k[2:]} s"
                    for k in ("t-23", "t-30")
                    if (r := _variant(rep, k, c)) is not None
                )
                + ").",
            ]
            if not reproduced(closest_ratio):
                lines.append(
                    "- Not explained: no measured variant brings PID's max |e| into the "
                    "reproduced range. The paper does not describe its PID (derivative "
                    "filter, sample time, units of k_p)."
                )
        elif c == "bsmca":
            switching = _small(rep, c, "eta-0", "eta-1e4", "phi-0.1")
            lines += [
                "- Our BSMCA is a reconstruction: the paper's law (Sec. 5) is garbled, so we use "
                "the standard backstepping sliding-mode design on Eq. (5) with its k1, k2, k3 "
                "and our own switching gain eta and boundary layer phi.",
                f"- The switching part {'barely matters (< 5 %)' if switching else 'matters'}: "
                f"eta = 0 gives {_change(rep, 'eta-0', c)}, eta = 1e4 "
                f"{_change(rep, 'eta-1e4', c)}, phi = 0.1 {_change(rep, 'phi-0.1', c)}.",
                f"- Over t >= {WINDOW_START:g} s only, max |e| changes by "
                f"{_change(rep, 'window', c)}"
                + (
                    ": our largest error is a start-up transient."
                    if fell("window", c, 0.05)
                    else "."
                )
                + f" With f = 0 it changes by {_change(rep, 'no-disturbance', c)}"
                + (
                    ": the rest is the response to the disturbance f, which no term of the law "
                    "estimates."
                    if fell("no-disturbance", c, 0.9)
                    else "."
                ),
                "- The paper's garbled law lists f among its parameters (theta_3 = f), so its "
                "BSMCA may have been given the disturbance. A law told f cancels it, and its "
                "error would approach our f = 0 run's; we have not built that law, so this "
                "stays our leading, unmeasured explanation.",
            ]
        else:
            ki = _variant(rep, "ki-printed", c)
            diff = _variant(rep, "x3d-difference", c)
            between = (
                diff is not None
                and not diff["diverged"]
                and min(diff["max_abs"], rep.ours.loc[c, "max_abs"])
                < paper_max_abs(c)
                < max(diff["max_abs"], rep.ours.loc[c, "max_abs"])
            )
            lines += [
                "- ABCA inverts the model (Eq. 20), so when plant and model agree the valve "
                "gain and rho leave its error unchanged. The printed K_i (4e-8 m/V) keeps the "
                f"error but needs max |u| = {_g(ki['u_max_abs']) if ki is not None else 'n/a'}"
                " V, far beyond a servo valve's input range.",
                f"- With f = 0 max |e| changes by {_change(rep, 'no-disturbance', c)}"
                + (
                    ": nearly all of our ABCA's error is the disturbance's."
                    if fell("no-disturbance", c, 0.9)
                    else "."
                )
                + f" Over the run max |theta_hat_3| = {_e(rep.theta3_range)} N while f swings "
                "+-20 N: with Gamma_3 = 1 the estimate of d_n cannot follow a 2 Hz force, so "
                "ABCA acts here as backstepping with fixed parameters.",
                f"- Cancelling Eq. (15)'s cross term (cross_term = 1) changes max |e| by "
                f"{_change(rep, 'cross-term', c)} and std by "
                f"{_change(rep, 'cross-term', c, 'std')}.",
                f"- Over t >= {WINDOW_START:g} s only, max |e| changes by "
                f"{_change(rep, 'window', c)}"
                + (": our Min is a start-up transient." if fell("window", c, 0.05) else "."),
                "- How x3d' is formed: Eq. (20) needs x3d', which contains x2'. By default we "
                "take x2' from the model with the current estimates, which lack f; a backward "
                "difference of x3d (x3d_derivative = 1, what a discrete derivative block gives) "
                "sees the true x2' and so feeds the disturbance forward. It changes max |e| by "
                f"{_change(rep, 'x3d-difference', c)}"
                + (
                    f" to {_g(diff['max_abs'] / paper_max_abs(c))}x the paper's"
                    if diff is not None and not diff["diverged"]
                    else ""
                )
                + (
                    ". The paper's ABCA lies between our two ways of forming x3d', and the "
                    "paper does not say which it used"
                    if between
                    else ""
                )
                + (
                    "; no other implementation choice we measured moves it as much."
                    if _largest(rep, c, exclude=("no-disturbance",)) == "x3d-difference"
                    else "."
                ),
            ]
        lines.append("")
    return lines


def _fig3_section(rep: Reproduction) -> list[str]:
    lines = [
        "## 4. Fig. 3: ABCA under four disturbances",
        "",
        "Relative error is |max x_p - max x_d| / max x_d; the paper's four values follow from "
        f"this definition and its maximum input {paper.FIG3_MAX_INPUT:.4f} m. The paper gives "
        "the disturbance amplitude only for the cosine; the step, ramp and pulse in our "
        "scenarios are our choice, so for them only the bound matters.",
        "",
        "| Scenario | our disturbance | paper max x_p (m) | ours (m) | at t (s) | paper rel. error "
        "| ours | ours < 5 % | ours within 0.1 pp of paper | our max abs e (m) |",
        "|---|---|---:|---:|---:|---:|---:|---|---|---:|",
    ]
    for r in rep.fig3:
        close = abs(r.relative_error - r.claim.relative_error) <= 0.001
        lines.append(
            f"| `{r.scenario.name}` | {disturbance_text(r.scenario)} | "
            f"{r.claim.max_output:.4f} | {r.max_output:.4f} | {r.max_output_time:.3f} | "
            f"{100 * r.claim.relative_error:.2f} % | {100 * r.relative_error:.2f} % | "
            f"{_yes(r.relative_error < 0.05)} | {_yes(close)} | {_e(r.max_abs_error)} |"
        )
    lines += [
        "",
        f"Maximum input: the paper gives {paper.FIG3_MAX_INPUT:.4f} m at "
        f"t = {paper.FIG3_MAX_INPUT_TIME:.3f} s. Ours is {rep.max_input:.4f} m, reached at "
        "every crest t = pi/4 + k pi once the ramp-up is over; the last crest in our "
        f"{rep.scenario.duration:g} s run is at t = {rep.last_crest:.3f} s.",
        "",
    ]
    cos = next((r for r in rep.fig3 if r.claim.scenario.endswith("cosine")), None)
    if cos is not None:
        table2_err = paper_max_abs("abca")
        lines += [
            f"The paper's cosine case (0.5 % = {_e(cos.claim.relative_error * 0.2)} m below "
            f"the input) implies a larger ABCA error than its own Table 2 "
            f"({_e(table2_err)} m) under a disturbance of the same size. Ours: max |e| "
            f"{_e(cos.max_abs_error)} m under the cosine, {_e(rep.ours.loc['abca', 'max_abs'])} m "
            "under Table 2's sine.",
            "",
        ]
    return lines


@dataclasses.dataclass(frozen=True)
class Claim:
    text: str  # what the paper says (our words)
    supported: bool  # by our simulation
    numbers: str  # the evidence


def _claims(rep: Reproduction) -> list[Claim]:
    o = rep.ours
    window = rep.variants[rep.variants["variant"] == "window"].set_index("controller")
    claims = []
    for c, stated in paper.HEADLINE_REDUCTION.items():
        from_table = reduction(paper.PAPER_TABLE2["abca"]["max"], paper.PAPER_TABLE2[c]["max"])
        ours_abs = reduction(o.loc["abca", "max_abs"], o.loc[c, "max_abs"])
        ours_max = reduction(o.loc["abca", "max"], o.loc[c, "max"])
        # The paper computes its percentages from Table 2's Max column; so do we, first.
        close = abs(ours_max - stated) <= HEADLINE_TOLERANCE
        numbers = f"ours {_pct(ours_max)} on Max (the paper's basis), {_pct(ours_abs)} on max |e|"
        if {"abca", c} <= set(window.index):
            ours_win = reduction(window.loc["abca", "max_abs"], window.loc[c, "max_abs"])
            numbers += f", {_pct(ours_win)} on max |e| over t >= {WINDOW_START:g} s"
        diff = _variant(rep, "x3d-difference", "abca")
        if diff is not None and not diff["diverged"]:
            numbers += (
                f", {_pct(reduction(diff['max'], o.loc[c, 'max']))} on Max with ABCA's x3d' "
                "as a difference"
            )
        numbers += f"; Table 2's own Max column gives {_pct(from_table)}"
        if abs(from_table - stated) > HEADLINE_TOLERANCE:
            numbers += ", so the stated value does not follow from the paper's own table"
        text = f"ABCA's maximum error is {_pct(stated)} below {_NAMES[c]}'s (abstract, Sec. 5-6)"
        claims.append(Claim(text, close, numbers))

    order = ("abca", "bsmca", "pid")
    for metric, title in (
        ("max_abs", "max |e|"),
        ("std", "std (Table 2's Rms column)"),
        ("peak_to_peak", "peak to peak"),
    ):
        values = [o.loc[c, metric] for c in order]
        numbers = ", ".join(f"{_NAMES[c]} {_e(v)}" for c, v in zip(order, values, strict=True))
        ranked = values[0] < values[1] < values[2]
        claims.append(Claim(f"ABCA < BSMCA < PID on {title}, Table 2", ranked, numbers))

    ratio = o.loc["pid", "max_abs"] / o.loc["abca", "max_abs"]
    claims.append(
        Claim(
            "ABCA's error is two orders of magnitude below PID's (Sec. 5, Fig. 4)",
            ratio >= 100.0,
            f"ours: PID / ABCA = {_g(ratio)} on max |e|",
        )
    )
    for c in ("pid", "bsmca", "abca"):
        ratio = o.loc[c, "max_abs"] / paper_max_abs(c)
        claims.append(
            Claim(
                f"{_NAMES[c]}'s max |e| is {_e(paper_max_abs(c))} m (Table 2)",
                reproduced(ratio),
                f"ours {_e(o.loc[c, 'max_abs'])} m, {_g(ratio)}x",
            )
        )
    for c in ("pid", "bsmca", "abca"):
        ratio = o.loc[c, "max_abs"] / paper.FIG4_MAX_ERROR[c]
        claims.append(
            Claim(
                f"Fig. 4: {_NAMES[c]}'s max |e| is about {_e(paper.FIG4_MAX_ERROR[c])} m",
                reproduced(ratio),
                f"ours {_e(o.loc[c, 'max_abs'])} m, {_g(ratio)}x"
                + ("; Table 2 gives 3.267e-04 m for BSMCA" if c == "bsmca" else ""),
            )
        )
    claims.append(
        Claim(
            "Under the four Fig. 3 disturbances the relative error stays within 5 % (Sec. 6)",
            all(r.relative_error < 0.05 for r in rep.fig3),
            ", ".join(f"{r.scenario.name} {100 * r.relative_error:.2f} %" for r in rep.fig3),
        )
    )
    for r in rep.fig3:
        chosen = "" if r.claim.scenario.endswith("cosine") else " (our disturbance is chosen)"
        claims.append(
            Claim(
                f"Fig. 3, {r.claim.disturbance}: max output {r.claim.max_output:.4f} m, "
                f"relative error {100 * r.claim.relative_error:.2f} %",
                abs(r.relative_error - r.claim.relative_error) <= 0.001,
                f"ours {r.max_output:.4f} m, {100 * r.relative_error:.2f} %{chosen}",
            )
        )
    return claims


def _claims_section(rep: Reproduction) -> list[str]:
    claims = _claims(rep)
    lines = [
        "## 5. The paper's claims: supported or not",
        "",
        "| Claim | our simulation supports it | numbers |",
        "|---|---|---|",
    ]
    for claim in claims:
        verdict = "**yes**" if claim.supported else "**no**"
        lines.append(f"| {_md(claim.text)} | {verdict} | {_md(claim.numbers)} |")
    yes = [c.text for c in claims if c.supported]
    no = [c.text for c in claims if not c.supported]
    lines += [
        "",
        f"In short, our simulation supports {len(yes)} of the {len(claims)} claims.",
        "",
        "- Supported: " + ("; ".join(yes) or "none") + ".",
        "- Not supported: " + ("; ".join(no) or "none") + ".",
        "",
    ]
    return lines


def _ranking_robustness(rep: Reproduction) -> str:
    """In how many variants the three controllers keep the paper's order on max |e|."""
    titles = {v.key: v.title for v in VARIANTS}
    kept, broken = 0, []
    for key, rows in rep.variants.groupby("variant", sort=False):
        rows = rows.set_index("controller")
        if set(PAPER_CONTROLLERS) <= set(rows.index) and not rows["diverged"].any():
            v = rows["max_abs"]
            if v["abca"] < v["bsmca"] < v["pid"]:
                kept += 1
            else:
                broken.append(titles.get(str(key), str(key)))
    not_in = f" (not in: {'; '.join(broken)})" if broken else ""
    return (
        f"The order ABCA < BSMCA < PID on max |e| holds in {kept} of the {kept + len(broken)} "
        f"variants that ran all three controllers{not_in}; the absolute errors are not "
        "reproduced, so percentages built on them depend on details the paper leaves out "
        "(Section 3)."
    )


def _summary_section(rep: Reproduction) -> list[str]:
    ratios = [
        rep.ours.loc[c, key] / paper.PAPER_TABLE2[c][key]
        for c in PAPER_CONTROLLERS
        for key in TABLE2_COLUMNS.values()
        if key != "mean"
    ]
    inside = sum(reproduced(r) for r in ratios)
    claims = _claims(rep)
    per = {
        c: ", ".join(
            _g(rep.ours.loc[c, k] / paper.PAPER_TABLE2[c][k])
            for k in TABLE2_COLUMNS.values()
            if k != "mean"
        )
        for c in ("pid", "bsmca", "abca")
    }
    return [
        "## Summary",
        "",
        f"- Table 2: {inside} of the {len(ratios)} magnitude cells (Max, Min, Rms, Peak to "
        f"peak) are within [{REPRODUCED[0]:g}, {REPRODUCED[1]:g}] of the paper's. Ours/paper: "
        + "; ".join(f"{_NAMES[c]} {v}" for c, v in per.items())
        + ".",
        f"- Claims: our simulation supports {sum(c.supported for c in claims)} of the "
        f"{len(claims)} listed in Section 5.",
        "- " + _ranking_robustness(rep),
        "",
    ]


def render(rep: Reproduction) -> str:
    """The report as Markdown."""
    source = Path(rep.scenario.source)
    digest = hashlib.sha256(source.read_bytes()).hexdigest()[:12] if source.is_file() else "-"
    lines = [
        "# Reproduction report",
        "",
        f"Generated by `{COMMAND}` (tunebench {__version__}, {rep.created}); do not "
        "edit by hand, regenerate it.",
        "",
        f"Paper: {paper.CITATION}. Its Table 2, Fig. 3 and headline numbers are copied in "
        "`tunebench/reports/paper.py`; everything else below is measured by the code. Table 2"
        " set-up: "
        f"scenario file `{source.name}` (sha256 {digest}).",
        "",
    ]
    lines += _summary_section(rep)
    lines += _table2_section(rep)
    lines += _variants_section(rep)
    lines += _gaps_section(rep)
    lines += _fig3_section(rep)
    lines += _claims_section(rep)
    return "\n".join(lines)


def write_report(out: Path = DEFAULT_REPORT, progress: bool = True, **build_options: Any) -> Path:
    """The ``report`` command: measure, render, write ``out`` atomically."""
    if out.is_dir():
        raise BenchError(f"cannot write the report to {out}: it is a folder")
    check_out_dir(out.parent)
    with progress_steps(progress, total=5) as step:
        rep = build(step=step, **build_options)
        step("writing the report")
        write_atomic(out, render(rep).encode())
    print(f"wrote {out}")
    return out
