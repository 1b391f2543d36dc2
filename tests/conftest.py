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


# A 0.5 s rig-like scenario with an [uncertainty] section (Monte Carlo tests).
SPREAD = """
name = "spread"
duration = 0.5
[[disturbance]]
kind = "sine"
amplitude = 20.0
frequency = 2.0
[actuator]
u_max = 10.0
bandwidth = 100.0
delay = 1
[sensor]
noise_std = 2e-6
seed = 3
velocity = "difference"
velocity_cutoff = 100.0
[uncertainty]
samples = 5
seed = 1
[uncertainty.plant]
mass = { uniform = [0.8, 1.2] }
bulk_modulus = { uniform = [0.6, 1.1] }
leakage = { loguniform = [0.5, 2.0] }
[uncertainty.sensor]
noise_std = { uniform = [1e-6, 1e-5] }
[uncertainty.actuator]
bandwidth = { normal = [100.0, 10.0] }
delay = { uniform = [0.0, 2.0] }
"""


@pytest.fixture
def spread(tmp_path):
    """The SPREAD scenario, loaded from a file in tmp_path."""
    path = tmp_path / "spread.toml"
    path.write_text(SPREAD)
    return tb.load_scenario(path)
