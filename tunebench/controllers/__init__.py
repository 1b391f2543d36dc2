"""The controller registry: name -> controller, and the one compiled dispatch over it.

The CLI, the tuner, the bench and the tests all look controllers up here. To add one: write a
module like ``pid.py`` (a :class:`~tunebench.controllers.base.Controller` subclass with the next
``ID``, and its compiled law, ``control_lane``) and list it in ``REGISTRY``; nothing else names
it.

The lane kernel (:mod:`tunebench.sim.lanes`) calls a controller's law through :func:`control_lane`,
and takes the controller as :func:`static_id`: a tuple of id + 1 zeros, whose length is part of its
numba type. So the id is known when a kernel is compiled: the dispatch picks that controller's law
then (from the registry, here, in Python), the kernel inlines it, and its lane loop has one law, no
branch on the id, and vectorises. A kernel is compiled once per controller it runs, and a run
compiles only the controllers it uses (the dispatch never sees the others' laws). The scalar kernel
(:mod:`tunebench.sim.scalar`) needs no vector loop: it calls :func:`control_by_id` with a run-time
id, one branch per law, so one kernel holds every law and compiles once.

Why not numba's own tools: ``literal_unroll`` versions a loop body per *type* of a tuple's
items, so over the registry's ids (all int64) it gives one body with a runtime id; numba's
dead-branch pruning folds ``if cid == k`` only where one side is None, so with the id a
``numba.literally`` argument every law would still be typed and lowered (LLVM drops the dead
ones later), and a literal dispatch first runs the kernel's untyped passes (inlining included)
with an int64 id on a process's first call, cached kernel or not.
"""

from __future__ import annotations

from numba import types
from numba.core.errors import TypingError
from numba.extending import overload

from tunebench.controllers.abca import ABCA
from tunebench.controllers.adrc import ADRC
from tunebench.controllers.base import Controller, Gain, GainError
from tunebench.controllers.bsmca import BSMCA
from tunebench.controllers.openloop import OpenLoop
from tunebench.controllers.pff import PFF
from tunebench.controllers.pid import PID
from tunebench.controllers.replay import Replay

__all__ = [
    "ABCA",
    "ADRC",
    "BSMCA",
    "PAPER_CONTROLLERS",
    "PFF",
    "PID",
    "REGISTRY",
    "Controller",
    "Gain",
    "GainError",
    "OpenLoop",
    "Replay",
    "control_by_id",
    "control_lane",
    "controller_by_id",
    "get_controller",
    "reads_friction_shape",
    "static_id",
]

REGISTRY: dict[str, type[Controller]] = {
    c.name: c for c in (ABCA, BSMCA, PID, OpenLoop, PFF, ADRC, Replay)
}
# The three controllers the paper compares, in the order of its Table 2 (bottom to top).
PAPER_CONTROLLERS: tuple[str, ...] = ("abca", "bsmca", "pid")
# By id: the compiled dispatch's table.
_BY_ID: tuple[type[Controller], ...] = tuple(sorted(REGISTRY.values(), key=lambda c: c.id))

assert [c.id for c in _BY_ID] == list(range(len(REGISTRY))), "ids are 0, 1, ... in order"


def controller_by_id(cid: int) -> type[Controller]:
    """The controller whose compiled id is ``cid`` (``Controller.id``: what a packed batch
    holds)."""
    return _BY_ID[cid]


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


def static_id(cid: int) -> tuple[int, ...]:
    """Controller ``cid`` as the compiled kernels take it: a tuple of cid + 1 zeros (its
    length, part of its numba type, makes the id a compile-time constant)."""
    return (0,) * (cid + 1)


def _controller_of(ctrl: types.Type) -> type[Controller]:
    """The controller a kernel is being compiled for, from the type of its :func:`static_id`."""
    if not (isinstance(ctrl, types.UniTuple) and 1 <= ctrl.count <= len(_BY_ID)):
        raise TypingError(f"a controller's static_id expected, got {ctrl}")
    return _BY_ID[ctrl.count - 1]


_ARGS = "t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt, u_max, sf, fast"


def _runtime_dispatch():
    """The dispatch over every registered law for a controller id known only at run time (the
    scalar kernel, which needs no vector loop): one branch per registry entry, generated from
    the registry, each law inlined."""
    lines = [f"def dispatch(cid, {_ARGS}):"]
    for c in _BY_ID[:-1]:
        lines.append(f"    if cid == {c.id}:")
        lines.append(f"        return law_{c.id}({_ARGS})")
    lines.append(f"    return law_{_BY_ID[-1].id}({_ARGS})")
    namespace = {f"law_{c.id}": c.law for c in _BY_ID}
    exec("\n".join(lines), namespace)  # the registry is fixed when the module is imported
    return namespace["dispatch"]


# reads_friction_shape of each id, for a controller id known only at run time
_READS_FRICTION_SHAPE = tuple(bool(c.reads_friction_shape) for c in _BY_ID)


def control_lane(ctrl, t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt,
                 u_max, sf, fast):  # fmt: skip
    """The demand of controller ``ctrl`` (:func:`static_id`): its ``law``, with the
    signature of base.py after ``ctrl``. Compiled code only: the kernels inline it."""
    raise NotImplementedError("compiled code only (tunebench.sim)")


def reads_friction_shape(ctrl):
    """Whether the law of ``ctrl`` reads sf = S_f(y2) of its model (a compile-time constant);
    a law that does not gets 0."""
    raise NotImplementedError("compiled code only (tunebench.sim)")


@overload(control_lane, inline="always")
def _control_lane(ctrl, t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt,
                  u_max, sf, fast):  # fmt: skip
    law = _controller_of(ctrl).law

    def dispatch(ctrl, t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt,
                 u_max, sf, fast):  # fmt: skip
        return law(t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt, u_max,
                   sf, fast)  # fmt: skip

    return dispatch


def control_by_id(cid, t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt,
                  u_max, sf, fast):  # fmt: skip
    """:func:`control_lane` for a controller id ``cid`` known only at run time (the scalar
    kernel's members each have their own): every registered law, one branch each, generated
    from the same table. Compiled once, as a function of its own that the kernel calls (not
    inlined into it: numba copies an inlined function's IR at every level, and this one holds
    every law). Compiled code only."""
    raise NotImplementedError("compiled code only (tunebench.sim)")


@overload(control_by_id)
def _control_by_id(cid, t, y1, y2, y3, y4, xd0, xd1, xd2, xd3, g, s, gcol, scol, w, mp, dt,
                   u_max, sf, fast):  # fmt: skip
    if not isinstance(cid, types.Integer):
        raise TypingError(f"a controller id (an integer) expected, got {cid}")
    return _runtime_dispatch()


@overload(reads_friction_shape, inline="always")
def _reads_friction_shape(ctrl):
    if isinstance(ctrl, types.Integer):
        return lambda ctrl: _READS_FRICTION_SHAPE[ctrl]
    if _controller_of(ctrl).reads_friction_shape:
        return lambda ctrl: True
    return lambda ctrl: False
