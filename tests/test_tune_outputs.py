"""Where tune's gains go and what they say: no worse file over a better one, an unwritable
--out refused up front, provenance from the best trial itself, journal files refused untouched."""

from __future__ import annotations

import os
from pathlib import Path

import optuna
import pytest
from typer.testing import CliRunner

import tunebench as tb
from tunebench.cli import app
from tunebench.controllers.base import GainError
from tunebench.controllers.gains import read_gains_file, write_gains_file
from tunebench.tuning.storage import open_storage, storage_note

runner = CliRunner()
REPO = Path(tb.__file__).resolve().parents[1]


def _tune(short_files, tmp_path, *args: str, db: str = "s.db", study: str = "s"):
    return runner.invoke(
        app,
        ["tune", "pid", "-s", short_files[0], "--batch", "4", "--storage",
         f"sqlite:///{tmp_path / db}", "--study", study, "--out", str(tmp_path / "g.toml"),
         *args],
    )  # fmt: skip


def test_a_worse_result_does_not_replace_a_better_file(short_files, tmp_path):
    good = _tune(short_files, tmp_path, "--trials", "16", "--seed", "0")
    assert good.exit_code == 0, good.stderr
    before = (tmp_path / "g.toml").read_bytes()
    best = read_gains_file(tmp_path / "g.toml").provenance["objective"]
    # a fresh study of one trial (the paper's gains) on the same objective: worse
    worse = _tune(short_files, tmp_path, "--trials", "1", db="w.db")
    assert worse.exit_code == 0, worse.stderr
    assert (tmp_path / "g.toml").read_bytes() == before
    candidate = read_gains_file(tmp_path / "g.candidate.toml", "pid")
    assert candidate.provenance["objective"] > best
    assert f"kept {tmp_path / 'g.toml'}: it records a better objective" in (
        " ".join(worse.stdout.split())
    )
    forced = _tune(short_files, tmp_path, "--trials", "1", "--force", db="w.db")
    assert forced.exit_code == 0, forced.stderr
    assert read_gains_file(tmp_path / "g.toml").provenance["objective"] > best


def test_a_file_for_another_objective_is_replaced_only_with_force(short_files, tmp_path):
    assert _tune(short_files, tmp_path, "--trials", "4").exit_code == 0
    before = (tmp_path / "g.toml").read_bytes()
    other = _tune(short_files, tmp_path, "--trials", "4", "--metric", "iae", db="i.db")
    assert other.exit_code == 0, other.stderr
    assert (tmp_path / "g.toml").read_bytes() == before
    assert read_gains_file(tmp_path / "g.candidate.toml").provenance["metric"] == "iae"
    again = _tune(short_files, tmp_path, "--trials", "4", "--metric", "iae", "--force", db="i.db")
    assert again.exit_code == 0
    assert read_gains_file(tmp_path / "g.toml").provenance["metric"] == "iae"


@pytest.mark.parametrize("kind", ["folder", "under-a-file"])
def test_an_unwritable_out_is_refused_before_the_first_trial(short_files, tmp_path, kind):
    if kind == "folder":
        out = tmp_path / "gains"
        out.mkdir()
    else:
        (tmp_path / "plain").write_text("x")
        out = tmp_path / "plain" / "g.toml"
    result = runner.invoke(
        app,
        ["tune", "pid", "-s", short_files[0], "--storage", f"sqlite:///{tmp_path / 's.db'}",
         "--out", str(out)],
    )  # fmt: skip
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --out ")
    assert not (tmp_path / "s.db").exists()  # refused before the storage was opened


def test_provenance_names_the_run_that_proposed_the_best_trial(short_files, tmp_path):
    assert _tune(short_files, tmp_path, "--trials", "16", "--seed", "0").exit_code == 0
    # resume with another sampler and seed; whichever run found the best, the file says it
    assert _tune(short_files, tmp_path, "--trials", "20", "--seed", "9", "--sampler",
                 "random").exit_code == 0  # fmt: skip
    prov = read_gains_file(tmp_path / "g.toml").provenance
    study = optuna.load_study(study_name="s", storage=f"sqlite:///{tmp_path / 's.db'}")
    best = study.trials[prov["trial"]]
    assert best.value == prov["objective"] == study.best_value
    if best.user_attrs.get("paper"):
        assert prov["sampler"] == "none (the paper's gains)"
    else:
        assert (prov["sampler"], prov["seed"]) == (
            best.user_attrs["sampler"],
            best.user_attrs["seed"],
        )
    assert prov["worker"] == best.user_attrs["worker"] and prov["run"] == best.user_attrs["run"]
    runs = {k: v for k, v in study.user_attrs.items() if k.startswith("run:")}
    assert prov["runs"] == 2 == len(runs)
    assert sorted((r["sampler"], r["seed"], r["trials"]) for r in runs.values()) == [
        ("random", 9, 4),
        ("tpe", 0, 16),
    ]
    assert prov["storage_note"] == f"{tmp_path / 's.db'} is not in a git repository"


@pytest.mark.skipif(not (REPO / ".git").exists(), reason="not a git checkout")
def test_a_study_in_the_ignored_default_database_says_so():
    assert storage_note(f"sqlite:///{REPO / 'results' / 'studies.db'}") == (
        f"{REPO / 'results' / 'studies.db'} is not committed (git ignores it)"
    )
    assert "database server" in storage_note("postgresql+psycopg://u@/db?host=/tmp")


def test_a_binary_file_is_refused_as_a_journal_untouched(tmp_path):
    path = tmp_path / "blob.bin"
    data = bytes(range(256)) * 8
    path.write_bytes(data)
    result = runner.invoke(app, ["tune", "pid", "--storage", f"journal:{path}"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "is not an Optuna journal entry" in lines[0]
    assert path.read_bytes() == data


def test_a_non_utf8_journal_path_is_used_and_named_with_escapes(short_files, tmp_path):
    folder = os.fsdecode(os.fsencode(tmp_path) + b"/x-\xff")
    os.mkdir(folder)  # a journal's folder is not created (issue 25, defect 11)
    url = f"journal:{folder}/s.log"
    result = runner.invoke(
        app,
        ["tune", "pid", "-s", short_files[0], "--trials", "2", "--batch", "2",
         "--storage", url, "--out", str(tmp_path / "g.toml")],
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    assert os.path.isfile(os.fsencode(tmp_path) + b"/x-\xff/s.log")
    prov = read_gains_file(tmp_path / "g.toml").provenance
    assert prov["storage"] == f"journal:{tmp_path}/x-\\xff/s.log"
    assert len(open_storage(url).get_all_trials(0)) == 2


def test_abca_gains_tuned_on_a_machine_are_checked_against_its_model(tmp_path):
    """ABCA's theta0 defaults to the controllers' model's [B, A_f, 0, C_t]: bounds tuned around
    press-fit's B = 2000 N s/m hold its theta0, not the paper's 80. The file is checked against
    the model it was tuned for (it once was against the paper's, and a press-fit tune failed
    when it wrote its gains)."""
    model = tb.load_scenario("press-fit").model
    gains = {"theta_min": [1900.0, 250.0, -40.0, 4e-12], "theta_max": [2100.0, 350.0, 40.0, 1e-11]}
    path = tmp_path / "abca.toml"
    write_gains_file(path, "abca", gains, {"objective": 1.0}, models=(model,))
    assert read_gains_file(path, "abca").gains["theta_min"][0] == 1900.0
    with pytest.raises(GainError, match="theta0"):
        write_gains_file(tmp_path / "paper.toml", "abca", gains, {}, models=(tb.PlantParams(),))
