"""The command line's compile phase when an exact batch's lane kernel is not compiled yet: the
scalar kernel runs the batches (the same numbers bit for bit) while the lane kernel compiles
in the background, and the batches after it is ready run on the lanes (issue 26, "a cheap
first run")."""

from __future__ import annotations

import sys

import optuna
import pytest
from conftest import invoke, write_short

from tunebench.sim import blocks, scalar, warmup
from tunebench.tuning.loop import tune_controller

SLEEPER = [sys.executable, "-c", "import time; time.sleep(3600)"]  # a compile that never ends


@pytest.fixture
def work(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_short(tmp_path, "short", duration=0.5)
    return tmp_path


@pytest.fixture
def kernels_run(monkeypatch):
    """Which kernel ran each batch: "lanes" or "scalar", in order."""
    ran: list[str] = []
    real_blocks, real_scalar = blocks.run, scalar.run

    def on_lanes(*args, **kwargs):
        ran.append("lanes")
        return real_blocks(*args, **kwargs)

    def on_scalar(*args, **kwargs):
        ran.append("scalar")
        return real_scalar(*args, **kwargs)

    monkeypatch.setattr(blocks, "run", on_lanes)
    monkeypatch.setattr(scalar, "run", on_scalar)
    return ran


def values(storage: str) -> list:
    (summary,) = optuna.get_all_study_summaries(storage)
    study = optuna.load_study(study_name=summary.study_name, storage=storage)
    return [(t.number, t.value, t.params) for t in study.trials]


def journal(path) -> optuna.storages.JournalStorage:
    return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))


def test_a_first_tune_runs_on_the_scalar_kernel_while_the_lanes_compile(work, monkeypatch,
                                                                        kernels_run):  # fmt: skip
    monkeypatch.setattr(warmup, "missing", lambda ks: [k for k in ks if k.mode == "exact"])
    monkeypatch.setattr(warmup, "_command", lambda kernels: SLEEPER)
    monkeypatch.setattr(warmup, "_BACKGROUND", {})
    args = ("pid", "-s", "short.toml", "--trials", "32", "--batch", "16", "--seed", "4")
    result = invoke("tune", *args, "--storage", f"journal:{work / 'a.log'}", "--out", "a.toml")
    assert result.exit_code == 0, result.output
    assert "compiling the lane kernel (pid exact) in the background" in result.stderr
    assert kernels_run == ["scalar", "scalar"]  # 16 members a batch: two blocks of 8 lanes
    (child, _, _) = warmup._BACKGROUND[warmup.Kernel("exact", "pid")]
    assert child.poll() is None  # still "compiling"
    said: list[str] = []
    warmup._stop_background(said.append)
    assert child.poll() is not None and said[0].startswith("stopped compiling pid exact after")
    # the same study on the lanes: the same trials, bit for bit
    kernels_run.clear()
    tune_controller("pid", scenarios=["short.toml"], trials=32, batch=16, seed=4,
                    storage=f"journal:{work / 'b.log'}", out=work / "b.toml")  # fmt: skip
    assert kernels_run == ["lanes", "lanes"]
    assert values(journal(work / "a.log")) == values(journal(work / "b.log"))


def test_once_the_lanes_are_compiled_the_batches_run_on_them(work, monkeypatch, kernels_run):
    compiled: list[bool] = []

    def missing(kernels):  # the lane kernel counts as compiled once the child has run
        return [] if compiled else [k for k in kernels if k.mode == "exact"]

    def command(kernels):
        compiled.append(True)
        return [sys.executable, "-c", "pass"]

    monkeypatch.setattr(warmup, "missing", missing)
    monkeypatch.setattr(warmup, "_command", command)
    monkeypatch.setattr(warmup, "_BACKGROUND", {})
    args = ("pid", "-s", "short.toml", "--trials", "48", "--batch", "16", "--seed", "4")
    result = invoke("tune", *args, "--storage", f"journal:{work / 'a.log'}", "--out", "a.toml")
    assert result.exit_code == 0, result.output
    assert kernels_run == ["scalar", "lanes", "lanes"]


def test_fast_mode_waits_for_its_lane_kernel(work, monkeypatch, kernels_run):
    """Fast mode's numbers are not the scalar kernel's: it compiles apart and waits."""
    waited: list = []
    monkeypatch.setattr(warmup, "missing", lambda ks: [k for k in ks if k.mode == "fast"])
    monkeypatch.setattr(warmup, "compile_apart", lambda ks, show: waited.append(list(ks)))
    monkeypatch.setattr(warmup, "_BACKGROUND", {})
    args = ("pid", "-s", "short.toml", "--trials", "16", "--batch", "16", "--mode", "fast")
    result = invoke("tune", *args, "--storage", f"journal:{work / 'a.log'}", "--out", "a.toml")
    assert result.exit_code == 0, result.output
    assert waited == [[warmup.Kernel("fast", "pid")]] and kernels_run == ["lanes"]
    assert "in the background" not in result.stderr
