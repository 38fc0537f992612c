"""Bad scenario files: each one exits with status 2, one message naming the key path, no traceback.

Table-driven: every case mutates a small valid scenario (or writes raw YAML),
runs ``formation-run`` on it and checks the exit status, that stderr holds no
traceback, that the message names the offending key path and says what was
expected. The cases fail at validation or while building (loading URDFs),
before anything is simulated: the output directory is never created.

Most cases call :func:`formation.cli.main` in-process (fast); a few run the
real console entry point as a subprocess.
"""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from formation.cli import main
from formation.robot import ROBOTS_DIR
from formation.scenario import ScenarioError, load_scenario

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
    ("missing-edge-gain", deleting(("edges", 1, "gain")), "edges[1].gain", "required key missing"),
    ("gain-wrong-type", setting(("edges", 1, "gain"), "strong"), "edges[1].gain", "unknown name 'strong'"),
    ("robots-not-a-list", setting(("robots",), {"name": "1"}), "robots", "expected a list of robots"),
    ("saturate-not-bool", setting(("simulation", "saturate_torques"), "maybe"), "simulation.saturate_torques", "expected true or false"),
    ("unknown-robot-in-edge", setting(("edges", 1, "j"), "4"), "edges[1].j", "unknown robot '4'"),
    ("unknown-leader", setting(("leader",), "0"), "leader", "unknown robot '0'"),
    ("urdf-missing", setting(("robots", 1, "urdf"), "no_such_arm.urdf"), "robots[1].urdf", "URDF file not found"),
    ("urdf-unparsable", mutate(_bad_urdf), "robots[1].urdf", "cannot parse URDF"),
    ("initial-q-length", setting(("robots", 2, "initial"), {"q": [0, 0, 0]}), "robots[2].initial.q", "expected 2 entries"),
    ("initial-v-type", setting(("robots", 0, "initial"), {"v": "fast"}), "robots[0].initial.v", "expected joint velocities"),
    ("constraint-kind-unknown", setting(("edges", 0, "constraint"), "joint_synch"), "edges[0].constraint.kind", "valid: 'frame_offset', 'frame_pose', 'joint_sync'"),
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
    ("floating-root", mutate(_floating), "robots[2].urdf", "fixed-base manipulators only"),
    ("offset-dimension", mutate(_offset_dimension), "edges[0].constraint.offset", "expected 3 entries (x, y, z)"),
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
    assert "scenario file not found" in capsys.readouterr().err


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
