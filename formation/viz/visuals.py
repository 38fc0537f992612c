"""A robot's visual geometry as the viewer draws it: the URDF's visuals, or primitive shapes when they cannot be had.

* :func:`load_robot_visual` reads a :class:`formation.robot.Robot`'s visual
  geometry with Pinocchio (``buildGeomFromUrdf``; meshes with ``package://``
  URIs resolve through the robot's package directories, example-robot-data's
  among them). When a URDF's mesh cannot be found, or a URDF has no visual
  geometry, the robot is drawn with primitive shapes (a sphere per joint, a
  cylinder per link) and :attr:`RobotVisual.note` says why, in words:
  loading never fails mid-run.
* **stand-ins**: a scene drawn only into ``replay.html`` needs of each mesh
  its triangle count and bounding box only, cached once the meshes were
  loaded (:mod:`formation.viz.meshes`, *Stand-ins*); :func:`materialise`
  loads a stand-in's mesh where it is needed after all.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

__all__ = ["FALLBACK_COLOUR", "RobotVisual", "load_robot_visual", "local_corners", "materialise", "with_stand_ins"]

#: Primitive shapes of the fallback drawing, RGBA.
FALLBACK_COLOUR = np.array([0.80, 0.35, 0.75, 1.0])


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
        """:func:`local_corners` of one of its geometries (a stand-in's from its mesh's facts)."""
        fact = self.stand_ins.get(geometry_object.name)
        return fact.corners() if fact is not None else local_corners(geometry_object)


def materialise(visual: RobotVisual, names=None) -> None:
    """Load the meshes of ``visual``'s stand-ins (``names``, default all) into its geometry model."""
    from .meshes import load_mesh

    for name in list(visual.stand_ins if names is None else names):
        g = visual.geometry.geometryObjects[visual.geometry.getGeometryId(name)]
        g.geometry = load_mesh(g)
        del visual.stand_ins[name]


def with_stand_ins(visual: RobotVisual) -> RobotVisual | None:
    """``visual`` with a stand-in for each mesh it has loaded: what a replay drawn in another process needs.

    A loaded mesh (a coal BVH) pickles as every one of its triangles (a UR5 and
    two Pandas: 675 MB); its stand-in, a sphere with the mesh's facts
    (:func:`formation.viz.meshes.mesh_facts`), as a few numbers. ``visual`` itself
    when it has none loaded; ``None`` when one cannot stand in.
    """
    import dataclasses

    import coal

    from .meshes import mesh_facts

    if not any(isinstance(g.geometry, coal.BVHModelBase) for g in visual.geometry.geometryObjects):
        return visual
    facts = mesh_facts(visual.geometry)
    if facts is None:
        return None
    geometry = pin.GeometryModel()
    for g in visual.geometry.geometryObjects:
        copy = g.copy()  # (the mesh shared, not copied, until replaced)
        if g.name in facts:
            copy.geometry = coal.Sphere(1.0)  # as urdf_without_meshes writes them
        geometry.addGeometryObject(copy)
    return dataclasses.replace(visual, geometry=geometry, stand_ins={**visual.stand_ins, **facts})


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


def local_corners(geometry_object) -> np.ndarray:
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
