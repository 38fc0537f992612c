"""The three laws on moving robots: the identities their theorems rest on, exact derivatives, locality.

Teams of holonomic bases, free flyers, a mobile manipulator and a fixed arm. Checked:
regulation's ``V̇ = −Σ q̇ᵀ B q̇`` along the continuous closed loop on a graph with a
cycle (central difference of V, the state moving by ``q ⊕ ε v``, ``v + ε v̇``); the
leader's propagated velocity on the group making its pose error decay exactly as
``e^{−λt}``; ``q̈_r`` and ``q̈_p`` the time derivatives of ``q̇_r`` and ``q̇_p`` along a smooth
motion on the manifold (posture task and damped pseudo-inverse on); a torque that does
not change, bit for bit, when a non-neighbour moves; sensing noise as a tangent vector.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from formation.constraints import FramePoseOffset, FramePositionOffset, JointSynchronization
from formation.control import (
    DelayedFormationTracking,
    FormationRegulation,
    FormationTracking,
    ReferenceMessage,
    RobotState,
    local_view,
)
from formation.errors import ImperfectionError
from formation.graph import Edge, FormationGraph
from formation.imperfections import Imperfections, SensorModel, Sensing
from formation.paper import PLANAR_2DOF_URDF
from formation.robot import Robot, placement
from formation.simulation import control_step
from moving_teams import TwistReference, base, flyer, mobile_arm, random_state

EPS = 1e-6


def cycle_team() -> FormationGraph:
    """Two free flyers, two bases and a mobile manipulator; a cycle f1-f2-b1-b2-f1 and the manipulator on b2."""
    robots = [flyer("f1"), flyer("f2", placement((0, 1, 0))), base("b1"), base("b2", placement((1, 0, 0))), mobile_arm("m")]
    edges = [
        Edge("f1", "f2", FramePoseOffset("body", "body", (0.0, -1.0, 0.0), (0.0, 0.0, 0.3)), 30.0),
        Edge("f2", "b1", FramePositionOffset("nose", "top", (0.2, 0.5, 1.0)), 30.0),
        Edge("b1", "b2", JointSynchronization([-1.0, 0.2, 0.4]), 30.0),
        Edge("b2", "f1", FramePositionOffset("front", "body", (0.1, -0.4, -1.0)), 30.0),
        Edge("m", "b2", FramePositionOffset("tool", "front", (0.5, 0.0, 0.2)), 30.0),
    ]
    return FormationGraph(robots, edges, leader="f1")


def tree_team() -> FormationGraph:
    """A tree: base b1 leads; a base, a free flyer, a mobile manipulator (redundant: 3 rows, 5 joints) and a fixed arm."""
    robots = [base("b1"), base("b2", placement((0, 1, 0))), flyer("f"), mobile_arm("m"), Robot.from_urdf("arm", PLANAR_2DOF_URDF, placement((2, 0, 0)))]
    edges = [
        Edge("b2", "b1", JointSynchronization([-0.8, 0.6, 0.2]), 20.0),
        Edge("f", "b1", FramePoseOffset("body", "top", (0.0, 0.0, 1.0), (0.1, 0.0, 0.2)), 20.0),
        Edge("m", "b2", FramePositionOffset("tool", "front", (0.4, 0.1, 0.3)), 20.0),
        Edge("arm", "f", FramePositionOffset("tool", "nose", (0.2, 0.0, -0.6), axes="xz"), 20.0),
    ]
    return FormationGraph(robots, edges, leader="b1")


def states_of(graph, rng, speed=1.0):
    out = {}
    for name, robot in graph.robots.items():
        q, v = random_state(robot, rng, speed)
        out[name] = RobotState(q, v)
    return out


def damping_of(graph):
    return {name: np.diag(np.linspace(2.0, 5.0, robot.n)) for name, robot in graph.robots.items()}


def test_regulation_lyapunov_rate_is_minus_the_damping_on_a_cycle_of_moving_robots(rng):
    graph = cycle_team()
    assert not graph.is_tree
    leader = graph.robots["f1"]
    goal = leader.configuration_from(root_xyz=(0.5, -0.3, 1.2), root_rpy=(0.4, -0.2, 0.9))
    stiffness = np.diag([20.0, 25.0, 30.0, 6.0, 8.0, 10.0])  # a matrix A_L: the law's D_Lᵀ makes it exact
    controller = FormationRegulation(graph, goal, damping=damping_of(graph), leader_stiffness=stiffness)
    for _ in range(3):
        states = states_of(graph, rng)
        torques, _ = control_step(controller, states, 0.0)
        accelerations = {name: graph.robots[name].forward_dynamics(s.q, s.v, torques[name]) for name, s in states.items()}

        def moved(epsilon):
            return {
                name: RobotState(graph.robots[name].integrate(s.q, epsilon * s.v), s.v + epsilon * accelerations[name])
                for name, s in states.items()
            }

        rate = (controller.lyapunov(moved(EPS), 0.0) - controller.lyapunov(moved(-EPS), 0.0)) / (2 * EPS)
        expected = -sum(s.v @ controller.damping[name] @ s.v for name, s in states.items())
        assert expected < -1.0
        np.testing.assert_allclose(rate, expected, rtol=1e-6)


@pytest.mark.parametrize("make", [flyer, base, mobile_arm], ids=["flyer", "base", "mobile_arm"])
def test_the_leader_s_propagated_velocity_makes_its_error_decay_exactly(make, rng):
    robot = make("L")
    graph = FormationGraph([robot], [], leader="L")
    q0, twist = random_state(robot, rng)
    reference = TwistReference(robot, q0, twist)
    controller = FormationTracking(graph, reference, damping=3.0, lam=2.5, beta=0.1, epsilon=1.0)
    for _ in range(3):
        q, v = random_state(robot, rng)
        q = robot.integrate(reference.sample(0.7).position, 0.4 * rng.normal(size=robot.n))  # within a half turn
        view = local_view(graph, "L", {"L": RobotState(q, v)}, 0.7, reference=reference.sample(0.7))
        velocity_p = controller.nominal_reference(view).message.propagated_velocity

        def error(epsilon):
            return robot.difference(reference.sample(0.7 + epsilon).position, robot.integrate(q, epsilon * velocity_p))

        np.testing.assert_allclose((error(EPS) - error(-EPS)) / (2 * EPS), -2.5 * error(0.0), atol=1e-7)


def _trajectory(graph, rng):
    """Smooth motions ``q(t) = q₀ ⊕ (t w + ½ t² b)`` with their body velocities ``v(t)`` (Pinocchio's dIntegrate)."""
    pieces = {}
    for name, robot in graph.robots.items():
        q0, w = random_state(robot, rng, 0.6)
        pieces[name] = (robot, q0, w, 0.3 * rng.normal(size=robot.n))

    def at(t):
        out = {}
        for name, (robot, q0, w, b) in pieces.items():
            xi, xi_dot = t * w + 0.5 * t * t * b, w + t * b
            jacobian = pin.dIntegrate(robot.model, robot.configuration(q0), xi, pin.ArgumentPosition.ARG1)
            out[name] = RobotState(robot.integrate(q0, xi), jacobian @ xi_dot)
        return out

    return at


@pytest.mark.parametrize("delayed", [False, True], ids=["instant", "delayed"])
def test_nominal_acceleration_is_the_derivative_of_the_nominal_velocity(delayed, rng):
    graph = tree_team()
    leader = graph.robots["b1"]
    reference = TwistReference(leader, leader.configuration_from(root_xyz=(0.2, 0.1, 0.0), root_rpy=(0, 0, 0.3)), np.array([0.4, -0.2, 0.5]))
    kind = DelayedFormationTracking if delayed else FormationTracking
    controller = kind(graph, reference, damping=damping_of(graph), lam=2.0, beta=0.3, epsilon=0.8, pinv_damping=0.05, posture_gain=1.5)
    motion = _trajectory(graph, rng)

    def nominal(t):
        states = motion(t)
        out, messages = {}, {}
        for name in graph.order:
            parent = graph.parent(name)
            view = local_view(graph, name, states, t, parent=parent, message=messages.get(parent),
                              reference=reference.sample(t) if parent is None else None)
            out[name] = controller.nominal_reference(view)
            messages[name] = out[name].message
        return out

    t, dt = 0.5, 1e-5
    now, ahead, behind = nominal(t), nominal(t + dt), nominal(t - dt)
    for name in graph.robot_names:
        derivative = (ahead[name].velocity - behind[name].velocity) / (2 * dt)
        np.testing.assert_allclose(now[name].acceleration, derivative, atol=1e-6 * max(1.0, np.abs(derivative).max()), rtol=0, err_msg=name)
        d_message = (ahead[name].message.propagated_velocity - behind[name].message.propagated_velocity) / (2 * dt)
        np.testing.assert_allclose(now[name].message.propagated_acceleration, d_message, atol=1e-6 * max(1.0, np.abs(d_message).max()), rtol=0)


def _perturbed(graph, states, name, rng):
    robot, state = graph.robots[name], states[name]
    return {**states, name: RobotState(robot.integrate(state.q, rng.normal(size=robot.n)), state.v + rng.normal(size=robot.n))}


@pytest.mark.parametrize("kind", ["regulation", "instant", "delayed"])
def test_locality_with_moving_robots(kind, rng):
    graph = tree_team()
    leader = graph.robots["b1"]
    if kind == "regulation":
        controller = FormationRegulation(graph, leader.configuration_from(root_xyz=(1, 1, 0)), damping=3.0, leader_stiffness=20.0)
    else:
        reference = TwistReference(leader, leader.neutral(), np.array([0.4, -0.2, 0.5]))
        law = FormationTracking if kind == "instant" else DelayedFormationTracking
        controller = law(graph, reference, damping=3.0, lam=2.0, beta=0.3, epsilon=0.8, pinv_damping=0.01, posture_gain=1.0)
    states = states_of(graph, rng)
    previous = {name: ReferenceMessage(rng.normal(size=r.n), rng.normal(size=r.n)) for name, r in graph.robots.items()}
    reference_torques, _ = control_step(controller, states, 0.4, previous)
    for robot in graph.robot_names:
        neighbours = set(graph.neighbours(robot))
        ancestors = set(graph.ancestors(robot)) if kind == "instant" else set()
        for other in graph.robot_names:
            if other == robot:
                continue
            torques, _ = control_step(controller, _perturbed(graph, states, other, rng), 0.4, previous)
            if other in neighbours or other in ancestors:
                assert not np.array_equal(torques[robot], reference_torques[robot]), (robot, other)
            else:
                np.testing.assert_array_equal(torques[robot], reference_torques[robot], err_msg=f"{robot} <- {other}")
    if kind == "delayed":  # the arm depends on its parent f's reference only through last sample's message
        changed = {**previous, "f": replace(previous["f"], propagated_velocity=previous["f"].propagated_velocity + 1.0)}
        assert not np.array_equal(control_step(controller, states, 0.4, changed)[0]["arm"], reference_torques["arm"])


def test_sensing_noise_on_a_root_is_a_tangent_vector(rng):
    robot = mobile_arm("m")
    sensor = SensorModel.make(robot.n, q_noise=[0.01, 0.02, 0.03, 0.01, 0.01], v_noise=0.1, q_resolution=[0, 0, 0, 1e-3, 1e-3])
    sensing = Sensing({"m": sensor}, seed=4)
    noise = sensing.draw(["m"], {"m": robot.n}, 50)["m"]
    q, v = random_state(robot, rng)
    for k in range(50):
        q_meas, v_meas = sensing.measure("m", q, v, noise, k, robot)
        robot.space.check(q_meas)  # still a pose: (cos θ, sin θ) of norm 1
        np.testing.assert_allclose(robot.difference(q, q_meas)[:3], noise.q[k][:3], atol=1e-14)  # the root: q ⊕ n_q
        np.testing.assert_allclose(q_meas[4:], np.round((q[4:] + noise.q[k][3:]) / 1e-3) * 1e-3, atol=1e-15)  # encoders
        np.testing.assert_array_equal(v_meas, v + noise.v[k])
    graph = FormationGraph([robot, base("b")], [Edge("m", "b", FramePositionOffset("tool", "top", (0, 0, 1.0)))], leader="b")
    controller = FormationRegulation(graph, graph.robots["b"].neutral(), damping=3.0, leader_stiffness=5.0)
    with pytest.raises(ImperfectionError, match="robot 'm': its root's first 3 coordinates have no encoder"):
        Imperfections(sensing=Sensing({"m": SensorModel.make(5, q_resolution=1e-3)})).effective(controller)
