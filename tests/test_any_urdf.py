"""Heterogeneous teams of example-robot-data arms with task-space constraints."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

import pinocchio as pin

from formation import (
    DelayedFormationTracking,
    Edge,
    FormationGraph,
    FormationRegulation,
    FormationTracking,
    FramePositionOffset,
    Robot,
    RobotState,
    SimulationSettings,
    SinusoidReference,
    control_step,
    initial_states,
    placement,
    simulate,
)
from formation.constraints import FramePoseOffset
from formation.control.base import local_view
from formation.errors import SingularityWarning
from formation.example_robots import example_robot_by_name
from formation.paper import PLANAR_2DOF_URDF
from formation.scenario import build, load_scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
FINGERS = {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}


def _ur5_and_pandas():
    """A UR5 and two 7-DOF Pandas on a cycle of end-effector offsets (not a tree)."""
    robots = [
        Robot.from_urdf("ur5", example_robot_by_name("ur5"), placement((0, 0, 0))),
        Robot.from_urdf("panda_a", example_robot_by_name("panda"), placement((1.0, 0.6, 0), (0, 0, np.pi)), locked_joints=FINGERS),
        Robot.from_urdf("panda_b", example_robot_by_name("panda"), placement((1.0, -0.6, 0), (0, 0, np.pi)), locked_joints=FINGERS),
    ]
    edges = [
        Edge("ur5", "panda_a", FramePositionOffset("tool0", "panda_hand_tcp", (0.0, -0.3, 0.0)), 200.0),
        Edge("panda_a", "panda_b", FramePositionOffset("panda_hand_tcp", "panda_hand_tcp", (0.0, 0.6, 0.0)), 200.0),
        Edge("panda_b", "ur5", FramePositionOffset("panda_hand_tcp", "tool0", (0.0, -0.3, 0.0)), 200.0),
    ]
    return FormationGraph(robots, edges, "ur5")


def test_theorem1_on_6_and_7_dof_arms_with_task_space_constraints():
    graph = _ur5_and_pandas()
    assert not graph.is_tree and {r.n for r in graph.robots.values()} == {6, 7}
    controller = FormationRegulation(graph, [0.3, -1.0, 1.3, -1.8, -1.57, 0.0], damping=2.0, leader_stiffness=20.0)
    q0 = {"ur5": [0, -1.2, 1.5, -1.8, -1.57, 0], "panda_a": [0, -0.5, 0, -2.2, 0, 1.8, 0.8], "panda_b": [0.2, -0.3, 0, -2.0, 0, 1.9, 0.8]}
    v0 = {"ur5": [0.2, 0, 0, 0, 0, 0], "panda_a": [0, 0.1, 0, 0, 0, 0, 0]}

    def run(step):
        settings = SimulationSettings(duration=4.0, control_period=1e-3, integration_step=step)
        return simulate(controller, settings, initial_states(graph, q0, v0))

    result, finer = run(None), run(0.5e-3)
    V = result.lyapunov
    assert result.max_formation_error() > 0.1  # starts far from the formation (m)
    integration_error = float(np.max(np.abs(V - finer.lyapunov)))
    assert float(np.max(np.diff(V))) <= integration_error
    assert V[-1] < 1e-3 * V[0]


def test_heterogeneous_scenario_converges():
    built = build(load_scenario(SCENARIOS / "ur5_pandas.yaml"))
    assert {r.n for r in built.robots} == {6, 7}
    result = simulate(built.controller, built.settings, built.initial)
    assert result.completed
    assert result.max_formation_error() > 0.3  # the Pandas start 0.36 m out of formation
    # Measured at 1 ms: 2.0e-5 and 2.6e-5 m over the final second; Theorem 3's c·Δt bound.
    assert result.max_formation_error(last_seconds=4.0) < 1e-4
    assert result.max_leader_error(last_seconds=4.0) < 1e-3


def _redundant_planar_tree(posture_gain: float, pinv_damping: float = 0.0):
    """Planar arms holding only the tool's height: 1 constraint row, 2 joints (redundant)."""
    arms = [Robot.from_urdf(str(k + 1), PLANAR_2DOF_URDF, placement((0.0, 0.5 * k, 0.0))) for k in range(3)]
    edges = [
        Edge("1", "2", FramePositionOffset("tool", "tool", (0.0, 0.0, 0.05), axes="z"), 20.0),
        Edge("2", "3", FramePositionOffset("tool", "tool", (0.0, 0.0, -0.05), axes="z"), 20.0),
    ]
    graph = FormationGraph(arms, edges, "1")
    postures = {"2": [0.2, 1.0], "3": [-0.3, 1.4]}
    return graph, FormationTracking(
        graph, SinusoidReference.paper(), damping=2.0, lam=10.0, beta=2.0, epsilon=5.0,
        posture_gain=posture_gain, postures=postures, pinv_damping=pinv_damping,
    )


def _nominal(graph, controller, states, t):
    out, messages = {}, {}
    for name in graph.order:
        parent = graph.parent(name)
        view = local_view(graph, name, states, t, parent=parent, message=messages.get(parent),
                          reference=controller.reference.sample(t) if parent is None else None)
        out[name] = controller.nominal_reference(view)
        messages[name] = out[name].message
    return out


def _states(t):
    return {
        name: RobotState(
            np.array([0.4 + 0.3 * np.sin(1.3 * t + k), 1.0 + 0.4 * np.cos(0.9 * t + k)]),
            np.array([0.39 * np.cos(1.3 * t + k), -0.36 * np.sin(0.9 * t + k)]),
        )
        for k, name in enumerate(("1", "2", "3"))
    }


def test_posture_task_acts_in_the_null_space_and_is_differentiated_exactly():
    graph, with_posture = _redundant_planar_tree(posture_gain=3.0)
    _, without = _redundant_planar_tree(posture_gain=0.0)
    t = 0.7
    a, b = _nominal(graph, with_posture, _states(t), t), _nominal(graph, without, _states(t), t)
    for name in ("2", "3"):
        incidence = graph.parent_incidence(name)
        edge = graph.edges[incidence.edge]
        robots = graph.edge_robots(incidence.edge)
        s = _states(t)
        jacobian = edge.constraint.jacobians(robots[0], s[edge.i].q, robots[1], s[edge.j].q)[incidence.side]
        added = a[name].velocity - b[name].velocity
        assert np.linalg.norm(added) > 1e-3  # the task does something ...
        assert np.max(np.abs(jacobian @ added)) < 1e-12  # ... that does not move the constraint
    # q̈_r is still the exact derivative of q̇_r with the posture task on.
    dt = 1e-5
    ahead = _nominal(graph, with_posture, _states(t + dt), t + dt)
    behind = _nominal(graph, with_posture, _states(t - dt), t - dt)
    for name in graph.robot_names:
        derivative = (ahead[name].velocity - behind[name].velocity) / (2 * dt)
        np.testing.assert_allclose(a[name].acceleration, derivative, atol=1e-6 * max(1.0, np.abs(derivative).max()))


def test_singularity_warns_and_damping_bounds_the_torque():
    # Two planar arms holding their tools' x-z offset; the follower stretched (q2 = 0) is singular.
    arms = [Robot.from_urdf(str(k + 1), PLANAR_2DOF_URDF, placement((0.0, 0.5 * k, 0.0))) for k in range(2)]
    graph = FormationGraph(arms, [Edge("1", "2", FramePositionOffset("tool", "tool", (0.0, 0.0, 0.0), axes="xz"), 20.0)], "1")
    states = {"1": RobotState(np.array([0.3, 0.5]), np.zeros(2)), "2": RobotState(np.array([0.2, 1e-4]), np.zeros(2))}

    def torque(mu):
        controller = FormationTracking(graph, SinusoidReference.paper(), damping=2.0, lam=10.0, beta=2.0,
                                       epsilon=5.0, pinv_damping=mu)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            torques, _ = control_step(controller, states, 0.0)
        return torques["2"], [w for w in caught if issubclass(w.category, SingularityWarning)]

    undamped, warned = torque(0.0)
    damped, warned_damped = torque(0.05)
    assert len(warned) == 1 and "set pinv_damping > 0" in str(warned[0].message)
    assert len(warned_damped) == 1 and "keeps its torques bounded" in str(warned_damped[0].message)
    assert np.max(np.abs(undamped)) > 1e3  # near the singularity the exact inverse blows up ...
    assert np.max(np.abs(damped)) < 1e2  # ... the damped one does not


def test_relative_pose_tracking_converges():
    """Two UR5s: the follower's tool0 keeps a full SE(3) pose relative to the leader's tool0."""
    leader = Robot.from_urdf("a", example_robot_by_name("ur5"), placement((0, 0, 0)))
    follower = Robot.from_urdf("b", example_robot_by_name("ur5"), placement((0.0, 0.5, 0)))
    q_a = np.array([0, -1.2, 1.5, -1.9, -1.57, 0])
    q_b = q_a + np.array([0.1, -0.1, 0.1, 0.1, -0.1, 0.2])
    relative = leader.frame_placement(q_a, "tool0").inverse() * follower.frame_placement(q_a, "tool0")
    constraint = FramePoseOffset("tool0", "tool0", relative.translation, pin.rpy.matrixToRpy(relative.rotation))
    graph = FormationGraph([leader, follower], [Edge("b", "a", constraint, 200.0)], "a")
    damping = 10 * np.diag(leader.mass_matrix(q_a))
    reference = SinusoidReference(offset=q_a, amplitude=[0.3, 0.15, 0.2, 0, 0, 0], frequency=0.25, size=6)
    controller = DelayedFormationTracking(
        graph, reference, damping=damping, lam=5.0, beta=1.0, epsilon=5.0, pinv_damping=1e-3
    )
    settings = SimulationSettings(duration=8.0, control_period=1e-3, saturate_torques=True)
    result = simulate(controller, settings, initial_states(graph, {"a": q_a, "b": q_b}))
    assert result.max_formation_error() > 0.1  # m and rad: starts out of formation
    # measured: 4.7e-5 over the last 3 s
    assert result.max_formation_error(last_seconds=3.0) < 5e-4
    assert result.max_leader_error(last_seconds=3.0) < 1e-3


def test_an_arm_alias_is_the_file_the_name_table_gives_it():
    """example_robot_by_name takes an alias without listing the package; the list agrees with it."""
    from formation.example_robots import ARM_ALIASES, example_robot_names, example_robot_urdf

    names = example_robot_names()
    for alias in ARM_ALIASES:
        if alias in names:
            assert example_robot_by_name(alias) == example_robot_urdf(names[alias]) == example_robot_urdf(ARM_ALIASES[alias])
    assert "ur5" in names and "panda" in names
