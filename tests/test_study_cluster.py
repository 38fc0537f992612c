"""A study on a real cluster: a ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1, started as a user
would start them, give the table the embedded LocalCluster gives."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")
pd = pytest.importorskip("pandas")

from formation.study import StudyReport, parse_study, run_study

from sockets import listening_sockets

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.yaml"
#: columns that depend on the machine, not on the point
TIMING = ["wall_time", "worker"]
#: s: bounds only a hung process reaches (the waits end on events: the scheduler's line, the workers' registration)
SAFETY = 180.0

STUDY = f"""
scenario: {PAPER}
seed: 5
set: {{simulation.duration: 0.4, outputs.final_window: 0.2, outputs.figures: false}}
vary:
  controller.epsilon: [5.0, 10.0, 20.0]
random:
  samples: 24
  keys:
    robots[2].initial.q: {{uniform: [-0.5, 0.5]}}
    robots[4].initial.v: {{normal: [0, 0.3]}}
metrics: [leader_error.final_window_max, formation_errors.*.final_window_max, formation_errors.1-2.final]
"""


def _environment() -> dict:
    return os.environ | {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


class Scheduler:
    """``dask scheduler`` on 127.0.0.1 and a free port; :attr:`address` once it has said where it listens."""

    def __init__(self, log: Path) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--dashboard-address", "127.0.0.1:0"],  # (its HTTP routes too: loopback only)
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_environment(), cwd=ROOT,
        )
        self.address: str | None = None
        self._ready = threading.Event()
        self._log = log
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        # every line is drained (a full pipe would stop the scheduler); the address line sets the event
        with open(self._log, "w", encoding="utf-8") as log:
            for line in self.process.stderr:
                log.write(line)
                found = re.search(r"Scheduler at:\s*(tcp://127\.0\.0\.1:\d+)", line)
                if found and self.address is None:
                    self.address = found.group(1)
                    self._ready.set()
        self._ready.set()  # the scheduler ended: wake the waiter, which sees no address

    def wait(self) -> str:
        assert self._ready.wait(SAFETY), "the scheduler said nothing"
        assert self.address, f"the scheduler ended without listening: {self._log.read_text()}"
        return self.address


def start_worker(address: str, name: str, log: Path) -> subprocess.Popen:
    with open(log, "w", encoding="utf-8") as stream:
        return subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--nworkers", "1",
             "--host", "127.0.0.1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0", "--name", name],
            stdout=stream, stderr=subprocess.STDOUT, env=_environment(), cwd=ROOT,
        )


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@pytest.fixture
def cluster(tmp_path):
    """The address of a scheduler with two worker processes (each one thread), and the processes started."""
    scheduler = Scheduler(tmp_path / "scheduler.log")
    workers = []
    try:
        address = scheduler.wait()
        workers = [start_worker(address, f"worker-{k}", tmp_path / f"worker-{k}.log") for k in range(2)]
        yield address, [scheduler.process, *workers]
    finally:
        for process in workers:
            stop(process)
        stop(scheduler.process)


def test_a_study_on_a_dask_scheduler_with_two_workers_equals_the_local_clusters(tmp_path, cluster):
    file = tmp_path / "study.yaml"
    file.write_text(STUDY, encoding="utf-8")
    remote_report = StudyReport()
    # workers=2: run_study waits until both have registered with the scheduler (Client.wait_for_workers)
    address, processes = cluster
    remote = run_study(parse_study(STUDY, file), out=tmp_path / "remote", scheduler=address, workers=2, report=remote_report)
    local = run_study(parse_study(STUDY, file), out=tmp_path / "local", workers=2)
    # past CLIENT_POINTS points: validated on the workers and kept there for their runs (formation.study.task.KeptTask)
    from formation.study.run import CLIENT_POINTS

    assert remote_report.ran == 72 > CLIENT_POINTS and set(remote["status"]) == {"completed"}
    pd.testing.assert_frame_equal(remote.drop(columns=TIMING), local.drop(columns=TIMING))
    # the scheduler, the nannies and their workers listen on the loopback only
    import psutil

    tree = [psutil.Process(p.pid) for p in processes]
    tree += [child for process in tree for child in process.children(recursive=True)]
    sockets = [socket for process in tree for socket in listening_sockets(process.pid)]
    assert sockets and all(host == "127.0.0.1" for host, _ in sockets), sockets
