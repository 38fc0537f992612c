"""The formation as a meshcat scene: robots' URDF visuals, formation-graph edges, camera.

One scene is drawn the same way live (commands sent to a meshcat server as
the simulation runs) and offline (commands recorded into ``replay.html``):

* every robot's visual geometry goes through Pinocchio's
  :class:`pinocchio.visualize.MeshcatVisualizer` under its own node
  ``/meshcat/formation/robots/<name>``, whose transform is the robot's base
  placement; ``.../visuals/<geometry>`` are placed from the robot's own
  kinematics, as ``MeshcatVisualizer.display`` does;
* every edge of the formation graph is a thin cylinder
  ``/meshcat/formation/edges/<i-j>/c<k>`` between the two robots' end frames
  (the constrained frames for task-space constraints, the last frame of the
  model otherwise), coloured by the size of its residual ``|Δf_ij|``:
  green at or below the convergence tolerance, through yellow, to red at 100
  times the tolerance (log scale).

Meshes with ``package://`` URIs resolve through the robot's package
directories (example-robot-data's are always among them). When a URDF's mesh
cannot be found, or a URDF has no visual geometry, the robot is drawn with
primitive shapes (a sphere per joint, a cylinder per link) and
:attr:`RobotVisual.note` says why, in words; loading never fails mid-run.

Nothing here is thread-safe: a :class:`SceneView` (which owns Pinocchio
``Data`` and a zmq socket) belongs to one thread at a time.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..robot import JointCoordinates
from .server import ViewerError
from .window import pack_set_transform

__all__ = [
    "EdgeVisual",
    "FormationScene",
    "RobotVisual",
    "SceneView",
    "load_robot_visual",
    "residual_colour",
]

ROOT = "formation"
SCENE_VERSION = 1

#: Primitive shapes of the fallback drawing, RGBA.
FALLBACK_COLOUR = np.array([0.80, 0.35, 0.75, 1.0])
#: The edge colour scale: green (|Δf| ≤ tolerance), yellow (10×), red (≥ 100×).
_GREEN, _YELLOW, _RED = np.array([0.10, 0.75, 0.25]), np.array([0.95, 0.80, 0.10]), np.array([0.90, 0.10, 0.10])
COLOUR_BINS = 6
EDGE_RADIUS = 0.008  # m
#: The floor's lines (meshcat's own grid is 0x888888), RGB.
GRID_COLOUR = 0x8C8C8C


def node_name(name: str) -> str:
    """A robot or edge name as one meshcat path element."""
    return str(name).replace("/", "_") or "_"


def residual_colour(norm: float, tolerance: float) -> tuple[float, float, float]:
    """RGB in [0, 1] for a residual of size ``norm``: green ≤ tolerance, yellow at 10×, red ≥ 100×."""
    return tuple(float(c) for c in _colour_of(_colour_level(norm, tolerance)))


def _colour_level(norm: float, tolerance: float) -> float:
    if not math.isfinite(norm):
        return 1.0
    if norm <= tolerance or tolerance <= 0:
        return 0.0 if tolerance > 0 else 1.0
    return min(1.0, math.log10(norm / tolerance) / 2.0)


def _colour_of(level: float) -> np.ndarray:
    if level <= 0.5:
        return _GREEN + (_YELLOW - _GREEN) * (level / 0.5)
    return _YELLOW + (_RED - _YELLOW) * ((level - 0.5) / 0.5)


def _colour_bin(norm: float, tolerance: float) -> int:
    return int(round(_colour_level(norm, tolerance) * (COLOUR_BINS - 1)))


def _bin_colour(index: int) -> np.ndarray:
    return _colour_of(index / (COLOUR_BINS - 1))


def _hex(rgb: Iterable[float]) -> int:
    r, g, b = (int(round(255 * min(1.0, max(0.0, c)))) for c in rgb)
    return (r << 16) + (g << 8) + b


# -- where commands go -----------------------------------------------------------------


# -- what is drawn ---------------------------------------------------------------------


@dataclass
class RobotVisual:
    """One robot as the viewer sees it.

    Attributes:
        name: the robot's name.
        model: its Pinocchio model (the one the simulation integrates).
        base: ``world_T_base``.
        geometry: the visual geometry (the URDF's, or the primitive fallback).
        end_frame: the frame edges are drawn to by default (the model's last frame).
        note: empty when the URDF's visuals are drawn; otherwise what went
            wrong and that primitive shapes are drawn instead.
        urdf: the URDF file, if known; ``package_dirs``: where its meshes were looked up.
        locked_joints: joints locked in the model, with their values (for scene.json).
        stand_ins: geometries whose shape stands in for a mesh not loaded, by name, with
            the facts a replay needs of it (:mod:`formation.viz.meshes`); empty when every
            mesh is loaded. :func:`materialise` loads them.
    """

    name: str
    model: pin.Model
    base: pin.SE3
    geometry: pin.GeometryModel
    end_frame: int
    note: str = ""
    urdf: Path | None = None
    package_dirs: tuple[str, ...] = ()
    locked_joints: dict[str, float] = field(default_factory=dict)
    stand_ins: dict[str, Any] = field(default_factory=dict)

    @property
    def fallback(self) -> bool:
        return bool(self.note)

    def corners(self, geometry_object) -> np.ndarray:
        """:func:`_local_corners` of one of its geometries (a stand-in's from its mesh's facts)."""
        fact = self.stand_ins.get(geometry_object.name)
        return fact.corners() if fact is not None else _local_corners(geometry_object)


def materialise(visual: RobotVisual, names=None) -> None:
    """Load the meshes of ``visual``'s stand-ins (``names``, default all) into its geometry model."""
    from .meshes import load_mesh

    for name in list(visual.stand_ins if names is None else names):
        g = visual.geometry.geometryObjects[visual.geometry.getGeometryId(name)]
        g.geometry = load_mesh(g)
        del visual.stand_ins[name]


def _stand_in_geometry(model: pin.Model, urdf: Path, dirs: Sequence[str]):
    """The visual model with a sphere for every mesh, their files, scales and facts from the cache; or ``(None, {})``.

    ``None`` when the URDF's meshes were never loaded (or changed since), or when the
    stand-ins do not match the cached meshes one for one.
    """
    import coal

    from .meshes import load_facts, urdf_without_meshes

    facts = load_facts(urdf, dirs)
    if facts is None:
        return None, {}
    try:
        text, count = urdf_without_meshes(urdf)
        if count != len(facts):
            return None, {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            geometry = pin.buildGeomFromUrdfString(model, text, pin.GeometryType.VISUAL, package_dirs=list(dirs))
    except (RuntimeError, ValueError):
        return None, {}
    patched = 0
    for g in geometry.geometryObjects:
        fact = facts.get(g.name)
        if fact is not None and isinstance(g.geometry, coal.Sphere):
            g.meshPath = fact.path
            g.meshScale = np.asarray(fact.scale, dtype=float)
            patched += 1
    if patched != count:
        return None, {}
    return geometry, facts


def _end_frame(model: pin.Model) -> int:
    """The last frame attached to the deepest joint (a tool or tip frame, usually)."""
    deepest = max(range(model.njoints), key=lambda j: (len(model.supports[j]), j))
    candidates = [f for f in range(len(model.frames)) if model.frames[f].parentJoint == deepest]
    return candidates[-1] if candidates else len(model.frames) - 1


def _skeleton(model: pin.Model, colour: np.ndarray = FALLBACK_COLOUR) -> pin.GeometryModel:
    """Primitive shapes for a model: a sphere at every joint, a cylinder along every link."""
    import coal

    geometry = pin.GeometryModel()
    segments: list[tuple[int, np.ndarray]] = []  # (joint, end point in that joint's frame)
    for j in range(1, model.njoints):
        parent = model.parents[j]
        segments.append((parent, np.asarray(model.jointPlacements[j].translation)))
    for f, frame in enumerate(model.frames):
        j = frame.parentJoint
        if j > 0 and not any(model.parents[c] == j for c in range(1, model.njoints)):
            offset = np.asarray(frame.placement.translation)
            if np.linalg.norm(offset) > 1e-6:
                segments.append((j, offset))
    lengths = [np.linalg.norm(p) for _, p in segments if np.linalg.norm(p) > 1e-6]
    radius = max(0.01, 0.06 * (max(lengths) if lengths else 0.2))

    def add(name: str, joint: int, placement: pin.SE3, shape) -> None:
        obj = pin.GeometryObject(name, joint, placement, shape)
        obj.meshColor = np.asarray(colour, dtype=float)
        geometry.addGeometryObject(obj)

    add("fallback_base", 0, pin.SE3(np.eye(3), np.array([0.0, 0.0, -radius])), coal.Box(4 * radius, 4 * radius, 2 * radius))
    for j in range(1, model.njoints):
        add(f"fallback_joint_{j}", j, pin.SE3.Identity(), coal.Sphere(1.5 * radius))
    seen: set[tuple[int, tuple[float, ...]]] = set()
    for k, (joint, end) in enumerate(segments):
        length = float(np.linalg.norm(end))
        key = (joint, tuple(np.round(end, 9)))
        if length < 1e-6 or key in seen:
            continue
        seen.add(key)
        rotation = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), end / length).toRotationMatrix()
        add(f"fallback_link_{k}", joint, pin.SE3(rotation, end / 2), coal.Cylinder(radius, length))
    return geometry


_MESH_LOADER = None


def _mesh_loader():
    """One coal mesh loader for the process: a mesh file that several robots use is read once (three Z1s: once)."""
    global _MESH_LOADER
    if _MESH_LOADER is None:
        import coal

        _MESH_LOADER = coal.CachedMeshLoader()
    return _MESH_LOADER


def load_robot_visual(robot, *, locked_joints: Mapping[str, float] | None = None, stand_ins: bool = False) -> RobotVisual:
    """The visual geometry of a :class:`formation.robot.Robot`, never raising for missing meshes.

    Uses ``robot.visual_model`` when the robot was loaded with its visuals;
    otherwise reads them from ``robot.urdf_path`` with ``robot.package_dirs``.
    A mesh that cannot be found, or a URDF without visuals, gives the
    primitive fallback with a :attr:`RobotVisual.note` saying so.

    ``stand_ins=True`` (a scene for ``replay.html`` only): when the URDF's meshes
    were loaded before, they are not loaded again: spheres stand in for them with
    the cached facts a replay needs (:mod:`formation.viz.meshes`, *Stand-ins*).
    Loading them in full caches those facts.
    """
    model = robot.model
    urdf = getattr(robot, "urdf_path", None)
    dirs = tuple(str(d) for d in getattr(robot, "package_dirs", ()) or ())
    geometry = getattr(robot, "visual_model", None)
    note = ""
    facts: dict = {}
    if geometry is None and urdf is not None and stand_ins:
        geometry, facts = _stand_in_geometry(model, Path(urdf), dirs)
    if geometry is None:
        if urdf is None:
            note = f"robot {robot.name!r}: no URDF file to read visuals from; drawing primitive shapes instead"
        else:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    geometry = pin.buildGeomFromUrdf(
                        model, str(urdf), pin.GeometryType.VISUAL, package_dirs=list(dirs), mesh_loader=_mesh_loader()
                    )
                _remember_meshes(geometry, Path(urdf), dirs)
            except (RuntimeError, ValueError) as error:
                looked = ", ".join(dirs) if dirs else "no package directories"
                note = (
                    f"robot {robot.name!r}: cannot load the visual geometry of {urdf}: {error} "
                    f"(package:// URIs were looked up in: {looked}); drawing primitive shapes "
                    f"(a sphere per joint, a cylinder per link) instead"
                )
                geometry = None
    if geometry is not None and geometry.ngeoms == 0:
        note = f"robot {robot.name!r}: its URDF {urdf} has no visual geometry; drawing primitive shapes instead"
        geometry = None
    if geometry is None:
        geometry = _skeleton(model)
    return RobotVisual(
        name=robot.name,
        model=model,
        base=robot.base_placement,
        geometry=geometry,
        end_frame=_end_frame(model),
        note=note,
        urdf=Path(urdf) if urdf is not None else None,
        package_dirs=dirs,
        locked_joints=dict(locked_joints or {}),
        stand_ins=dict(facts),
    )


def _remember_meshes(geometry: pin.GeometryModel, urdf: Path, dirs: Sequence[str]) -> None:
    """Cache the facts of a fully loaded visual model, for later stand-ins."""
    from .meshes import load_facts, mesh_facts, save_facts

    facts = mesh_facts(geometry)
    if facts and load_facts(urdf, dirs) != facts:
        save_facts(urdf, dirs, facts)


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
            frame_i = _frame(graph.robots[edge.i], getattr(edge.constraint, "frame_i", None), by_name[edge.i].end_frame)
            frame_j = _frame(graph.robots[edge.j], getattr(edge.constraint, "frame_j", None), by_name[edge.j].end_frame)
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


@dataclass
class Pose:
    """Every moving node's placement at one instant.

    ``nodes``: (path, 4×4 matrix with the mesh scale, 3×3 rotation) of each
    robot geometry; ``edges``: (path, 4×4 matrix, midpoint, 3×3 rotation,
    length, residual norm) of each edge cylinder. Paths are relative to the
    visualizer's root (``formation/...``).
    """

    nodes: list[tuple[str, np.ndarray, np.ndarray]]
    edges: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, float, float]]


def _local_corners(geometry_object) -> np.ndarray:
    """The eight corners (8, 3) of a geometry's bounding box in its own frame, m; its origin if it has none.

    Mesh vertices are loaded already scaled by ``meshScale``; primitives have
    their extent. A shape coal cannot bound counts as its origin.
    """
    try:
        shape = geometry_object.geometry
        shape.computeLocalAABB()
        low, high = np.asarray(shape.aabb_local.min_, dtype=float), np.asarray(shape.aabb_local.max_, dtype=float)
    except (AttributeError, RuntimeError, TypeError, ValueError):
        return np.zeros((1, 3))
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high >= low)):
        return np.zeros((1, 3))
    return np.array([[(low, high)[i][0], (low, high)[j][1], (low, high)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


def _quaternion(rotation: np.ndarray) -> list[float]:
    """three.js order: x, y, z, w."""
    return [float(c) for c in pin.Quaternion(np.asarray(rotation)).coeffs()]


_Y = np.array([0.0, 1.0, 0.0])


def _segments(a: np.ndarray, b: np.ndarray):
    """Unit cylinders along y (meshcat's) stretched from ``a`` to ``b`` (both (N, 3), m): matrices (N, 4, 4),
    midpoints (N, 3), rotations (N, 3, 3) and shown lengths (N,).

    The rotation is the shortest arc from y to ``u = (b - a) / |b - a|``: Pinocchio's
    ``Quaternion.FromTwoVectors(y, u).toRotationMatrix()`` (Eigen), computed here for all rows at
    once with Eigen's operations in Eigen's order, so bit for bit the same (tests/test_replay_motion.py):
    ``v = u / |u|``, ``s = sqrt((1 + v·y) 2)``, quaternion ``((y × v) (1 / s), s 0.5)``, then its
    matrix. Only a segment pointing (within 1e-12) straight down, where Eigen picks the axis by an
    SVD, is left to Pinocchio; one shorter than 1e-9 m is not turned. Element-wise operations only:
    a row gives the same bits alone as in a batch (the replay's frames all at once, :meth:`Poser.pose`
    one at a time).
    """
    a, b = np.asarray(a, dtype=float).reshape(-1, 3), np.asarray(b, dtype=float).reshape(-1, 3)
    d = b - a
    length = np.sqrt((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2])  # np.linalg.norm's sum, in its order
    moving = length > 1e-9
    with np.errstate(invalid="ignore", divide="ignore"):
        u = d / np.where(moving, length, 1.0)[:, None]
        v = u / np.sqrt((u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1]) + u[:, 2] * u[:, 2])[:, None]  # u.normalized()
    c = (v[:, 0] * 0.0 + v[:, 1] * 1.0) + v[:, 2] * 0.0  # v·y
    down = moving & (c < -1.0 + 1e-12)
    arc = moving & ~down
    s = np.sqrt(np.where(arc, (1.0 + c) * 2.0, 4.0))
    inverse = 1.0 / s
    axis = (1.0 * v[:, 2] - 0.0 * v[:, 1], 0.0 * v[:, 0] - 0.0 * v[:, 2], 0.0 * v[:, 1] - 1.0 * v[:, 0])  # y × v
    x = np.where(arc, axis[0] * inverse, 0.0)  # the quaternion (x, y, z, w); the identity where not turned
    y = np.where(arc, axis[1] * inverse, 0.0)
    z = np.where(arc, axis[2] * inverse, 0.0)
    w = np.where(arc, s * 0.5, 1.0)
    tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    rotation = np.empty((len(d), 3, 3))
    rotation[:, 0, 0], rotation[:, 0, 1], rotation[:, 0, 2] = 1.0 - (tyy + tzz), txy - twz, txz + twy
    rotation[:, 1, 0], rotation[:, 1, 1], rotation[:, 1, 2] = txy + twz, 1.0 - (txx + tzz), tyz - twx
    rotation[:, 2, 0], rotation[:, 2, 1], rotation[:, 2, 2] = txz - twy, tyz + twx, 1.0 - (txx + tyy)
    for k in np.flatnonzero(down):
        rotation[k] = pin.Quaternion.FromTwoVectors(_Y, u[k]).toRotationMatrix()
    shown = np.maximum(length, 1e-6)
    matrix = np.zeros((len(d), 4, 4))
    matrix[:, :3, :3] = rotation
    matrix[:, :3, 1] *= shown[:, None]  # the cylinder's axis (y) stretched to the segment
    middle = (a + b) / 2
    matrix[:, :3, 3] = middle
    matrix[:, 3, 3] = 1.0
    return matrix, middle, rotation, shown


class Poser:
    """The placement of every moving node of a scene from the robots' joint positions.

    Kinematics only (Pinocchio models and the geometries' parent joints and
    placements, no meshes, no meshcat): it pickles, so that the stream's
    sender process (:mod:`formation.viz.stream`) poses the scene without
    sharing an interpreter with the simulation.
    """

    def __init__(self, scene: FormationScene) -> None:
        self.tolerance = scene.tolerance
        self.names = [r.name for r in scene.robots]
        self.models = [r.model for r in scene.robots]
        # formation's joint coordinates (continuous joints as angles) to Pinocchio's configurations
        self.coordinates = [JointCoordinates(m) for m in self.models]
        self.bases = [r.base.homogeneous for r in scene.robots]
        self.geometries = []  # per robot: (path, parent joint, placement, mesh scale)
        for r in scene.robots:
            root = f"{ROOT}/robots/{node_name(r.name)}/visuals"
            self.geometries.append(
                [
                    (f"{root}/{g.name}", int(g.parentJoint), pin.SE3(g.placement), np.asarray(g.meshScale, dtype=float))
                    for g in r.geometry.geometryObjects
                ]
            )
        index = {name: k for k, name in enumerate(self.names)}
        self.edges = [
            (f"{ROOT}/edges/{node_name(e.name)}", index[e.i], index[e.j], e.frame_i, e.frame_j) for e in scene.edges
        ]
        self.end_frames = [r.end_frame for r in scene.robots]
        self._datas = None
        self._placements = None

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_datas"] = state["_placements"] = None
        return state

    @property
    def paths(self) -> list[str]:
        return [path for geometries in self.geometries for path, _, _, _ in geometries] + [e[0] for e in self.edges]

    def _kinematics(self, qs) -> list:
        if self._datas is None:
            self._datas = [m.createData() for m in self.models]
        for k, model in enumerate(self.models):
            configuration = self.coordinates[k].configuration(np.asarray(qs[k], dtype=float))
            pin.forwardKinematics(model, self._datas[k], configuration)
        return self._datas

    def frame_world(self, k: int, frame: int) -> np.ndarray:
        """World position of a frame of robot ``k`` (after :meth:`pose` or :meth:`_kinematics`)."""
        local = pin.updateFramePlacement(self.models[k], self._datas[k], frame).translation
        base = self.bases[k]
        return base[:3, :3] @ local + base[:3, 3]

    def pose(self, qs: Sequence[np.ndarray], norms: Sequence[float] | None = None) -> Pose:
        """Placements for joint positions ``qs`` (one vector per robot, scene order); ``norms``: |Δf| per edge."""
        datas = self._kinematics(qs)
        nodes = []
        for k, geometries in enumerate(self.geometries):
            oMi = datas[k].oMi
            for path, joint, placement, scale in geometries:
                oMg = oMi[joint] * placement
                matrix = oMg.homogeneous
                matrix[:3, :3] *= scale[None, :]
                nodes.append((path, matrix, oMg.rotation))
        ends = [(self.frame_world(i, frame_i), self.frame_world(j, frame_j)) for _, i, j, frame_i, frame_j in self.edges]
        matrices, middles, rotations, lengths = _segments(*(np.array(e).reshape(-1, 3) for e in zip(*ends))) if ends else ((),) * 4
        edges = [
            (path, matrices[m], middles[m], rotations[m], float(lengths[m]), float(norms[m]) if norms is not None else math.nan)
            for m, (path, *_) in enumerate(self.edges)
        ]
        return Pose(nodes, edges)

    def colour_bin(self, norm: float) -> int:
        return 0 if math.isnan(norm) else _colour_bin(norm, self.tolerance)

    def _geometry_placements(self):
        """Per robot: a geometry model of its nodes (parent joint and placement; a sphere for a shape) and its data.

        ``pin.updateGeometryPlacements`` then computes every node's ``oMi[joint] * placement`` in one
        call, the product :meth:`pose` takes node by node.
        """
        if self._placements is None:
            import coal

            self._placements = []
            for geometries in self.geometries:
                model = pin.GeometryModel()
                for path, joint, placement, _ in geometries:
                    model.addGeometryObject(pin.GeometryObject(path, joint, placement, coal.Sphere(1.0)))
                self._placements.append((model, model.createData()))
        return self._placements

    def node_placements(self, qs: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Every geometry node's position (G, 3) and rotation (G, 3, 3) in its robot's base frame, as :meth:`pose`
        gives them (the same products), for joint positions ``qs``; leaves the kinematics at ``qs``."""
        datas = self._kinematics(qs)
        count = sum(len(g) for g in self.geometries)
        positions, rotations = np.empty((count, 3)), np.empty((count, 3, 3))
        n = 0
        for k, (model, data) in enumerate(self._geometry_placements()):
            pin.updateGeometryPlacements(self.models[k], datas[k], model, data)
            if len(data.oMg):
                # one array per placement (its homogeneous matrix holds the same R and p): half the time of two
                placed = np.array([placement.homogeneous for placement in data.oMg])
                positions[n:n + len(placed)], rotations[n:n + len(placed)] = placed[:, :3, 3], placed[:, :3, :3]
                n += len(placed)
        return positions, rotations


def _quaternions(rotations: np.ndarray) -> np.ndarray:
    """``pin.Quaternion(R).coeffs()`` (x, y, z, w) of many rotations (..., 3, 3) at once, bit for bit.

    Eigen's conversion, operation for operation: the trace as Eigen sums three
    terms (``m00 + (m11 + m22)``); for a positive trace ``w`` from it, else the
    largest diagonal entry's component first.
    """
    R = np.asarray(rotations, dtype=float)
    M = R.reshape(-1, 3, 3)
    out = np.empty((len(M), 4))
    trace = M[:, 0, 0] + (M[:, 1, 1] + M[:, 2, 2])
    positive = trace > 0
    P = M[positive]
    t = np.sqrt(trace[positive] + 1.0)
    half = 0.5 / t
    out[positive, 3] = 0.5 * t
    out[positive, 0] = (P[:, 2, 1] - P[:, 1, 2]) * half
    out[positive, 1] = (P[:, 0, 2] - P[:, 2, 0]) * half
    out[positive, 2] = (P[:, 1, 0] - P[:, 0, 1]) * half
    rest = np.flatnonzero(~positive)
    if rest.size:
        N, r = M[rest], np.arange(rest.size)
        i = np.where(N[:, 1, 1] > N[:, 0, 0], 1, 0)
        i = np.where(N[:, 2, 2] > N[r, i, i], 2, i)
        j = (i + 1) % 3
        k = (j + 1) % 3
        t = np.sqrt(N[r, i, i] - N[r, j, j] - N[r, k, k] + 1.0)
        q = np.empty((rest.size, 4))
        q[r, i] = 0.5 * t
        t = 0.5 / t
        q[:, 3] = (N[r, k, j] - N[r, j, k]) * t
        q[r, j] = (N[r, j, i] + N[r, i, j]) * t
        q[r, k] = (N[r, k, i] + N[r, i, k]) * t
        out[rest] = q
    return out.reshape(R.shape[:-2] + (4,))


class LiveDrawing:
    """Sends poses to a meshcat window: one ``set_transform`` per node, edge colours when they change.

    With a :class:`ZmqWindow` it packs the commands itself (no meshcat
    import: the stream's sender process uses it) and sends a frame as one
    batch; with any other window it goes through the ``meshcat.Visualizer``.
    """

    def __init__(self, poser: Poser, vis) -> None:
        self.poser = poser
        self.vis = vis
        self.window = vis.window
        self.raw = hasattr(self.window, "send_frames")
        self._bins: list[int | None] = [None] * len(poser.edges)

    def _set_transform(self, path: str, matrix: np.ndarray) -> None:
        if self.raw:
            full = f"/meshcat/{path}"
            self.window.send_frames([b"set_transform", full.encode("utf-8"), pack_set_transform(full, matrix)])
        else:
            self.vis[path].set_transform(matrix)

    def _set_visible(self, path: str, visible: bool) -> None:
        if self.raw:
            import umsgpack

            full = f"/meshcat/{path}"
            data = {"type": "set_property", "path": full, "property": "visible", "value": visible}
            self.window.send_frames([b"set_property", full.encode("utf-8"), umsgpack.packb(data)])
        else:
            self.vis[path].set_property("visible", visible)

    def show(self, pose: Pose) -> None:
        for path, matrix, _ in pose.nodes:
            self._set_transform(path, matrix)
        for k, (path, matrix, _, _, _, norm) in enumerate(pose.edges):
            colour = self.poser.colour_bin(norm)
            previous = self._bins[k]
            if colour != previous:
                for b in range(COLOUR_BINS) if previous is None else (previous, colour):
                    self._set_visible(f"{path}/c{b}", b == colour)
                self._bins[k] = colour
            self._set_transform(path, matrix)
        flush = getattr(self.window, "flush", None)
        if flush is not None:
            flush()


class SceneView:
    """A :class:`FormationScene` drawn in one meshcat ``Visualizer`` (live or recording).

    Every robot's visual geometry is loaded through Pinocchio's
    ``MeshcatVisualizer`` under ``formation/robots/<name>`` (whose transform
    is the base placement). The whole formation hangs under
    ``/meshcat/formation``, shifted so that its centre sits at meshcat's
    origin: meshcat 0.3's orbit camera always looks at the origin. Each edge
    node holds one cylinder per colour of the scale (``c0`` green ... ``c5``
    red), one visible at a time: animating the visibility of persistent
    nodes survives meshcat's static export, which replays the animation
    before the objects it moves.

    Owns Pinocchio ``Data``: use it from one thread at a time.
    """

    def __init__(self, scene: FormationScene, vis, *, meshes=None) -> None:
        """``meshes``: a :class:`~formation.viz.meshes.MeshTable`; robot meshes then go into it (``replay.html``)
        and the window gets a :class:`~formation.viz.page.MeshObject` per geometry using one."""
        self.scene = scene
        self.vis = vis
        self.meshes = meshes
        if meshes is not None:
            meshes.plan(
                (g for r in scene.robots for g in r.geometry.geometryObjects),
                facts=[fact for r in scene.robots for fact in r.stand_ins.values()],
            )
        else:  # meshcat loads every mesh itself: stand-ins will not do
            for visual in scene.robots:
                materialise(visual)
        self.poser = Poser(scene)
        self.drawing = LiveDrawing(self.poser, vis)
        self.edge_paths = [e[0] for e in self.poser.edges]
        self.messages: list[str] = []
        self.centre = np.zeros(3)

    # loading

    def _load_robot(self, visual: RobotVisual) -> list[str]:
        from .meshcat_light import pinocchio_visualizer

        root = f"{ROOT}/robots/{node_name(visual.name)}"
        viz = (pinocchio_visualizer() if self.meshes is None else _table_visualizer(self.meshes, visual))(
            visual.model, None, visual.geometry
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            viz.initViewer(viewer=self.vis)
            viz.loadViewerModel(rootNodeName=root)
        self.vis[root].set_transform(visual.base.homogeneous)
        return [f"robot {visual.name!r}: {w.message}" for w in caught if issubclass(w.category, UserWarning)]

    def load(self, q0: Mapping[str, np.ndarray] | None = None, *, camera: bool = True) -> list[str]:
        """Send every object; returns the notes and warnings worth telling the user."""
        from .meshcat_light import geometry

        mg = geometry()

        messages = list(self.scene.notes)
        for visual in self.scene.robots:
            messages += self._load_robot(visual)
        for path in self.edge_paths:
            for b in range(COLOUR_BINS):
                material = mg.MeshLambertMaterial(color=_hex(_bin_colour(b)))
                self.vis[f"{path}/c{b}"].set_object(mg.Cylinder(1.0, EDGE_RADIUS), material)
        qs = self._q0(q0)
        if camera:
            self._frame(qs)
        self.show(self.pose(qs))
        self.messages = messages
        return messages

    def _q0(self, q0) -> dict[str, np.ndarray]:
        q0 = q0 or {}
        return {r.name: np.asarray(q0.get(r.name, np.zeros(r.model.nv)), dtype=float) for r in self.scene.robots}

    def bounds(self, qs: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """The world-frame box (low, high; (3,) each, m) around the whole formation at joint positions ``qs``.

        The corners of every visual geometry's own bounding box (the mesh's
        vertices, or the primitive's extent) placed by the robot's
        kinematics and base, the edges' end frames and the bases: what the
        camera must show, arms' reach included.
        """
        datas = self.poser._kinematics([qs[name] for name in self.poser.names])
        points = [np.asarray(r.base.translation, dtype=float) for r in self.scene.robots]
        for k, visual in enumerate(self.scene.robots):
            for g in visual.geometry.geometryObjects:
                oMg = visual.base * datas[k].oMi[g.parentJoint] * g.placement
                local = visual.corners(g)
                points.extend((oMg.rotation @ local.T).T + oMg.translation)
        for k in range(len(self.poser.names)):  # the end frames, where the edges are drawn
            points.append(self.poser.frame_world(k, self.poser.end_frames[k]))
        cloud = np.array(points)
        return cloud.min(axis=0), cloud.max(axis=0)

    def floor_height(self) -> float:
        """Where the robots stand, m (world z): the bottom of the lowest base.

        A robot's base is the geometry fixed to its base link (parent joint
        0); its bottom is that geometry's lowest point, or the base frame's
        height when the base link has none. (The base frame itself is not
        always at the bottom: the paper's planar arms have it at the top of
        their 10 cm pedestal, level with the stretched links.)
        """
        heights = []
        for visual in self.scene.robots:
            corners = [
                (oMg.rotation @ visual.corners(g).T).T + oMg.translation
                for g in visual.geometry.geometryObjects
                if g.parentJoint == 0
                for oMg in (visual.base * g.placement,)
            ]
            lowest = min((float(c[:, 2].min()) for c in corners), default=float(visual.base.translation[2]))
            heights.append(min(lowest, float(visual.base.translation[2])))
        return min(heights)

    def _frame(self, qs: Mapping[str, np.ndarray]) -> None:
        """Floor under the bases, camera framing the formation (:mod:`formation.viz.framing`).

        meshcat 0.3's orbit camera always looks at the origin, so the whole
        formation (``/meshcat/formation``), the floor (``/Grid``) and the
        axes (``/Axes``) are shifted by the framed box's centre. The floor
        replaces meshcat's own 20 m grid (``/Grid/<object>``, see
        :mod:`~formation.viz.framing` for why), at :meth:`floor_height`. The camera's position is a property of
        ``/Cameras/default/rotated/<object>``, in three.js's y-up frame.
        """
        from .meshcat_light import geometry

        mg = geometry()

        from .framing import floor_grid, place_camera, to_threejs

        low, high = self.bounds(qs)
        floor_z = self.floor_height() if self.scene.robots else float(low[2])
        ends, corners, _ = floor_grid(low, high, floor_z)
        # Frame the floor's corners too: every grid segment then starts in front of the camera.
        placement = place_camera(np.minimum(low, corners.min(axis=0)), np.maximum(high, corners.max(axis=0)), floor_z=floor_z)
        self.centre, self.placement, self.floor_z = placement.target, placement, floor_z
        shift = np.eye(4)
        shift[:3, 3] = -self.centre
        self.vis[ROOT].set_transform(shift)
        self.vis["/Axes"].set_transform(shift)
        self.vis["/Grid"].set_transform(shift)
        self.vis["/Grid"].set_object(
            mg.LineSegments(mg.PointsGeometry(ends.T.astype(np.float32)), mg.LineBasicMaterial(color=GRID_COLOUR))
        )
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", to_threejs(placement.offset))

    # posing

    def norms(self, qs: Mapping[str, np.ndarray]) -> list[float]:
        """|Δf| of every edge (NaN where the scene has no constraint, as in a replayed scene)."""
        return [e.residual_norm(qs[e.i], qs[e.j]) for e in self.scene.edges]

    def pose(self, qs: Mapping[str, np.ndarray], norms: Sequence[float] | None = None) -> Pose:
        """Placements of every node for joint positions ``qs``; edge residual norms computed if not given."""
        if norms is None:
            norms = self.norms(qs)
        return self.poser.pose([qs[name] for name in self.poser.names], norms)

    def colour_bin(self, norm: float) -> int:
        return self.poser.colour_bin(norm)

    def show(self, pose: Pose) -> None:
        """Send a pose (live)."""
        self.drawing.show(pose)

    def show_q(self, qs: Mapping[str, np.ndarray], norms: Sequence[float] | None = None) -> None:
        self.show(self.pose(qs, norms))

    # replay

    def animation(
        self,
        times: np.ndarray,
        q: Mapping[str, np.ndarray],
        residual: Mapping[str, np.ndarray] | None,
        *,
        fps: float,
        speed: float = 1.0,
    ):
        """A ``meshcat.animation.Animation`` of recorded motion and the number of its frames.

        Sampled at ``fps`` frames per simulated second and played at ``speed``
        times real time; ``q[name]`` is (T, n) at ``times`` (T,);
        ``residual[edge]`` is (T, m), its row norms colour the edges. A
        diverged run ends at its last finite sample.
        """
        from .meshcat_light import package

        package()
        from meshcat.animation import Animation

        times = np.asarray(times, dtype=float)
        animation = Animation(default_framerate=fps * speed)
        samples = _sample_indices(times, fps)
        norms = {}
        for edge in self.scene.edges:
            if residual is not None and edge.name in residual:
                values = np.asarray(residual[edge.name], dtype=float).reshape(len(times), -1)
                with np.errstate(invalid="ignore", over="ignore"):
                    norms[edge.name] = np.linalg.norm(values, axis=1)
        bins: list[int | None] = [None] * len(self.scene.edges)
        frames = 0
        for frame, index in enumerate(samples):
            qs = {name: np.asarray(q[name][index], dtype=float) for name in self.poser.names}
            if not all(np.all(np.isfinite(v)) for v in qs.values()):
                break
            edge_norms = [float(norms[e.name][index]) if e.name in norms else math.nan for e in self.scene.edges]
            pose = self.pose(qs, edge_norms)
            with animation.at_frame(self.vis, frame) as at:
                for path, matrix, rotation in pose.nodes:
                    at[path].set_property("position", "vector3", [float(x) for x in matrix[:3, 3]])
                    at[path].set_property("quaternion", "quaternion", _quaternion(rotation))
                for k, (path, _, middle, rotation, length, norm) in enumerate(pose.edges):
                    at[path].set_property("position", "vector3", [float(x) for x in middle])
                    at[path].set_property("quaternion", "quaternion", _quaternion(rotation))
                    at[path].set_property("scale", "vector3", [1.0, length, 1.0])
                    colour = self.colour_bin(norm)
                    if colour != bins[k]:  # discrete keys, only where the colour changes
                        for b in range(COLOUR_BINS) if bins[k] is None else (bins[k], colour):
                            at[f"{path}/c{b}"].set_property("visible", "boolean", b == colour)
                        bins[k] = colour
            frames += 1
        return animation, frames


    def motion(
        self,
        times: np.ndarray,
        q: Mapping[str, np.ndarray],
        residual: Mapping[str, np.ndarray] | None,
        *,
        fps: float,
        speed: float = 1.0,
        repetitions: float = math.inf,
    ) -> tuple[dict, int]:
        """The recorded motion for :func:`formation.viz.page.page_html`, and its number of frames.

        The same keys as :meth:`animation` (frames at ``fps`` per simulated
        second, played at ``fps * speed``; positions and quaternions of every
        geometry, position, quaternion and length of every edge, the edges'
        colour steps where they change), as float32 columns instead of
        meshcat ``Animation`` objects.
        """
        from .page import pack_motion, repetitions as _repetitions

        times = np.asarray(times, dtype=float)
        samples = _sample_indices(times, fps)
        norms = {}
        for edge in self.scene.edges:
            if residual is not None and edge.name in residual:
                values = np.asarray(residual[edge.name], dtype=float).reshape(len(times), -1)
                with np.errstate(invalid="ignore", over="ignore"):
                    norms[edge.name] = np.linalg.norm(values, axis=1)
        # the nodes' placements frame by frame (Pinocchio's products, as pose() takes them), their quaternions
        # at once (_quaternions: pin.Quaternion's, bit for bit); the edges' end points frame by frame, their
        # cylinders at once
        poser = self.poser
        node_count = len(poser.paths) - len(self.edge_paths)
        positions, rotations, ends = [], [], []
        visibility: dict[str, list] = {}
        bins: list[int | None] = [None] * len(self.scene.edges)
        # a diverged run's replay ends at its last sample whose every joint position is finite
        finite = np.ones(len(samples), dtype=bool)
        for name in poser.names:
            finite &= np.all(np.isfinite(np.asarray(q[name], dtype=float)[samples]), axis=1) if samples else finite
        if not finite.all():
            samples = samples[: int(np.argmin(finite))]
        frame_ends = sorted({(i, frame_i) for _, i, _, frame_i, _ in poser.edges} | {(j, frame_j) for _, _, j, _, frame_j in poser.edges})
        for frame, index in enumerate(samples):
            qs = [np.asarray(q[name][index], dtype=float) for name in poser.names]
            position, rotation = poser.node_placements(qs)
            positions.append(position)
            rotations.append(rotation)
            world = {end: poser.frame_world(*end) for end in frame_ends}  # each robot's end frame once
            ends.append([(world[i, frame_i], world[j, frame_j]) for _, i, j, frame_i, frame_j in poser.edges])
            for k, edge in enumerate(self.scene.edges):
                colour = self.colour_bin(float(norms[edge.name][index]) if edge.name in norms else math.nan)
                if colour != bins[k]:  # discrete keys, only where the colour changes
                    for b in range(COLOUR_BINS) if bins[k] is None else (bins[k], colour):
                        visibility.setdefault(f"{self.edge_paths[k]}/c{b}", []).append([frame, b == colour])
                    bins[k] = colour
        frames = len(positions)
        tracks, columns, column = [], [], 0
        if frames:
            nodes = np.empty((frames, node_count, 7))
            nodes[:, :, :3] = np.array(positions).reshape(frames, node_count, 3)
            nodes[:, :, 3:] = _quaternions(np.array(rotations).reshape(frames, node_count, 3, 3))
            # the edges of every frame at once (_segments: pose()'s bits, row by row)
            ends_array = np.array(ends, dtype=float).reshape(frames * len(self.edge_paths), 2, 3)
            _, middle, rotation, length = _segments(ends_array[:, 0], ends_array[:, 1])
            edges = np.empty((frames * len(self.edge_paths), 10))
            edges[:, :3], edges[:, 3:7], edges[:, 7], edges[:, 8], edges[:, 9] = middle, _quaternions(rotation), 1.0, length, 1.0
            edges = edges.reshape(frames, len(self.edge_paths), 10)
            for k, path in enumerate(p for p, _, _, _ in (g for gs in self.poser.geometries for g in gs)):
                for name, kind, lo, hi in (("position", "vector3", 0, 3), ("quaternion", "quaternion", 3, 7)):
                    tracks.append({"path": f"/meshcat/{path}", "name": f".{name}", "type": kind, "column": column, "size": hi - lo})
                    columns.append(nodes[:, k, lo:hi])
                    column += hi - lo
            for k, path in enumerate(self.edge_paths):
                for name, kind, lo, hi in (("position", "vector3", 0, 3), ("quaternion", "quaternion", 3, 7), ("scale", "vector3", 7, 10)):
                    tracks.append({"path": f"/meshcat/{path}", "name": f".{name}", "type": kind, "column": column, "size": hi - lo})
                    columns.append(edges[:, k, lo:hi])
                    column += hi - lo
            for path, keys in visibility.items():
                tracks.append({"path": f"/meshcat/{path}", "name": ".visible", "type": "boolean", "keys": keys})
        values, width = pack_motion(columns)
        return {
            "fps": fps * speed, "frames": frames, "width": width, "values": values, "tracks": tracks,
            "repetitions": _repetitions(repetitions),
        }, frames


def _table_visualizer(table, visual: RobotVisual | None = None):
    """A ``MeshcatVisualizer`` that puts mesh files into ``table`` (a MeshTable) instead of sending them whole
    (``visual``: the robot drawn, whose stand-ins it loads where meshcat must draw the mesh itself)."""
    from .meshcat_light import pinocchio_visualizer
    from .page import MeshObject

    class TableVisualizer(pinocchio_visualizer()):
        def loadViewerGeometryObject(self, geometry_object, geometry_type, color=None):
            key = table.key(geometry_object) if geometry_type == pin.GeometryType.VISUAL else None
            if key is None:
                if visual is not None and geometry_object.name in visual.stand_ins:  # meshcat draws it: the real mesh
                    materialise(visual, [geometry_object.name])
                    geometry_object = visual.geometry.geometryObjects[visual.geometry.getGeometryId(geometry_object.name)]
                return super().loadViewerGeometryObject(geometry_object, geometry_type, color)
            node = self.viewer[self.getViewerNodeName(geometry_object, geometry_type)]
            node.window.send(MeshObject(node.path.lower(), key, _materials(geometry_object, table.meshes[key], color)))

    return TableVisualizer


def _materials(geometry_object, mesh, color=None) -> list[dict]:
    """The materials meshcat gives a mesh (``MeshcatVisualizer.loadViewerGeometryObject``'s rules), lowered.

    A Collada file's own colours, one per group, unless the URDF overrides
    them (``overrideMaterial``) or a colour is forced; otherwise the URDF's
    colour with its transparency and Phong terms.
    """
    from .meshcat_light import geometry

    mg = geometry()

    def integer(rgba) -> int:
        return int(rgba[0] * 255) * 256**2 + int(rgba[1] * 255) * 256 + int(rgba[2] * 255)

    def material(rgba, phong=None) -> dict:
        m = mg.MeshPhongMaterial()
        m.color = integer(rgba)
        if float(rgba[3]) != 1.0:
            m.transparent = True
            m.opacity = float(rgba[3])
        if phong is not None:
            m.emissive = integer(phong.meshEmissionColor)
            m.specular = integer(phong.meshSpecularColor)
            m.shininess = phong.meshShininess * 100.0
        return m.lower(None)

    if mesh.colours and color is None and not geometry_object.overrideMaterial:
        # three.js's Collada loader: a Phong material of each effect's diffuse colour
        return [material(rgba) for rgba in mesh.colours]
    rgba = geometry_object.meshColor if color is None else color
    phong = geometry_object.meshMaterial
    phong = phong if geometry_object.overrideMaterial and isinstance(phong, pin.GeometryPhongMaterial) else None
    count = max(1, len(mesh.colours))
    return [material(rgba, phong)] * count


def _sample_indices(times: np.ndarray, fps: float) -> list[int]:
    """Indices of ``times`` nearest to 0, 1/fps, 2/fps, ... up to the last time."""
    if len(times) == 0:
        return []
    start, end = float(times[0]), float(times[-1])
    count = int(math.floor((end - start) * fps + 1e-9)) + 1
    targets = start + np.arange(count) / fps
    indices = np.clip(np.searchsorted(times, targets - 1e-12), 0, len(times) - 1)
    return [int(i) for i in indices]
