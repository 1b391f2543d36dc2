"""Shared fixtures: short scenarios, as objects (``short``) or as files (``short_files``)."""

import dataclasses
from pathlib import Path

import pytest

import tunebench as tb


@pytest.fixture
def short():
    """A shipped scenario cut to ``duration`` seconds, with any other field replaced."""

    def make(name: str = "paper-table2", duration: float = 1.0, **changes) -> tb.Scenario:
        return dataclasses.replace(tb.load_scenario(name), duration=duration, **changes)

    return make


# The paper's Table 2 set-up, shortened to 2 s; a faster ramp-in (1/s^3 instead of 0.01)
# so the reference moves within the window.
_SHORT = """
name = "{name}"
duration = 2.0
[reference]
amplitude = 0.2
omega = 2.0
ramp = 1.0
[[disturbance]]
kind = "{kind}"
amplitude = 20.0
{extra}
"""
SHORT_SINE = _SHORT.format(name="short-sine", kind="sine", extra="frequency = 2.0")
SHORT_STEP = _SHORT.format(name="short-step", kind="step", extra="start = 1.0")


@pytest.fixture
def short_files(tmp_path: Path) -> list[str]:
    """Two 2 s scenario files; their paths, to pass as --scenario."""
    paths = []
    for name, text in (("short-sine", SHORT_SINE), ("short-step", SHORT_STEP)):
        path = tmp_path / f"{name}.toml"
        path.write_text(text, encoding="utf-8")
        paths.append(str(path))
    return paths
