"""SIGTERM and SIGHUP stop a run like Ctrl-C: partial results kept, exit 143 / 129 / 130, one line.

``timeout``, SLURM and ``docker stop`` send SIGTERM; a closed terminal sends SIGHUP. Each test
synchronises on an event: a sample of the run (an observer sends the signal), the first
progress line, a study's rows on disk.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import formation.runner as runner
from formation.cli import main
from formation.results import SimulationResult
from formation.signals import Interrupted, SignalHold, deferred, held, received_signal, stop_on_signals
from processes import HELD_AT_FIRST_PROGRESS, SAFETY, signal_when

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.yaml"
COMMAND = [sys.executable, "-m", "formation.cli"]
STOPS = [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)]


def _not_ignored(signum) -> None:
    if signal.getsignal(signum) is signal.SIG_IGN:
        pytest.skip(f"{signal.Signals(signum).name} is ignored here (nohup): it stays ignored")


class SignalAtSample:
    """An observer that sends ``signum`` to this process once the run reaches sample ``k``."""

    observe_every = 0.01  # s: the compiled loop calls it every 10 samples at 1 ms

    def __init__(self, signum: int, k: int) -> None:
        self.signum, self.k, self.sent = signum, k, False

    def __call__(self, k, t, states, torques) -> None:
        if k >= self.k and not self.sent:
            self.sent = True
            os.kill(os.getpid(), self.signum)


@pytest.mark.parametrize("engine", ["fast", "reference"])
@pytest.mark.parametrize("signum,code", STOPS)
def test_a_stop_signal_during_the_run_keeps_the_partial_results(tmp_path, monkeypatch, capsys, signum, code, engine):
    _not_ignored(signum)
    real = runner._simulate
    monkeypatch.setattr(runner, "_simulate", lambda built, observers, engine: real(built, [*observers, SignalAtSample(signum, 200)], engine))
    out = tmp_path / "out"
    assert main([str(PAPER), "--duration", "5", "--no-viz", "--quiet", "--engine", engine, "--out", str(out)]) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"formation-run: interrupted by {signal.Signals(signum).name} at t = ")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["converged"] is False
    expected = "interrupted by the user (SIGINT)" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
    assert summary["stop_reason"] == expected
    result = SimulationResult.load(out / "result.npz")
    assert result.status == "interrupted" and 200 <= len(result.time) < 5001
    assert sorted(summary["files"].values()) == sorted(p.name for p in out.iterdir())


@pytest.mark.parametrize("signum,code", STOPS[1:])
def test_sigterm_and_sighup_end_the_process_with_143_and_129(tmp_path, signum, code):
    # A real process, a real signal from outside, once the loop runs (the event: its first progress line, at
    # which the run is held until the signal: tests/processes.py, so that it cannot end before the signal).
    _not_ignored(signum)
    out = tmp_path / "out"
    child = subprocess.Popen(
        HELD_AT_FIRST_PROGRESS + [str(PAPER), "--out", str(out), "--progress", "always", "--no-figures", "--no-viz",
                                  "--duration", "600"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        line = "x"
        while line and not line.startswith("progress"):  # (EOF: the process ended first)
            line = child.stderr.readline()
        assert line.startswith("progress"), line
        child.send_signal(signum)
        stdout, stderr = child.communicate(timeout=SAFETY)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == code, stderr
    lines = [text for text in stderr.splitlines() if not text.startswith("progress")]
    assert len(lines) == 1 and lines[0].startswith(f"formation-run: interrupted by {signal.Signals(signum).name} at t = ")
    summary = json.loads((out / "summary.json").read_text())
    result = SimulationResult.load(out / "result.npz")
    assert summary["status"] == result.status == "interrupted"
    assert 0 < len(result.time) == summary["samples"] < 600001  # what was simulated until the signal
    assert "interrupted" in stdout  # the summary table still printed


def test_sigterm_stops_a_study_and_keeps_its_rows(tmp_path):
    pd = pytest.importorskip("pandas")
    pytest.importorskip("distributed")
    points = 16
    file = tmp_path / "study.yaml"
    file.write_text(
        f"scenario: {PAPER}\nset: {{simulation.duration: 2.0, outputs.final_window: 0.5}}\n"
        f"vary:\n  controller.epsilon: {{linspace: [2, 20, {points}]}}\n",
        encoding="utf-8",
    )
    out = tmp_path / "out"
    child = subprocess.Popen(
        [sys.executable, "-m", "formation.study.cli", str(file), "--out", str(out), "--workers", "2", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    rows = out / "rows.jsonl"
    # rows.jsonl is written (and flushed) as each batch of runs returns
    _, stderr = signal_when(child, lambda: rows.exists() and len(rows.read_text().splitlines()) >= 2, signal.SIGTERM, poll=0.02)
    assert child.returncode == 143, stderr
    kept = len(rows.read_text().splitlines())
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert lines[-1] == (
        f"formation-study: interrupted by SIGTERM; {kept} rows kept in {out} (run the same command again to run only the rest)"
    ), stderr
    assert "Traceback" not in stderr
    table = pd.read_parquet(out / "results.parquet")  # whole: written under a held signal
    assert len(table) == points and (table["status"] == "completed").sum() == kept
    assert json.loads((out / "study.json").read_text())["interrupted"] is True


# -- formation.signals itself -------------------------------------------------------------------------


def test_a_held_signal_is_delivered_when_the_hold_ends(python_sigint):
    steps = []
    with pytest.raises(KeyboardInterrupt):
        with held():
            os.kill(os.getpid(), signal.SIGINT)
            steps.append("after the signal")  # the block goes on
            time.sleep(0)
            steps.append("end of the block")
    assert steps == ["after the signal", "end of the block"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_holds_nest_and_a_block_that_fails_drops_the_signal(python_sigint):
    outer = SignalHold()
    outer.start()
    with held():
        os.kill(os.getpid(), signal.SIGINT)
    outer.release(deliver=False)  # (the run failed: its error is what stops it)
    with pytest.raises(ValueError):
        with held():
            os.kill(os.getpid(), signal.SIGINT)
            raise ValueError("the writing failed")


def test_stop_on_signals_raises_interrupted_with_the_signals_exit_code():
    _not_ignored(signal.SIGTERM)
    before = signal.getsignal(signal.SIGTERM)
    with stop_on_signals():
        with pytest.raises(Interrupted) as caught:
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):  # (delivered at the next bytecode)
                pass
        assert caught.value.exit_code == 143 and caught.value.name == "SIGTERM"
        with held():  # the partial results being written: a second one asks for what is happening
            os.kill(os.getpid(), signal.SIGTERM)
        with pytest.raises(Interrupted):  # outside a hold, the next one stops what runs (a replay kept open)
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):
                pass
        assert received_signal() == signal.SIGTERM  # the exit code is the first one's
    assert signal.getsignal(signal.SIGTERM) is before


def _signal_and_go_on(signum: int) -> None:
    """Send ``signum`` to this process and run on: a signal neither deferred nor held is raised in here."""
    os.kill(os.getpid(), signum)
    for _ in range(1000):  # (delivered at the next bytecode)
        pass


def test_a_stop_signal_within_a_deferred_block_is_raised_when_the_outermost_block_ends():
    # Without the deferral the signal is raised at the next bytecode after os.kill, inside the block.
    done = []
    with stop_on_signals():
        with pytest.raises(Interrupted) as caught:
            with deferred():
                with deferred():
                    _signal_and_go_on(signal.SIGINT)
                    done.append("inner")
                done.append("outer")  # (the inner block's end delivers nothing: the outer one is not done)
            done.append("after")
        assert done == ["inner", "outer"] and caught.value.name == "SIGINT"
        assert received_signal() == signal.SIGINT
    with stop_on_signals():  # within a hold, the hold's release delivers it (the deferral's end does not)
        with pytest.raises(Interrupted):
            with held():
                with deferred():
                    _signal_and_go_on(signal.SIGINT)
                done.append("held")
    assert done[-1] == "held"


def test_signals_outside_the_main_thread_are_left_alone():
    seen = []

    def work() -> None:
        with stop_on_signals(), held():
            seen.append(signal.getsignal(signal.SIGTERM))

    before = signal.getsignal(signal.SIGTERM)
    thread = threading.Thread(target=work)
    thread.start()
    thread.join()
    assert seen == [before]
