"""Figures like the paper's Figs. 3-5, drawn off-screen with matplotlib's Agg backend.

- ``tracking.png``: x_d and every row set's x_p, one panel per scenario (Figs. 3 and 5a);
- ``error-<scenario>.png``: e = x_p - x_d, one panel per row set, each on its own scale,
  because PID's error is ~100 times ABCA's (Fig. 4);
- ``zoom-<scenario>.png``: x_d and x_p over a short window (Figs. 5b-d): the paper's
  t = 19-19.156 s when the run is long enough, else the end of the run.

Traces are the simulator's decimated ones (every ``bench.TRACE_EVERY`` steps).
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tunebench.gains import write_atomic
from tunebench.paper import FIG5_ZOOM_WINDOWS

if TYPE_CHECKING:
    from tunebench.bench import Bench

__all__ = [
    "bench_figures",
    "error_figure",
    "file_stem",
    "save",
    "trace_figure",
    "tracking_figure",
    "zoom_figure",
    "zoom_window",
]

DPI = 90
WIDTH = 8.0  # inches


def file_stem(name: str) -> str:
    """A scenario or gains label made safe as part of a file name."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "unnamed"


def save(fig: Figure, path: Path) -> None:
    """Render to PNG in memory, then write atomically."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    write_atomic(path, buf.getvalue())


def zoom_window(duration: float) -> tuple[float, float]:
    """The paper's first zoom window (Fig. 5b) if the run covers it, else the run's last 10 %
    (at most as wide as the paper's window)."""
    t0, t1 = FIG5_ZOOM_WINDOWS[0]
    if duration >= t1:
        return t0, t1
    width = min(t1 - t0, 0.1 * duration)
    return duration - width, duration


def _row_sets(bench: Bench, scenario: str) -> list[tuple[str, pd.DataFrame]]:
    out = []
    for gs in bench.gain_sets:
        i = bench.member_index(scenario, gs)
        out.append((f"{gs.controller} ({gs.label})", bench.result.trace_frame(i)))
    return out


def tracking_figure(bench: Bench) -> Figure:
    n = len(bench.scenarios)
    fig = Figure(figsize=(WIDTH, 2.2 * n + 0.6), layout="constrained")
    axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    for ax, sc in zip(axes, bench.scenarios, strict=True):
        rows = _row_sets(bench, sc.name)
        ref = rows[0][1]
        ax.plot(ref["t"], ref["x_d"], "k--", lw=1.0, label="x_d (input)")
        for label, frame in rows:
            ax.plot(frame["t"], frame["x_p"], lw=0.8, label=label)
        ax.set_title(sc.name, fontsize=9, loc="left")
        ax.set_ylabel("displacement (m)")
    axes[-1].set_xlabel("t (s)")
    axes[0].legend(fontsize=7, ncols=2, loc="upper left")
    return fig


def error_figure(bench: Bench, scenario: str) -> Figure:
    rows = _row_sets(bench, scenario)
    fig = Figure(figsize=(WIDTH, 1.8 * len(rows) + 0.6), layout="constrained")
    axes = fig.subplots(len(rows), 1, squeeze=False, sharex=True)[:, 0]
    for ax, (label, frame) in zip(axes, rows, strict=True):
        ax.plot(frame["t"], frame["e"], lw=0.6)
        ax.set_title(label, fontsize=9, loc="left")
        ax.set_ylabel("e (m)")
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"{scenario}: displacement error e = x_p - x_d", fontsize=10)
    return fig


def zoom_figure(bench: Bench, scenario: str) -> Figure:
    """x_d and x_p over the zoom window, and |e| on a log scale so every row set shows."""
    sc = next(s for s in bench.scenarios if s.name == scenario)
    t0, t1 = zoom_window(sc.duration)
    fig = Figure(figsize=(WIDTH, 5.0), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)[:]
    rows = _row_sets(bench, scenario)
    ref = rows[0][1]
    inside = (ref["t"] >= t0) & (ref["t"] <= t1)
    top.plot(ref["t"][inside], ref["x_d"][inside], "k--", lw=1.2, label="x_d (input)")
    for label, frame in rows:
        w = (frame["t"] >= t0) & (frame["t"] <= t1)
        top.plot(frame["t"][w], frame["x_p"][w], lw=1.0, marker=".", ms=2, label=label)
        bottom.semilogy(frame["t"][w], frame["e"][w].abs(), lw=1.0, label=label)
    top.set_title(f"{scenario}: t = {t0:g}-{t1:g} s", fontsize=10, loc="left")
    top.set_ylabel("displacement (m)")
    top.legend(fontsize=7)
    bottom.set_ylabel("|e| (m)")
    bottom.set_xlabel("t (s)")
    return fig


def trace_figure(frame: pd.DataFrame, title: str) -> Figure:
    """One closed loop: tracking (x_d, x_p) above, error below (``simulate``)."""
    fig = Figure(figsize=(WIDTH, 5.0), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)[:]
    top.plot(frame["t"], frame["x_d"], "k--", lw=1.0, label="x_d (input)")
    top.plot(frame["t"], frame["x_p"], lw=0.8, label="x_p (output)")
    top.set_ylabel("displacement (m)")
    top.legend(fontsize=7, loc="upper left")
    top.set_title(title, fontsize=10, loc="left")
    bottom.plot(frame["t"], frame["e"], lw=0.6)
    bottom.set_ylabel("e = x_p - x_d (m)")
    bottom.set_xlabel("t (s)")
    bottom.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    return fig


def bench_figures(bench: Bench) -> list[tuple[str, Callable[[], Figure]]]:
    """(file name, drawing function) of every bench figure, drawn lazily one by one."""
    figures: list[tuple[str, Callable[[], Figure]]] = [
        ("tracking.png", lambda: tracking_figure(bench))
    ]
    for sc in bench.scenarios:
        stem = file_stem(sc.name)
        figures.append((f"error-{stem}.png", lambda n=sc.name: error_figure(bench, n)))
        figures.append((f"zoom-{stem}.png", lambda n=sc.name: zoom_figure(bench, n)))
    return figures
