"""Figures like the paper's Figs. 3-5, drawn off-screen with matplotlib's Agg backend.

- :func:`tracking_figure`: x_d and every row set's x_p, one panel per scenario (Figs. 3, 5a);
- :func:`error_figure`: e = x_p - x_d, one panel per row set, each on its own scale, because
  PID's error is ~100 times ABCA's (Fig. 4);
- :func:`zoom_figure`: x_d and x_p over a short window (Figs. 5b-d): the paper's
  t = 19-19.156 s when the run is long enough, else the end of the run;
- :func:`trace_figure`: one closed loop (``simulate``): x_d and x_p, e, the valve input u;
- :func:`box_figure`: the distribution of a metric over Monte Carlo samples, one box per row
  set (``bench --samples``; the worst sample's trace goes to :func:`error_figure`).

The panels sit at fixed margins (:data:`LEFT`, :data:`RIGHT`, :data:`BOTTOM` and a top and a
gap per figure, in inches), which fit the tick labels of displacements and errors like the
paper's: :func:`png_bytes` checks the texts of the drawn figure and lays a figure whose texts
do not fit out again by constrained layout (:func:`box_figure`, whose labels are row set names,
always is). A figure holds its lines whole; :func:`png_bytes` draws a line denser than
:data:`DECIMATE_ABOVE` points per pixel column through :func:`decimate` at its axes' pixel
columns (first, lowest, highest and last point of each column and the extremes'
neighbours: every column's extent is the whole line's), so a dense line (``simulate --every
1``, a long run) costs no more to draw than the pixels need. The bench's 2 ms traces (about 20
points per column) stay below it and are drawn whole. Traces written to CSV are always whole.

:func:`svg_text` renders the same drawing as an ``<svg>`` element for the HTML report
(:mod:`tunebench.reports.html`).

The figures take plain data: a *row* is ``(label, trace)``, a trace a DataFrame with the
simulator's trace columns (t, x_d, x_p, e, ...). Which figures a bench draws, and from which
traces, is :mod:`tunebench.reports.bench`'s business; this module does not import it.
"""

from __future__ import annotations

import hashlib
import io
import re
from collections.abc import Sequence
from pathlib import Path

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.axis import Axis
from matplotlib.backend_bases import RendererBase
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.image import imsave
from matplotlib.layout_engine import ConstrainedLayoutEngine, PlaceHolderLayoutEngine
from matplotlib.lines import Line2D
from matplotlib.text import Text
from matplotlib.transforms import Bbox

from tunebench.controllers.gains import write_atomic
from tunebench.display import text
from tunebench.reports.paper import FIG5_ZOOM_WINDOWS
from tunebench.sim.metrics import UNITS

__all__ = [
    "Row",
    "box_figure",
    "decimate",
    "error_figure",
    "file_stem",
    "png_bytes",
    "save",
    "svg_text",
    "trace_figure",
    "tracking_figure",
    "zoom_figure",
    "zoom_window",
]

Row = tuple[str, pd.DataFrame]  # (legend label, trace)

DPI = 90
WIDTH = 8.0  # inches
# A line is decimated for drawing above this many points per pixel column (see png_bytes).
# Below it Agg's own path simplification copes (the bench's figures, ~20 points per column,
# took as long from traces 10x sparser) and the image stays savefig's bit for bit; decimating
# a line only a few times denser than the pixels would lighten its antialiasing.
DECIMATE_ABOVE = 32
# The same for an SVG figure (svg_text), whose every point is text in the page: a bench trace
# (about 20 points per column) would make a figure of megabytes; the pixels need about 4.
SVG_DECIMATE_ABOVE = 4
# Margins of the panels (inches): constrained layout's on the bench's figures of the paper
# scenarios, rounded up. Constrained layout measures every artist twice, and cost more than
# drawing the figures; these cost nothing, and png_bytes lays out by constrained layout (and
# draws again) a figure whose texts would not fit them (see _fits).
LEFT, RIGHT, BOTTOM = 0.78, 0.2, 0.5
SUPTITLE_PAD = 3 / 72  # constrained layout's h_pad
# PNG deflate effort (zlib 0-9; Pillow's default 6): 3 encodes the bench's figures in 0.7 of
# the time, into files 8 % larger; the pixels are the same.
COMPRESS_LEVEL = 3


def file_stem(name: str) -> str:
    """A scenario or gains label made safe as part of a file name, and unique: a name that
    is already safe is kept; any other gets 8 hex digits of its SHA-256 after the cleaned
    name, so ``a/b`` and ``a_b`` never write the same file."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_.") or "unnamed"
    if stem == name:
        return stem
    digest = hashlib.sha256(name.encode("utf-8", "surrogateescape")).hexdigest()[:8]
    return f"{stem}-{digest}"


def decimate(
    t: np.ndarray, y: np.ndarray, columns: int, span: tuple[float, float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The points of the line (t, y) that draw the same pixels at ``columns`` columns per
    ``span`` (default: t's first to last value): in every column, the first, the lowest, the
    highest and the last point with a finite y, the neighbours of the lowest and the highest
    (a peak keeps its own slopes, which a line wider than a pixel shows in the next column),
    and each point beside a non-finite y (where the drawn line breaks, e.g. past a diverged
    member's last row): at most 8 points per column. Every column keeps its min and max
    exactly ("M4" decimation; every-k-th sampling would drop the error's peaks). Columns
    continue past ``span`` at the same width. ``t`` must be finite and non-decreasing; the
    result is in t's order. A line of at most 4 * ``columns`` points is returned unchanged."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    n = t.size
    if n <= 4 * columns:
        return t, y
    lo, hi = (t[0], t[-1]) if span is None else span
    if not hi > lo:
        return t, y
    column = np.floor((t - lo) * (columns / (hi - lo)))
    finite = np.isfinite(y)
    keep = np.zeros(n, dtype=bool)
    keep[[0, -1]] = True
    gap = finite[1:] != finite[:-1]  # a line's end or restart: both sides of the change
    keep[1:] |= gap
    keep[:-1] |= gap
    idx = np.flatnonzero(finite)
    if idx.size:
        col = column[idx]
        starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])  # t sorted: runs
        ends = np.r_[starts[1:], idx.size] - 1
        keep[idx[starts]] = keep[idx[ends]] = True
        values = y[idx]
        run = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, idx.size]))
        for extreme in (np.minimum, np.maximum):
            hits = np.flatnonzero(values == extreme.reduceat(values, starts)[run])
            first = np.r_[True, run[hits[1:]] != run[hits[:-1]]]  # one point per column
            at = idx[hits[first]]
            keep[at] = True
            keep[np.maximum(at - 1, 0)] = keep[np.minimum(at + 1, n - 1)] = True
    return t[keep], y[keep]


def _decimate_lines(
    ax: Axes, above: int = DECIMATE_ABOVE
) -> list[tuple[Line2D, np.ndarray, np.ndarray]]:
    """Every long line of ``ax`` through :func:`decimate` at the axes' pixel columns (the
    layout must be final: the columns are the canvas's pixels under the axes); returns each
    decimated line with its whole data. Linear axes and lines without markers only (a marker
    is drawn at every point); the view limits are computed first, from the whole lines."""
    if ax.get_xscale() != "linear" or ax.get_yscale() != "linear":
        return []
    x0, x1 = ax.get_xlim()
    p0, p1 = ax.transData.transform([(x0, 0.0), (x1, 0.0)])[:, 0]
    if not (np.isfinite(p0) and np.isfinite(p1) and p1 > p0):
        return []
    # Column k of the decimation is the canvas's pixel column floor(p0) + k.
    columns = int(np.ceil(p1) - np.floor(p0))
    per_pixel = (x1 - x0) / (p1 - p0)
    lo = x0 - (p0 - np.floor(p0)) * per_pixel
    span = (lo, lo + columns * per_pixel)
    whole = []
    for line in ax.get_lines():
        t, y = line.get_xdata(orig=False), line.get_ydata(orig=False)
        bare = line.get_marker() in (None, "None", "none", "", " ")
        if bare and len(t) > above * columns and np.all(np.diff(t) >= 0):
            whole.append((line, t, y))
            line.set_data(*decimate(t, y, columns, span))
    return whole


def _tick_labels(axis: Axis) -> list[Text]:
    """The tick labels of ``axis`` that bound its texts, as drawn last (ticks in view, labels
    shown): the first and the last of its major and of its minor ticks, and every one on a y
    axis without a label (a y label is placed beyond the widest)."""
    lo, hi = sorted(axis.get_view_interval())
    tol = 1e-9 * (hi - lo)
    out = []
    for ticks in (axis.get_major_ticks(), axis.get_minor_ticks(len(axis.get_minorticklocs()))):
        labels = [
            label
            for tick in ticks
            if lo - tol <= tick.get_loc() <= hi + tol
            for label in (tick.label1, tick.label2)
            if label.get_visible() and label.get_text()
        ]
        every = axis.axis_name == "y" and not axis.label.get_text()
        out += labels if every or len(labels) < 3 else [labels[0], labels[-1]]
    return out


def _fits(fig: Figure, renderer: RendererBase) -> bool:
    """Whether the figure as drawn last keeps every axes' texts (titles, axis and tick labels,
    offsets, legend) and its suptitle inside the canvas, and no two axes' (frame and texts)
    overlap each other or the suptitle: what constrained layout ensures, from the few texts at
    an axes' edges (a fraction of the cost of the artists' tight bounding boxes)."""
    boxes = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        texts = [ax.title, ax._left_title, ax._right_title, *ax.texts]
        for axis in (ax.xaxis, ax.yaxis):
            texts += [axis.label, axis.offsetText, *_tick_labels(axis)]
        shown = [t for t in texts if t.get_visible() and t.get_text()]
        extents = [ax.get_window_extent(renderer), *(t.get_window_extent(renderer) for t in shown)]
        if (legend := ax.get_legend()) is not None:
            extents.append(legend.get_window_extent(renderer))
        boxes.append(Bbox.union(extents))
    if fig._suptitle is not None and fig._suptitle.get_text():
        boxes.append(fig._suptitle.get_window_extent(renderer))
    canvas = fig.bbox.padded(0.5)  # half a pixel: a text's box is rounded outwards
    if not all(canvas.containsx(b.x0) and canvas.containsx(b.x1) for b in boxes):
        return False
    if not all(canvas.containsy(b.y0) and canvas.containsy(b.y1) for b in boxes):
        return False
    return not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1 :])


def _drawn(fig: Figure, above: int = DECIMATE_ABOVE) -> FigureCanvasAgg:
    """The figure laid out and drawn once on an Agg canvas, its dense lines decimated to the
    pixels (see the module's docstring): what :func:`png_bytes` and :func:`svg_text` render.

    A figure with a layout engine (constrained layout) is laid out once and the engine
    switched off (savefig would draw the figure once more, without output, to lay it out). A
    figure without one (this module's fixed margins) is drawn as placed, unless a text would
    not fit (:func:`_fits`): then it is laid out by constrained layout and drawn again."""
    canvas = FigureCanvasAgg(fig)
    fig.set_dpi(DPI)
    engine = fig.get_layout_engine()
    placed = engine is None or isinstance(engine, PlaceHolderLayoutEngine)
    if not placed:
        engine.execute(fig)  # what savefig's extra draw would do
        fig.set_layout_engine("none")
    whole = [w for ax in fig.axes for w in _decimate_lines(ax, above)]
    canvas.draw()
    if placed and not _fits(fig, canvas.get_renderer()):
        for line, t, y in whole:  # decimated for the old axes' pixel columns
            line.set_data(t, y)
        ConstrainedLayoutEngine().execute(fig)
        for ax in fig.axes:
            _decimate_lines(ax, above)
        canvas.draw()
    return canvas


def png_bytes(fig: Figure) -> bytes:
    """The figure rendered to PNG, in memory: ``fig.savefig``'s image, with its dense lines
    decimated to the pixels (see the module's docstring), drawn once (:func:`_drawn`)."""
    canvas = _drawn(fig)
    buf = io.BytesIO()
    imsave(buf, canvas.buffer_rgba(), format="png", origin="upper", dpi=fig.dpi,
           pil_kwargs={"compress_level": COMPRESS_LEVEL})  # fmt: skip
    return buf.getvalue()


# What an SVG file carries that an <svg> element inside an HTML page must not: the XML
# declaration and doctype, matplotlib's metadata (its URLs), comments and namespace
# declarations (the HTML parser puts <svg> in its namespace itself).
_SVG_FILE_ONLY = re.compile(
    r"<\?xml.*?\?>|<!DOCTYPE.*?>|<metadata>.*?</metadata>|<!--.*?-->|\s+xmlns(:\w+)?=\"[^\"]*\"",
    re.DOTALL,
)


def svg_text(fig: Figure, prefix: str) -> str:
    """The figure as an ``<svg>`` element for an HTML page, laid out and decimated as
    :func:`png_bytes` does (lines denser than :data:`SVG_DECIMATE_ABOVE` points per pixel
    column): text as paths (no font needed), no date and ids hashed without a random salt (the
    same figure gives the same text), every id and reference to one prefixed with ``prefix``
    (``f3-``), so that several figures on one page never share an id."""
    _drawn(fig, SVG_DECIMATE_ABOVE)
    buf = io.StringIO()
    with mpl.rc_context({"svg.fonttype": "path", "svg.hashsalt": "tunebench"}):  # no uuid4
        fig.savefig(buf, format="svg", dpi=DPI, metadata={"Date": None})
    svg = _SVG_FILE_ONLY.sub("", buf.getvalue()).replace("xlink:href=", "href=")
    return re.sub(r'(\bid="|\bhref="#|url\(#)', rf"\g<1>{prefix}", svg).strip()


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


def _panels(fig: Figure, rows: int, top: float, gap: float, sharex: bool = False) -> list[Axes]:
    """``rows`` panels one above the other at fixed margins (inches): :data:`LEFT`,
    :data:`RIGHT`, :data:`BOTTOM`, ``top`` above the first and ``gap`` between two."""
    width, height = fig.get_size_inches()
    panel = (height - top - BOTTOM - (rows - 1) * gap) / rows
    grid = {
        "left": LEFT / width,
        "right": 1.0 - RIGHT / width,
        "bottom": BOTTOM / height,
        "top": 1.0 - top / height,
        "hspace": gap / panel,
    }
    return list(fig.subplots(rows, 1, squeeze=False, sharex=sharex, gridspec_kw=grid)[:, 0])


def _suptitle(fig: Figure, title: str) -> None:
    """The figure's title, at constrained layout's place (which can still move it)."""
    fig.suptitle(title, fontsize=10).set_y(1.0 - SUPTITLE_PAD / fig.get_size_inches()[1])


def tracking_figure(panels: Sequence[tuple[str, Sequence[Row]]]) -> Figure:
    """One panel per ``(scenario name, rows)``: x_d of its first row, x_p of every row."""
    n = len(panels)
    fig = Figure(figsize=(WIDTH, 2.4 * n + 0.4))
    # gap: x tick labels, the x label (each panel has its own time axis) and a title
    axes = _panels(fig, n, top=0.25, gap=0.72)
    for ax, (name, rows) in zip(axes, panels, strict=True):
        ref = rows[0][1]
        ax.plot(ref["t"], ref["x_d"], "k--", lw=1.0, label="x_d (input)")
        for label, frame in rows:
            ax.plot(frame["t"], frame["x_p"], lw=0.8, label=text(label))
        ax.set_title(text(name), fontsize=9, loc="left")
        ax.set_ylabel("displacement (m)")
        ax.set_xlabel("t (s)")
    axes[0].legend(fontsize=7, ncols=2, loc="upper left")
    return fig


def _reused(into: Figure | None, kind: tuple[str, int]) -> Figure | None:
    """``into`` if an earlier call made it as ``kind`` (figure, rows), its axes back where a
    new figure's are (png_bytes may have laid it out); else None."""
    if into is None or getattr(into, "_tunebench_kind", None) != kind:
        return None
    for ax in into.axes:  # as the layout engine does: set_position would take them out of it
        ax._set_position(ax.get_subplotspec().get_position(into))
    return into


def _rescale(axes: Sequence[Axes]) -> None:
    """Data and view limits from the lines now in ``axes`` (after ``set_data``)."""
    for ax in axes:
        ax.relim()
    for ax in axes:
        ax.autoscale_view()


def error_figure(scenario: str, rows: Sequence[Row], into: Figure | None = None) -> Figure:
    """e = x_p - x_d of each row on its own panel and scale. ``into``: a figure an earlier
    call returned for as many rows, rendered; it is redrawn with these rows (the same image as
    a new figure, without building its axes and ticks again: a bench draws one per scenario)."""
    fig = _reused(into, ("error", len(rows)))
    if fig is None:
        fig = Figure(figsize=(WIDTH, 1.8 * len(rows) + 0.6))
        fig._tunebench_kind = ("error", len(rows))  # type: ignore[attr-defined]
        # top: the suptitle, a title and the y offset (1e-4); gap: a title and the offset
        axes = _panels(fig, len(rows), top=0.63, gap=0.48, sharex=True)
        for ax, (_, frame) in zip(axes, rows, strict=True):
            ax.plot(frame["t"], frame["e"], lw=0.6)
            ax.set_ylabel("e (m)")
            ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
        axes[-1].set_xlabel("t (s)")
    else:
        axes = fig.axes
        for ax, (_, frame) in zip(axes, rows, strict=True):
            ax.get_lines()[0].set_data(frame["t"], frame["e"])
        _rescale(axes)
    for ax, (label, _) in zip(axes, rows, strict=True):
        ax.set_title(text(label), fontsize=9, loc="left")
    _suptitle(fig, f"{text(scenario)}: displacement error e = x_p - x_d")
    return fig


def zoom_figure(
    scenario: str, duration: float, rows: Sequence[Row], into: Figure | None = None
) -> Figure:
    """x_d and x_p over the zoom window of a ``duration`` s run (see :func:`zoom_window`), and
    |e| on a log scale so every row set shows. ``into``: as for :func:`error_figure`."""
    t0, t1 = zoom_window(duration)
    ref = rows[0][1]
    inside = (ref["t"] >= t0) & (ref["t"] <= t1)
    windows = [(frame["t"] >= t0) & (frame["t"] <= t1) for _, frame in rows]
    fig = _reused(into, ("zoom", len(rows)))
    if fig is None:
        fig = Figure(figsize=(WIDTH, 5.0))
        fig._tunebench_kind = ("zoom", len(rows))  # type: ignore[attr-defined]
        top, bottom = _panels(fig, 2, top=0.25, gap=0.15, sharex=True)
        top.plot(ref["t"][inside], ref["x_d"][inside], "k--", lw=1.2, label="x_d (input)")
        for (label, frame), w in zip(rows, windows, strict=True):
            top.plot(frame["t"][w], frame["x_p"][w], lw=1.0, marker=".", ms=2, label=text(label))
            bottom.semilogy(frame["t"][w], frame["e"][w].abs(), lw=1.0, label=text(label))
        top.set_ylabel("displacement (m)")
        bottom.set_ylabel("|e| (m)")
        bottom.set_xlabel("t (s)")
    else:
        top, bottom = fig.axes
        reference, *lines = top.get_lines()
        reference.set_data(ref["t"][inside], ref["x_d"][inside])
        for (label, frame), w, x_p, e in zip(rows, windows, lines, bottom.get_lines(), strict=True):
            x_p.set_data(frame["t"][w], frame["x_p"][w])
            e.set_data(frame["t"][w], frame["e"][w].abs())
            x_p.set_label(text(label))
            e.set_label(text(label))
        _rescale([top, bottom])
    top.set_title(f"{text(scenario)}: t = {t0:g}-{t1:g} s", fontsize=10, loc="left")
    top.legend(fontsize=7)
    return fig


def trace_figure(frame: pd.DataFrame, title: str) -> Figure:
    """One closed loop (``simulate``): tracking (x_d, x_p) above, the error below it, and the
    valve input u (the command after the limit, trace column ``u``) at the bottom."""
    fig = Figure(figsize=(WIDTH, 6.8))
    top, middle, bottom = _panels(fig, 3, top=0.25, gap=0.3, sharex=True)  # gap: the offset
    top.plot(frame["t"], frame["x_d"], "k--", lw=1.0, label="x_d (input)")
    top.plot(frame["t"], frame["x_p"], lw=0.8, label="x_p (output)")
    top.set_ylabel("displacement (m)")
    top.legend(fontsize=7, loc="upper left")
    top.set_title(text(title), fontsize=10, loc="left")
    middle.plot(frame["t"], frame["e"], lw=0.6)
    middle.set_ylabel("e = x_p - x_d (m)")
    middle.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    bottom.plot(frame["t"], frame["u"], lw=0.6)
    bottom.set_ylabel("valve input u (V)")
    bottom.set_xlabel("t (s)")
    return fig


def box_figure(scenario: str, boxes: Sequence[tuple[str, Sequence[float]]], metric: str) -> Figure:
    """One box per ``(label, values)`` of ``metric`` over Monte Carlo samples, on a log axis
    (PID's error is ~100 times ABCA's); every sample is drawn as a dot over its box, and
    diverged samples (inf) are left out and counted in the label."""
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
    ax.set_xlabel(f"{metric} of e over the samples ({UNITS[metric]}); whiskers 5-95 %")
    ax.set_ylabel("gain set")
    ax.set_title(f"{text(scenario)}: {metric} per Monte Carlo sample", fontsize=10, loc="left")
    return fig
