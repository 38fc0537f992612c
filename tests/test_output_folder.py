"""A run's output folder: claimed before the run simulates, written one whole file at a time, summary.json last.

What a hostile world does to it: two runs into one ``--out`` (exactly one runs), a folder that
cannot be written (refused before simulating), a disk that fills while the results are written
(one line, exit 1), a stop signal while they are written (they are written in full first).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import formation.runner as runner
from formation.atomic import atomic_path
from formation.cli import main
from formation.output_folder import CLAIM, OutputDirectoryError, OutputFolder
from formation.results import SimulationResult
from formation.scenario import load_scenario
from processes import HELD_WHILE_THE_RESULT_IS_WRITTEN, SAFETY, signal_when

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.yaml"
REGULATION = ROOT / "scenarios" / "regulation.yaml"
COMMAND = [sys.executable, "-m", "formation.cli"]


def assert_whole(folder: Path, status: str = "completed") -> dict:
    """``summary.json`` lists exactly the folder's files, every array of ``result.npz`` reads, the statuses agree."""
    names = sorted(p.name for p in folder.iterdir())
    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    assert sorted(summary["files"].values()) == names, names
    assert summary["status"] == status
    with np.load(folder / "result.npz") as data:
        arrays = {name: data[name] for name in data.files}
    meta = json.loads(str(arrays["meta"]))
    assert meta["status"] == status and len(arrays["time"]) == summary["samples"]
    assert meta["robots"] == summary["settings"]["robots"]
    return summary


def unwritable(folder: Path):
    """Make ``folder`` unwritable for this process (mode 555; ``chattr +i`` for root); the undo, or skip."""
    folder.chmod(0o555)
    try:
        (folder / "probe").touch()
    except PermissionError:
        return lambda: folder.chmod(0o755)
    (folder / "probe").unlink()
    folder.chmod(0o755)
    if shutil.which("chattr") and subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode == 0:
        return lambda: subprocess.run(["chattr", "-i", str(folder)], check=True)
    pytest.skip("no way to make a folder unwritable for this user here")


# -- the claim --------------------------------------------------------------------------------------


def test_a_claim_makes_or_takes_an_empty_folder_and_finishing_removes_it(tmp_path):
    made = OutputFolder.claim(tmp_path / "a" / "b")
    assert made.created and (made.path / CLAIM).is_file()
    made.write_text("summary.json", "{}")
    made.finish()
    assert sorted(p.name for p in made.path.iterdir()) == ["summary.json"]
    empty = tmp_path / "empty"
    empty.mkdir()
    taken = OutputFolder.claim(empty)
    assert not taken.created
    taken.abandon()
    assert empty.is_dir() and not any(empty.iterdir())  # not ours: left, as it was
    fresh = OutputFolder.claim(tmp_path / "fresh")
    fresh.abandon()
    assert not (tmp_path / "fresh").exists()  # ours and empty: gone


def test_of_many_claims_at_once_exactly_one_wins(tmp_path):
    for trial in range(30):
        target = tmp_path / f"t{trial}"
        if trial % 2:
            target.mkdir()  # an existing empty folder, or none
        barrier = threading.Barrier(6)
        won, refused = [], []

        def claim() -> None:
            barrier.wait()
            try:
                won.append(OutputFolder.claim(target))
            except OutputDirectoryError as error:
                refused.append(str(error))

        threads = [threading.Thread(target=claim) for _ in range(6)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert len(won) == 1 and len(refused) == 5, refused
        won[0].finish()


def test_a_claim_waits_for_another_runs_look_at_it(tmp_path, monkeypatch):
    """Another run that looks at a claim just made (the shared lock by which it tells a live run) before the
    claimer locks it: the claimer waits for that look and wins; the other run is refused. Before, the claimer
    gave up on its lock and neither run won (seen in test_of_many_claims_at_once_exactly_one_wins under load)."""
    import fcntl

    from formation import output_folder

    target = tmp_path / "out"
    looked, done = threading.Event(), threading.Event()
    refused = []

    def look() -> None:  # the other run's look, held for a while: its _owner
        fd = os.open(target / output_folder.CLAIM, os.O_RDONLY)
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        looked.set()
        done.wait(0.3)
        os.close(fd)

    flock = fcntl.flock

    def flock_after_a_look(fd, operation):
        if operation & fcntl.LOCK_EX and not looked.is_set():  # the claim file is made, not yet locked: look now
            threading.Thread(target=look).start()
            looked.wait(30)
            try:
                output_folder.OutputFolder.claim(target)
            except output_folder.OutputDirectoryError as error:
                refused.append(str(error))
        return flock(fd, operation)

    monkeypatch.setattr(output_folder.fcntl, "flock", flock_after_a_look)
    claimed = output_folder.OutputFolder.claim(target)
    done.set()
    assert len(refused) == 1 and "being written by another run" in refused[0], refused
    claimed.finish()


def test_another_runs_folder_is_refused_naming_it(tmp_path):
    live = OutputFolder.claim(tmp_path / "live")
    with pytest.raises(OutputDirectoryError, match=rf"being written by another run \(pid {os.getpid()}\)"):
        OutputFolder.claim(live.path)
    live.finish()
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / CLAIM).write_text("123\n")  # a claim nobody holds: its run was killed
    with pytest.raises(OutputDirectoryError, match="left by a run killed while writing it"):
        OutputFolder.claim(killed)


def test_an_atomic_write_that_fails_leaves_the_old_file(tmp_path):
    path = tmp_path / "result.npz"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(path) as partial:
            partial.write_bytes(b"half")
            raise RuntimeError("stopped midway")
    assert path.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["result.npz"]


def test_result_save_is_whole_or_absent(tmp_path, monkeypatch):
    from formation.runner import simulate_scenario

    _, result, _ = simulate_scenario(load_scenario(PAPER).with_duration(0.05))
    good = result.save(tmp_path / "result.npz")
    before = good.read_bytes()
    real = np.savez

    def savez_then_fail(stream, **arrays):
        real(stream, **dict(list(arrays.items())[:3]))
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez", savez_then_fail)
    with pytest.raises(OSError):
        result.save(good)
    assert good.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["result.npz"]
    loaded = SimulationResult.load(good)
    np.testing.assert_array_equal(loaded.q["1"], result.q["1"])


# -- formation-run and the folder ---------------------------------------------------------------------


def test_two_runs_started_together_into_one_folder_exactly_one_runs(tmp_path):
    for trial in range(3):
        out = tmp_path / f"out{trial}"
        runs = [
            subprocess.Popen(COMMAND + [str(scenario), "--duration", "0.3", "--no-viz", "--quiet", "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for scenario in (PAPER, REGULATION)
        ]
        outcomes = [(run.wait(timeout=SAFETY), run.stderr.read(), run.stdout.read()) for run in runs]
        codes = sorted(code for code, _, _ in outcomes)
        assert codes == [0, 2], outcomes
        winner = ("paper", "regulation")[[code for code, _, _ in outcomes].index(0)]
        refusal = next(err for code, err, _ in outcomes if code == 2)
        assert len(refusal.splitlines()) == 1 and "Traceback" not in refusal
        assert "being written by another run" in refusal or "exists and is not empty" in refusal
        summary = assert_whole(out)
        assert summary["scenario"]["name"] == winner  # one run's files, not a mix


def test_a_folder_that_cannot_be_written_is_refused_before_simulating(tmp_path, monkeypatch, capsys):
    simulated = []
    monkeypatch.setattr(runner, "_simulate", lambda *args: simulated.append(args))
    out = tmp_path / "locked"
    out.mkdir()
    undo = unwritable(out)
    try:
        code = main([str(PAPER), "--no-viz", "--out", str(out)])
    finally:
        undo()
    err = capsys.readouterr().err
    assert code == 2 and not simulated
    assert err.count("\n") == 1 and f"cannot write into the output directory {out}" in err
    assert not any(out.iterdir())


def test_a_disk_that_fills_while_writing_is_one_line_and_exit_1(tmp_path, monkeypatch, capsys):
    def full(self, path):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(SimulationResult, "save", full)
    out = tmp_path / "out"
    code = main([str(PAPER), "--duration", "0.05", "--no-viz", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1
    assert f"cannot write the results into {out}: No space left on device" in err
    assert not out.exists()  # nothing was written: the folder it made is gone


def test_write_output_folder_writes_what_run_scenario_writes(tmp_path):
    scenario = load_scenario(PAPER).with_duration(0.2)
    ran = runner.run_scenario(scenario, tmp_path / "run", replay=True)
    built, result, _ = runner.simulate_scenario(scenario)
    written = runner.write_output_folder(tmp_path / "written", built, result, wall_time=1.5, replay=True)
    assert sorted(written.paths) == sorted(ran.paths)
    assert_whole(written.out_dir)
    assert written.summary["wall_time"] == 1.5
    same = {k: v for k, v in written.summary.items() if k != "wall_time"}
    assert same == {k: v for k, v in ran.summary.items() if k != "wall_time"}
    with np.load(ran.out_dir / "result.npz") as a, np.load(written.out_dir / "result.npz") as b:
        assert a.files == b.files and all(np.array_equal(a[n], b[n]) for n in a.files if n != "meta")


# -- a stop signal while the folder is written ----------------------------------------------------------


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_signal_while_writing_waits_for_the_whole_folder(tmp_path, monkeypatch, capsys, signum):
    # The signal is sent from inside the writing (the event: result.npz is being saved), to this process.
    if signal.getsignal(signum) is signal.SIG_IGN:
        pytest.skip(f"{signal.Signals(signum).name} is ignored here (nohup): it stays ignored")
    before = signal.getsignal(signal.SIGTERM)
    real = SimulationResult.save

    def save_after_a_signal(self, path):
        os.kill(os.getpid(), signum)
        return real(self, path)

    monkeypatch.setattr(SimulationResult, "save", save_after_a_signal)
    out = tmp_path / "out"
    code = main([str(PAPER), "--duration", "0.3", "--no-viz", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 128 + signum
    name = signal.Signals(signum).name
    assert err == f"formation-run: interrupted by {name} while the results were written; they were written in full to {out}\n"
    assert_whole(out, "completed")
    assert signal.getsignal(signal.SIGTERM) is before  # main() put the handlers back


def test_ctrl_c_after_a_long_run_never_leaves_a_corrupt_result(tmp_path):
    # The reproducer: a 400 s paper run, SIGINT once the results are being written (the event:
    # result.npz's temporary file appears; the child holds the write there until the signal has come,
    # tests/processes.py). Before, result.npz was cut short ("EOF: reading array data").
    out = tmp_path / "out"
    child = subprocess.Popen(HELD_WHILE_THE_RESULT_IS_WRITTEN + [str(PAPER), "--duration", "400", "--no-viz", "--quiet",
                                                                 "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, err = signal_when(child, lambda: bool(list(out.glob(".result.*"))), signal.SIGINT, poll=0.001)
    assert child.returncode == 130, err
    assert err.strip().splitlines() == [
        f"formation-run: interrupted by SIGINT while the results were written; they were written in full to {out}"
    ]
    summary = assert_whole(out)
    assert summary["samples"] == 400001
