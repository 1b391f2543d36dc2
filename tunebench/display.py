"""Text for people and logs: file names that print, and a console that suits a CI log.

A POSIX file name is bytes; Python decodes the bytes that are not UTF-8 to lone surrogates
(``surrogateescape``), which no UTF-8 encoder, font or JSON reader accepts. Every name that
reaches a label, a title, a message or a JSON file goes through :func:`text` first.
"""

from __future__ import annotations

import os
import sys

from rich.console import Console

__all__ = ["LOG_WIDTH", "output_console", "text"]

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
    """A rich Console for stdout: the terminal's width on a terminal, else no wrapping at all
    (a CI log is read whole, and a table broken at 80 columns cannot be read)."""
    if sys.stdout.isatty():
        return Console()
    return Console(width=LOG_WIDTH, soft_wrap=True)
