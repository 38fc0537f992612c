"""Compact copies of robot meshes for ``replay.html`` and the live view: read once, decimated, quantised, cached.

meshcat's static export embeds every mesh file as it is (Collada text, STL
bytes) once per robot that uses it: a UR5 and two Pandas made a 38 MB
``replay.html``, three Unitree Z1 86 MB. A replay needs far less: the page
(:mod:`formation.viz.page`) embeds each distinct mesh file **once**, as

* vertex positions quantised to 16 bits over the mesh's bounding box
  (a 20 cm link: 3 µm steps),
* vertex normals quantised to 8 bits per component, with sharp edges kept
  sharp (a corner takes its face's normal where the averaged normal turns by
  more than :data:`CREASE_ANGLE` from it),
* triangles as 16-bit indices (32-bit above 65 535 vertices), grouped by
  material so that a Collada file's colours survive,

decimated by vertex clustering (:func:`decimate`) when the file has more
triangles than its share of :data:`TRIANGLE_BUDGET`.

Geometry comes from the file itself, read by trimesh (:func:`read_mesh`;
Collada through pycollada), in the file's own frame and units, as meshcat
draws it: Collada's node transforms applied, its ``<unit>`` and
``<up_axis>`` not (meshcat merges the node geometries before three.js
applies those); the URDF's mesh scale stays on the scene node. A Collada
file keeps its materials' colours; other formats (STL, OBJ, PLY) take the
URDF's colour. A file trimesh cannot read is left to meshcat, which sends it
whole.

The live view sends the same compact meshes (:class:`MeshObject`), as
meshcat's typed arrays: a page builds them in a fraction of the time it
takes to parse the files.

Reading a large Collada file costs about as much as Pinocchio's own loading
of it, so compact meshes are cached on disk
(``$FORMATION_CACHE_DIR`` or ``~/.cache/formation``, ``meshes/``), keyed by
the file's path, size and modification time and this module's
:data:`FORMAT`; a cache that cannot be written is simply not used.

**Stand-ins.** A replay needs of Pinocchio's loaded meshes only each file's
triangle count (to share the budget) and its bounding box (to frame the
camera); loading them (assimp) took 1.4 s of a UR5 and two Pandas. So once a
URDF's visuals have been loaded, those facts (:class:`MeshFacts`) are cached
beside the compact meshes (``meshes/visuals-<key>.json``, keyed by the URDF's
path, size, modification time and package directories; each mesh file's size
and modification time checked when read). Later runs that only write a replay
build the visual model from the URDF with every ``<mesh>`` replaced by a
sphere (:func:`urdf_without_meshes`: Pinocchio then gives the same geometry
objects, names, frames, placements and materials, without reading a mesh), put
each mesh's file and scale back, and take the count and box from the facts
(:func:`formation.viz.scene.load_robot_visual` with ``stand_ins=True``). A
stand-in is replaced by the real mesh wherever one is needed (:func:`load_mesh`).
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "CREASE_ANGLE",
    "TRIANGLE_BUDGET",
    "CompactMesh",
    "MeshFacts",
    "MeshObject",
    "MeshTable",
    "decimate",
    "load_facts",
    "load_mesh",
    "mesh_facts",
    "mesh_from_triangles",
    "read_mesh",
    "save_facts",
    "urdf_without_meshes",
]

#: Triangles a replay's distinct meshes may hold together (each mesh gets a share
#: proportional to its own count, at least :data:`MIN_TRIANGLES`).
TRIANGLE_BUDGET = 160_000
MIN_TRIANGLES = 1_500
#: rad: a corner whose face normal and averaged vertex normal differ by more keeps the face normal.
CREASE_ANGLE = math.radians(40.0)
#: Bumped whenever what is cached changes.
FORMAT = 2



@dataclass
class CompactMesh:
    """One mesh, ready to embed.

    Attributes:
        positions: (n, 3) float, m, in the mesh file's frame (unscaled).
        normals: (n, 3) float, unit.
        triangles: (m, 3) int, vertex indices, sorted by group.
        groups: ``(first triangle, count, colour index)`` runs.
        colours: RGBA in [0, 1] per colour index; empty: the URDF's colour applies.
        source_triangles: how many triangles the file had.
    """

    positions: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    groups: list[tuple[int, int, int]]
    colours: list[tuple[float, float, float, float]] = field(default_factory=list)
    source_triangles: int = 0

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        if len(self.positions) == 0:
            return np.zeros(3), np.zeros(3)
        return self.positions.min(axis=0), self.positions.max(axis=0)

    def encode(self) -> dict:
        """Plain values for the page: base64 of little-endian quantised arrays (see the module docstring)."""
        low, high = self.bounds
        span = np.where(high - low > 0, high - low, 1.0)
        q = np.rint((self.positions - low) / span * 65535.0).astype("<u2")
        n = np.clip(np.rint(self.normals * 127.0), -127, 127).astype("i1")
        wide = len(self.positions) > 65535
        index = self.triangles.astype("<u4" if wide else "<u2")
        return {
            "low": [float(x) for x in low],
            "span": [float(x) for x in span],
            "position": base64.b64encode(q.tobytes()).decode("ascii"),
            "normal": base64.b64encode(n.tobytes()).decode("ascii"),
            "index": base64.b64encode(index.tobytes()).decode("ascii"),
            "index_type": "Uint32Array" if wide else "Uint16Array",
            "groups": [[3 * first, 3 * count, colour] for first, count, colour in self.groups],
        }

    def decoded_positions(self) -> np.ndarray:
        """The positions as the page reconstructs them (after quantisation), (n, 3)."""
        low, high = self.bounds
        span = np.where(high - low > 0, high - low, 1.0)
        q = np.rint((self.positions - low) / span * 65535.0)
        return low + q / 65535.0 * span


# -- reading ---------------------------------------------------------------------------


def _row_keys(rows: np.ndarray) -> np.ndarray:
    """One int64 per row of a non-negative int array (n, k), equal exactly for equal rows."""
    rows = np.asarray(rows, dtype=np.int64)
    key = np.zeros(len(rows), dtype=np.int64)
    room = 1
    for column in rows.T:
        width = int(column.max()) + 1 if len(column) else 1
        room *= width
        if room >= 2**62:
            # too wide for one int64: rank the rows instead (slower, same result)
            _, inverse = np.unique(rows, axis=0, return_inverse=True)
            return inverse.ravel().astype(np.int64)
        key = key * width + column
    return key


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[tuple[float, float, float, float]]]:
    """A mesh file's triangles as meshcat shows them, read by trimesh (Collada through pycollada).

    Returns ``(corners, colour_index, colours)``: ``corners`` (3m, 3) the
    triangles' corner positions in the file's frame and units (a Collada
    file's node transforms applied, its ``<unit>`` and ``<up_axis>`` not:
    meshcat merges the node geometries before three.js applies those),
    ``colour_index`` (m,) into ``colours``. A Collada file keeps its own
    colours (RGBA of each material's diffuse colour, white without one: what
    three.js's Collada loader shows); other formats (STL, OBJ, PLY) have
    none, ``colours`` is empty and the URDF's colour applies.

    Raises:
        ValueError: trimesh cannot read the file, or it has no triangles.
    """
    import trimesh

    try:
        # process=False: the file's triangles as they are (no merging, no repair)
        scene = trimesh.load(str(path), force="scene", process=False)
    except Exception as error:  # noqa: BLE001 - trimesh's loaders raise whatever their parsers raise
        raise ValueError(f"cannot read {path}: {type(error).__name__}: {error}") from None
    own_colours = Path(path).suffix.lower() == ".dae"
    corners, indices, colours = [], [], []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        mesh = scene.geometry[name]
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            continue
        corners.append(trimesh.transform_points(mesh.vertices, transform)[mesh.faces].reshape(-1, 3))
        index = 0
        if own_colours:
            material = getattr(mesh.visual, "material", None)
            rgba = (1.0, 1.0, 1.0, 1.0) if material is None else tuple(float(c) / 255 for c in material.main_color)
            if rgba not in colours:
                colours.append(rgba)
            index = colours.index(rgba)
        indices.append(np.full(len(mesh.faces), index, dtype=np.int64))
    if not corners:
        raise ValueError(f"{path} has no triangles")
    return np.concatenate(corners), np.concatenate(indices), colours


# -- making a compact mesh ---------------------------------------------------------------


def _weld(points: np.ndarray, quantum: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge points closer than ``quantum`` (a grid): (unique points (mean of each cell), index of each point)."""
    cells = np.floor(points / quantum).astype(np.int64)
    cells -= cells.min(axis=0)
    _, inverse, counts = np.unique(_row_keys(cells), return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    merged = np.column_stack([np.bincount(inverse, weights=points[:, k], minlength=len(counts)) for k in range(3)])
    return merged / counts[:, None], inverse


def _clean(triangles: np.ndarray, colour: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop degenerate (two corners in one vertex) and repeated triangles."""
    a, b, c = triangles.T
    keep = (a != b) & (b != c) & (a != c)
    triangles, colour = triangles[keep], colour[keep]
    if len(triangles) == 0:
        return triangles, colour
    canonical = np.sort(triangles, axis=1)
    _, first = np.unique(_row_keys(np.column_stack([canonical, colour])), return_index=True)
    first.sort()
    return triangles[first], colour[first]


def decimate(points: np.ndarray, triangles: np.ndarray, colour: np.ndarray, target: int):
    """Vertex clustering: weld vertices on a grid coarse enough that at most ``target`` triangles remain.

    ``points`` (n, 3), ``triangles`` (m, 3) into them, ``colour`` (m,).
    Returns the same three, smaller. Coincident vertices (closer than 1e-6
    of the bounding box's diagonal) are always merged; a mesh with more than
    ``target`` triangles is clustered on a grid whose first size is
    estimated from its area (about ``2 area / q²`` triangles remain on a grid
    of size q; it overshoots, so the search starts at 0.4 of it) and grown until the count fits.
    """
    low, high = points.min(axis=0), points.max(axis=0)
    diagonal = float(np.linalg.norm(high - low)) or 1.0
    merged, inverse = _weld(points, diagonal * 1e-6)
    tris, cols = _clean(inverse[triangles], colour)
    if len(tris) > target:
        points, triangles, colour = merged, tris, cols
        a, b, c = (points[triangles[:, k]] for k in range(3))
        area = 0.5 * float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
        quantum = max(diagonal / 2000.0, 0.4 * math.sqrt(2.0 * area / target))  # the estimate overshoots
        while True:
            merged, inverse = _weld(points, quantum)
            tris, cols = _clean(inverse[triangles], colour)
            if len(tris) <= target or quantum > diagonal / 8:
                break
            quantum *= min(2.0, max(1.1, math.sqrt(len(tris) / target)))
    used = np.unique(tris)
    remap = np.full(len(merged), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return merged[used], remap[tris], cols


def _vertex_normals(points: np.ndarray, triangles: np.ndarray, colour: np.ndarray):
    """Split vertices where the surface creases; returns positions, unit normals, triangles (by colour), groups."""
    a, b, c = (points[triangles[:, k]] for k in range(3))
    face = np.cross(b - a, c - a)  # area-weighted
    face_unit = face / np.maximum(np.linalg.norm(face, axis=1, keepdims=True), 1e-300)
    corner_vertex = triangles.ravel()
    corner_face = np.repeat(np.arange(len(triangles)), 3)
    smooth = np.column_stack(
        [np.bincount(corner_vertex, weights=face[corner_face, k], minlength=len(points)) for k in range(3)]
    )
    smooth /= np.maximum(np.linalg.norm(smooth, axis=1, keepdims=True), 1e-300)
    flat = face_unit[corner_face]
    sharp = np.einsum("ij,ij->i", smooth[corner_vertex], flat) < math.cos(CREASE_ANGLE)
    normal = np.where(sharp[:, None], flat, smooth[corner_vertex])
    # one vertex per (position, normal as quantised on the page)
    key = np.column_stack([corner_vertex, 127 + np.clip(np.rint(normal * 127), -127, 127).astype(np.int64)])
    _, first, inverse = np.unique(_row_keys(key), return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    positions, normals = points[corner_vertex[first]], normal[first]
    tris = inverse.reshape(-1, 3)
    order = np.argsort(colour, kind="stable")
    tris, colour = tris[order], colour[order]
    groups = []
    if len(colour):
        edges = np.flatnonzero(np.diff(colour)) + 1
        starts = np.concatenate([[0], edges])
        ends = np.concatenate([edges, [len(colour)]])
        groups = [(int(s), int(e - s), int(colour[s])) for s, e in zip(starts, ends)]
    return positions, normals, tris, groups


def mesh_from_triangles(corners: np.ndarray, colour: np.ndarray, colours, target: int) -> CompactMesh:
    """A :class:`CompactMesh` of triangles given by their corners ((3m, 3), m) with colour indices (m,)."""
    corners = np.asarray(corners, dtype=float).reshape(-1, 3)
    colour = np.asarray(colour, dtype=np.int64)
    count = len(corners) // 3
    if count == 0:
        return CompactMesh(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), [], list(colours), 0)
    triangles = np.arange(3 * count).reshape(-1, 3)
    points, triangles, colour = decimate(corners, triangles, colour, max(1, target))
    positions, normals, tris, groups = _vertex_normals(points, triangles, colour)
    return CompactMesh(positions, normals, tris, groups, list(colours), count)


# -- the table of one replay -------------------------------------------------------------


def cache_dir() -> Path:
    """Where compact meshes are cached: ``$FORMATION_CACHE_DIR/meshes`` or ``~/.cache/formation/meshes``."""
    base = os.environ.get("FORMATION_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "formation"
    )
    return Path(base) / "meshes"


def _source_count(geometry_object) -> int:
    shape = geometry_object.geometry
    return int(getattr(shape, "num_tris", 0) or 0)


# -- stand-ins: what a replay needs of a loaded mesh, without loading it ---------------------------


@dataclass(frozen=True)
class MeshFacts:
    """One loaded mesh as a replay sees it.

    Attributes:
        path: the mesh file, as Pinocchio resolved it (``GeometryObject.meshPath``).
        scale: the URDF's mesh scale (3,).
        triangles: how many triangles Pinocchio (assimp) loaded.
        low, high: the loaded (scaled) mesh's bounding box in its own frame (3,) each, m (coal's ``aabb_local``).
    """

    path: str
    scale: tuple[float, float, float]
    triangles: int
    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def corners(self) -> np.ndarray:
        """The box's eight corners (8, 3), as :func:`formation.viz.scene._local_corners` gives them for the mesh."""
        low, high = self.low, self.high
        return np.array([[(low, high)[i][0], (low, high)[j][1], (low, high)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


def mesh_facts(geometry_model) -> dict[str, MeshFacts] | None:
    """The facts of every mesh of a loaded visual model, by geometry name; ``None`` if one has none.

    Every geometry Pinocchio loaded as a mesh (a coal BVH) must be a file a replay
    embeds (:meth:`MeshTable.identity`) with a finite box; otherwise stand-ins
    would not stand for it, and the URDF is always loaded in full.
    """
    import coal

    facts: dict[str, MeshFacts] = {}
    for g in geometry_model.geometryObjects:
        shape = g.geometry
        if not isinstance(shape, coal.BVHModelBase):
            continue  # a primitive (box, cylinder, sphere): built without reading a file
        if MeshTable.identity(g) is None:
            return None
        try:
            shape.computeLocalAABB()
            low, high = np.asarray(shape.aabb_local.min_, dtype=float), np.asarray(shape.aabb_local.max_, dtype=float)
        except (AttributeError, RuntimeError, TypeError, ValueError):
            return None
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high >= low)):
            return None
        facts[g.name] = MeshFacts(
            str(g.meshPath), tuple(float(x) for x in np.asarray(g.meshScale, dtype=float)), int(shape.num_tris),
            tuple(float(x) for x in low), tuple(float(x) for x in high),
        )
    return facts


def _facts_file(urdf: Path, package_dirs: Sequence[str]) -> Path | None:
    try:
        stat = os.stat(urdf)
    except OSError:
        return None
    text = repr((FORMAT, "visuals", str(Path(urdf).resolve()), stat.st_size, stat.st_mtime_ns, tuple(package_dirs)))
    return cache_dir() / f"visuals-{hashlib.sha256(text.encode()).hexdigest()[:32]}.json"


def _stat(path: str) -> list[int] | None:
    try:
        stat = os.stat(path)
    except OSError:
        return None
    return [stat.st_size, stat.st_mtime_ns]


def save_facts(urdf: str | Path, package_dirs: Sequence[str], facts: Mapping[str, MeshFacts]) -> None:
    """Cache the facts of ``urdf``'s meshes (each with its file's size and time); silently not if it cannot."""
    target = _facts_file(Path(urdf), package_dirs)
    if target is None:
        return
    record = {}
    for name, fact in facts.items():
        stat = _stat(fact.path)
        if stat is None:
            return
        record[name] = {"path": fact.path, "scale": list(fact.scale), "triangles": fact.triangles,
                        "low": list(fact.low), "high": list(fact.high), "stat": stat}
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_suffix(f".{os.getpid()}.tmp")
        partial.write_text(json.dumps({"format": FORMAT, "meshes": record}), encoding="utf-8")
        os.replace(partial, target)
    except OSError:
        pass


def load_facts(urdf: str | Path, package_dirs: Sequence[str]) -> dict[str, MeshFacts] | None:
    """The cached facts of ``urdf``'s meshes, or ``None`` (never cached, or a mesh file changed since)."""
    source = _facts_file(Path(urdf), package_dirs)
    if source is None or not source.is_file():
        return None
    try:
        data = json.loads(source.read_text(encoding="utf-8"))
        if data.get("format") != FORMAT:
            return None
        facts = {}
        for name, entry in data["meshes"].items():
            if _stat(entry["path"]) != list(entry["stat"]):
                return None
            facts[name] = MeshFacts(
                str(entry["path"]), tuple(float(x) for x in entry["scale"]), int(entry["triangles"]),
                tuple(float(x) for x in entry["low"]), tuple(float(x) for x in entry["high"]),
            )
        return facts
    except (OSError, ValueError, KeyError, TypeError):
        return None


def urdf_without_meshes(urdf: str | Path) -> tuple[str, int]:
    """The URDF's text with every visual ``<mesh>`` replaced by a sphere, and how many were replaced.

    Raises:
        ValueError: the file cannot be read as XML.
    """
    try:
        root = ET.parse(str(urdf)).getroot()
    except (ET.ParseError, OSError) as error:
        raise ValueError(f"cannot read {urdf}: {error}") from None
    count = 0
    for visual in root.findall("link/visual"):  # the visuals urdfdom reads (not a <gazebo> block's)
        geometry = visual.find("geometry")
        mesh = geometry.find("mesh") if geometry is not None else None
        if mesh is not None:
            geometry.remove(mesh)
            ET.SubElement(geometry, "sphere", radius="1")
            count += 1
    return ET.tostring(root, encoding="unicode"), count


def load_mesh(geometry_object):
    """Pinocchio's loaded mesh (a coal BVH) of a stand-in: the file read now, scaled, as buildGeomFromUrdf does."""
    import coal

    return coal.MeshLoader().load(str(geometry_object.meshPath), np.asarray(geometry_object.meshScale, dtype=float))


class MeshObject:
    """meshcat's ``set_object`` of a compact mesh: ``mesh`` (index ``key`` of its table) at ``path``, with its materials.

    ``materials``: lowered meshcat materials, one per colour group of the
    mesh. :class:`~formation.viz.page.PageRecorder` keeps the table index (the
    page builds the object from its table, once per distinct mesh); any other
    window sends :meth:`lower`, the same three.js object with its arrays as
    typed arrays (float32 positions and normals, uint32 indices), the way
    meshcat's own geometries send theirs.
    """

    def __init__(self, path: str, key: int, mesh: CompactMesh, materials: list[dict]) -> None:
        self.path = path
        self.mesh = key
        self.compact = mesh
        self.materials = materials

    def lower(self) -> dict:
        import uuid

        from meshcat.geometry import pack_numpy_array

        mesh, name = self.compact, str(uuid.uuid1())
        materials = [{**m, "uuid": f"{name}-material-{k}"} for k, m in enumerate(self.materials)]
        geometry = {
            "uuid": f"{name}-geometry", "type": "BufferGeometry",
            "data": {
                "attributes": {
                    "position": pack_numpy_array(np.asarray(mesh.positions, dtype=np.float32).T),
                    "normal": pack_numpy_array(np.asarray(mesh.normals, dtype=np.float32).T),
                },
                "index": pack_numpy_array(np.asarray(mesh.triangles, dtype=np.uint32).T),
                "groups": [{"start": 3 * first, "count": 3 * count, "materialIndex": colour} for first, count, colour in mesh.groups],
            },
        }
        material = materials[0]["uuid"] if len(materials) == 1 else [m["uuid"] for m in materials]
        return {"type": "set_object", "path": self.path, "object": {
            "metadata": {"version": 4.5, "type": "Object"}, "geometries": [geometry], "materials": materials,
            "object": {"uuid": name, "type": "Mesh", "geometry": geometry["uuid"], "material": material},
        }}


class MeshTable:
    """The distinct meshes of one replay: each file once, whatever number of robots use it.

    :meth:`plan` is told every geometry object first (to share
    :data:`TRIANGLE_BUDGET` among the distinct files), :meth:`key` then gives
    the table index of each one (``None``: not a mesh file; meshcat draws it).
    """

    SUFFIXES = (".dae", ".stl", ".obj", ".ply")

    def __init__(self, budget: int = TRIANGLE_BUDGET, *, cache: bool = True) -> None:
        self.budget = budget
        self.cache = cache
        self.meshes: list[CompactMesh] = []
        self.files: list[str] = []
        self._index: dict[tuple, int] = {}
        self._counts: dict[tuple, int] = {}
        self.notes: list[str] = []

    @classmethod
    def identity(cls, geometry_object) -> tuple | None:
        path = getattr(geometry_object, "meshPath", "") or ""
        if not path or Path(path).suffix.lower() not in cls.SUFFIXES or not Path(path).is_file():
            return None
        return (str(Path(path).resolve()),)  # the file's own triangles: the URDF's scale is on the scene node

    def plan(self, geometry_objects, facts: Iterable[MeshFacts] = ()) -> None:
        """Count every distinct file's triangles; ``facts``: those of stand-ins (their shape is not the mesh)."""
        known = {(str(Path(f.path).resolve()),): f.triangles for f in facts}
        for g in geometry_objects:
            identity = self.identity(g)
            if identity is not None:
                count = known.get(identity)
                count = _source_count(g) if count is None else count
                self._counts[identity] = max(self._counts.get(identity, 0), count)

    def _target(self, identity) -> int:
        total = sum(self._counts.values()) or 1
        share = self.budget * self._counts.get(identity, 0) / total
        return int(max(MIN_TRIANGLES, share))

    def key(self, geometry_object) -> int | None:
        identity = self.identity(geometry_object)
        if identity is None:
            return None
        if identity not in self._index:
            if identity not in self._counts:
                self.plan([geometry_object])
            mesh = self._load(identity, geometry_object, self._target(identity))
            if mesh is None:
                return None
            self._index[identity] = len(self.meshes)
            self.meshes.append(mesh)
            self.files.append(identity[0])
        return self._index[identity]

    def _cache_file(self, identity, target: int) -> Path | None:
        try:
            stat = os.stat(identity[0])
        except OSError:
            return None
        text = repr((FORMAT, identity, stat.st_size, stat.st_mtime_ns, target, TRIANGLE_BUDGET))
        return cache_dir() / f"{hashlib.sha256(text.encode()).hexdigest()[:32]}.npz"

    def _load(self, identity, geometry_object, target: int) -> CompactMesh | None:
        cached = self._cache_file(identity, target) if self.cache else None
        if cached is not None and cached.is_file():
            try:
                with np.load(cached) as data:
                    return CompactMesh(
                        data["positions"], data["normals"], data["triangles"],
                        [tuple(int(x) for x in g) for g in data["groups"]],
                        [tuple(float(x) for x in c) for c in data["colours"]],
                        int(data["source_triangles"]),
                    )
            except (OSError, ValueError, KeyError):
                pass
        mesh = self._build(identity, target)
        if mesh is not None and cached is not None:
            try:
                cached.parent.mkdir(parents=True, exist_ok=True)
                partial = cached.with_suffix(f".{os.getpid()}.tmp.npz")
                np.savez(
                    partial, positions=mesh.positions, normals=mesh.normals, triangles=mesh.triangles,
                    groups=np.array(mesh.groups, dtype=np.int64).reshape(-1, 3),
                    colours=np.array(mesh.colours, dtype=float).reshape(-1, 4),
                    source_triangles=np.array(mesh.source_triangles),
                )
                os.replace(partial, cached)
            except OSError:
                pass
        return mesh

    def _build(self, identity, target: int) -> CompactMesh | None:
        try:
            corners, colour, colours = read_mesh(identity[0])
        except ValueError as error:
            self.notes.append(f"{error}; meshcat draws the file itself")
            return None
        return mesh_from_triangles(corners, colour, colours, target)

    def encoded(self) -> list[dict]:
        return [mesh.encode() for mesh in self.meshes]
