"""Dask as the engine: an embedded ``LocalCluster`` by default, any scheduler with ``--scheduler``.

Each task is a batch of runs (:func:`formation.study.task.run_batch`, about
half a second of them: :mod:`formation.study.batches`) that returns their
rows. What keeps rows from being lost or doubled:

* a worker that dies (killed, out of memory, its machine gone) loses its
  tasks to the scheduler, which runs them again on another worker (Dask's
  ``distributed.scheduler.allowed-failures``, 3 by default); the rows of a
  batch come back with the batch, so a batch cut short returns none of its
  rows, and all of them when it runs again. Only a task that killed that many
  workers comes back as :class:`distributed.KilledWorker`; a batch of several
  points is then run again point by point, and a point that did it alone is
  a row of status ``lost`` that is not kept, so that a rerun runs it;
* each future's result is read once, as it completes, and its rows written
  to ``rows.jsonl`` under their points' keys before the next one is read
  (:class:`formation.study.table.RowStore`, which keeps one row per key):
  a point is one row however many times its task ran;
* task keys carry a token of this call, so that two studies on one cluster
  (or the same study twice) never share a task.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
import uuid
from collections import Counter
from collections.abc import Iterator

from ..errors import FormationError
from .task import KeptTask, RunTask, run_batch, run_kept

#: Every task key of a study run starts with this (tests and dashboards can pick them out).
TASK_PREFIX = "formation-run-"


class SchedulerError(FormationError):
    """The Dask scheduler given with ``--scheduler`` cannot be reached, or has no workers."""


def default_workers() -> int:
    """One worker process per core (each one thread: a run is single-threaded C++)."""
    return max(os.cpu_count() or 1, 1)


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None, timeout: float | None = None) -> Iterator:
    """A ``distributed.Client``: connected to ``scheduler``, or to a new ``LocalCluster`` of ``workers`` processes.

    The local cluster binds to 127.0.0.1, has no dashboard and one thread
    per worker process; it is closed on exit.

    Raises:
        SchedulerError: the scheduler cannot be reached within ``timeout`` s
            (default: Dask's ``distributed.comm.timeouts.connect``, 30 s).
    """
    from distributed import Client

    if scheduler is not None:
        try:
            options = {} if timeout is None else {"timeout": timeout}
            client = Client(scheduler, set_as_default=False, **options)
        except (OSError, TimeoutError, ValueError) as error:
            raise SchedulerError(f"cannot reach the Dask scheduler at {scheduler!r}: {error}") from None
        try:
            if workers is not None:
                try:
                    client.wait_for_workers(workers, timeout=timeout if timeout is not None else 120)
                except TimeoutError:
                    raise SchedulerError(f"the Dask scheduler at {scheduler!r} has fewer than {workers} workers") from None
            yield client
        finally:
            client.close()
        return
    cluster = local_cluster(workers or default_workers())
    try:
        client = Client(cluster, set_as_default=False)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


@contextlib.contextmanager
def client_for(client, scheduler: str | None = None, workers: int | None = None) -> Iterator:
    """``client`` itself when given (left open), else :func:`dask_client` for this block."""
    if client is not None:
        yield client
        return
    with dask_client(scheduler, workers) as made:
        yield made


def local_cluster(workers: int):
    """A ``LocalCluster`` of ``workers`` single-threaded processes on 127.0.0.1, no dashboard.

    Its scheduler hands every task to a worker at once (``worker-saturation:
    inf``) rather than one at a time: a study's tasks are independent, and on
    a busy machine the round trip between one run and the next cost more
    than the study's own machinery (benchmarks/bench_study.py). Its workers
    do not profile themselves (``distributed.worker.profile.enabled``): the
    profile, a sample of the running thread's stack every 10 ms, is for the
    dashboard, which is off (a cost to every run for a view nobody opens).
    Its workers' collectors run less often (:func:`formation.collector.dask_setup`).
    Its scheduler, nannies and workers look at their event loop's health every
    500 ms rather than every 20 ms (``distributed.admin.tick.interval``, as
    Dask's own test clusters do): the tick only measures how late the loop
    runs, for the dashboard and a warning after 3 s, and at 20 ms in five
    servers it was most of what an idle cluster costs the cores its workers
    run on (``benchmarks/bench_study.py`` prints that cost).
    """
    import dask
    from distributed import LocalCluster

    settings = {
        "distributed.scheduler.worker-saturation": float("inf"),
        "distributed.worker.profile.enabled": False,
        "distributed.admin.tick.interval": "500ms",
    }
    with dask.config.set(settings):  # the nannies hand the configuration to their worker processes
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.CRITICAL,  # a worker's shutdown chatter is no news to a user
            # one thread of BLAS / OpenMP per worker: the workers already fill the cores
            env={"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"},
            preload=["formation.collector"],  # its dask_setup, in each worker process before its first task
        )


class Engine:
    """Runs batches of :class:`RunTask` s and :class:`~formation.study.task.KeptTask` s on a client; one token
    per engine keeps its task keys apart.

    Args:
        client: a ``distributed.Client``.
        chunks: the futures of the chunks of resolved points the workers keep, which the kept tasks index.
        tasks: every task to run: a chunk is released once each of its points has its row (:meth:`finished`).
    """

    #: Seconds between two looks at the cluster's size (workers may come and go: dask-jobqueue, adaptive clusters).
    THREADS_EVERY = 2.0

    def __init__(self, client, chunks=(), tasks=(), holders: dict[int, str] | None = None) -> None:
        self.client = client
        self.chunks = list(chunks)
        self._held: dict[str, set[int]] = {}  # worker -> the chunks it holds
        for chunk, worker in (holders or {}).items():
            if worker:
                self._held.setdefault(worker, set()).add(chunk)
        self._left = Counter(task.chunk for task in tasks if isinstance(task, KeptTask))  # points of each yet to finish
        self.token = uuid.uuid4().hex[:10]
        self._submitted = 0
        self._threads: dict | None = None
        self._threads_at = -math.inf

    def submit(self, batch: tuple[RunTask | KeptTask, ...] | list[RunTask | KeptTask], worker: str | None = None):
        """A future of the batch's ``[(row, seconds), ...]`` (:func:`formation.study.task.run_batch`; with kept
        points, :func:`~formation.study.task.run_kept` on their chunks), on ``worker`` if it is there (else
        where Dask places it)."""
        self._submitted += 1
        key = f"{TASK_PREFIX}{batch[0].key}-{self._submitted}-{self.token}"
        where = {"workers": [worker], "allow_other_workers": True} if worker else {}
        chunks = {task.chunk: self.chunks[task.chunk] for task in batch if isinstance(task, KeptTask)}
        if chunks:
            return self.client.submit(run_kept, chunks, tuple(batch), key=key, pure=False, **where)
        return self.client.submit(run_batch, tuple(batch), key=key, pure=False, **where)

    def held_by(self, worker: str | None) -> set[int] | None:
        """The chunks ``worker`` holds (None: no worker named)."""
        return None if worker is None else self._held.get(worker, set())

    def free_holder(self, in_flight: Counter) -> str | None:
        """The worker holding chunks with the fewest batches in flight (``in_flight``: per worker), if it has
        fewer than two per thread; else None (Dask then places the batch: a worker that holds nothing, one that
        joined later)."""
        threads = self._nthreads()
        free = [w for w in self._held if w in threads and in_flight[w] < 2 * threads[w]]
        return min(free, key=lambda w: (in_flight[w] / threads[w], w)) if free else None

    def finished(self, batch) -> None:
        """The points of ``batch`` have their rows: a chunk whose points all have is released (its worker frees it)."""
        for task in batch:
            if isinstance(task, KeptTask):
                self._left[task.chunk] -= 1
                if self._left[task.chunk] == 0:
                    self.chunks[task.chunk].release()

    def threads(self) -> int:
        """How many runs the cluster can do at once (its worker threads; looked up at most every :attr:`THREADS_EVERY` s)."""
        return max(sum(self._nthreads().values()), 1)

    def running(self) -> int:
        """How many of this engine's tasks a worker is executing now (for the progress line; a batch runs one point at a time)."""
        try:
            processing = self.client.processing()
        except Exception:  # noqa: BLE001 - a progress figure only
            return 0
        threads = self._nthreads()
        # a worker's "processing" set also holds the tasks queued behind the one it executes
        return sum(min(sum(1 for key in keys if str(key).endswith(self.token)), threads.get(worker, 1)) for worker, keys in processing.items())

    def _nthreads(self) -> dict:
        now = time.monotonic()
        if self._threads is None or now - self._threads_at >= self.THREADS_EVERY:
            try:
                self._threads = dict(self.client.nthreads())
            except Exception:  # noqa: BLE001 - a figure for sizing only: keep the last one
                self._threads = self._threads or {}
            self._threads_at = now
        return self._threads

    def as_completed(self, futures):
        from distributed import as_completed

        return as_completed(futures, loop=self.client.loop)

    def cancel(self, futures) -> None:
        with contextlib.suppress(Exception):
            self.client.cancel(list(futures), force=True)


def collect(future, batch: tuple[RunTask | KeptTask, ...] | list[RunTask | KeptTask]) -> list[tuple[dict, float]]:
    """The ``(row, seconds)`` of each point of a finished batch; a batch that killed its workers
    (or could not run) gives a ``lost`` row per point, with NaN seconds."""
    from distributed import KilledWorker

    try:
        return future.result()
    except KilledWorker as error:
        reason = f"lost: the workers running it died ({error})"
    except Exception as error:  # noqa: BLE001 - e.g. the task could not be unpickled on the worker
        reason = f"lost: {type(error).__name__}: {error}"
    return [(lost_row(task, reason), math.nan) for task in batch]


def lost_row(task: RunTask | KeptTask, reason: str) -> dict:
    """The row of a point that did not run to its end: status ``lost`` (not kept, so that a rerun runs it)."""
    row = {"key": task.key, "status": "lost", "converged": False, "wall_time": math.nan, "reason": reason, "worker": ""}
    row.update({metric: math.nan for metric in task.metrics})
    return row
