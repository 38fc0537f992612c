"""The run's figures drawn in a second process, while the first simulates and writes the replay.

``formation-run`` spends longer on its PNG figures than on most simulations:
importing matplotlib alone is 0.3-0.5 s. :class:`FigureWorker` starts a Python
process as soon as the scenario is loaded; it imports matplotlib and loads
its fonts while the run is built and simulated, receives the arrays the
figures show once the result exists (:meth:`FigureWorker.submit`), and draws
them with :func:`formation.viz.plots.write_figures` while the run writes its
replay; :meth:`FigureWorker.wait` returns their paths. The figures are the
ones :func:`~formation.viz.plots.write_figures` draws in-process, byte for byte
(the same module, the same matplotlib).

The worker runs :mod:`formation.viz.plots` on its own, loaded from its file:
it imports neither Pinocchio nor the rest of formation (the result travels as
plain arrays). It ignores Ctrl-C (the run decides: an interrupted run still
draws its partial result), and it exits when its input closes without a job,
so a run that stops early, or dies, leaves nothing behind.

Protocol: one pickled :func:`job` on the worker's stdin, then one JSON line
on its stdout, ``{"paths": {name: path}}`` or ``{"error": "..."}``.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path

__all__ = ["FigureWorker", "FigureWorkerError", "job", "wanted"]

#: Seconds :meth:`FigureWorker.wait` waits for the figures at most (a safety net, not a schedule).
WAIT_LIMIT = 600.0
#: The second process pays off only with a core to itself: it is used while the 1-minute load average is
#: at most the cores less this many (on two cores: 0.5, a machine all but idle).
SPARE_CORES = 1.5


def wanted(environ=None, load: float | None = None, cores: int | None = None) -> bool:
    """Whether to draw the figures in a second process: ``FORMATION_FIGURE_PROCESS`` (``1`` always,
    ``0`` never), else while a core is spare (:data:`SPARE_CORES`).

    Measured (benchmarks/bench_cli.py) on two cores that another job kept half busy, the second process
    cost ur5_pandas 1.2x the in-process time: it then shares a core with the simulation, and pays its own
    NumPy import and the arrays' copy (0.5-0.9 s of CPU).
    """
    value = (os.environ if environ is None else environ).get("FORMATION_FIGURE_PROCESS", "").strip().lower()
    if value in ("0", "false", "no", "off"):
        return False
    if value in ("1", "true", "yes", "on"):
        return True
    if cores is None:
        cores = os.cpu_count() or 1
    if load is None:
        try:
            load = os.getloadavg()[0]
        except OSError:  # pragma: no cover - no load average on this platform
            return False
    return cores >= 2 and load <= cores - SPARE_CORES

# What the worker process runs (``python -c``): plots.py loaded from its file, warmed up, then one job.
_SERVE = r"""
import importlib.util, json, pickle, signal, sys, traceback
signal.signal(signal.SIGINT, signal.SIG_IGN)
spec = importlib.util.spec_from_file_location("formation_plots_worker", sys.argv[1])
plots = importlib.util.module_from_spec(spec)
spec.loader.exec_module(plots)
plots.warm_up()
try:
    job = pickle.load(sys.stdin.buffer)
except EOFError:  # the run needs no figures after all
    sys.exit(0)
try:
    paths = plots.write_job(job)
    reply = {"paths": {name: str(path) for name, path in paths.items()}}
except Exception as error:
    reply = {"error": "".join(traceback.format_exception_only(type(error), error)).strip()}
sys.stdout.write(json.dumps(reply) + "\n")
sys.stdout.flush()
"""


class FigureWorkerError(RuntimeError):
    """The worker could not draw (the message has its error); the caller draws in-process instead."""


def job(result, directory: str | Path, *, units: Mapping[str, str] | None = None,
        row_labels: Mapping[str, Sequence[str]] | None = None, dpi: int = 120, title: str = "") -> dict:
    """What :func:`formation.viz.plots.write_job` needs: :func:`~formation.viz.plots.write_figures`'s
    arguments, the result as the plain arrays the figures read."""
    return {
        "result": {
            "time": result.time,
            "q": dict(result.q),
            "residual": dict(result.residual),
            "edge_names": list(result.edge_names),
            "leader": result.leader,
            "leader_error": result.leader_error,
            "leader_reference": result.leader_reference,
            "lyapunov": result.lyapunov,
            "status": result.status,
        },
        "directory": str(directory),
        "units": dict(units or {}),
        "row_labels": {k: list(v) for k, v in (row_labels or {}).items()},
        "dpi": int(dpi),
        "title": title,
    }


class FigureWorker:
    """One background process that draws one run's figures (see the module docstring)."""

    def __init__(self, process: subprocess.Popen) -> None:
        self._process = process
        self._writer: threading.Thread | None = None
        self._write_error = ""

    @classmethod
    def start(cls) -> FigureWorker:
        """Start the process (it imports matplotlib at once).

        Raises:
            FigureWorkerError: it cannot be started.
        """
        plots = Path(__file__).with_name("plots.py")
        try:
            process = subprocess.Popen(
                [sys.executable, "-c", _SERVE, str(plots)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            )
        except OSError as error:
            raise FigureWorkerError(f"cannot start the figure process: {error}") from None
        return cls(process)

    def submit(self, payload: dict) -> None:
        """Hand over one :func:`job` and return at once; the worker draws when it has matplotlib loaded.

        The pipe holds 64 kB and the worker reads only once it is ready, so a thread writes the
        arrays (megabytes) while the caller goes on.
        """
        if self._writer is not None:
            raise FigureWorkerError("the figure process takes one job")
        data = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
        stdin = self._process.stdin

        def write() -> None:
            try:
                stdin.write(data)
                stdin.close()
            except (OSError, ValueError) as error:  # a broken pipe: it died (wait() says so)
                self._write_error = str(error)

        self._writer = threading.Thread(target=write, name="formation-figures", daemon=True)
        self._writer.start()

    def wait(self, timeout: float = WAIT_LIMIT) -> dict[str, Path]:
        """The figures' paths by name, once drawn.

        Raises:
            FigureWorkerError: it failed, exited without an answer or took over ``timeout`` s.
        """
        if self._writer is None:
            raise FigureWorkerError("no job was submitted")
        self._writer.join(timeout)
        self._process.stdin = None  # the writer closed it: communicate() only reads
        try:
            line, _ = self._process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.close()
            raise FigureWorkerError(f"the figure process took over {timeout:.0f} s") from None
        except (OSError, ValueError) as error:
            raise FigureWorkerError(f"the figure process is gone: {error}") from None
        try:
            reply = json.loads(line.decode("utf-8").strip().splitlines()[-1])
        except (ValueError, IndexError):
            detail = f" (writing its input: {self._write_error})" if self._write_error else ""
            raise FigureWorkerError(
                f"the figure process exited with code {self._process.returncode} and no answer{detail}{self._stderr()}"
            ) from None
        if "error" in reply:
            raise FigureWorkerError(f"the figure process failed: {reply['error'].strip()}")
        return {name: Path(path) for name, path in reply["paths"].items()}

    def _stderr(self) -> str:
        try:
            if self._process.poll() is None:
                return ""
            text = self._process.stderr.read().decode("utf-8", "replace").strip()
        except (OSError, ValueError):
            return ""
        return f": {text[-1000:]}" if text else ""

    def close(self) -> None:
        """Stop the process if it still runs (a run that ended without figures, or failed); idempotent."""
        process = self._process
        if process.poll() is None:
            process.kill()
        for stream in (process.stdin, process.stdout, process.stderr):
            try:
                if stream is not None:
                    stream.close()
            except (OSError, ValueError):
                pass
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:  # pragma: no cover - a killed process always ends
            pass

    def __enter__(self) -> FigureWorker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
