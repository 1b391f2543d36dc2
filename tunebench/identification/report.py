"""``identify --report DIR``: a Markdown report of an identification with its figures, drawn
off-screen (matplotlib Agg, as tunebench.tuning.fronts draws its fronts) and written atomically.

DIR/report.md holds the parameter table (estimates, 95 % intervals, half-widths), the fit's
statistics and warnings, and links to DIR/fit_<k>.png (measured against simulated position and
pressures of record k at the estimate, the position's offset projected out as in the fit),
DIR/residuals_<k>.png (simulated minus measured) and DIR/correlation.png (the correlation
matrix of the estimates).
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tunebench.controllers.gains import write_atomic
from tunebench.display import text
from tunebench.identification.estimate import Identification, Segment, replay_scenario
from tunebench.identification.records import Record
from tunebench.sim.batch import Member, simulate_batch
from tunebench.sim.common import TRACE_COLUMNS

__all__ = ["simulated_at_estimate", "write_report"]


def _save(fig: Figure, path: Path) -> None:
    """Render ``fig`` to PNG in memory, then write it atomically (identification sits beside
    reports, not above it: it draws its own figures, as tuning does)."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    write_atomic(path, buf.getvalue())


def simulated_at_estimate(ident: Identification, records: Sequence[Record]) -> list[dict]:
    """Each record replayed on the identified plant: {"x", "p1", "p2"} at the record's times
    (x shifted by the mean residual, the offset the fit projects out; p None without). A
    segmented fit (``ident.segments`` with starts) is replayed segment by segment from its
    estimated starts, each segment with its own offset, and joined."""
    pieces = [sg for sg in ident.segments if sg.start is not None]
    if not pieces:
        pieces = [Segment(i, rec) for i, rec in enumerate(records)]
    scenarios = [replay_scenario(ident.scenario, sg.record, sg.start) for sg in pieces]
    res = simulate_batch([Member(sc, "replay") for sc in scenarios], trace=True, trace_every=1)
    parts: dict[int, list[dict]] = {}
    for k, (sc, sg) in enumerate(zip(scenarios, pieces, strict=True)):
        rows = res.trace[k, : res.trace_rows[k]]
        grid = np.arange(rows.shape[0]) * sc.dt
        rec = sg.record
        t = rec.t - rec.t[0]
        sim = {c: np.interp(t, grid, rows[:, TRACE_COLUMNS.index(c)]) for c in ("x_p", "p1", "p2")}
        sim["x_p"] = sim["x_p"] + np.mean(rec.x - sim["x_p"])
        parts.setdefault(sg.index, []).append(sim)
    out = []
    for i, rec in enumerate(records):
        joined = {c: np.concatenate([p[c] for p in parts[i]]) for c in ("x_p", "p1", "p2")}
        has_p = rec.has_pressures
        out.append(
            {
                "x": joined["x_p"],
                "p1": joined["p1"] if has_p else None,
                "p2": joined["p2"] if has_p else None,
            }
        )
    return out


def _fit_figure(rec: Record, sim: dict, title: str) -> Figure:
    rows = 2 if rec.has_pressures else 1
    fig = Figure(figsize=(8.0, 2.6 * rows + 0.4))
    axes = fig.subplots(rows, 1, squeeze=False, sharex=True)[:, 0]
    axes[0].plot(rec.t, rec.x, "k", lw=1.2, label="measured")
    axes[0].plot(rec.t, sim["x"], "C1--", lw=0.9, label="simulated at the estimate")
    axes[0].set_ylabel("x (m)")
    axes[0].legend(fontsize=7, loc="upper left")
    axes[0].set_title(text(title), fontsize=10, loc="left")
    if rec.has_pressures:
        for name, meas, color in (("p1", rec.p1, "C0"), ("p2", rec.p2, "C2")):
            axes[1].plot(rec.t, meas, color, lw=1.2, label=f"{name} measured")
            axes[1].plot(rec.t, sim[name], "k--", lw=0.7, label=f"{name} simulated")
        axes[1].set_ylabel("pressure (Pa)")
        axes[1].legend(fontsize=7, loc="upper left", ncol=2)
    axes[-1].set_xlabel("t (s)")
    fig.set_layout_engine("constrained")
    return fig


def _residual_figure(rec: Record, sim: dict, title: str) -> Figure:
    rows = 2 if rec.has_pressures else 1
    fig = Figure(figsize=(8.0, 2.2 * rows + 0.4))
    axes = fig.subplots(rows, 1, squeeze=False, sharex=True)[:, 0]
    axes[0].plot(rec.t, sim["x"] - rec.x, "k", lw=0.6)
    axes[0].set_ylabel("x: sim - meas (m)")
    axes[0].set_title(text(title), fontsize=10, loc="left")
    if rec.has_pressures:
        for name, meas, color in (("p1", rec.p1, "C0"), ("p2", rec.p2, "C2")):
            axes[1].plot(rec.t, sim[name] - meas, color, lw=0.6, label=name)
        axes[1].set_ylabel("p: sim - meas (Pa)")
        axes[1].legend(fontsize=7, loc="upper left")
    axes[-1].set_xlabel("t (s)")
    for ax in axes:
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
    fig.set_layout_engine("constrained")
    return fig


def _correlation_figure(ident: Identification) -> Figure:
    n = len(ident.params)
    fig = Figure(figsize=(1.2 * n + 2.5, 1.0 * n + 1.5))
    ax = fig.subplots()
    image = ax.imshow(ident.correlation, vmin=-1.0, vmax=1.0, cmap="RdBu_r")
    ax.set_xticks(range(n), ident.params, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(n), ident.params, fontsize=8)
    for i in range(n):
        for j in range(n):
            ax.text(j, i, f"{ident.correlation[i, j]:+.3f}", ha="center", va="center", fontsize=7)
    fig.colorbar(image, ax=ax, shrink=0.8)
    ax.set_title("correlation of the estimates", fontsize=10)
    fig.set_layout_engine("constrained")
    return fig


def write_report(ident: Identification, records: Sequence[Record], directory: str | Path) -> Path:
    """Write DIR/report.md and its PNGs (module docstring); the report's path."""
    directory = Path(directory)
    sims = simulated_at_estimate(ident, records)
    lines = [
        f"# Identification of {text(ident.scenario.name)}",
        "",
        f"Records: {', '.join(text(r.file or f'record {k}') for k, r in enumerate(records))}."
        f" Converged: {ident.converged} ({text(ident.message)}); covariance: {ident.covariance}"
        + (f" (Bartlett lag {ident.lag})" if ident.covariance == "coloured" else "")
        + ".",
        "",
        "| parameter | base | estimate | 95 % interval | +- % | determined |",
        "|---|---|---|---|---|---|",
    ]
    for p in ident.params:
        lo, hi = ident.interval[p]
        half = ident.half_width(p)
        lines.append(
            f"| {p} | {ident.base[p]:.6g} | {ident.estimate[p]:.6g} | [{lo:.6g}, {hi:.6g}] |"
            f" {half:.3g} | {'no' if p in ident.undetermined else 'yes'} |"
        )
    lines += ["", "```", ident.table(), "```", "", "![correlation](correlation.png)", ""]
    _save(_correlation_figure(ident), directory / "correlation.png")
    for k, (rec, sim) in enumerate(zip(records, sims, strict=True)):
        name = rec.file or f"record {k}"
        _save(_fit_figure(rec, sim, f"{name}: measured and simulated"), directory / f"fit_{k}.png")
        _save(_residual_figure(rec, sim, f"{name}: residuals"), directory / f"residuals_{k}.png")
        rms = math.sqrt(float(np.mean((sim["x"] - rec.x) ** 2)))
        lines += [f"## Record {k}: {text(name)}", "", f"RMS position residual {rms:.3g} m.", ""]
        lines += [f"![fit](fit_{k}.png)", "", f"![residuals](residuals_{k}.png)", ""]
    path = directory / "report.md"
    write_atomic(path, "\n".join(lines).encode())
    return path
