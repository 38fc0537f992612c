"""Where every moving node of a scene is, for the robots' joint positions: kinematics and the edges' colour scale.

* :class:`Poser` places each robot geometry node (``oMi[joint] * placement``,
  the product ``pinocchio.updateGeometryPlacements`` takes, with the mesh
  scale) and each edge's cylinder, stretched between the edge's two frames
  (:attr:`~formation.viz.scene.EdgeVisual.frame_i`, ``frame_j``). Each robot
  is posed by its full configuration through Pinocchio's forward kinematics
  (:class:`~formation.robot.JointCoordinates` maps formation's joint vector to
  Pinocchio's configuration), then by its base placement: nothing here
  assumes a fixed base beyond that placement.
* the colour of an edge is its residual's size ``|Δf_ij|`` on a log scale:
  green at or below the convergence tolerance, through yellow (10×), to red
  at 100× the tolerance, in :data:`COLOUR_BINS` steps (:func:`residual_colour`).

Kinematics only (Pinocchio models, no meshes, no meshcat): a :class:`Poser`
pickles, so that the stream's sender process (:mod:`formation.viz.stream`)
poses the scene without sharing an interpreter with the simulation.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from ..robot import JointCoordinates
from .scene import ROOT, node_name

if TYPE_CHECKING:
    from .scene import FormationScene

__all__ = ["COLOUR_BINS", "Pose", "Poser", "bin_colour", "hex_colour", "quaternion", "quaternions", "residual_colour", "segments"]

#: The edge colour scale: green (|Δf| ≤ tolerance), yellow (10×), red (≥ 100×).
_GREEN, _YELLOW, _RED = np.array([0.10, 0.75, 0.25]), np.array([0.95, 0.80, 0.10]), np.array([0.90, 0.10, 0.10])
#: Steps of the scale an edge is drawn in (one cylinder per step, one visible at a time).
COLOUR_BINS = 6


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


def bin_colour(index: int) -> np.ndarray:
    """RGB in [0, 1] of step ``index`` of the scale."""
    return _colour_of(index / (COLOUR_BINS - 1))


def hex_colour(rgb: Iterable[float]) -> int:
    """An RGB colour in [0, 1] as the integer three.js takes (0xRRGGBB)."""
    r, g, b = (int(round(255 * min(1.0, max(0.0, c)))) for c in rgb)
    return (r << 16) + (g << 8) + b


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


def quaternion(rotation: np.ndarray) -> list[float]:
    """three.js order: x, y, z, w."""
    return [float(c) for c in pin.Quaternion(np.asarray(rotation)).coeffs()]


_Y = np.array([0.0, 1.0, 0.0])


def segments(a: np.ndarray, b: np.ndarray):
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
        #: whether a robot moves about on a root joint (then a view frames the motion, not the first pose)
        self.moving = any(space.root is not None for space in self.coordinates)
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

    def kinematics(self, qs) -> list:
        """Every robot's Pinocchio data after forward kinematics at ``qs`` (one joint vector per robot, scene order)."""
        if self._datas is None:
            self._datas = [m.createData() for m in self.models]
        for k, model in enumerate(self.models):
            configuration = self.coordinates[k].configuration(np.asarray(qs[k], dtype=float))
            pin.forwardKinematics(model, self._datas[k], configuration)
        return self._datas

    def frame_world(self, k: int, frame: int) -> np.ndarray:
        """World position of a frame of robot ``k`` (after :meth:`pose` or :meth:`kinematics`)."""
        local = pin.updateFramePlacement(self.models[k], self._datas[k], frame).translation
        base = self.bases[k]
        return base[:3, :3] @ local + base[:3, 3]

    def frame_world_transform(self, k: int, frame: int) -> np.ndarray:
        """World placement (4, 4) of a frame of robot ``k`` (after :meth:`pose` or :meth:`kinematics`)."""
        return self.bases[k] @ pin.updateFramePlacement(self.models[k], self._datas[k], frame).homogeneous

    def pose(self, qs: Sequence[np.ndarray], norms: Sequence[float] | None = None) -> Pose:
        """Placements for joint positions ``qs`` (one vector per robot, scene order); ``norms``: |Δf| per edge."""
        datas = self.kinematics(qs)
        nodes = []
        for k, geometries in enumerate(self.geometries):
            oMi = datas[k].oMi
            for path, joint, placement, scale in geometries:
                oMg = oMi[joint] * placement
                matrix = oMg.homogeneous
                matrix[:3, :3] *= scale[None, :]
                nodes.append((path, matrix, oMg.rotation))
        ends = [(self.frame_world(i, frame_i), self.frame_world(j, frame_j)) for _, i, j, frame_i, frame_j in self.edges]
        matrices, middles, rotations, lengths = segments(*(np.array(e).reshape(-1, 3) for e in zip(*ends))) if ends else ((),) * 4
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
        datas = self.kinematics(qs)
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


def quaternions(rotations: np.ndarray) -> np.ndarray:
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
