"""Dask as the engine: an embedded ``LocalCluster`` by default, any scheduler with ``--scheduler``.

Each run is one task (:func:`formation.study.task.run_task`) that returns
its row. What keeps rows from being lost or doubled:

* a worker that dies (killed, out of memory, its machine gone) loses its
  tasks to the scheduler, which runs them again on another worker (Dask's
  ``distributed.scheduler.allowed-failures``, 3 by default); only a task that
  killed that many workers comes back as :class:`distributed.KilledWorker`,
  and is then a row of status ``lost`` that is not kept, so that a rerun runs it;
* each future's result is read once, as it completes, and written to
  ``rows.jsonl`` under the point's key before the next one is read
  (:class:`formation.study.table.RowStore`): a point is one row however many
  times its task ran;
* task keys carry a token of this call, so that two studies on one cluster
  (or the same study twice) never share a task.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import uuid
from collections.abc import Iterator

from ..errors import FormationError
from .task import RunTask, run_task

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


def local_cluster(workers: int):
    """A ``LocalCluster`` of ``workers`` single-threaded processes on 127.0.0.1, no dashboard.

    Its scheduler hands every task to a worker at once (``worker-saturation:
    inf``) rather than one at a time: a study's tasks are independent, and on
    a busy machine the round trip between one run and the next cost more
    than the study's own machinery (benchmarks/bench_study.py).
    """
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.scheduler.worker-saturation": float("inf")}):
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.CRITICAL,  # a worker's shutdown chatter is no news to a user
            # one thread of BLAS / OpenMP per worker: the workers already fill the cores
            env={"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"},
        )


class Engine:
    """Runs :class:`RunTask` s on a client; one token per engine keeps its task keys apart."""

    def __init__(self, client) -> None:
        self.client = client
        self.token = uuid.uuid4().hex[:10]

    def submit(self, task: RunTask):
        """A future of the task's row."""
        return self.client.submit(run_task, task, key=f"{TASK_PREFIX}{task.key}-{self.token}", pure=False)

    def threads(self) -> int:
        """How many runs the cluster can do at once (its worker threads)."""
        try:
            return max(sum(self.client.nthreads().values()), 1)
        except Exception:  # noqa: BLE001 - a progress figure only
            return 1

    def running(self) -> int:
        """How many of this engine's tasks a worker is executing now (for the progress line)."""
        try:
            processing = self.client.processing()
        except Exception:  # noqa: BLE001 - a progress figure only
            return 0
        # a worker's "processing" set also holds the tasks queued behind the one it executes
        return sum(
            min(sum(1 for key in keys if str(key).endswith(self.token)), threads.get(worker, 1))
            for worker, keys in processing.items()
            for threads in [self._nthreads()]
        )

    def _nthreads(self) -> dict:
        if not hasattr(self, "_threads"):
            self._threads = self.client.nthreads()
        return self._threads

    def as_completed(self, futures):
        from distributed import as_completed

        return as_completed(futures, loop=self.client.loop)

    def cancel(self, futures) -> None:
        with contextlib.suppress(Exception):
            self.client.cancel(list(futures), force=True)


def collect(future, task: RunTask) -> dict:
    """The row of a finished future; a task that killed its workers (or could not run) is a ``lost`` row."""
    from distributed import KilledWorker

    try:
        return future.result()
    except KilledWorker as error:
        reason = f"lost: the workers running it died ({error})"
    except Exception as error:  # noqa: BLE001 - e.g. the task could not be unpickled on the worker
        reason = f"lost: {type(error).__name__}: {error}"
    row = {"key": task.key, "status": "lost", "converged": False, "wall_time": math.nan, "reason": reason, "worker": ""}
    row.update({metric: math.nan for metric in task.metrics})
    return row
