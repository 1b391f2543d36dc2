"""Figures: decimation for drawing (every pixel column's min and max kept), the figures' lines
and pixels unchanged by it, and their fixed layout: every text inside the image and apart."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from PIL import Image

from tunebench.reports import plots


def peaky(seed: int, n: int = 20_000) -> tuple[np.ndarray, np.ndarray]:
    """A trace like the error of Figs. 4-5: small noise, rare spikes of either sign, flat
    stretches (ties), a NaN run inside and a NaN tail (a diverged member's rows)."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 25.0, n))
    y = 1e-4 * np.cumsum(rng.standard_normal(n)) + 1e-5 * rng.standard_normal(n)
    spikes = rng.integers(0, n, 60)
    y[spikes] += rng.choice([-1.0, 1.0], spikes.size) * rng.uniform(1e-3, 1e-1, spikes.size)
    flat = rng.integers(0, n - 500)
    y[flat : flat + 400] = y[flat]
    hole = rng.integers(0, n - 300)
    y[hole : hole + rng.integers(1, 300)] = np.nan
    y[n - rng.integers(0, n // 4) :] = np.nan  # a tail of 0 .. n/4 rows
    return t, y


def columns_of(t, span, columns):
    lo, hi = span
    return np.floor((t - lo) * (columns / (hi - lo)))


def column_extremes(t, y, span, columns):
    """{column: (min, max)} over the finite points, one column at a time."""
    col = columns_of(t, span, columns)
    out = {}
    for c in np.unique(col):
        v = y[col == c]
        v = v[np.isfinite(v)]
        if v.size:
            out[c] = (v.min(), v.max())
    return out


CASES = [(seed, columns, shift) for seed in range(6) for columns, shift in ((97, 0.0), (640, 0.37))]


@pytest.mark.parametrize(("seed", "columns", "shift"), CASES)
def test_decimate_keeps_every_columns_min_and_max(seed, columns, shift):
    t, y = peaky(seed)
    # a span that is not the data's (an axes' view with margins, columns off the pixel grid)
    span = (t[0] - shift, t[-1] + 2 * shift) if shift else None
    td, yd = plots.decimate(t, y, columns, span)
    span = span or (t[0], t[-1])
    assert td.size < t.size / 4
    assert column_extremes(td, yd, span, columns) == column_extremes(t, y, span, columns)


@pytest.mark.parametrize("seed", range(3))
def test_decimate_keeps_endpoints_order_and_gaps(seed):
    t, y = peaky(seed)
    td, yd = plots.decimate(t, y, 200)
    assert td[0] == t[0] and td[-1] == t[-1]
    np.testing.assert_array_equal(yd[[0, -1]], y[[0, -1]])  # NaN == NaN here
    assert np.all(np.diff(td) > 0)  # monotone, no point twice
    at = np.searchsorted(t, td)  # the kept points are points of the line, with their y
    np.testing.assert_array_equal(t[at], td)
    np.testing.assert_array_equal(y[at], yd)
    finite = np.isfinite(y)
    edges = np.flatnonzero(finite[1:] != finite[:-1])  # the line breaks and restarts here
    assert set(edges) | set(edges + 1) <= set(at)


def test_every_kth_point_would_fail_the_min_max_check():
    t, y = peaky(0)
    span = (t[0], t[-1])
    assert column_extremes(t[::8], y[::8], span, 200) != column_extremes(t, y, span, 200)


def test_a_short_line_is_returned_unchanged():
    t, y = peaky(1, n=800)
    td, yd = plots.decimate(t, y, 200)
    assert td is t and yd is y


def rows(n: int) -> list[plots.Row]:
    t = np.linspace(0.0, 25.0, n)
    out = []
    for i, (label, scale) in enumerate((("abca (paper)", 1e-4), ("pid (paper)", 1e-2))):
        _, e = peaky(i, n)
        e = np.nan_to_num(e) * scale / 1e-2
        x_d = 0.2 * np.sin(2 * t)
        u = 2.0 * np.cos(2 * t) - 50.0 * e  # V: a valve input's size
        out.append((label, pd.DataFrame({"t": t, "x_d": x_d, "x_p": x_d + e, "e": e, "u": u})))
    return out


def figures(n: int):
    r = rows(n)
    return [
        plots.tracking_figure([("one", r), ("two", r)]),
        plots.error_figure("one", r),
        plots.zoom_figure("one", 25.0, r),
        plots.trace_figure(r[1][1], "one loop"),
    ]


def lines_of(fig):
    return [[line.get_label() for line in ax.get_lines()] for ax in fig.axes]


def test_png_bytes_keeps_the_lines_and_limits_and_decimates_dense_ones():
    n = 60_000  # ~100 points per pixel column: above plots.DECIMATE_ABOVE
    for fig in figures(n):
        labels = lines_of(fig)
        limits = [(ax.get_xlim(), ax.get_ylim()) for ax in fig.axes]
        whole = [[(np.nanmin(ln.get_ydata()), np.nanmax(ln.get_ydata())) for ln in ax.get_lines()]
                 for ax in fig.axes]  # fmt: skip
        assert plots.png_bytes(fig)[:8] == b"\x89PNG\r\n\x1a\n"
        assert lines_of(fig) == labels
        assert [(ax.get_xlim(), ax.get_ylim()) for ax in fig.axes] == limits
        for ax, extremes in zip(fig.axes, whole, strict=True):
            for line, (lo, hi) in zip(ax.get_lines(), extremes, strict=True):
                y = line.get_ydata()
                assert (np.nanmin(y), np.nanmax(y)) == (lo, hi)
                if ax.get_yscale() == "linear" and line.get_marker() in ("None", None, ""):
                    assert len(y) < n / 8  # decimated; the zoom's windows are short anyway
    assert lines_of(figures(n)[1]) == [["_child0"], ["_child0"]]  # one line per panel
    assert lines_of(figures(n)[0])[0] == ["x_d (input)", "abca (paper)", "pid (paper)"]


def pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)))


def test_png_bytes_draws_the_pixels_savefig_draws_at_the_bench_trace_density():
    # 25 s traced every 2 ms, as the bench draws them: below DECIMATE_ABOVE, so the image is
    # savefig's own (drawn once, at the fixed margins, the lines whole; another PNG encoding)
    for make_new, make_ref in zip(figures(12_501), figures(12_501), strict=True):
        FigureCanvasAgg(make_ref)
        buf = io.BytesIO()
        make_ref.savefig(buf, format="png", dpi=plots.DPI)
        np.testing.assert_array_equal(pixels(plots.png_bytes(make_new)), pixels(buf.getvalue()))


def scaled(r: list[plots.Row], k: float, offset: float = 0.0) -> list[plots.Row]:
    """The rows with displacements times ``k`` plus ``offset``: other tick labels."""
    return [
        (label, f.assign(x_d=f["x_d"] * k + offset, x_p=f["x_p"] * k + offset, e=f["e"] * k))
        for label, f in r
    ]


def make(kind: str, r: list[plots.Row], into=None):
    if kind == "tracking":
        return plots.tracking_figure([("one", r), ("two", r)])
    if kind == "error":
        return plots.error_figure("one", r, into)
    if kind == "zoom":
        return plots.zoom_figure("one", 25.0, r, into)
    return plots.trace_figure(r[1][1], "one loop")


def assert_readable(fig):
    """Every axes' tight bounding box (its texts, legend, frame) and the suptitle inside the
    image and no two overlapping, by matplotlib's own measure, as drawn last."""
    renderer = fig.canvas.get_renderer()
    boxes = [ax.get_tightbbox(renderer) for ax in fig.axes]
    if fig.get_suptitle():
        boxes.append(fig._suptitle.get_window_extent(renderer))
    image = fig.bbox.padded(1.0)  # a pixel: text boxes are rounded outwards
    for box in boxes:
        assert image.x0 <= box.x0 and box.x1 <= image.x1, box
        assert image.y0 <= box.y0 and box.y1 <= image.y1, box
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b), (a, b)


KINDS = ["tracking", "error", "zoom", "trace"]
# Displacements of other magnitudes: wider tick labels, an offset (+1e3), sci notation (1e-6)
SCALES = [(1.0, 0.0), (1e-3, 0.0), (1e4, 0.0), (1.0, 1e3), (1e-6, 0.0)]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(("k", "offset"), SCALES)
def test_every_text_is_inside_the_image_and_apart(kind, k, offset):
    # Most of these do not fit the fixed margins: png_bytes must lay them out instead
    fig = make(kind, scaled(rows(12_501), k, offset))
    plots.png_bytes(fig)
    assert_readable(fig)


@pytest.mark.parametrize("kind", KINDS)
def test_the_fixed_margins_are_kept_where_the_texts_fit_them(kind):
    # the bench's case (displacements ~0.2 m): no layout engine runs, the axes stay placed
    fig = make(kind, rows(12_501))
    plots.png_bytes(fig)
    assert fig.get_layout_engine() is None
    for ax in fig.axes:
        assert ax.get_position().bounds == ax.get_subplotspec().get_position(fig).bounds
    width, height = fig.get_size_inches()
    left, bottom, right, _ = fig.axes[-1].get_position().extents * np.tile([width, height], 2)
    assert (left, width - right, bottom) == pytest.approx((plots.LEFT, plots.RIGHT, plots.BOTTOM))
    assert_readable(fig)


def test_importing_plots_does_not_import_bench():
    # imports flow one way: bench draws its figures with plots, plots knows nothing of bench,
    # not even through another module (test_hardening reads plots' own import statements)
    code = "import sys, tunebench.reports.plots; print('tunebench.reports.bench' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"


@pytest.mark.parametrize("kind", ["error", "zoom"])
def test_a_reused_figure_draws_what_a_new_one_draws(kind):
    def draw(name, r, into=None):
        if kind == "error":
            return plots.error_figure(name, r, into)
        return plots.zoom_figure(name, 25.0, r, into)

    first = rows(12_501)
    second = [(f"{label} tuned", frame * 3.0) for label, frame in rows(12_501)[::-1]]
    second[0][1]["t"] = first[0][1]["t"]
    second[1][1]["t"] = first[0][1]["t"]
    fig = draw("first", first)
    plots.png_bytes(fig)
    again = draw("second", second, into=fig)
    assert again is fig
    new = draw("second", second)
    assert lines_of(again) == lines_of(new)
    np.testing.assert_array_equal(pixels(plots.png_bytes(again)), pixels(plots.png_bytes(new)))
    assert draw("third", first[:1], into=fig) is not fig  # another panel count: a new figure


def test_a_figure_laid_out_again_is_reused_at_the_fixed_margins():
    # the first rows' tick labels are too wide for the margins, the second rows' are not: the
    # reused figure must be drawn where a new one is, not where the layout engine put it
    first = scaled(rows(12_501), 1e-3)
    fig = make("zoom", first)
    plots.png_bytes(fig)
    assert fig.axes[0].get_position().x0 != fig.axes[0].get_subplotspec().get_position(fig).x0
    again = make("zoom", rows(12_501), into=fig)
    assert again is fig
    new = make("zoom", rows(12_501))
    np.testing.assert_array_equal(pixels(plots.png_bytes(again)), pixels(plots.png_bytes(new)))
