"""Reference propagation: the law of eq. 32/46, its exact derivative, locality, determinism."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from formation import (
    DelayedFormationTracking,
    Edge,
    FormationGraph,
    FormationRegulation,
    FormationTracking,
    FramePositionOffset,
    JointSynchronization,
    ReferenceMessage,
    RobotState,
    SimulationSettings,
    SinusoidReference,
    control_step,
    simulate,
)
from formation.control.base import local_view
from formation.paper import PLANAR_2DOF_URDF, planar_arms
from formation.robot import Robot, placement


def _random_states(graph, rng):
    return {
        name: RobotState(rng.uniform(-1.5, 1.5, robot.n), rng.uniform(-1.0, 1.0, robot.n))
        for name, robot in graph.robots.items()
    }


@pytest.mark.parametrize("offset", [0.0, [0.2, -0.1]])
@pytest.mark.parametrize("controller_class", [FormationTracking, DelayedFormationTracking])
def test_synchronisation_propagated_velocity_is_exact(controller_class, offset, tracking_gains, rng):
    # Edges in both orientations: (parent, child) and (child, parent).
    edges = [
        Edge("1", "2", JointSynchronization(offset), 20.0),
        Edge("3", "1", JointSynchronization(offset), 20.0),
        Edge("2", "4", JointSynchronization(offset), 20.0),
    ]
    graph = FormationGraph(planar_arms(4), edges, leader="1")
    epsilon = {"2": 7.0, "3": 11.0, "4": 13.0}
    controller = controller_class(
        graph, SinusoidReference.paper(), **{**tracking_gains, "epsilon": epsilon}
    )
    states = _random_states(graph, rng)
    previous = {
        name: ReferenceMessage(rng.normal(size=2), rng.normal(size=2)) for name in graph.robot_names
    }
    _, messages = control_step(controller, states, 0.3, previous)
    c = np.broadcast_to(np.asarray(offset, dtype=float), (2,))
    for child in ("2", "3", "4"):
        parent = graph.parent(child)
        incoming = previous[parent] if controller.message_delay else messages[parent]
        # f_il = q_i − q_l − c when the edge is (child, parent); the law must not
        # depend on the stored orientation, so write both through the child's side.
        stored = graph.edges[graph.parent_incidence(child).edge]
        sign = 1.0 if stored.i == child else -1.0
        residual_child_side = sign * (states[stored.i].q - states[stored.j].q - c)
        expected = incoming.propagated_velocity - epsilon[child] * residual_child_side
        np.testing.assert_array_equal(messages[child].propagated_velocity, expected)


def _task_space_tree():
    """Three planar arms holding tool-tip offsets in the world's x-z plane (square J_il)."""
    arms = [
        Robot.from_urdf(str(k + 1), PLANAR_2DOF_URDF, placement((0.1 * k, 0.5 * k, 0.05 * k), (0.0, 0.0, 0.2 * k)))
        for k in range(3)
    ]
    edges = [
        Edge("1", "2", FramePositionOffset("tool", "tool", (0.05, 0.0, 0.02), axes="xz"), 20.0),
        Edge("3", "2", FramePositionOffset("tool", "tool", (0.0, 0.0, -0.03), axes="xz"), 20.0),
    ]
    return FormationGraph(arms, edges, leader="1")


def _trajectory(graph, t):
    """A smooth, arbitrary joint trajectory of every robot (not a closed-loop one)."""
    states = {}
    for k, name in enumerate(graph.robot_names):
        phase = 0.7 * k
        q = np.array([0.4 + 0.3 * np.sin(1.3 * t + phase), 1.0 + 0.4 * np.cos(0.9 * t + phase)])
        v = np.array([0.3 * 1.3 * np.cos(1.3 * t + phase), -0.4 * 0.9 * np.sin(0.9 * t + phase)])
        states[name] = RobotState(q, v)
    return states


@pytest.mark.parametrize("graph_kind", ["synchronisation", "task_space"])
def test_nominal_acceleration_is_the_derivative_of_the_nominal_velocity(graph_kind, paper_graph, tracking_gains):
    graph = paper_graph if graph_kind == "synchronisation" else _task_space_tree()
    controller = FormationTracking(graph, SinusoidReference.paper(), **tracking_gains)

    def nominal(t):
        states = _trajectory(graph, t)
        out, messages = {}, {}
        for name in graph.order:
            parent = graph.parent(name)
            view = local_view(
                graph,
                name,
                states,
                t,
                parent=parent,
                message=messages.get(parent),
                reference=controller.reference.sample(t) if parent is None else None,
            )
            out[name] = controller.nominal_reference(view)
            messages[name] = out[name].message
        return out

    t, dt = 0.8, 1e-5
    now, ahead, behind = nominal(t), nominal(t + dt), nominal(t - dt)
    for name in graph.robot_names:
        for field in ("velocity",):
            derivative = (getattr(ahead[name], field) - getattr(behind[name], field)) / (2 * dt)
            scale = max(1.0, np.max(np.abs(derivative)))
            np.testing.assert_allclose(now[name].acceleration, derivative, atol=1e-6 * scale, rtol=0)
        d_message = (
            ahead[name].message.propagated_velocity - behind[name].message.propagated_velocity
        ) / (2 * dt)
        np.testing.assert_allclose(
            now[name].message.propagated_acceleration, d_message, atol=1e-6 * max(1.0, np.abs(d_message).max()), rtol=0
        )


def _perturbed(states, name, rng):
    state = states[name]
    return {**states, name: RobotState(state.q + rng.normal(size=state.q.shape), state.v + rng.normal(size=state.v.shape))}


@pytest.mark.parametrize("kind", ["regulation", "instant", "delayed"])
def test_locality(kind, paper_graph, tracking_gains, rng):
    graph = paper_graph  # tree 1 -> {2, 3}, 2 -> {4, 5}
    if kind == "regulation":
        controller = FormationRegulation(graph, [0.5, 0.5], damping=3.0, leader_stiffness=20.0)
    elif kind == "instant":
        controller = FormationTracking(graph, SinusoidReference.paper(), **tracking_gains)
    else:
        controller = DelayedFormationTracking(graph, SinusoidReference.paper(), **tracking_gains)
    states = _random_states(graph, rng)
    previous = {name: ReferenceMessage(rng.normal(size=2), rng.normal(size=2)) for name in graph.robot_names}
    base, _ = control_step(controller, states, 0.4, previous)

    for robot in graph.robot_names:
        neighbours = set(graph.neighbours(robot))
        ancestors = set(graph.ancestors(robot)) if kind == "instant" else set()
        for other in graph.robot_names:
            if other == robot:
                continue
            torques, _ = control_step(controller, _perturbed(states, other, rng), 0.4, previous)
            if other in neighbours or other in ancestors:
                # the test can see a dependence where there is one
                assert not np.array_equal(torques[robot], base[robot]), (robot, other)
            else:
                np.testing.assert_array_equal(torques[robot], base[robot], err_msg=f"{robot} <- {other}")

    if kind == "delayed":
        # Robot 4 depends on its parent's reference only through last sample's message.
        changed = {**previous, "2": replace(previous["2"], propagated_velocity=previous["2"].propagated_velocity + 1.0)}
        torques, _ = control_step(controller, states, 0.4, changed)
        assert not np.array_equal(torques["4"], base["4"])
        unchanged = {**previous, "1": replace(previous["1"], propagated_velocity=previous["1"].propagated_velocity + 1.0)}
        torques, _ = control_step(controller, states, 0.4, unchanged)
        np.testing.assert_array_equal(torques["4"], base["4"])


def test_local_view_holds_only_neighbours(paper_graph, rng):
    states = _random_states(paper_graph, rng)
    view = local_view(paper_graph, "4", states, 0.0, parent="2")
    assert [link.neighbour for link in view.links] == ["2"]
    assert view.parent is view.links[0]


@pytest.mark.parametrize("controller_class", [FormationTracking, DelayedFormationTracking])
def test_determinism(controller_class, paper_graph, tracking_gains, out_of_formation):
    def run():
        controller = controller_class(paper_graph, SinusoidReference.paper(), **tracking_gains)
        return simulate(controller, SimulationSettings(duration=0.5, control_period=1e-3), out_of_formation)

    first, second = run().arrays(), run().arrays()
    assert first.keys() == second.keys()
    for key in first:
        np.testing.assert_array_equal(first[key], second[key], err_msg=key)
