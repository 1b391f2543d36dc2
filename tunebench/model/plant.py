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
from numba import types
from numba.extending import overload

from tunebench.model import vecmath

__all__ = [
    "PLANT_DTYPE",
    "PlantParams",
    "cavitation_factor",
    "edge_flows",
    "friction_shape",
    "friction_shape_slope",
    "lane_plant",
    "load_force",
    "machine_load",
    "orifice_roots",
    "plant_rhs",
    "plant_rhs_given_friction",
    "reduced_model_drift",
    "supply_rhs",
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
    # The machine around the cylinder (docs/modelling.md, "The machine's loads"); every default
    # is the paper's plant, which has none of them. Infinite positions: no stop, no contact.
    stop_min: float = -math.inf  # x_p of the lower end stop, m
    stop_max: float = math.inf  # x_p of the upper end stop, m
    stop_stiffness: float = 1.0e8  # N/m, contact stiffness of both stops
    stop_damping: float = 0.0  # N s/m, contact damping of both stops
    contact_position: float = math.inf  # x_p where a one-sided load (a press-fit) begins, m
    contact_stiffness: float = 0.0  # N/m, its stiffness beyond the contact
    contact_preload: float = 0.0  # N, its force at first contact
    spring_stiffness: float = 0.0  # N/m, a spring to ground, relaxed at x_p = 0
    vapour_pressure: float = -math.inf  # Pa, the chamber pressures' floor (cavitation; -inf: none)
    cavitation_band: float = 1.0e5  # Pa, above the floor, over which the floor takes hold
    # The valve's control edges (docs/modelling.md, "The valve"): laps in m of spool travel
    # (Hopsan's x_pa ... x_bt; positive = overlap), the spool's stroke limit in m
    lap_pa: float = 0.0
    lap_pb: float = 0.0
    lap_at: float = 0.0
    lap_bt: float = 0.0
    spool_limit: float = math.inf
    # The supply (docs/modelling.md, "The supply"): the paper's ideal source at
    # supply_pressure, or a fixed-displacement pump with a relief valve into a supply volume
    # (hoses and accumulator), whose pressure p_s is then a state that starts at
    # supply_pressure. An infinite volume is the ideal source.
    pump_flow: float = 0.0  # Q_pump, m^3/s (displacement x speed)
    pump_leakage: float = 0.0  # C_lp, m^3/(s Pa): the pump's internal leakage, C_lp (p_s - p_r)
    relief_pressure: float = math.inf  # p_cr, Pa: the relief valve's cracking pressure
    relief_gradient: float = 1.0e-9  # G_r, m^3/(s Pa): its flow per Pa above cracking
    supply_volume: float = math.inf  # V_s, m^3
    supply_bulk_modulus: float = 1.5e8  # beta_s, Pa: of the oil and hoses in V_s
    supply_start: float = math.inf  # Pa, where p_s starts ([initial] supply_pressure; inf: at
    # supply_pressure, which is also the supply the controllers' model believes)
    # The chambers' pressure limit, Pa: above it a member has diverged. inf: the default rule,
    # p_s + (p_s - p_r) (PlantParams.pressure_bounds); a machine whose load's inertia drives the
    # chamber pressures higher (Hopsan's Position Servo peaks at 87 MPa on 20) sets it
    pressure_limit: float = math.inf

    def __post_init__(self) -> None:
        unbounded = (
            "stop_min stop_max contact_position vapour_pressure spool_limit relief_pressure "
            "supply_volume supply_start pressure_limit"
        ).split()
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if math.isnan(value) or (math.isinf(value) and field.name not in unbounded):
                raise ValueError(f"{field.name} must be finite, got {value!r}")
        positive = (
            "bulk_modulus mass valve_gain volume_1 volume_2 discharge_coefficient "
            "piston_area orifice_gradient oil_density area_ratio relief_gradient supply_volume "
            "supply_bulk_modulus"
        ).split()
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.stop_min >= self.stop_max:
            raise ValueError(f"stop_min must be < stop_max, got {self.stop_min!r}")
        if self.spool_limit <= 0.0:
            raise ValueError(f"spool_limit must be > 0, got {self.spool_limit!r}")
        for name in ("lap_pa", "lap_pb", "lap_at", "lap_bt"):
            lap = getattr(self, name)
            if math.isfinite(self.spool_limit) and abs(lap) >= self.spool_limit:
                raise ValueError(
                    f"{name} = {lap!r} m must be smaller in size than spool_limit ="
                    f" {self.spool_limit!r} m, half the spool's stroke (an overlap: the edge"
                    " would never open; an underlap: it would never close)"
                )
        if self.cavitation_band <= 0.0:
            raise ValueError(f"cavitation_band must be > 0, got {self.cavitation_band!r}")
        non_negative = (
            "viscous_damping leakage coulomb_friction friction_slope stop_stiffness stop_damping "
            "contact_stiffness contact_preload spring_stiffness"
        ).split()
        for name in non_negative:
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.supply_pressure <= self.return_pressure:
            raise ValueError("supply_pressure must exceed return_pressure")
        for name in ("pump_flow", "pump_leakage"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if math.isfinite(self.supply_start) and not (
            self.return_pressure <= self.supply_start <= self.supply_peak
        ):
            raise ValueError(
                f"supply_start must be in [return_pressure, {self.supply_peak:g}] Pa (the"
                f" supply's highest), got {self.supply_start!r}"
            )
        if self.pressure_limit <= self.supply_peak:
            raise ValueError(
                f"pressure_limit must exceed the supply's {self.supply_peak:g} Pa, got"
                f" {self.pressure_limit!r}"
            )
        if self.relief_pressure <= self.return_pressure:
            raise ValueError(
                f"relief_pressure must exceed return_pressure, got {self.relief_pressure!r}"
            )
        if self.pump_flow > 0.0 and math.isinf(self.supply_volume):
            raise ValueError(
                "pump_flow needs a supply_volume to feed (an infinite one is the ideal source)"
            )
        if self.pump_flow > 0.0 and math.isinf(self.relief_pressure):
            raise ValueError(
                "pump_flow needs a relief_pressure: a fixed-displacement pump into a closed"
                " volume has nowhere to go when the valve closes"
            )

    def __repr__(self) -> str:
        """The fields, but those of :data:`LATER_FIELDS` only where they are not their default:
        a study's identity digests its scenarios' repr, so a plant that does not use them
        keeps the identity its studies (and committed gains files) were made with."""
        shown = [
            f"{f.name}={getattr(self, f.name)!r}"
            for f in dataclasses.fields(self)
            if f.name not in LATER_FIELDS or getattr(self, f.name) != f.default
        ]
        return f"PlantParams({', '.join(shown)})"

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

    @property
    def supply_peak(self) -> float:
        """The highest pressure the supply holds, Pa: the relief valve's cracking pressure
        where it is above supply_pressure, else supply_pressure (the valid region's scale)."""
        if math.isfinite(self.relief_pressure) and math.isfinite(self.supply_volume):
            return max(self.supply_pressure, self.relief_pressure)
        return self.supply_pressure

    @property
    def pressure_bounds(self) -> tuple[float, float]:
        """(lo, hi), Pa: the chamber (and supply) pressures outside which a member has
        diverged (sim.common.divergence): [p_r - (p_s - p_r), p_s + (p_s - p_r)] with p_s the
        :attr:`supply_peak`, hi the machine's own ``pressure_limit`` where it sets one."""
        peak, ret = self.supply_peak, self.return_pressure
        hi = self.pressure_limit if math.isfinite(self.pressure_limit) else peak + (peak - ret)
        return ret - (peak - ret), hi

    def replace(self, **changes: float) -> PlantParams:
        return dataclasses.replace(self, **changes)

    def to_record(self) -> np.record:
        """Pack into one element of :data:`PLANT_DTYPE` for the compiled code."""
        rec = np.zeros((), dtype=PLANT_DTYPE)
        for name in PLANT_FIELDS:
            rec[name] = getattr(self, name)
        rec["flow_gain"] = self.flow_gain
        rec["cavitation_scale"] = 1.0 / self.cavitation_band
        for name in ("lap_pa", "lap_pb", "lap_at", "lap_bt", "spool_limit"):  # in V of input
            rec[f"{name}_input"] = getattr(self, name) / self.valve_gain
        rec["supply_stiffness"] = self.supply_bulk_modulus / self.supply_volume  # 0 if ideal
        rec["pressure_low"], rec["pressure_high"] = self.pressure_bounds
        rec["machine"] = float(self.has_machine)
        return rec[()]

    @property
    def has_machine(self) -> bool:
        """Whether the plant goes beyond the paper's: a single-rod cylinder, the machine's
        loads, cavitation or the valve's edges (any of :data:`MACHINE_FIELDS` set)."""
        unset = PlantParams()
        return any(getattr(self, name) != getattr(unset, name) for name in MACHINE_FIELDS)


PLANT_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(PlantParams))
# The fields added after the paper's plant (the single-rod cylinder, the machine's loads,
# cavitation), which PlantParams' repr shows only when set
LATER_FIELDS: tuple[str, ...] = PLANT_FIELDS[PLANT_FIELDS.index("area_ratio") :]
# The compiled code reads parameters by name from a record; flow_gain and cavitation_scale
# (1 / cavitation_band: a multiplication in the kernels, not a division) are derived once here.
# The laps and the stroke limit also in the valve input's unit (V), as the spool position is.
DERIVED_FIELDS = (
    "flow_gain", "cavitation_scale", "lap_pa_input", "lap_pb_input", "lap_at_input",
    "lap_bt_input", "spool_limit_input", "supply_stiffness", "pressure_low", "pressure_high",
    "machine",
)  # fmt: skip
# The record's order: the paper's plant and its flow gain first (N_PAPER fields: the lane
# kernel keeps them where its block rows always had them), then the rest.
N_PAPER = PLANT_FIELDS.index("area_ratio") + 1
PLANT_DTYPE = np.dtype(
    [
        (name, np.float64)
        for name in (*PLANT_FIELDS[: N_PAPER - 1], "flow_gain", *LATER_FIELDS, *DERIVED_FIELDS[1:])
    ],
    align=True,
)
# The fields plant_rhs evaluates only where one is set (the record's "machine" flag): all
# that the paper's plant does not have
MACHINE_FIELDS: tuple[str, ...] = LATER_FIELDS

# Inlined into every caller (numba IR): the lane kernel calls these per lane, and only inlined
# code takes the caller's error model and vectorises with it (see tunebench/sim/lanes.py).
_jit = nb.njit(cache=True, inline="always")
# One member's plant in the lane kernel: the same fields as a PLANT_DTYPE record, read from
# the block's structure-of-arrays; the functions below take either (they read attributes).
PlantLane = collections.namedtuple("PlantLane", PLANT_DTYPE.names)
N_PLANT = len(PLANT_DTYPE.names)


def lane_plant(soa, col, stride, col_rest):
    """Member ``col``'s plant (a PlantLane) from a flat array of PLANT_DTYPE fields with row
    stride ``stride``: field i < N_PAPER at soa[i * stride + col], the rest at
    soa[(i - N_PAPER) * stride + col_rest] (the lane kernel keeps the paper's fields where its
    block's rows always had them and the rest after its other rows; a contiguous record array
    passes col_rest = N_PAPER). Compiled code only, generated from PLANT_DTYPE: a new field
    needs nothing here."""
    raise NotImplementedError("compiled code only (tunebench.sim)")


@overload(lane_plant, inline="always")
def _lane_plant(soa, col, stride, col_rest):
    rows = [f"soa[{i} * stride + col]" for i in range(N_PAPER)]
    rows += [f"soa[{i} * stride + col_rest]" for i in range(N_PLANT - N_PAPER)]
    namespace = {"PlantLane": PlantLane}
    source = f"def lane(soa, col, stride, col_rest):\n    return PlantLane({', '.join(rows)})"
    exec(source, namespace)
    return namespace["lane"]


@_jit
def load_force(p1, p2, p):
    """x3 = A1 p1 - A2 p2, N: the hydraulic force on the piston (Eq. 5's state, the paper's
    A (p1 - p2)). Written A1 (p1 - p2) + (A1 - A2) p2, which is the paper's product bit for bit
    when A2 = A1."""
    a = p.piston_area
    return a * (p1 - p2) + (a - a * p.area_ratio) * p2


@_jit
def machine_load(x1, x2, p):
    """The machine's own forces on the piston, N, positive along +x_p (docs/modelling.md, "The
    machine's loads"): the end stops, a one-sided contact load, a spring to ground.

    An end stop is a spring-damper that pushes only: beyond stop_max it pushes back with
    max(k d + c x2, 0), d the penetration (never pulling the piston back in as it leaves),
    and likewise below stop_min. The contact load (a press-fit's) is
    k_c (x_p - x_c) + F_0 beyond x_c, nothing before it. Each term is a select, an exact zero
    where it does not act: the paper's plant, with none of them, gets 0.
    """
    over = x1 - p.stop_max
    under = p.stop_min - x1
    upper = -max(p.stop_stiffness * over + p.stop_damping * x2, 0.0) if over > 0.0 else 0.0
    lower = max(p.stop_stiffness * under - p.stop_damping * x2, 0.0) if under > 0.0 else 0.0
    depth = x1 - p.contact_position
    contact = -(p.contact_stiffness * depth + p.contact_preload) if depth > 0.0 else 0.0
    return (upper + lower) + contact - p.spring_stiffness * x1


@_jit
def cavitation_factor(pressure, p):
    """s in [0, 1], scaling a chamber's outflow as its pressure nears the vapour pressure p_v
    (docs/modelling.md, "Cavitation"): s = 3 z^2 - 2 z^3 with z = (p - p_v) / band clipped to
    [0, 1], so 1 a band above p_v and beyond, 0 at p_v, smooth in between: the pressure
    approaches p_v and never crosses it. Exactly 1 for p_v = -inf (no cavitation)."""
    z = (pressure - p.vapour_pressure) * p.cavitation_scale
    z = max(z, 0.0)
    return z * z * (3.0 - 2.0 * z) if z < 1.0 else 1.0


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
def edge_flows(u, p1, p2, ps, p):
    """(q_pa, q_at, q_bt, q_pb): the flows through the valve's four control edges, m^3/s,
    each positive along its name (P->A, A->T, B->T, P->B), at spool position ``u`` (V) and
    supply pressure ``ps``: Eq. (2)-(4) edge by edge (tunebench/model/valve.py has the law),
    after the spool's stroke limit and each edge's lap (negative: an underlap, open at
    centre). With zero laps and no limit one edge of each chamber is open, by |u|: the
    paper's valve, whose flows these are bit for bit (q1 = q_pa - q_at, the closed edge's
    term an exact zero)."""
    v = min(max(u, -p.spool_limit_input), p.spool_limit_input)
    g = p.flow_gain
    q_pa = g * _signed_sqrt(ps - p1) * max(v - p.lap_pa_input, 0.0)
    q_at = g * _signed_sqrt(p1 - p.return_pressure) * max(-v - p.lap_at_input, 0.0)
    q_bt = g * _signed_sqrt(p2 - p.return_pressure) * max(v - p.lap_bt_input, 0.0)
    q_pb = g * _signed_sqrt(ps - p2) * max(-v - p.lap_pb_input, 0.0)
    return q_pa, q_at, q_bt, q_pb


@_jit
def supply_rhs(ps, q_valve, p):
    """dp_s/dt of the supply volume, Pa/s (docs/modelling.md, "The supply"):

        V_s / beta_s dp_s/dt = Q_pump - C_lp (p_s - p_r) - G_r max(p_s - p_cr, 0) - q_valve,

    ``q_valve`` the flow the valve draws from P. Exactly 0 for the ideal source (V_s = inf:
    supply_stiffness beta_s / V_s = 0)."""
    relief = p.relief_gradient * max(ps - p.relief_pressure, 0.0)
    pump = p.pump_flow - p.pump_leakage * (ps - p.return_pressure)
    return p.supply_stiffness * (pump - relief - q_valve)


@_jit
def plant_rhs(x1, x2, p1, p2, u, f, p):
    """Eq. (1) with the valve flows of Eq. (2)-(4): time derivative of (x1, x2, p1, p2) at
    the supply pressure ``p.supply_pressure``.

    ``u`` is the valve input in V, ``f`` the external disturbance in N at this instant.
    """
    sf = friction_shape(x2, p.friction_slope)
    d = plant_rhs_given_friction(x1, x2, p1, p2, p.supply_pressure, u, f, p, sf)
    return d[0], d[1], d[2], d[3]


def plant_rhs_given_friction(x1, x2, p1, p2, ps, u, f, p, sf, fast=False, machine=None):
    """:func:`plant_rhs` with the supply pressure ``ps`` (Pa) a state and the friction shape
    S_f(x2) given (the lane kernel evaluates the arctangent in a loop of its own, so that the
    rest vectorises): (x1', x2', p1', p2', p_s').

    ``fast``: the three divisions (by m, V1, V2) as one, 1 / (m V1 V2), and products (the
    lane kernel's fast mode: a division costs a vector lane ten multiplications).
    ``machine``: what to evaluate of what the paper's plant does not have (the single-rod
    terms, the machine's loads, cavitation, the valve's edges, the supply). Omitted: at run
    time, where the plant has any (its ``machine`` flag, :attr:`PlantParams.has_machine`); the
    lane kernel passes its block's sim.lanes.MACHINE_ON or MACHINE_OFF, and is compiled with
    that code or without it (without, the paper's arithmetic and nothing else, also for the
    compiler: its compile time is the paper plant's; p_s' is then 0). Unset, they give the
    paper's numbers bit for bit. Compiled code only.
    """
    raise NotImplementedError("compiled code only (tunebench.sim)")


@overload(plant_rhs_given_friction, inline="always")
def _plant_rhs_given_friction(x1, x2, p1, p2, ps, u, f, p, sf, fast=False, machine=None):
    if isinstance(machine, types.BaseTuple):  # the lane kernel's compile-time choice
        body = _beyond_paper_rhs if len(machine.types) else _paper_rhs
    else:
        body = _either_rhs

    def rhs(x1, x2, p1, p2, ps, u, f, p, sf, fast=False, machine=None):
        return body(x1, x2, p1, p2, ps, u, f, p, sf, fast)

    return rhs


@_jit
def _either_rhs(x1, x2, p1, p2, ps, u, f, p, sf, fast):
    if p.machine != 0.0:
        return _beyond_paper_rhs(x1, x2, p1, p2, ps, u, f, p, sf, fast)
    return _paper_rhs(x1, x2, p1, p2, ps, u, f, p, sf, fast)


@_jit
def _paper_rhs(x1, x2, p1, p2, ps, u, f, p, sf, fast):
    """Eq. (1)-(4): the paper's plant, and only it (its supply is p.supply_pressure)."""
    r11, r22 = orifice_roots(u >= 0.0, p1, p2, p)
    q1 = p.flow_gain * r11 * u  # Eq. (4)
    q2 = p.flow_gain * r22 * u
    a = p.piston_area
    v1 = p.volume_1 + a * x1
    v2 = p.volume_2 - a * x1
    dp = p1 - p2
    leak = p.leakage * dp
    force = a * dp - p.viscous_damping * x2 - p.coulomb_friction * sf - f
    flow1 = -a * x2 - leak + q1
    flow2 = a * x2 + leak - q2
    d1, d2, d3, d4 = _derivatives(x2, v1, v2, force, flow1, flow2, p, fast)
    return d1, d2, d3, d4, 0.0


@_jit
def _beyond_paper_rhs(x1, x2, p1, p2, ps, u, f, p, sf, fast):
    """Eq. (1)-(4) with a single-rod cylinder, the valve's edges, the machine's loads,
    cavitation and the supply (docs/modelling.md); the paper's numbers bit for bit where none
    is set."""
    q_pa, q_at, q_bt, q_pb = edge_flows(u, p1, p2, ps, p)
    q1 = q_pa - q_at  # Eq. (4) edge by edge: into chamber 1
    q2 = q_bt - q_pb  # out of chamber 2
    a1 = p.piston_area
    a2 = a1 * p.area_ratio
    v1 = p.volume_1 + a1 * x1
    v2 = p.volume_2 - a2 * x1
    dp = p1 - p2
    leak = p.leakage * dp
    force = load_force(p1, p2, p) - p.viscous_damping * x2 - p.coulomb_friction * sf - f
    force = force + machine_load(x1, x2, p)
    flow1 = -a1 * x2 - leak + q1
    flow2 = a2 * x2 + leak - q2
    # cavitation: a chamber's pressure cannot fall below the vapour pressure
    flow1 = flow1 * cavitation_factor(p1, p) if flow1 < 0.0 else flow1
    flow2 = flow2 * cavitation_factor(p2, p) if flow2 < 0.0 else flow2
    d1, d2, d3, d4 = _derivatives(x2, v1, v2, force, flow1, flow2, p, fast)
    return d1, d2, d3, d4, supply_rhs(ps, q_pa + q_pb, p)


@_jit
def _derivatives(x2, v1, v2, force, flow1, flow2, p, fast):
    """(x1', x2', p1', p2') from the force on the load and the chambers' net inflows."""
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
