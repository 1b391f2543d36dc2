"""What a margin search writes: a table for the terminal, ``margins.csv``, ``margins.json`` and
``margins.png``.

One row per gain set x axis x side (CSV, JSON): ``limit`` the farthest level at which the gains
hold (a factor on the nominal, or the value in the axis' unit), ``fails_at`` the nearest level
found to fail (empty: the gains held over the whole range, the limit is beyond it),
``resolution`` = |fails_at - limit|, ``margin`` = |limit - nominal| (0 for a gain set that
fails at the nominal) and ``status``: found, "holds over the range" or "fails at nominal".
The figure: one panel per axis, each gain set a bar from its low to its high limit (the range
over which it holds), the nominal marked.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import io
import json
import math
from pathlib import Path
from typing import Any

import pandas as pd
from rich import box
from rich.table import Table

from tunebench.display import text
from tunebench.margins.axes import FACTOR, HIGH, LOW, Axis
from tunebench.margins.search import BEYOND, FOUND, NOMINAL_FAILS, Limit, MarginSearch
from tunebench.outdir import json_ready, owned_by, replaced_folder
from tunebench.version import __version__

__all__ = ["MARGIN_FILES", "ROW_KEYS", "margin_rows", "rich_table", "summary", "write_outputs"]

ROW_KEYS = (
    "scenario", "controller", "gains", "axis", "side", "unit", "nominal", "limit", "fails_at",
    "resolution", "margin", "status",
)  # fmt: skip
MARGIN_FILES = ("margins.csv", "margins.json", "margins.png")


def gain_label(search: MarginSearch, k: int) -> str:
    gs = search.gain_sets[k]
    return f"{gs.controller} ({gs.label})"


def margin_rows(search: MarginSearch) -> pd.DataFrame:
    """Every limit as a row, columns :data:`ROW_KEYS`."""
    rows = []
    for lim in search.limits:
        gs = search.gain_sets[lim.gain_set]
        rows.append(
            {
                "scenario": search.scenario.name, "controller": gs.controller, "gains": gs.label,
                "axis": lim.axis.name, "side": lim.side, "unit": lim.axis.unit,
                "nominal": lim.axis.nominal, "limit": lim.limit,
                "fails_at": lim.bad if lim.status == FOUND else math.nan,
                "resolution": lim.resolution, "margin": lim.margin,
                "status": lim.status,
            }
        )  # fmt: skip
    return pd.DataFrame(rows, columns=list(ROW_KEYS))


def _level(axis: Axis, value: float) -> str:
    return f"{value:.0f}" if axis.integer else f"{value:.3g}"


def _cell(lim: Limit | None) -> str:
    """A side's cell: its limit; "<end>+" where it held over the range; "-" for no side."""
    if lim is None:
        return "-"
    if lim.status == NOMINAL_FAILS:
        return "0"
    mark = "+" if lim.status == BEYOND else ""
    return _level(lim.axis, lim.limit) + mark


def rich_table(search: MarginSearch) -> Table:
    """One row per gain set x axis: the low and high limits; fits 80 columns."""
    n = len(search.samples)
    title = (
        f"margins on {search.scenario.name}: {n} sample{'s' * (n != 1)},"
        f" holding on {100 * search.share:g} % of them"
    )
    table = Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 1), title_justify="left")
    table.add_column("Gain set", overflow="fold", max_width=22)
    table.add_column("Axis (unit)", overflow="fold", max_width=20)
    table.add_column("Nominal", justify="right", no_wrap=True)
    table.add_column("Low", justify="right", no_wrap=True)
    table.add_column("High", justify="right", no_wrap=True)
    for k in range(len(search.gain_sets)):
        fails = not search.holds_at_nominal(k)
        for axis in search.axes:
            sides = {s: search.limit(k, axis.name, s) for s in axis.sides}
            unit = "x" if axis.kind == FACTOR else axis.unit.replace("control periods", "periods")
            cells = [_cell(sides.get(LOW)), _cell(sides.get(HIGH))]
            if fails:
                cells = ["fails at", "nominal"]
            table.add_row(
                gain_label(search, k), f"{axis.name} ({unit})", _level(axis, axis.nominal),
                *cells, style="red" if fails else None,
            )  # fmt: skip
    return table


def notes(search: MarginSearch) -> list[str]:
    """What the cells mean, the resolution per axis, and the cost."""
    lines = [
        "Low / High: the smallest / largest level at which the gains keep tracking and stay"
        f" within the effort limits (|u demand| <= {search.u_limit:g} V, at the command limit in"
        f" at most {100 * search.max_sat_fraction:g} % of the steps, rms(e) <="
        f" {100 * search.lost_fraction:g} % of the amplitude); '+': held up to the range's end."
    ]
    for axis in search.axes:
        found = [lim for lim in search.limits if lim.axis is axis and lim.status == FOUND]
        if axis.integer:
            res = "exact (whole periods)"
        elif found:
            worst = max(
                (max(lim.bad / lim.good, lim.good / lim.bad) if axis.kind == FACTOR
                 else lim.resolution)
                for lim in found
            )  # fmt: skip
            res = f"within x {worst:.4g}" if axis.kind == FACTOR else f"within {worst:.3g} m"
        else:
            res = "no threshold inside the range"
        lines.append(
            f"{axis.name}: range [{_level(axis, axis.low)}, {_level(axis, axis.high)}], {res}"
        )
    c = search.cost()
    lines.append(f"cost: {c['batches']} batches, {c['loops']} closed loops, {c['seconds']:.1f} s")
    return lines


def summary(search: MarginSearch, files: list[str] | None = None) -> dict[str, Any]:
    """``margins.json``: where the numbers come from, the rows, the cost."""
    sc = search.scenario
    toml = Path(sc.source).read_text(encoding="utf-8") if sc.source else ""
    rows = margin_rows(search).to_dict(orient="records")
    doc = {
        "tunebench_version": __version__,
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "scenario": {
            "name": sc.name,
            "source": text(sc.source),
            "sha256": hashlib.sha256(toml.encode()).hexdigest(),
        },
        "samples": len(search.samples),
        "sample_seed": sc.draw_seed(search.sample_seed) if search.samples[0].sample >= 0 else None,
        **search.settings(),
        "gain_sets": [
            {
                "controller": gs.controller,
                "label": gs.label,
                "source": text(gs.path),
                "gains": gs.gains,
                "provenance": gs.provenance,
                "holds_at_nominal": search.holds_at_nominal(k),
                "nominal_share": search.nominal_share[k],
            }
            for k, gs in enumerate(search.gain_sets)
        ],
        "axes": [
            {
                "name": a.name,
                "kind": a.kind,
                "unit": a.unit,
                "nominal": a.nominal,
                "low": a.low,
                "high": a.high,
                "sides": list(a.sides),
            }
            for a in search.axes
        ],
        "rows": rows,
        "cost": search.cost(),
        "files": files or [],
    }
    return json_ready(doc)


def figure(search: MarginSearch) -> Any:
    """``margins.png``: a panel per axis, a bar per gain set over the range it holds on."""
    from matplotlib.figure import Figure  # slow to import: only when drawing

    n = len(search.axes)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig = Figure(figsize=(4.2 * cols, 0.5 + (0.45 * len(search.gain_sets) + 1.2) * rows),
                 layout="constrained")  # fmt: skip
    labels = [gain_label(search, k) for k in range(len(search.gain_sets))]
    for i, axis in enumerate(search.axes):
        ax = fig.add_subplot(rows, cols, i + 1)
        for k in range(len(search.gain_sets)):
            if not search.holds_at_nominal(k):
                ax.text(0.5, k, "fails at nominal", va="center", ha="center", fontsize=8,
                        color="red", transform=ax.get_yaxis_transform())  # fmt: skip
                continue
            sides = {s: search.limit(k, axis.name, s) for s in axis.sides}
            lo = sides[LOW].limit if LOW in sides else axis.nominal
            hi = sides[HIGH].limit if HIGH in sides else axis.nominal
            ax.barh(k, hi - lo, left=lo, height=0.5, color=f"C{k}")
            for side, lim in sides.items():
                if lim.status == BEYOND:  # held to the range's end: a triangle says "or more"
                    marker = ">" if side == HIGH else "<"
                    ax.plot(lim.limit, k, marker=marker, color="k", ms=6, clip_on=False)
        ax.axvline(axis.nominal, color="k", lw=0.8, ls="--")
        ax.set_xlim(axis.low, axis.high)
        if axis.kind == FACTOR:  # powers of two and the range's ends, plainly labelled
            ax.set_xscale("log")
            k_lo, k_hi = math.ceil(math.log2(axis.low)), math.floor(math.log2(axis.high))
            ticks = sorted({axis.low, axis.high, *(2.0**k for k in range(k_lo, k_hi + 1))})
            ax.set_xticks(ticks, [f"{t:.3g}" for t in ticks])
            ax.xaxis.set_minor_formatter("")
        ax.set_yticks(range(len(labels)), labels if i % cols == 0 else [""] * len(labels),
                      fontsize=8)  # fmt: skip
        ax.set_ylim(-0.7, len(labels) - 0.3)
        ax.set_xlabel(axis.quantity, fontsize=9)
    fig.suptitle(
        f"Margins on {search.scenario.name}: where the gains hold (dashed: nominal)", fontsize=10
    )
    return fig


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def write_outputs(search: MarginSearch, out: Path, plots: bool = True) -> list[Path]:
    """``margins.csv``, ``margins.json`` and (``plots``) ``margins.png`` into ``out``, which
    they replace in one step (:func:`tunebench.outdir.replaced_folder`; other files are kept)."""
    names = ["margins.csv", "margins.json"] + (["margins.png"] if plots else [])
    with replaced_folder(out, owned_by([], MARGIN_FILES)) as stage:
        buf = io.StringIO()
        margin_rows(search).to_csv(buf, index=False)
        (stage / "margins.csv").write_bytes(buf.getvalue().encode())
        if plots:
            (stage / "margins.png").write_bytes(_png(figure(search)))
        doc = json.dumps(summary(search, names), indent=2, allow_nan=False)
        (stage / "margins.json").write_bytes((doc + "\n").encode())
    return [out / n for n in names]
