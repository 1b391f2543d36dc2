"""The ESSVSC plant: a servo valve driving a cylinder with an inertial load.

The paper's cylinder is symmetrical (A1 = A2 = A). A single-rod (differential) cylinder is the
same equations with A2 = alpha A1 on the rod side (``area_ratio`` alpha, default 1: the
paper's), written so that alpha = 1 gives the symmetric expressions bit for bit
(docs/modelling.md, "The single-rod cylinder").

Every equation of the plant lives here, once, as a pure compiled function of
``(state, input, params)``. The simulator integrates :func:`plant_rhs`; the model-based
controllers (ABCA, BSMCA) evaluate :func:`reduced_model_drift` and :func:`valve_input_gain`
with their own *believed* parameters, so model mismatch is a matter of passing other data.

Reference: H. Chen, "Adaptive backstepping control for electro-hydraulic servo system in
extension sleeve press-fitting process of bearing pressing machine", Eq. (1)-(5), Table 1.

=========  ===========================================  =============
symbol     meaning                                      SI unit
=========  ===========================================  =============
x1 = x_p   piston displacement                          m
x2         piston velocity                              m/s
p1, p2     chamber pressures (states x3, x4 of Eq. 1)   Pa
u          servo-valve input                            V
f          external disturbance + unmodelled dynamics   N
p_s, p_r   supply and return pressure                   Pa
beta_e     oil bulk modulus                             Pa
m          load mass                                    kg
B          viscous damping                              N s/m
A_f        Coulomb friction amplitude                   N
S_f        Coulomb friction shape, (2/pi) atan(c x2)    1
V01, V02   chamber volumes at x_p = 0                   m^3
A = A1     piston area, chamber 1 (cap side)               m^2
alpha      A2 / A1, A2 the annulus area of chamber 2    1
C_t        cylinder leakage coefficient                 m^5/(N s)
C_d        orifice discharge coefficient                1
K_i        valve gain (spool stroke per volt)           m/V
omega      orifice area gradient                        m
rho        oil density                                  kg/m^3
g          sqrt(2/rho) C_d omega K_i                    m^3/(s V sqrt(Pa))
=========  ===========================================  =============

Departures from the printed paper (each argued in docs/modelling.md):

- ``valve_gain`` defaults to 4e-5 m/V, not Table 1's 4e-8 m/V (printed value is off by 10^3);
- ``oil_density`` is not in the paper; 850 kg/m^3;
- the friction shape is the smooth sign of *velocity*, S_f = (2/pi) atan(c x2), c = 1000 s/m,
  not the printed 2 atan(1000 x^2 / pi);
- a negative pressure drop across an orifice reverses its flow: the square roots of Eq. (2)
  are taken as signed roots, sign(dp) sqrt(|dp|), instead of producing NaN.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import numba as nb
import numpy as np

from tunebench.model import vecmath

__all__ = [
    "PLANT_DTYPE",
    "PlantParams",
    "friction_shape",
    "friction_shape_slope",
    "lane_plant",
    "load_force",
    "orifice_roots",
    "plant_rhs",
    "plant_rhs_given_friction",
    "reduced_model_drift",
    "valve_input_gain",
]


@dataclasses.dataclass(frozen=True)
class PlantParams:
    """Physical parameters of the ESSVSC, SI units; defaults are Table 1 of the paper."""

    supply_pressure: float = 6.0e6  # p_s, Pa
    return_pressure: float = 0.0  # p_r, Pa
    bulk_modulus: float = 1.5e8  # beta_e, Pa
    mass: float = 80.0  # m, kg
    viscous_damping: float = 80.0  # B, N s/m
    valve_gain: float = 4.0e-5  # K_i, m/V (Table 1 prints 4e-8; docs/modelling.md)
    volume_1: float = 2.0e-3  # V01, m^3
    volume_2: float = 2.0e-3  # V02, m^3
    leakage: float = 9.0e-12  # C_t, m^5/(N s)
    discharge_coefficient: float = 0.6  # C_d
    piston_area: float = 2.0e-4  # A = A1, m^2 (chamber 1, the cap side)
    orifice_gradient: float = 0.025  # omega, m
    oil_density: float = 850.0  # rho, kg/m^3 (not in the paper)
    coulomb_friction: float = 10.0  # A_f, N
    friction_slope: float = 1000.0  # c in S_f = (2/pi) atan(c x2), s/m
    area_ratio: float = 1.0  # alpha = A2 / A1 (chamber 2, the rod side); 1 = symmetrical

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not math.isfinite(value):
                raise ValueError(f"{field.name} must be finite, got {value!r}")
        positive = (
            "bulk_modulus mass valve_gain volume_1 volume_2 discharge_coefficient "
            "piston_area orifice_gradient oil_density area_ratio"
        ).split()
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("viscous_damping", "leakage", "coulomb_friction", "friction_slope"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.supply_pressure <= self.return_pressure:
            raise ValueError("supply_pressure must exceed return_pressure")

    @property
    def flow_gain(self) -> float:
        """g = sqrt(2/rho) C_d omega K_i of Eq. (4), m^3/(s V sqrt(Pa))."""
        return (
            math.sqrt(2.0 / self.oil_density)
            * self.discharge_coefficient
            * (self.orifice_gradient * self.valve_gain)
        )

    @property
    def annulus_area(self) -> float:
        """A2 = alpha A1, m^2: the piston area of chamber 2 (the rod side)."""
        return self.piston_area * self.area_ratio

    def rest_pressures(self) -> tuple[float, float]:
        """(p1, p2) at rest with no load: A1 p1 = A2 p2 and p1 + p2 = p_s, so p_s / 2 each for
        the symmetrical cylinder, exactly (the scenario's default; the return pressure is left
        out of the sum, as that default always did)."""
        alpha = self.area_ratio
        p_s = self.supply_pressure
        return p_s * (alpha / (1.0 + alpha)), p_s * (1.0 / (1.0 + alpha))

    def replace(self, **changes: float) -> PlantParams:
        return dataclasses.replace(self, **changes)

    def to_record(self) -> np.record:
        """Pack into one element of :data:`PLANT_DTYPE` for the compiled code."""
        rec = np.zeros((), dtype=PLANT_DTYPE)
        for name in PLANT_FIELDS:
            rec[name] = getattr(self, name)
        rec["flow_gain"] = self.flow_gain
        return rec[()]


PLANT_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(PlantParams))
# The compiled code reads parameters by name from a record; flow_gain is derived once here.
PLANT_DTYPE = np.dtype([(name, np.float64) for name in (*PLANT_FIELDS, "flow_gain")], align=True)

# Inlined into every caller (numba IR): the lane kernel calls these per lane, and only inlined
# code takes the caller's error model and vectorises with it (see tunebench/sim/lanes.py).
_jit = nb.njit(cache=True, inline="always")
# One member's plant in the lane kernel: the same fields as a PLANT_DTYPE record, read from
# the block's structure-of-arrays; the functions below take either (they read attributes).
PlantLane = collections.namedtuple("PlantLane", PLANT_DTYPE.names)
N_PLANT = len(PLANT_DTYPE.names)
assert N_PLANT == 17, "lane_plant lists the fields one by one"


@_jit
def lane_plant(soa, col, stride):
    """Member ``col``'s plant from a flat (N_PLANT x stride) array of PLANT_DTYPE fields."""
    return PlantLane(
        soa[0 * stride + col],
        soa[1 * stride + col],
        soa[2 * stride + col],
        soa[3 * stride + col],
        soa[4 * stride + col],
        soa[5 * stride + col],
        soa[6 * stride + col],
        soa[7 * stride + col],
        soa[8 * stride + col],
        soa[9 * stride + col],
        soa[10 * stride + col],
        soa[11 * stride + col],
        soa[12 * stride + col],
        soa[13 * stride + col],
        soa[14 * stride + col],
        soa[15 * stride + col],
        soa[16 * stride + col],
    )


@_jit
def load_force(p1, p2, p):
    """x3 = A1 p1 - A2 p2, N: the hydraulic force on the piston (Eq. 5's state, the paper's
    A (p1 - p2)). Written A1 (p1 - p2) + (A1 - A2) p2, which is the paper's product bit for bit
    when A2 = A1."""
    a = p.piston_area
    return a * (p1 - p2) + (a - a * p.area_ratio) * p2


@_jit
def friction_shape(x2, slope, fast=False):
    """S_f = (2/pi) atan(c x2): smooth sign of velocity (paper Eq. 1, Sec. 5).

    ``fast``: with :func:`tunebench.model.vecmath.atan` (<= 2 ulp, no libm call: it vectorises)
    instead of libm's; the lane kernel's fast mode.
    """
    cx = slope * x2
    return (2.0 / math.pi) * (vecmath.atan(cx) if fast else math.atan(cx))


@_jit
def friction_shape_slope(x2, slope):
    """dS_f/dx2, 1/(m/s); used by the controllers' analytic derivatives."""
    cx = slope * x2
    return (2.0 / math.pi) * slope / (1.0 + cx * cx)


@_jit
def _signed_sqrt(dp):
    # Flow through an orifice reverses with its pressure drop: sign(dp) sqrt(|dp|).
    return math.copysign(math.sqrt(abs(dp)), dp)


@_jit
def orifice_roots(u_positive, p1, p2, p):
    """R11, R22 of Eq. (4) with s(u) of Eq. (3), in sqrt(Pa).

    ``u_positive`` is s(u): True connects chamber 1 to supply and chamber 2 to return.
    """
    # pick the pressure drops, then take two roots: a select, not a branch, in the lane kernel
    d1 = p.supply_pressure - p1 if u_positive else p1 - p.return_pressure
    d2 = p2 - p.return_pressure if u_positive else p.supply_pressure - p2
    return _signed_sqrt(d1), _signed_sqrt(d2)


@_jit
def plant_rhs(x1, x2, p1, p2, u, f, p):
    """Eq. (1) with the valve flows of Eq. (2)-(4): time derivative of (x1, x2, p1, p2).

    ``u`` is the valve input in V, ``f`` the external disturbance in N at this instant.
    """
    return plant_rhs_given_friction(x1, x2, p1, p2, u, f, p, friction_shape(x2, p.friction_slope))


@_jit
def plant_rhs_given_friction(x1, x2, p1, p2, u, f, p, sf, fast=False):
    """:func:`plant_rhs` with the friction shape S_f(x2) given: the lane kernel evaluates
    the arctangent in a loop of its own, so that the rest vectorises.

    ``fast``: the three divisions (by m, V1, V2) as one, 1 / (m V1 V2), and products (the
    lane kernel's fast mode: a division costs a vector lane ten multiplications).
    """
    r11, r22 = orifice_roots(u >= 0.0, p1, p2, p)
    q1 = p.flow_gain * r11 * u  # Eq. (4)
    q2 = p.flow_gain * r22 * u
    a1 = p.piston_area
    a2 = a1 * p.area_ratio
    v1 = p.volume_1 + a1 * x1
    v2 = p.volume_2 - a2 * x1
    dp = p1 - p2
    leak = p.leakage * dp
    force = load_force(p1, p2, p) - p.viscous_damping * x2 - p.coulomb_friction * sf - f
    flow1 = -a1 * x2 - leak + q1
    flow2 = a2 * x2 + leak - q2
    if fast:
        inv = 1.0 / (p.mass * v1 * v2)
        return (
            x2,
            force * (v1 * v2 * inv),
            p.bulk_modulus * (p.mass * v2 * inv) * flow1,
            p.bulk_modulus * (p.mass * v1 * inv) * flow2,
        )
    return x2, force / p.mass, p.bulk_modulus / v1 * flow1, p.bulk_modulus / v2 * flow2


@_jit
def reduced_model_drift(x1, x2, p1, p2, p, fast=False):
    """f_c and f_u of the reduced model Eq. (5), with x3 = A1 p1 - A2 p2 the load force.

    x3' = g3 u - f_c - C_t f_u, with (docs/modelling.md, "The single-rod cylinder")

        f_c = beta x2 (A1^2 / V1 + A2^2 / V2),   f_u = beta (p1 - p2) (A1 / V1 + A2 / V2),

    the paper's A^2 (1/V1 + 1/V2) and A (1/V1 + 1/V2) when A2 = A1. Returns (f_c in N/s, f_u
    in N/(s m^5/(N s))). ``fast``: 1/V1 and 1/V2 from the one division 1 / (V1 V2) (the lane
    kernel's fast mode; the same expression in :func:`valve_input_gain`, so the compiler
    divides once for both); the single-rod terms are added to the symmetric ones, so that
    they vanish exactly when A2 = A1.
    """
    a = p.piston_area
    a2 = a * p.area_ratio
    v1 = p.volume_1 + a * x1
    v2 = p.volume_2 - a2 * x1
    if fast:
        inv = 1.0 / (v1 * v2)
        s = (v1 + v2) * inv  # 1/V1 + 1/V2
        w2 = v1 * inv  # 1/V2
        fc = (a * a * s + (a2 * a2 - a * a) * w2) * p.bulk_modulus * x2
        return fc, (a * s + (a2 - a) * w2) * (p1 - p2) * p.bulk_modulus
    fc = (a * a / v1 + a2 * a2 / v2) * p.bulk_modulus * x2
    fu = (a / v1 + a2 / v2) * (p1 - p2) * p.bulk_modulus
    return fc, fu


@_jit
def valve_input_gain(u_positive, x1, p1, p2, p, fast=False):
    """g3 of Eq. (5), N/(s V): how fast the valve input moves the load force,
    g3 = beta g (A1 R11 / V1 + A2 R22 / V2) (the paper's A when A2 = A1).

    A controller inverts g3, so it uses the orifice roots clipped at zero: a valve cannot push
    flow against a reversed pressure drop. The floor keeps the inversion finite when a
    chamber pressure leaves [p_r, p_s]; inside that range it is never active. ``fast``: as in
    :func:`reduced_model_drift`.
    """
    a = p.piston_area
    a2 = a * p.area_ratio
    v1 = p.volume_1 + a * x1
    v2 = p.volume_2 - a2 * x1
    d1 = p.supply_pressure - p1 if u_positive else p1 - p.return_pressure
    d2 = p2 - p.return_pressure if u_positive else p.supply_pressure - p2
    # the builtins, not vecmath.fmax (see its note): where a select would let another loop
    # vectorise, its 16-lane code may fuse multiply-adds its one-lane code does not, and
    # fast mode's member i would no longer be its single run bit for bit. Used only where
    # that was measured to hold (tests/test_lanes.py)
    r11 = math.sqrt(max(d1, 0.0))
    r22 = math.sqrt(max(d2, 0.0))
    if fast:
        inv = 1.0 / (v1 * v2)
        g3 = (a * (r11 * v2 + r22 * v1) + (a2 - a) * r22 * v1) * inv * p.flow_gain * p.bulk_modulus
    else:
        g3 = (a * r11 / v1 + a2 * r22 / v2) * p.flow_gain * p.bulk_modulus
    floor = (
        1e-3
        * (a / p.volume_1)
        * p.flow_gain
        * p.bulk_modulus
        * math.sqrt(p.supply_pressure - p.return_pressure)
    )
    return max(g3, floor)
