"""The reproduction report: the paper's published numbers beside what our simulation gives.

:func:`build` measures (:mod:`tunebench.reports.measurements`), the judgments of
:mod:`tunebench.reports.comparison` read the measurements against the paper, and
:func:`render` writes both as Markdown, one function per section, so every number in
``results/reproduction.md`` comes from the code. The sections only write: the physics (the
gaps' first-order estimates) and the verdicts (reproduced, a variant's effect, the claims) are
computed before them; what a section still divides is the ratio a table cell shows.
Regenerate it with::

    tunebench report --out results/reproduction.md

A magnitude counts as reproduced when ours/paper lies in :data:`REPRODUCED`. The ``report``
command is :func:`write_report`. The names this module held before the measuring and judging
moved out (:func:`build`, :data:`VARIANTS`, :class:`Reproduction`, :func:`reduction`, ...)
are still in its ``__all__``: it is where a reader of the report looks for them.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Any

from tunebench.controllers import PAPER_CONTROLLERS
from tunebench.controllers.gains import write_atomic
from tunebench.defaults import DEFAULT_REPORT
from tunebench.reports import paper
from tunebench.reports.comparison import (
    NAMES,
    REPRODUCED,
    Claim,
    claims,
    closest_variant,
    effect,
    fell,
    insensitive_variants,
    largest_variant,
    paper_between,
    paper_max_abs,
    ranking,
    ratio_to_paper,
    reduction,
    reproduced,
    small_effects,
    tracking_lost,
    variant_row,
)
from tunebench.reports.formats import sci, sig
from tunebench.reports.listing import disturbance_text
from tunebench.reports.measurements import (
    VARIANTS,
    WINDOW_START,
    Reproduction,
    Variant,
    build,
    variant_title,
)
from tunebench.reports.preflight import BenchError, check_out_dir, progress_steps
from tunebench.sim.metrics import TABLE2_COLUMNS
from tunebench.version import __version__

__all__ = [
    "COMMAND",
    "DEFAULT_REPORT",
    "REPRODUCED",
    "VARIANTS",
    "Claim",
    "Reproduction",
    "Table2Cell",
    "Variant",
    "build",
    "measure_and_write",
    "reduction",
    "render",
    "summary_lines",
    "table2_cells",
    "write_report",
]

COMMAND = "tunebench report --out results/reproduction.md"


def _md(text: str) -> str:
    """Text for a Markdown table cell: a bare | would end the cell."""
    return text.replace("|", "\\|")


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def _change(rep: Reproduction, key: str, c: str, metric: str = "max_abs") -> str:
    """How variant ``key`` moves ``c``'s ``metric``, in words: a signed percentage."""
    change = effect(rep, key, c, metric)
    if change is None:
        r = variant_row(rep, key, c)
        return "not measured" if r is None else "diverges"
    return f"{100.0 * change:+.1f} %"


# --- what the sections and the results page show -------------------------------------------


@dataclasses.dataclass(frozen=True)
class Table2Cell:
    """A cell of the paper's Table 2 beside ours: controller, column, both values (m), ours
    over the paper's and whether that counts as reproduced."""

    controller: str
    column: str
    paper: float
    ours: float
    ratio: float
    verdict: str


def table2_cells(rep: Reproduction) -> list[Table2Cell]:
    """Table 2 cell by cell (PID, BSMCA, ABCA; the paper's columns in order)."""
    cells = []
    for c in ("pid", "bsmca", "abca"):
        for title, key in TABLE2_COLUMNS.items():
            ours = rep.ours.loc[c, key]
            theirs = paper.PAPER_TABLE2[c][key]
            ratio = ours / theirs
            verdict = "n/a (mean ~ 0)" if key == "mean" else _yes(reproduced(ratio))
            label = f"{title} (std)" if key == "std" else title
            cells.append(Table2Cell(NAMES[c], label, theirs, ours, ratio, verdict))
    return cells


def summary_lines(rep: Reproduction) -> list[str]:
    """The report's summary, a sentence a finding: Table 2, the claims, the ranking."""
    cells = [c for c in table2_cells(rep) if not c.verdict.startswith("n/a")]
    inside = sum(reproduced(c.ratio) for c in cells)
    judged = claims(rep)
    per = {
        name: ", ".join(sig(c.ratio) for c in cells if c.controller == name)
        for name in dict.fromkeys(c.controller for c in cells)
    }
    return [
        f"Table 2: {inside} of the {len(cells)} magnitude cells (Max, Min, Rms, Peak to "
        f"peak) are within [{REPRODUCED[0]:g}, {REPRODUCED[1]:g}] of the paper's. Ours/paper: "
        + "; ".join(f"{name} {v}" for name, v in per.items())
        + ".",
        f"Claims: our simulation supports {sum(c.supported for c in judged)} of the "
        f"{len(judged)} listed in Section 5.",
        _ranking_robustness(rep),
    ]


# --- the sections ------------------------------------------------------------------------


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
    for cell in table2_cells(rep):
        lines.append(
            f"| {cell.controller} | {cell.column} | {sci(cell.paper)} | {sci(cell.ours)} |"
            f" {sig(cell.ratio)} | {cell.verdict} |"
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
        cells = [sci(r[k]) for k in ("rms", "max_abs", "iae", "u_max_abs", "u_rms")]
        lines.append(f"| {NAMES[c]} | " + " | ".join(cells) + " |")
    share = max(
        max(abs(paper.PAPER_TABLE2[c]["mean"] / paper.PAPER_TABLE2[c]["std"]) for c in NAMES),
        max(abs(rep.ours.loc[c, "mean"] / rep.ours.loc[c, "std"]) for c in NAMES),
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
            f"{NAMES[c]} max abs e | / paper | std / paper | max abs u" for c in PAPER_CONTROLLERS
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
            r = variant_row(rep, key, c)
            if r is None:
                cells += ["", "", "", ""]
            elif r["diverged"]:
                cells += ["diverged", "", "", ""]
            else:
                p = paper.PAPER_TABLE2[c]
                cells += [
                    sci(r["max_abs"]),
                    sig(r["max_abs"] / paper_max_abs(c)),
                    sig(r["std"] / p["std"]),
                    sig(r["u_max_abs"]),
                ]
        title = v.title if v else key
        group = v.group if v else ""
        lines.append(f"| {title} | {group} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines


def _gaps_section(rep: Reproduction) -> list[str]:
    lines = ["## 3. The gaps, and what we measured about each", ""]
    for c, particulars in (("pid", _pid_gap), ("bsmca", _bsmca_gap), ("abca", _abca_gap)):
        closest, closest_ratio = closest_variant(rep, c)
        flat = insensitive_variants(rep, c)
        lines += [
            f"### {NAMES[c]}: max |e| {sig(ratio_to_paper(rep, c))}x, "
            f"std {sig(ratio_to_paper(rep, c, 'std'))}x the paper's",
            "",
            f"- Closest measured variant: {variant_title(closest)}, max |e| "
            f"{sig(closest_ratio)}x the paper's "
            f"({'within' if reproduced(closest_ratio) else 'outside'} the reproduced range).",
            "- Variants that move max |e| by less than 1 %: "
            + (", ".join(variant_title(k) for k in flat) or "none")
            + ".",
        ]
        lines += particulars(rep)
        lines.append("")
    return lines


def _pid_gap(rep: Reproduction) -> list[str]:
    """PID's gap: its velocity lag (:class:`~tunebench.reports.findings.Estimates`), the flow
    gain, friction, duration."""
    c = "pid"
    est = rep.estimates
    no_f = variant_row(rep, "no-disturbance", c)
    g_helps = any(fell(rep, k, c, 0.05) for k in ("ki-plus20", "rho-700"))
    f_hz = ", ".join(f"{f:g}" for f in est.disturbance)
    lines = [
        f"- A first-order estimate: the valve's no-load velocity gain is "
        f"K_v = g sqrt((p_s - p_r)/2) / A = {sig(est.k_v)} (m/s)/V, so u = k_p e moves the "
        f"piston at k_p K_v e and the error at the reference's peak speed "
        f"{sig(est.peak_speed)} m/s is about x_d' / (k_p K_v) = {sci(est.lag)} m. With f = 0 we "
        f"measure {sci(no_f['max_abs']) if no_f is not None else 'n/a'} m: PID's error "
        "is mostly this velocity lag, set by the flow gain g = sqrt(2/rho) C_d omega K_i.",
        f"- The valve gain as printed (4e-8 m/V) makes g 1000 times smaller: max |e| "
        f"{_change(rep, 'ki-printed', c)}"
        + (
            ", about the reference's amplitude: PID does not track at all. This is why "
            "we use 4e-5 m/V."
            if tracking_lost(rep, "ki-printed", c)
            else "."
        ),
        f"- A larger g {'lowers' if g_helps else 'does not lower'} PID's max |e| much: "
        "+20 % K_i "
        f"gives {_change(rep, 'ki-plus20', c)}, rho = 700 gives "
        f"{_change(rep, 'rho-700', c)}. The hydraulic mode at mid-stroke "
        f"(omega_h = sqrt(beta_e A^2 (1/V01 + 1/V02) / m) = {sig(est.omega_h)} rad/s = "
        f"{sig(est.f_h)} Hz) lies near the {f_hz or 'no'} Hz disturbance, "
        "and a stiffer valve loop rings rather than tracks better.",
        f"- Without Coulomb friction max |e| changes by {_change(rep, 'no-friction', c)}: "
        "friction damps that mode. The paper prints the friction shape as a function "
        "of x^2 (which never changes sign with the motion, so it cannot be a friction "
        "law); what the paper actually simulated is unknown and may account for part "
        "of the gap.",
        f"- Duration moves std by {_change(rep, 't-30', c, 'std')} (30 s) and "
        f"{_change(rep, 't-23', c, 'std')} (23 s) and changes the mean "
        f"({sci(rep.ours.loc[c, 'mean'])} at {rep.scenario.duration:g} s, "
        + ", ".join(
            f"{sci(r['mean'])} at {k[2:]} s"
            for k in ("t-23", "t-30")
            if (r := variant_row(rep, k, c)) is not None
        )
        + ").",
    ]
    if not reproduced(closest_variant(rep, c)[1]):
        lines.append(
            "- Not explained: no measured variant brings PID's max |e| into the "
            "reproduced range. The paper does not describe its PID (derivative "
            "filter, sample time, units of k_p)."
        )
    return lines


def _bsmca_gap(rep: Reproduction) -> list[str]:
    """BSMCA's gap: our reconstruction of its law, its switching part, the disturbance."""
    c = "bsmca"
    switching = small_effects(rep, c, "eta-0", "eta-1e4", "phi-0.1")
    return [
        "- Our BSMCA is a reconstruction: the paper's law (Sec. 5) is garbled, so we use "
        "the standard backstepping sliding-mode design on Eq. (5) with its k1, k2, k3 "
        "and our own switching gain eta and boundary layer phi.",
        f"- The switching part {'barely matters (< 5 %)' if switching else 'matters'}: "
        f"eta = 0 gives {_change(rep, 'eta-0', c)}, eta = 1e4 "
        f"{_change(rep, 'eta-1e4', c)}, phi = 0.1 {_change(rep, 'phi-0.1', c)}.",
        f"- Over t >= {WINDOW_START:g} s only, max |e| changes by "
        f"{_change(rep, 'window', c)}"
        + (": our largest error is a start-up transient." if fell(rep, "window", c, 0.05) else ".")
        + f" With f = 0 it changes by {_change(rep, 'no-disturbance', c)}"
        + (
            ": the rest is the response to the disturbance f, which no term of the law estimates."
            if fell(rep, "no-disturbance", c, 0.9)
            else "."
        ),
        "- The paper's garbled law lists f among its parameters (theta_3 = f), so its "
        "BSMCA may have been given the disturbance. A law told f cancels it, and its "
        "error would approach our f = 0 run's; we have not built that law, so this "
        "stays our leading, unmeasured explanation.",
    ]


def _abca_gap(rep: Reproduction) -> list[str]:
    """ABCA's gap: the model inversion, theta_hat_3 against f, Eq. (15)'s cross term, x3d'."""
    c = "abca"
    ki = variant_row(rep, "ki-printed", c)
    diff = variant_row(rep, "x3d-difference", c)
    return [
        "- ABCA inverts the model (Eq. 20), so when plant and model agree the valve "
        "gain and rho leave its error unchanged. The printed K_i (4e-8 m/V) keeps the "
        f"error but needs max |u| = {sig(ki['u_max_abs']) if ki is not None else 'n/a'}"
        " V, far beyond a servo valve's input range.",
        f"- With f = 0 max |e| changes by {_change(rep, 'no-disturbance', c)}"
        + (
            ": nearly all of our ABCA's error is the disturbance's."
            if fell(rep, "no-disturbance", c, 0.9)
            else "."
        )
        + f" Over the run max |theta_hat_3| = {sci(rep.theta3_range)} N while f swings "
        "+-20 N: with Gamma_3 = 1 the estimate of d_n cannot follow a 2 Hz force, so "
        "ABCA acts here as backstepping with fixed parameters.",
        f"- Cancelling Eq. (15)'s cross term (cross_term = 1) changes max |e| by "
        f"{_change(rep, 'cross-term', c)} and std by "
        f"{_change(rep, 'cross-term', c, 'std')}.",
        f"- Over t >= {WINDOW_START:g} s only, max |e| changes by "
        f"{_change(rep, 'window', c)}"
        + (": our Min is a start-up transient." if fell(rep, "window", c, 0.05) else "."),
        "- How x3d' is formed: Eq. (20) needs x3d', which contains x2'. By default we "
        "take x2' from the model with the current estimates, which lack f; a backward "
        "difference of x3d (x3d_derivative = 1, what a discrete derivative block gives) "
        "sees the true x2' and so feeds the disturbance forward. It changes max |e| by "
        f"{_change(rep, 'x3d-difference', c)}"
        + (
            f" to {sig(diff['max_abs'] / paper_max_abs(c))}x the paper's"
            if diff is not None and not diff["diverged"]
            else ""
        )
        + (
            ". The paper's ABCA lies between our two ways of forming x3d', and the "
            "paper does not say which it used"
            if paper_between(rep, "x3d-difference", c)
            else ""
        )
        + (
            "; no other implementation choice we measured moves it as much."
            if largest_variant(rep, c, exclude=("no-disturbance",)) == "x3d-difference"
            else "."
        ),
    ]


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
            f"{_yes(r.relative_error < 0.05)} | {_yes(close)} | {sci(r.max_abs_error)} |"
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
            f"The paper's cosine case (0.5 % = {sci(cos.claim.relative_error * 0.2)} m below "
            f"the input) implies a larger ABCA error than its own Table 2 "
            f"({sci(table2_err)} m) under a disturbance of the same size. Ours: max |e| "
            f"{sci(cos.max_abs_error)} m under the cosine, "
            f"{sci(rep.ours.loc['abca', 'max_abs'])} m under Table 2's sine.",
            "",
        ]
    return lines


def _claims_section(rep: Reproduction) -> list[str]:
    judged = claims(rep)
    lines = [
        "## 5. The paper's claims: supported or not",
        "",
        "| Claim | our simulation supports it | numbers |",
        "|---|---|---|",
    ]
    for claim in judged:
        verdict = "**yes**" if claim.supported else "**no**"
        lines.append(f"| {_md(claim.text)} | {verdict} | {_md(claim.numbers)} |")
    yes = [c.text for c in judged if c.supported]
    no = [c.text for c in judged if not c.supported]
    lines += [
        "",
        f"In short, our simulation supports {len(yes)} of the {len(judged)} claims.",
        "",
        "- Supported: " + ("; ".join(yes) or "none") + ".",
        "- Not supported: " + ("; ".join(no) or "none") + ".",
        "",
    ]
    return lines


def _ranking_robustness(rep: Reproduction) -> str:
    """In how many variants the three controllers keep the paper's order on max |e|."""
    kept, broken = ranking(rep)
    not_in = f" (not in: {'; '.join(broken)})" if broken else ""
    return (
        f"The order ABCA < BSMCA < PID on max |e| holds in {kept} of the {kept + len(broken)} "
        f"variants that ran all three controllers{not_in}; the absolute errors are not "
        "reproduced, so percentages built on them depend on details the paper leaves out "
        "(Section 3)."
    )


def _summary_section(rep: Reproduction) -> list[str]:
    return ["## Summary", "", *(f"- {line}" for line in summary_lines(rep)), ""]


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
    return measure_and_write(out, progress, **build_options)[0]


def measure_and_write(
    out: Path = DEFAULT_REPORT, progress: bool = True, **build_options: Any
) -> tuple[Path, Reproduction]:
    """:func:`write_report`, and what it measured (for ``report --html``'s page)."""
    if out.is_dir():
        raise BenchError(f"cannot write the report to {out}: it is a folder")
    check_out_dir(out.parent)
    with progress_steps(progress, total=5) as step:
        rep = build(step=step, **build_options)
        step("writing the report")
        write_atomic(out, render(rep).encode())
    print(f"wrote {out}")
    return out, rep
