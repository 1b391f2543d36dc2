"""[uncertainty]: Monte Carlo draws of the true plant, actuator and sensor; robust aggregates."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

import tunebench as tb
from tunebench.controllers.gains import read_gains_file
from tunebench.model.uncertainty import Draw, sample_seed, uniform01
from tunebench.sim.metrics import aggregate


def test_the_model_stays_nominal_and_only_the_true_plant_moves(spread):
    for k, sample in enumerate(spread.samples()):
        assert sample.sample == k and sample.model == spread.model == tb.PlantParams()
        assert 0.8 * 80.0 <= sample.plant.mass <= 1.2 * 80.0
        assert 0.5 * 9e-12 <= sample.plant.leakage <= 2.0 * 9e-12
        assert sample.plant.piston_area == spread.plant.piston_area  # not uncertain
        assert 1e-6 <= sample.sensor.noise_std <= 1e-5 and sample.actuator.delay in (0, 1, 2)
    assert spread.samples(0) == [spread]
    seeds = {s.sensor.seed for s in spread.samples()}
    assert len(seeds) == 5 and spread.sensor.seed not in seeds  # every sample its own noise


def test_draws_depend_only_on_seed_index_and_parameter(spread):
    again = [spread.draw(k) for k in (4, 2, 0)]  # another order, a subset
    assert again == [spread.samples()[k] for k in (4, 2, 0)]
    other = spread.samples(5, seed=2)
    assert all(a.plant.mass != b.plant.mass for a, b in zip(other, spread.samples(), strict=True))
    # adding a parameter leaves the draws of the others alone
    extra = dataclasses.replace(
        spread.uncertainty,
        draws=(*spread.uncertainty.draws, Draw("plant", "coulomb_friction", "uniform", 0.5, 1.5)),
    )
    more = dataclasses.replace(spread, uncertainty=extra)
    assert [s.plant.mass for s in more.samples()] == [s.plant.mass for s in spread.samples()]


def test_a_monte_carlo_member_is_the_single_run_of_its_sample(spread):
    """The batch (two gain sets x 5 samples) against runs built by hand from the draws."""
    res = tb.simulate(spread, "pid", [{}, {"kp": 40.0}])
    assert list(res.metrics["sample"]) == [0, 1, 2, 3, 4] * 2
    k = 3
    values = spread.uncertainty.values(k)
    factors = values["plant"]
    by_hand = dataclasses.replace(
        spread,
        plant=spread.plant.replace(**{n: getattr(spread.plant, n) * f for n, f in factors.items()}),
        actuator=dataclasses.replace(spread.actuator, **values["actuator"]),
        sensor=dataclasses.replace(spread.sensor, **values["sensor"], seed=sample_seed(3, k)),
        uncertainty=tb.model.scenario.Uncertainty(),
    )
    single = tb.simulate(by_hand, "pid", {"kp": 40.0}).metrics.iloc[0]
    row = res.metrics.iloc[5 + k]
    for key in tb.METRICS:
        assert row[key] == single[key], key


def test_the_distributions_are_what_they_say():
    n = 4000
    u = np.array([uniform01(7, k, "plant.mass") for k in range(n)])
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    lu = np.array([Draw("plant", "x", "loguniform", 0.5, 2.0).value(v) for v in u])
    assert stats.kstest(np.log(lu), "uniform", args=(math.log(0.5), math.log(4.0))).pvalue > 1e-3
    nd = Draw("plant", "x", "normal", 1.0, 0.8)
    tn = np.array([nd.value(v) for v in u])
    assert tn.min() > 0.0  # truncated at 0
    trunc = stats.truncnorm(a=-1.0 / 0.8, b=np.inf, loc=1.0, scale=0.8)
    assert stats.kstest(tn, trunc.cdf).pvalue > 1e-3


_PLANT = "[uncertainty.plant]\nmass = "
BAD = {
    "unknown parameter": (
        "[uncertainty.plant]\nmas = { uniform = [0.8, 1.2] }\n",
        "key 'uncertainty.plant.mas': unknown parameter",
    ),
    "unknown distribution": (_PLANT + "{ gauss = [1.0, 0.1] }\n", "unknown distribution 'gauss'"),
    "low > high": (_PLANT + "{ uniform = [1.2, 0.8] }\n", "low 1.2 > high 0.8"),
    "non-positive factor": (_PLANT + "{ loguniform = [0.0, 2.0] }\n", "must be > 0"),
    "normal mean": (_PLANT + "{ normal = [-1.0, 0.1] }\n", "needs mean > 0"),
    "two numbers": (_PLANT + "{ uniform = [0.8] }\n", "needs two numbers"),
    "unknown table key": ("[uncertainty]\nsample = 3\n", "key 'uncertainty.sample': unknown key"),
    "samples type": ("[uncertainty]\nsamples = 2.5\n", "key 'uncertainty.samples': must be int"),
    "sensor key": (
        "[uncertainty.sensor]\nseed = { uniform = [1, 2] }\n",
        "'uncertainty.sensor.seed': unknown",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_uncertainty_is_one_line_naming_file_and_key(tmp_path, case):
    text, message = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(tb.ScenarioError) as err:
        tb.load_scenario(path)
    line = str(err.value)
    assert "\n" not in line and line.startswith(f"{path}: ") and message in line, line


def test_a_draw_the_plant_cannot_take_is_one_line(tmp_path):
    path = tmp_path / "low.toml"
    path.write_text("[uncertainty.plant]\nsupply_pressure = { uniform = [0.0, 0.0] }\n")
    with pytest.raises(tb.ScenarioError, match=r"low.toml: \[uncertainty\] sample 0: supply"):
        tb.load_scenario(path).samples(1)


def test_aggregates_against_numpy_on_known_arrays():
    v = np.arange(1.0, 21.0)  # 1 .. 20
    assert aggregate(v, "mean") == 10.5 and aggregate(v, "max") == aggregate(v, "worst") == 20.0
    assert aggregate(v, "p90") == np.quantile(v, 0.9) == pytest.approx(18.1)
    assert aggregate(v, "p95") == np.quantile(v, 0.95) == pytest.approx(19.05)
    assert aggregate(v, "cvar90") == 19.5  # the mean of the worst 2 of 20
    assert aggregate(np.arange(1.0, 12.0), "cvar90") == 10.5  # ceil(1.1) = 2 of 11
    # a failed loop (inf): the tail aggregates see it, p90 of 11 values does not
    w = np.r_[np.arange(1.0, 11.0), np.inf]
    assert aggregate(w, "cvar90") == math.inf and aggregate(w, "max") == math.inf
    assert aggregate(w, "p90") == 10.0 and aggregate(w, "p95") == math.inf
    with pytest.raises(ValueError, match="unknown aggregate 'median'"):
        aggregate(v, "median")


# --- the held-out Monte Carlo gate -----------------------------------------------------------

REPO = Path(__file__).resolve().parents[1]
GOOD_ABCA = read_gains_file(REPO / "results" / "gains" / "rig-nominal" / "abca.toml").gains
SLOW_ABCA = {"k1": 5.0, "k2": 3.0, "k3": 0.5}


def _gains(tmp_path, name, gains, **provenance):
    from tunebench.controllers.gains import write_gains_file

    path = tmp_path / f"{name}.toml"
    write_gains_file(path, "abca", gains, {"note": "test", **provenance})
    return str(path)


def test_the_gate_passes_better_gains_on_held_out_samples(tmp_path, spread):
    good = _gains(tmp_path, "good", GOOD_ABCA, sample_seed=1)
    # the rig-tuned ABCA, tuned on the nominal rig, asks for more than 10 V on most plants of
    # the spread: the effort limits apply sample by sample
    strict = tb.check_gains([good], scenarios=[spread], samples=8, sample_seed=2)
    assert (
        strict.failures == [line for line in strict.failures if "over the effort limits in" in line]
        and strict.failures
    )
    report = tb.check_gains(
        [good], scenarios=[spread], samples=8, sample_seed=2, u_limit=math.inf, max_sat_fraction=1
    )
    assert report.passed, report.failures
    assert report.samples == 8 and len(report.paired) == 3
    assert all(t["p"] < 0.01 and t["median_ratio"] < 1.0 for t in report.paired)
    # the aggregate is the mean over the 8 held-out samples, recomputed here from simulate
    rms = tb.simulate(spread, "abca", GOOD_ABCA, samples=8, sample_seed=2).metrics.rms
    assert report.table.at["spread", "good.toml"] == pytest.approx(rms.mean(), rel=1e-12)


def test_the_gate_fails_worse_gains_and_refuses_the_tuning_seed(tmp_path, spread):
    slow = _gains(tmp_path, "slow", SLOW_ABCA, sample_seed=1)
    report = tb.check_gains([slow], scenarios=[spread], samples=8, sample_seed=2)
    assert not report.passed
    assert any(
        line.startswith("slow.toml vs abca paper on spread: mean rms") for line in report.failures
    )
    with pytest.raises(tb.TunebenchError, match=r"tuned on sample seed 1 .* held-out"):
        tb.check_gains([slow], scenarios=[spread], samples=8)  # the file's seed is 1


def test_wilcoxon_on_known_pairs():
    from tunebench.sim.metrics import wilcoxon_less

    a = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0])
    b = a + np.array([0.5, 0.1, 0.7, 0.2, 0.9, 0.3, 0.4, 0.6])
    t = wilcoxon_less(a, b)
    assert t["p"] == stats.wilcoxon(a, b, alternative="less").pvalue == pytest.approx(1 / 256)
    assert t["median_ratio"] == pytest.approx(np.median(a / b))
    # a diverged baseline sample ranks above every finite one; a diverged candidate below none
    worse = wilcoxon_less(np.r_[a[:-1], np.inf], b)
    assert worse["p"] > t["p"]
    assert wilcoxon_less(a, a)["p"] == 1.0


def test_monte_carlo_summary_against_numpy(spread):
    from tunebench.reports.robust import SUMMARY_KEYS, summarise

    res = tb.simulate(spread, "pid", [{}, {"kp": 2.0}], samples=6, sample_seed=4)
    table = res.metrics.copy()
    table.loc[1, ["rms", "diverged"]] = [math.inf, True]  # as if sample 1 had diverged
    amp = {"spread": 0.2}
    out = summarise(table, amp, lost_fraction=0.01)
    assert list(out.columns) == list(SUMMARY_KEYS) and len(out) == 2
    first = table.iloc[:6]
    row = out.iloc[0]
    assert row.rms == np.median(first.rms) and row.rms_worst == math.inf
    assert row.max_abs_p95 == np.quantile(first.max_abs, 0.95)
    assert row.samples == 6 and row.diverged_rate == 1 / 6
    assert row.lost_rate == np.mean(first.diverged | (first.rms > 0.01 * 0.2))
