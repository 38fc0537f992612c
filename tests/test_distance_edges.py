"""The ``distance`` edge kind, ``|p_i − p_j| = d`` between two frames, on both engines and in scenario files.

Its Jacobians and their rates are checked against finite differences with the
other kinds (tests/test_constraints.py); here: the compiled loop's trajectories
equal the reference path's to 1e-9 (regulation, instant and delayed tracking,
generated and generic dynamics), the shipped scenario ``z1_distances``
converges with every gain derived and its Lyapunov function never increases,
and a scenario's ``distance`` key (a number or ``initial``) and its errors.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import require_native_backend
from formation.constraints import FrameDistance
from formation.control import DelayedFormationTracking, FormationRegulation, FormationTracking
from formation.errors import SingularityWarning
from formation.fast import FastFormation, simulate_fast
from formation.graph import Edge, FormationGraph
from formation.paper import PLANAR_2DOF_URDF
from formation.reference import SinusoidReference
from formation.robot import Robot, placement
from formation.scenario import ScenarioError, build, load_scenario
from formation.simulation import SimulationSettings, initial_states, simulate
from test_fast_path import assert_same

SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "z1_distances.yaml"


@pytest.fixture
def native_required():
    require_native_backend()


def planar_team(edges):
    # three planar arms on rotated, offset bases: the distance is truly 3-D in the world frame
    bases = [placement(), placement(xyz=(0.1, 0.6, 0.0), rpy=(0.0, 0.0, 0.4)), placement(xyz=(0.4, -0.5, 0.1))]
    robots = [Robot.from_urdf(str(k + 1), PLANAR_2DOF_URDF, base) for k, base in enumerate(bases)]
    return FormationGraph(robots, edges, leader="1")


@pytest.mark.usefixtures("native_required")
@pytest.mark.parametrize("cls", [FormationTracking, DelayedFormationTracking])
def test_distance_edges_under_tracking_equal_the_reference(cls, rng):
    # a 1 × 2 parent-edge Jacobian (wide): its damped pseudo-inverse, its exact rate, the posture task
    graph = planar_team([
        Edge("1", "2", FrameDistance("tool", "tool", 0.7), 20.0),
        Edge("1", "3", FrameDistance("tool", "tool", 0.6), 15.0),
    ])
    controller = cls(graph, SinusoidReference.paper(), damping=2.0, lam=10.0, beta=2.0, epsilon=5.0,
                     pinv_damping=1e-3, posture_gain=2.0)
    initial = initial_states(graph, {name: rng.uniform(0.3, 1.2, 2) for name in graph.robot_names},
                             {name: rng.uniform(-0.5, 0.5, 2) for name in graph.robot_names})
    settings = SimulationSettings(duration=0.4, control_period=1e-3)
    assert FastFormation(controller).backend == "native"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SingularityWarning)
        reference = simulate(controller, settings, initial)
        fast = simulate_fast(controller, settings, initial, backend="native")
    assert reference.completed
    assert np.abs(reference.residual["1-2"]).max() > 1e-2  # the edges pull: the comparison is not of still arms
    assert_same(reference, fast)


@pytest.mark.usefixtures("native_required")
def test_distance_edges_on_a_cycle_under_regulation_equal_the_reference(rng):
    graph = planar_team([
        Edge("1", "2", FrameDistance("tool", "tool", 0.7), 20.0),
        Edge("2", "3", FrameDistance("tool", "tool", 1.1), 10.0),
        Edge("3", "1", FrameDistance("tool", "tool", 0.6), 15.0),
    ])
    controller = FormationRegulation(graph, [0.4, 0.9], damping=2.0, leader_stiffness=20.0)
    initial = initial_states(graph, {name: rng.uniform(0.3, 1.2, 2) for name in graph.robot_names})
    settings = SimulationSettings(duration=0.4, control_period=1e-3, integrator="semi_implicit_euler",
                                  integration_step=5e-4, saturate_torques=True)
    reference = simulate(controller, settings, initial)
    assert reference.completed and reference.lyapunov is not None
    assert_same(reference, simulate_fast(controller, settings, initial, backend="native"))


@pytest.fixture(scope="module")
def z1_distances():
    return build(load_scenario(SCENARIO))


@pytest.mark.usefixtures("native_required")
@pytest.mark.parametrize("dynamics", ["generated", "generic"])
def test_the_shipped_scenario_runs_compiled_equal_to_the_reference(z1_distances, dynamics, monkeypatch):
    if dynamics == "generic":
        monkeypatch.setenv("FORMATION_CODEGEN", "0")
    built = z1_distances
    settings = dataclasses.replace(built.settings, duration=0.3)
    reference = simulate(built.controller, settings, built.initial)
    fast = simulate_fast(built.controller, settings, built.initial)
    assert fast.settings["dynamics"] == dynamics
    assert_same(reference, fast)


@pytest.mark.usefixtures("native_required")
def test_the_shipped_scenario_converges_and_its_lyapunov_function_never_increases(z1_distances):
    built = z1_distances
    result = simulate_fast(built.controller, built.settings, built.initial)
    assert result.completed
    tolerance = built.scenario.outputs.convergence_tolerance
    assert result.max_leader_error(last_seconds=1.0) < tolerance
    for edge in result.edge_names:
        if edge != "left-right":  # (`distance: initial`: in formation at the start, then pulled out of it)
            assert np.abs(result.residual[edge][0]).max() > 1e-2, edge
        assert np.abs(result.residual[edge][-1000:]).max() < tolerance, edge
    V = result.lyapunov
    assert V[-1] < 1e-12 * V[0]
    # Theorem 1 (any connected graph, any constraint): V does not increase, up to the sampled loop's rounding
    assert np.diff(V).max() <= 1e-12 * V[0]
    # the grippers end at the distances asked for, the left-right one as they started
    robots, q = built.graph.robots, {name: result.q[name][-1] for name in result.robot_names}
    start = {name: built.initial[name].q for name in result.robot_names}

    def gap(i, j, at):
        return float(np.linalg.norm(robots[i].frame_position(at[i], "gripperStator") - robots[j].frame_position(at[j], "gripperStator")))

    assert gap("left", "lead", q) == pytest.approx(0.45, abs=tolerance)
    assert gap("right", "lead", q) == pytest.approx(0.45, abs=tolerance)
    assert gap("left", "right", q) == pytest.approx(gap("left", "right", start), abs=tolerance)


def scenario_text(distance: str) -> str:
    text = SCENARIO.read_text()
    return text.replace("distance: initial}", f"distance: {distance}}}")


def test_distance_initial_is_the_frames_starting_distance(z1_distances):
    built = z1_distances
    computed = built.initial_offsets["left-right"]["distance"]
    robots = built.graph.robots
    p = {name: robots[name].frame_position(built.initial[name].q, "gripperStator") for name in ("left", "right")}
    assert computed == pytest.approx(float(np.linalg.norm(p["left"] - p["right"])), abs=1e-15)
    edge = next(edge for edge in built.graph.edges if edge.name == "left-right")
    assert edge.constraint.distance == computed
    assert abs(edge.constraint.residual(robots["left"], built.initial["left"].q, robots["right"], built.initial["right"].q)[0]) < 1e-15


@pytest.mark.parametrize(
    "distance, expected",
    [
        ("0", "edges[2].constraint.distance: expected a distance in m; it must be > 0, got 0"),
        ("-0.3", "edges[2].constraint.distance: expected a distance in m; it must be > 0"),
        ("far", "edges[2].constraint.distance: expected a distance in m or 'initial'"),
        ("[0.3, 0.4]", "edges[2].constraint.distance: expected a distance in m"),
    ],
)
def test_a_bad_distance_gets_one_clear_message(tmp_path, distance, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(scenario_text(distance))
    with pytest.raises(ScenarioError) as caught:
        build(load_scenario(path))
    assert expected in str(caught.value)
    assert str(path) in str(caught.value)


def test_a_distance_edge_needs_its_distance_and_frames(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(scenario_text("initial").replace(
        "{kind: distance, frame_i: gripperStator, frame_j: gripperStator, distance: 0.45}}",
        "{kind: distance, frame_i: gripperStator, frame_j: gripperStatr}}", 1))
    with pytest.raises(ScenarioError) as caught:
        build(load_scenario(path))
    assert "edges[0].constraint" in str(caught.value) and "distance" in str(caught.value)
    path.write_text(scenario_text("initial").replace("frame_j: gripperStator, distance: 0.45}}", "frame_j: gripperStatr, distance: 0.45}}", 1))
    with pytest.raises(ScenarioError, match=r"edges\[0\]\.constraint\.frame_j.*gripperStator"):
        build(load_scenario(path))
