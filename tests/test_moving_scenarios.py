"""Robots that move, as a scenario file writes them: the keys, their bad inputs, ``--check``, the engines.

A small team of two holonomic bases and a free flyer (robots/holonomic_base.urdf,
robots/free_flyer.urdf) is the valid scenario every bad case mutates: each new key
(``root_joint``, ``initial.pose``, ``initial.twist``, a constant goal's ``pose``,
``reference.kind: frame_waypoints``) refused with exit status 2, one line naming
the file, the key path and what was expected, and nothing written. The values the
keys give are checked against the robots they build (the root's pose and twist on
the manifold, the goal on SE(2)), and a URDF whose own first joint is floating
loads without the key.
"""

from __future__ import annotations

import copy
import json
import re

import numpy as np
import pinocchio as pin
import pytest
import yaml

from formation.cli import main
from formation.runner import simulate_scenario
from formation.scenario import build, parse_scenario
from formation.shipped import ROBOTS_DIR

BASE_URDF = str(ROBOTS_DIR / "holonomic_base.urdf")
FLYER_URDF = str(ROBOTS_DIR / "free_flyer.urdf")
ARM_URDF = str(ROBOTS_DIR / "planar_2dof.urdf")

#: Two bases and a flyer: the base b follows a's frame waypoints; b holds its pose behind a, f hovers over b.
TEAM = {
    "name": "moving",
    "robots": [
        {"name": "a", "urdf": BASE_URDF, "root_joint": "planar"},
        {"name": "b", "urdf": BASE_URDF, "root_joint": "planar",
         "initial": {"pose": {"xyz": [-1.1, 0.2, 0], "rpy": [0, 0, 0.3]}, "twist": [0.1, 0, 0.2]}},
        {"name": "f", "urdf": FLYER_URDF, "root_joint": "free_flyer",
         "initial": {"pose": {"xyz": [-1, 0, 1.1], "rpy": [0.1, 0, 0]}, "twist": [0, 0, 0, 0, 0, 0.1]}},
    ],
    "leader": "a",
    "edges": [
        {"i": "b", "j": "a", "constraint": {"kind": "joint_sync", "offset": [-1.0, 0.0, 0.0]}},
        {"i": "f", "j": "b", "constraint": {"kind": "frame_offset", "frame_i": "body", "frame_j": "top", "offset": [0, 0, 1]}},
    ],
    "controller": {"type": "tracking", "propagation": "instant"},
    "reference": {"kind": "frame_waypoints", "frame": "base_link", "axes": "xy", "times": [0, 1],
                  "positions": [[0, 0, 0], [0.5, 0.2, 0]], "orientations": [[0, 0, 0], [0, 0, 0.5]]},
    "simulation": {"duration": 0.02, "control_period": 0.002},
}


def _document(change=None) -> dict:
    document = copy.deepcopy(TEAM)
    if change is not None:
        change(document)
    return document


def _write(document: dict, tmp_path):
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


def _set(path: tuple, value):
    def change(document):
        node = document
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return change


def _drop(path: tuple):
    def change(document):
        node = document
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return change


def _regulation(pose):
    def change(document):
        document["controller"] = {"type": "regulation"}
        document["reference"] = {"kind": "constant", "pose": pose}
    return change


def _fixed_leader_with_a_goal_pose(document):
    """An arm leads two robots on roots, its constant goal given a root pose it does not have."""
    document["robots"][0] = {"name": "a", "urdf": ARM_URDF}
    document["edges"][0]["constraint"] = {"kind": "frame_offset", "frame_i": "base_link", "frame_j": "link2", "offset": "initial"}
    _regulation({"xyz": [1, 0, 0]})(document)
    document["reference"]["position"] = [0.1, 0.2]


#: (id, mutation, key path, what the message says was expected)
CASES = [
    ("root-joint-unknown", _set(("robots", 0, "root_joint"), "floating"), "robots[0].root_joint", "'planar', 'free_flyer'"),
    ("root-joint-not-text", _set(("robots", 0, "root_joint"), 3), "robots[0].root_joint", "root joint"),
    ("pose-not-a-mapping", _set(("robots", 1, "initial", "pose"), [1, 2, 3]), "robots[1].initial.pose", "a root pose"),
    ("pose-xyz-short", _set(("robots", 1, "initial", "pose", "xyz"), [1, 2]), "robots[1].initial.pose.xyz", "with 3 entries"),
    ("pose-unknown-key", _set(("robots", 1, "initial", "pose", "yaw"), 1), "robots[1].initial.pose.yaw", "xyz"),
    ("planar-pose-off-the-floor", _set(("robots", 1, "initial", "pose", "xyz"), [0, 0, 0.5]), "robots[1].initial.pose", "z = 0"),
    ("planar-pose-tilted", _set(("robots", 1, "initial", "pose", "rpy"), [0.2, 0, 0]), "robots[1].initial.pose", "roll = pitch = 0"),
    ("pose-on-a-fixed-base", _set(("robots", 1), {"name": "b", "urdf": ARM_URDF, "initial": {"pose": {"xyz": [1, 0, 0]}}}),
     "robots[1].initial.pose", "has a fixed base (no root_joint)"),
    ("twist-on-a-fixed-base", _set(("robots", 1), {"name": "b", "urdf": ARM_URDF, "initial": {"twist": [1, 0, 0]}}),
     "robots[1].initial.twist", "has a fixed base (no root_joint)"),
    ("goal-pose-for-a-fixed-leader", _fixed_leader_with_a_goal_pose, "reference.pose", "has a fixed base (no root_joint)"),
    ("twist-planar-size", _set(("robots", 1, "initial", "twist"), [1, 2]), "robots[1].initial.twist", "expected 3 numbers for a planar root"),
    ("twist-flyer-size", _set(("robots", 2, "initial", "twist"), [1, 2, 3]), "robots[2].initial.twist", "expected 6 numbers for a free_flyer root"),
    ("twist-not-numbers", _set(("robots", 2, "initial", "twist"), "fast"), "robots[2].initial.twist", "a root velocity"),
    ("q-of-a-root", _set(("robots", 1, "initial", "q"), [0, 0, 0]), "robots[1].initial.q", "expected 0 entries"),
    ("goal-pose-of-a-planar-leader-tilted", _regulation({"xyz": [1, 0, 0], "rpy": [0, 0.3, 0]}), "reference.pose", "roll = pitch = 0"),
    ("goal-pose-bad", _regulation({"xyz": "here"}), "reference.pose.xyz", "a position"),
    ("joint-reference-for-a-root", _set(("reference",), {"kind": "sinusoid", "offset": 0, "amplitude": 1, "frequency": 1}),
     "reference.kind", "'constant' (with a root pose), 'circle' or 'frame_waypoints'"),
    ("frame-waypoints-frame-unknown", _set(("reference", "frame"), "wheel"), "reference.frame", "base_link"),
    ("frame-waypoints-times-decrease", _set(("reference", "times"), [1, 0]), "reference.times[1]", "increase strictly"),
    ("frame-waypoints-positions-count", _set(("reference", "positions"), [[0, 0, 0]]), "reference.positions", "one entry per time (2)"),
    ("frame-waypoints-position-size", _set(("reference", "positions"), [[0, 0, 0], [1, 0]]), "reference.positions[1]", "3 numbers (x, y, z in m)"),
    ("frame-waypoints-orientation-size", _set(("reference", "orientations"), [[0, 0, 0], [0, 0]]), "reference.orientations[1]", "roll, pitch, yaw"),
    ("frame-waypoints-axes", _set(("reference", "axes"), "xw"), "reference.axes", "distinct letters"),
    ("frame-waypoints-ik-gain", _set(("reference", "ik_gain"), -1), "reference.ik_gain", "ik_gain"),
    ("frame-waypoints-missing-frame", _drop(("reference", "frame")), "reference.frame", "a frame of the leader"),
]


def test_the_team_is_valid(tmp_path, capsys):
    """The mutated cases mean something only if the team itself passes."""
    assert main([str(_write(_document(), tmp_path)), "--check"]) == 0
    assert "valid" in capsys.readouterr().out


@pytest.mark.parametrize("case_id, change, key_path, fragment", CASES, ids=[c[0] for c in CASES])
def test_a_bad_moving_key_exits_2_with_file_key_path_and_what_was_expected(case_id, change, key_path, fragment, tmp_path, capsys):
    path = _write(_document(change), tmp_path)
    out_dir = tmp_path / "out"
    code = main([str(path), "--out", str(out_dir), "--quiet"])
    captured = capsys.readouterr()
    assert code == 2, captured
    assert "Traceback" not in captured.err
    lines = [line for line in captured.err.splitlines() if line.startswith("formation-run: error:")]
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"formation-run: error: {path}: {key_path}: "), lines[0]
    assert fragment in lines[0], lines[0]
    assert not out_dir.exists()


def test_every_new_key_is_in_the_schema(capsys):
    assert main(["--schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    text = json.dumps(schema)
    for word in ("root_joint", "twist", "frame_waypoints", "orientations"):
        assert f'"{word}"' in text, word
    robot = schema["$defs"][next(k for k in schema["$defs"] if schema["$defs"][k].get("properties", {}).get("root_joint"))]
    assert robot["properties"]["root_joint"]["enum"] == ["planar", "free_flyer"]


# -- what the keys build ---------------------------------------------------------------------------------


def test_pose_and_twist_place_and_move_the_roots_on_their_manifolds():
    built = build(parse_scenario(yaml.safe_dump(_document())))
    b, f = built.graph.robots["b"], built.graph.robots["f"]
    assert (b.root.kind, b.nq, b.n, f.root.kind, f.nq, f.n) == ("planar", 4, 3, "free_flyer", 7, 6)
    # the root's pose in its base frame (the world here) is the one written, and the twist is its body velocity
    expected = pin.SE3(pin.rpy.rpyToMatrix(0, 0, 0.3), np.array([-1.1, 0.2, 0.0]))
    assert b.root_placement(built.initial["b"].q).isApprox(expected, 1e-12)
    np.testing.assert_allclose(built.initial["b"].q, [-1.1, 0.2, np.cos(0.3), np.sin(0.3)], atol=1e-15)
    np.testing.assert_array_equal(built.initial["b"].v, [0.1, 0.0, 0.2])
    flyer = pin.SE3(pin.rpy.rpyToMatrix(0.1, 0, 0), np.array([-1.0, 0.0, 1.1]))
    assert f.root_placement(built.initial["f"].q).isApprox(flyer, 1e-12)
    assert abs(np.linalg.norm(built.initial["f"].q[3:7]) - 1.0) < 1e-15
    np.testing.assert_array_equal(built.initial["f"].v, [0, 0, 0, 0, 0, 0.1])


def test_a_root_moves_in_the_frame_its_base_gives():
    document = _document(_set(("robots", 1, "base"), {"xyz": [0, 0, 0.5], "rpy": [0, 0, 1.0]}))
    built = build(parse_scenario(yaml.safe_dump(document)))
    b = built.graph.robots["b"]
    world = pin.SE3(pin.rpy.rpyToMatrix(0, 0, 1.0), np.array([0, 0, 0.5])) * pin.SE3(pin.rpy.rpyToMatrix(0, 0, 0.3), np.array([-1.1, 0.2, 0]))
    assert b.root_placement(built.initial["b"].q).isApprox(world, 1e-12)


def test_a_constant_goal_s_root_part_is_a_pose():
    document = _document(_regulation({"xyz": [1.0, -0.5, 0], "rpy": [0, 0, 2.5]}))
    built = build(parse_scenario(yaml.safe_dump(document)))
    goal = built.reference.sample(0.0)
    leader = built.graph.robots["a"]
    assert goal.position.shape == (4,) and goal.velocity.shape == (3,)
    assert leader.root_placement(goal.position).isApprox(pin.SE3(pin.rpy.rpyToMatrix(0, 0, 2.5), np.array([1.0, -0.5, 0])), 1e-12)


def test_frame_waypoints_are_resolved_by_the_leader_alone():
    built = build(parse_scenario(yaml.safe_dump(_document(_set(("simulation", "duration"), 1.2)))))
    leader = built.graph.robots["a"]
    # at the last waypoint and after, the reference puts the leader's base_link at the last position and heading
    end = leader.frame_placement(built.reference.sample(1.0 + 5 * 0.002).position, "base_link")
    # (the resolution converges as e^(-k t) from the start: the reference is on the path within its transient)
    assert abs(end.translation[0] - 0.5) < 0.05 and abs(end.translation[1] - 0.2) < 0.05
    assert abs(pin.rpy.matrixToRpy(end.rotation)[2] - 0.5) < 0.05


def test_a_urdf_with_its_own_floating_joint_loads_without_the_key(tmp_path):
    text = open(FLYER_URDF).read()
    assert "floating" not in text
    own = text.replace("<robot name=\"free_flyer\">", "<robot name=\"free_flyer\">\n  <link name=\"world\"/>\n"
                       "  <joint name=\"float\" type=\"floating\"><parent link=\"world\"/><child link=\"body\"/></joint>", 1)
    urdf = tmp_path / "floating.urdf"
    urdf.write_text(own)
    document = _document()
    document["robots"][2] = {"name": "f", "urdf": str(urdf), "initial": document["robots"][2]["initial"]}
    built = build(parse_scenario(yaml.safe_dump(document)))
    f = built.graph.robots["f"]
    assert f.root is not None and f.root.kind == "free_flyer" and f.n == 6


def test_check_prints_every_robot_s_coordinates_in_order_with_units(tmp_path, capsys):
    assert main([str(_write(_document(), tmp_path)), "--check"]) == 0
    out = capsys.readouterr().out
    assert "robot b (planar root, nq = 4, nv = 3)" in out
    assert "q: root_joint.x (m), root_joint.y (m), root_joint.cos θ, root_joint.sin θ" in out
    assert "v: root_joint.v_x (m/s, body), root_joint.v_y (m/s, body), root_joint.ω_z (rad/s)" in out
    assert "robot f (free_flyer root, nq = 7, nv = 6)" in out
    # the derived damping, one line per velocity coordinate of the root, with its unit
    assert "joint root_joint.v_x" in out and "N·s/m" in out and "joint root_joint.ω_z" in out


# -- the engines -----------------------------------------------------------------------------------------


def test_auto_runs_a_team_with_a_root_on_the_compiled_loop():
    scenario = parse_scenario(yaml.safe_dump(_document()))
    _, result, summary = simulate_scenario(scenario, engine="auto")
    assert summary["settings"]["engine"] == "fast" and summary["settings"]["engine_notes"] == []
    assert result.q["a"].shape[1] == 4 and result.q["f"].shape[1] == 7  # nq columns: cos θ, sin θ; a quaternion


def test_the_summary_gives_a_root_pose_error_in_m_and_rad(tmp_path, capsys):
    # a planar leader's error and a joint synchronisation of two roots are (x, y, θ): m and rad, not rad
    path = _write(_document(), tmp_path)
    code = main([str(path), "--out", str(tmp_path / "out"), "--no-viz", "--no-figures"])
    out = capsys.readouterr().out
    assert code == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["leader_error"]["unit"] == "m, rad"
    assert summary["formation_errors"]["b-a"]["unit"] == "m, rad" and summary["formation_errors"]["f-b"]["unit"] == "m"
    assert re.search(r"^leader a\s+m, rad\s", out, re.M) and re.search(r"^edge f-b\s+m\s", out, re.M)
    assert summary["gains"]["edges"]["b-a"]["unit"] == "N/m, N·m/rad" and summary["gains"]["edges"]["f-b"]["unit"] == "N/m"


def test_fast_runs_a_team_with_a_root(tmp_path, capsys):
    path = _write(_document(), tmp_path)
    code = main([str(path), "--engine", "fast", "--out", str(tmp_path / "out"), "--quiet", "--no-viz", "--no-figures"])
    assert code == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["settings"]["engine"] == "fast"


# -- the viewer's framing ---------------------------------------------------------------------------------


def test_a_moving_team_is_framed_over_its_motion():
    """The live view's box holds the leader's frame along its whole reference and the formation carried with it;
    the replay's holds every robot at every sample (formation/viz/framing.py)."""
    from formation.viz.framing import motion_bounds, reference_bounds, scene_bounds
    from formation.viz.posing import Poser
    from formation.viz.scene import FormationScene

    built = build(parse_scenario(yaml.safe_dump(_document(_set(("simulation", "duration"), 1.2)))))
    scene = FormationScene.from_built(built)
    poser = Poser(scene)
    assert poser.moving
    q0 = {name: state.q for name, state in built.initial.items()}
    leader = [built.reference.sample(t).position for t in np.linspace(0.0, 1.2, 13)]
    low, high = reference_bounds(scene, poser, q0, "a", leader)
    start_low, start_high = scene_bounds(scene, poser, q0)
    assert np.all(low <= start_low) and np.all(high >= start_high)
    robot = built.graph.robots["a"]
    for q in leader:
        p = robot.frame_position(q, "base_link")
        assert np.all(p >= low - 1e-12) and np.all(p <= high + 1e-12)
    # the whole formation moved (and turned) with the leader's base to the last waypoint stays inside
    end = robot.frame_placement(leader[-1], "base_link") * robot.frame_placement(leader[0], "base_link").inverse()
    for name, q in q0.items():
        point = end.act(built.graph.robots[name].root_placement(q).translation)
        assert np.all(point >= low - 1e-9) and np.all(point <= high + 1e-9), name
    # a replay's box: every sample's scene inside
    motion = [{**q0, "a": q} for q in leader]
    m_low, m_high = motion_bounds(scene, poser, motion)
    for qs in motion:
        s_low, s_high = scene_bounds(scene, poser, qs)
        assert np.all(m_low <= s_low) and np.all(m_high >= s_high)


def test_a_saved_scene_rebuilds_the_robots_on_their_roots():
    """``scene.json`` (what ``formation-replay`` reopens) keeps each root: added, or the URDF's own."""
    from formation.viz.scene import FormationScene

    built = build(parse_scenario(yaml.safe_dump(_document())))
    scene = FormationScene.from_built(built)
    saved = json.loads(json.dumps(scene.to_json()))
    assert [r["root_joint"] for r in saved["robots"]] == ["planar", "planar", "free_flyer"]
    rebuilt = FormationScene.from_json(saved)
    assert [(r.model.nq, r.model.nv) for r in rebuilt.robots] == [(r.model.nq, r.model.nv) for r in scene.robots]
