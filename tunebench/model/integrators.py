"""Explicit Runge-Kutta steppers: a Butcher tableau as data, one stateless step function.

The plant is integrated with the input held over each step (zero-order hold, a digital
controller), so within a step the ODE is smooth and a method keeps its order. The default
is the classical 4th-order method: the plant's fastest eigenvalues (friction slope,
hydraulic stiffness) are O(100 1/s), so at the paper's dt = 0.2 ms h*lambda ~ 0.02 and RK4's
error is far below the controllers' tracking errors (measured in tests/test_plant.py).
"""

from __future__ import annotations

import dataclasses

import numba as nb
import numpy as np

from tunebench.model.actuator import loop_rhs
from tunebench.model.signals import disturbance

__all__ = ["EULER", "HEUN", "RK4", "TABLEAUS", "Tableau", "rk_step"]


@dataclasses.dataclass(frozen=True)
class Tableau:
    """Butcher tableau (a strictly lower triangular, b weights, c nodes) and its order."""

    name: str
    order: int
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray

    def __post_init__(self) -> None:
        if not 1 <= len(self.b) <= 4 or np.any(np.triu(self.a) != 0.0):
            raise ValueError("rk_step takes explicit tableaus of one to four stages")


EULER = Tableau("euler", 1, np.zeros((1, 1)), np.array([1.0]), np.array([0.0]))
HEUN = Tableau(
    "heun", 2, np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([0.5, 0.5]), np.array([0.0, 1.0])
)
RK4 = Tableau(
    "rk4",
    4,
    np.array(
        [[0.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0], [0.0, 0.5, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    ),
    np.array([1.0, 2.0, 2.0, 1.0]) / 6.0,
    np.array([0.0, 0.5, 0.5, 1.0]),
)
TABLEAUS = {t.name: t for t in (EULER, HEUN, RK4)}


@nb.njit(cache=True)
def shift6(x, k, h):
    """x + h k for the first six states (the plant and the spool: the lane kernel's rows)."""
    return (
        x[0] + h * k[0],
        x[1] + h * k[1],
        x[2] + h * k[2],
        x[3] + h * k[3],
        x[4] + h * k[4],
        x[5] + h * k[5],
    )


@nb.njit(cache=True)
def _shift(x, k, h):
    """x + h k for the rig state's 7-tuples."""
    return shift6(x, k, h) + (x[6] + h * k[6],)  # noqa: RUF005 (numba's tuple concatenation)


@nb.njit(cache=True)
def _rhs(x, u, f, p, act):
    return loop_rhs(x[0], x[1], x[2], x[3], x[4], x[5], x[6], u, f, p, act[1], act[2])


@nb.njit(cache=True)
def rk_step(t, x, u, dt, a, b, c, dist, p, act):
    """Advance the rig state ``x`` (7,) in place by one step of the tableau (a, b, c).

    The state is (x_p, x_p', p1, p2, x_v, x_v', p_s): the plant of Eq. (1), the valve spool
    and the supply pressure (see :mod:`tunebench.model.actuator`; ``act`` = (u_max, omega,
    zeta, delay), omega = 0 for the paper's instant valve). Any explicit tableau of up to four
    stages. The stages live in registers (tuples), not in a work array, and the disturbance is
    evaluated once per distinct node c_i: this keeps the generic step within a few percent of a
    hand-unrolled RK4.
    ``dist`` is the disturbance table, ``p`` the true plant, ``u`` the applied valve input.
    """
    n = b.shape[0]
    x0 = (x[0], x[1], x[2], x[3], x[4], x[5], x[6])
    f = disturbance(t + c[0] * dt, dist)
    k1 = _rhs(x0, u, f, p, act)
    out = _shift(x0, k1, dt * b[0])
    if n > 1:
        xi = _shift(x0, k1, dt * a[1, 0])
        f = f if c[1] == c[0] else disturbance(t + c[1] * dt, dist)
        k2 = _rhs(xi, u, f, p, act)
        out = _shift(out, k2, dt * b[1])
        if n > 2:
            xi = _shift(_shift(x0, k1, dt * a[2, 0]), k2, dt * a[2, 1])
            f = f if c[2] == c[1] else disturbance(t + c[2] * dt, dist)
            k3 = _rhs(xi, u, f, p, act)
            out = _shift(out, k3, dt * b[2])
            if n > 3:
                xi = _shift(_shift(x0, k1, dt * a[3, 0]), k2, dt * a[3, 1])
                xi = _shift(xi, k3, dt * a[3, 2])
                f = f if c[3] == c[2] else disturbance(t + c[3] * dt, dist)
                k4 = _rhs(xi, u, f, p, act)
                out = _shift(out, k4, dt * b[3])
    x[0], x[1], x[2], x[3], x[4], x[5], x[6] = out
