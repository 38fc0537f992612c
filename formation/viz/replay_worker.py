"""``replay.html`` written in a helper process, its scene loaded while the run simulates.

meshcat's import (with Pinocchio's visualizers) and the scene's loading cost
more than the paper's whole simulation. So ``formation-run`` starts
:class:`ReplayWorker` first, before its own imports: a helper process
(:mod:`formation.viz.processes`); once the scenario is built it receives the
scene (:meth:`ReplayWorker.prepare`:
:meth:`FormationScene.for_replay <formation.viz.scene.FormationScene.for_replay>`,
meshes as stand-ins, pickled) and the run's initial pose, and loads them into
the page (:class:`~formation.viz.replay.ReplayPage`) while the run simulates
on the other core: from :mod:`formation.viz.replay_cache` when a run of this
team started from this pose before (no meshcat import at all), else through
meshcat (imported then), keeping the loaded scene there for the next run. Once
the result exists it receives the recorded motion (:meth:`ReplayWorker.submit`),
writes ``replay.html`` whole and sends its path back (:meth:`ReplayWorker.wait`).
The page is the one :func:`~formation.viz.replay.write_replay` writes
in-process (meshcat's random object ids aside: a cached scene keeps those of
the run that loaded it).

Like the figure process, it ignores the stop signals and ends with its
parent, however the parent ended.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from . import processes
from .processes import WAIT_LIMIT, Helper, HelperError, next_message

if TYPE_CHECKING:
    import numpy as np

__all__ = ["ReplayWorker", "ReplayWorkerError", "wanted"]

#: ``FORMATION_REPLAY_PROCESS=0``: ``replay.html`` is written in the run's own process.
VARIABLE = "FORMATION_REPLAY_PROCESS"


def wanted(environ=None) -> bool:
    """Whether to write the replay in a second process: unless ``FORMATION_REPLAY_PROCESS`` is ``0`` (or ``false``, ``no``, ``off``)."""
    return processes.wanted(VARIABLE, environ)


class ReplayWorkerError(HelperError):
    """The worker could not write the replay (the message says why; ``reported``: the replay's own error)."""


class ReplayWorker(Helper):
    """One helper process that writes one run's ``replay.html`` (see the module docstring).

    The figure process's rules (:class:`~formation.viz.figure_worker.FigureWorker`), for meshcat:
    :meth:`~formation.viz.processes.Helper.start_if_wanted` gives ``None`` where this process has meshcat
    already, is a daemon or ``FORMATION_REPLAY_PROCESS=0``.
    """

    what = "the replay process"
    error = ReplayWorkerError
    variable = VARIABLE
    module = "meshcat"
    warm_up_module = "formation.viz.replay_cache"  # (meshcat is imported for a scene not in the cache only)
    process_name = "formation-replay"

    @staticmethod
    def answer(connection) -> dict:
        """The scene loaded as soon as it comes, then the motion written; the page's path."""
        from ..atomic import atomic_path
        from .replay import ReplayPage

        job = next_message(connection)
        try:
            page = ReplayPage(job["scene"], job["initial"], title=job["title"], norms=job["norms"], cache=True)
            failure = None
        except Exception as error:  # noqa: BLE001 - reported once the motion is asked for
            page, failure = None, error
        motion = next_message(connection)
        if failure is not None:
            raise failure
        text = page.html(motion["time"], motion["q"], motion["residual"])
        with atomic_path(job["path"]) as partial:  # whole or not at all (formation.atomic)
            partial.write_text(text, encoding="utf-8")
        return {"path": str(job["path"])}

    def prepare(self, scene, initial: Mapping[str, np.ndarray] | None, path: str | Path, *, title: str = "") -> bool:
        """Hand over the scene, posed at ``initial``, to be loaded now and written to ``path`` later; at once.

        ``scene``: a :class:`~formation.viz.scene.FormationScene`. Returns
        ``False`` (nothing sent) when it cannot be sent light
        (:meth:`~formation.viz.scene.FormationScene.for_replay`): the replay is
        then this process's to write.
        """
        if self.sent:
            raise ReplayWorkerError("the replay process takes one scene")
        import numpy as np

        light = scene.for_replay()
        if light is None:
            return False
        pose = None if initial is None else {name: np.asarray(q, dtype=float) for name, q in initial.items()}
        # the edges' colours at that pose, from their constraints (which stay here)
        norms = None if pose is None else [e.residual_norm(pose[e.i], pose[e.j]) for e in scene.edges]
        self.send({"scene": light, "initial": pose, "norms": norms, "path": str(path), "title": title})
        return True

    def submit(self, result) -> None:
        """Hand over the recorded motion of ``result`` (a :class:`~formation.results.SimulationResult`); at once."""
        if self.sent != 1:
            raise ReplayWorkerError("the replay process takes the motion once, after its scene")
        self.send({"time": result.time, "q": dict(result.q), "residual": dict(result.residual)})

    def wait(self, timeout: float = WAIT_LIMIT) -> Path:
        """The path of ``replay.html``, once written.

        Raises:
            ReplayWorkerError: it failed (``reported``: the replay's own error), exited without
            an answer or took over ``timeout`` s.
        """
        if self.sent != 2:
            raise ReplayWorkerError("no motion was submitted")
        return Path(self.receive(timeout)["path"])
