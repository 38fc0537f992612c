"""A recorded run as the viewer plays it: frames sampled from the result, as meshcat animations or the page's arrays.

* :func:`animation`: a ``meshcat.animation.Animation`` (the live view's
  replay, ``--keep-open`` and ``formation-replay``);
* :func:`motion`: the same keys as float32 columns for
  :func:`formation.viz.page.page_html` (``replay.html``);
* :func:`animation_fps`: how many frames per simulated second a replay
  holds (30, fewer for long runs of large teams).

Frames are taken at ``fps`` per simulated second (:func:`sample_indices`)
and played at ``fps * speed``; the edges' colours step where they change. A
diverged run's replay ends at its last sample whose every joint position is
finite.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from .posing import COLOUR_BINS, quaternion, quaternions, segments

__all__ = ["REPLAY_FPS", "REPLAY_VALUE_BUDGET", "animation", "animation_fps", "motion", "sample_indices"]

#: Frames per simulated second of a replay, at most.
REPLAY_FPS = 30.0
#: Keyframe values a replay may hold (about 10 bytes each in the file).
REPLAY_VALUE_BUDGET = 2_000_000


def animation_fps(scene, duration: float) -> float:
    """Frames per simulated second for a replay of ``duration`` s: 30, fewer for long runs of large teams."""
    values_per_frame = 7 * max(1, scene.node_count) + 3 * len(scene.edges)
    if duration <= 0:
        return REPLAY_FPS
    return max(0.5, min(REPLAY_FPS, REPLAY_VALUE_BUDGET / (values_per_frame * duration)))


def _edge_norms(scene, residual, count: int) -> dict[str, np.ndarray]:
    """|Δf| of every edge of ``scene`` at each of ``count`` samples, where ``residual`` has the edge."""
    norms = {}
    for edge in scene.edges:
        if residual is not None and edge.name in residual:
            values = np.asarray(residual[edge.name], dtype=float)
            values = values.reshape(count, values.size // count if count else 0)  # (no sample: (0, 0))
            with np.errstate(invalid="ignore", over="ignore"):
                norms[edge.name] = np.linalg.norm(values, axis=1)
    return norms


def _replayed_samples(view, times, q, residual, fps: float) -> tuple[list[int], dict[str, np.ndarray]]:
    """The samples a replay shows, :func:`sample_indices` up to the first whose joint positions are not all finite
    (a diverged run's replay ends at its last finite sample), and :func:`_edge_norms` at every time."""
    times = np.asarray(times, dtype=float)
    samples = sample_indices(times, fps)
    finite = np.ones(len(samples), dtype=bool)
    for name in view.poser.names:
        finite &= np.all(np.isfinite(np.asarray(q[name], dtype=float)[samples]), axis=1) if samples else finite
    if not finite.all():
        samples = samples[: int(np.argmin(finite))]
    return samples, _edge_norms(view.scene, residual, len(times))


def animation(
    view,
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
    from meshcat.animation import Animation

    animation = Animation(default_framerate=fps * speed)
    samples, norms = _replayed_samples(view, times, q, residual, fps)
    bins: list[int | None] = [None] * len(view.scene.edges)
    frames = 0
    for frame, index in enumerate(samples):
        qs = {name: np.asarray(q[name][index], dtype=float) for name in view.poser.names}
        edge_norms = [float(norms[e.name][index]) if e.name in norms else math.nan for e in view.scene.edges]
        pose = view.pose(qs, edge_norms)
        with animation.at_frame(view.vis, frame) as at:
            for path, matrix, rotation in pose.nodes:
                at[path].set_property("position", "vector3", [float(x) for x in matrix[:3, 3]])
                at[path].set_property("quaternion", "quaternion", quaternion(rotation))
            for k, (path, _, middle, rotation, length, norm) in enumerate(pose.edges):
                at[path].set_property("position", "vector3", [float(x) for x in middle])
                at[path].set_property("quaternion", "quaternion", quaternion(rotation))
                at[path].set_property("scale", "vector3", [1.0, length, 1.0])
                colour = view.colour_bin(norm)
                if colour != bins[k]:  # discrete keys, only where the colour changes
                    for b in range(COLOUR_BINS) if bins[k] is None else (bins[k], colour):
                        at[f"{path}/c{b}"].set_property("visible", "boolean", b == colour)
                    bins[k] = colour
        frames += 1
    return animation, frames


def motion(
    view,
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

    samples, norms = _replayed_samples(view, times, q, residual, fps)
    # the nodes' placements frame by frame (Pinocchio's products, as pose() takes them), their quaternions
    # at once (quaternions: pin.Quaternion's, bit for bit); the edges' end points frame by frame, their
    # cylinders at once
    poser = view.poser
    node_count = len(poser.paths) - len(view.edge_paths)
    positions, rotations, ends = [], [], []
    visibility: dict[str, list] = {}
    bins: list[int | None] = [None] * len(view.scene.edges)
    frame_ends = sorted({(i, frame_i) for _, i, _, frame_i, _ in poser.edges} | {(j, frame_j) for _, _, j, _, frame_j in poser.edges})
    for frame, index in enumerate(samples):
        qs = [np.asarray(q[name][index], dtype=float) for name in poser.names]
        position, rotation = poser.node_placements(qs)
        positions.append(position)
        rotations.append(rotation)
        world = {end: poser.frame_world(*end) for end in frame_ends}  # each robot's end frame once
        ends.append([(world[i, frame_i], world[j, frame_j]) for _, i, j, frame_i, frame_j in poser.edges])
        for k, edge in enumerate(view.scene.edges):
            colour = view.colour_bin(float(norms[edge.name][index]) if edge.name in norms else math.nan)
            if colour != bins[k]:  # discrete keys, only where the colour changes
                for b in range(COLOUR_BINS) if bins[k] is None else (bins[k], colour):
                    visibility.setdefault(f"{view.edge_paths[k]}/c{b}", []).append([frame, b == colour])
                bins[k] = colour
    frames = len(positions)
    tracks, columns, column = [], [], 0
    if frames:
        nodes = np.empty((frames, node_count, 7))
        nodes[:, :, :3] = np.array(positions).reshape(frames, node_count, 3)
        nodes[:, :, 3:] = quaternions(np.array(rotations).reshape(frames, node_count, 3, 3))
        # the edges of every frame at once (segments: pose()'s bits, row by row)
        ends_array = np.array(ends, dtype=float).reshape(frames * len(view.edge_paths), 2, 3)
        _, middle, rotation, length = segments(ends_array[:, 0], ends_array[:, 1])
        edges = np.empty((frames * len(view.edge_paths), 10))
        edges[:, :3], edges[:, 3:7], edges[:, 7], edges[:, 8], edges[:, 9] = middle, quaternions(rotation), 1.0, length, 1.0
        edges = edges.reshape(frames, len(view.edge_paths), 10)
        for k, path in enumerate(p for p, _, _, _ in (g for gs in view.poser.geometries for g in gs)):
            for name, kind, lo, hi in (("position", "vector3", 0, 3), ("quaternion", "quaternion", 3, 7)):
                tracks.append({"path": f"/meshcat/{path}", "name": f".{name}", "type": kind, "column": column, "size": hi - lo})
                columns.append(nodes[:, k, lo:hi])
                column += hi - lo
        for k, path in enumerate(view.edge_paths):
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


def sample_indices(times: np.ndarray, fps: float) -> list[int]:
    """Indices of ``times`` nearest to 0, 1/fps, 2/fps, ... up to the last time."""
    if len(times) == 0:
        return []
    start, end = float(times[0]), float(times[-1])
    count = int(math.floor((end - start) * fps + 1e-9)) + 1
    targets = start + np.arange(count) / fps
    indices = np.clip(np.searchsorted(times, targets - 1e-12), 0, len(times) - 1)
    return [int(i) for i in indices]

