"""A :class:`~formation.viz.scene.FormationScene` drawn into one meshcat ``Visualizer``, live or recorded.

:meth:`SceneView.load` sends, in this order, so that a page sees them in it
whether it connects before the run or after it (meshcat's server replays
its scene tree to a new page in the order its nodes were first made):

1. the floor and the camera (:func:`formation.viz.framing.frame_scene`):
   meshcat 0.3's orbit camera always looks at the origin, so the whole
   formation (``/meshcat/formation``), the floor (``/Grid``) and the axes
   (``/Axes``) are shifted by the framed box's centre; the floor replaces
   meshcat's own 20 m grid (``/Grid/<object>``, see
   :mod:`~formation.viz.framing` for why); the camera's position is a
   property of ``/Cameras/default/rotated/<object>``, in three.js's y-up
   frame;
2. every robot's visual geometry, through Pinocchio's
   :class:`pinocchio.visualize.MeshcatVisualizer` under
   ``formation/robots/<name>`` (whose transform is the base placement). With
   a :class:`~formation.viz.meshes.MeshTable` (``replay.html`` and the live
   view) each mesh file is the table's compact copy
   (:class:`~formation.viz.meshes.MeshObject`) instead of the file itself;
3. every edge: one cylinder per colour of the scale (``c0`` green ... ``c5``
   red), one visible at a time (animating the visibility of persistent
   nodes survives meshcat's static export, which replays the animation
   before the objects it moves);
4. the first pose.

:class:`LiveDrawing` then sends each pose (:class:`~formation.viz.posing.Pose`).
A view owns Pinocchio ``Data``: use it from one thread at a time.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

import numpy as np
import pinocchio as pin

from .posing import COLOUR_BINS, Pose, Poser, bin_colour, hex_colour
from .scene import ROOT, FormationScene, node_name
from .visuals import RobotVisual, materialise
from .window import pack_set_transform

__all__ = ["EDGE_RADIUS", "GRID_COLOUR", "LiveDrawing", "SceneView"]

EDGE_RADIUS = 0.008  # m
#: The floor's lines (meshcat's own grid is 0x888888), RGB.
GRID_COLOUR = 0x8C8C8C


class LiveDrawing:
    """Sends poses to a meshcat window: one ``set_transform`` per node, edge colours when they change.

    With a :class:`~formation.viz.window.ZmqWindow` it packs the commands
    itself (the stream's sender process needs no meshcat) and sends a frame
    as one batch; with any other window it goes through the ``meshcat.Visualizer``.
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
    """A :class:`~formation.viz.scene.FormationScene` drawn in one meshcat ``Visualizer`` (see the module docstring).

    ``meshes``: a :class:`~formation.viz.meshes.MeshTable`; robot meshes then
    go into it and the window gets a :class:`~formation.viz.meshes.MeshObject`
    per geometry using one; ``None``: meshcat sends each mesh file itself.
    """

    def __init__(self, scene: FormationScene, vis, *, meshes=None) -> None:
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
        self.framing = None

    # loading

    def load(self, q0: Mapping[str, np.ndarray] | None = None, *, camera: bool = True,
             norms: Sequence[float] | None = None, bounds=None) -> list[str]:
        """Send every object (floor and camera first), posed at ``q0`` with the edges coloured by ``norms``
        (default: :meth:`norms`); returns the notes and warnings worth telling the user. ``bounds``: the
        world box (low, high; m) to frame instead of the scene at ``q0`` (a moving team's motion)."""
        import meshcat.geometry as mg

        qs = self._q0(q0)
        if camera:
            self._frame(qs, bounds)
        messages = list(self.scene.notes)
        for visual in self.scene.robots:
            messages += self._load_robot(visual)
        for path in self.edge_paths:
            for b in range(COLOUR_BINS):
                material = mg.MeshLambertMaterial(color=hex_colour(bin_colour(b)))
                self.vis[f"{path}/c{b}"].set_object(mg.Cylinder(1.0, EDGE_RADIUS), material)
        self.show(self.pose(qs, norms))
        self.messages = messages
        return messages

    def _q0(self, q0) -> dict[str, np.ndarray]:
        q0 = q0 or {}
        neutral = {name: space.neutral() for name, space in zip(self.poser.names, self.poser.coordinates)}
        return {r.name: np.asarray(q0.get(r.name, neutral[r.name]), dtype=float) for r in self.scene.robots}

    def _load_robot(self, visual: RobotVisual) -> list[str]:
        from pinocchio.visualize import MeshcatVisualizer

        root = f"{ROOT}/robots/{node_name(visual.name)}"
        viz = (MeshcatVisualizer if self.meshes is None else _table_visualizer(self.meshes, visual))(
            visual.model, None, visual.geometry
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            viz.initViewer(viewer=self.vis)
            viz.loadViewerModel(rootNodeName=root)
        self.vis[root].set_transform(visual.base.homogeneous)
        return [f"robot {visual.name!r}: {w.message}" for w in caught if issubclass(w.category, UserWarning)]

    def frame_motion(self, times, q: Mapping[str, np.ndarray], *, samples: int = 60) -> None:
        """Frame a team that moves about over its motion ``q[name]`` (T, nq) at ``times`` (T,): the floor under
        it and the camera on it (:func:`formation.viz.framing.motion_bounds` of up to ``samples`` instants,
        the last included). Nothing for a team of fixed bases, which the initial pose frames."""
        from .framing import motion_bounds

        if not self.poser.moving or not len(times):
            return
        picks = np.unique(np.linspace(0, len(times) - 1, min(samples, len(times))).round().astype(int))
        motion = [{name: np.asarray(q[name][k], dtype=float) for name in self.poser.names} for k in picks]
        self._frame(motion[0], motion_bounds(self.scene, self.poser, motion))

    def _frame(self, qs: Mapping[str, np.ndarray], bounds=None) -> None:
        """The floor and the camera (see the module docstring), made before any other node."""
        import meshcat.geometry as mg

        from .framing import frame_scene, to_threejs

        self.framing = framing = frame_scene(self.scene, self.poser, qs, bounds)
        shift = np.eye(4)
        shift[:3, 3] = -framing.centre
        self.vis["/Grid"].set_object(
            mg.LineSegments(mg.PointsGeometry(framing.floor.T.astype(np.float32)), mg.LineBasicMaterial(color=GRID_COLOUR))
        )
        self.vis["/Grid"].set_transform(shift)
        self.vis["/Axes"].set_transform(shift)
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", to_threejs(framing.placement.offset))
        self.vis[ROOT].set_transform(shift)

    @property
    def centre(self) -> np.ndarray:
        """Where meshcat's origin is in the world frame, m (the framed box's centre; 0 before :meth:`load`)."""
        return np.zeros(3) if self.framing is None else self.framing.centre

    @property
    def placement(self):
        """The camera (:class:`~formation.viz.framing.CameraPlacement`), once loaded."""
        return None if self.framing is None else self.framing.placement

    @property
    def floor_z(self) -> float | None:
        """The floor's height, m (world z), once loaded."""
        return None if self.framing is None else self.framing.floor_z

    def bounds(self, qs: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """:func:`formation.viz.framing.scene_bounds` of this view's scene at ``qs``."""
        from .framing import scene_bounds

        return scene_bounds(self.scene, self.poser, qs)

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
        """Send a pose."""
        self.drawing.show(pose)

    # recorded motion (formation.viz.motion)

    def animation(self, times, q, residual, *, fps: float, speed: float = 1.0):
        """:func:`formation.viz.motion.animation` of this view."""
        from .motion import animation

        return animation(self, times, q, residual, fps=fps, speed=speed)

    def motion(self, times, q, residual, *, fps: float, speed: float = 1.0, repetitions: float = float("inf")):
        """:func:`formation.viz.motion.motion` of this view."""
        from .motion import motion

        return motion(self, times, q, residual, fps=fps, speed=speed, repetitions=repetitions)


def _table_visualizer(table, visual: RobotVisual | None = None):
    """A ``MeshcatVisualizer`` that puts mesh files into ``table`` (a MeshTable) instead of sending them whole
    (``visual``: the robot drawn, whose stand-ins it loads where meshcat must draw the mesh itself)."""
    from pinocchio.visualize import MeshcatVisualizer

    from .meshes import MeshObject

    class TableVisualizer(MeshcatVisualizer):
        def loadViewerGeometryObject(self, geometry_object, geometry_type, color=None):
            key = table.key(geometry_object) if geometry_type == pin.GeometryType.VISUAL else None
            if key is None:
                if visual is not None and geometry_object.name in visual.stand_ins:  # meshcat draws it: the real mesh
                    materialise(visual, [geometry_object.name])
                    geometry_object = visual.geometry.geometryObjects[visual.geometry.getGeometryId(geometry_object.name)]
                return super().loadViewerGeometryObject(geometry_object, geometry_type, color)
            node = self.viewer[self.getViewerNodeName(geometry_object, geometry_type)]
            mesh = table.meshes[key]
            node.window.send(MeshObject(node.path.lower(), key, mesh, _materials(geometry_object, mesh, color)))

    return TableVisualizer


def _materials(geometry_object, mesh, color=None) -> list[dict]:
    """The materials meshcat gives a mesh (``MeshcatVisualizer.loadViewerGeometryObject``'s rules), lowered.

    A Collada file's own colours, one per group, unless the URDF overrides
    them (``overrideMaterial``) or a colour is forced; otherwise the URDF's
    colour with its transparency and Phong terms.
    """
    import meshcat.geometry as mg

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
