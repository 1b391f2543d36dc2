"""Figures like the paper's Figs. 3-5, drawn off-screen with matplotlib's Agg backend.

- :func:`tracking_figure`: x_d and every row set's x_p, one panel per scenario (Figs. 3, 5a);
- :func:`error_figure`: e = x_p - x_d, one panel per row set, each on its own scale, because
  PID's error is ~100 times ABCA's (Fig. 4);
- :func:`zoom_figure`: x_d and x_p over a short window (Figs. 5b-d): the paper's
  t = 19-19.156 s when the run is long enough, else the end of the run;
- :func:`trace_figure`: one closed loop (``simulate``);
- :func:`box_figure`: the distribution of a metric over Monte Carlo samples, one box per row
  set (``bench --samples``; the worst sample's trace goes to :func:`error_figure`).

The figures take plain data: a *row* is ``(label, trace)``, a trace a DataFrame with the
simulator's trace columns (t, x_d, x_p, e, ...). Which figures a bench draws, and from which
traces, is :mod:`tunebench.bench`'s business; this module does not import it.
"""

from __future__ import annotations

import hashlib
import io
import re
from collections.abc import Sequence
from pathlib import Path

import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tunebench.display import text
from tunebench.gains import write_atomic
from tunebench.paper import FIG5_ZOOM_WINDOWS

__all__ = [
    "Row",
    "box_figure",
    "error_figure",
    "file_stem",
    "png_bytes",
    "save",
    "trace_figure",
    "tracking_figure",
    "zoom_figure",
    "zoom_window",
]

Row = tuple[str, pd.DataFrame]  # (legend label, trace)

DPI = 90
WIDTH = 8.0  # inches


def file_stem(name: str) -> str:
    """A scenario or gains label made safe as part of a file name, and unique: a name that
    is already safe is kept; any other gets 8 hex digits of its SHA-256 after the cleaned
    name, so ``a/b`` and ``a_b`` never write the same file."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_.") or "unnamed"
    if stem == name:
        return stem
    digest = hashlib.sha256(name.encode("utf-8", "surrogateescape")).hexdigest()[:8]
    return f"{stem}-{digest}"


def png_bytes(fig: Figure) -> bytes:
    """The figure rendered to PNG, in memory."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def save(fig: Figure, path: Path) -> None:
    """Render to PNG in memory, then write atomically."""
    write_atomic(path, png_bytes(fig))


def zoom_window(duration: float) -> tuple[float, float]:
    """The paper's first zoom window (Fig. 5b) if the run covers it, else the run's last 10 %
    (at most as wide as the paper's window)."""
    t0, t1 = FIG5_ZOOM_WINDOWS[0]
    if duration >= t1:
        return t0, t1
    width = min(t1 - t0, 0.1 * duration)
    return duration - width, duration


def tracking_figure(panels: Sequence[tuple[str, Sequence[Row]]]) -> Figure:
    """One panel per ``(scenario name, rows)``: x_d of its first row, x_p of every row."""
    n = len(panels)
    fig = Figure(figsize=(WIDTH, 2.2 * n + 0.6), layout="constrained")
    axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    for ax, (name, rows) in zip(axes, panels, strict=True):
        ref = rows[0][1]
        ax.plot(ref["t"], ref["x_d"], "k--", lw=1.0, label="x_d (input)")
        for label, frame in rows:
            ax.plot(frame["t"], frame["x_p"], lw=0.8, label=text(label))
        ax.set_title(text(name), fontsize=9, loc="left")
        ax.set_ylabel("displacement (m)")
    axes[-1].set_xlabel("t (s)")
    axes[0].legend(fontsize=7, ncols=2, loc="upper left")
    return fig


def error_figure(scenario: str, rows: Sequence[Row]) -> Figure:
    """e = x_p - x_d of each row on its own panel and scale."""
    fig = Figure(figsize=(WIDTH, 1.8 * len(rows) + 0.6), layout="constrained")
    axes = fig.subplots(len(rows), 1, squeeze=False, sharex=True)[:, 0]
    for ax, (label, frame) in zip(axes, rows, strict=True):
        ax.plot(frame["t"], frame["e"], lw=0.6)
        ax.set_title(text(label), fontsize=9, loc="left")
        ax.set_ylabel("e (m)")
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"{text(scenario)}: displacement error e = x_p - x_d", fontsize=10)
    return fig


def zoom_figure(scenario: str, duration: float, rows: Sequence[Row]) -> Figure:
    """x_d and x_p over the zoom window of a ``duration`` s run (see :func:`zoom_window`), and
    |e| on a log scale so every row set shows."""
    t0, t1 = zoom_window(duration)
    fig = Figure(figsize=(WIDTH, 5.0), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)[:]
    ref = rows[0][1]
    inside = (ref["t"] >= t0) & (ref["t"] <= t1)
    top.plot(ref["t"][inside], ref["x_d"][inside], "k--", lw=1.2, label="x_d (input)")
    for label, frame in rows:
        w = (frame["t"] >= t0) & (frame["t"] <= t1)
        top.plot(frame["t"][w], frame["x_p"][w], lw=1.0, marker=".", ms=2, label=text(label))
        bottom.semilogy(frame["t"][w], frame["e"][w].abs(), lw=1.0, label=text(label))
    top.set_title(f"{text(scenario)}: t = {t0:g}-{t1:g} s", fontsize=10, loc="left")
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
    top.set_title(text(title), fontsize=10, loc="left")
    bottom.plot(frame["t"], frame["e"], lw=0.6)
    bottom.set_ylabel("e = x_p - x_d (m)")
    bottom.set_xlabel("t (s)")
    bottom.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    return fig


def box_figure(scenario: str, boxes: Sequence[tuple[str, Sequence[float]]], metric: str) -> Figure:
    """One box per ``(label, values)`` of ``metric`` over Monte Carlo samples, on a log axis
    (PID's error is ~100 times ABCA's); every sample is drawn as a dot over its box, and
    diverged samples (inf) are left out and counted in the label."""
    import numpy as np

    fig = Figure(figsize=(WIDTH, 0.45 * len(boxes) + 1.6), layout="constrained")
    ax = fig.subplots()
    finite, labels = [], []
    for label, values in boxes:
        v = np.asarray(values, dtype=float)
        ok = v[np.isfinite(v) & (v > 0.0)]
        finite.append(ok if ok.size else np.array([np.nan]))
        lost = v.size - ok.size
        labels.append(text(label) + (f" ({lost} of {v.size} diverged)" if lost else ""))
    positions = np.arange(1, len(boxes) + 1)
    ax.boxplot(finite, positions=positions, orientation="horizontal", whis=(5, 95),
               showfliers=False, widths=0.6)  # fmt: skip
    for y, v in zip(positions, finite, strict=True):
        ax.plot(v, np.full(v.shape, float(y)), ".", ms=3, alpha=0.6, color="C1")
    ax.set_yticks(positions, labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlabel(f"{metric} of e over the samples (m); whiskers 5-95 %")
    ax.set_title(f"{text(scenario)}: {metric} per Monte Carlo sample", fontsize=10, loc="left")
    return fig
