"""The run's figures drawn in a helper process, while the run simulates and writes its other files.

matplotlib's import costs more than the paper's whole simulation. So
``formation-run`` starts :class:`FigureWorker` first, before its own imports: a
helper process (:mod:`formation.viz.processes`) that imports matplotlib and
loads its font while the run is built and simulated, receives the run's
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
from .processes import WAIT_LIMIT, Helper, HelperError, error_reply, helper_setup

if TYPE_CHECKING:
    from .figures import FigureJob

__all__ = ["FigureWorker", "FigureWorkerError", "wanted"]

#: ``FORMATION_FIGURE_PROCESS=0``: the figures are drawn in the run's own process.
VARIABLE = "FORMATION_FIGURE_PROCESS"


def wanted(environ=None) -> bool:
    """Whether to draw in a second process: unless ``FORMATION_FIGURE_PROCESS`` is ``0`` (or ``false``, ``no``, ``off``)."""
    return processes.wanted(VARIABLE, environ)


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
    process_name = "formation-figures"

    @staticmethod
    def serve(connection) -> None:
        """The figure process: matplotlib warmed up, then one job, its paths (or its error) sent back."""
        helper_setup()
        from .figures import warm_up

        warm_up()
        try:
            job = connection.recv()
        except EOFError:  # the run needs no figures after all
            return
        try:
            reply = {"paths": {name: str(path) for name, path in job.run().items()}}
        except Exception as error:  # noqa: BLE001 - reported to the parent, which draws itself
            reply = error_reply(error)
        try:
            connection.send(reply)
        except OSError:  # the parent is gone
            pass

    def submit(self, job: FigureJob) -> None:
        """Hand over one job and return at once; the worker draws when it has matplotlib loaded."""
        if self.sent:
            raise FigureWorkerError("the figure process takes one job")
        self.send(job)

    def wait(self, timeout: float = WAIT_LIMIT) -> dict[str, Path]:
        """The figures' paths by name, once drawn.

        Raises:
            FigureWorkerError: it failed, exited without an answer or took over ``timeout`` s.
        """
        if not self.sent:
            raise FigureWorkerError("no job was submitted")
        return {name: Path(path) for name, path in self.receive(timeout)["paths"].items()}
