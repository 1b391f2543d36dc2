"""The controller registry: name -> controller, and the one compiled dispatch over it.

The CLI, the tuner, the bench and the tests all look controllers up here. To add one: write a
module like ``pid.py`` (a :class:`~tunebench.controllers.base.Controller` subclass with a fresh
``ID`` and a compiled ``control``), list it in ``REGISTRY`` and add its branch to
:func:`control`.
"""

from __future__ import annotations

import numba as nb

from tunebench.controllers import abca, bsmca, openloop, pid
from tunebench.controllers.abca import ABCA
from tunebench.controllers.base import Controller, Gain, GainError
from tunebench.controllers.bsmca import BSMCA
from tunebench.controllers.openloop import OpenLoop
from tunebench.controllers.pid import PID

__all__ = [
    "ABCA",
    "BSMCA",
    "PAPER_CONTROLLERS",
    "PID",
    "REGISTRY",
    "Controller",
    "Gain",
    "GainError",
    "OpenLoop",
    "control",
    "get_controller",
]

REGISTRY: dict[str, type[Controller]] = {c.name: c for c in (ABCA, BSMCA, PID, OpenLoop)}
# The three controllers the paper compares, in the order of its Table 2 (bottom to top).
PAPER_CONTROLLERS: tuple[str, ...] = ("abca", "bsmca", "pid")

assert sorted(c.id for c in REGISTRY.values()) == list(range(len(REGISTRY)))


def get_controller(name: str | type[Controller]) -> type[Controller]:
    """The registered controller of that name (any case); a registered controller as it is."""
    if isinstance(name, type) and REGISTRY.get(getattr(name, "name", None)) is name:
        return name
    try:
        return REGISTRY[name.lower()]
    except KeyError:
        raise GainError(
            f"unknown controller {name!r} (controllers: {', '.join(REGISTRY)})"
        ) from None


@nb.njit(cache=True)
def control(cid, t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, mp, dt, u_max):
    """Dispatch on the controller id; every branch has the signature of base.py."""
    if cid == abca.ID:
        return abca.control(t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, mp, dt, u_max)
    if cid == bsmca.ID:
        return bsmca.control(t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, mp, dt, u_max)
    if cid == pid.ID:
        return pid.control(t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, mp, dt, u_max)
    return openloop.control(t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, mp, dt, u_max)
