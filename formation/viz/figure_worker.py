"""The run's PNG figures drawn in a second process, while the first simulates and writes the replay.

Only ``outputs.figure_format: png`` needs it: the default SVG figures
(:mod:`formation.viz.svg`) cost milliseconds. A PNG figure costs matplotlib's
import (1.3 s on a two-core machine) and about 0.4 s of drawing each:
:class:`FigureWorker` starts a Python process as soon as the format is
known; it imports matplotlib and loads its fonts while the run is built and
simulated, receives the figures' :class:`~formation.viz.chart.Chart`
descriptions once the result exists (:meth:`FigureWorker.submit`), and draws
them with :func:`formation.viz.png.write` while the run writes its replay;
:meth:`FigureWorker.wait` returns their paths. The files are the ones
:func:`~formation.viz.plots.write_figures` draws in-process, byte for byte
(the same charts, the same module, the same matplotlib).

The worker imports ``formation.viz.png`` and what the charts' classes need
(:mod:`formation.viz.chart`, NumPy): not Pinocchio nor the rest of formation
(``formation/__init__.py`` imports its modules on first use). It ignores
Ctrl-C (the run decides: an interrupted run still draws its partial result),
and it exits when its input closes without a job, so a run that stops early,
or dies, leaves nothing behind.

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
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .chart import Chart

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

# What the worker process runs (``python -c``): formation.viz.png, warmed up, then one job.
_SERVE = r"""
import json, pickle, signal, sys, traceback
signal.signal(signal.SIGINT, signal.SIG_IGN)
from formation.viz import png
png.warm_up()
try:
    job = pickle.load(sys.stdin.buffer)
except EOFError:  # the run needs no figures after all
    sys.exit(0)
try:
    paths = png.write_job(job)
    reply = {"paths": {name: str(path) for name, path in paths.items()}}
except Exception as error:
    reply = {"error": "".join(traceback.format_exception_only(type(error), error)).strip()}
sys.stdout.write(json.dumps(reply) + "\n")
sys.stdout.flush()
"""


class FigureWorkerError(RuntimeError):
    """The worker could not draw (the message has its error); the caller draws in-process instead."""


def job(charts: Mapping[str, Chart], paths: Mapping[str, str | Path], *, dpi: int = 120) -> dict:
    """What :func:`formation.viz.png.write_job` needs: each figure's chart and its path, by name, and the resolution."""
    return {"charts": dict(charts), "paths": {name: str(paths[name]) for name in charts}, "dpi": int(dpi)}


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
        # the package this module belongs to first on the worker's path (it may not be installed)
        root = str(Path(__file__).resolve().parents[2])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
        try:
            process = subprocess.Popen(
                [sys.executable, "-c", _SERVE],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
            )
        except OSError as error:
            raise FigureWorkerError(f"cannot start the figure process: {error}") from None
        return cls(process)

    @classmethod
    def start_if_wanted(cls) -> FigureWorker | None:
        """A started worker, or ``None`` to draw the PNG figures in this process.

        In this process when matplotlib is already imported here (a study's
        worker, a notebook: the next figures cost no import), when no core is
        spare or ``FORMATION_FIGURE_PROCESS=0`` (:func:`wanted`), or when no
        process can be started.
        """
        if "matplotlib" in sys.modules or not wanted():
            return None
        try:
            return cls.start()
        except FigureWorkerError:
            return None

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
