"""``replay.html`` written in a helper process, its scene loaded while the run simulates.

meshcat's import (with Pinocchio's visualizers) and the scene's loading cost
more than the paper's whole simulation. So ``formation-run`` starts
:class:`ReplayWorker` first, before its own imports: a helper process
(:mod:`formation.viz.processes`) that waits, importing nothing, for its job.
Once the scenario is built, the run makes the replay's :class:`ReplayJob`
(the scene as
:meth:`FormationScene.for_replay <formation.viz.scene.FormationScene.for_replay>`
makes it, meshes as stand-ins, pickled, and the run's initial pose). A scene
that :mod:`formation.viz.replay_cache` holds (a run of this team started from
this pose before) costs the motion only, no meshcat: the run writes that page
itself once its result exists, and stops the process, which has not cost a
thing. Any other goes to the process (:meth:`ReplayWorker.prepare`), which
loads it into the page (:class:`~formation.viz.replay.ReplayPage`) through
meshcat, imported then, while the run simulates on the other core, and keeps
the loaded scene in the cache for the next run. Once the result exists it
receives the recorded motion (:meth:`ReplayWorker.submit`), writes
``replay.html`` whole and sends its path back (:meth:`ReplayWorker.wait`).
The page is the one :func:`~formation.viz.replay.write_replay` writes
in-process (meshcat's random object ids aside: a cached scene keeps those of
the run that loaded it).

Like the figure process, it ignores the stop signals and ends with its
parent, however the parent ended.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import processes
from .processes import WAIT_LIMIT, Helper, HelperError, next_message

if TYPE_CHECKING:
    import numpy as np

__all__ = ["ReplayJob", "ReplayWorker", "ReplayWorkerError", "motion_of", "wanted"]

#: ``FORMATION_REPLAY_PROCESS=0``: ``replay.html`` is written in the run's own process.
VARIABLE = "FORMATION_REPLAY_PROCESS"


def wanted(environ=None) -> bool:
    """Whether to write the replay in a second process: unless ``FORMATION_REPLAY_PROCESS`` is ``0`` (or ``false``, ``no``, ``off``)."""
    return processes.wanted(VARIABLE, environ)


@dataclass
class ReplayJob:
    """What a run's ``replay.html`` is made of before its motion: the scene sent light (:meth:`of`), the initial
    pose (joint positions by robot name), the edges' norms there, the page's path and title."""

    scene: Any
    initial: dict | None
    norms: list | None
    path: str
    title: str = ""

    @classmethod
    def of(cls, scene, initial: Mapping[str, np.ndarray] | None, path: str | Path, *, title: str = "") -> ReplayJob | None:
        """The job of ``scene`` (a :class:`~formation.viz.scene.FormationScene`) posed at ``initial``; ``None`` when
        it cannot be sent light (:meth:`~formation.viz.scene.FormationScene.for_replay`)."""
        import numpy as np

        light = scene.for_replay()
        if light is None:
            return None
        pose = None if initial is None else {name: np.asarray(q, dtype=float) for name, q in initial.items()}
        # the edges' colours at that pose, from their constraints (which stay with the full scene)
        norms = None if pose is None else [e.residual_norm(pose[e.i], pose[e.j]) for e in scene.edges]
        return cls(light, pose, norms, str(path), title)

    @cached_property
    def cached(self) -> bool:
        """Whether its scene is in the replay cache (:func:`formation.viz.replay.in_cache`): its page costs the
        motion only, and no meshcat."""
        from .replay import in_cache

        return in_cache(self.scene, self.initial, self.norms)

    def page(self):
        """Its :class:`~formation.viz.replay.ReplayPage`, the scene loaded (or taken from the cache, and kept there)."""
        from .replay import ReplayPage

        return ReplayPage(self.scene, self.initial, title=self.title, norms=self.norms, cache=True)

    def write(self, page, motion: Mapping) -> Path:
        """``page`` (:meth:`page`) with ``motion`` (:func:`motion_of`) written to its path, whole; the path."""
        from ..atomic import atomic_path

        text = page.html(motion["time"], motion["q"], motion["residual"])
        with atomic_path(self.path) as partial:  # whole or not at all (formation.atomic)
            partial.write_text(text, encoding="utf-8")
        return Path(self.path)


def motion_of(result) -> dict:
    """What a replay reads of ``result`` (a :class:`~formation.results.SimulationResult`): times, joint positions
    and residuals."""
    return {"time": result.time, "q": dict(result.q), "residual": dict(result.residual)}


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
    process_name = "formation-replay"

    @staticmethod
    def answer(connection) -> dict:
        """The scene loaded as soon as it comes (its imports then: a process stopped before costs nothing), then
        the motion written; the page's path."""
        job = next_message(connection)
        try:
            page, failure = job.page(), None
        except Exception as error:  # noqa: BLE001 - reported once the motion is asked for
            page, failure = None, error
        motion = next_message(connection)
        if failure is not None:
            raise failure
        return {"path": str(job.write(page, motion))}

    def prepare(self, scene, initial: Mapping[str, np.ndarray] | None, path: str | Path, *, title: str = "") -> bool:
        """Hand over the scene, posed at ``initial``, to be loaded now and written to ``path`` later; at once.

        ``scene``: a :class:`~formation.viz.scene.FormationScene`. Returns
        ``False`` (nothing sent) when it cannot be sent light
        (:meth:`ReplayJob.of`): the replay is then this process's to write.
        """
        job = ReplayJob.of(scene, initial, path, title=title)
        if job is not None:
            self.take(job)
        return job is not None

    def take(self, job: ReplayJob) -> None:
        """Hand over ``job``, to be loaded now and written later; at once."""
        if self.sent:
            raise ReplayWorkerError("the replay process takes one scene")
        self.send(job)

    def submit(self, result) -> None:
        """Hand over the recorded motion of ``result`` (a :class:`~formation.results.SimulationResult`); at once."""
        if self.sent != 1:
            raise ReplayWorkerError("the replay process takes the motion once, after its scene")
        self.send(motion_of(result))

    def wait(self, timeout: float = WAIT_LIMIT) -> Path:
        """The path of ``replay.html``, once written.

        Raises:
            ReplayWorkerError: it failed (``reported``: the replay's own error), exited without
            an answer or took over ``timeout`` s.
        """
        if self.sent != 2:
            raise ReplayWorkerError("no motion was submitted")
        return Path(self.receive(timeout)["path"])
