"""The scenario format in-process: parsing, defaults, building, the runner and the figures."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from formation import DelayedFormationTracking, FormationRegulation, FormationTracking, SinusoidReference, simulate
from formation.errors import FormationError
from formation.paper import SECTION6_GAINS, SECTION6_TREE, section6_graph
from formation.shipped import ROBOTS_DIR
from formation.output_folder import OutputFolder
from formation.runner import OutputDirectoryError, format_summary, run_scenario, summarize
from formation.scenario import (
    ScenarioError,
    SinusoidReferenceSpec,
    WaypointReferenceSpec,
    build,
    evaluate_expression,
    load_scenario,
    parse_scenario,
)
from formation.simulation import SimulationSettings, initial_states

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
ARM = ROBOTS_DIR / "planar_2dof.urdf"

MINIMAL = f"""
robots:
  - {{name: a, urdf: {ARM}}}
  - {{name: b, urdf: {ARM}, initial: {{q: [0.1, -0.1]}}}}
leader: a
edges:
  - {{i: a, j: b, gain: 10}}
controller: {{type: tracking, damping: 2, lam: 5, beta: 1, epsilon: 3}}
reference: {{kind: constant, position: 0.2}}
simulation: {{duration: 0.05, control_period: 1e-3}}
"""


def write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# -- expressions ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, value",
    [
        ("pi/4", math.pi / 4),
        ("-pi/3", -math.pi / 3),
        ("30*deg", math.pi / 6),
        ("2*pi*0.5", math.pi),
        ("sqrt(2)/2", math.sqrt(2) / 2),
        ("1e-3", 1e-3),
        ("(1 + 2) ** 2", 9.0),
        ("tau", 2 * math.pi),
    ],
)
def test_expressions(text, value):
    assert evaluate_expression(text) == pytest.approx(value, rel=1e-15)


@pytest.mark.parametrize("text", ["__import__('os')", "x", "1/0", "10**1000", "pi/", "[1]", "'a'", "sqrt(-1)", "True"])
def test_expressions_reject_everything_else(text):
    with pytest.raises(ValueError):
        evaluate_expression(text)


# -- the shipped paper scenario is Section VI ----------------------------------------------


def test_paper_yaml_is_section6():
    scenario = load_scenario(SCENARIOS / "paper.yaml")
    assert [r.name for r in scenario.robots] == ["1", "2", "3", "4", "5"]
    assert all(r.urdf == ARM.resolve() for r in scenario.robots)
    assert [r.xyz for r in scenario.robots] == [(0.0, 0.5 * k, 0.0) for k in range(5)]
    assert all(r.q0 == (0.0, 0.0) and r.v0 == (0.0, 0.0) for r in scenario.robots)
    assert scenario.leader == "1"
    assert [(e.i, e.j) for e in scenario.edges] == list(SECTION6_TREE)
    assert all(e.constraint.kind == "joint_sync" and e.gain == SECTION6_GAINS["edge_gain"] for e in scenario.edges)
    c = scenario.controller
    assert (c.type, c.propagation) == ("tracking", "delayed")
    assert (c.damping, c.lam, c.beta, c.epsilon) == tuple(SECTION6_GAINS[k] for k in ("damping", "lam", "beta", "epsilon"))
    assert isinstance(scenario.reference, SinusoidReferenceSpec)
    assert scenario.reference.offset == pytest.approx(math.pi / 4)
    assert scenario.reference.amplitude == pytest.approx(math.pi / 3)
    assert scenario.reference.frequency == 0.5
    s = scenario.simulation
    assert (s.duration, s.control_period, s.integration_step, s.integrator, s.saturate_torques) == (10, 1e-3, 1e-3, "rk4", True)


def test_paper_yaml_builds_the_same_run_as_the_paper_module():
    """The YAML and formation.paper describe one setup: 200 samples agree bit for bit."""
    scenario = load_scenario(SCENARIOS / "paper.yaml").with_duration(0.2)
    built = build(scenario)
    assert isinstance(built.controller, DelayedFormationTracking)
    from_yaml = simulate(built.controller, built.settings, built.initial)

    graph = section6_graph()
    gains = SECTION6_GAINS
    controller = DelayedFormationTracking(
        graph, SinusoidReference.paper(), damping=gains["damping"], lam=gains["lam"], beta=gains["beta"], epsilon=gains["epsilon"]
    )
    settings = SimulationSettings(duration=0.2, control_period=1e-3, integration_step=1e-3, saturate_torques=True)
    in_code = simulate(controller, settings, initial_states(graph))
    assert from_yaml.edge_names == in_code.edge_names
    for name in from_yaml.robot_names:
        assert np.array_equal(from_yaml.q[name], in_code.q[name])
        assert np.array_equal(from_yaml.u[name], in_code.u[name])


@pytest.mark.parametrize(
    "file, controller_class",
    [
        ("paper.yaml", DelayedFormationTracking),
        ("paper_instant.yaml", FormationTracking),
        ("regulation.yaml", FormationRegulation),
        ("waypoints.yaml", DelayedFormationTracking),
        ("frame_offset.yaml", DelayedFormationTracking),
    ],
)
def test_shipped_scenarios_build(file, controller_class):
    built = build(load_scenario(SCENARIOS / file))
    assert type(built.controller) is controller_class
    assert built.graph.leader == built.scenario.leader


def test_regulation_scenario_has_a_cycle_and_starts_out_of_formation():
    scenario = load_scenario(SCENARIOS / "regulation.yaml")
    assert len(scenario.edges) >= len(scenario.robots) >= 4  # a connected graph with a cycle
    built = build(scenario)
    assert not built.graph.is_tree
    assert len({tuple(state.q) for state in built.initial.values()}) == len(scenario.robots)
    assert scenario.controller.damping == 3 and scenario.controller.leader_stiffness == 20


def test_paper_instant_starts_out_of_formation():
    built = build(load_scenario(SCENARIOS / "paper_instant.yaml"))
    assert len({tuple(state.q) for state in built.initial.values()}) == 5


# -- defaults and features -----------------------------------------------------------------


def test_defaults(tmp_path):
    scenario = load_scenario(write(tmp_path, MINIMAL, "my-run.yaml"))
    assert scenario.name == "my_run"  # from the file name
    assert scenario.description == ""
    assert scenario.controller.propagation == "delayed"
    assert scenario.controller.pinv_damping == 0.0
    assert scenario.edges[0].constraint.kind == "joint_sync"
    assert scenario.edges[0].constraint.parameters == {"offset": 0.0}
    assert scenario.robots[0].xyz == (0, 0, 0) and scenario.robots[0].q0 is None
    sim = scenario.simulation
    assert sim.control_period == 1e-3  # "1e-3" is a string to YAML 1.1; read as a number
    assert (sim.integration_step, sim.integrator, sim.saturate_torques, sim.state_limit, sim.record_every) == (None, "rk4", False, 1e3, 1)
    out = scenario.outputs
    assert (out.convergence_tolerance, out.final_window, out.figures, out.dpi) == (1e-2, 1.0, True, 120)
    built = build(scenario)
    assert built.settings.step == 1e-3
    assert np.array_equal(built.initial["a"].q, [0, 0]) and np.array_equal(built.initial["b"].q, [0.1, -0.1])
    assert np.allclose(built.reference.sample(3.0).position, [0.2, 0.2])


def test_per_robot_overrides_and_gain_forms(tmp_path):
    text = MINIMAL.replace(
        "{name: b, urdf: " + str(ARM) + ", initial: {q: [0.1, -0.1]}}",
        "{name: b, urdf: " + str(ARM) + ", gains: {damping: [[3, 1], [1, 3]], beta: 2, epsilon: 7}}",
    ).replace("gain: 10", "gain: [10, 12]")
    built = build(parse_scenario(text, tmp_path / "s.yaml"))
    c = built.controller
    assert np.allclose(c.damping["a"], 2 * np.eye(2))
    assert np.allclose(c.damping["b"], [[3, 1], [1, 3]])
    assert c.beta == {"a": 1.0, "b": 2.0}
    assert c.epsilon["b"] == 7.0
    assert np.allclose(built.graph.edge_gain(0), np.diag([10, 12]))


def test_merge_keys_extension_keys_and_relative_urdf(tmp_path, monkeypatch):
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "arm.urdf").write_bytes(ARM.read_bytes())
    text = """
x-arm: &arm {urdf: models/arm.urdf, initial: {q: [0.3, 0.2]}}
x-anything: [1, 2, 3]
robots:
  - {<<: *arm, name: "1"}
  - {<<: *arm, name: "2", initial: {q: [0, 0]}}
leader: "1"
edges: [{i: "1", j: "2", gain: 5, constraint: {kind: joint_sync, offset: [0.1, -0.2]}}]
controller: {type: regulation, damping: 3, leader_stiffness: 20}
reference: {kind: constant, position: [pi/4, 0]}
simulation: {duration: 0.01, control_period: 0.001, state_limit: null}
"""
    path = write(tmp_path, text)
    monkeypatch.chdir(ROOT)  # URDF paths are relative to the scenario file, not the cwd
    scenario = load_scenario(path)
    assert scenario.robots[0].urdf == (tmp_path / "models" / "arm.urdf").resolve()
    assert scenario.robots[0].q0 == (0.3, 0.2) and scenario.robots[1].q0 == (0.0, 0.0)
    assert scenario.simulation.state_limit is None
    built = build(scenario)
    assert np.allclose(built.graph.edges[0].constraint.offset, [0.1, -0.2])
    assert built.settings.state_limit is None


def test_waypoints_and_frame_offset(tmp_path):
    waypoints = load_scenario(SCENARIOS / "waypoints.yaml")
    assert isinstance(waypoints.reference, WaypointReferenceSpec)
    assert waypoints.reference.times == (0, 2, 4, 6)
    built = build(waypoints)
    assert np.allclose(built.reference.sample(2.0).position, [math.pi / 3, -math.pi / 4])
    frames = build(load_scenario(SCENARIOS / "frame_offset.yaml"))
    constraint = frames.graph.edges[0].constraint
    assert (constraint.kind, constraint.frame_i, constraint.axes) == ("frame_offset", "tool", "xz")
    assert np.allclose(constraint.offset, [0, 0.05])
    assert frames.edge_units() == {"1-2": "m", "2-3": "m"}
    assert frames.edge_row_labels() == {"1-2": ["x", "z"], "2-3": ["x", "z"]}


def test_regulation_accepts_cycles_tracking_does_not(tmp_path):
    three = MINIMAL.replace(
        "  - {name: b,", f"  - {{name: c, urdf: {ARM}}}\n  - {{name: b,"
    ).replace("  - {i: a, j: b, gain: 10}", "  - {i: a, j: b, gain: 10}\n  - {i: b, j: c, gain: 10}\n  - {i: c, j: a, gain: 10}")
    with pytest.raises(ScenarioError, match=r"edges\[2\]: edge c-a closes a cycle"):
        parse_scenario(three, tmp_path / "s.yaml")
    regulation = three.replace(
        "{type: tracking, damping: 2, lam: 5, beta: 1, epsilon: 3}", "{type: regulation, damping: 2, leader_stiffness: 5}"
    )
    built = build(parse_scenario(regulation, tmp_path / "s.yaml"))
    assert isinstance(built.controller, FormationRegulation) and not built.graph.is_tree


def test_scenario_error_is_a_formation_error_with_parts(tmp_path):
    path = write(tmp_path, MINIMAL.replace("gain: 10", "gain: 0"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    error = info.value
    assert isinstance(error, FormationError)
    assert (error.file, error.path) == (str(path), "edges[0].gain")
    assert error.line == next(k for k, line in enumerate(MINIMAL.splitlines(), 1) if "gain: 10" in line)
    assert str(error) == f"{path}: edges[0].gain: {error.detail} (line {error.line})"


def test_with_duration_and_to_dict(tmp_path):
    scenario = load_scenario(write(tmp_path, MINIMAL))
    shorter = scenario.with_duration("0.02")
    assert shorter.simulation.duration == 0.02 and scenario.simulation.duration == 0.05
    with pytest.raises(ScenarioError, match="--duration: must be at least the control period"):
        scenario.with_duration(1e-4)
    data = json.loads(json.dumps(scenario.to_dict()))
    assert data["robots"][0]["urdf"] == str(ARM.resolve())
    assert data["simulation"]["duration"] == 0.05


# -- the runner ----------------------------------------------------------------------------


def test_run_scenario_in_process(tmp_path):
    calls = []
    outcome = run_scenario(
        write(tmp_path, MINIMAL),
        tmp_path / "out",
        figures=False,
        observers=[lambda k, t, states, torques: calls.append(k)],
    )
    assert outcome.status == "completed"
    assert calls == list(range(51))
    assert set(outcome.paths) == {"result", "summary", "scenario"}
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["result.npz", "scenario.yaml", "summary.json"]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary == json.loads(json.dumps(outcome.summary))
    table = format_summary(summary, outcome.out_dir)
    assert "edge a-b" in table and "leader a" in table and str(outcome.out_dir) in table


def test_converged_follows_the_tolerance(tmp_path):
    scenario = load_scenario(write(tmp_path, MINIMAL))
    built = build(scenario)
    result = simulate(built.controller, built.settings, built.initial)
    error = max(result.max_leader_error(1.0), result.max_formation_error(None, 1.0))
    loose = replace(built, scenario=replace(scenario, outputs=replace(scenario.outputs, convergence_tolerance=2 * error)))
    tight = replace(built, scenario=replace(scenario, outputs=replace(scenario.outputs, convergence_tolerance=error / 2)))
    assert summarize(loose, result, 0.1)["converged"] is True
    assert summarize(tight, result, 0.1)["converged"] is False
    result.status = "interrupted"
    assert summarize(loose, result, 0.1)["converged"] is False


def test_output_directory_rules(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    claimed = OutputFolder.claim(empty)
    assert claimed.path == empty
    claimed.finish()
    deeper = OutputFolder.claim(tmp_path / "new" / "deeper")
    assert deeper.path.is_dir()
    deeper.finish()
    (empty / "x").write_text("")
    with pytest.raises(OutputDirectoryError, match="not empty"):
        OutputFolder.claim(empty)
    with pytest.raises(OutputDirectoryError, match="not a directory"):
        OutputFolder.claim(empty / "x")
    assert issubclass(OutputDirectoryError, FormationError)


def test_figures_survive_a_diverged_result(tmp_path):
    from formation.viz import write_figures

    scenario = load_scenario(write(tmp_path, MINIMAL))
    built = build(scenario)
    result = simulate(built.controller, built.settings, built.initial)
    result.q["b"][-3:] = np.nan
    result.residual["a-b"][-2:] = np.inf
    result.status = "diverged"
    for figure_format, magic in (("svg", b"<?xml"), ("png", b"\x89PNG\r\n\x1a\n")):
        paths = write_figures(result, tmp_path, figure_format=figure_format, units=built.edge_units(), row_labels=built.edge_row_labels())
        assert set(paths) == {"leader_error", "formation_errors", "joints"}
        for path in paths.values():
            assert path.suffix == f".{figure_format}" and path.read_bytes().startswith(magic)


def test_import_boundaries():
    """The core imports neither YAML nor matplotlib; the edge imports matplotlib only to draw; no meshcat."""
    code = (
        "import sys, formation; core = {m for m in ('yaml', 'matplotlib', 'meshcat') if m in sys.modules}; "
        "import formation.scenario, formation.runner, formation.cli, formation.viz; "
        "edge = {m for m in ('matplotlib', 'meshcat') if m in sys.modules}; print(sorted(core), sorted(edge))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[] []"


@pytest.mark.parametrize("name", ["paper", "ur5_pandas", "z1_distances", "kinova_pair"])
def test_a_build_parses_each_urdf_once_and_gives_each_robot_its_own_model(monkeypatch, name):
    """Robots of one URDF (with the same locked joints and root joint) share one parse; each is still its own
    Robot, equal to the one a parse of its own gives: its own model copy (its gravity by its base placement)
    and data."""
    import pinocchio as pin

    from formation.robot import Robot
    from formation.scenario import build, load_scenario

    scenario = load_scenario(SCENARIOS / f"{name}.yaml")
    apart = build(scenario, precheck=False, load_robot=lambda *args, **kwargs: Robot.from_urdf(*args, **kwargs))
    calls = []
    parse = pin.buildModelFromUrdf
    monkeypatch.setattr(pin, "buildModelFromUrdf", lambda *args: calls.append(args[0]) or parse(*args))
    shared = build(scenario, precheck=False)
    robots = shared.controller.graph.robots
    assert len(calls) == len(set(calls)) == len({str(spec.urdf) for spec in scenario.robots})  # (no file twice)
    for name_, own in apart.controller.graph.robots.items():
        robot = robots[name_]
        assert robot.model == own.model and robot.model is not own.model
        np.testing.assert_array_equal(robot.model.gravity.linear, own.model.gravity.linear)
        assert sum(other.data is robot.data or other.model is robot.model for other in robots.values()) == 1
