"""Batches: the points still to run, grouped into Dask tasks of about :data:`BATCH_SECONDS` of work each.

A Dask task has a fixed cost (the scheduler's round trip, the row's trip
back, the client's bookkeeping) of a few milliseconds, more on a busy
machine; a 10 s run of ``paper.yaml`` takes about 90 ms. One task per point
made that cost a large share of a study (benchmarks/bench_study.py); a task
of about half a second of runs makes it a small one, and still loses at most
half a second of work per worker (or one longer run) to Ctrl-C or a killed
worker.

How long a point takes is *measured*, not guessed: tasks hold one point each
until the first point's time is known (the first two per worker thread, as
many as are in flight), and from then on a point is expected to take
``rate × weight`` seconds, ``weight`` its robot-steps (robots ×
duration / integration step, :func:`robot_steps`) and ``rate`` the median
seconds per robot-step of the last :data:`WINDOW` finished points (build,
simulation and summary, as timed on the worker). A formula of the scenario
alone cannot give seconds: a robot-step of ``paper.yaml`` costs about 300
times more on the reference engine than compiled (1.86 s against 6 ms for
1 s simulated, measured), more again for arms with more joints, and a build
that resolves a circle to joints can cost more than the run (the UR5 +
Pandas team). The weight only carries what varies between the points of one
study (the duration, the step; the team cannot change), and the median keeps a
worker's first run (its imports) from setting the rate.

Towards the end batches shrink, to at most ``remaining / (2 × threads)``
points, so that the workers finish together rather than one of them running
a last full batch alone; but not below :data:`MIN_BATCH_SECONDS` of work,
about a task's round trip on a busy machine: the last batches of a study of
1.5 ms runs were single points, and each worker waited on the client between
them (benchmarks/bench_study.py's short runs).
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from collections.abc import Container, Sequence

from .task import KeptTask, RunTask

#: Seconds of runs a task is given (about; a point taking longer is a task of its own).
BATCH_SECONDS = 0.5

#: The least work a batch is given while points of that cost remain, s: about what a batch's round trip
#: (client, scheduler, worker and back) costs on a busy 2-core machine.
MIN_BATCH_SECONDS = 0.025

#: Finished points whose times set the rate.
WINDOW = 64


def robot_steps(task: RunTask | KeptTask) -> float:
    """Robots × integration steps of ``task``'s run: what its time is taken to be proportional to."""
    return task.robot_steps


class BatchPlanner:
    """Hands out the points still to run in batches of about ``seconds`` of measured work.

    Args:
        tasks: the points to run, in the order they are to be handed out.
        seconds: the work per batch, s (0: one point per batch).
    """

    def __init__(self, tasks: Sequence[RunTask | KeptTask], seconds: float = BATCH_SECONDS) -> None:
        self.seconds = float(seconds)
        self.pending: deque[tuple[RunTask, bool]] = deque((task, False) for task in tasks)  # (task, alone)
        self.weights = {task.key: robot_steps(task) for task in tasks}
        self.rates: deque[float] = deque(maxlen=WINDOW)

    def __len__(self) -> int:
        """Points not yet handed out."""
        return len(self.pending)

    def rate(self) -> float | None:
        """Median seconds per robot-step of the last finished points (``None`` before the first)."""
        return statistics.median(self.rates) if self.rates else None

    def record(self, task: RunTask, seconds: float) -> None:
        """``task`` finished in ``seconds`` on its worker (NaN: it was lost and says nothing)."""
        weight = self.weights.get(task.key, 0.0)
        if weight > 0 and math.isfinite(seconds) and seconds >= 0:
            self.rates.append(seconds / weight)

    def expected(self, task: RunTask) -> float | None:
        """The seconds ``task`` is expected to take, s (``None`` before any point finished)."""
        rate = self.rate()
        return None if rate is None else rate * self.weights.get(task.key, 0.0)

    def next_batch(self, threads: int, chunks: Container[int] | None = None) -> list[RunTask | KeptTask]:
        """The next batch: one point before anything is measured, else points (in order) up to ``seconds``.

        Args:
            threads: the cluster's worker threads, for the shrinking at the end.
            chunks: the chunks of kept points held by the worker the batch is for: the batch starts at the
                first point still to run in one of them, if any (its worker runs it without a copy), else at
                the first point; a point to run alone again (:meth:`retry_alone`) is first whatever its chunk.
        """
        at = 0
        if chunks is not None and not self.pending[0][1]:  # (a point to run alone again goes first, wherever)
            at = next((k for k, (task, _) in enumerate(self.pending) if getattr(task, "chunk", None) in chunks), 0)
        task, alone = self.pending[at]
        del self.pending[at]
        batch = [task]
        rate = self.rate()
        if alone or rate is None:
            return batch
        total = rate * self.weights[task.key]
        least = math.ceil(MIN_BATCH_SECONDS / total) if total > 0 else 1
        cap = max(1, math.ceil((len(self.pending) + 1) / (2 * max(threads, 1))), least)
        chunk = getattr(batch[0], "chunk", None)
        while at < len(self.pending) and len(batch) < cap:
            task, alone = self.pending[at]
            cost = rate * self.weights[task.key]
            if alone or total + cost > self.seconds or getattr(task, "chunk", None) != chunk:
                break  # (a batch within one chunk of kept points: it runs where the chunk is, nothing copied)
            del self.pending[at]
            batch.append(task)
            total += cost
        return batch

    def retry_alone(self, tasks: Sequence[RunTask | KeptTask]) -> None:
        """Hand ``tasks`` out again first, each as a batch of its own (a batch whose workers died: find which point)."""
        for task in reversed(tasks):
            self.pending.appendleft((task, True))
