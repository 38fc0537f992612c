"""Bad scenario files: each one exits with status 2, one message naming the key path, no traceback.

Table-driven: every case mutates a small valid scenario (or writes raw YAML),
runs ``formation-run`` on it and checks the exit status, that stderr holds no
traceback, that the message names the offending key path and says what was
expected. The cases fail at validation or while building (loading URDFs),
before anything is simulated: the output directory is never created.

Most cases call :func:`formation.cli.main` in-process (fast); a few run the
real console entry point as a subprocess.

The last section feeds the loader hostile files (alias bombs, deep nesting,
huge files, numbers and expressions; limits in ``formation/scenario/limits.py``)
through the real command and measures the child process's own peak memory and
CPU time (``os.wait4``): under 200 MB, and within 0.5 s of CPU of the same
command on a trivially invalid small file. ``pytest -s`` prints the numbers.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from formation.cli import main
from formation.shipped import ROBOTS_DIR
from formation.scenario import ScenarioError, evaluate_expression, load_scenario, parse_scenario
from formation.scenario import limits
from formation.scenario.source import parse_yaml, _Loader, Source

ARM = str(ROBOTS_DIR / "planar_2dof.urdf")

#: A small valid tracking scenario: three arms in a chain 1-2-3.
BASE = {
    "name": "base",
    "robots": [
        {"name": "1", "urdf": ARM, "base": {"xyz": [0, 0, 0]}, "initial": {"q": [0, 0]}},
        {"name": "2", "urdf": ARM, "base": {"xyz": [0, 0.5, 0]}, "initial": {"q": [0.1, 0]}},
        {"name": "3", "urdf": ARM, "base": {"xyz": [0, 1.0, 0]}},
    ],
    "leader": "1",
    "edges": [
        {"i": "1", "j": "2", "constraint": "joint_sync", "gain": 20},
        {"i": "2", "j": "3", "constraint": {"kind": "joint_sync", "offset": 0}, "gain": 20},
    ],
    "controller": {"type": "tracking", "propagation": "delayed", "damping": 4, "lam": 20, "beta": 5, "epsilon": 10},
    "reference": {"kind": "sinusoid", "offset": "pi/4", "amplitude": "pi/3", "frequency": 0.5},
    "simulation": {"duration": 0.01, "control_period": 0.001},
}

ONE_JOINT_URDF = """<?xml version="1.0"?>
<robot name="one_joint">
  <link name="base_link"/>
  <joint name="j1" type="revolute">
    <parent link="base_link"/><child link="l1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="5" effort="10"/>
  </joint>
  <link name="l1">
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
</robot>
"""


def mutate(function):
    """A case builder: deep-copy BASE, let ``function(doc, tmp)`` edit it, return it."""

    def make(tmp: Path):
        doc = copy.deepcopy(BASE)
        result = function(doc, tmp)
        return doc if result is None else result

    return make


def raw(text: str):
    return lambda tmp: text


def _set(doc, path, value):
    target = doc
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value


def setting(path, value):
    return mutate(lambda doc, tmp: _set(doc, path, value))


def deleting(path):
    def edit(doc, tmp):
        target = doc
        for key in path[:-1]:
            target = target[key]
        del target[path[-1]]

    return mutate(edit)


def _bad_urdf(doc, tmp):
    (tmp / "broken.urdf").write_text("<robot name='broken'><link name=")
    doc["robots"][1]["urdf"] = "broken.urdf"  # relative to the scenario file


def _one_joint(doc, tmp):
    (tmp / "one_joint.urdf").write_text(ONE_JOINT_URDF)
    doc["robots"][2]["urdf"] = str(tmp / "one_joint.urdf")
    doc["robots"][2].pop("initial", None)


def _cycle(doc, tmp):
    doc["edges"].append({"i": "3", "j": "1", "gain": 20})


def _disconnected(doc, tmp):
    doc["edges"].pop()


def _duplicate_edge(doc, tmp):
    doc["edges"].append({"i": "2", "j": "1", "gain": 20})


def _frame_offset(doc, tmp):
    doc["edges"][0]["constraint"] = {"kind": "frame_offset", "frame_i": "tool", "frame_j": "tol", "axes": "xz"}


FLOATING_URDF = """<?xml version="1.0"?>
<robot name="floating">
  <link name="world"/>
  <link name="body"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <joint name="root" type="floating"><parent link="world"/><child link="body"/></joint>
  <link name="l1"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="body"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>
"""


def _floating(doc, tmp):
    (tmp / "floating.urdf").write_text(FLOATING_URDF)
    doc["robots"][2]["urdf"] = str(tmp / "floating.urdf")
    doc["robots"][2].pop("initial", None)


def _floating_with_a_root_joint(doc, tmp):
    """A URDF whose own first joint is floating is a free flyer (robots that move); a second root is refused."""
    _floating(doc, tmp)
    doc["robots"][2]["root_joint"] = "planar"


def _erd(name, *, locked=None, also_urdf=False):
    def edit(doc, tmp):
        robot = doc["robots"][2]
        robot.pop("urdf")
        robot.pop("initial", None)
        robot["example-robot-data"] = name
        if locked is not None:
            robot["locked_joints"] = locked
        if also_urdf:
            robot["urdf"] = ARM
        doc["edges"][1]["constraint"] = {"kind": "frame_offset", "frame_i": "tool", "frame_j": "tool0"}

    return mutate(edit)


def _select(joints, *, locked=None):
    """Robot 3 becomes two joints of a UR5 (``joints:``), the rest locked: joint_sync with the planar arms still fits."""

    def edit(doc, tmp):
        robot = doc["robots"][2]
        robot.pop("urdf")
        robot.pop("initial", None)
        robot["example-robot-data"] = "ur5"
        robot["joints"] = joints
        if locked is not None:
            robot["locked_joints"] = locked

    return mutate(edit)


_POSE = {"kind": "frame_pose", "frame_i": "tool", "frame_j": "tool"}


def _offset_dimension(doc, tmp):
    doc["edges"][0]["constraint"] = {"kind": "frame_offset", "frame_i": "tool", "frame_j": "tool", "axes": "xz", "offset": [0.1, 0.2, 0.3, 0.4]}


SYNTAX_ERROR = """\
name: syntax
robots:
  - name: "1"
    urdf: x.urdf
   leader: "1"
"""

DUPLICATE_KEY = yaml.safe_dump(BASE, sort_keys=False) + "leader: '2'\n"
DUPLICATE_LEADER_LINE = 1 + DUPLICATE_KEY.splitlines().index("leader: '1'")

#: (id, case builder, key path expected in the message, fragment of the explanation)
CASES = [
    ("unknown-top-key", mutate(lambda d, t: d.update(robtos=d.pop("robots"))), "robtos", "did you mean 'robots'"),
    ("unknown-controller-key", mutate(lambda d, t: d["controller"].update(dampng=d["controller"].pop("damping"))), "controller.dampng", "did you mean 'damping'"),
    ("unknown-simulation-key", setting(("simulation", "control_perod"), 0.001), "simulation.control_perod", "did you mean 'control_period'"),
    ("unknown-robot-key", setting(("robots", 1, "intial"), {"q": [0, 0]}), "robots[1].intial", "did you mean 'initial'"),
    ("missing-duration", deleting(("simulation", "duration")), "simulation.duration", "required key missing"),
    ("missing-leader", deleting(("leader",)), "leader", "required key missing"),
    ("gain-auto-misspelt", setting(("edges", 1, "gain"), "atuo"), "edges[1].gain", "or 'auto' (derived from the robots' models at their initial state and the control period), got the string 'atuo'; did you mean 'auto'?"),
    ("lam-auto-misspelt", setting(("controller", "lam"), "automatic"), "controller.lam", "did you mean 'auto'?"),
    ("beta-auto-misspelt", setting(("robots", 1, "gains"), {"beta": "Auto"}), "robots[1].gains.beta", "or 'auto'"),
    ("damping-joint-auto-misspelt", setting(("robots", 1, "gains"), {"damping": [4, "aut"]}), "robots[1].gains.damping[1]", "expected a positive number or 'auto' (this joint's damping B_i (N·m·s/rad) derived), got the string 'aut'; did you mean 'auto'?"),
    ("damping-joint-auto-count", setting(("robots", 1, "gains"), {"damping": [4, "auto", 4]}), "robots[1].gains.damping", "a per-joint gain needs 2 entries, got 3"),
    ("damping-joint-negative", setting(("controller", "damping"), [4, -1]), "controller.damping[1]", "> 0"),
    ("gain-wrong-type", setting(("edges", 1, "gain"), "strong"), "edges[1].gain", "or 'auto' (derived from the robots' models at their initial state and the control period), got the string 'strong'"),
    ("robots-not-a-list", setting(("robots",), {"name": "1"}), "robots", "expected a list of robots"),
    ("figure-format-unknown", mutate(lambda d, t: d.update(outputs={"figure_format": "pdf"})), "outputs.figure_format", "unknown figure format 'pdf' (valid: 'svg', 'png')"),
    ("saturate-not-bool", setting(("simulation", "saturate_torques"), "maybe"), "simulation.saturate_torques", "expected true or false"),
    ("unknown-robot-in-edge", setting(("edges", 1, "j"), "4"), "edges[1].j", "unknown robot '4'"),
    ("unknown-leader", setting(("leader",), "0"), "leader", "unknown robot '0'"),
    ("urdf-missing", setting(("robots", 1, "urdf"), "no_such_arm.urdf"), "robots[1].urdf", "URDF file not found"),
    ("urdf-unparsable", mutate(_bad_urdf), "robots[1].urdf", "cannot parse URDF"),
    ("initial-q-length", setting(("robots", 2, "initial"), {"q": [0, 0, 0]}), "robots[2].initial.q", "expected 2 entries"),
    ("initial-v-type", setting(("robots", 0, "initial"), {"v": "fast"}), "robots[0].initial.v", "expected joint velocities"),
    ("constraint-kind-unknown", setting(("edges", 0, "constraint"), "joint_synch"), "edges[0].constraint.kind", "valid: 'distance', 'frame_offset', 'frame_pose', 'joint_sync'"),
    ("constraint-joint-count", mutate(_one_joint), "edges[1].constraint", "needs equal joint counts"),
    ("unknown-frame", mutate(_frame_offset), "edges[0].constraint.frame_j", "has no frame 'tol'"),
    ("tree-required-cycle", mutate(_cycle), "edges[2]", "closes a cycle"),
    ("disconnected", mutate(_disconnected), "robots[2]", "not connected to the leader"),
    ("duplicate-edge", mutate(_duplicate_edge), "edges[2]", "already joined by edges[0]"),
    ("duplicate-robot-name", setting(("robots", 2, "name"), "2"), "robots[2].name", "already used by robots[1]"),
    ("erd-unknown-name", _erd("ur6"), "robots[2].example-robot-data", "did you mean 'ur5'"),
    ("erd-lists-arms", _erd("robot_arm"), "robots[2].example-robot-data", "arms: 'ur3', 'ur5'"),
    ("erd-and-urdf", _erd("ur5", also_urdf=True), "robots[2]", "exactly one of 'urdf'"),
    ("erd-frame-unknown", _erd("panda"), "edges[1].constraint.frame_j", "has no frame 'tool0'"),
    ("locked-joint-unknown", _erd("ur5", locked={"finger": 0.0}), "robots[2].locked_joints", "cannot lock unknown joints 'finger'"),
    ("floating-root-and-root-joint", mutate(_floating_with_a_root_joint), "robots[2].root_joint", "would add a second root"),
    ("offset-dimension", mutate(_offset_dimension), "edges[0].constraint.offset", "expected 3 entries (x, y, z)"),
    ("joints-unknown", _select(["shoulder_pan_joint", "shoulder_lif_joint"]), "robots[2].joints[1]", "no joint 'shoulder_lif_joint'; did you mean 'shoulder_lift_joint'?"),
    ("joints-empty", _select([]), "robots[2].joints", "expected at least 1 entries (a list of joint names), got 0"),
    ("joints-not-a-list", _select("shoulder_pan_joint"), "robots[2].joints", "expected a list of joint names, got the string"),
    ("joints-twice", _select(["shoulder_pan_joint", "shoulder_pan_joint"]), "robots[2].joints[1]", "listed twice (first at robots[2].joints[0])"),
    ("joints-order", _select(["shoulder_lift_joint", "shoulder_pan_joint"]), "robots[2].joints", "in the URDF's order, 'shoulder_pan_joint', 'shoulder_lift_joint'"),
    ("joints-and-locked", _select(["shoulder_pan_joint", "shoulder_lift_joint"], locked={"shoulder_pan_joint": 0}), "robots[2].locked_joints.shoulder_pan_joint", "also selected in joints[0]"),
    ("joints-locked-unknown", _select(["shoulder_pan_joint", "shoulder_lift_joint"], locked={"wrist_9_joint": 0}), "robots[2].locked_joints", "cannot lock unknown joints 'wrist_9_joint'"),
    ("offset-initial-misspelt", setting(("edges", 1, "constraint"), {"kind": "joint_sync", "offset": "inital"}), "edges[1].constraint.offset", "or 'initial' (the offset at the robots' initial state), got the string 'inital'; did you mean 'initial'?"),
    ("frame-offset-initial-misspelt", setting(("edges", 0, "constraint"), {"kind": "frame_offset", "frame_i": "tool", "frame_j": "tool", "offset": "initail"}), "edges[0].constraint.offset", "did you mean 'initial'?"),
    ("frame-pose-offset-and-xyz", setting(("edges", 0, "constraint"), {**_POSE, "offset": "initial", "offset_xyz": [0, 0, 0.1]}), "edges[0].constraint", "at most one of 'offset', 'offset_xyz', got both"),
    ("frame-pose-offset-and-rpy", setting(("edges", 0, "constraint"), {**_POSE, "offset": "initial", "offset_rpy": [0, 0, 0.1]}), "edges[0].constraint", "at most one of 'offset', 'offset_rpy', got both"),
    ("frame-pose-offset-not-initial", setting(("edges", 0, "constraint"), {**_POSE, "offset": [0, 0, 0.1]}), "edges[0].constraint.offset", "expected the word 'initial' (a pose is written as offset_xyz and offset_rpy)"),
    ("duration-zero", setting(("simulation", "duration"), 0), "simulation.duration", "> 0"),
    ("period-negative", setting(("simulation", "control_period"), -0.001), "simulation.control_period", "> 0"),
    ("step-not-dividing", setting(("simulation", "integration_step"), 0.0003), "simulation.integration_step", "whole number of times"),
    ("integrator-unknown", setting(("simulation", "integrator"), "euler"), "simulation.integrator", "valid: 'rk4', 'semi_implicit_euler'"),
    ("state-limit-negative", setting(("simulation", "state_limit"), -5), "simulation.state_limit", "> 0"),
    ("negative-gain", setting(("edges", 0, "gain"), -20), "edges[0].gain", "> 0"),
    ("negative-damping", setting(("controller", "damping"), "-4"), "controller.damping", "> 0"),
    ("gain-wrong-size", setting(("edges", 0, "gain"), [20, 20, 20]), "edges[0].gain", "needs 2 entries"),
    ("damping-override-size", setting(("robots", 1, "gains"), {"damping": [1, 2, 3]}), "robots[1].gains.damping", "needs 2 entries"),
    ("epsilon-on-leader", setting(("robots", 0, "gains"), {"epsilon": 5}), "robots[0].gains.epsilon", "leader has no parent"),
    ("regulation-key-in-tracking", setting(("controller", "leader_stiffness"), 20), "controller.leader_stiffness", "only used by controller.type 'regulation'"),
    ("controller-type-unknown", setting(("controller", "type"), "tracker"), "controller.type", "did you mean 'tracking'"),
    ("propagation-unknown", setting(("controller", "propagation"), "late"), "controller.propagation", "valid: 'instant', 'delayed'"),
    ("reference-length", setting(("reference", "offset"), [0, 0, 0]), "reference.offset", "expected a number or 2 entries"),
    ("reference-kind-unknown", setting(("reference", "kind"), "sine"), "reference.kind", "valid: 'constant', 'sinusoid', 'waypoints'"),
    ("waypoints-not-increasing", setting(("reference",), {"kind": "waypoints", "times": [0, 2, 1], "positions": [[0, 0]] * 3}), "reference.times[2]", "increase strictly"),
    ("bad-expression", setting(("reference", "amplitude"), "pi/"), "reference.amplitude", "not a number or an arithmetic expression"),
    ("bad-scenario-name", setting(("name",), "my run/1"), "name", "letters, digits"),
    ("yaml-syntax-error", raw(SYNTAX_ERROR), "", "YAML syntax error: expected <block end>, but found '<block mapping start>' (line 5, column 4)"),
    ("yaml-duplicate-key", raw(DUPLICATE_KEY), "leader", f"duplicate key 'leader' (first at line {DUPLICATE_LEADER_LINE}); write it once (line {DUPLICATE_KEY.count(chr(10))})"),
    ("empty-file", raw(""), "", "the file is empty"),
    ("not-a-mapping", raw("- just\n- a list\n"), "", "expected a mapping of scenario keys"),
    # the imperfect world (network, sensing, model error): every new key
    ("network-not-a-mapping", setting(("network",), 5), "network", "expected network settings"),
    ("network-unknown-key", setting(("network",), {"mesage_delay": 2}), "network.mesage_delay", "did you mean 'message_delay'"),
    ("message-delay-negative", setting(("network",), {"message_delay": -1}), "network.message_delay", "expected message_delay (samples) >= 0"),
    ("message-delay-fraction", setting(("network",), {"message_delay": 1.5}), "network.message_delay", "a whole number"),
    ("message-delay-0-delayed", setting(("network",), {"message_delay": 0}), "network.message_delay", "propagation 'delayed' uses a message from an earlier sample"),
    ("message-delay-regulation", mutate(lambda d, t: (d.update(controller={"type": "regulation", "damping": 4, "leader_stiffness": 20}, reference={"kind": "constant", "position": 0.3}), d.update(network={"message_delay": 2}))[0]), "network.message_delay", "only controller.type 'tracking' sends reference messages"),
    ("state-delay-negative", setting(("network",), {"state_delay": -2}), "network.state_delay", ">= 0"),
    ("loss-one", setting(("network",), {"loss": 1}), "network.loss", "it must be < 1"),
    ("loss-negative", setting(("network",), {"loss": -0.1}), "network.loss", ">= 0"),
    ("network-seed-negative", setting(("network",), {"seed": -1}), "network.seed", ">= 0"),
    ("edge-network-unknown-key", setting(("edges", 1, "network"), {"lost": 0.1}), "edges[1].network.lost", "did you mean 'loss'"),
    ("edge-message-delay-0-delayed", setting(("edges", 1, "network"), {"message_delay": 0}), "edges[1].network.message_delay", "controller.propagation: instant"),
    ("edge-loss-text", setting(("edges", 0, "network"), {"loss": "often"}), "edges[0].network.loss", "expected a loss probability in [0, 1)"),
    ("sensing-unknown-key", setting(("sensing",), {"q_nosie": 1e-3}), "sensing.q_nosie", "did you mean 'q_noise'"),
    ("sensing-negative-noise", setting(("sensing",), {"q_noise": -1e-3}), "sensing.q_noise", ">= 0"),
    ("sensing-noise-length", setting(("sensing",), {"v_noise": [1e-3, 1e-3, 1e-3]}), "sensing.v_noise", "expected a number or 2 entries"),
    ("sensing-seed-text", setting(("sensing",), {"seed": "one"}), "sensing.seed", "a whole number"),
    ("robot-sensing-resolution-length", setting(("robots", 2, "sensing"), {"q_resolution": [1e-4]}), "robots[2].sensing.q_resolution", "expected a number or 2 entries"),
    ("robot-sensing-seed", setting(("robots", 2, "sensing"), {"seed": 3}), "robots[2].sensing.seed", "unknown key 'seed'"),
    ("model-error-unknown-key", setting(("robots", 1, "model_error"), {"mass": 1.2}), "robots[1].model_error.mass", "valid: 'mass_scale', 'payload'"),
    ("mass-scale-zero", setting(("robots", 1, "model_error"), {"mass_scale": 0}), "robots[1].model_error.mass_scale", "> 0"),
    ("payload-missing-mass", setting(("robots", 1, "model_error"), {"payload": {"frame": "link2"}}), "robots[1].model_error.payload.mass", "required key missing; expected a mass in kg"),
    ("payload-unknown-frame", setting(("robots", 1, "model_error"), {"payload": {"frame": "gripper", "mass": 1}}), "robots[1].model_error.payload.frame", "has no frame 'gripper'"),
    ("payload-on-base", setting(("robots", 1, "model_error"), {"payload": {"frame": "base_link", "mass": 1}}), "robots[1].model_error.payload.frame", "fixed to the base"),
    ("payload-com-length", setting(("robots", 1, "model_error"), {"payload": {"frame": "link2", "mass": 1, "com": [0, 0]}}), "robots[1].model_error.payload.com", "with 3 entries"),
    ("payload-negative-inertia", setting(("robots", 1, "model_error"), {"payload": {"frame": "link2", "mass": 1, "inertia": [0, -1, 0]}}), "robots[1].model_error.payload.inertia[1]", ">= 0"),
    ("friction-length", setting(("robots", 1, "model_error"), {"viscous_friction": [0.1, 0.1, 0.1]}), "robots[1].model_error.viscous_friction", "expected a number or 2 entries"),
    ("coulomb-negative", setting(("robots", 1, "model_error"), {"coulomb_friction": -0.2}), "robots[1].model_error.coulomb_friction", ">= 0"),
]


def _write_case(builder, tmp: Path) -> Path:
    content = builder(tmp)
    path = tmp / "bad.yaml"
    path.write_text(content if isinstance(content, str) else yaml.safe_dump(content, sort_keys=False))
    return path


def test_base_scenario_is_valid(tmp_path, capsys):
    """The mutated cases are only meaningful if the unmutated scenario passes."""
    path = _write_case(mutate(lambda d, t: None), tmp_path)
    assert main([str(path), "--check"]) == 0
    assert "valid" in capsys.readouterr().out


def test_enough_cases():
    assert len(CASES) >= 20


@pytest.mark.parametrize("case_id, builder, key_path, fragment", CASES, ids=[c[0] for c in CASES])
def test_bad_scenario_exits_2_with_key_path(case_id, builder, key_path, fragment, tmp_path, capsys):
    path = _write_case(builder, tmp_path)
    out_dir = tmp_path / "out"
    code = main([str(path), "--out", str(out_dir), "--quiet"])
    captured = capsys.readouterr()
    assert code == 2, captured
    assert "Traceback" not in captured.err
    lines = [line for line in captured.err.splitlines() if line.startswith("formation-run: error:")]
    assert len(lines) == 1, captured.err
    message = lines[0]
    # <file>: <key path>: <what was expected> (line N)
    assert message.startswith(f"formation-run: error: {path}: {key_path}: " if key_path else f"formation-run: error: {path}: ")
    assert fragment in message
    assert not out_dir.exists(), "nothing may be written for a bad scenario"


def test_line_numbers_point_at_the_offending_key(tmp_path, capsys):
    text = yaml.safe_dump(BASE, sort_keys=False)
    lines = text.splitlines()
    gain_lines = [k for k, line in enumerate(lines, 1) if "gain:" in line]
    lines[gain_lines[1] - 1] = lines[gain_lines[1] - 1].replace("20", "-3")
    path = tmp_path / "bad.yaml"
    path.write_text("\n".join(lines) + "\n")
    assert main([str(path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "edges[1].gain: expected" in err
    assert f"(line {gain_lines[1]})" in err


def test_build_errors_carry_line_numbers(tmp_path, capsys):
    """An error found while building (q0 of the wrong length) still reports its line."""
    text = yaml.safe_dump(BASE, sort_keys=False, default_flow_style=None)
    lines = text.splitlines()
    target = next(k for k, line in enumerate(lines, 1) if "q: [0.1, 0]" in line)
    lines[target - 1] = lines[target - 1].replace("[0.1, 0]", "[0.1, 0, 0]")
    path = tmp_path / "bad.yaml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ScenarioError) as info:
        from formation.scenario import build

        build(load_scenario(path))
    assert info.value.path == "robots[1].initial.q"
    assert info.value.line == target


def test_bad_duration_option(capsys):
    scenario = Path(__file__).resolve().parent.parent / "scenarios" / "paper.yaml"
    assert main([str(scenario), "--duration", "-1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--duration: expected a duration in seconds; it must be > 0" in err
    assert "Traceback" not in err


def test_missing_scenario_file(tmp_path, capsys):
    assert main([str(tmp_path / "nope.yaml")]) == 2
    assert "no such scenario file" in capsys.readouterr().err  # formation-run resolves the argument first
    with pytest.raises(ScenarioError, match="nope.yaml: scenario file not found$"):
        load_scenario(tmp_path / "nope.yaml")


def test_unknown_option_exits_2(capsys):
    assert main(["x.yaml", "--frobnicate"]) == 2
    assert "unrecognized arguments" in capsys.readouterr().err


@pytest.mark.parametrize("case_id", ["yaml-syntax-error", "unknown-controller-key", "urdf-unparsable"])
def test_bad_scenario_through_the_real_command(case_id, tmp_path):
    """The same contract through a real process: exit 2, one message, no traceback."""
    _, builder, key_path, fragment = next(c for c in CASES if c[0] == case_id)
    path = _write_case(builder, tmp_path)
    proc = subprocess.run(
        [sys.executable, "-m", "formation.cli", str(path), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert f"{path}: {key_path}" in proc.stderr and fragment in proc.stderr
    assert proc.stdout == ""
    assert not (tmp_path / "out").exists()


# -- hostile files: the limits of formation/scenario/limits.py ------------------------------

#: The child may use at most this much memory (peak resident set), MB.
MEMORY_LIMIT_MB = 200
#: The child may use at most this much more CPU than on a trivially invalid file, s.
CPU_MARGIN_S = 0.5

#: Ten lines that expand to 9**9 = 387 million strings ("billion laughs").
ALIAS_BOMB = "\n".join(
    ['x-a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    + [f"x-{b}: &{b} [{', '.join([f'*{a}'] * 9)}]" for a, b in zip("abcdefgh", "bcdefghi")]
    + ["robots: *i", ""]
)


def _write(tmp: Path, name: str, text: str) -> Path:
    path = tmp / name
    path.write_text(text)
    return path


def _with_amplitude(text: str) -> str:
    """BASE with ``reference.amplitude`` written as ``text``: everything else is valid."""
    return yaml.safe_dump(dict(BASE, reference=dict(BASE["reference"], amplitude=text)), sort_keys=False, width=1 << 20)


def _sparse_gigabyte(tmp: Path) -> Path:
    """A 1 GiB file that takes no disk space: reading it whole would need 1 GiB of memory."""
    path = tmp / "huge.yaml"
    with path.open("wb") as stream:
        stream.truncate(1 << 30)
    return path


#: (id, file builder, limit the message must name, fragment of the message)
BOMBS = [
    ("alias-bomb", lambda t: _write(t, "bomb.yaml", ALIAS_BOMB), "MAX_VALUES", "expanded document has more than 50000 values"),
    ("deep-nesting", lambda t: _write(t, "deep.yaml", "robots: " + "[" * 100_000 + "]" * 100_000 + "\n"), "MAX_DEPTH", "nests deeper than 64 levels"),
    ("huge-file", _sparse_gigabyte, "MAX_FILE_BYTES", f"larger than 1048576 bytes; limit 1048576 bytes ({limits.__name__}.MAX_FILE_BYTES); this one has {1 << 30} bytes"),
    ("long-digit-string", lambda t: _write(t, "digits.yaml", "simulation: {duration: " + "9" * 50_000 + "}\n"), "MAX_NUMBER_LENGTH", "a number of 50000 characters"),
    ("expression-bomb", lambda t: _write(t, "expr.yaml", _with_amplitude("1+" * 4000 + "1")), "MAX_EXPRESSION_LENGTH", "longer than the limit of 200 characters for an expression"),
]


# The measured process is a grandchild: a process forked from the test's own starts with the test process's peak
# resident set as its own (Linux keeps a process's peak across exec: ``ru_maxrss`` is at least what its parent
# had at the fork, some 220 MB once other test modules are imported), so a small launcher forks it, sets its
# safety limits (a runaway child, a regression, fails the test instead of eating the shared machine), and
# reports its exit code and its own ``os.wait4`` usage.
_LAUNCHER = """
import json, os, resource, sys
out, err = sys.argv[1], sys.argv[2]
pid = os.fork()
if pid == 0:
    resource.setrlimit(resource.RLIMIT_CPU, (60, 60))
    resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
    os.dup2(os.open(out, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 1)
    os.dup2(os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 2)
    os.execv(sys.executable, [sys.executable, "-m", "formation.cli", *sys.argv[3:]])
_, status, usage = os.wait4(pid, 0)
print(json.dumps([os.waitstatus_to_exitcode(status), usage.ru_maxrss, usage.ru_utime + usage.ru_stime]))
"""


def _measured_run(path: Path, tmp: Path) -> tuple[int, str, float, float]:
    """Run ``formation-run path``; return its exit code, stderr, peak RSS (MB) and CPU time (s).

    The numbers are that process's alone (``os.wait4`` in :data:`_LAUNCHER`): not the test process's, not
    other children's, not what the fork it started from had.
    """
    out, err = tmp / f"{path.name}.out", tmp / f"{path.name}.err"
    launched = subprocess.run(
        [sys.executable, "-c", _LAUNCHER, str(out), str(err), str(path), "--out", str(tmp / "out"), "--quiet"],
        capture_output=True, text=True, timeout=300,
    )
    assert launched.returncode == 0, launched.stderr
    code, peak_kb, cpu = json.loads(launched.stdout)
    return code, err.read_text(), peak_kb / 1024, cpu


@pytest.mark.parametrize("case_id, builder, limit, fragment", BOMBS, ids=[b[0] for b in BOMBS])
def test_hostile_file_fails_fast_through_the_real_command(case_id, builder, limit, fragment, tmp_path):
    trivial = _write(tmp_path, "trivial.yaml", "name: [1\n")
    base_code, base_err, base_mb, base_cpu = _measured_run(trivial, tmp_path)
    assert base_code == 2 and "YAML syntax error" in base_err, base_err
    path = builder(tmp_path)
    code, err, peak_mb, cpu = _measured_run(path, tmp_path)
    print(f"\n{case_id}: {cpu:.2f} s CPU, {peak_mb:.0f} MB peak; trivially invalid file: {base_cpu:.2f} s, {base_mb:.0f} MB")
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"formation-run: error: {path}: "), err
    assert f"{limits.__name__}.{limit}" in err and fragment in err, err
    assert peak_mb < MEMORY_LIMIT_MB
    assert cpu < base_cpu + CPU_MARGIN_S
    assert not (tmp_path / "out").exists()


def _exactly(values: int) -> str:
    """A YAML list that expands to exactly ``values`` values (itself, anchored lists of 100, scalars)."""
    copies, padding = divmod(values - 1, 100)
    inner = "[" + ", ".join(["1"] * 99) + "]"
    items = [f"&a {inner}"] + ["*a"] * (copies - 1) + ["2"] * padding
    return "[" + ", ".join(items) + "]"


def test_expanded_values_are_counted_exactly():
    """The bottom-up count is the size of what is built: the limit itself passes, one more fails."""
    document = parse_yaml(_exactly(limits.MAX_VALUES), Source("ok.yaml"))
    assert 1 + sum(1 + len(item) if isinstance(item, list) else 1 for item in document) == limits.MAX_VALUES
    with pytest.raises(ScenarioError, match=r"expanded document has more than 50000 values .* \(line 1\)$") as info:
        parse_yaml(_exactly(limits.MAX_VALUES + 1), Source("bad.yaml"))
    assert info.value.file == "bad.yaml"


def test_merge_keys_are_applied_before_counting():
    """Merging the same anchor nine times over nine levels builds 9 keys, not 9**9: accepted."""
    text = "x0: &x0 {a: 1, b: 2, c: 3, d: 4, e: 5, f: 6, g: 7, h: 8, i: 9}\n" + "".join(
        f"x{k}: &x{k} {{<<: [{', '.join([f'*x{k - 1}'] * 9)}]}}\n" for k in range(1, 10)
    )
    document = parse_yaml(text, Source("merges.yaml"))
    assert document["x9"] == document["x0"] == dict(zip("abcdefghi", range(1, 10)))


def test_merge_copies_are_bounded():
    keys = ", ".join(f"k{k}: {k}" for k in range(100))
    text = f"x0: &x0 {{{keys}}}\nx1: {{<<: [{', '.join(['*x0'] * 600)}]}}\n"
    with pytest.raises(ScenarioError, match=rf"YAML merge keys \(<<\) copy more than 50000 entries; limit 50000 \({limits.__name__}.MAX_VALUES\)"):
        parse_yaml(text, Source("merges.yaml"))


def test_nesting_depth_is_exact_and_counted_through_aliases():
    deepest = "[" * (limits.MAX_DEPTH - 1) + "1" + "]" * (limits.MAX_DEPTH - 1)  # the scalar is level 64
    assert parse_yaml(deepest, Source("ok.yaml")) is not None
    with pytest.raises(ScenarioError, match="nests deeper than 64 levels; limit 64"):
        parse_yaml("[" + deepest + "]", Source("bad.yaml"))
    # Each anchor wraps the previous one: two levels in the text, 100 once expanded.
    chain = "a0: &a0 [1]\n" + "".join(f"a{k}: &a{k} [*a{k - 1}]\n" for k in range(1, 100))
    with pytest.raises(ScenarioError, match="nests deeper than 64 levels once its YAML aliases are expanded") as info:
        parse_yaml(chain, Source("chain.yaml"))
    assert info.value.line == 64  # a63 is the first list 65 levels deep (with the top mapping)


def test_deep_block_nesting(tmp_path, capsys):
    text = "".join("  " * k + f"k{k}:\n" for k in range(200)) + "  " * 200 + "1\n"
    path = _write(tmp_path, "deep.yaml", text)
    assert main([str(path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"nests deeper than 64 levels; limit 64 ({limits.__name__}.MAX_DEPTH) (line 64)" in err


def test_too_many_aliases():
    text = "a: &a 1\nb: [" + ", ".join(["*a"] * (limits.MAX_ALIASES + 1)) + "]\n"
    with pytest.raises(ScenarioError, match=rf"more than 1000 YAML aliases \(\*name\); limit 1000 \({limits.__name__}.MAX_ALIASES\) \(line 2\)"):
        parse_yaml(text, Source("aliases.yaml"))
    assert len(parse_yaml(text.replace(", *a]", "]"), Source("ok.yaml"))["b"]) == limits.MAX_ALIASES


def test_string_length():
    assert parse_yaml(f"name: {'a' * limits.MAX_STRING_LENGTH}\n", Source("ok.yaml")) == {"name": "a" * 10_000}
    with pytest.raises(ScenarioError, match=rf"a string of 10001 characters is longer than the limit of 10000 \({limits.__name__}.MAX_STRING_LENGTH\)"):
        parse_yaml(f"name: {'a' * 10_001}\n", Source("bad.yaml"))
    with pytest.raises(ScenarioError, match="string of 10001 characters"):  # keys too
        parse_yaml(f"{'a' * 10_001}: 1\n", Source("bad.yaml"))


def test_numbers_long_and_overflowing():
    """A 100-digit integer is read (Python refuses more than 4300 digits; float() overflows past 309)."""
    assert parse_yaml(f"n: {'9' * 100}\n", Source("ok.yaml")) == {"n": int("9" * 100)}
    with pytest.raises(ScenarioError, match=r"a number of 101 characters \('9999.*'\.\.\. \(101 characters\)\) is longer than the limit of 100"):
        parse_yaml(f"n: {'9' * 101}\n", Source("bad.yaml"))
    with pytest.raises(ScenarioError, match=r"^bad.yaml: simulation.duration: the number '1.0e\+999' is too large: it overflows to infinity"):
        parse_yaml("simulation:\n  duration: 1.0e+999\n", Source("bad.yaml"))
    assert parse_yaml("x: -.inf\n", Source("ok.yaml")) == {"x": float("-inf")}  # written as infinity: the validator decides


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("10**10**10", "power out of range (|base| <= 1e+06, |exponent| <= 64"),
        ("9**999999", "power out of range"),
        ("1e6**64", "cannot be evaluated"),  # overflows the float range: caught, not inf
        ("2**0.5*" * 40 + "1", "longer than the limit of 200 characters"),
        ("(" * 100 + "1" + ")" * 100, "longer than the limit"),
        ("1e200*1e200", "does not evaluate to a finite real number"),
    ],
)
def test_expression_bombs_are_refused(text, fragment):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(_with_amplitude(text), "expr.yaml")
    assert info.value.path == "reference.amplitude"
    assert fragment in info.value.detail
    assert len(str(info.value)) < 400  # the message quotes at most 60 characters of the expression


def test_longest_expressions_still_evaluate():
    """At the length limit the evaluator's recursion (one level per operator) stays far inside the stack."""
    assert evaluate_expression("-" * (limits.MAX_EXPRESSION_LENGTH - 1) + "1") == -1.0
    assert evaluate_expression("+".join(["1"] * 100)) == 100.0
    assert evaluate_expression("9" * limits.MAX_EXPRESSION_LENGTH) == float("9" * 200)  # read as a float


def test_file_size_limit_reads_no_more_than_it_allows(tmp_path):
    just = _write(tmp_path, "just.yaml", "#" * (limits.MAX_FILE_BYTES - 1) + "\n")
    with pytest.raises(ScenarioError, match="the file is empty"):  # read and parsed: only a comment
        load_scenario(just)
    over = _write(tmp_path, "over.yaml", "#" * limits.MAX_FILE_BYTES + "\n")
    with pytest.raises(ScenarioError, match=r"scenario file is larger than 1048576 bytes.*this one has 1048577 bytes"):
        load_scenario(over)
    with pytest.raises(ScenarioError, match="document is larger than 1048576 bytes"):
        parse_scenario("#" * limits.MAX_FILE_BYTES + "é\n")  # text given directly: counted in UTF-8 bytes


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="needs /dev/zero")
def test_endless_stream_is_read_up_to_the_limit_only():
    with pytest.raises(ScenarioError, match=r"^/dev/zero: the scenario file is larger than 1048576 bytes; limit"):
        load_scenario("/dev/zero")


def test_shipped_scenarios_are_far_inside_the_limits():
    """Every limit is at least 100 times what the shipped scenarios use (7 levels of nesting: 9 times).

    7 is the format's deepest path, ``robots[k].model_error.payload.com[0]``; the depth limit
    is there to stop hostile nesting before the parser recurses, far beyond any real file.
    """
    shipped = sorted((Path(__file__).resolve().parent.parent / "scenarios").glob("*.yaml"))
    assert len(shipped) >= 5
    for path in shipped:
        text = path.read_text()
        assert len(text.encode()) * 100 < limits.MAX_FILE_BYTES
        loader = _Loader(text, Source(str(path)))
        values, levels = loader.measure(loader.get_single_node())
        assert values * 100 < limits.MAX_VALUES and levels * 9 < limits.MAX_DEPTH, path
        assert loader.aliases * 100 < limits.MAX_ALIASES, path
        load_scenario(path)  # and they load


def test_without_libyaml_the_loader_reads_the_same(monkeypatch):
    """PyYAML built without libyaml uses the pure-Python parser: same values, lines, limits and words."""
    from formation.scenario import source

    shipped = sorted((Path(__file__).resolve().parent.parent / "scenarios").glob("*.yaml"))
    texts = [path.read_text() for path in shipped] + [ALIAS_BOMB, "[" * 1000 + "]" * 1000, SYNTAX_ERROR, "a:\n\t- 1\n"]

    def outcome(text):
        where = Source("x.yaml")
        try:
            return parse_yaml(text, where), where.lines
        except ScenarioError as error:
            return str(error)

    fast = [outcome(text) for text in texts]
    monkeypatch.setattr(source, "_Loader", source._PythonLoader)
    assert [outcome(text) for text in texts] == fast
    assert "MAX_VALUES" in fast[-4] and "MAX_DEPTH" in fast[-3]
    assert "expected <block end>, but found '<block mapping start>' (line 5, column 4)" in fast[-2]
    assert "found character '\\t' that cannot start any token (line 2, column 1)" in fast[-1]
