"""``run_study``: a study file → validated points → runs on Dask → ``results.parquet``, ``study.json``, figures.

Everything ``formation-study`` does but parsing arguments and choosing the exit code.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .batches import BATCH_SECONDS, BatchPlanner
from .engine import Engine, client_for, collect
from .figures import FiguresAhead
from .points import BaseScenario, Point, ResolvedPoint, check_build, count_points, iter_points, resolve_point, resolve_points
from .progress import StudyProgress
from .spec import StudySpec, load_study
from .table import RowStore, finish_folder, make_table, open_store
from .task import KeptTask, RunTask, point_keys, runs_dir


@dataclass
class StudyReport:
    """What a study did, besides its table (``run_study(..., report=StudyReport())`` fills it).

    Attributes:
        out_dir: the study folder.
        points: points in the study (distinct scenarios).
        reused: points whose row was already in the folder (not run again).
        ran: runs finished in this call.
        started: the points were validated and the scheduler reached: the runs began (an error after this is not the input's).
        interrupted: a stop signal (Ctrl-C, SIGTERM, SIGHUP) came before every run finished.
        fits: the fitted slopes of the figures (``figures[k].fit``).
        best: for ``tune:``, the best trials (``{"trial", "values", "file"}`` each).
        record: the contents of ``study.json``.
    """

    out_dir: Path | None = None
    points: int = 0
    reused: int = 0
    ran: int = 0
    started: bool = False
    interrupted: bool = False
    fits: list = field(default_factory=list)
    best: list = field(default_factory=list)
    record: dict = field(default_factory=dict)


def default_out_dir(spec: StudySpec) -> Path:
    """``runs/study-<name>``: the same folder each time, so that running a study again resumes it."""
    return Path("runs") / f"study-{spec.name}"


def run_study(
    spec: StudySpec | str | Path,
    client=None,
    *,
    out: str | Path | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool = False,
    report: StudyReport | None = None,
    on_note: Callable[[str], None] | None = None,
    batch_seconds: float = BATCH_SECONDS,
):
    """Run a study and return its table (a ``pandas.DataFrame``, one row per point).

    Args:
        spec: a :class:`StudySpec` or the path of a study file.
        client: a ``distributed.Client`` to run on; ``None``: connect to
            ``scheduler``, or start a ``LocalCluster`` of ``workers`` processes
            (default one per core) for this call.
        out: the study folder (default :func:`default_out_dir`); rows already
            there for the same resolved scenarios are kept and not run again.
        progress: draw progress on stderr (:class:`StudyProgress`).
        report: filled with counts, fits and the best trials.
        on_note: called with one-line notes (points reused, figures written, ...).
        batch_seconds: the runs a Dask task is given, in seconds of measured
            work (:mod:`formation.study.batches`; 0: one point per task).
            ``tune:`` trials are one per task whatever this is: each is asked
            from Optuna only once a slot is free.

    Returns:
        The table also written to ``out/results.parquet``.

    Raises:
        StudyError: the study or one of its points is invalid (nothing runs).
        ScenarioError: the base scenario is invalid (nothing runs).
        SchedulerError: the scheduler cannot be reached.
        KeyboardInterrupt: after writing the table of the rows finished so far (also
            :class:`formation.signals.Interrupted`, for SIGTERM and SIGHUP under
            :func:`formation.signals.stop_on_signals`).
    """
    if not isinstance(spec, StudySpec):
        spec = load_study(spec)
    report = report if report is not None else StudyReport()
    note = on_note or (lambda message: None)
    started = time.time()
    base = BaseScenario(spec.scenario_file)
    check_edge_metrics(spec, base)
    out_dir = Path(out) if out is not None else default_out_dir(spec)
    report.out_dir = out_dir
    if spec.tune is not None:
        from .tune import run_tune

        return run_tune(spec, base, client, out_dir=out_dir, scheduler=scheduler, workers=workers, progress=progress, report=report, note=note, started=started)

    points, count = iter_points(spec, base), count_points(spec)  # (drawn as their first chunks are validated)
    timings: dict[str, Any] = {}
    with contextlib.ExitStack() as stack:
        active = None

        def connect():
            """The client, connected (a LocalCluster started) on first use: a study whose points all have rows needs none."""
            nonlocal active
            if active is None:
                t0 = time.perf_counter()
                active = stack.enter_context(client_for(client, scheduler, workers))
                timings["cluster_start"] = time.perf_counter() - t0
            return active

        ahead = FiguresAhead(len(spec.figures)) if spec.figures else None
        # The figures are made ahead from when the client only waits: a large study's once its points are drawn and
        # with the workers to validate (begun earlier, the import held the interpreter while the client drew the
        # points the workers were waiting for), a small one's once its last batch is handed out (start: once).
        start_figures = ahead.start if ahead is not None else None
        validated = _validated_points(spec, base, points, connect, count, start_figures)
        if validated.chunks:
            stack.callback(connect().cancel, validated.chunks, force=True)  # the workers' copies, at the latest at the end
        store = open_store(out_dir)
        todo = [key for key in validated.distinct if key not in store]
        report.points = len(validated.distinct)
        report.reused = report.points - len(todo)
        if report.reused:
            note(f"{report.reused} of {report.points} points already have a row in {out_dir}; running the other {len(todo)}")
        runs = runs_dir(out_dir)  # (resolved once: it is every task's)
        tasks = validated.in_hand_out_order([validated.task(key, spec, runs) for key in todo])
        try:
            if tasks:
                engine = Engine(connect(), validated.chunks, tasks, validated.holders)
                _run_tasks(tasks, store, engine, progress, report, timings, batch_seconds, start_figures)
        except KeyboardInterrupt:
            report.interrupted = True
            raise
        finally:
            store.close()
            frame = _table(spec, validated.keyed, store)
            finish_folder(spec, base, frame, out_dir, report, timings, started, note, figures_ahead=ahead)
    return frame


@dataclass
class ValidatedPoints:
    """A study's points, validated: each one's row key, and where the scenario of each distinct key is.

    Attributes:
        keyed: ``(point, key)`` of every point, in table order.
        distinct: the first point of each key: its :class:`ResolvedPoint` (validated by the client) or its
            ``(chunk, at, robot_steps)`` in :attr:`chunks` (validated and kept by a worker).
        chunks: futures of the chunks of resolved points the workers keep (:class:`~formation.study.task.KeptTask`).
    """

    keyed: list[tuple[Point, str]]
    distinct: dict[str, ResolvedPoint | tuple[int, int, float]]
    chunks: list = field(default_factory=list)
    holders: dict[int, str] = field(default_factory=dict)  #: the worker holding each chunk

    def in_hand_out_order(self, tasks: list) -> list:
        """``tasks`` with the workers' chunks taken in turns: a run's task goes where its chunk is (Dask's data
        locality), so that in point order the last chunks, all on one worker, left the other idle at the end."""
        turns = _turns(self.holders)
        return sorted(tasks, key=lambda task: turns.get(task.chunk, -1) if isinstance(task, KeptTask) else -1)

    def task(self, key: str, spec: StudySpec, runs: str) -> RunTask | KeptTask:
        """The task of the point of ``key``, writing (``keep``) into ``runs`` (the study's :func:`runs_dir`)."""
        where = self.distinct[key]
        if isinstance(where, ResolvedPoint):
            return RunTask(key, where.scenario, spec.metrics, spec.engine, spec.keep, runs)
        chunk, at, steps = where
        return KeptTask(key, chunk, at, steps, spec.metrics, spec.engine, spec.keep, runs)


#: Points a client validates by itself; past this, the points after the first are validated on the
#: cluster's workers, in chunks, side by side (a point's validation, about 1 ms, would otherwise leave
#: the workers idle: 1,200 points took the client longer than their runs took two workers), and kept
#: there for their runs (the client gets each point's key: sending the scenarios to the client and
#: back cost a third of the validation).
CLIENT_POINTS = 64


def _validated_points(spec: StudySpec, base: BaseScenario, points=None, connect=None, count: int | None = None,
                      submitted: Callable[[], None] | None = None) -> ValidatedPoints:
    """Every point of a grid or Monte Carlo study, validated as a scenario, the first one built: before anything runs.

    The first point is validated and built here, before any cluster is reached
    (an error in ``set:`` or a typo fails at once); with more than
    :data:`CLIENT_POINTS` points and ``connect`` (a callable giving the Dask
    client), the others are validated on its workers, which keep them. A
    point a worker finds invalid is validated again here, for the one message
    :func:`resolve_point` gives. ``points``: the study's points, or an iterator
    of its ``count`` points (:func:`~formation.study.points.iter_points`: each
    chunk goes to the workers as soon as it is drawn); ``submitted()`` is called
    once every chunk is with the workers, before their keys are awaited.
    """
    if points is None:
        points, count = iter_points(spec, base), count_points(spec)
    count = len(points) if count is None else count
    points = iter(points)
    head = next(points, None)
    if head is None:
        return ValidatedPoints([], {})
    first = resolve_point(spec, base, head)
    check_build(spec, first)
    if connect is None or count <= CLIENT_POINTS:
        resolved = [first] + [resolve_point(spec, base, point) for point in points]
        distinct: dict = {}
        for item in resolved:
            distinct.setdefault(item.key, item)
        return ValidatedPoints([(item.point, item.key) for item in resolved], distinct)
    return _kept_on_cluster(connect(), spec, base, first, points, count - 1, submitted)


def _kept_on_cluster(client, spec: StudySpec, base: BaseScenario, first: ResolvedPoint, points, count: int,
                     submitted: Callable[[], None] | None = None) -> ValidatedPoints:
    """The ``count`` points of ``points`` (an iterator) validated on the workers in chunks, which they keep: their
    keys, and the chunks' futures. Each chunk is submitted as soon as its points are drawn."""
    import uuid

    threads = max(sum(client.nthreads().values()), 1)
    size = max(16, min(256, math.ceil(count / (4 * threads))))  # a few chunks per worker thread: they finish together
    token = uuid.uuid4().hex[:10]
    chunks: list = []
    keys: list = []
    drawn: list[tuple[Point, ...]] = []
    try:
        while part := tuple(itertools.islice(points, size)):
            # (spec and base go with each chunk, a few kB: a scatter would wait for workers an adaptive cluster may not have yet)
            n = len(chunks)
            chunks.append(client.submit(resolve_points, spec, base, part, key=f"formation-resolve-{n * size}-{token}", pure=False))
            keys.append(client.submit(point_keys, chunks[-1], key=f"formation-keys-{n}-{token}", pure=False))
            drawn.append(part)
        if submitted is not None:
            submitted()
        validated = ValidatedPoints([(first.point, first.key)], {first.key: first}, chunks)
        for n, entries in enumerate(client.gather(keys)):
            for at, (point, entry) in enumerate(zip(drawn[n], entries)):
                if entry is None:
                    resolve_point(spec, base, point)  # raises its StudyError
                    raise AssertionError(f"{point.label()} is valid here but not on a worker")  # pragma: no cover
                key, steps = entry
                validated.keyed.append((point, key))
                validated.distinct.setdefault(key, (n, at, steps))
        client.cancel(keys)
        validated.holders = _holders(client, chunks)
        return validated
    except BaseException:
        client.cancel(chunks, force=True)
        raise


def _holders(client, chunks) -> dict[int, str]:
    """The worker holding each chunk: ``{chunk: address}`` (empty if the scheduler cannot say)."""
    try:
        held = client.who_has(chunks)
    except Exception:  # noqa: BLE001 - for balance only: the chunks then go in their own order
        return {}
    return {n: sorted(held.get(chunk.key) or ("",))[0] for n, chunk in enumerate(chunks)}


def _turns(held: dict[int, str]) -> dict[int, int]:
    """Each chunk's place when the workers holding them (``held``: :func:`_holders`) take turns: ``{chunk: place}``."""
    holders: dict[str, list[int]] = {}
    for n, worker in held.items():
        holders.setdefault(worker, []).append(n)
    queues = list(holders.values())
    order = [queue[k] for k in range(max(map(len, queues), default=0)) for queue in queues if k < len(queue)]
    return {chunk: place for place, chunk in enumerate(order)}


def check_study(spec: StudySpec | str | Path) -> str:
    """What ``formation-study --check`` does: validate the study, its base scenario and every point
    (a ``tune:`` study: each searched key at both bounds), build the first point; nothing runs or is written.

    Returns:
        One line saying what would run.

    Raises:
        StudyError, ScenarioError: as :func:`run_study` would, before running anything.
    """
    if not isinstance(spec, StudySpec):
        spec = load_study(spec)
    base = BaseScenario(spec.scenario_file)
    check_edge_metrics(spec, base)
    if spec.tune is not None:
        from .tune import check_corners

        check_corners(spec, base)
        return f"valid; {spec.tune.trials} trials of {len(spec.tune.params)} searched keys on {base.file}"
    validated = _validated_points(spec, base)
    return f"valid; {len(validated.keyed)} points ({len(validated.distinct)} distinct scenarios) of {base.file}"


def check_edge_metrics(spec: StudySpec, base: BaseScenario) -> None:
    """``formation_errors.<edge>.…`` must name an edge of the base scenario (or ``*``)."""
    names = [f"{e.i}-{e.j}" for e in base.scenario.edges]
    from ..errors import list_choices

    for k, metric in enumerate(spec.metrics):
        parts = metric.split(".")
        if parts[0] == "formation_errors" and len(parts) > 1 and parts[1] != "*" and parts[1] not in names:
            origin = _metric_origin(spec, metric, k)
            raise spec.error(origin, f"no edge {parts[1]!r} in {base.file}; expected '*' (the largest) or one of {list_choices(names)}")


def _metric_origin(spec: StudySpec, metric: str, k: int) -> tuple:
    written = spec.document.get("metrics", [])
    if isinstance(written, list) and metric in written:
        return ("metrics", written.index(metric))
    return ("tune", "minimize")


def _run_tasks(tasks, store, engine: Engine, progress, report, timings, batch_seconds, last_handed_out=None) -> None:
    """Run ``tasks`` in batches on ``engine``, two batches per worker thread in flight; each batch's rows
    stored as it returns. ``last_handed_out()`` is called once, when no point is left to hand out.

    A worker holding chunks of kept points is given its next batch from them while it has any left, then
    from the others' (whose chunk Dask copies to it): the workers run out of points together, rather than
    one of them idle while the other works through the batches queued where their chunks are.
    """
    report.started = True
    planner = BatchPlanner(tasks, batch_seconds)
    bar = StudyProgress(len(tasks), enabled=progress, running=engine.running)
    t1 = time.perf_counter()
    in_flight: dict = {}  # future -> (its batch, the worker it was given to or None)
    completed = engine.as_completed([])

    def fill() -> None:
        # two per thread: a worker finishing a batch has the next one already
        threads = engine.threads()
        while len(planner) and len(in_flight) < 2 * threads:
            worker = engine.free_holder(Counter(w for _, w in in_flight.values()))
            batch = planner.next_batch(threads, engine.held_by(worker))
            future = engine.submit(batch, worker)
            in_flight[future] = (batch, worker)
            completed.add(future)
        nonlocal last_handed_out
        if not len(planner) and last_handed_out is not None:
            last_handed_out, call = None, last_handed_out
            call()

    try:
        fill()
        for future in completed:
            batch, _ = in_flight.pop(future)
            results = collect(future, batch)
            future.release()
            if len(batch) > 1 and any(row["status"] == "lost" for row, _ in results):
                planner.retry_alone(batch)  # which point killed the workers: each runs by itself now
            else:
                for task, (row, seconds) in zip(batch, results):
                    store.add(row)
                    planner.record(task, seconds)
                    report.ran += 1
                    bar.update(row)
                engine.finished(batch)
            fill()
    except BaseException:
        engine.cancel(in_flight)
        raise
    finally:
        bar.close()
        timings["runs_wall"] = time.perf_counter() - t1


def _table(spec: StudySpec, keyed: list[tuple[Point, str]], store: RowStore):
    entries = []
    for point, key in keyed:
        columns: dict[str, Any] = {"index": point.index}
        if point.sample is not None:
            columns["sample"] = point.sample
        columns.update(point.values)
        entries.append((columns, store.rows.get(key)))
    frame = make_table(entries, spec.varied, spec.metrics)
    return frame
