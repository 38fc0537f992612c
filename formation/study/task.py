"""The runs of a study, as they execute on a Dask worker: build, simulate (compiled path), return each row.

A worker parses each URDF and builds each team's compiled models once
(:mod:`formation.study.team`); each run sets only its point's numbers.

A Dask task is a batch of runs (:func:`run_batch`, sized by
:mod:`formation.study.batches`), each run one :func:`run_task`; consecutive
points that differ in their starts only and read only their errors run side
by side instead, one call of the compiled loop per block for all of them
(:func:`run_starts`), each row the same as alone.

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

    @property
    def robot_steps(self) -> float:
        """Robots × integration steps of the run (what the batches take its time to be proportional to)."""
        return robot_steps_of(self.scenario)


@dataclass(frozen=True)
class KeptTask:
    """A point validated on a worker and kept there: entry ``at`` of chunk ``chunk``.

    A large study's points are validated on the workers, in chunks
    (:func:`formation.study.points.resolve_points`); each chunk's resolved
    points stay in the memory of the worker that made them, the client
    holding only its future and each point's key and robot-steps
    (:func:`point_keys`). The run's task takes the chunk as a Dask
    dependency (:func:`run_kept`): on that worker the scenario is not copied,
    and never goes through the client. A worker that dies takes its chunks
    along, and Dask validates them again where the runs go.

    Attributes: as :class:`RunTask`'s, ``chunk`` and ``at`` in place of the
    scenario; ``robot_steps`` its run's robots × integration steps.
    """

    key: str
    chunk: int
    at: int
    robot_steps: float
    metrics: tuple[str, ...]
    engine: str = "auto"
    keep: str = "none"
    runs_dir: str | None = None


def robot_steps_of(scenario: Scenario) -> float:
    """Robots × integration steps of ``scenario``'s run."""
    return len(scenario.robots) * scenario.simulation.duration / scenario.simulation.step


def point_keys(chunk: list) -> list[tuple[str, float] | None]:
    """Each point of a chunk of resolved points (``None``: invalid) as its row key and robot-steps: what the client
    needs of a chunk kept on its worker (:class:`KeptTask`)."""
    return [None if item is None else (item.key, robot_steps_of(item.scenario)) for item in chunk]


def run_kept(chunks: dict, tasks: tuple) -> list[tuple[dict, float]]:
    """:func:`run_batch` of ``tasks``, :class:`RunTask` s or :class:`KeptTask` s, the latter's scenarios from
    ``chunks`` (``{chunk: [ResolvedPoint | None, ...]}``, Dask's dependencies of the task)."""
    return run_batch(tuple(
        RunTask(task.key, chunks[task.chunk][task.at].scenario, task.metrics, task.engine, task.keep, task.runs_dir)
        if isinstance(task, KeptTask) else task
        for task in tasks
    ))


def task_for(spec, item, out_dir: Path) -> RunTask:
    """The task of one resolved point (:class:`formation.study.points.ResolvedPoint`) of study ``spec``,
    writing (``keep``) into ``out_dir/runs``."""
    return RunTask(item.key, item.scenario, spec.metrics, spec.engine, spec.keep, runs_dir(out_dir))


def runs_dir(out_dir: Path) -> str:
    """The ``runs/`` folder of a study folder, absolute (a worker may run elsewhere)."""
    return str((Path(out_dir) / "runs").resolve())


def run_batch(tasks: tuple[RunTask, ...]) -> list[tuple[dict, float]]:
    """Run ``tasks``: ``(row, seconds)`` each, ``seconds`` the point's whole time on the worker (build and all).

    Consecutive points that differ in their starts only and read only their
    errors (:func:`side_by_side_groups`) run together (:func:`run_starts`);
    every other point is one :func:`run_task`. The rows come back together,
    with the task: a worker that dies mid-batch returns none of them, and the
    scheduler runs the whole batch again.
    """
    out = []
    for group in side_by_side_groups(tasks):
        if len(group) > 1:
            out.extend(run_starts(group))
            continue
        start = time.perf_counter()
        row = run_task(group[0])  # looked up at each call: tests replace it on the workers
        out.append((row, time.perf_counter() - start))
    return out


def side_by_side_groups(tasks) -> list[list[RunTask]]:
    """``tasks`` in order, consecutive ones grouped where they may run side by side: reduced to their errors
    (``keep: none``, no metric of :data:`WHOLE_SUMMARY`), on the compiled loop, their scenarios equal but for
    the robots' initial states (and their metrics and engine equal)."""
    from ..scenario.build import same_but_starts

    groups: list[list[RunTask]] = []
    previous = None  # the previous task, if it may run beside others
    for task in tasks:
        joins = task.keep == "none" and task.engine != "reference" and not _whole_summary(task)
        if (joins and previous is not None and (task.engine, task.metrics) == (previous.engine, previous.metrics)
                and same_but_starts(task.scenario, previous.scenario)):
            groups[-1].append(task)
        else:
            groups.append([task])
        previous = task if joins else None
    return groups


def run_starts(tasks: list[RunTask]) -> list[tuple[dict, float]]:
    """Points of one team that differ in their starts only (:func:`side_by_side_groups`): built once
    (:meth:`formation.study.team.TeamCache.build`; each other point that build with its own starts,
    :func:`~formation.scenario.build.with_starts`) and run side by side
    (:meth:`formation.compiled.CompiledFormation.run_reduced_many`); a point whose build or run fails, or
    that the kept build does not serve, is its own row as :func:`run_task` makes it.

    A row's ``wall_time`` is its share of the seconds the runs took together; its seconds, its build and
    that share.
    """
    from ..errors import FastPathUnsupportedError
    from ..runner import summarize
    from ..scenario.build import with_starts
    from .team import worker_teams

    teams = worker_teams()
    rows: list[dict | None] = [None] * len(tasks)
    seconds = [0.0] * len(tasks)
    built: dict[int, Any] = {}
    team = None  # the first build that read its starts for the states alone: the others' starts are set on it
    for i, task in enumerate(tasks):
        start = time.perf_counter()
        try:
            if team is not None:  # (the scenarios are equal but for their starts: side_by_side_groups)
                built[i] = with_starts(team, task.scenario)
            else:
                built[i] = teams.build(task.scenario, precheck=False)
                team = None if built[i].reads_initial else built[i]
        except Exception as error:  # noqa: BLE001 - the point's row, as run_task makes it
            rows[i] = error_row(task, error)
        seconds[i] = time.perf_counter() - start
    shared = [i for i in built if built[i].controller is built[min(built)].controller] if built else []
    if len(shared) > 1:
        first = built[shared[0]]
        start = time.perf_counter()
        try:
            fast = teams.fast(first.controller)
            runs = fast.run_reduced_many(first.settings, [built[i].initial for i in shared], first.imperfections,
                                         final_window=first.scenario.outputs.final_window)
        except FastPathUnsupportedError:  # (auto: the reference path, each alone below)
            runs = None
        except Exception as error:  # noqa: BLE001 - whatever the runs raise is each one's reason
            runs = None
            for i in shared:
                rows[i] = error_row(tasks[i], error)
        if runs is not None:
            share = (time.perf_counter() - start) / len(shared)
            for i, (tail, errors) in zip(shared, runs):
                summary = summarize(built[i], tail, share, margins=False, errors=errors)
                rows[i] = summary_row(tasks[i], summary)
                seconds[i] += share
    for i, task in enumerate(tasks):  # the points not run together: each alone, on its own build
        if rows[i] is None:
            start = time.perf_counter()
            rows[i] = _guarded_row(task, lambda task=task, i=i: _simulated(task, built[i]))
            seconds[i] += time.perf_counter() - start
    return list(zip(rows, seconds))


def run_task(task: RunTask) -> dict:
    """Run ``task`` and return its row: ``key``, the metrics, ``status``, ``converged``, ``wall_time``, ``reason``, ``worker``."""
    return _guarded_row(task, lambda: _run(task))


def _guarded_row(task: RunTask, run) -> dict:
    try:
        summary = run()
    except Exception as error:  # noqa: BLE001 - whatever a run raises is its row's reason, never a lost row
        return error_row(task, error)
    return summary_row(task, summary)


def error_row(task: RunTask, error: BaseException) -> dict:
    """The row of a point whose build or run raised ``error``: status ``error``, its message, NaN metrics."""
    if isinstance(error, ScenarioError):  # found by the build: the scenario's message without a line (of the point's text, not the file's)
        reason = f"{error.file}: {error.path}: {error.detail}"
    else:
        reason = f"{type(error).__name__}: {error}"
    row: dict[str, Any] = {"key": task.key, "worker": _worker()}
    row.update(status="error", converged=False, wall_time=math.nan, reason=reason)
    for metric in task.metrics:
        row[metric] = math.nan
    return row


def summary_row(task: RunTask, summary: dict) -> dict:
    """The row of a point from its run's summary: ``key``, ``worker``, the status, the metrics."""
    row: dict[str, Any] = {"key": task.key, "worker": _worker()}
    row.update(
        status=summary["status"],
        converged=bool(summary["converged"]),
        wall_time=float(summary["wall_time"]),
        reason=summary.get("stop_reason") or "",
    )
    for metric in task.metrics:
        row[metric] = metric_value(summary, metric)
    return row


def _worker() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _whole_summary(task: RunTask) -> bool:
    """Whether the row needs the whole summary: kept, or a metric that reads its checks."""
    return task.keep == "summary" or any(metric.split(".")[0] in WHOLE_SUMMARY for metric in task.metrics)


def _simulated(task: RunTask, built) -> dict:
    """The summary of ``task`` (reduced to its errors) on ``built``, its scenario already built."""
    from ..runner import simulate_and_summarize
    from .team import worker_teams

    return simulate_and_summarize(built, engine=task.engine, teams=worker_teams(), margins=False, reduced=True)[1]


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
    whole = _whole_summary(task)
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

