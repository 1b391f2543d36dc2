"""Text for people and logs: file names that print, and a console that suits a CI log.

A POSIX file name is bytes; Python decodes the bytes that are not UTF-8 to lone surrogates
(``surrogateescape``), which no UTF-8 encoder, font or JSON reader accepts. Every name that
reaches a label, a title, a message or a JSON file goes through :func:`text` first.
"""

from __future__ import annotations

import math
import os
import sys
from typing import Any

from rich.console import Console

__all__ = ["LOG_WIDTH", "fits", "fixed3", "gains_kind", "output_console", "short_names", "text"]

# Wide enough that no table, FAIL line or winner line of ours wraps in a CI log.
LOG_WIDTH = 10_000


def text(value: str | os.PathLike[str]) -> str:
    """``value`` as printable UTF-8 text: an undecodable byte 0xff of a file name becomes the
    four characters ``\\xff``; text that is valid UTF-8 is returned unchanged."""
    value = os.fspath(value)
    try:
        value.encode("utf-8")
        return value
    except UnicodeEncodeError:
        pass
    try:  # a surrogate-escaped byte of a file name: show the byte
        return value.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:  # any other lone surrogate: show its code point
        return value.encode("utf-8", "backslashreplace").decode("utf-8")


def output_console() -> Console:
    """A rich Console for stdout: the terminal's width on a terminal or where ``COLUMNS``
    says one (``COLUMNS=80 tunebench bench | less``), else no wrapping at all (a CI log is read
    whole, and a table broken at 80 columns cannot be read)."""
    if sys.stdout.isatty():
        return Console()
    columns = os.environ.get("COLUMNS", "")
    if columns.isdigit() and int(columns) > 0:
        return Console(width=int(columns))
    return Console(width=LOG_WIDTH, soft_wrap=True)


def fits(console: Console, table: Any) -> bool:
    """Whether ``table`` (any rich renderable) prints within ``console``'s width as it is:
    no column squeezed, so no cell cut or wrapped."""
    unbounded = console.options.update_width(LOG_WIDTH)  # a measure is clamped to its width
    return console.measure(table, options=unbounded).maximum <= console.width


# --- what a table names and how it prints a number -----------------------------------------


def gains_kind(path: str, provenance: dict[str, Any] | None = None) -> str:
    """What a row set's gains are: "paper" (no file: the controller's defaults), "tuned: FILE"
    (a gains file a study wrote: its provenance names the study) or "gains: FILE"."""
    if not path:
        return "paper"
    return f"{'tuned' if 'study' in (provenance or {}) else 'gains'}: {text(path)}"


def short_names(names: dict[Any, str]) -> tuple[dict[Any, str], list[str]]:
    """Names (:func:`gains_kind`) short enough for a narrow table: "paper" as it is, a file's
    as its kind and a number ("tuned 1"), and the legend lines that give each number's file."""
    short: dict[Any, str] = {}
    numbers: dict[str, str] = {}
    for key, name in names.items():
        kind, _, path = name.partition(": ")
        if not path:
            short[key] = name
            continue
        if name not in numbers:
            numbers[name] = f"{kind} {sum(n.startswith(kind + ':') for n in numbers) + 1}"
        short[key] = numbers[name]
    return short, [f"{number}: {name.partition(': ')[2]}" for name, number in numbers.items()]


def fixed3(x: float) -> str:
    """Three significant digits without an exponent (``71800``, ``1.57``, ``0.0853``) between
    1e-3 and 1e6, else scientific with two (``5.6e-04``): a narrow column's cells."""
    if not math.isfinite(x):
        return "-" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if x == 0.0:
        return "0"
    if not 1e-3 <= abs(x) < 1e6:
        return f"{x:.1e}"
    decimals = 2 - math.floor(math.log10(abs(x)))
    return f"{x:.{decimals}f}" if decimals > 0 else f"{round(x, decimals):.0f}"
