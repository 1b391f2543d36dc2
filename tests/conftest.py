import dataclasses

import pytest

import tunebench as tb


@pytest.fixture
def short():
    """A shipped scenario cut to ``duration`` seconds, with any other field replaced."""

    def make(name: str = "paper-table2", duration: float = 1.0, **changes) -> tb.Scenario:
        return dataclasses.replace(tb.load_scenario(name), duration=duration, **changes)

    return make
