"""A hostile user's inputs: seeded mutants of every shipped scenario and study, each checked or run briefly.

Every mutant (tests/fuzz_mutants.py: one value replaced by an extreme or a wrong type, a key
deleted, renamed or written twice, a list emptied or doubled) goes through
``formation-run --check`` or ``formation-study --check``; the scenarios that pass are then
run for 0.02 s (on the compiled path or the per-robot one, in turn). What must hold, whatever
the input:

* the exit code is 0 (valid), 1 (the run diverged, or failed once started) or 2 (refused);
  never a crash or another code, and no job outlasts :data:`JOB_LIMIT`;
* nothing prints a traceback;
* a refusal is one line naming the file and the key path;
* a run's output folder is whole: ``summary.json`` lists exactly the files there, ``result.npz``
  reads in full, its status is the exit code's; a refused run leaves no folder.

The jobs run in a worker process (tests/fuzz_worker.py), in-process there, one after the
other: a job that aborts the process is reported as such, and a new worker takes the rest.
``FORMATION_FUZZ_SEED`` and ``FORMATION_FUZZ_COUNT`` change the seed and the number of
scenario mutants (a quarter as many study mutants).
"""

from __future__ import annotations

import json
import os
import queue
import re
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from fuzz_mutants import Mutant, scenario_mutants, study_mutants

SEED = int(os.environ.get("FORMATION_FUZZ_SEED", "2027"))
COUNT = int(os.environ.get("FORMATION_FUZZ_COUNT", "200"))
WORKER = Path(__file__).with_name("fuzz_worker.py")
#: s a job may take: a bound only a hang or an unrefused huge size reaches (a 0.02 s run takes well under 1 s)
JOB_LIMIT = 120.0
EXIT_CODES = {0, 1, 2}
#: ``<file>: <key path>: ...`` as the scenario and study loaders write it (``robots[1].initial.q``,
#: ``tune.params['controller.lam'].high``)
KEY_PATH = re.compile(r"\.ya?ml: (?:[A-Za-z_][\w\-]*)(?:\[\d+\]|\['[^']*'\]|\.[\w\-]+)*(?: \(.*?\))?: ")


@dataclass
class Job:
    """One command of one mutant, and what it gave."""

    mutant: Mutant
    command: str  # "run" or "study"
    args: list[str]
    out: Path | None = None  # the run's output folder, if it simulates
    code: int | str | None = None
    stdout: str = ""
    stderr: str = ""
    notes: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        return f"{self.mutant.describes} [{self.mutant.name}, {' '.join(self.args[1:])}] -> {self.code}"


class Worker:
    """tests/fuzz_worker.py, asked one job at a time; restarted after a job that killed it."""

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        self.process: subprocess.Popen | None = None

    def _start(self) -> None:
        self.process = subprocess.Popen(
            [sys.executable, str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, env=self.env,
        )
        self.lines: queue.Queue = queue.Queue()
        self.log: list[str] = []
        process = self.process

        def read(stream, sink) -> None:
            for line in iter(stream.readline, ""):
                sink(line)
            sink(None)

        threading.Thread(target=read, args=(process.stdout, self.lines.put), daemon=True).start()
        threading.Thread(target=read, args=(process.stderr, lambda line: line and self.log.append(line)), daemon=True).start()

    def ask(self, job: Job) -> None:
        if self.process is None or self.process.poll() is not None:
            self._start()
        self.process.stdin.write(json.dumps({"command": job.command, "args": job.args}) + "\n")
        self.process.stdin.flush()
        try:
            line = self.lines.get(timeout=JOB_LIMIT)
        except queue.Empty:
            self.process.kill()
            self.process.wait()
            job.code = f"no answer within {JOB_LIMIT:g} s"
            return
        if line is None:  # the job killed the worker
            self.process.wait()
            job.code = f"worker died ({self.process.returncode})"
            job.stderr = "".join(self.log[-20:])
            return
        answer = json.loads(line)
        job.code, job.stdout, job.stderr = answer["code"], answer["stdout"], answer["stderr"]

    def close(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.stdin.close()
            self.process.wait(timeout=60)


@pytest.fixture(scope="module")
def jobs(tmp_path_factory) -> list[Job]:
    folder = tmp_path_factory.mktemp("fuzz")
    env = {**os.environ, "FORMATION_CODEGEN": "0", "FORMATION_THREADS": "1", "FORMATION_FIGURE_PROCESS": "0"}
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parent), env.get("PYTHONPATH", "")])
    worker = Worker(env)
    done: list[Job] = []
    try:
        for k, mutant in enumerate(scenario_mutants(SEED, COUNT) + study_mutants(SEED, max(COUNT // 4, 1))):
            path = folder / mutant.name
            path.write_text(mutant.text, encoding="utf-8")
            if mutant.name.startswith("study"):
                job = Job(mutant, "study", [str(path), "--check"])
                worker.ask(job)
                done.append(job)
                continue
            check = Job(mutant, "run", [str(path), "--check"])
            worker.ask(check)
            done.append(check)
            if check.code != 0:
                continue
            out = folder / f"out-{k:03d}"
            # a mutant of the duration runs as written; the others for 0.02 s
            duration = [] if mutant.path.startswith("simulation") and "duration" in mutant.path else ["--duration", "0.02"]
            engine = "auto" if k % 2 == 0 else "reference"
            run = Job(mutant, "run", [str(path), *duration, "--no-viz", "--quiet", "--engine", engine, "--out", str(out)], out=out)
            worker.ask(run)
            done.append(run)
    finally:
        worker.close()
    return done


def _failures(jobs: list[Job], check) -> list[str]:
    found = []
    for job in jobs:
        problem = check(job)
        if problem:
            found.append(f"{job}: {problem}")
    return found


def _report(failures: list[str], what: str) -> str:
    return f"{len(failures)} mutants {what}:\n" + "\n".join(failures[:60])


def test_every_exit_code_is_one_of_0_1_2(jobs):
    def check(job: Job) -> str:
        if job.code in EXIT_CODES:
            return ""
        return (job.stderr.strip().splitlines() or ["(nothing on stderr)"])[-1][:300]

    failures = _failures(jobs, check)
    assert not failures, _report(failures, "exited otherwise")


def test_no_traceback(jobs):
    def check(job: Job) -> str:
        text = job.stdout + job.stderr
        if "Traceback" in text or (isinstance(job.code, str) and job.code.startswith("raised")):
            return next((line for line in text.splitlines() if "Error" in line), text[-300:])[:300]
        return ""

    failures = _failures(jobs, check)
    assert not failures, _report(failures, "printed a traceback")


def test_a_refusal_is_one_line_with_the_file_and_the_key_path(jobs):
    def check(job: Job) -> str:
        if job.code != 2:
            return ""
        lines = [line for line in job.stderr.splitlines() if line.strip()]
        errors = [line for line in lines if ": error: " in line]
        others = [line for line in lines if ": error: " not in line and ": warning" not in line and ": note: " not in line]
        if len(errors) != 1 or others:
            return f"{len(errors)} error lines and {len(others)} others: {(others or errors or [''])[0][:300]}"
        if not KEY_PATH.search(errors[0]):
            return f"no key path: {errors[0][:300]}"
        return ""

    failures = _failures(jobs, check)
    assert not failures, _report(failures, "refused otherwise than with one line naming the file and the key path")


def test_output_folders_are_whole_or_absent(jobs):
    def check(job: Job) -> str:
        if job.out is None or job.code not in EXIT_CODES:
            return ""
        if job.code == 2:
            return f"refused, yet {job.out} exists" if job.out.exists() else ""
        if not job.out.is_dir():
            return "no output folder"
        names = sorted(p.name for p in job.out.iterdir())
        if "summary.json" not in names:
            return f"no summary.json; the folder holds {names}"
        summary = json.loads((job.out / "summary.json").read_text(encoding="utf-8"))
        if sorted(summary["files"].values()) != names:
            return f"summary.json lists {sorted(summary['files'].values())}, the folder holds {names}"
        expected = {0: "completed", 1: "diverged"}[job.code]
        if summary["status"] != expected:
            return f"exit {job.code} but status {summary['status']!r}"
        with np.load(job.out / "result.npz") as data:
            arrays = {name: data[name] for name in data.files}  # every array read in full
            meta = json.loads(str(arrays["meta"]))
        if meta["status"] != summary["status"] or len(arrays["time"]) != summary["samples"]:
            return "result.npz and summary.json disagree"
        return ""

    failures = _failures(jobs, check)
    assert not failures, _report(failures, "left a folder that is not whole")


def test_the_fuzzer_reaches_every_outcome(jobs):
    # What the assertions above stand on: mutants refused, valid ones checked, runs simulated.
    codes = [job.code for job in jobs]
    assert codes.count(2) > len(jobs) // 10
    # about one mutant in ten is valid (most changes are destructive): how many that is depends on the seed and
    # on how the mutants fall over the shipped scenarios, so the bound is a share of the mutants, not a count
    checked = [job for job in jobs if job.command == "run" and job.out is None]
    valid = [job for job in checked if job.code == 0]
    assert len(valid) >= len(checked) // 20
    assert all(any(run.out is not None and run.mutant is job.mutant for run in jobs) for job in valid)  # each one ran
    assert sum(1 for job in jobs if job.out is not None and job.code == 0) >= len(valid) // 2
    assert any(job.command == "study" and job.code == 0 for job in jobs)
    assert any(job.command == "study" and job.code == 2 for job in jobs)
