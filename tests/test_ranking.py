"""The Monte Carlo ranking: a gain set that loses tracking or breaks an effort limit on any
sample does not win, and the wins line says why; the nominal bench's line is unchanged."""

import math

import pandas as pd
from conftest import write_short

import tunebench as tb
from tunebench.controllers.gains import GainSet
from tunebench.reports import formats
from tunebench.reports.bench import run_monte_carlo
from tunebench.reports.bench_result import MonteCarloBench
from tunebench.reports.robust import disqualified, summarise
from tunebench.sim.metrics import DEFAULT_MAX_SAT_FRACTION, DEFAULT_U_LIMIT


def _summary(rows):
    """A small Monte Carlo summary: (controller, max_abs, lost, over, diverged) of 64 samples."""
    frame = pd.DataFrame(
        [
            {
                "scenario": "s", "controller": c, "gains": "tuned", "max_abs": m,
                "samples": 64, "lost_rate": lost / 64, "over_limit_rate": over / 64,
                "diverged_rate": div / 64,
            }
            for c, m, lost, over, div in rows
        ]
    )  # fmt: skip
    return frame.assign(diverged=~frame["max_abs"].map(math.isfinite), out=disqualified(frame))


def test_a_set_over_the_limits_on_some_samples_does_not_win():
    """abca has the smallest median max_abs but is over the limits on 20 of 64 samples, pid
    lost tracking on 5 (2 of them diverged): bsmca, clean, wins, and the line says why."""
    table = _summary([
        ("abca", 1.0e-3, 0, 20, 0), ("bsmca", 2.0e-3, 0, 0, 0), ("pid", 1.5e-3, 5, 62, 2),
    ])  # fmt: skip
    (line,) = formats.winners(table)
    assert line == (
        "s: bsmca (tuned) wins, max_abs = 2.000e-03 m; abca (tuned) out: over the limits on 20/64"
        " samples; pid (tuned) out: lost tracking on 5/64 samples (2 diverged), over the limits"
        " on 62/64 samples"
    )


def test_when_every_set_is_out_the_least_bad_is_named_by_its_counts():
    """Fewest lost first (bsmca: 0), then fewest over the limits, then the metric."""
    table = _summary([
        ("abca", 1.0e-3, 1, 0, 0), ("bsmca", 3.0e-3, 0, 9, 0), ("pid", 2.0e-3, 0, 3, 0),
    ])  # fmt: skip
    (line,) = formats.winners(table)
    assert line.startswith("s: no gain set wins: each loses tracking or breaks a limit")
    assert "least bad pid (tuned) (over the limits on 3/64 samples)" in line
    assert "abca (tuned) out: lost tracking on 1/64 samples" in line


def test_clean_sets_rank_by_the_median_as_before():
    table = _summary([("abca", 1.0e-3, 0, 0, 0), ("bsmca", 4.0e-3, 0, 0, 0)])
    (line,) = formats.winners(table)
    assert line == "s: abca (tuned) wins, max_abs = 1.000e-03 m - 4x below bsmca (tuned)"


def test_summarise_counts_the_samples_over_the_limits():
    """over_limit_rate: the samples whose demand exceeds the u limit or whose saturation
    exceeds the saturation limit, counted independently here."""
    u = [1.0, DEFAULT_U_LIMIT * 1.01, 2.0, 3.0]
    sat = [0.0, 0.0, DEFAULT_MAX_SAT_FRACTION * 2, DEFAULT_MAX_SAT_FRACTION]
    metrics = pd.DataFrame(
        {"scenario": "s", "controller": "pid", "gains": "paper", "sample": range(4),
         "diverged": False, "u_demand_max_abs": u, "sat_fraction": sat}
        | {m: 1e-3 for m in ("max", "min", "mean", "rms", "std", "peak_to_peak", "max_abs",
                              "iae", "u_max_abs", "u_rms", "u_tv")}
    )  # fmt: skip
    (row,) = summarise(metrics, {"s": 0.2}).to_dict(orient="records")
    assert row["over_limit_rate"] == 0.5 and row["lost_rate"] == 0.0


def test_the_monte_carlo_bench_rules_out_a_set_over_the_limits(spread):
    """End to end on 3 samples of the spread scenario: pid with a huge proportional gain asks
    for more than the limit and is out, whatever its error."""
    hard = GainSet("pid", {"kp": 2000.0, "ki": 0.0, "kd": 0.0}, "hard")
    soft = GainSet("pid", {"kp": 20.0, "ki": 5.0, "kd": 3.0}, "soft")
    result = run_monte_carlo([spread], [hard, soft], samples=3, sample_seed=5, trace=False)
    assert isinstance(result, MonteCarloBench)
    row = result.table.set_index("gains").loc["hard"]
    assert row["over_limit_rate"] > 0.0
    (line,) = result.winners()
    assert "pid (hard) out: over the limits on" in line and "hard) wins" not in line


def test_a_nominal_scenario_in_a_monte_carlo_bench_ranks_as_before(spread, tmp_path):
    """Beside the spread's samples, a scenario without [uncertainty] runs once (its default: no
    samples): its line is the nominal bench's (the effort does not rule a row set out there)."""
    hard = GainSet("pid", {"kp": 2000.0, "ki": 0.0, "kd": 0.0}, "hard")
    soft = GainSet("pid", {"kp": 20.0, "ki": 5.0, "kd": 3.0}, "soft")
    plain = tb.load_scenario(write_short(tmp_path, "plain", duration=0.5))
    result = run_monte_carlo([spread, plain], [hard, soft], trace=False)  # spread: 5 samples
    assert result.nominal("plain") and not result.nominal("spread")
    assert result.table.set_index(["scenario", "gains"]).at[("plain", "hard"), "over_limit_rate"]
    lines = dict(zip(["spread", "plain"], result.winners(), strict=True))
    assert "pid (hard) out:" in lines["spread"] and "out:" not in lines["plain"]
