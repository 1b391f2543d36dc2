"""The reproduction report's judgments: our measurements against the paper's numbers.

Read from a :class:`~tunebench.reports.measurements.Reproduction`: whether a magnitude is
reproduced (ours/paper inside :data:`REPRODUCED`), how far a variant moves a controller's error
from our baseline (:func:`effect` and the functions after it), which variants keep the paper's
ranking (:func:`ranking`), and the paper's claims, supported or not (:func:`claims`). Judged
when the report is rendered, from the measurements as they are (a test may change them); the
words are :mod:`tunebench.reports.reproduction`'s, but for a claim's evidence.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from tunebench.controllers import PAPER_CONTROLLERS
from tunebench.reports import paper
from tunebench.reports.formats import percent, sci, sig
from tunebench.reports.measurements import WINDOW_START, Reproduction, variant_title

__all__ = [
    "NAMES",
    "REPRODUCED",
    "Claim",
    "claims",
    "closest_variant",
    "effect",
    "fell",
    "insensitive_variants",
    "largest_variant",
    "paper_between",
    "paper_max_abs",
    "ranking",
    "ratio_to_paper",
    "reduction",
    "reproduced",
    "small_effects",
    "tracking_lost",
    "variant_row",
]

REPRODUCED = (0.9, 1.1)  # ours/paper inside this range: the magnitude is reproduced
HEADLINE_TOLERANCE = 0.01  # a stated percentage is supported within 1 percentage point
NAMES = {"abca": "ABCA", "bsmca": "BSMCA", "pid": "PID"}  # as the paper writes them


def reproduced(ratio: float) -> bool:
    return REPRODUCED[0] <= ratio <= REPRODUCED[1]


def paper_max_abs(controller: str) -> float:
    row = paper.PAPER_TABLE2[controller]
    return max(abs(row["max"]), abs(row["min"]))


def reduction(best: float, other: float) -> float:
    """How far ``best`` lies below ``other``, as a fraction of ``other``: 1 - best/other."""
    return 1.0 - best / other


def variant_row(rep: Reproduction, key: str, controller: str) -> pd.Series | None:
    rows = rep.variants[
        (rep.variants["variant"] == key) & (rep.variants["controller"] == controller)
    ]
    return None if rows.empty else rows.iloc[0]


def effect(rep: Reproduction, key: str, c: str, metric: str = "max_abs") -> float | None:
    """Relative change of ``metric`` from the baseline under variant ``key``."""
    r = variant_row(rep, key, c)
    if r is None or r["diverged"]:
        return None
    return r[metric] / rep.ours.loc[c, metric] - 1.0


def closest_variant(rep: Reproduction, c: str) -> tuple[str, float]:
    """The variant whose max |e| comes nearest the paper's (in log ratio)."""
    rows = rep.variants[(rep.variants["controller"] == c) & ~rep.variants["diverged"]]
    ratios = rows["max_abs"].to_numpy() / paper_max_abs(c)
    i = int(np.argmin(np.abs(np.log(ratios))))
    return str(rows["variant"].iloc[i]), float(ratios[i])


def insensitive_variants(rep: Reproduction, c: str, below: float = 0.01) -> list[str]:
    keys = []
    for key in dict.fromkeys(rep.variants["variant"]):
        if key == "baseline":
            continue
        change = effect(rep, key, c)
        if change is not None and abs(change) < below:
            keys.append(key)
    return keys


def largest_variant(rep: Reproduction, c: str, exclude: Sequence[str] = ()) -> str | None:
    """The variant that moves ``c``'s max |e| the most (in log ratio)."""
    best, size = None, 0.0
    for key in dict.fromkeys(rep.variants["variant"]):
        change = effect(rep, key, c)
        if key in exclude or change is None or change <= -1.0:
            continue
        if abs(math.log1p(change)) > size:
            best, size = key, abs(math.log1p(change))
    return best


def small_effects(rep: Reproduction, c: str, *keys: str, below: float = 0.05) -> bool:
    """Every variant in ``keys`` moves max |e| by less than ``below`` (relative)."""
    changes = [effect(rep, k, c) for k in keys]
    return all(x is not None and abs(x) < below for x in changes)


def fell(rep: Reproduction, key: str, c: str, by: float) -> bool:
    """Variant ``key`` lowers ``c``'s max |e| by more than ``by`` (relative)."""
    change = effect(rep, key, c)
    return change is not None and change < -by


def ratio_to_paper(rep: Reproduction, c: str, metric: str = "max_abs") -> float:
    """Our ``metric`` over the paper's (max |e|: the larger of |Max| and |Min| in Table 2)."""
    theirs = paper_max_abs(c) if metric == "max_abs" else paper.PAPER_TABLE2[c][metric]
    return rep.ours.loc[c, metric] / theirs


def tracking_lost(rep: Reproduction, key: str, c: str) -> bool:
    """Under variant ``key``, ``c``'s max |e| is about the reference's amplitude (> 90 %)."""
    r = variant_row(rep, key, c)
    return r is not None and r["max_abs"] > 0.9 * rep.scenario.reference.amplitude


def paper_between(rep: Reproduction, key: str, c: str) -> bool:
    """The paper's max |e| of ``c`` lies between our baseline's and variant ``key``'s."""
    r = variant_row(rep, key, c)
    ours = rep.ours.loc[c, "max_abs"]
    return (
        r is not None
        and not r["diverged"]
        and min(r["max_abs"], ours) < paper_max_abs(c) < max(r["max_abs"], ours)
    )


def ranking(rep: Reproduction) -> tuple[int, list[str]]:
    """How many variants that ran all three controllers keep the paper's order ABCA < BSMCA <
    PID on max |e|, and the titles of those that do not."""
    kept, broken = 0, []
    for key, rows in rep.variants.groupby("variant", sort=False):
        rows = rows.set_index("controller")
        if set(PAPER_CONTROLLERS) <= set(rows.index) and not rows["diverged"].any():
            v = rows["max_abs"]
            if v["abca"] < v["bsmca"] < v["pid"]:
                kept += 1
            else:
                broken.append(variant_title(str(key)))
    return kept, broken


# --- the paper's claims ------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Claim:
    """One thing the paper says, and whether our simulation supports it."""

    text: str  # what the paper says (our words)
    supported: bool  # by our simulation
    numbers: str  # the evidence


def claims(rep: Reproduction) -> list[Claim]:
    """The paper's claims (abstract, Sec. 5-6, Table 2, Figs. 3-4), each judged by ours."""
    return _headline_claims(rep) + _measured_claims(rep)


def _headline_claims(rep: Reproduction) -> list[Claim]:
    """The abstract's percentages: ABCA's maximum error below BSMCA's and PID's."""
    o = rep.ours
    window = rep.variants[rep.variants["variant"] == "window"].set_index("controller")
    found = []
    for c, stated in paper.HEADLINE_REDUCTION.items():
        from_table = reduction(paper.PAPER_TABLE2["abca"]["max"], paper.PAPER_TABLE2[c]["max"])
        ours_abs = reduction(o.loc["abca", "max_abs"], o.loc[c, "max_abs"])
        ours_max = reduction(o.loc["abca", "max"], o.loc[c, "max"])
        # The paper computes its percentages from Table 2's Max column; so do we, first.
        close = abs(ours_max - stated) <= HEADLINE_TOLERANCE
        numbers = (
            f"ours {percent(ours_max)} on Max (the paper's basis), {percent(ours_abs)} on max |e|"
        )
        if {"abca", c} <= set(window.index):
            ours_win = reduction(window.loc["abca", "max_abs"], window.loc[c, "max_abs"])
            numbers += f", {percent(ours_win)} on max |e| over t >= {WINDOW_START:g} s"
        diff = variant_row(rep, "x3d-difference", "abca")
        if diff is not None and not diff["diverged"]:
            numbers += (
                f", {percent(reduction(diff['max'], o.loc[c, 'max']))} on Max with ABCA's x3d' "
                "as a difference"
            )
        numbers += f"; Table 2's own Max column gives {percent(from_table)}"
        if abs(from_table - stated) > HEADLINE_TOLERANCE:
            numbers += ", so the stated value does not follow from the paper's own table"
        text = f"ABCA's maximum error is {percent(stated)} below {NAMES[c]}'s (abstract, Sec. 5-6)"
        found.append(Claim(text, close, numbers))
    return found


def _measured_claims(rep: Reproduction) -> list[Claim]:
    """Table 2's ranking and magnitudes, Fig. 4's errors, Fig. 3's outputs."""
    o = rep.ours
    found = []
    order = ("abca", "bsmca", "pid")
    for metric, title in (
        ("max_abs", "max |e|"),
        ("std", "std (Table 2's Rms column)"),
        ("peak_to_peak", "peak to peak"),
    ):
        values = [o.loc[c, metric] for c in order]
        numbers = ", ".join(f"{NAMES[c]} {sci(v)}" for c, v in zip(order, values, strict=True))
        ranked = values[0] < values[1] < values[2]
        found.append(Claim(f"ABCA < BSMCA < PID on {title}, Table 2", ranked, numbers))

    ratio = o.loc["pid", "max_abs"] / o.loc["abca", "max_abs"]
    found.append(
        Claim(
            "ABCA's error is two orders of magnitude below PID's (Sec. 5, Fig. 4)",
            ratio >= 100.0,
            f"ours: PID / ABCA = {sig(ratio)} on max |e|",
        )
    )
    for c in ("pid", "bsmca", "abca"):
        ratio = o.loc[c, "max_abs"] / paper_max_abs(c)
        found.append(
            Claim(
                f"{NAMES[c]}'s max |e| is {sci(paper_max_abs(c))} m (Table 2)",
                reproduced(ratio),
                f"ours {sci(o.loc[c, 'max_abs'])} m, {sig(ratio)}x",
            )
        )
    for c in ("pid", "bsmca", "abca"):
        ratio = o.loc[c, "max_abs"] / paper.FIG4_MAX_ERROR[c]
        found.append(
            Claim(
                f"Fig. 4: {NAMES[c]}'s max |e| is about {sci(paper.FIG4_MAX_ERROR[c])} m",
                reproduced(ratio),
                f"ours {sci(o.loc[c, 'max_abs'])} m, {sig(ratio)}x"
                + ("; Table 2 gives 3.267e-04 m for BSMCA" if c == "bsmca" else ""),
            )
        )
    found.append(
        Claim(
            "Under the four Fig. 3 disturbances the relative error stays within 5 % (Sec. 6)",
            all(r.relative_error < 0.05 for r in rep.fig3),
            ", ".join(f"{r.scenario.name} {100 * r.relative_error:.2f} %" for r in rep.fig3),
        )
    )
    for r in rep.fig3:
        chosen = "" if r.claim.scenario.endswith("cosine") else " (our disturbance is chosen)"
        found.append(
            Claim(
                f"Fig. 3, {r.claim.disturbance}: max output {r.claim.max_output:.4f} m, "
                f"relative error {100 * r.claim.relative_error:.2f} %",
                abs(r.relative_error - r.claim.relative_error) <= 0.001,
                f"ours {r.max_output:.4f} m, {100 * r.relative_error:.2f} %{chosen}",
            )
        )
    return found
