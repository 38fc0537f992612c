"""Where the viewer's camera and floor go, from the formation's bounding box (pure geometry).

Why this is its own module: the placement is mathematics on a box, testable
without meshcat or a browser, and both the live view and ``replay.html``
(:class:`formation.viz.view.SceneView`) use it, whatever the team: the box
is the scene's (:func:`scene_bounds`: every geometry of every robot at its
configuration), the floor under the lowest base (:func:`floor_height`),
:func:`frame_scene` both. A team that moves about (robots on a planar or
free-flyer root) is framed over its motion: a replay over the whole run
(:func:`motion_bounds`), a live view, before the run, over the leader's
reference (:func:`reference_bounds`).

* :func:`place_camera`: an elevated, oblique view of an axis-aligned box,
  at the smallest distance that keeps all eight corners inside meshcat's
  default field of view (a ``THREE.PerspectiveCamera`` of 75° vertical
  field of view), with a margin.
* :func:`floor_grid`: a floor of short segments at the height of the lowest
  base, covering the box's footprint. Short segments rather than meshcat's
  own 20 m ``GridHelper`` (one 20 m line per row): Chromium's software
  renderer (SwiftShader, the headless browser's WebGL) drops a line whose end
  lies behind the camera instead of clipping it, so with the camera standing
  inside that grid only the lines of its far corner were drawn, converging
  at the horizon above the robots like a ceiling. Each segment here is one
  cell long and, by :func:`place_camera`'s framing of the floor's corners,
  every one of them starts in front of the default camera.

Frames: world (z up), metres. Nothing here imports meshcat or Pinocchio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ASPECT", "FOV_DEG", "CameraPlacement", "Framing", "floor_grid", "floor_height", "frame_scene", "grid_spacing",
    "motion_bounds", "place_camera", "reference_bounds", "scene_bounds", "to_threejs",
]

#: meshcat 0.3's default camera: ``new THREE.PerspectiveCamera(75, aspect, 0.01, 100)`` (vertical fov, degrees).
FOV_DEG = 75.0
#: Its near and far planes, m.
NEAR, FAR = 0.01, 100.0
#: The narrowest window framed for, width / height: meshcat's view fills the browser window, which is
#: usually landscape; a narrower one crops the sides (scroll to zoom out).
ASPECT = 4 / 3
#: The smallest box edge framed, m (a single point would otherwise put the camera on it).
MIN_EXTENT = 0.2


@dataclass(frozen=True)
class CameraPlacement:
    """A camera looking at ``target`` from ``position`` (both (3,), world frame, m)."""

    target: np.ndarray
    position: np.ndarray

    @property
    def offset(self) -> np.ndarray:
        """``position - target``, (3,) m."""
        return self.position - self.target

    @property
    def distance(self) -> float:
        """m."""
        return float(np.linalg.norm(self.offset))


def _corners(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The eight corners of the box [low, high], (8, 3)."""
    return np.array([[(low, high)[i][0], (low, high)[j][1], (low, high)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


def _box(low, high) -> tuple[np.ndarray, np.ndarray]:
    low, high = np.asarray(low, dtype=float).reshape(3), np.asarray(high, dtype=float).reshape(3)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high >= low)):
        raise ValueError(f"not a box: low {low.tolist()}, high {high.tolist()}")
    centre = (low + high) / 2
    half = np.maximum((high - low) / 2, MIN_EXTENT / 2)
    return centre - half, centre + half


def view_direction(low, high, *, elevation_deg: float = 30.0, oblique_deg: float = 30.0) -> np.ndarray:
    """Unit vector (3,) from the box's centre towards the camera.

    Horizontally: square to the box's longer horizontal side (so that a row
    of robots is seen side by side, not one behind the other), turned by
    ``oblique_deg`` so that depth shows, from the (+x, −y) quadrant
    ("front right"). Vertically: ``elevation_deg`` above the horizon.
    """
    low, high = _box(low, high)
    extent = high - low
    # Long along x: look from -y (azimuth -90°), turned towards +x; long along y: from +x (0°), turned towards -y.
    azimuth = math.radians(-90.0 + oblique_deg if extent[0] >= extent[1] else -oblique_deg)
    elevation = math.radians(elevation_deg)
    return np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])


def place_camera(
    low,
    high,
    *,
    fov_deg: float = FOV_DEG,
    aspect: float = ASPECT,
    elevation_deg: float = 30.0,
    oblique_deg: float = 30.0,
    fill: float = 0.9,
    floor_z: float | None = None,
) -> CameraPlacement:
    """The camera that frames the box [low, high] (each (3,), world, m), looking at its centre.

    The distance is the smallest at which every corner of the box projects
    within ``fill`` of the half-width and half-height of the image, for a
    perspective camera of vertical field of view ``fov_deg`` and width /
    height ``aspect`` (:data:`ASPECT` by default: a wider window only widens
    the view). For a corner at ``d`` from the centre, with ``u`` the unit vector
    to the camera and ``r``, ``v`` the image's right and up directions, its
    depth is ``D - d·u``, so it fits when ``D ≥ d·u + |d·r| / (fill tan(fov_h/2))``
    and ``D ≥ d·u + |d·v| / (fill tan(fov/2))``: the distance is the largest
    such bound (exact for the box, not a bounding sphere).

    With ``floor_z``, the elevation is raised (up to 75°) until the camera is
    above that height by at least a fifth of its distance, so that the floor
    is seen from above even when the box hangs below it.
    """
    low, high = _box(low, high)
    if not 0 < fov_deg < 180 or aspect <= 0 or not 0 < fill <= 1:
        raise ValueError(f"bad camera: fov {fov_deg} deg, aspect {aspect}, fill {fill}")
    centre = (low + high) / 2
    d = _corners(low, high) - centre
    tan_v = fill * math.tan(math.radians(fov_deg) / 2)
    tan_h = aspect * tan_v
    elevation = float(elevation_deg)
    while True:
        u = view_direction(low, high, elevation_deg=elevation, oblique_deg=oblique_deg)
        right = np.cross(-u, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, -u)
        along = d @ u
        distance = float(np.max(np.maximum(along + np.abs(d @ right) / tan_h, along + np.abs(d @ up) / tan_v)))
        distance = max(distance, float(np.max(along)) + 10 * NEAR)
        position = centre + distance * u
        if floor_z is None or position[2] >= floor_z + 0.2 * distance or elevation >= 75.0:
            break
        elevation = min(75.0, elevation + 5.0)
    if distance >= FAR:
        raise ValueError(f"the box is too large for meshcat's camera: it needs {distance:.0f} m, the far plane is at {FAR:g} m")
    return CameraPlacement(centre, position)


def to_threejs(vector) -> list[float]:
    """A z-up world vector (x, y, z) in three.js's y-up frame, the frame of meshcat's camera: (x, z, −y).

    meshcat rotates its scene by −90° about x so that z is up; the camera
    node ``/Cameras/default/rotated`` undoes that rotation, so the camera's
    ``position`` property is in three.js's own (y-up) world frame.
    """
    x, y, z = (float(c) for c in vector)
    return [x, z, -y]


def grid_spacing(extent: float, cells: int = 12) -> float:
    """A round cell size (1, 2, 2.5 or 5 times a power of ten, m) giving about ``cells`` cells across ``extent`` m."""
    raw = max(float(extent), MIN_EXTENT) / cells
    power = 10.0 ** math.floor(math.log10(raw))
    for step in (1.0, 2.0, 2.5, 5.0, 10.0):
        if step * power >= raw * (1 - 1e-9):
            return step * power
    return 10.0 * power


def floor_grid(low, high, floor_z: float, *, cells: int = 12) -> tuple[np.ndarray, np.ndarray, float]:
    """A floor under the box's footprint: segment end points (2N, 3), the floor's corners (4, 3), the cell size.

    The grid lies at height ``floor_z`` (m, world), its lines on round
    multiples of the cell size (:func:`grid_spacing`) so that bases at round
    coordinates sit on lines, and it reaches half a cell to a cell and a half
    beyond the footprint. Every segment is one cell long (see the module's
    docstring for why). Rows ``2k`` and ``2k + 1`` of the first array are
    the ends of segment ``k``.
    """
    low, high = _box(low, high)
    step = grid_spacing(float(max(high[0] - low[0], high[1] - low[1])), cells)
    x = step * np.arange(math.floor(low[0] / step - 0.5), math.ceil(high[0] / step + 0.5) + 1)
    y = step * np.arange(math.floor(low[1] / step - 0.5), math.ceil(high[1] / step + 0.5) + 1)
    ends = []
    for a in x:  # lines of constant x, cut at every y
        for b0, b1 in zip(y[:-1], y[1:]):
            ends += [(a, b0, floor_z), (a, b1, floor_z)]
    for b in y:
        for a0, a1 in zip(x[:-1], x[1:]):
            ends += [(a0, b, floor_z), (a1, b, floor_z)]
    corners = np.array([(x[0], y[0], floor_z), (x[-1], y[0], floor_z), (x[-1], y[-1], floor_z), (x[0], y[-1], floor_z)])
    return np.array(ends, dtype=float), corners, step


# -- a scene's box and floor ---------------------------------------------------------------------


@dataclass(frozen=True)
class Framing:
    """Where the view of a scene looks from and what it stands on (world frame, m).

    ``placement``: the camera; its target, the box's centre, is where the
    view puts meshcat's origin (:attr:`centre`). ``floor_z``: the floor's
    height; ``floor``: its segments' end points (2N, 3), rows ``2k`` and
    ``2k + 1`` the ends of segment ``k`` (:func:`floor_grid`).
    """

    placement: CameraPlacement
    floor_z: float
    floor: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        return self.placement.target


def scene_bounds(scene, poser, qs) -> tuple[np.ndarray, np.ndarray]:
    """The world-frame box (low, high; (3,) each, m) around a whole formation at joint positions ``qs``.

    ``scene``: a :class:`~formation.viz.scene.FormationScene`; ``poser``: its
    :class:`~formation.viz.posing.Poser`; ``qs``: joint positions by robot
    name. The corners of every visual geometry's own bounding box (the mesh's
    vertices, or the primitive's extent) placed by the robot's kinematics and
    base, the edges' end frames and the bases: what the camera must show,
    arms' reach included.
    """
    datas = poser.kinematics([qs[name] for name in poser.names])
    points = [np.asarray(r.base.translation, dtype=float) for r in scene.robots]
    for k, visual in enumerate(scene.robots):
        for g in visual.geometry.geometryObjects:
            oMg = visual.base * datas[k].oMi[g.parentJoint] * g.placement
            local = visual.corners(g)
            points.extend((oMg.rotation @ local.T).T + oMg.translation)
    for k in range(len(poser.names)):  # the end frames, where the edges are drawn by default
        points.append(poser.frame_world(k, poser.end_frames[k]))
    cloud = np.array(points)
    return cloud.min(axis=0), cloud.max(axis=0)


def floor_height(scene) -> float:
    """Where the robots of ``scene`` stand, m (world z): the bottom of the lowest base.

    A robot's base is the geometry fixed to its base link (parent joint
    0); its bottom is that geometry's lowest point, or the base frame's
    height when the base link has none. (The base frame itself is not
    always at the bottom: the paper's planar arms have it at the top of
    their 10 cm pedestal, level with the stretched links.)
    """
    heights = []
    for visual in scene.robots:
        corners = [
            (oMg.rotation @ visual.corners(g).T).T + oMg.translation
            for g in visual.geometry.geometryObjects
            if g.parentJoint == 0
            for oMg in (visual.base * g.placement,)
        ]
        lowest = min((float(c[:, 2].min()) for c in corners), default=float(visual.base.translation[2]))
        heights.append(min(lowest, float(visual.base.translation[2])))
    return min(heights)


def motion_bounds(scene, poser, motion) -> tuple[np.ndarray, np.ndarray]:
    """The world-frame box (low, high; (3,) each, m) around a formation over a motion: the union of
    :func:`scene_bounds` at every configuration of ``motion`` (joint positions by robot name, each)."""
    boxes = [scene_bounds(scene, poser, qs) for qs in motion]
    return np.min([low for low, _ in boxes], axis=0), np.max([high for _, high in boxes], axis=0)


def reference_bounds(scene, poser, qs, leader: str, leader_motion) -> tuple[np.ndarray, np.ndarray]:
    """The world-frame box (low, high; m) a live view frames before the run: the formation at ``qs`` carried
    along the leader's reference.

    ``leader_motion``: the leader's configurations along its reference. The
    followers' motion is not known before the run; a formation follows its
    leader, so the box is the union, over the reference, of the leader there and
    of the corners of the formation's box at ``qs`` moved as the leader's end
    frame moves (``T(t) T(0)⁻¹``: translated and turned with it).
    """
    k = poser.names.index(leader)
    low, high = scene_bounds(scene, poser, qs)
    start = np.linalg.inv(poser.frame_world_transform(k, poser.end_frames[k]))
    corners = np.c_[_corners(low, high), np.ones(8)]
    points = [low[None, :], high[None, :]]
    for q in leader_motion:
        points += list(scene_bounds(scene, poser, {**qs, leader: q}))
        motion = poser.frame_world_transform(k, poser.end_frames[k]) @ start
        points.append((corners @ motion.T)[:, :3])
    cloud = np.vstack([np.reshape(p, (-1, 3)) for p in points])
    return cloud.min(axis=0), cloud.max(axis=0)


def frame_scene(scene, poser, qs, bounds=None) -> Framing:
    """The camera and floor of ``scene`` at joint positions ``qs`` (see :func:`scene_bounds`), or of the box
    ``bounds`` (low, high; m) when given (a motion's: :func:`motion_bounds`, :func:`reference_bounds`).

    The floor lies at :func:`floor_height` under the box's footprint
    (:func:`floor_grid`); the camera frames the box and the floor's corners
    (:func:`place_camera`): every floor segment then starts in front of it.
    """
    low, high = scene_bounds(scene, poser, qs) if bounds is None else (np.asarray(bounds[0]), np.asarray(bounds[1]))
    floor_z = floor_height(scene) if scene.robots else float(low[2])
    ends, corners, _ = floor_grid(low, high, floor_z)
    placement = place_camera(np.minimum(low, corners.min(axis=0)), np.maximum(high, corners.max(axis=0)), floor_z=floor_z)
    return Framing(placement, floor_z, ends)
