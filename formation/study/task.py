"""The runs of a study, as they execute on a Dask worker: build, simulate (compiled path), return each row.

A worker parses each URDF and builds each team's compiled models once
(:mod:`formation.study.team`); each run sets only its point's numbers.

A Dask task is a batch of runs (:func:`run_batch`, sized by
:mod:`formation.study.batches`), each run one :func:`run_task`.

The task never raises for something the run did: a diverged run is a row
with ``status = "diverged"`` and the simulator's reason; an exception while
building or simulating is a row with ``status = "error"`` and the exception's
message (a scenario error that only the build finds, such as a gain of the
wrong size for the URDF, reads as formation-run prints it). Only the loss of
the worker itself is left to Dask, which runs the task again elsewhere.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..scenario import Scenario, ScenarioError


#: A summary's sections that a run reduced to its errors does not compute (``*``: any section).
WHOLE_SUMMARY = ("margins_along_run", "stability_check", "gains", "*")


@dataclass(frozen=True)
class RunTask:
    """What a worker needs for one run (pickled to it).

    Attributes:
        key: the point's row key (:func:`formation.study.points.scenario_hash`).
        scenario: the validated scenario of the point.
        metrics: dotted paths into ``summary.json`` to put in the row.
        engine: ``auto`` / ``fast`` / ``reference``.
        keep: ``none`` (nothing written), ``summary`` (``runs/<key>/summary.json``)
            or ``all`` (formation-run's whole output folder in ``runs/<key>/``).
        runs_dir: the study's ``runs/`` folder (used unless ``keep == "none"``).
    """

    key: str
    scenario: Scenario
    metrics: tuple[str, ...]
    engine: str = "auto"
    keep: str = "none"
    runs_dir: str | None = None


def task_for(spec, item, out_dir: Path) -> RunTask:
    """The task of one resolved point (:class:`formation.study.points.ResolvedPoint`) of study ``spec``,
    writing (``keep``) into ``out_dir/runs``."""
    return RunTask(item.key, item.scenario, spec.metrics, spec.engine, spec.keep, str((out_dir / "runs").resolve()))


def run_batch(tasks: tuple[RunTask, ...]) -> list[tuple[dict, float]]:
    """Run ``tasks`` one after the other: ``(row, seconds)`` each, ``seconds`` the whole :func:`run_task` (build and all).

    The rows come back together, with the task: a worker that dies mid-batch
    returns none of them, and the scheduler runs the whole batch again.
    """
    out = []
    for task in tasks:
        start = time.perf_counter()
        row = run_task(task)  # looked up at each call: tests replace it on the workers
        out.append((row, time.perf_counter() - start))
    return out


def run_task(task: RunTask) -> dict:
    """Run ``task`` and return its row: ``key``, the metrics, ``status``, ``converged``, ``wall_time``, ``reason``, ``worker``."""
    row: dict[str, Any] = {"key": task.key, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        summary = _run(task)
    except ScenarioError as error:  # found by the build: the scenario's message without a line (of the point's text, not the file's)
        row.update(status="error", converged=False, wall_time=math.nan, reason=f"{error.file}: {error.path}: {error.detail}")
        for metric in task.metrics:
            row[metric] = math.nan
        return row
    except Exception as error:  # noqa: BLE001 - whatever a run raises is its row's reason, never a lost row
        row.update(status="error", converged=False, wall_time=math.nan, reason=f"{type(error).__name__}: {error}")
        for metric in task.metrics:
            row[metric] = math.nan
        return row
    row.update(
        status=summary["status"],
        converged=bool(summary["converged"]),
        wall_time=float(summary["wall_time"]),
        reason=summary.get("stop_reason") or "",
    )
    for metric in task.metrics:
        row[metric] = metric_value(summary, metric)
    return row


def _run(task: RunTask) -> dict:
    if task.keep == "all":
        from ..runner import run_scenario

        target = _fresh_dir(task)
        return run_scenario(task.scenario, target, engine=task.engine).summary
    from ..runner import simulate_scenario
    from .team import worker_teams

    # The worker's parsed URDFs and compiled teams: only the point's numbers are set (formation.study.team).
    # The whole summary for a summary kept or a metric that reads its checks; else only the errors: no
    # margins along the run or pre-check (each may cost a run's time), and the compiled loop reduces the
    # run to its errors as it goes, in constant memory whatever the duration (formation.run_errors).
    whole = task.keep == "summary" or any(metric.split(".")[0] in WHOLE_SUMMARY for metric in task.metrics)
    _, _, summary = simulate_scenario(task.scenario, engine=task.engine, teams=worker_teams(), margins=whole,
                                      precheck=whole, reduced=not whole)
    if task.keep == "summary":
        from ..atomic import write_bytes_atomically
        from ..json_values import strict_json

        target = _fresh_dir(task)
        target.mkdir(parents=True, exist_ok=True)
        text = json.dumps(strict_json(summary), indent=2, allow_nan=False) + "\n"
        write_bytes_atomically(target / "summary.json", text.encode("utf-8"))  # whole or absent, also if the worker dies here
    return summary


def _fresh_dir(task: RunTask) -> Path:
    """``runs/<key>``, emptied: a folder left there is from an attempt whose worker died (its row was never written)."""
    target = Path(task.runs_dir or "runs") / task.key
    if target.exists():
        shutil.rmtree(target)
    return target


def metric_value(summary: dict, metric: str) -> Any:
    """The value at dotted path ``metric`` of a summary; ``*`` is the largest over a section's entries.

    Missing sections (``lyapunov`` of a tracking run) and non-finite values
    give NaN; booleans and strings are returned as they are.
    """
    values = [summary]
    for part in metric.split("."):
        nxt = []
        for value in values:
            if not isinstance(value, dict):
                continue
            if part == "*":
                nxt.extend(value.values())
            elif part in value:
                nxt.append(value[part])
        values = nxt
    if not values:
        return math.nan
    if len(values) == 1 and isinstance(values[0], (bool, str)):
        return values[0]
    numbers = [float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan for v in values]
    numbers = [math.nan if v is None else v for v in numbers]
    if any(math.isnan(v) for v in numbers):
        return math.nan
    return max(numbers)

