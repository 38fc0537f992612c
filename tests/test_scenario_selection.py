"""``joints: [...]`` (one robot per arm of a multi-arm URDF) and ``offset: initial`` (keep the starting formation).

What is checked: the selected robot is the full model's block (its mass matrix
is the full one's selected rows and columns with every other joint held at its
``locked_joints`` value or 0; its frames sit where the full model puts them);
Baxter's two arms, loaded from one URDF, are two robots of one formation; the
offset computed for ``offset: initial`` makes every kind's residual zero at the
initial state (to 1e-12) and follows that kind's own convention; the compiled
loop gives the reference path's trajectories to 1e-9 with selected joints and
offsets from the initial state; ``--check`` prints what was selected and computed.
"""

from __future__ import annotations

import copy

import numpy as np
import pinocchio as pin
import pytest
import yaml

from conftest import require_native_backend
from formation.cli import main
from formation.constraints import FramePoseOffset, FramePositionOffset, JointSynchronization
from formation.example_robots import example_robot_by_name
from formation.fast import FastFormation, simulate_fast
from formation.robot import Robot
from formation.shipped import ROBOTS_DIR
from formation.scenario import build, parse_scenario
from formation.simulation import simulate
from test_fast_path import assert_same

ARM = str(ROBOTS_DIR / "planar_2dof.urdf")
LEFT = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
RIGHT = [name.replace("left", "right") for name in LEFT]

#: Baxter's arms as two robots of one formation: the right gripper keeps its initial offset from the left one.
BAXTER = {
    "name": "baxter_arms",
    "robots": [
        {
            "name": "left",
            "example-robot-data": "baxter",
            "joints": LEFT,
            "locked_joints": {"head_pan": 0.3},
            "initial": {"q": [0.3, -0.5, 0, 1.2, 0, 0.8, 0]},
            "gains": {"damping": [2, 2, 1, 1, 0.2, 0.2, 0.05]},
        },
        {
            "name": "right",
            "example-robot-data": "baxter",
            "joints": RIGHT,
            "initial": {"q": [-0.3, -0.5, 0, 1.2, 0, 0.8, 0]},
            "gains": {"damping": [2, 2, 1, 1, 0.2, 0.2, 0.05]},
        },
    ],
    "leader": "left",
    "edges": [
        {
            "i": "right",
            "j": "left",
            "gain": 100,
            "constraint": {"kind": "frame_offset", "frame_i": "right_gripper", "frame_j": "left_gripper", "offset": "initial"},
        }
    ],
    "controller": {"type": "tracking", "damping": 1, "lam": 5, "beta": 1, "epsilon": 5, "pinv_damping": 1e-3, "posture_gain": 2},
    "reference": {"kind": "sinusoid", "offset": [0.3, -0.5, 0, 1.2, 0, 0.8, 0], "amplitude": 0.1, "frequency": 0.25},
    "simulation": {"duration": 0.3, "control_period": 1e-3},
}

#: Three planar arms (and two joints of a UR5) started out of any formation; each edge keeps its start.
PLANAR = {
    "name": "planar_initial",
    "robots": [
        {"name": "a", "urdf": ARM, "initial": {"q": [0.3, 1.2]}},
        {"name": "b", "urdf": ARM, "base": {"xyz": [0, 0.5, 0]}, "initial": {"q": [0.1, 1.0]}},
        {"name": "c", "urdf": ARM, "base": {"xyz": [0, 1.0, 0]}, "initial": {"q": [0.4, 1.6]}},
    ],
    "leader": "a",
    "edges": [
        {"i": "b", "j": "a", "gain": 20, "constraint": {"kind": "joint_sync", "offset": "initial"}},
        {"i": "c", "j": "b", "gain": 400, "constraint": {"kind": "frame_offset", "frame_i": "tool", "frame_j": "tool", "axes": "xz", "offset": "initial"}},
    ],
    "controller": {"type": "tracking", "damping": 4, "lam": 20, "beta": 20, "epsilon": 20, "pinv_damping": 1e-3},
    "reference": {"kind": "sinusoid", "offset": [0.3, 1.2], "amplitude": 0.3, "frequency": 0.25},
    "simulation": {"duration": 0.5, "control_period": 1e-3, "saturate_torques": True},
}


def built(doc: dict, tmp_path):
    path = tmp_path / f"{doc['name']}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return build(parse_scenario(path.read_text(), path)), path


def residual_at_start(b, index: int) -> np.ndarray:
    edge = b.graph.edges[index]
    return edge.constraint.residual(b.graph.robots[edge.i], b.initial[edge.i].q, b.graph.robots[edge.j], b.initial[edge.j].q)


# -- joints: [...] --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def baxter_full():
    return pin.buildModelFromUrdf(str(example_robot_by_name("baxter")))


def full_configuration(model, selected, q, locked):
    """The full model's q: the selected joints at ``q``, the locked ones at their values, every other at 0."""
    config = pin.neutral(model)
    for name, value in [*zip(selected, q), *locked.items()]:
        config[model.joints[model.getJointId(name)].idx_q] = value
    return config


def test_baxter_urdf_is_a_fixed_base_tree_of_revolute_and_prismatic_joints(baxter_full):
    """What loading Baxter meets: no floating root, 19 one-DOF joints (15 revolute, 4 prismatic fingers), no continuous one."""
    kinds = [baxter_full.joints[j].shortname() for j in range(1, baxter_full.njoints)]
    assert baxter_full.nq == baxter_full.nv == 19
    assert kinds.count("JointModelRZ") == 15 and kinds.count("JointModelPY") == 4
    assert list(baxter_full.names[1:9]) == ["head_pan", *LEFT]


def test_two_arms_of_one_urdf_are_the_full_models_blocks(tmp_path, baxter_full, rng):
    b, _ = built(BAXTER, tmp_path)
    left, right = b.graph.robots["left"], b.graph.robots["right"]
    assert left.joint_names == tuple(LEFT) and right.joint_names == tuple(RIGHT)
    assert b.locked_joints["left"]["head_pan"] == 0.3 and b.locked_joints["right"]["head_pan"] == 0.0
    assert set(b.locked_joints["left"]) == set(baxter_full.names[1:]) - set(LEFT)
    data = baxter_full.createData()
    for robot, selected in ((left, LEFT), (right, RIGHT)):
        columns = [baxter_full.joints[baxter_full.getJointId(n)].idx_v for n in selected]
        for _ in range(3):
            q = rng.uniform(-1.0, 1.0, 7)
            config = full_configuration(baxter_full, selected, q, b.locked_joints[robot.name])
            full = pin.crba(baxter_full, data, config)
            full = np.triu(full) + np.triu(full, 1).T
            np.testing.assert_allclose(robot.mass_matrix(q), full[np.ix_(columns, columns)], rtol=0, atol=1e-12)
            # every frame where the full model puts it, also those of the joints now held (the other arm's gripper)
            pin.framesForwardKinematics(baxter_full, data, config)
            for frame in ("left_gripper", "right_gripper", "head"):
                expected = data.oMf[baxter_full.getFrameId(frame)].translation
                np.testing.assert_allclose(robot.frame_position(q, frame), expected, rtol=0, atol=1e-12)


def test_a_selection_leaves_the_robot_a_plain_robot(tmp_path):
    """Two joints of a UR5 joint-synchronised with a planar arm: the selection is all the formation sees."""
    doc = copy.deepcopy(PLANAR)
    doc["robots"][2] = {"name": "c", "example-robot-data": "ur5", "joints": ["shoulder_pan_joint", "shoulder_lift_joint"],
                        "locked_joints": {"elbow_joint": 1.0}, "initial": {"q": [0.4, 1.6]}}
    doc["edges"][1] = {"i": "c", "j": "b", "gain": 20, "constraint": {"kind": "joint_sync", "offset": "initial"}}
    b, _ = built(doc, tmp_path)
    ur5 = b.graph.robots["c"]
    assert ur5.n == 2 and ur5.joint_names == ("shoulder_pan_joint", "shoulder_lift_joint")
    full = Robot.from_urdf("full", example_robot_by_name("ur5"))
    q = np.array([0.4, 1.6])
    np.testing.assert_allclose(
        ur5.frame_position(q, "tool0"), full.frame_position(np.array([0.4, 1.6, 1.0, 0, 0, 0]), "tool0"), rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(b.graph.edges[1].constraint.offset, q - np.array([0.1, 1.0]), rtol=0, atol=0)


# -- offset: initial --------------------------------------------------------------------------------


def test_joint_sync_offset_is_the_initial_difference(tmp_path):
    b, _ = built(PLANAR, tmp_path)
    constraint = b.graph.edges[0].constraint
    assert isinstance(constraint, JointSynchronization)
    np.testing.assert_array_equal(constraint.offset, np.array([0.1, 1.0]) - np.array([0.3, 1.2]))
    assert b.initial_offsets["b-a"] == {"offset": pytest.approx([-0.2, -0.2], abs=1e-15)}
    np.testing.assert_allclose(residual_at_start(b, 0), 0.0, rtol=0, atol=1e-12)


def test_frame_offset_is_the_initial_world_difference_on_its_axes(tmp_path):
    b, _ = built(PLANAR, tmp_path)
    constraint = b.graph.edges[1].constraint
    assert isinstance(constraint, FramePositionOffset) and constraint.axes == "xz"
    robot_b, robot_c = b.graph.robots["b"], b.graph.robots["c"]
    d = robot_c.frame_position(b.initial["c"].q, "tool") - robot_b.frame_position(b.initial["b"].q, "tool")
    assert np.abs(d).min() > 1e-3  # the arms start out of any trivial formation
    np.testing.assert_allclose(b.initial_offsets["c-b"]["offset"], d, rtol=0, atol=1e-15)
    np.testing.assert_allclose(constraint.offset, d[[0, 2]], rtol=0, atol=1e-15)
    residual = residual_at_start(b, 1)
    assert residual.shape == (2,)
    np.testing.assert_allclose(residual, 0.0, rtol=0, atol=1e-12)


def test_frame_pose_offset_sets_position_and_orientation(tmp_path):
    doc = copy.deepcopy(PLANAR)
    doc["robots"][2]["base"]["rpy"] = [0.3, -0.2, 0.4]  # a pose with all three angles
    doc["controller"] = {"type": "regulation", "damping": 4, "leader_stiffness": 20}
    doc["reference"] = {"kind": "constant", "position": [0.3, 1.2]}
    doc["edges"][1]["constraint"] = {"kind": "frame_pose", "frame_i": "tool", "frame_j": "tool", "offset": "initial"}
    b, _ = built(doc, tmp_path)
    constraint = b.graph.edges[1].constraint
    assert isinstance(constraint, FramePoseOffset)
    pose_b = b.graph.robots["b"].frame_placement(b.initial["b"].q, "tool")
    pose_c = b.graph.robots["c"].frame_placement(b.initial["c"].q, "tool")
    expected = pose_b.inverse() * pose_c
    assert np.linalg.norm(pin.log3(expected.rotation)) > 0.3  # a real rotation to keep, not the identity
    np.testing.assert_allclose(constraint.desired.translation, expected.translation, rtol=0, atol=1e-15)
    np.testing.assert_allclose(constraint.desired.rotation, expected.rotation, rtol=0, atol=1e-14)
    offsets = b.initial_offsets["c-b"]
    np.testing.assert_allclose(pin.rpy.rpyToMatrix(*offsets["offset_rpy"]), expected.rotation, rtol=0, atol=1e-14)
    residual = residual_at_start(b, 1)
    assert residual.shape == (6,)
    np.testing.assert_allclose(residual, 0.0, rtol=0, atol=1e-12)
    # and the constraint still measures a departure from that pose
    moved = b.initial["c"].q + np.array([0.05, 0.0])
    edge = b.graph.edges[1]
    assert np.linalg.norm(edge.constraint.residual(b.graph.robots["b"], b.initial["b"].q, b.graph.robots["c"], moved)) > 1e-2


def test_baxter_grippers_keep_their_initial_offset(tmp_path):
    b, _ = built(BAXTER, tmp_path)
    np.testing.assert_allclose(residual_at_start(b, 0), 0.0, rtol=0, atol=1e-12)
    # the two grippers of one Baxter start 1.81 m apart across the body (y), at one height
    offset = np.array(b.initial_offsets["right-left"]["offset"])
    assert abs(offset[1]) > 1.0 and abs(offset[2]) < 1e-9


# -- the compiled loop ------------------------------------------------------------------------------


@pytest.mark.parametrize("doc", [BAXTER, PLANAR], ids=["baxter-arms-frame-offset", "planar-joint-sync-and-frame-offset"])
def test_compiled_equals_reference_with_selection_and_initial_offsets(doc, tmp_path):
    require_native_backend()
    b, _ = built(doc, tmp_path)
    assert FastFormation(b.controller).backend == "native"
    settings = b.settings
    reference = simulate(b.controller, settings, b.initial)
    assert reference.completed
    fast = simulate_fast(b.controller, settings, b.initial)
    assert_same(reference, fast, tol=1e-9)
    # the formation kept is the starting one: every residual starts at 0 and moves only through the leader's motion
    for name in reference.edge_names:
        np.testing.assert_allclose(reference.residual[name][0], 0.0, rtol=0, atol=1e-12)


# -- --check ------------------------------------------------------------------------------------------


def test_check_prints_the_selection_and_the_computed_offsets(tmp_path, capsys):
    b, path = built(PLANAR, tmp_path)
    assert main([str(path), "--check"]) == 0
    out = capsys.readouterr().out
    assert "offset: initial" in out
    lines = {line.split()[1]: line for line in out.splitlines() if line.strip().startswith("edge ") and "offset" in line}
    assert "offset = [-0.2, -0.2] rad" in lines["b-a"]
    d = b.initial_offsets["c-b"]["offset"]
    assert f"offset = [{d[0]:.9g}, {d[1]:.9g}, {d[2]:.9g}] m" in lines["c-b"] and "axes xz" in lines["c-b"]

    _, path = built(BAXTER, tmp_path)
    assert main([str(path), "--check"]) == 0
    out = capsys.readouterr().out
    assert "robot left: joints 'left_s0', 'left_s1', 'left_e0', 'left_e1', 'left_w0', 'left_w1', 'left_w2' (7 of 19)" in out
    assert "12 locked: head_pan = 0.3, " in out


def test_the_saved_scene_rebuilds_the_selected_arms(tmp_path):
    """scene.json (what formation-replay reads) records every held joint, so the replay poses the same 7-joint arms."""
    from formation.viz.scene import FormationScene

    b, _ = built(BAXTER, tmp_path)
    saved = FormationScene.from_built(b).to_json()
    for entry in saved["robots"]:
        assert entry["locked_joints"] == b.locked_joints[entry["name"]]
        assert entry["joints"] == list(b.graph.robots[entry["name"]].joint_names)
        again = Robot.from_urdf(entry["name"], entry["urdf"], locked_joints=entry["locked_joints"])
        assert again.joint_names == b.graph.robots[entry["name"]].joint_names
