"""The bench, plots and report as a library: numbers against tb.simulate, files on disk."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import write_short

import tunebench as tb
from tunebench.controllers.gains import GainsFileError, write_gains_file
from tunebench.errors import TunebenchError
from tunebench.reports import (
    bench,
    comparison,
    formats,
    listing,
    measurements,
    paper,
    plots,
    preflight,
)
from tunebench.reports import reproduction as report
from tunebench.tuning.outputs import candidate_path


def write_scenario(folder, name="short", kind="sine", extra=""):
    """The conftest short scenario with a description and a pulse's start and width; ``extra``:
    TOML appended (tables of its own)."""
    path = write_short(folder, name, kind=kind, description="short test scenario", start=0.5,
                       width=0.2)  # fmt: skip
    if extra:
        path.write_text(path.read_text(encoding="utf-8") + extra, encoding="utf-8")
    return path


@pytest.fixture
def short(tmp_path):
    return write_scenario(tmp_path)


@pytest.fixture
def short_bench(short):
    return bench.run_bench([short], tuned_dir=None)


def assert_row_equals(row, metrics):
    """Every metric of a bench row equals tb.simulate's, bit for bit (batch = single run)."""
    for key in tb.METRICS:
        assert row[key] == metrics[key], key
    assert bool(row["diverged"]) == bool(metrics["diverged"])


def test_default_row_sets_are_the_paper_controllers(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no results/gains here
    sets = bench.select_gain_sets()
    assert [(gs.controller, gs.label) for gs in sets] == [
        ("abca", "paper"),
        ("bsmca", "paper"),
        ("pid", "paper"),
    ]


def test_bench_rows_equal_simulate(short, short_bench):
    table = short_bench.table
    assert list(table.columns) == list(bench.ROW_KEYS)
    assert list(table["controller"]) == list(tb.PAPER_CONTROLLERS)
    for _, row in table.iterrows():
        single = tb.simulate(str(short), row["controller"]).metrics.iloc[0]
        assert_row_equals(row, single)


def test_gains_file_adds_a_row_set_labelled_by_its_stem(tmp_path, short):
    path = tmp_path / "stiff.toml"
    write_gains_file(path, "pid", {"kp": 30.0})
    result = bench.run_bench([short], ["pid"], [path], tuned_dir=None)
    assert list(result.table["gains"]) == ["paper", "stiff"]
    row = result.table.iloc[1]
    assert_row_equals(row, tb.simulate(str(short), "pid", {"kp": 30.0}).metrics.iloc[0])
    assert row["max_abs"] != result.table.iloc[0]["max_abs"]


def test_tuned_gains_files_are_picked_up_from_results_gains(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_gains_file("results/gains/abca-fast.toml", "abca", {"k1": 600.0}, {"study": "x"})
    write_gains_file("results/gains/pid-fast.toml", "pid", {"kp": 25.0})
    sets = bench.select_gain_sets()
    assert [(gs.controller, gs.label) for gs in sets] == [
        ("abca", "paper"),
        ("abca", "abca-fast"),
        ("bsmca", "paper"),
        ("pid", "paper"),
        ("pid", "pid-fast"),
    ]
    assert sets[1].provenance == {"study": "x"}
    # Asking for one controller skips the other controller's tuned file, silently.
    assert [gs.label for gs in bench.select_gain_sets(["pid"])] == ["paper", "pid-fast"]
    assert [gs.label for gs in bench.select_gain_sets(["pid"], tuned_dir=None)] == ["paper"]


def test_a_candidate_beside_a_tuned_file_is_not_a_row_set(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    kept = Path("results/gains/pid-fast.toml")
    write_gains_file(kept, "pid", {"kp": 25.0})
    write_gains_file(candidate_path(kept), "pid", {"kp": 26.0})  # tune's worse run, kept aside
    assert bench.tuned_gains_files() == [kept]
    assert [gs.label for gs in bench.select_gain_sets(["pid"])] == ["paper", "pid-fast"]


def test_gains_file_for_a_controller_outside_the_defaults(tmp_path):
    path = tmp_path / "step.toml"
    write_gains_file(path, "openloop", {"offset": 0.1})
    sets = bench.select_gain_sets(None, [path], tuned_dir=None)
    assert [(gs.controller, gs.label) for gs in sets][-1] == ("openloop", "step")
    assert len(sets) == 4


def test_a_malformed_tuned_file_is_an_error_naming_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results/gains").mkdir(parents=True)
    (tmp_path / "results/gains/broken.toml").write_text("controller = [")
    with pytest.raises(GainsFileError, match=r"broken\.toml"):
        bench.select_gain_sets()


def test_gains_file_for_a_controller_not_asked_for(tmp_path):
    path = tmp_path / "p.toml"
    write_gains_file(path, "pid", {"kp": 30.0})
    with pytest.raises(GainsFileError, match="'pid', but 'abca' was asked for"):
        bench.select_gain_sets(["abca"], [path], tuned_dir=None)
    with pytest.raises(GainsFileError, match="only abca, bsmca were asked for"):
        bench.select_gain_sets(["abca", "bsmca"], [path], tuned_dir=None)


def test_same_file_once_and_clashing_stems_by_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_gains_file("results/gains/fast.toml", "pid", {"kp": 25.0})
    write_gains_file("other/fast.toml", "pid", {"kp": 26.0})
    sets = bench.select_gain_sets(["pid"], ["results/gains/fast.toml", "other/fast.toml"])
    assert [gs.label for gs in sets] == ["paper", "fast", "other/fast.toml"]


def test_two_scenarios_with_one_name_are_refused(tmp_path):
    a = write_scenario(tmp_path, "same")
    (tmp_path / "b").mkdir()
    b = write_scenario(tmp_path / "b", "same")
    with pytest.raises(bench.BenchError, match="two scenarios are named 'same'"):
        bench.load_scenarios([a, b])
    assert len(bench.load_scenarios([a, a])) == 1


def test_winners_names_the_best_and_the_factors():
    table = pd.DataFrame(
        {
            "scenario": ["s"] * 3,
            "controller": ["pid", "abca", "bsmca"],
            "gains": ["paper"] * 3,
            "max_abs": [4.0e-3, 1.0e-3, math.inf],
            "diverged": [False, False, True],
        }
    )
    (line,) = formats.winners(table)
    assert line == (
        "s: abca (paper) wins, max_abs = 1.000e-03 m - 4x below pid (paper);"
        " diverged: bsmca (paper)"
    )


def test_records_are_json_ready():
    table = pd.DataFrame(
        [{k: 1.0 for k in tb.METRICS} | {"scenario": "s", "controller": "pid", "gains": "paper"}]
    )
    table["max"] = math.inf
    table["diverged"] = np.bool_(True)
    table["diverged_t"] = 0.5
    table["diverged_reason"] = "chamber pressure out of range"
    (row,) = formats.records(table)
    assert list(row) == list(bench.ROW_KEYS)
    assert row["max"] is None and row["diverged"] is True
    json.dumps(row, allow_nan=False)


def test_write_outputs(tmp_path, short, short_bench):
    out = tmp_path / "out"
    written = bench.write_outputs(short_bench, out)
    names = {p.name for p in written}
    assert {"table.csv", "table.md", "summary.json", "tracking.png"} <= names
    assert {"error-short.png", "zoom-short.png"} <= names
    for path in written:
        assert path.stat().st_size > 0
        if path.suffix == ".png":
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))  # no temporary files left behind

    csv = pd.read_csv(out / "table.csv")
    pd.testing.assert_frame_equal(csv, short_bench.table, check_exact=True)

    doc = json.loads((out / "summary.json").read_text())
    assert doc["tunebench_version"] == tb.__version__
    (scenario,) = doc["scenarios"]
    assert scenario["sha256"] == hashlib.sha256(short.read_bytes()).hexdigest()
    assert scenario["toml"] == short.read_text()
    assert [g["controller"] for g in doc["gain_sets"]] == list(tb.PAPER_CONTROLLERS)
    assert doc["runs"][0]["resolved_gains"]["k1"] == 500.0
    assert sorted(doc["files"]) == sorted(names)

    md = (out / "table.md").read_text()
    assert "| abca | paper |" in md and "Winner" in md


def test_bench_figures_redrawn_per_scenario_are_the_new_figures(tmp_path):
    """The bench redraws one error and one zoom figure per scenario: each PNG is the one a
    new figure of that scenario gives, with the same lines."""
    import io

    from PIL import Image

    paths = [write_scenario(tmp_path, "one"), write_scenario(tmp_path, "two", kind="step")]
    result = bench.run_bench(paths, tuned_dir=None)
    fresh = {
        "tracking.png": lambda: plots.tracking_figure(
            [(s.name, result.rows(s.name)) for s in result.scenarios]
        ),
    }
    for sc in result.scenarios:
        fresh[f"error-{sc.name}.png"] = lambda sc=sc: plots.error_figure(
            sc.name, result.rows(sc.name)
        )
        fresh[f"zoom-{sc.name}.png"] = lambda sc=sc: plots.zoom_figure(
            sc.name, sc.duration, result.rows(sc.name)
        )
    drawn = bench.bench_figures(result)
    assert [name for name, _ in drawn] == list(fresh)
    figures = []  # held, so that no two share an id
    for name, draw in drawn:
        fig, new = draw(), fresh[name]()
        figures.append(fig)
        labels = [[line.get_label() for line in ax.get_lines()] for ax in fig.axes]
        assert labels == [[line.get_label() for line in ax.get_lines()] for ax in new.axes]
        image, expected = (
            np.asarray(Image.open(io.BytesIO(plots.png_bytes(f)))) for f in (fig, new)
        )
        np.testing.assert_array_equal(image, expected, err_msg=name)
    assert len({id(f) for f in figures}) == 3  # tracking, one error and one zoom figure


def test_check_out_dir_refuses_a_file(tmp_path):
    (tmp_path / "f").write_text("")
    with pytest.raises(bench.BenchError, match="it is a file"):
        preflight.check_out_dir(tmp_path / "f")
    with pytest.raises(bench.BenchError, match="cannot write to output folder"):
        preflight.check_out_dir(tmp_path / "f" / "sub")


def test_zoom_window():
    assert plots.zoom_window(25.0) == paper.FIG5_ZOOM_WINDOWS[0]
    t0, t1 = plots.zoom_window(1.0)
    assert t1 == 1.0 and t0 == pytest.approx(0.9)


def test_scenario_overview_lists_local_files_with_their_realism(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "scenarios").mkdir()
    extra = "\n[actuator]\nu_max = 10.0\n[sensor]\nnoise_std = 1e-5\n[model]\nmass = 90.0\n"
    write_scenario(tmp_path / "scenarios", "noisy", "step", extra)
    rows = {row["name"]: row for row in listing.scenario_overview()}
    assert set(tb.PAPER_SCENARIOS) <= set(rows)
    noisy = rows["noisy"]
    assert noisy["source"] == "./scenarios"
    assert noisy["disturbance"] == "step 20 N at 0.5 s"
    assert "u_max 10 V" in noisy["realism"] and "noise 1e-05 m" in noisy["realism"]
    assert "model mass=90" in noisy["realism"]
    assert rows["paper-table2"]["source"] == "shipped"
    assert rows["table1-as-printed"]["realism"] == "plant valve_gain=4e-08"


# --- the paper's data and the report ------------------------------------------------------


def test_paper_table2_is_consistent_with_itself():
    # Peak to peak = Max - Min in every row, to the printed four digits: catches typos.
    for row in paper.PAPER_TABLE2.values():
        assert row["peak_to_peak"] == pytest.approx(row["max"] - row["min"], rel=2e-3)
        assert row["std"] < row["max"]


def test_fig3_claims_follow_from_max_output():
    for claim in paper.FIG3_CLAIMS:
        rel = abs(claim.max_output - paper.FIG3_MAX_INPUT) / paper.FIG3_MAX_INPUT
        assert rel == pytest.approx(claim.relative_error, abs=5e-4)


def test_headline_percentages_against_table2():
    t = paper.PAPER_TABLE2
    # 48.33 % follows from Table 2's Max column; 94.76 % does not (99.74 %).
    assert report.reduction(t["abca"]["max"], t["bsmca"]["max"]) == pytest.approx(0.4833, abs=1e-4)
    assert report.reduction(t["abca"]["max"], t["pid"]["max"]) == pytest.approx(0.9974, abs=1e-4)


@pytest.fixture
def short_report(tmp_path, short):
    fig3 = {c.scenario: write_scenario(tmp_path, c.scenario, c.scenario.split("-")[-1])
            for c in paper.FIG3_CLAIMS}  # fmt: skip
    keys = ("baseline", "window", "no-disturbance", "cross-term", "eta-0", "euler")
    variants = [v for v in report.VARIANTS if v.key in keys]
    return report.build(short, fig3_scenarios=fig3, variants=variants)


def test_report_numbers_equal_simulate(short, short_report):
    for c in tb.PAPER_CONTROLLERS:
        assert_row_equals(short_report.ours.loc[c], tb.simulate(str(short), c).metrics.iloc[0])
    cross = short_report.variants.query("variant == 'cross-term'").iloc[0]
    expected = tb.simulate(str(short), "abca", {"cross_term": 1.0}).metrics.iloc[0]
    assert_row_equals(cross, expected)
    euler = short_report.variants.query("variant == 'euler' and controller == 'pid'").iloc[0]
    expected = tb.simulate(str(short), "pid", tableau=tb.model.integrators.EULER).metrics.iloc[0]
    assert_row_equals(euler, expected)


def test_window_statistics_from_t0_equal_the_accumulated_metrics(short):
    # The report's trace statistics and the simulator's running ones are computed apart.
    result = tb.simulate(str(short), "bsmca", trace=True, trace_every=1)
    window = measurements._window_metrics(result.trace_frame(0), 0.0)
    metrics = result.metrics.iloc[0]
    for key in ("max", "min", "peak_to_peak", "max_abs", "u_max_abs"):
        assert window[key] == metrics[key], key
    for key in ("mean", "std", "rms"):
        assert window[key] == pytest.approx(metrics[key], rel=1e-9, abs=1e-15), key


def test_fig3_measurements(short_report):
    for r in short_report.fig3:
        frame = tb.simulate(r.scenario, "abca", trace=True, trace_every=1).trace_frame(0)
        assert r.max_output == frame["x_p"].max()
        expected = abs(frame["x_p"].max() - frame["x_d"].max()) / frame["x_d"].max()
        assert r.relative_error == pytest.approx(expected)


def test_render_cites_every_table2_cell_and_ours(short_report):
    text = report.render(short_report)
    assert text.startswith("# Reproduction report")
    assert f"`{report.COMMAND}`" in text
    for c in tb.PAPER_CONTROLLERS:
        for key in tb.sim.metrics.TABLE2_COLUMNS.values():
            assert f"{paper.PAPER_TABLE2[c][key]:.3e}" in text
            assert f"{short_report.ours.loc[c, key]:.3e}" in text
    assert "48.33 %" in text and "94.76 %" in text
    assert "supported" in text.lower()
    assert "not measured" in text  # variants left out of this short run


def test_claim_verdicts_follow_the_numbers(short_report):
    claims = {c.text: c for c in comparison.claims(short_report)}
    o = short_report.ours
    ranked = o.loc["abca", "std"] < o.loc["bsmca", "std"] < o.loc["pid", "std"]
    assert claims["ABCA < BSMCA < PID on std (Table 2's Rms column), Table 2"].supported == ranked
    # Scale ABCA's errors to the paper's: the Table 2 claim flips to supported.
    scaled = dataclasses.replace(short_report, ours=o.copy())
    scaled.ours.loc["abca", "max_abs"] = paper.PAPER_TABLE2["abca"]["max"]
    claims = {c.text: c for c in comparison.claims(scaled)}
    assert claims["ABCA's max |e| is 1.688e-04 m (Table 2)"].supported


def test_write_report_refuses_a_folder(tmp_path):
    with pytest.raises(TunebenchError, match="it is a folder"):
        report.write_report(tmp_path)


@pytest.mark.slow
def test_default_bench_equals_simulate(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = bench.run_bench()
    assert len(result.table) == len(tb.PAPER_SCENARIOS) * len(tb.PAPER_CONTROLLERS)
    for c in tb.PAPER_CONTROLLERS:
        single = tb.simulate(tb.PAPER_SCENARIOS, c).metrics
        for _, expected in single.iterrows():
            row = result.table.query(
                f"scenario == '{expected['scenario']}' and controller == '{c}'"
            )
            assert_row_equals(row.iloc[0], expected)


@pytest.mark.slow
def test_full_report(tmp_path):
    out = report.write_report(tmp_path / "reproduction.md", progress=False)
    text = out.read_text()
    ours = tb.simulate("paper-table2", "abca").metrics.iloc[0]
    assert f"| ABCA | Max | 1.688e-04 | {ours['max']:.3e} |" in text
    for claim in paper.FIG3_CLAIMS:
        assert claim.scenario in text
    assert "table1-as-printed" in text
