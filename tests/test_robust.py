"""Monte Carlo in tune, bench and simulate: the robust objective, its identity and provenance,
the fail rate, the held-out gate end to end, and the Monte Carlo bench's files."""

import json
import math

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import tunebench as tb
from tunebench.cli import app
from tunebench.controllers.gains import read_gains_file
from tunebench.errors import TuneError
from tunebench.reports.robust import SUMMARY_KEYS
from tunebench.tuning.loop import default_study_name, tune_controller
from tunebench.tuning.objective import Objective

PID = {"kp": 20.0, "ki": 5.0, "kd": 3.0}


def test_the_nominal_objective_is_what_it_was(short):
    """Without samples the identity has no Monte Carlo keys (existing studies keep matching)
    and the value is the plain mean over the scenarios."""
    scenarios = (short("paper-table2", 0.5), short("paper-fig3-step", 0.5))
    obj = Objective("pid", scenarios)
    assert not obj.monte_carlo and obj.n_loops == 2
    assert set(obj.describe()) == {
        "metric", "aggregate", "scenarios", "scenario_digest", "u_limit", "u_limit_on",
        "max_sat_fraction",
    }  # fmt: skip
    ev = obj.evaluate([PID])[0]
    rms = tb.simulate(list(scenarios), "pid", PID).metrics["rms"].to_numpy()
    assert ev.value == np.mean(rms) and ev.scores == tuple(rms)
    assert "fail_rate_over_limit" not in ev.constraints


@pytest.mark.parametrize("how", ["mean", "p90", "cvar90", "worst"])
def test_the_monte_carlo_objective_aggregates_every_loop(spread, short, how):
    """Scenarios x samples, aggregated as numpy says (independently of the objective)."""
    other = short("paper-table2", 0.5)  # no [uncertainty], no noise: 4 copies of the nominal
    obj = Objective("pid", (spread, other), aggregate=how, samples=4, sample_seed=9)
    assert obj.monte_carlo and obj.n_loops == 8
    rms = tb.simulate([spread, other], "pid", PID, samples=4, sample_seed=9).metrics["rms"]
    v = np.sort(rms.to_numpy())
    expected = {
        "mean": np.mean(v),
        "p90": np.percentile(v, 90),
        "cvar90": np.mean(v[-1:]),  # ceil(0.1 * 8) = 1 loop
        "worst": v[-1],
    }[how]
    ev = obj.evaluate([PID])[0]
    assert ev.value == pytest.approx(expected, rel=1e-12)
    assert ev.fail_rate == 0.0 and ev.feasible
    ident = obj.describe()
    assert ident["samples"] == {"spread": 4, "paper-table2": 4}
    assert ident["sample_seed"] == {"spread": 9, "paper-table2": 9}
    assert len(set(rms[4:])) == 1  # the noiseless nominal, four times


def test_failed_loops_are_counted_against_max_fail_rate(spread):
    """judge() on known per-loop arrays: a diverged loop and a lost one (rms above 5 % of the
    0.2 m amplitude = 0.01 m) are failures; over max_fail_rate the trial is infeasible; an
    aggregate that sees a diverged loop (inf) fails the trial."""
    rms = np.array([1e-3, 2e-3, 0.02, 1e-3, 1e-3])  # loop 2 lost tracking
    zeros = np.zeros(5)
    ok = np.zeros(5, dtype=bool)
    strict = Objective("pid", (spread,), samples=5)
    ev = strict.judge(rms, zeros, zeros, ok)
    assert ev.fail_rate == pytest.approx(0.2) and ev.failed_loops == 1
    assert ev.value == pytest.approx(np.mean(rms)) and not ev.feasible
    assert "1 of 5 loops diverged or lost tracking" in ev.violations(strict)
    lenient = Objective("pid", (spread,), samples=5, max_fail_rate=0.2)
    assert lenient.judge(rms, zeros, zeros, ok).feasible

    # p90 over 11 loops never looks at the worst one: a diverged loop leaves it finite, and the
    # fail rate is what keeps that trial from counting as feasible
    eleven = np.array([1e-3] * 10 + [math.inf])
    diverged11 = np.isinf(eleven)
    p90 = Objective("pid", (spread,), samples=11, aggregate="p90")
    ev = p90.judge(eleven, np.zeros(11), np.zeros(11), diverged11)
    assert ev.value == pytest.approx(1e-3) and not ev.feasible
    assert ev.constraints["fail_rate_over_limit"] == pytest.approx(1 / 11)

    diverged = ok.copy()
    diverged[4] = True
    scores = rms.copy()
    scores[4] = math.inf
    worst = Objective("pid", (spread,), samples=5, aggregate="worst", max_fail_rate=0.5)
    ev = worst.judge(scores, zeros, zeros, diverged)
    assert ev.value is None and "1 of 5 loops diverged" in ev.reason
    with pytest.raises(TuneError, match="--max-fail-rate"):
        Objective("pid", (spread,), samples=5, max_fail_rate=1.5)


def test_a_robust_tune_records_its_draws_and_the_gate_holds_them_out(spread, tmp_path):
    """The study is named and identified by its samples and seed; the gains file records
    the seed, and check refuses it, and runs on another."""
    storage = f"sqlite:///{tmp_path / 'db.sqlite'}"
    out = tmp_path / "pid.toml"
    result = tune_controller(
        "pid", scenarios=[spread.source], trials=6, batch=3, seed=0, storage=storage,
        out=out, u_limit=math.inf, samples=3, sample_seed=4, aggregate="cvar90",
    )  # fmt: skip
    assert result.study == "pid-rms-cvar90-spread-uinfV-mc3-seed4"
    assert result.objective.n_loops == 3
    prov = read_gains_file(out).provenance
    assert prov["sample_seed"] == 4 and prov["samples"] == {"spread": 3}
    assert prov["objective_id"]["sample_seed"] == {"spread": 4}

    # the same study with other draws is another objective: refused, study left alone
    with pytest.raises(TuneError, match=r"seeds \{'spread': 4\}.*not.*seeds \{'spread': 5\}"):
        tune_controller(
            "pid", scenarios=[spread.source], trials=6, batch=3, seed=0, storage=storage,
            study=result.study, out=tmp_path / "other.toml", u_limit=math.inf, samples=3,
            sample_seed=5, aggregate="cvar90",
        )  # fmt: skip

    runner = CliRunner()
    args = ["check", str(out), "--scenario", spread.source, "--samples", "3", "--u-limit", "inf"]
    reused = runner.invoke(app, [*args, "--sample-seed", "4"])
    assert reused.exit_code == 2 and "held-out" in reused.output
    held_out = runner.invoke(app, [*args, "--sample-seed", "77"])
    assert held_out.exit_code in (0, 1) and "p =" in held_out.output


def test_default_study_names_say_the_draws(spread, short):
    obj = Objective("abca", (spread,), samples=16, sample_seed=1, aggregate="cvar90")
    assert default_study_name("abca", obj) == "abca-rms-cvar90-spread-mc16-seed1"
    nominal = Objective("abca", (short("paper-table2", 0.5),))
    assert default_study_name("abca", nominal) == "abca-rms-mean-paper-table2"


def test_the_monte_carlo_bench_summarises_every_sample(spread, tmp_path):
    """bench --samples: table.csv has one row per scenario x gains with SUMMARY_KEYS, and
    its median, p95 and rates are those of samples.csv (checked with numpy); the worst-sample
    figure is of the sample with the largest rms; JSON has the same keys."""
    out = tmp_path / "bench"
    runner = CliRunner()
    args = ["bench", "-s", spread.source, "--samples", "4", "--sample-seed", "3", "-o", str(out)]
    res = runner.invoke(app, [*args, "--no-tuned", "--format", "json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.output)
    assert [r["controller"] for r in rows] == ["abca", "bsmca", "pid"]
    assert all(list(r) == list(SUMMARY_KEYS) for r in rows)
    table = pd.read_csv(out / "table.csv")
    samples = pd.read_csv(out / "samples.csv")
    assert len(samples) == 12 and sorted(set(samples["sample"])) == [0, 1, 2, 3]
    for _, row in table.iterrows():
        mine = samples[samples["controller"] == row["controller"]]["rms"].to_numpy()
        assert row["rms"] == pytest.approx(np.median(mine), rel=1e-12)
        assert row["rms_p95"] == pytest.approx(np.percentile(mine, 95), rel=1e-12)
        assert row["rms_worst"] == pytest.approx(mine.max(), rel=1e-12)
        assert row["samples"] == 4 and row["lost_rate"] == 0.0
    direct = tb.simulate(spread, "pid", {}, samples=4, sample_seed=3).metrics
    assert samples[samples["controller"] == "pid"]["rms"].tolist() == direct["rms"].tolist()
    for name in ("box-spread.png", "worst-spread.png", "table.md", "summary.json"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["monte_carlo"]["spread"]["samples"] == 4
    assert summary["monte_carlo"]["spread"]["sample_seed"] == 3
    assert "[" in (out / "table.md").read_text()  # median [p95] cells


def test_simulate_with_samples_traces_the_worst(spread, tmp_path):
    runner = CliRunner()
    args = ["simulate", "pid", "-s", spread.source, "--samples", "3", "-o", str(tmp_path)]
    res = runner.invoke(app, [*args, "--format", "json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    rms = [s["rms"] for s in doc["samples"]]
    worst = int(np.argmax(rms))
    trace = pd.read_csv(doc["trace_csv"])
    direct = tb.simulate(spread.draw(worst), "pid", {}, trace=True).trace_frame(0)
    assert np.array_equal(trace["e"].to_numpy(), direct["e"].to_numpy())
    assert doc["summary"]["rms_worst"] == max(rms)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["bench", "--samples", "-1"], "--samples must be an integer >= 0"),
        (["bench", "--lost-fraction", "0", "--samples", "2"], "--lost-fraction must be > 0"),
        (["tune", "pid", "--max-fail-rate", "2"], "--max-fail-rate must be in [0, 1]"),
        (["tune", "pid", "--aggregate", "median"], "unknown aggregate 'median'"),
    ],
)
def test_bad_monte_carlo_options_are_one_line(args, message, spread, tmp_path):
    where = ["-o", str(tmp_path)] if args[0] == "bench" else ["--out", str(tmp_path / "g.toml")]
    res = CliRunner().invoke(app, [*args, "--scenario", spread.source, *where])
    assert res.exit_code == 2
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], res.output


def test_the_shipped_rig_spread_is_the_documented_one():
    """Both rig scenarios: 16 draws of seed 1, the same machines in each (same seed, so sample
    k has the same true plant in both), and the controllers' model stays nominal."""
    table2, step = tb.load_scenario("rig-table2"), tb.load_scenario("rig-step")
    assert table2.uncertainty.describe() == step.uncertainty.describe()
    spec = table2.uncertainty.describe()
    assert spec["samples"] == 16 and spec["seed"] == 1
    assert ("plant", "valve_gain", "uniform", 0.9, 1.1) in spec["draws"]
    for a, b in zip(table2.samples(), step.samples(), strict=True):
        assert a.plant == b.plant and a.actuator == b.actuator
        assert a.model == table2.model == tb.PlantParams()
