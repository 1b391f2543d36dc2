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

from tunebench.plant import plant_rhs
from tunebench.signals import disturbance

__all__ = ["EULER", "HEUN", "RK4", "TABLEAUS", "Tableau", "rk_step"]


@dataclasses.dataclass(frozen=True)
class Tableau:
    """Butcher tableau (a strictly lower triangular, b weights, c nodes) and its order."""

    name: str
    order: int
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray

    @property
    def stages(self) -> int:
        return len(self.b)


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
def rk_step(t, x, u, dt, a, b, c, k, dist, p):
    """Advance the plant state ``x`` (4,) in place by one step of the tableau (a, b, c).

    ``k`` is a (stages, 4) work array, ``dist`` the disturbance table, ``p`` the true plant.
    """
    for i in range(b.shape[0]):
        x1 = x[0]
        x2 = x[1]
        x3 = x[2]
        x4 = x[3]
        for j in range(i):
            h = dt * a[i, j]
            if h != 0.0:
                x1 += h * k[j, 0]
                x2 += h * k[j, 1]
                x3 += h * k[j, 2]
                x4 += h * k[j, 3]
        ti = t + c[i] * dt
        k[i, 0], k[i, 1], k[i, 2], k[i, 3] = plant_rhs(x1, x2, x3, x4, u, disturbance(ti, dist), p)
    for i in range(b.shape[0]):
        h = dt * b[i]
        x[0] += h * k[i, 0]
        x[1] += h * k[i, 1]
        x[2] += h * k[i, 2]
        x[3] += h * k[i, 3]
