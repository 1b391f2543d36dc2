"""The help at an 80-column terminal (issue 25): tune's options in panels, every placeholder a
word a person reads (FILE, N, SEED, URL ...) rather than typer's ``<int range>`` or ``<bool>``,
and no default or option name cut short with "…"."""

from __future__ import annotations

import re

import pytest
from conftest import invoke

from tunebench.defaults import DEFAULT_STORAGE

COMMANDS = [
    (),
    ("scenarios",),
    ("simulate",),
    ("bench",),
    ("report",),
    ("tune",),
    ("check",),
    ("margins",),
    ("front",),
    ("identify",),
    ("experiment",),
    ("studies",),
    ("studies", "show"),
]
TYPER_PLACEHOLDER = re.compile(r"<[a-z]")  # <int range>, <list[str]>, <bool>, <path> ...
TYPER_RANGE = re.compile(r"\[[-\d.e+]*<=x")  # [x<=100000], [0<=x<=9223372036854775807]


def _help(*command: str) -> str:
    result = invoke(*command, "--help", env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    return result.stdout


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "tunebench")
def test_every_help_has_readable_placeholders_and_nothing_cut_at_80_columns(command):
    page = _help(*command)
    assert max(len(line) for line in page.splitlines()) <= 80
    assert not TYPER_PLACEHOLDER.search(page), page
    assert not TYPER_RANGE.search(page), page
    assert "…" not in page, page


def test_tune_help_groups_its_options_in_panels():
    page = _help("tune")
    titles = re.findall(r"╭─ (.+?) ─", page)
    assert titles == [
        "Arguments",
        "Options",  # --help alone
        "What to tune",
        "Objective and limits",
        "Search",
        "Storage and workers",
        "Output",
    ]
    panels = dict(zip(titles, re.split(r"╭─ .+? ─+╮\n", page)[1:], strict=True))
    for title, options in {
        "What to tune": ("--scenario", "--samples", "--sample-seed", "--mode", "--observer"),
        "Objective and limits": ("--metric", "--aggregate", "--objective", "--u-limit"),
        "Search": ("--sampler", "--trials", "--batch", "--seed", "--early-abort"),
        "Storage and workers": ("--storage", "--study", "--lease"),
        "Output": ("--out", "--pareto", "--force"),
    }.items():
        for option in options:
            assert re.search(rf"│ +{option} ", panels[title]), (title, option)
    assert f"[default: {DEFAULT_STORAGE}]" in page  # whole, on one line
    for placeholder in ("SCENARIO", "SEED", "URL", "FILE", "FRACTION", "SECONDS"):
        assert f" {placeholder} " in page


def test_the_checks_placeholders_name_what_they_take():
    page = _help("check")
    assert "GAINS_FILE..." in page
    assert re.search(r"--margin +AXIS=VALUE ", page)
    assert "CONTROLLER" in _help("simulate").splitlines()[1]  # the usage line
