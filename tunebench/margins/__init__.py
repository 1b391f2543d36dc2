"""Robustness margins: how far from the tuning conditions a gain set keeps working.

- :mod:`tunebench.margins.axes`: what an axis is (a plant field, the spool bandwidth, the
  command limit as factors on the nominal; the delay, the position noise as values) and how a
  level is applied to a Monte Carlo sample;
- :mod:`tunebench.margins.search`: the bisection, one batch per level, common random numbers;
- :mod:`tunebench.margins.output`: the table, ``margins.csv``, ``margins.json``,
  ``margins.png``;
- :mod:`tunebench.pages.margins`: the search as one self-contained page (``--html``), and its
  section built from a ``margins.json``;
- :mod:`tunebench.margins.command`: the ``margins`` command.
"""

from tunebench.margins.axes import Axis, MarginError, parse_axis, scenario_axes
from tunebench.margins.search import Limit, MarginSearch, search_margins

__all__ = [
    "Axis",
    "Limit",
    "MarginError",
    "MarginSearch",
    "parse_axis",
    "scenario_axes",
    "search_margins",
]
