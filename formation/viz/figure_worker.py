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

from pathlib import Path
from typing import TYPE_CHECKING

from . import processes
from .processes import WAIT_LIMIT, Helper, HelperError, next_message

if TYPE_CHECKING:
    from .figures import FigureJob

__all__ = ["FigureWorker", "FigureWorkerError", "wanted"]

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


def draw_in_parts(job: FigureJob, prepared: dict | None = None) -> dict[str, Path]:
    """Draw ``job``'s figures in this process and in forks of it, side by side; their paths by name.

    ``prepared``: empty figures made ahead (:func:`formation.viz.figures.prepare`), by name.

    The run has its result when the job comes, so its process waits and the
    other cores are free: the figures are split in as many parts as there are
    cores (:func:`balanced_parts`; one more part was slower on two cores, the
    forks' cost over what the uneven parts gained). Each fork shares
    matplotlib, already imported here. A part a fork could not draw is drawn
    here (its files are written whole or not at all, :mod:`formation.atomic`);
    with one core, or no ``fork``, it is all drawn here.
    """
    import os

    from .figures import figure_paths

    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    parts = balanced_parts(job.panels, cpus)
    if len(parts) < 2 or not hasattr(os, "fork") or cpus < 2:
        return job.run(prepared=prepared)
    ours, theirs = parts[0], parts[1:]
    children = []
    for part in theirs:
        pid = os.fork()
        if pid == 0:  # a fork: its part, then out at once (no exit handler of the parent's runs twice)
            code = 1
            try:
                job.run(part, prepared)
                code = 0
            finally:
                os._exit(code)
        children.append((pid, part))
    try:
        paths = job.run(ours, prepared)
    finally:
        statuses = [(os.waitpid(pid, 0)[1], part) for pid, part in children]
    for status, part in statuses:  # (a fork's prepared figures are still unused here)
        paths.update(job.run(part, prepared) if status != 0 else figure_paths(part, job.directory, job.figure_format))
    return {name: paths[name] for name in job.names}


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
        """The empty figures made as soon as their panels come (if they come first), then the one job drawn
        (:func:`draw_in_parts`); the figures' paths."""
        from .figures import FigureJob, prepare

        job, prepared = next_message(connection), None
        if not isinstance(job, FigureJob):  # the panels, from prepare()
            prepared = prepare(job["panels"])
            job = next_message(connection)
        return {"paths": {name: str(path) for name, path in draw_in_parts(job, prepared).items()}}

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
