"""The formation as the viewer draws it: robots (:class:`~formation.viz.visuals.RobotVisual`) and edges, saved as ``scene.json``.

One scene is drawn the same way live (commands sent to a meshcat server as
the simulation runs) and offline (commands recorded into ``replay.html``),
by :class:`formation.viz.view.SceneView`:

* every robot's visual geometry under its own node
  ``/meshcat/formation/robots/<name>``, whose transform is the robot's base
  placement; ``.../visuals/<geometry>`` are placed from the robot's own
  kinematics (:class:`formation.viz.posing.Poser`);
* every edge of the formation graph as a thin cylinder
  ``/meshcat/formation/edges/<i-j>`` between a frame of each robot, coloured
  by the size of its residual ``|Δf_ij|``. Which frames is the only thing
  the viewer asks of a constraint (:func:`edge_frames`), so that a new edge
  kind is drawn without a new case here.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from .server import ViewerError
from .visuals import RobotVisual, load_robot_visual

__all__ = ["EdgeVisual", "FormationScene", "ROOT", "edge_frames", "node_name"]

#: The scene's node under meshcat's root: ``/meshcat/formation``.
ROOT = "formation"
SCENE_VERSION = 1


def node_name(name: str) -> str:
    """A robot or edge name as one meshcat path element."""
    return str(name).replace("/", "_") or "_"



def edge_frames(constraint) -> tuple[str | None, str | None]:
    """The frames an edge's constraint joins, as it says itself: ``(frame_i, frame_j)``, ``None`` for "the end frame".

    This is the viewer's whole interface to an edge kind. A constraint
    between two frames (``frame_offset``, ``frame_pose``, and any later kind
    such as a distance between two frames) has the attributes ``frame_i`` and
    ``frame_j``: the frames' names on robots i and j, as
    :meth:`formation.robot.Robot.frame_id` resolves them. The edge is then
    drawn as a line between those frames' origins, coloured by the size of
    its residual (``constraint.residual(robot_i, q_i, robot_j, q_j)`` live,
    the recorded ``residual`` in a replay). A constraint without them (joint
    synchronisation) is drawn between the two robots' end frames. Nothing
    else of the constraint is read.
    """
    return getattr(constraint, "frame_i", None), getattr(constraint, "frame_j", None)


@dataclass
class EdgeVisual:
    """One edge ``i-j`` drawn between a frame of robot i and a frame of robot j.

    ``constraint`` and ``robots`` (private copies of the two robots, so that
    the viewer's thread never touches the simulation's ``pin.Data``) let the
    live view compute the residual; a replay reads it from the result instead.
    """

    name: str
    i: str
    j: str
    frame_i: int
    frame_j: int
    constraint: Any = None
    robots: tuple[Any, Any] | None = None

    def residual_norm(self, q_i: np.ndarray, q_j: np.ndarray) -> float:
        if self.constraint is None or self.robots is None:
            return float("nan")
        value = self.constraint.residual(self.robots[0], q_i, self.robots[1], q_j)
        return float(np.linalg.norm(value))


def _frame(robot, name: str | None, default: int) -> int:
    """The frame an edge is drawn to: ``name`` as the robot resolves it, else ``default``."""
    from ..errors import FormationError

    if name is None:
        return default
    try:
        return robot.frame_id(name)
    except FormationError:
        return default


class FormationScene:
    """What the viewer draws: robots (:class:`RobotVisual`), edges (:class:`EdgeVisual`), a colour scale.

    Build it with :meth:`from_graph` or :meth:`from_built`; :meth:`to_json` /
    :meth:`from_json` save it beside a run (``scene.json``) so that
    ``formation-replay`` can redraw the run later.
    """

    def __init__(self, robots: Sequence[RobotVisual], edges: Sequence[EdgeVisual], tolerance: float = 1e-2) -> None:
        self.robots = list(robots)
        self.edges = list(edges)
        self.tolerance = float(tolerance)
        self.by_name = {r.name: r for r in self.robots}

    @property
    def notes(self) -> list[str]:
        """One line per robot drawn with primitive shapes, saying why."""
        return [r.note for r in self.robots if r.note]

    @property
    def node_count(self) -> int:
        """Number of moving nodes (geometries and edges)."""
        return sum(r.geometry.ngeoms for r in self.robots) + len(self.edges)

    @classmethod
    def from_graph(
        cls,
        graph,
        tolerance: float = 1e-2,
        *,
        locked_joints: Mapping[str, Mapping[str, float]] | None = None,
        visuals: Mapping[str, RobotVisual] | None = None,
        stand_ins: bool = False,
    ) -> FormationScene:
        """The scene of a :class:`formation.graph.FormationGraph` (``stand_ins``: see :func:`load_robot_visual`)."""
        from ..robot import Robot

        visuals = dict(visuals or {})
        robots = []
        for name in graph.robot_names:
            robot = graph.robots[name]
            robots.append(
                visuals.get(name)
                or load_robot_visual(robot, locked_joints=(locked_joints or {}).get(name), stand_ins=stand_ins)
            )
        by_name = {r.name: r for r in robots}
        copies = {name: Robot(name, graph.robots[name].model, graph.robots[name].base_placement) for name in graph.robot_names}
        edges = []
        for edge in graph.edges:
            name_i, name_j = edge_frames(edge.constraint)
            frame_i = _frame(graph.robots[edge.i], name_i, by_name[edge.i].end_frame)
            frame_j = _frame(graph.robots[edge.j], name_j, by_name[edge.j].end_frame)
            edges.append(EdgeVisual(edge.name, edge.i, edge.j, frame_i, frame_j, edge.constraint, (copies[edge.i], copies[edge.j])))
        return cls(robots, edges, tolerance)

    @classmethod
    def from_built(cls, built, *, stand_ins: bool = False) -> FormationScene:
        """The scene of a :class:`formation.scenario.BuiltScenario` (``stand_ins``: see :func:`load_robot_visual`)."""
        # every joint held, those a `joints:` selection leaves out too (scene.json rebuilds the same robots)
        locked = getattr(built, "locked_joints", None) or {
            spec.name: dict(getattr(spec, "locked_joints", ()) or ()) for spec in built.scenario.robots
        }
        return cls.from_graph(
            built.graph, built.scenario.outputs.convergence_tolerance, locked_joints=locked, stand_ins=stand_ins
        )

    def for_replay(self) -> FormationScene | None:
        """This scene as a replay needs it, small enough to pickle: meshes as stand-ins
        (:func:`~formation.viz.visuals.with_stand_ins`), edges without their constraint
        (a replay reads the recorded residuals); ``None`` if a mesh cannot stand in."""
        from .visuals import with_stand_ins

        robots = [with_stand_ins(r) for r in self.robots]
        if any(r is None for r in robots):
            return None
        edges = [EdgeVisual(e.name, e.i, e.j, e.frame_i, e.frame_j) for e in self.edges]
        return FormationScene(robots, edges, self.tolerance)

    def to_json(self) -> dict:
        """Plain values that :meth:`from_json` rebuilds the scene from (URDFs are re-read)."""
        return {
            "scene_version": SCENE_VERSION,
            "tolerance": self.tolerance,
            "robots": [
                {
                    "name": r.name,
                    "urdf": str(r.urdf) if r.urdf is not None else None,
                    "package_dirs": list(r.package_dirs),
                    "base": r.base.homogeneous.tolist(),
                    "locked_joints": r.locked_joints,
                    "joints": list(r.model.names[1:]),
                    "root_joint": _root_joint(r.model),
                }
                for r in self.robots
            ],
            "edges": [
                {
                    "name": e.name,
                    "i": e.i,
                    "j": e.j,
                    "frame_i": self.by_name[e.i].model.frames[e.frame_i].name,
                    "frame_j": self.by_name[e.j].model.frames[e.frame_j].name,
                }
                for e in self.edges
            ],
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> FormationScene:
        """Rebuild a scene saved by :meth:`to_json` (robots re-read from their URDFs).

        Raises:
            ViewerError: a URDF is gone or the file is not a scene.
        """
        from ..errors import FormationError
        from ..robot import Robot

        try:
            robots = []
            built = {}
            for entry in data["robots"]:
                base = np.asarray(entry["base"], dtype=float)
                if entry.get("urdf") is None:
                    raise ViewerError(f"robot {entry['name']!r} has no URDF in the saved scene")
                robot = Robot.from_urdf(
                    entry["name"],
                    entry["urdf"],
                    pin.SE3(base[:3, :3], base[:3, 3]),
                    package_dirs=entry.get("package_dirs", ()),
                    locked_joints=entry.get("locked_joints") or None,
                    root_joint=entry.get("root_joint") or "urdf",
                )
                robots.append(load_robot_visual(robot, locked_joints=entry.get("locked_joints")))
                built[robot.name] = robot
            by_name = {r.name: r for r in robots}
            edges = []
            for entry in data["edges"]:
                fi = _frame(built[entry["i"]], entry.get("frame_i"), by_name[entry["i"]].end_frame)
                fj = _frame(built[entry["j"]], entry.get("frame_j"), by_name[entry["j"]].end_frame)
                edges.append(EdgeVisual(entry["name"], entry["i"], entry["j"], fi, fj))
            return cls(robots, edges, float(data.get("tolerance", 1e-2)))
        except (KeyError, TypeError, ValueError) as error:
            raise ViewerError(f"not a saved scene (scene.json): {type(error).__name__}: {error}") from None
        except FormationError as error:
            if isinstance(error, ViewerError):
                raise
            raise ViewerError(f"cannot rebuild the saved scene: {error}") from None

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_json(), indent=2) + "\n", encoding="utf-8")
        return path

    @classmethod
    def load(cls, path: str | Path) -> FormationScene:
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, ValueError) as error:
            raise ViewerError(f"cannot read {path}: {error}") from None
        return cls.from_json(data)


# -- drawing ---------------------------------------------------------------------------


def _root_joint(model: pin.Model) -> str:
    """How ``Robot.from_urdf`` rebuilds ``model``'s root: the kind of a root it added (Pinocchio names it
    ``root_joint``), else ``"urdf"`` (the URDF's own planar or floating joint, or a fixed base)."""
    from ..configuration_space import ROOT_JOINTS

    if model.njoints > 1 and model.names[1] == "root_joint" and model.joints[1].shortname() in ROOT_JOINTS:
        return ROOT_JOINTS[model.joints[1].shortname()]
    return "urdf"
