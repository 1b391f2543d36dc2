"""The actuator chain between a controller and the valve: command limit, delay, spool dynamics.

The paper's valve answers its input instantly (the orifice flows of Eq. 2-4 use u itself). A
real servo valve's spool follows its input with a bandwidth of about 100 Hz, and a digital
controller applies the input it computes at sample k only at sample k + delay. In order:

    u_demand --clip to +-u_max--> u_cmd --delay d samples--> u_applied --spool--> x_v

    x_v'' = omega^2 (u_applied - x_v) - 2 zeta omega x_v',   omega = 2 pi bandwidth,
    x_v(0) = x_v'(0) = 0,

with the spool position x_v expressed in volts (the input that would hold it there), so the
orifice flows of Eq. (2)-(4), direction switch s(.) included, read x_v where they read u. The
two spool states are integrated with the plant in the same Runge-Kutta step
(:func:`loop_rhs`). ``bandwidth = inf`` (the default) is the paper's instantaneous valve:
x_v = u_applied, and the spool states stay 0.

=============  =========================================  ======
symbol         meaning                                    unit
=============  =========================================  ======
u_max          command limit                              V
bandwidth      undamped natural frequency of the spool    Hz
zeta           spool damping ratio                        1
delay          computation + transport delay              control periods
x_v, x_v'      spool position and velocity                V, V/s
=============  =========================================  ======
"""

from __future__ import annotations

import dataclasses
import math

import numba as nb
import numpy as np

from tunebench.model.plant import friction_shape, plant_rhs_given_friction

__all__ = [
    "Actuator",
    "largest_stable_bandwidth",
    "loop_rhs",
    "loop_rhs_given_friction",
    "spool_rhs",
]

MAX_DELAY = 10_000  # control periods; the delay line is a per-member buffer of this length


@dataclasses.dataclass(frozen=True)
class Actuator:
    """Command limit (V), spool bandwidth (Hz) and damping ratio, delay (control periods).

    The defaults are the paper's ideal actuator: no limit, an instant valve, no delay.
    """

    u_max: float = math.inf
    bandwidth: float = math.inf
    damping: float = 0.7
    delay: int = 0

    def __post_init__(self) -> None:
        if not self.u_max > 0.0:
            raise ValueError(f"u_max must be > 0 V, got {self.u_max!r}")
        if not self.bandwidth > 0.0:
            raise ValueError(f"bandwidth must be > 0 Hz, got {self.bandwidth!r}")
        if not (self.damping > 0.0 and math.isfinite(self.damping)):
            raise ValueError(f"damping must be > 0 and finite, got {self.damping!r}")
        if isinstance(self.delay, bool) or not 0 <= self.delay <= MAX_DELAY:
            raise ValueError(f"delay must be an integer in [0, {MAX_DELAY}], got {self.delay!r}")

    @property
    def instant(self) -> bool:
        """The paper's valve: the spool is where the input says, at once."""
        return math.isinf(self.bandwidth)

    @property
    def omega(self) -> float:
        """omega = 2 pi bandwidth, rad/s (inf for the instant valve)."""
        return 2.0 * math.pi * self.bandwidth

    def as_array(self) -> np.ndarray:
        """(u_max, omega, zeta, delay) for the compiled code; omega = 0 marks the instant valve."""
        omega = 0.0 if self.instant else self.omega
        return np.array([self.u_max, omega, self.damping, float(self.delay)])


def _stability_function(b: np.ndarray, a: np.ndarray, z: complex) -> complex:
    """R(z) of an explicit Runge-Kutta method: the growth factor of y' = lambda y, z = h lambda."""
    s = len(b)
    ones = np.ones(s)
    return complex(1.0 + z * b @ np.linalg.solve(np.eye(s) - z * a, ones))


def largest_stable_bandwidth(damping: float, dt: float, a: np.ndarray, b: np.ndarray) -> float:
    """The largest spool bandwidth (Hz) the tableau (a, b) integrates stably at step ``dt``.

    The spool is a linear system with eigenvalues omega (-zeta +- sqrt(zeta^2 - 1)); it is
    stable under the method when |R(dt lambda)| <= 1 for both. Found by a scan, then bisection
    on omega (for RK4 at zeta = 0.7 the bound is omega dt ~ 2.6).
    """
    roots = np.roots([1.0, 2.0 * damping, 1.0])  # lambda / omega

    def stable(omega: float) -> bool:
        return all(abs(_stability_function(b, a, omega * dt * r)) <= 1.0 for r in roots)

    step = 0.01 / dt
    hi = step
    while stable(hi):
        hi += step
    lo = hi - step
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo / (2.0 * math.pi)


@nb.njit(cache=True, inline="always")
def spool_rhs(xv, vv, u, omega, zeta):
    """(x_v', x_v'') of the second-order spool driven by the applied input u (V)."""
    return vv, omega * omega * (u - xv) - 2.0 * zeta * omega * vv


@nb.njit(cache=True, inline="always")
def loop_rhs(x1, x2, p1, p2, xv, vv, ps, u, f, p, omega, zeta):
    """Time derivative of the rig state (x_p, x_p', p1, p2, x_v, x_v', p_s).

    ``u`` is the applied valve input (V), ``f`` the disturbance (N), ``p`` the true plant;
    ``omega = 0`` is the instant valve (Eq. 2-4 read u, the spool states do not move); p_s is
    the supply pressure (a state where the plant has a pump and a supply volume, else constant).
    """
    sf = friction_shape(x2, p.friction_slope)
    return loop_rhs_given_friction(x1, x2, p1, p2, xv, vv, ps, u, f, p, omega, zeta, sf)


@nb.njit(cache=True, inline="always")
def loop_rhs_given_friction(
    x1, x2, p1, p2, xv, vv, ps, u, f, p, omega, zeta, sf, fast=False, machine=None
):
    """:func:`loop_rhs` with the friction shape S_f(x2) given (see plant_rhs_given_friction,
    also for ``fast`` and ``machine``). Written with selects, not branches, so that a lane loop
    over members vectorises."""
    instant = omega == 0.0
    d1, d2, d3, d4, d7 = plant_rhs_given_friction(
        x1, x2, p1, p2, ps, u if instant else xv, f, p, sf, fast, machine
    )
    d5, d6 = spool_rhs(xv, vv, u, omega, zeta)
    return d1, d2, d3, d4, 0.0 if instant else d5, 0.0 if instant else d6, d7
