"""tunebench studies: list a storage's studies, show one, export its trials as CSV."""

from __future__ import annotations

import json

import optuna
import pandas as pd
from typer.testing import CliRunner

from tunebench.cli import app
from tunebench.tuning.loop import tune_controller
from tunebench.tuning.studies import list_studies, show_study

runner = CliRunner()


def test_list_show_and_csv(short_files, tmp_path):
    url = f"sqlite:///{tmp_path / 's.db'}"
    tune_controller("pid", scenarios=short_files[:1], trials=6, batch=3, seed=2, storage=url,
                    study="p", out=tmp_path / "p.toml")  # fmt: skip
    tune_controller("bsmca", scenarios=short_files[:1], trials=3, batch=3, seed=2, storage=url,
                    study="b", out=tmp_path / "b.toml")  # fmt: skip
    optuna.create_study(storage=url, study_name="foreign")
    listed = {s.name: s for s in list_studies(url)}
    assert sorted(listed) == ["b", "foreign", "p"]
    study = optuna.load_study(study_name="p", storage=url)
    p = listed["p"]
    assert (p.controller, p.complete + p.failed, p.running, p.runs) == ("pid", 6, 0, 1)
    assert p.best == min(t.value for t in study.trials if t.state.name == "COMPLETE")
    assert p.objective.startswith("rms (mean) over short-sine")
    assert listed["foreign"].controller == "" and listed["foreign"].runs == 0

    result = runner.invoke(app, ["studies", "--storage", url])
    assert result.exit_code == 0 and "bsmca" in result.stdout

    csv = tmp_path / "p.csv"
    result = runner.invoke(app, ["studies", "show", "p", "--storage", url, "--csv", str(csv)])
    assert result.exit_code == 0, result.stderr
    frame = pd.read_csv(csv)
    assert list(frame["number"]) == [t.number for t in study.trials]
    assert list(frame["params_kp"]) == [t.params["kp"] for t in study.trials]
    assert set(frame["state"]) <= {"COMPLETE", "FAIL"}
    assert json.loads(frame["user_attrs_scores"][0]) == study.trials[0].user_attrs["scores"]
    assert set(frame["user_attrs_sampler"].dropna()) == {"tpe"}
    result = runner.invoke(app, ["studies", "--storage", url, "show", "b"])
    assert result.exit_code == 0 and "study 'b': bsmca" in result.stdout
    detail = show_study(url, "p")
    assert [r["trials"] for r in detail.runs.values()] == [6]


def test_unknown_study_and_missing_file_are_one_line(tmp_path):
    url = f"sqlite:///{tmp_path / 's.db'}"
    result = runner.invoke(app, ["studies", "show", "x", "--storage", url])
    assert result.exit_code == 2 and result.stderr.startswith("error: no storage file")
    assert not (tmp_path / "s.db").exists()  # reading never creates a database
    optuna.create_study(storage=url, study_name="a")
    result = runner.invoke(app, ["studies", "show", "x", "--storage", url])
    assert result.exit_code == 2
    assert result.stderr.strip() == f"error: no study 'x' in {url} (studies: a)"
