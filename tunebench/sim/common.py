"""What both kernels share: the packed per-member arrays, the rig state, the trace columns and
why a member stopped (the scalar kernel, :mod:`tunebench.sim.scalar`, and the lane kernel,
:mod:`tunebench.sim.lanes`, write the same numbers into the same places).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

__all__ = [
    "ABORTED",
    "DIVERGENCE_REASONS",
    "N_BASE_TRACE",
    "STATE_SIZE",
    "TRACE_COLUMNS",
    "TRACE_SUPPLY",
    "Packed",
    "divergence",
    "valid_region",
]

# x_p, x_p', p1, p2 (Eq. 1), the spool x_v, x_v' (model/actuator.py), the supply pressure p_s
STATE_SIZE = 7
TRACE_COLUMNS: tuple[str, ...] = (
    "t",
    "x_d",
    "x_p",
    "e",
    "u",
    "f",
    "p1",
    "p2",
    "u_demand",
    "u_applied",
    "x_v",
    "v_measured",
    "theta_hat_1",
    "theta_hat_2",
    "theta_hat_3",
    "theta_hat_4",
    "p_s",
)
N_BASE_TRACE = 12  # the columns before the controller's traced state (theta_hat_*)
TRACE_SUPPLY = N_BASE_TRACE + 4  # the supply pressure's column, after them
# Why a member stopped (column "diverged_reason" of the metrics table), by code.
DIVERGENCE_REASONS = (
    "-",
    "state not finite",
    "chamber pressure out of range",
    "piston left the cylinder",
)
NOT_FINITE, PRESSURE, STROKE = 1, 2, 3
ABORTED = 4  # stopped early by an Abort (sim.batch): not a divergence


class Packed(NamedTuple):
    """The per-member arrays of a batch (row i: member i), as ``simulate_batch`` packs them
    (batch.pack) for the kernels. Read, never written: what a kernel carries from one chunk
    of steps to the next is its own."""

    cid: np.ndarray  # (batch,) int64: the controller's id (controllers.REGISTRY)
    gains: np.ndarray  # (batch, widest gain vector): Controller.pack, zero-padded
    cstate: np.ndarray  # (batch, largest state): the controller's initial state
    traced: np.ndarray  # (batch,) int64: leading controller states recorded in the trace
    plant: np.ndarray  # (batch,) PLANT_DTYPE: the true plant
    model: np.ndarray  # (batch,) PLANT_DTYPE: the controller's believed plant
    x0: np.ndarray  # (batch, STATE_SIZE): the initial rig state
    ref: np.ndarray  # (batch, 4): the reference: a, w, r of the sine, and its table or -1
    ref_table: np.ndarray  # (tables, rows, 4): tabulated references (shared, not per member)
    dist: np.ndarray  # (batch, disturbances, 5): signals.disturbance_table
    dt: np.ndarray  # (batch,): the control period, s
    n_steps: np.ndarray  # (batch,) int64
    act: np.ndarray  # (batch, 4): u_max, omega, zeta, delay (actuator.Actuator.as_array)
    sensor: np.ndarray  # (batch, sensors.N_SLOTS): the sensor row
    seeds: np.ndarray  # (batch, 3) uint64: the noise streams: position, p1, p2
    observer: np.ndarray  # (batch, observer.N_OBS): the velocity observer's row (or zeros)

    def take(self, index: np.ndarray) -> Packed:
        """The members ``index`` (indices or a mask), as a Packed of their own (the tables
        of references, which members point into, whole)."""
        fields = zip(self._fields, self, strict=True)
        return Packed(*(a if name == "ref_table" else a[index] for name, a in fields))

    @property
    def n_delay(self) -> int:
        """Slots of a delay line: the longest delay, at least one."""
        return max(1, int(self.act[:, 3].max()))


def valid_region(low, high, volume_1, volume_2, area_1, area_2):
    """(lo, hi, x_lo, x_hi) of a plant (floats, or arrays of the members'): the chamber
    pressures in [lo, hi] (the record's pressure_low, pressure_high:
    PlantParams.pressure_bounds), the piston in (x_lo, x_hi) = (-V01 / A1, V02 / A2), where a
    chamber volume is > 0."""
    return low, high, -volume_1 / area_1, volume_2 / area_2


valid_region_compiled = nb.njit(cache=True, inline="always")(valid_region)


@nb.njit(cache=True, inline="always")
def divergence(x0, x1, x2, x3, x4, x5, x6, u, lo, hi, x_lo, x_hi):
    """0 while a member (state x0..x6 after the step, command u) is in the plant's valid
    region, else the first reason that holds: not finite, a chamber or the supply pressure
    outside [lo, hi], the piston outside (x_lo, x_hi). Selects, not branches: the lane
    kernel's loops over members vectorise with it (its paper kernel, with no supply state,
    passes p1 for x6: a test it makes anyway)."""
    finite = (
        math.isfinite(x0)
        & math.isfinite(x1)
        & math.isfinite(x2)
        & math.isfinite(x3)
        & math.isfinite(x4)
        & math.isfinite(x5)
        & math.isfinite(x6)
        & math.isfinite(u)
    )
    pressure = (lo <= x2) & (x2 <= hi) & (lo <= x3) & (x3 <= hi) & (lo <= x6) & (x6 <= hi)
    stroke = (x_lo < x0) & (x0 < x_hi)
    return (
        0
        if finite & pressure & stroke
        else (NOT_FINITE if not finite else (PRESSURE if not pressure else STROKE))
    )
