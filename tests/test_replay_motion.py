"""replay.html's motion, computed a frame's nodes at once, is the one pose() gives node by node."""

from __future__ import annotations

import base64
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from formation.scenario import build, load_scenario
from formation.simulation import simulate
from formation.viz.page import PageRecorder, pack_motion
from formation.viz.motion import sample_indices as _sample_indices
from formation.viz.posing import COLOUR_BINS
from formation.viz.posing import quaternion as _quaternion
from formation.viz.posing import quaternions as _quaternions
from formation.viz.posing import segments as _segments
from formation.viz.scene import FormationScene
from formation.viz.view import SceneView
from formation.viz.window import visualizer

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FORMATION_CACHE_DIR", str(tmp_path / "cache"))


def test_quaternions_are_pinocchio_s_bit_for_bit():
    rng = np.random.default_rng(7)
    rotations = [pin.exp3(rng.normal(size=3) * rng.uniform(0.0, math.pi)) for _ in range(4000)]
    # the branches: identity, half turns about each axis (trace -1), near-half turns
    rotations += [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    rotations += [pin.exp3(axis * (math.pi - 1e-9)) for axis in np.eye(3)] + [np.eye(3)]  # an even count
    rotations = np.array(rotations)
    expected = np.array([pin.Quaternion(R).coeffs() for R in rotations])
    got = _quaternions(rotations.reshape(2, -1, 3, 3)).reshape(-1, 4)
    assert np.array_equal(got, expected)
    assert (np.trace(rotations, axis1=1, axis2=2) <= 0).sum() > 500  # both branches taken


def _segment_with_pinocchio(a, b):
    """An edge's cylinder as the viewer drew it before _segments: Pinocchio's FromTwoVectors, one at a time."""
    d = b - a
    length = float(np.linalg.norm(d))
    y = np.array([0.0, 1.0, 0.0])
    rotation = pin.Quaternion.FromTwoVectors(y, d / length).toRotationMatrix() if length > 1e-9 else np.eye(3)
    shown = max(length, 1e-6)
    matrix = np.eye(4)
    matrix[:3, :3] = rotation * np.array([1.0, shown, 1.0])[None, :]
    matrix[:3, 3] = (a + b) / 2
    return matrix, (a + b) / 2, rotation, shown


def test_segments_are_pinocchio_s_bit_for_bit():
    """Every edge of every frame at once, and the same bits as Pinocchio's FromTwoVectors one edge at a time
    (signed zeros included): any direction, near and exactly straight up or down, the axes, no length at all."""
    rng = np.random.default_rng(11)
    n = 6000
    a = rng.normal(size=(n, 3))
    d = rng.normal(size=(n, 3)) * rng.uniform(1e-3, 3.0, size=(n, 1))
    for k, axis in enumerate(([0.0, -1.0, 0.0], [0.0, 1.0, 0.0])):  # within 1e-9..1e-3 of straight down / up
        rows = slice(1000 * k, 1000 * (k + 1))
        d[rows] = np.array(axis) + rng.normal(size=(1000, 3)) * 10.0 ** rng.uniform(-9, -3, size=(1000, 1))
    signs = [np.array(v, dtype=float) for v in np.ndindex(3, 3, 3) if v != (1, 1, 1)]
    for k, v in enumerate(signs):
        d[2000 + k] = (v - 1) * 0.5  # every axis and diagonal, signed zeros included; straight down among them
    d[2100], d[2101] = 0.0, 1e-10  # no length, and shorter than the 1e-9 m that turns
    b = a + d
    matrix, middle, rotation, shown = _segments(a, b)
    for k in range(n):
        expected = _segment_with_pinocchio(a[k], b[k])
        for got, want in zip((matrix[k], middle[k], rotation[k], shown[k]), expected):
            assert np.array_equal(np.asarray(got).view(np.int64), np.asarray(want, dtype=float).view(np.int64)), k
    assert np.sum((d[:2100, 1] / np.linalg.norm(d[:2100], axis=1)) < -1 + 1e-12) > 10  # Pinocchio's own branch taken too


def _motion_node_by_node(view: SceneView, times, q, residual, fps):
    """The motion as the replay computed it before: pose() per frame, one quaternion per node."""
    samples = _sample_indices(np.asarray(times, dtype=float), fps)
    norms = {e.name: np.linalg.norm(np.asarray(residual[e.name], dtype=float).reshape(len(times), -1), axis=1) for e in view.scene.edges}
    node_rows, edge_rows, visibility, bins = [], [], {}, [None] * len(view.scene.edges)
    for frame, index in enumerate(samples):
        qs = {name: np.asarray(q[name][index], dtype=float) for name in view.poser.names}
        pose = view.pose(qs, [float(norms[e.name][index]) for e in view.scene.edges])
        node_rows.append([np.concatenate([m[:3, 3], _quaternion(r)]) for _, m, r in pose.nodes])
        edge_rows.append([np.concatenate([middle, _quaternion(r), [1.0, length, 1.0]]) for _, _, middle, r, length, _ in pose.edges])
        for k, (path, *_, norm) in enumerate(pose.edges):
            colour = view.colour_bin(norm)
            if colour != bins[k]:
                for b in range(COLOUR_BINS) if bins[k] is None else (bins[k], colour):
                    visibility.setdefault(f"{path}/c{b}", []).append([frame, b == colour])
                bins[k] = colour
    frames = len(node_rows)
    nodes = np.array(node_rows).reshape(frames, -1, 7)
    edges = np.array(edge_rows).reshape(frames, len(view.edge_paths), 10)
    columns = [nodes[:, k, lo:hi] for k in range(nodes.shape[1]) for lo, hi in ((0, 3), (3, 7))]
    columns += [edges[:, k, lo:hi] for k in range(edges.shape[1]) for lo, hi in ((0, 3), (3, 7), (7, 10))]
    return pack_motion(columns)[0], visibility, frames


@pytest.mark.parametrize("name, duration", [("paper", 2.0), ("ur5_pandas", 1.0), ("z1_row", 0.5)])
def test_motion_is_pose_node_by_node(name, duration):
    built = build(load_scenario(ROOT / "scenarios" / f"{name}.yaml").with_duration(duration))
    result = simulate(built.controller, built.settings, built.initial)
    scene = FormationScene.from_built(built)
    view = SceneView(scene, visualizer(PageRecorder()))
    motion, frames = view.motion(result.time, result.q, result.residual, fps=30.0)
    values, visibility, expected_frames = _motion_node_by_node(view, result.time, result.q, result.residual, 30.0)
    assert frames == expected_frames == int(round(duration * 30)) + 1
    assert motion["values"] == values  # the float32 block, byte for byte
    keys = {t["path"]: t["keys"] for t in motion["tracks"] if "keys" in t}
    assert keys == {f"/meshcat/{path}": k for path, k in visibility.items()}


def test_a_diverged_run_s_motion_ends_at_its_last_finite_frame():
    built = build(load_scenario(ROOT / "scenarios" / "paper.yaml").with_duration(1.0))
    result = simulate(built.controller, built.settings, built.initial)
    view = SceneView(FormationScene.from_built(built), visualizer(PageRecorder()))
    samples = _sample_indices(result.time, 30.0)
    q = {name: np.array(series) for name, series in result.q.items()}
    q["3"][samples[12] + 1:, 1] = np.nan  # diverges just after the 13th frame's sample: 13 frames are finite
    motion, frames = view.motion(result.time, q, result.residual, fps=30.0)
    whole, _ = view.motion(result.time, result.q, result.residual, fps=30.0)
    assert frames == motion["frames"] == 13 and whole["frames"] == len(samples) == 31
    # the frames it keeps are the whole run's first ones
    width = whole["width"]
    kept = np.frombuffer(base64.b64decode(motion["values"]), dtype="<f4")
    assert np.array_equal(kept, np.frombuffer(base64.b64decode(whole["values"]), dtype="<f4")[: 13 * width])


def test_a_diverged_run_s_animation_ends_where_its_motion_does():
    from formation.viz.window import RecordingWindow

    built = build(load_scenario(ROOT / "scenarios" / "paper.yaml").with_duration(1.0))
    result = simulate(built.controller, built.settings, built.initial)
    samples = _sample_indices(result.time, 30.0)
    q = {name: np.array(series) for name, series in result.q.items()}
    q["2"][samples[7] + 1:, 0] = np.inf  # diverges just after the 8th frame's sample
    view = SceneView(FormationScene.from_built(built), visualizer(RecordingWindow()))
    view.load()
    animation, frames = view.animation(result.time, q, result.residual, fps=30.0)
    _, motion_frames = SceneView(FormationScene.from_built(built), visualizer(PageRecorder())).motion(
        result.time, q, result.residual, fps=30.0)
    assert frames == motion_frames == 8
    edge = next(clip for path, clip in animation.clips.items() if path.lower() == "/meshcat/formation/edges/1-2")
    assert max(frame for track in edge.tracks.values() for frame in track.frames) == 7  # frames 0..7 keyed, none after
