"""The run's figures drawn in a second process, while the first simulates and writes the replay.

matplotlib's import costs more than the paper's whole simulation. So
``formation-run`` starts :class:`FigureWorker` first: a
:mod:`multiprocessing` process (:mod:`formation.viz.processes`) that imports matplotlib and loads its
font while the run is built and simulated, receives the run's
:class:`~formation.viz.figures.FigureJob` once the result exists
(:meth:`FigureWorker.submit`: one pickled object over a
:func:`multiprocessing.Pipe`), draws it while the run writes its replay and
sends the figures' paths back (:meth:`FigureWorker.wait`). The files are the
ones :meth:`FigureJob.run <formation.viz.figures.FigureJob.run>` writes
in-process, byte for byte (the same code, the same matplotlib).

The process imports :mod:`formation.viz.figures` (NumPy and matplotlib):
not Pinocchio nor the rest of formation. It ignores Ctrl-C (the run
decides: an interrupted run still draws its partial result), and it ends
when its parent does, however the parent ended
(:func:`formation.viz.processes.exit_with_parent`), so a run that stops
early, or dies, leaves nothing behind.
"""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from .processes import exit_with_parent, spawn_context

if TYPE_CHECKING:
    from .figures import FigureJob

__all__ = ["FigureWorker", "FigureWorkerError", "wanted"]

#: Seconds :meth:`FigureWorker.wait` waits for the figures at most (a safety net, not a schedule).
WAIT_LIMIT = 600.0


def wanted(environ=None) -> bool:
    """Whether to draw in a second process: unless ``FORMATION_FIGURE_PROCESS`` is ``0`` (or ``false``, ``no``, ``off``)."""
    value = (os.environ if environ is None else environ).get("FORMATION_FIGURE_PROCESS", "").strip().lower()
    return value not in ("0", "false", "no", "off")


class FigureWorkerError(RuntimeError):
    """The worker could not draw (the message has its error); the caller draws in-process instead."""


def _serve(connection) -> None:
    """The figure process: matplotlib warmed up, then one job, its paths (or its error) sent back."""
    import signal
    import traceback

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent()
    from .figures import warm_up

    warm_up()
    try:
        job = connection.recv()
    except EOFError:  # the run needs no figures after all
        return
    try:
        reply = {"paths": {name: str(path) for name, path in job.run().items()}}
    except Exception as error:  # noqa: BLE001 - reported to the parent, which draws itself
        reply = {"error": "".join(traceback.format_exception_only(type(error), error)).strip()}
    try:
        connection.send(reply)
    except OSError:  # the parent is gone
        pass


class FigureWorker:
    """One background process that draws one run's figures (see the module docstring)."""

    def __init__(self, process, connection) -> None:
        self._process = process
        self._connection = connection
        self._sender: threading.Thread | None = None
        self._send_error = ""

    @classmethod
    def start(cls) -> FigureWorker:
        """Start the process (it imports matplotlib at once).

        Raises:
            FigureWorkerError: it cannot be started.
        """
        context = spawn_context()
        ours, theirs = context.Pipe()
        process = context.Process(target=_serve, args=(theirs,), name="formation-figures", daemon=True)
        try:
            process.start()
        except (AssertionError, OSError, RuntimeError) as error:  # AssertionError: a daemon may not have children
            ours.close()
            raise FigureWorkerError(f"cannot start the figure process: {error}") from None
        finally:
            theirs.close()
        return cls(process, ours)

    @classmethod
    def start_if_wanted(cls) -> FigureWorker | None:
        """A started worker, or ``None`` to draw the figures in this process.

        In this process when matplotlib is already imported here (a
        notebook, a study's worker after its first run: the next figures cost
        no import), when this process is a daemon (a pool's or a cluster's
        worker, such as a study's: it may not start children, and its
        siblings have the other cores), when ``FORMATION_FIGURE_PROCESS=0``
        (:func:`wanted`), or when no process can be started.
        """
        import multiprocessing

        if "matplotlib" in sys.modules or multiprocessing.current_process().daemon or not wanted():
            return None
        try:
            return cls.start()
        except FigureWorkerError:
            return None

    def submit(self, job: FigureJob) -> None:
        """Hand over one job and return at once; the worker draws when it has matplotlib loaded.

        The process reads only once it is ready and a pipe holds 64 kB, so a
        thread sends the arrays (megabytes) while the caller goes on.
        """
        if self._sender is not None:
            raise FigureWorkerError("the figure process takes one job")

        def send() -> None:
            try:
                self._connection.send(job)
            except (OSError, ValueError) as error:  # a broken pipe: it died (wait() says so)
                self._send_error = str(error)

        self._sender = threading.Thread(target=send, name="formation-figures", daemon=True)
        self._sender.start()

    def wait(self, timeout: float = WAIT_LIMIT) -> dict[str, Path]:
        """The figures' paths by name, once drawn.

        Raises:
            FigureWorkerError: it failed, exited without an answer or took over ``timeout`` s.
        """
        if self._sender is None:
            raise FigureWorkerError("no job was submitted")
        self._sender.join(timeout)
        try:
            if not self._connection.poll(timeout):
                self.close()
                raise FigureWorkerError(f"the figure process took over {timeout:.0f} s")
            reply = self._connection.recv()
        except (EOFError, OSError) as error:
            self._process.join(5)
            detail = f" (sending its job: {self._send_error})" if self._send_error else ""
            raise FigureWorkerError(
                f"the figure process exited with code {self._process.exitcode} and no answer{detail}"
                + (f": {error}" if str(error) else "")
            ) from None
        if "error" in reply:
            raise FigureWorkerError(f"the figure process failed: {reply['error']}")
        return {name: Path(path) for name, path in reply["paths"].items()}

    @property
    def pid(self) -> int | None:
        return self._process.pid

    def close(self) -> None:
        """Stop the process if it still runs (a run that ended without figures, or failed); idempotent."""
        try:
            self._connection.close()
        except OSError:
            pass
        if self._process.is_alive():
            self._process.kill()
        self._process.join(10)

    def __enter__(self) -> FigureWorker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
