"""``run_study``: a study file → validated points → runs on Dask → ``results.parquet``, ``study.json``, figures.

Everything ``formation-study`` does but parsing arguments and choosing the exit code.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .batches import BATCH_SECONDS, BatchPlanner
from .engine import Engine, collect, dask_client
from .errors import StudyError
from .points import BaseScenario, ResolvedPoint, check_build, resolve_point, study_points
from .progress import StudyProgress
from .spec import StudySpec, load_study
from .table import RowStore, finite, make_table, versions, write_study_json, write_table
from .task import RunTask


@dataclass
class StudyReport:
    """What a study did, besides its table (``run_study(..., report=StudyReport())`` fills it).

    Attributes:
        out_dir: the study folder.
        points: points in the study (distinct scenarios).
        reused: points whose row was already in the folder (not run again).
        ran: runs finished in this call.
        interrupted: Ctrl-C came before every run finished.
        fits: the fitted slopes of the figures (``figures[k].fit``).
        best: for ``tune:``, the best trials (``{"trial", "values", "file"}`` each).
        record: the contents of ``study.json``.
    """

    out_dir: Path | None = None
    points: int = 0
    reused: int = 0
    ran: int = 0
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
        KeyboardInterrupt: after writing the table of the rows finished so far.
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

    points = study_points(spec, base)
    resolved = [resolve_point(spec, base, point) for point in points]  # every point validated before anything runs
    if resolved:
        check_build(spec, resolved[0])
    store = _open_store(out_dir)
    unique: dict[str, ResolvedPoint] = {}
    for item in resolved:
        unique.setdefault(item.key, item)
    todo = [item for key, item in unique.items() if key not in store]
    report.points = len(unique)
    report.reused = len(unique) - len(todo)
    if report.reused:
        note(f"{report.reused} of {len(unique)} points already have a row in {out_dir}; running the other {len(todo)}")
    tasks = [_task(spec, item, out_dir) for item in todo]
    timings: dict[str, Any] = {}
    try:
        if tasks:
            _run_tasks(tasks, store, client, scheduler, workers, progress, report, timings, batch_seconds)
    except KeyboardInterrupt:
        report.interrupted = True
        raise
    finally:
        store.close()
        frame = _table(spec, resolved, store)
        _finish(spec, base, frame, out_dir, report, timings, started, note)
    return frame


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


def _open_store(out_dir: Path) -> RowStore:
    if out_dir.exists() and not out_dir.is_dir():
        raise StudyError(str(out_dir), "", "the study folder exists and is not a directory; expected a folder (--out)")
    try:
        return RowStore(out_dir)
    except OSError as error:
        raise StudyError(str(out_dir), "", f"cannot use the study folder: {error}") from None


def _task(spec: StudySpec, item: ResolvedPoint, out_dir: Path) -> RunTask:
    return RunTask(item.key, item.scenario, spec.metrics, spec.engine, spec.keep, str((out_dir / "runs").resolve()))


def _run_tasks(tasks, store, client, scheduler, workers, progress, report, timings, batch_seconds) -> None:
    """Run ``tasks`` in batches, two batches per worker thread in flight; each batch's rows stored as it returns."""
    t0 = time.perf_counter()
    with _client(client, scheduler, workers) as active:
        timings["cluster_start"] = time.perf_counter() - t0
        engine = Engine(active)
        planner = BatchPlanner(tasks, batch_seconds)
        bar = StudyProgress(len(tasks), enabled=progress, running=engine.running)
        t1 = time.perf_counter()
        in_flight: dict = {}  # future -> its batch
        completed = engine.as_completed([])

        def fill() -> None:
            # two per thread: a worker finishing a batch has the next one already
            threads = engine.threads()
            while len(planner) and len(in_flight) < 2 * threads:
                batch = planner.next_batch(threads)
                future = engine.submit(batch)
                in_flight[future] = batch
                completed.add(future)

        try:
            fill()
            for future in completed:
                batch = in_flight.pop(future)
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
                fill()
        except BaseException:
            engine.cancel(in_flight)
            raise
        finally:
            bar.close()
            timings["runs_wall"] = time.perf_counter() - t1


@contextlib.contextmanager
def _client(client, scheduler, workers):
    if client is not None:
        yield client
        return
    with dask_client(scheduler, workers) as made:
        yield made


def _table(spec: StudySpec, resolved: list[ResolvedPoint], store: RowStore):
    entries = []
    for item in resolved:
        columns: dict[str, Any] = {"index": item.point.index}
        if item.point.sample is not None:
            columns["sample"] = item.point.sample
        columns.update(item.point.values)
        entries.append((columns, store.rows.get(item.key)))
    frame = make_table(entries, spec.varied, spec.metrics)
    return frame


def _finish(spec, base, frame, out_dir, report, timings, started, note, extra: dict | None = None) -> None:
    """results.parquet, the figures and study.json (also after Ctrl-C, with what was finished)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_table(frame, out_dir)
    fits: list = []
    if spec.figures and len(frame):
        from .figures import draw_figures

        try:
            written, fits = draw_figures(frame, spec.figures, out_dir)
            for path in written:
                note(f"figure {path}")
        except (ImportError, OSError, ValueError, RuntimeError) as error:  # the table is what matters
            note(f"figures not drawn: {error}")
    report.fits = fits
    counts = frame["status"].value_counts().to_dict() if len(frame) else {}
    run_times = frame["wall_time"].dropna()
    record = {
        "study": spec.document,
        "name": spec.name,
        "study_file": str(spec.file) if spec.file else None,
        "scenario_file": str(base.file),
        "seed": spec.seed,
        "points": int(len(frame)),
        "statuses": {str(k): int(v) for k, v in counts.items()},
        "converged": int(frame["converged"].sum()) if len(frame) else 0,
        "converged_share": float(frame["converged"].mean()) if len(frame) else None,
        "reused_rows": report.reused,
        "ran": report.ran,
        "interrupted": report.interrupted,
        "fits": fits,
        "versions": versions(),
        "timings": {
            "started": datetime.fromtimestamp(started, timezone.utc).isoformat(),
            "finished": datetime.now(timezone.utc).isoformat(),
            "wall_time": time.time() - started,
            "cluster_start": timings.get("cluster_start"),
            "runs_wall": timings.get("runs_wall"),
            "run_time_sum": float(run_times.sum()) if len(run_times) else 0.0,
            "run_time_mean": float(run_times.mean()) if len(run_times) else None,
        },
    }
    if extra:
        record.update(extra)
    report.record = finite(record)
    write_study_json(out_dir, report.record)
