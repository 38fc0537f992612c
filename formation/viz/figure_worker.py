"""The run's figures drawn in a helper process, while the run simulates and writes its other files.

matplotlib's import costs more than the paper's whole simulation. So
``formation-run`` starts :class:`FigureWorker` first, before its own imports: a
helper process (:mod:`formation.viz.processes`) that imports matplotlib and
loads its font while the run is built and simulated, makes the empty figures
once the scenario is built (:meth:`FigureWorker.prepare`: their panels, while
the run simulates), receives the run's
:class:`~formation.viz.figures.FigureJob` once the result exists
(:meth:`FigureWorker.submit`: one pickled object over a pipe), draws it and
sends the figures' paths back (:meth:`FigureWorker.wait`). The files are the
ones :meth:`FigureJob.run <formation.viz.figures.FigureJob.run>` writes
in-process, byte for byte (the same code, the same matplotlib).

The process imports :mod:`formation.viz.figures` (NumPy and matplotlib):
not Pinocchio nor the rest of formation. It ignores the stop signals (the run
decides: an interrupted run still draws its partial result), and it ends
when its parent does, however the parent ended, so a run that stops early,
or dies, leaves nothing behind.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from . import processes
from .processes import WAIT_LIMIT, CallerDone, Helper, HelperError, next_message

if TYPE_CHECKING:
    from .figures import FigureJob

__all__ = ["FigureWorker", "FigureWorkerError", "Parts", "wanted"]

#: ``FORMATION_FIGURE_PROCESS=0``: the figures are drawn in the run's own process.
VARIABLE = "FORMATION_FIGURE_PROCESS"


def wanted(environ=None) -> bool:
    """Whether to draw in a second process: unless ``FORMATION_FIGURE_PROCESS`` is ``0`` (or ``false``, ``no``, ``off``)."""
    return processes.wanted(VARIABLE, environ)


def balanced_parts(panels: dict[str, int], count: int) -> list[list[str]]:
    """The figures split in ``count`` parts of about equal cost (the costlier ones first, each to the cheapest part;
    a figure costs its panels plus one, for what every figure pays whatever its panels); empty parts left out.

    >>> balanced_parts({"leader_error": 2, "formation_errors": 4, "joints": 2}, 2)
    [['formation_errors'], ['leader_error', 'joints']]
    """
    parts: list[list[str]] = [[] for _ in range(max(1, count))]
    loads = [0] * len(parts)
    for name in sorted(panels, key=lambda n: -panels[n]):
        k = loads.index(min(loads))
        parts[k].append(name)
        loads[k] += panels[name] + 1
    return [part for part in parts if part]


def draw_in_parts(job: FigureJob) -> dict[str, Path]:
    """Draw ``job``'s figures in this process and in forks of it, side by side (:class:`Parts`); their paths by name."""
    return Parts(job.panels).draw(job)


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


class Parts:
    """A run's figures split in parts drawn side by side: the first here, each other by a fork of this process.

    The run has its result when the job comes, so its process waits and the
    other cores are free: the figures (``panels``: each one's panels, by name)
    are split in as many parts as there are cores (:func:`balanced_parts`; one
    more part was slower on two cores, the forks' cost over what the uneven
    parts gained). The forks start at once, as soon as the panels are known
    (before the job, when :meth:`FigureWorker.prepare` gave them): each makes
    its part's empty figures (:func:`formation.viz.figures.prepare`) then
    waits for the job over a pipe, while this process makes its own. Each fork
    shares matplotlib, already imported here. A part a fork could not draw is
    drawn here (its files are written whole or not at all,
    :mod:`formation.atomic`), and so is a figure the panels did not foresee;
    with one core, or no ``fork``, it is all drawn here.
    """

    def __init__(self, panels: dict[str, int], cpus: int | None = None) -> None:
        from .figures import prepare

        parts = balanced_parts(panels, _cpus() if cpus is None else cpus)
        if not hasattr(os, "fork"):
            parts = [list(panels)]
        self.ours = parts[0] if parts else []
        self._forks: list[tuple[int, list[str], int]] = []  # (pid, its part, the write end of its pipe)
        for part in parts[1:]:
            read, write = os.pipe()
            pid = os.fork()
            if pid == 0:  # (the earlier forks' pipes closed here: each fork sees its own end when it comes)
                for fd in [write, *(w for _, _, w in self._forks)]:
                    _close(fd)
                _draw_part(read, {name: panels[name] for name in part})  # (never returns)
            os.close(read)
            self._forks.append((pid, part, write))
        self.prepared = prepare({name: panels[name] for name in self.ours})

    def draw(self, job: FigureJob) -> dict[str, Path]:
        """Draw ``job``: its figures' paths by name."""
        import pickle
        import threading

        from .figures import figure_paths

        data = pickle.dumps(job, protocol=pickle.HIGHEST_PROTOCOL)
        # (each fork reads its job when its figures are made: a pipe holds 64 kB, so each is written by a thread)
        senders = [threading.Thread(target=_send, args=(write, data), daemon=True) for _, _, write in self._forks]
        for sender in senders:
            sender.start()
        theirs = {name for _, part, _ in self._forks for name in part}
        try:
            paths = job.run(self.ours + [name for name in job.names if name not in theirs], self.prepared)
        finally:
            for sender in senders:
                sender.join()
            statuses = self._wait()
        for status, part in statuses:
            drawn = figure_paths([n for n in part if n in job.names], job.directory, job.figure_format)
            paths.update(job.run(part) if status != 0 else drawn)
        return {name: paths[name] for name in job.names}

    def close(self) -> None:
        """The job will not come: the forks end (their pipes closed empty)."""
        for _, _, write in self._forks:
            _close(write)
        self._wait()

    def _wait(self) -> list[tuple[int, list[str]]]:
        statuses = [(os.waitpid(pid, 0)[1], part) for pid, part, _ in self._forks]
        self._forks = []
        return statuses


def _send(write: int, data: bytes) -> None:
    try:
        with os.fdopen(write, "wb") as pipe:
            pipe.write(data)
    except OSError:  # the fork is gone (its part is drawn here)
        pass


def _close(fd: int) -> None:
    try:
        os.close(fd)
    except OSError:
        pass


def _draw_part(read: int, panels: dict[str, int]) -> None:
    """In a fork of :class:`Parts`: the part's empty figures, then its job as it comes (none: the pipe closed
    empty), then out at once (no exit handler of the parent's runs twice); the status says whether it was drawn."""
    code = 1
    try:
        import pickle

        from .figures import prepare

        prepared = prepare(panels)
        with os.fdopen(read, "rb") as pipe:
            data = pipe.read()
        if data:
            pickle.loads(data).run(list(panels), prepared)
        code = 0
    finally:
        os._exit(code)


class FigureWorkerError(HelperError):
    """The worker could not draw (the message has its error); the caller draws in-process instead."""


class FigureWorker(Helper):
    """One helper process that draws one run's figures (see the module docstring).

    :meth:`~formation.viz.processes.Helper.start` starts it (it imports
    matplotlib at once); :meth:`~formation.viz.processes.Helper.start_if_wanted`
    gives ``None`` where the figures are better drawn in the caller's process.
    """

    what = "the figure process"
    error = FigureWorkerError
    variable = VARIABLE
    module = "matplotlib"
    warm_up_module = "formation.viz.figures"
    process_name = "formation-figures"
    #: whether the figures' panels were handed over (:meth:`prepare`), a message before the job
    _prepared = False

    @staticmethod
    def answer(connection) -> dict:
        """The figures' parts started and their empty figures made as soon as their panels come (if they come
        first, :meth:`prepare`), then the one job drawn (:class:`Parts`); the figures' paths."""
        from .figures import FigureJob

        job = next_message(connection)
        if isinstance(job, FigureJob):
            parts = Parts(job.panels)
        else:  # the panels, from prepare()
            parts = Parts(job["panels"])
            try:
                job = next_message(connection)
            except CallerDone:
                parts.close()
                raise
        return {"paths": {name: str(path) for name, path in parts.draw(job).items()}}

    def prepare(self, panels: dict[str, int]) -> None:
        """Hand over the panels of each figure to come (by name, :func:`formation.viz.figures.panel_counts`), for
        the worker to make the empty figures while the run simulates; at once. Before :meth:`submit`, if at all.
        """
        if self.sent:
            raise FigureWorkerError("the figure process takes the panels once, before its job")
        self._prepared = True
        self.send({"panels": dict(panels)})

    def submit(self, job: FigureJob) -> None:
        """Hand over one job and return at once; the worker draws when it has matplotlib loaded."""
        if self.sent > int(self._prepared):
            raise FigureWorkerError("the figure process takes one job")
        self.send(job)

    def wait(self, timeout: float = WAIT_LIMIT) -> dict[str, Path]:
        """The figures' paths by name, once drawn.

        Raises:
            FigureWorkerError: it failed, exited without an answer or took over ``timeout`` s.
        """
        if self.sent == int(self._prepared):
            raise FigureWorkerError("no job was submitted")
        return {name: Path(path) for name, path in self.receive(timeout)["paths"].items()}
