"""``formation-study`` as a user runs it: Ctrl-C then resume, and an existing ``dask scheduler`` with two ``dask worker`` s."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")
pd = pytest.importorskip("pandas")

from output import CollectedOutput

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.yaml"
STUDY = [sys.executable, "-m", "formation.study.cli"]
#: bounds that only a hung child reaches (every wait below ends on an event)
SAFETY = 180.0


def collect(stream) -> CollectedOutput:
    output = CollectedOutput()

    def read() -> None:
        for line in iter(stream.readline, ""):
            output.add(line)
        output.close()

    threading.Thread(target=read, daemon=True).start()
    return output


def rows_on_disk(folder: Path) -> int:
    path = folder / "rows.jsonl"
    return len(path.read_text().splitlines()) if path.exists() else 0


def test_ctrl_c_keeps_the_finished_rows_and_a_rerun_runs_only_the_rest(tmp_path):
    points = 30
    file = tmp_path / "study.yaml"
    file.write_text(
        # 2 s each: the runs left when the third row is written take half a second or more, Ctrl-C a few ms to arrive
        f"scenario: {PAPER}\nset: {{simulation.duration: 2.0, outputs.final_window: 0.5}}\n"
        f"vary:\n  controller.epsilon: {{linspace: [2, 20, {points}]}}\n",
        encoding="utf-8",
    )
    out = tmp_path / "out"
    child = subprocess.Popen(
        [*STUDY, str(file), "--out", str(out), "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    stderr = collect(child.stderr)
    try:
        deadline = time.monotonic() + SAFETY
        while rows_on_disk(out) < 3 and child.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)  # rows.jsonl is written (and flushed) as each batch of runs returns
        assert rows_on_disk(out) >= 3, stderr.text
        child.send_signal(signal.SIGINT)
        assert child.wait(timeout=SAFETY) == 130, stderr.text
    finally:
        if child.poll() is None:
            child.kill()
    stderr.wait_closed(SAFETY)
    assert "Traceback" not in stderr.text, stderr.text
    kept = rows_on_disk(out)
    assert 3 <= kept < points
    line = stderr.first_line(lambda text: "interrupted;" in text, 1)
    assert line == f"formation-study: interrupted; {kept} rows kept in {out} (run the same command again to run only the rest)"
    table = pd.read_parquet(out / "results.parquet")  # the table of what was finished, written on Ctrl-C
    assert len(table) == points and (table["status"] == "completed").sum() == kept
    assert set(table["status"]) <= {"completed", "missing"}
    assert json.loads((out / "study.json").read_text())["interrupted"] is True
    first_rows = {row["key"]: row for row in map(json.loads, (out / "rows.jsonl").read_text().splitlines())}

    again = subprocess.run([*STUDY, str(file), "--out", str(out), "--workers", "2", "--quiet"], capture_output=True, text=True, timeout=SAFETY)
    assert again.returncode == 0, again.stderr
    assert f"formation-study: {kept} of {points} points already have a row in {out}; running the other {points - kept}" in again.stderr
    assert f"{points - kept} run now, {kept} already in the folder" in again.stdout
    rows = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]
    assert len(rows) == points and len({row["key"] for row in rows}) == points  # nothing run twice
    assert all(rows[k] == first_rows[rows[k]["key"]] for k in range(kept))  # the kept rows as they were
    final = pd.read_parquet(out / "results.parquet")
    assert len(final) == points and set(final["status"]) == {"completed"}


def test_an_existing_scheduler_and_two_workers_run_the_study(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    scheduler = subprocess.Popen(
        [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env,
    )
    workers: list[subprocess.Popen] = []
    try:
        log = collect(scheduler.stderr)
        line = log.first_line(lambda text: "Scheduler at:" in text, SAFETY)
        assert line is not None, log.text
        address = line.split("Scheduler at:")[1].strip()
        assert address.startswith("tcp://127.0.0.1:")
        for name in ("w1", "w2"):
            workers.append(
                subprocess.Popen(
                    [sys.executable, "-m", "dask", "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                     "--host", "127.0.0.1", "--name", name],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                )
            )
        with distributed.Client(address, timeout=SAFETY, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=SAFETY)
        file = tmp_path / "study.yaml"
        file.write_text(
            f"scenario: {PAPER}\nseed: 4\nset: {{simulation.duration: 0.5}}\n"
            "random:\n  samples: 6\n  keys:\n    robots[4].initial.q: {uniform: [-0.4, 0.4]}\n",
            encoding="utf-8",
        )
        done = subprocess.run(
            [*STUDY, str(file), "--out", str(tmp_path / "out"), "--scheduler", address, "--quiet"],
            capture_output=True, text=True, timeout=SAFETY,
        )
        assert done.returncode == 0, done.stderr
        assert "6 points: 6 completed" in done.stdout
        table = pd.read_parquet(tmp_path / "out" / "results.parquet")
        pids = {int(worker.split(":")[1]) for worker in table["worker"]}
        assert pids <= {w.pid for w in workers}, (pids, [w.pid for w in workers])  # run by those workers, not a local cluster
    finally:
        for process in workers + [scheduler]:
            process.terminate()
        for process in workers + [scheduler]:
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()


def test_unreachable_scheduler_is_bad_input(tmp_path):
    import socket

    with socket.socket() as probe:  # a port nobody listens on (bound, never listening)
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        file = tmp_path / "study.yaml"
        file.write_text(f"scenario: {PAPER}\nset: {{simulation.duration: 0.1}}\n", encoding="utf-8")
        done = subprocess.run(
            [*STUDY, str(file), "--out", str(tmp_path / "out"), "--scheduler", f"tcp://127.0.0.1:{port}", "--quiet"],
            capture_output=True, text=True, timeout=SAFETY, env={**os.environ, "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "3s"},
        )
    assert done.returncode == 2, done.stderr
    assert f"formation-study: error: cannot reach the Dask scheduler at 'tcp://127.0.0.1:{port}'" in done.stderr
    assert "Traceback" not in done.stderr
