"""Ctrl-C during a long run is answered between two simulator chunks, in one line."""

import os
import signal
import subprocess
import sys
import time


def test_ctrl_c_during_a_long_bench_is_answered_at_once(tmp_path):
    # 3 controllers x 20,000 s: ~40 s of simulation on 2 cores, far longer than we wait
    (tmp_path / "long.toml").write_text(
        'name = "long"\nduration = 20000.0\n[[disturbance]]\nkind = "sine"\namplitude = 20.0\n'
    )
    env = dict(os.environ, COLUMNS="200")
    # the same run, 1 s long, first: whatever it compiles is cached before the clock starts
    # (Ctrl-C is answered between simulator chunks, not inside a numba compilation)
    (tmp_path / "warm.toml").write_text(
        'name = "long"\nduration = 1.0\n[[disturbance]]\nkind = "sine"\namplitude = 20.0\n'
    )
    subprocess.run(
        [sys.executable, "-m", "tunebench", "bench", "-s", "warm.toml", "--no-tuned",
         "--no-plots", "-o", "out"],
        cwd=tmp_path, env=env, capture_output=True, check=True, timeout=600,
    )  # fmt: skip
    for stale in (tmp_path / "out").iterdir():  # the warm-up's files; the test checks "out"
        stale.unlink()
    (tmp_path / "warm.toml").unlink()
    # A job started in the background of a non-interactive shell (nohup ... &) inherits SIGINT
    # ignored, and Python then never raises KeyboardInterrupt: give the CLI the default
    # disposition a terminal's Ctrl-C meets.
    proc = subprocess.Popen(
        [sys.executable, "-m", "tunebench", "bench", "-s", "long.toml", "--no-tuned",
         "--no-plots", "-o", "out"],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    time.sleep(6.0)  # start-up (the compiled code is cached) and running
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=10.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError("Ctrl-C was not answered within 10 s") from None
    assert proc.returncode == 130, (out, err)
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines == ["error: interrupted (Ctrl-C); no output was changed"], err
    out = tmp_path / "out"  # checked writable (so created) up front, never filled
    assert not out.exists() or not any(out.iterdir())
    assert {p.name for p in tmp_path.iterdir()} <= {"long.toml", "out"}  # no temp folder left


def test_a_process_started_with_sigint_ignored_keeps_ignoring_it_while_tune_writes():
    """A background job or ``nohup`` starts with SIGINT ignored; the storage blocks' hold on
    Ctrl-C must not turn it back on (before, a SIGINT inside a block was caught and re-raised
    as KeyboardInterrupt at its end)."""
    from tunebench.tuning.loop import _interrupt_after

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        try:
            with _interrupt_after():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)  # let the signal arrive inside the block
        except KeyboardInterrupt:
            raise AssertionError("an ignored SIGINT was raised as KeyboardInterrupt") from None
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_ctrl_c_inside_a_storage_block_is_raised_at_its_end():
    from tunebench.tuning.loop import _interrupt_after

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        reached_end = False
        try:
            with _interrupt_after():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
                reached_end = True  # held: the block runs to its end
        except KeyboardInterrupt:
            assert reached_end
        else:
            raise AssertionError("the held Ctrl-C was not raised")
    finally:
        signal.signal(signal.SIGINT, previous)
