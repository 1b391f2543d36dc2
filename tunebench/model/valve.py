"""The servo valve's orifices, control edge by control edge (the paper's Eq. 2-4, generalised).

A 4/3 closed-centre valve has four control edges: P->A, P->B, A->T, B->T. Edge e opens by
o_e = max(+-x_v - lap_e, 0) (P->A and B->T with +x_v, P->B and A->T with -x_v) and passes
the turbulent orifice flow

    q_e = g o_e r(dp_e),      r(dp) = sign(dp) sqrt(|dp|),

with g the flow gain per unit opening and dp_e the pressure drop across the edge. A lap is
Hopsan's ``x_pa`` ... ``x_bt``: positive = overlap (the edge opens only once |x_v| exceeds it: a
dead band), negative = underlap (open at centre: all four edges pass flow near x_v = 0), zero =
the paper's critically lapped valve, for which Eq. (2)-(4) are this law with one edge of each
chamber open at a time. Hopsan's ``Hydraulic43Valve`` is the same law (its ``f_xx`` area
fractions are 1 here; tests/test_valve.py compares the two).

Near dp = 0 the root has an infinite slope: the flow's sensitivity to the chamber pressure,
and so the pressure equation's eigenvalue beta/V dq/dp, grows without bound, which an explicit
step can resolve only with a step that shrinks with dp. ``transition`` (Pa) replaces r by

    r_t(dp) = dp / (dp^2 + dp_t^2)^(1/4),

smooth everywhere, equal to r within 1 % for |dp| > 7 dp_t and linear (laminar-like, slope
1/sqrt(dp_t)) below it: the usual regularisation of the orifice law for explicit solvers. At
``transition = 0`` (the default) r is the signed root exactly, today's numbers bit for bit.

A data sheet gives a valve as its rated flow Q_n at the rated input u_n and a rated pressure
drop dp_n, quoted per land (one control edge) or in total (both edges of a flow path in series,
P->A->B->T with no load: dp_n total = 2 dp_n per land). Then, per volt of spool opening,

    g = Q_n / (u_n sqrt(dp_n per land)).

=============  ==============================================  ================
symbol         meaning                                         unit
=============  ==============================================  ================
x_v            spool position, in the valve input's unit        V (or m)
lap_e          lap of edge e, same unit as x_v                   V (or m)
g              flow gain per unit opening                      m^3/(s V sqrt(Pa))
dp_t           transition pressure of the regularised root      Pa
Q_n, dp_n      rated flow, rated pressure drop                  m^3/s, Pa
=============  ==============================================  ================
"""

from __future__ import annotations

import math

import numba as nb

__all__ = ["EDGES", "PRESSURE_DROP_QUOTES", "edge_root", "flow_gain_from_rating", "valve_flows"]

EDGES = ("pa", "pb", "at", "bt")  # the control edges, in Hopsan's names
PRESSURE_DROP_QUOTES = ("land", "total")  # how a data sheet quotes its rated pressure drop


def flow_gain_from_rating(
    rated_flow: float, rated_pressure_drop: float, rated_input: float, quoted: str = "land"
) -> float:
    """g (m^3/(s V sqrt(Pa))) of a valve rated Q_n (m^3/s) at dp_n (Pa) and u_n (V)."""
    if quoted not in PRESSURE_DROP_QUOTES:
        raise ValueError(f"the rated pressure drop is quoted per 'land' or 'total', not {quoted!r}")
    for name, value in (("rated_flow", rated_flow), ("rated_pressure_drop", rated_pressure_drop),
                        ("rated_input", rated_input)):  # fmt: skip
        if not (value > 0.0 and math.isfinite(value)):
            raise ValueError(f"{name} must be > 0 and finite, got {value!r}")
    per_land = rated_pressure_drop if quoted == "land" else 0.5 * rated_pressure_drop
    return rated_flow / (rated_input * math.sqrt(per_land))


@nb.njit(cache=True, inline="always")
def edge_root(dp, transition):
    """r(dp) = sign(dp) sqrt(|dp|), or its regularised form r_t when ``transition`` > 0."""
    exact = math.copysign(math.sqrt(abs(dp)), dp)
    smooth = dp / math.sqrt(math.sqrt(dp * dp + transition * transition))
    return exact if transition == 0.0 else smooth


@nb.njit(cache=True, inline="always")
def valve_flows(xv, p_s, p_t, p_a, p_b, g, lap_pa, lap_pb, lap_at, lap_bt, transition):
    """The port flows (q_a, q_b, q_p, q_t) of the 4/3 valve at spool position ``xv``.

    q_a, q_b: out of the valve into chambers A and B; q_p: drawn from the supply; q_t: into
    the tank (m^3/s). ``g``: flow gain per unit opening; laps in the unit of ``xv``.
    """
    q_pa = g * max(xv - lap_pa, 0.0) * edge_root(p_s - p_a, transition)
    q_pb = g * max(-xv - lap_pb, 0.0) * edge_root(p_s - p_b, transition)
    q_at = g * max(-xv - lap_at, 0.0) * edge_root(p_a - p_t, transition)
    q_bt = g * max(xv - lap_bt, 0.0) * edge_root(p_b - p_t, transition)
    return q_pa - q_at, q_pb - q_bt, q_pa + q_pb, q_at + q_bt
