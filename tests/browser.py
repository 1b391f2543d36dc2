"""What the HTML tests share (issue 27): a page read back by ``html.parser`` and opened in
Debian's headless ``chromium``.

:class:`Page` parses a page (every tag closes, its URLs, its tables by id); :func:`external`
lists what would leave the page (a ``data:`` URI does not: it is the page's own bytes);
:func:`browse` runs chromium on a URL (no sandbox, no GPU, no host name resolves, console and
network logged) and the ``chromium`` fixture finds it (a skip without it, a failure where
``TUNEBENCH_REQUIRE_BROWSER=1``, as ``.ci/run`` sets).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source"}
URL_ATTRIBUTES = {"src", "href", "xlink:href", "action", "data", "poster", "srcset"}
BROWSER_TIMEOUT = 120  # s; a cold chromium on the shared 2 cores starts in a few


class Page(HTMLParser):
    """A page read back: which tags were left open or closed out of order, its URLs, and its
    tables by id (each a list of rows: the cells' text and attributes)."""

    def __init__(self, page: str) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.urls: list[str] = []
        self.tables: dict[str, dict] = {}
        self._table: dict | None = None
        self._cell: dict | None = None
        self.feed(page)
        self.close()
        self.errors += [f"<{tag}> never closed" for tag in self.stack]

    def handle_starttag(self, tag, attrs):
        self._look(attrs)
        if tag not in VOID:
            self.stack.append(tag)
        attrs = dict(attrs)
        if tag == "table" and "id" in attrs:
            self._table = {"attrs": attrs, "head": [], "rows": []}
            self.tables[attrs["id"]] = self._table
        elif tag == "tr" and self._table is not None:
            part = "head" if "thead" in self.stack else "rows"
            self._table[part].append({"attrs": attrs, "cells": []})
        elif tag in ("td", "th") and self._table is not None:
            part = "head" if "thead" in self.stack else "rows"
            self._cell = {"attrs": attrs, "text": ""}
            self._table[part][-1]["cells"].append(self._cell)

    def handle_startendtag(self, tag, attrs):
        self._look(attrs)

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes <{self.stack[-1] if self.stack else ''}>")
            return
        self.stack.pop()
        if tag in ("td", "th"):
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell["text"] += data

    def _look(self, attrs):
        self.urls += [value or "" for name, value in attrs if name in URL_ATTRIBUTES]


def external(page_text: str, parsed: Page) -> list[str]:
    """Every reference that would leave the page: an attribute's URL that is not a fragment
    or a ``data:`` URI, a CSS url() that is not a fragment, any http(s) address at all."""
    found = [u for u in parsed.urls if not u.startswith(("#", "data:"))]
    found += re.findall(r"url\((?!#)[^)]*\)", page_text)
    return found + re.findall(r"https?://\S+", page_text)


@pytest.fixture(scope="module")
def chromium():
    """Debian's chromium; a skip without it, a failure where CI requires it."""
    path = shutil.which("chromium")
    if path is None:
        why = "no chromium on PATH (Debian: apt-get install chromium)"
        if os.environ.get("TUNEBENCH_REQUIRE_BROWSER") == "1":
            pytest.fail(why + "; TUNEBENCH_REQUIRE_BROWSER=1 requires it")
        pytest.skip(why)
    return path


@dataclasses.dataclass
class Visit:
    """What a headless chromium did on a page: its standard output (``--dump-dom``: the DOM
    after the scripts ran), the page's console messages and the network requests the page
    made."""

    stdout: str
    console: list[str]
    requests: list[str]


# chromium's log line of a console message: [pid:tid:time:INFO:CONSOLE:1] "text", source: ...
# (older versions: CONSOLE(1)).
CONSOLE = re.compile(r":CONSOLE(?::\d+|\(\d+\))\] (.*)")


def page_requests(net_log: Path) -> list[str]:
    """The URLs a file:// page asked the network for, from chromium's ``--log-net-log``: the
    requests in the page's network partition (the browser's own, to its vendor's services,
    are in others)."""
    log = json.loads(net_log.read_text(encoding="utf-8"))
    start = log["constants"]["logEventTypes"]["URL_REQUEST_START_JOB"]
    return [
        event["params"]["url"]
        for event in log["events"]
        if event["type"] == start
        and event["params"].get("network_isolation_key", "").startswith("file://")
    ]


def browse(chromium: str, url: str, folder: Path, *args: str) -> Visit:
    """Headless chromium on ``url``: no sandbox (CI runs as root), no GPU, a fresh profile,
    no host name resolves (the page may reach nothing), the console on stderr, the network's
    requests logged."""
    run = folder / f"chromium-{len(list(folder.glob('chromium-*')))}"
    command = [
        chromium,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--no-first-run",
        "--disable-background-networking",
        f"--user-data-dir={run / 'profile'}",
        "--host-resolver-rules=MAP * ~NOTFOUND",
        "--enable-logging=stderr",
        "--v=0",
        f"--log-net-log={run / 'net.json'}",
        *args,
        url,
    ]
    run.mkdir()
    done = subprocess.run(command, capture_output=True, text=True, timeout=BROWSER_TIMEOUT)
    assert done.returncode == 0, done.stderr
    console = [m.group(1) for line in done.stderr.splitlines() if (m := CONSOLE.search(line))]
    return Visit(done.stdout, console, page_requests(run / "net.json"))


def run_in(folder: Path, args: list[str]):
    """The command line run in ``folder`` with ``sys.argv`` as a shell gives it (the page
    records the command); it must succeed and say it wrote page.html."""
    from conftest import invoke  # conftest imports this module for its chromium fixture

    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(folder)
        patch.setattr(sys, "argv", ["/usr/bin/tunebench", *args])
        result = invoke(*args)
    assert result.exit_code == 0, result.output
    assert "wrote page.html" in result.stdout
    return result
