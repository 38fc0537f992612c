"""Build once, run many: what the runs of one team share on a worker.

A study's points differ in numbers (initial states, gains, delays, seeds,
masses); most share a *team*: the same URDFs, joints, graph and edge kinds.
Building a point from nothing parses each URDF and checks its bodies
(:meth:`formation.robot.Robot.from_urdf`), then rebuilds the compiled loop's
models and looks up their generated code (:class:`formation.compiled.CompiledFormation`);
for a short run that costs more than the run. A :class:`TeamCache` keeps, per
worker thread:

* each URDF's parsed and checked model, keyed by its path, the digest of its
  content, its locked joints and root joint: a robot of a later point is a new
  :class:`~formation.robot.Robot` (its own ``pin.Data``, its own base
  placement and gravity) around a copy of that model, as ``from_urdf`` makes it;
* each team's compiled models (with their added frames and generated code),
  keyed by the graph's structure and checked by model equality: a later
  point's compiled loop takes its numbers (gains, offsets, damping, the law's
  parameters, base placements, the initial state, the plant's settings and
  imperfections) from its own controller, and its models from the cache.

* the last builds of points that read nothing of their initial states but the
  states (no gain left to ``auto``, no pre-check, no ``offset: initial``, no
  task-space reference resolved from the start: ``BuiltScenario.reads_initial``
  empty), with their compiled loops: a later point that differs from one of
  them in its robots' initial states only is that build with its own states
  (:func:`formation.scenario.build.with_starts`), and runs on the same compiled
  loop. A study of random starts so builds its team once per worker.

Nothing a run computes depends on the cache: every number is set from the
point, and the result is that of a fresh ``formation-run`` of it bit for bit
(``tests/test_study_team.py``, on both engines, with derived gains and
imperfections, and for starts of one build).

>>> from formation.study.team import TeamCache
>>> teams = TeamCache()
>>> teams.stats()
{'urdf_hits': 0, 'urdf_loads': 0, 'team_hits': 0, 'team_builds': 0, 'start_hits': 0}
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from pathlib import Path

import pinocchio as pin

from ..compiled import CompiledFormation
from ..robot import Robot

__all__ = ["TeamCache", "team_structure", "worker_teams"]

#: Teams (distinct structures) one cache keeps, least recently used dropped first.
MAX_TEAMS = 16

#: Parsed URDF models one cache keeps.
MAX_MODELS = 64

#: Builds one cache keeps for other starts of their scenario.
MAX_STARTS = 4


def _digest(path: Path) -> str:
    return hashlib.blake2b(path.read_bytes(), digest_size=16).hexdigest()


def team_structure(controller) -> tuple:
    """What two teams must share to share compiled models: robots (order), leader, edges' robots, kinds and frames.

    The models themselves are compared too (:meth:`TeamCache.fast`): a base
    rotation sets a model's gravity.
    """
    graph = controller.graph
    edges = tuple(
        (edge.i, edge.j, type(edge.constraint).__name__,
         getattr(edge.constraint, "frame_i", None), getattr(edge.constraint, "frame_j", None))
        for edge in graph.edges
    )
    return (type(controller).__name__, graph.leader, tuple(graph.depth_first_order), edges)


class _SharedModelsFormation(CompiledFormation):
    """A :class:`CompiledFormation` whose compiled models are an earlier team's of the same structure.

    The models, their frames and their generated code are what
    :meth:`CompiledFormation.__init__` would make again from equal
    ``pin.Model`` s; every number comes from ``controller``.
    """

    def __init__(self, controller, donor: CompiledFormation) -> None:
        self._donor = donor
        super().__init__(controller, num_threads="auto")

    def _compiled_models(self, robots) -> list:
        return list(self._donor._dynamics)

    def _frame(self, i: int, name: str) -> int:
        return self._donor._frames[(id(self._dynamics[i]), name)]

    def _generate(self, robots) -> tuple[list[bool], list[str]]:
        return list(self._donor.generated), list(self._donor.codegen_notes)


class _Fast:
    """What :func:`formation.runner._simulate` needs of a fast path: ``run`` and ``run_reduced`` (as
    :class:`formation.fast.FastFormation`), and ``run_reduced_many`` (:func:`formation.study.task.run_starts`)."""

    def __init__(self, compiled: CompiledFormation) -> None:
        self.compiled = compiled

    def run(self, settings, initial=None, observers=(), imperfections=None):
        return self.compiled.run(settings, initial, observers, imperfections)

    def run_reduced(self, settings, initial=None, imperfections=None, *, final_window):
        return self.compiled.run_reduced(settings, initial, imperfections, final_window=final_window)

    def run_reduced_many(self, settings, initials, imperfections=None, *, final_window):
        return self.compiled.run_reduced_many(settings, initials, imperfections, final_window=final_window)


class TeamCache:
    """One worker thread's parsed URDFs and compiled teams (see the module's docstring).

    Args:
        max_teams: distinct team structures kept.
        max_models: distinct parsed URDFs kept.
        max_starts: builds kept for other starts of their scenario.
    """

    def __init__(self, max_teams: int = MAX_TEAMS, max_models: int = MAX_MODELS, max_starts: int = MAX_STARTS) -> None:
        self.max_teams = max_teams
        self.max_models = max_models
        self.max_starts = max_starts
        self._models: OrderedDict[tuple, tuple[pin.Model, tuple]] = OrderedDict()
        self._teams: OrderedDict[tuple, CompiledFormation] = OrderedDict()
        # builds that other starts can share: (the scenario without its starts, the build, its compiled loop or None)
        self._starts: list[list] = []
        self._stats = {"urdf_hits": 0, "urdf_loads": 0, "team_hits": 0, "team_builds": 0, "start_hits": 0}

    def stats(self) -> dict[str, int]:
        """How often a URDF, a team or a build came from the cache (hits) or was made (loads, builds)."""
        return dict(self._stats)

    def build(self, scenario, *, precheck: bool = True):
        """:func:`formation.scenario.build` of ``scenario``: an earlier build of it with other starts, if any.

        A build that read its initial states only for the states themselves
        (``reads_initial`` empty, which needs ``precheck=False``) is kept; a
        later scenario equal to it but for its robots' initial states, its
        URDFs' content the same, is that build with its own states
        (:func:`~formation.scenario.build.with_starts`).
        """
        from ..scenario.build import build, with_starts, without_starts

        if precheck:
            return build(scenario, load_robot=self.load_robot)
        try:  # (and the same URDFs' content: a file edited during a study is read again, as load_robot reads it)
            key = (without_starts(scenario), tuple(_digest(Path(spec.urdf)) for spec in scenario.robots))
        except (OSError, TypeError):  # a file missing or unreadable: the build says which
            return build(scenario, load_robot=self.load_robot, precheck=False)
        for at, entry in enumerate(self._starts):
            if entry[0] == key:
                self._starts.insert(0, self._starts.pop(at))
                self._stats["start_hits"] += 1
                return with_starts(entry[1], scenario)
        built = build(scenario, load_robot=self.load_robot, precheck=False)
        if not built.reads_initial:
            self._starts.insert(0, [key, built, None])
            del self._starts[self.max_starts:]
        return built

    def load_robot(
        self,
        name: str,
        urdf_path: str | Path,
        base_placement: pin.SE3 | None = None,
        *,
        package_dirs: Sequence[str | Path] = (),
        load_visuals: bool = False,
        locked_joints: Mapping[str, float] | None = None,
        root_joint: str | None = None,
    ) -> Robot:
        """:meth:`Robot.from_urdf`, parsing each URDF (with its locks and root joint) once.

        The first load of a file is ``from_urdf`` itself (its errors, its
        checks); a later one is ``Robot(name, model, base_placement, ...)``
        around a copy of the same model, which is what ``from_urdf`` ends with.
        Visual geometry is not cached (a study loads none).
        """
        if load_visuals or package_dirs:
            return Robot.from_urdf(name, urdf_path, base_placement, package_dirs=package_dirs, load_visuals=load_visuals,
                                   locked_joints=locked_joints, root_joint=root_joint)
        path = Path(urdf_path)
        try:
            key = (str(path.resolve()), _digest(path), tuple(sorted((locked_joints or {}).items())), root_joint)
        except OSError:  # missing, a directory: from_urdf says which
            key = None
        known = self._models.get(key) if key is not None else None
        if known is None:
            robot = Robot.from_urdf(name, path, base_placement, locked_joints=locked_joints, root_joint=root_joint)
            self._stats["urdf_loads"] += 1
            if key is not None:
                self._models[key] = (pin.Model(robot.model), robot.package_dirs)
                while len(self._models) > self.max_models:
                    self._models.popitem(last=False)
            return robot
        self._models.move_to_end(key)
        self._stats["urdf_hits"] += 1
        model, dirs = known
        return Robot(name, model, base_placement, urdf_path=path, package_dirs=dirs)

    def fast(self, controller):
        """The compiled loop of ``controller``: its models from an earlier team of equal models, if any.

        Raises:
            FastPathUnsupportedError: as :class:`formation.fast.FastFormation`.
        """
        for entry in self._starts:  # another start of a kept build: its own compiled loop
            if entry[1].controller is controller:
                if entry[2] is None:
                    entry[2] = self._fast(controller)
                return entry[2]
        return self._fast(controller)

    def _fast(self, controller):
        key = team_structure(controller)
        donor = self._teams.get(key)
        if donor is not None and self._same_models(donor, controller):
            self._teams.move_to_end(key)
            self._stats["team_hits"] += 1
            return _Fast(_SharedModelsFormation(controller, donor))
        compiled = CompiledFormation(controller, num_threads="auto")
        self._stats["team_builds"] += 1
        self._teams[key] = compiled
        self._teams.move_to_end(key)
        while len(self._teams) > self.max_teams:
            self._teams.popitem(last=False)
        return _Fast(compiled)

    @staticmethod
    def _same_models(donor: CompiledFormation, controller) -> bool:
        ours, theirs = controller.graph.robots, donor.graph.robots
        return all(ours[name].model == theirs[name].model for name in donor.order)


_local = threading.local()


def worker_teams() -> TeamCache:
    """This thread's :class:`TeamCache` (a Dask worker's threads each run one point at a time)."""
    cache = getattr(_local, "teams", None)
    if cache is None:
        cache = _local.teams = TeamCache()
    return cache
