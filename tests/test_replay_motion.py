"""replay.html's motion, computed a frame's nodes at once, is the one pose() gives node by node."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from formation.scenario import build, load_scenario
from formation.simulation import simulate
from formation.viz.page import PageRecorder, pack_motion
from formation.viz.scene import COLOUR_BINS, FormationScene, SceneView, _quaternion, _quaternions, _sample_indices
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
