"""Compact copies of robot meshes for ``replay.html``: read once, decimated, quantised, cached.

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

Geometry comes from the file itself, in the file's own frame and units, as
meshcat draws it: Collada's node transforms applied, its ``<unit>`` and
``<up_axis>`` not (meshcat merges the node geometries before three.js
applies those); the URDF's mesh scale stays on the scene node. Collada
files are read by :func:`read_collada` (colours from their materials);
other formats (STL, OBJ, ...) and any Collada file it cannot read take the
triangles Pinocchio already loaded (``GeometryObject.geometry``, a coal BVH,
already scaled, so divided by the scale here) and the URDF's colour.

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
    "MeshTable",
    "decimate",
    "load_facts",
    "load_mesh",
    "mesh_facts",
    "mesh_from_triangles",
    "read_collada",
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
FORMAT = 1

_COLLADA = "{http://www.collada.org/2005/11/COLLADASchema}"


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


def _floats(text: str | None) -> np.ndarray:
    return np.array(text.split(), dtype=float) if text else np.zeros(0)


def _ints(text: str | None) -> np.ndarray:
    return np.fromstring(text, dtype=np.int64, sep=" ") if text else np.zeros(0, dtype=np.int64)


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


def _node_matrix(node) -> np.ndarray:
    """A Collada ``<node>``'s transform (its ``matrix``, ``translate``, ``rotate``, ``scale`` in order)."""
    matrix = np.eye(4)
    for child in node:
        tag = child.tag[len(_COLLADA):]
        values = _floats(child.text)
        step = np.eye(4)
        if tag == "matrix" and values.size == 16:
            step = values.reshape(4, 4)
        elif tag == "translate" and values.size == 3:
            step[:3, 3] = values
        elif tag == "scale" and values.size == 3:
            step[:3, :3] = np.diag(values)
        elif tag == "rotate" and values.size == 4:
            axis, angle = values[:3], math.radians(values[3])
            norm = np.linalg.norm(axis)
            if norm > 0:
                x, y, z = axis / norm
                c, s, t = math.cos(angle), math.sin(angle), 1 - math.cos(angle)
                step[:3, :3] = [
                    [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
                    [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
                    [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
                ]
        else:
            continue
        matrix = matrix @ step
    return matrix


def _colour_of_effect(effect) -> tuple[float, float, float, float]:
    for shading in ("phong", "lambert", "blinn", "constant"):
        technique = effect.find(f".//{_COLLADA}{shading}")
        if technique is None:
            continue
        colour = technique.find(f"{_COLLADA}diffuse/{_COLLADA}color")
        if colour is None:
            colour = technique.find(f"{_COLLADA}emission/{_COLLADA}color")
        if colour is not None:
            values = _floats(colour.text)
            if values.size >= 3:
                alpha = float(values[3]) if values.size >= 4 else 1.0
                return (float(values[0]), float(values[1]), float(values[2]), alpha)
    return (1.0, 1.0, 1.0, 1.0)  # a texture or nothing: three.js's default white


def read_collada(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[float, float, float, float]]]:
    """A Collada file's triangles as meshcat shows them.

    Returns ``(corners, normals, colour_index, colours)``: ``corners`` (3m, 3)
    the triangles' corner positions with every node transform applied,
    ``normals`` (3m, 3) the file's corner normals (NaN where it has none),
    ``colour_index`` (m,) into ``colours`` (RGBA of each material's diffuse
    colour).

    Raises:
        ValueError: the file is not Collada this reader understands.
    """
    try:
        root = ET.parse(str(path)).getroot()
    except (ET.ParseError, OSError) as error:
        raise ValueError(f"cannot read {path}: {error}") from None
    if not root.tag.startswith(_COLLADA):
        raise ValueError(f"{path} is not Collada 1.4")
    by_id = {}
    for library in ("library_geometries", "library_materials", "library_effects", "library_nodes"):
        for element in root.iterfind(f"{_COLLADA}{library}/*"):
            if element.get("id"):
                by_id[element.get("id")] = element
    colours: list[tuple[float, float, float, float]] = []
    colour_of_material: dict[str, int] = {}

    def material_colour(material_id: str | None) -> int:
        if material_id not in colour_of_material:
            colour = (1.0, 1.0, 1.0, 1.0)
            material = by_id.get(material_id or "")
            if material is not None:
                instance = material.find(f"{_COLLADA}instance_effect")
                effect = by_id.get((instance.get("url") or "").lstrip("#")) if instance is not None else None
                if effect is not None:
                    colour = _colour_of_effect(effect)
            colour_of_material[material_id] = len(colours)
            colours.append(colour)
        return colour_of_material[material_id]

    corners, normals, indices = [], [], []

    def add_geometry(geometry, transform: np.ndarray, bindings: dict[str, str]) -> None:
        mesh = geometry.find(f"{_COLLADA}mesh")
        if mesh is None:
            return
        sources = {}
        for source in mesh.iterfind(f"{_COLLADA}source"):
            array = source.find(f"{_COLLADA}float_array")
            accessor = source.find(f"{_COLLADA}technique_common/{_COLLADA}accessor")
            if array is None:
                continue
            stride = int(accessor.get("stride", "3")) if accessor is not None else 3
            values = _floats(array.text)
            sources[source.get("id")] = values[: values.size - values.size % stride].reshape(-1, stride)[:, :3]
        vertices = {}
        for element in mesh.iterfind(f"{_COLLADA}vertices"):
            for inp in element.iterfind(f"{_COLLADA}input"):
                if inp.get("semantic") == "POSITION":
                    vertices[element.get("id")] = sources.get((inp.get("source") or "").lstrip("#"))
        rotation, translation = transform[:3, :3], transform[:3, 3]
        normal_matrix = np.linalg.inv(rotation).T if abs(np.linalg.det(rotation)) > 1e-12 else rotation
        for kind in ("triangles", "polylist", "polygons"):
            for primitive in mesh.iterfind(f"{_COLLADA}{kind}"):
                inputs = primitive.findall(f"{_COLLADA}input")
                if not inputs:
                    continue
                stride = 1 + max(int(i.get("offset", "0")) for i in inputs)
                position_offset = normal_offset = None
                positions = normal_source = None
                for inp in inputs:
                    semantic, source = inp.get("semantic"), (inp.get("source") or "").lstrip("#")
                    if semantic == "VERTEX":
                        position_offset, positions = int(inp.get("offset", "0")), vertices.get(source)
                    elif semantic == "NORMAL" and normal_offset is None:
                        normal_offset, normal_source = int(inp.get("offset", "0")), sources.get(source)
                if positions is None:
                    continue
                if kind == "polygons":
                    lists = [_ints(p.text) for p in primitive.iterfind(f"{_COLLADA}p")]
                    counts = np.array([len(p) // stride for p in lists], dtype=np.int64)
                    p = np.concatenate(lists) if lists else np.zeros(0, dtype=np.int64)
                else:
                    p = _ints(primitive.findtext(f"{_COLLADA}p"))
                    counts = _ints(primitive.findtext(f"{_COLLADA}vcount")) if kind == "polylist" else None
                p = p[: p.size - p.size % stride].reshape(-1, stride)
                if counts is None:
                    counts = np.full(len(p) // 3, 3, dtype=np.int64)
                corner_rows = _fan(counts, len(p))
                if corner_rows.size == 0:
                    continue
                rows = p[corner_rows]
                points = positions[rows[:, position_offset]] @ rotation.T + translation
                if normal_source is not None:
                    directions = normal_source[rows[:, normal_offset]] @ normal_matrix.T
                    lengths = np.linalg.norm(directions, axis=1, keepdims=True)
                    directions = np.where(lengths > 0, directions / np.where(lengths > 0, lengths, 1), np.nan)
                else:
                    directions = np.full_like(points, np.nan)
                corners.append(points)
                normals.append(directions)
                indices.append(np.full(len(points) // 3, material_colour(bindings.get(primitive.get("material"))), dtype=np.int64))

    def walk(node, parent: np.ndarray) -> None:
        transform = parent @ _node_matrix(node)
        for instance in node.iterfind(f"{_COLLADA}instance_geometry"):
            geometry = by_id.get((instance.get("url") or "").lstrip("#"))
            bindings = {
                m.get("symbol"): (m.get("target") or "").lstrip("#")
                for m in instance.iterfind(f".//{_COLLADA}instance_material")
            }
            if geometry is not None:
                add_geometry(geometry, transform, bindings)
        for instance in node.iterfind(f"{_COLLADA}instance_node"):
            target = by_id.get((instance.get("url") or "").lstrip("#"))
            if target is not None:
                walk(target, transform)
        for child in node.iterfind(f"{_COLLADA}node"):
            walk(child, transform)

    scene = root.find(f"{_COLLADA}scene/{_COLLADA}instance_visual_scene")
    visual_scenes = root.findall(f"{_COLLADA}library_visual_scenes/{_COLLADA}visual_scene")
    chosen = [v for v in visual_scenes if scene is not None and v.get("id") == (scene.get("url") or "").lstrip("#")]
    for visual_scene in chosen or visual_scenes[:1]:
        for node in visual_scene.iterfind(f"{_COLLADA}node"):
            walk(node, np.eye(4))
    if not corners:
        raise ValueError(f"{path} has no triangles")
    return np.concatenate(corners), np.concatenate(normals), np.concatenate(indices), colours


def _fan(counts: np.ndarray, rows: int) -> np.ndarray:
    """Row indices of the triangles of polygons with ``counts`` corners, fanned from each first corner."""
    counts = counts[counts >= 3]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]) if counts.size else np.zeros(0, dtype=np.int64)
    if counts.size and starts[-1] + counts[-1] > rows:
        keep = starts + counts <= rows
        counts, starts = counts[keep], starts[keep]
    if np.all(counts == 3):
        return (starts[:, None] + np.arange(3)).ravel()
    fans = counts - 2
    first = np.repeat(starts, fans)
    k = np.arange(fans.sum()) - np.repeat(np.cumsum(fans) - fans, fans)
    return np.stack([first, first + 1 + k, first + 2 + k], axis=1).ravel()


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


def _is_stand_in(geometry_object) -> bool:
    import coal

    return not isinstance(geometry_object.geometry, coal.BVHModelBase) and MeshTable.identity(geometry_object) is not None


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
        scale = tuple(float(s) for s in np.asarray(geometry_object.meshScale, dtype=float))
        # a non-Collada mesh comes from the loaded (scaled) triangles: its scale is part of it
        return (str(Path(path).resolve()), scale if Path(path).suffix.lower() != ".dae" else None)

    def plan(self, geometry_objects, facts: Iterable[MeshFacts] = ()) -> None:
        """Count every distinct file's triangles; ``facts``: those of stand-ins (their shape is not the mesh)."""
        known = {(str(Path(f.path).resolve()), f.scale): f.triangles for f in facts}
        for g in geometry_objects:
            identity = self.identity(g)
            if identity is not None:
                scale = tuple(float(x) for x in np.asarray(g.meshScale, dtype=float))
                count = known.get((identity[0], scale))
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
        mesh = self._build(identity, geometry_object, target)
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

    def _build(self, identity, geometry_object, target: int) -> CompactMesh | None:
        path = identity[0]
        if path.lower().endswith(".dae"):
            try:
                corners, _, colour, colours = read_collada(path)
                return mesh_from_triangles(corners, colour, colours, target)
            except (ValueError, IndexError) as error:
                self.notes.append(f"{path}: {error}; using the triangles Pinocchio loaded, in one colour")
        try:
            shape = load_mesh(geometry_object) if _is_stand_in(geometry_object) else geometry_object.geometry
            vertices = np.asarray(shape.vertices(), dtype=float)
            corners = [shape.tri_indices(k) for k in range(shape.num_tris)]  # coal.Triangle: indexable, not iterable
            triangles = np.array([[t[0], t[1], t[2]] for t in corners], dtype=np.int64).reshape(-1, 3)
        except (AttributeError, IndexError, RuntimeError, SystemError, TypeError, ValueError):
            return None
        if len(triangles) == 0:
            return None
        scale = np.asarray(geometry_object.meshScale, dtype=float)
        vertices = vertices / np.where(scale != 0, scale, 1.0)
        mesh = mesh_from_triangles(vertices[triangles].reshape(-1, 3), np.zeros(len(triangles)), [], target)
        return mesh

    def encoded(self) -> list[dict]:
        return [mesh.encode() for mesh in self.meshes]
