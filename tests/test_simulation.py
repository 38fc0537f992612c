"""The sampled-data simulator: integrator order, saturation, early stops, result files."""

from __future__ import annotations

import numpy as np
import pytest

from formation import (
    Edge,
    FormationGraph,
    FormationRegulation,
    JointSynchronization,
    SimulationResult,
    SimulationSettings,
    SinusoidReference,
    DelayedFormationTracking,
    initial_states,
    simulate,
)
from formation.paper import planar_arms


def _free_swing(step: float, integrator: str = "rk4"):
    """One arm, zero gains on the edge-less graph: the controller only compensates gravity."""
    graph = FormationGraph(planar_arms(1), [], leader="1")
    controller = FormationRegulation(graph, [0.0, 0.0], damping=1e-9, leader_stiffness=1e-9)
    # Gravity-compensated arm with an initial velocity: a non-trivial Coriolis-driven motion.
    settings = SimulationSettings(duration=0.4, control_period=0.02, integration_step=step, integrator=integrator)
    result = simulate(controller, settings, initial_states(graph, {"1": [0.3, 1.2]}, {"1": [2.0, -3.0]}))
    return np.concatenate([result.q["1"][-1], result.v["1"][-1]])


@pytest.mark.parametrize("integrator, order", [("rk4", 4), ("semi_implicit_euler", 1)])
def test_integrator_order(integrator, order):
    steps = (0.02 / 4, 0.02 / 8, 0.02 / 16)
    exact = _free_swing(0.02 / 256, "rk4")
    errors = [np.max(np.abs(_free_swing(h, integrator) - exact)) for h in steps]
    observed = np.log2(errors[0] / errors[1]), np.log2(errors[1] / errors[2])
    assert all(abs(o - order) < 0.5 for o in observed), (errors, observed)


def test_saturation_respects_effort_limits(paper_graph, tracking_gains):
    controller = DelayedFormationTracking(paper_graph, SinusoidReference.paper(), **tracking_gains)
    free = simulate(controller, SimulationSettings(duration=0.3, control_period=1e-3))
    clipped = simulate(controller, SimulationSettings(duration=0.3, control_period=1e-3, saturate_torques=True))
    limits = paper_graph.robots["1"].effort_limit
    assert np.any(np.abs(free.u["1"]) > limits)  # the transient does ask for more ...
    for name in clipped.robot_names:
        assert np.all(np.abs(clipped.u[name]) <= limits + 1e-12), name  # ... and gets no more


def test_divergence_stops_and_keeps_what_was_computed():
    graph = FormationGraph(planar_arms(2), [Edge("1", "2", JointSynchronization(), 20.0)], leader="1")
    # B·Δt far above 2 λ_min(H): the sampled loop is unstable.
    controller = FormationRegulation(graph, [0.5, 0.5], damping=200.0, leader_stiffness=20.0)
    settings = SimulationSettings(duration=5.0, control_period=5e-3, state_limit=50.0)
    result = simulate(controller, settings, initial_states(graph, {"1": [0.2, 0.1]}))
    assert result.status == "diverged"
    assert "state limit" in result.stop_reason and "t = " in result.stop_reason
    assert 1 < len(result.time) < settings.samples + 1
    for name in result.robot_names:
        assert np.all(np.isfinite(result.q[name])) and result.q[name].shape == (len(result.time), 2)


def test_interrupt_returns_partial_result(paper_graph, tracking_gains):
    controller = DelayedFormationTracking(paper_graph, SinusoidReference.paper(), **tracking_gains)

    def interrupt(k, t, states, torques):
        if k == 100:
            raise KeyboardInterrupt

    result = simulate(controller, SimulationSettings(duration=1.0, control_period=1e-3), observers=[interrupt])
    assert result.status == "interrupted"
    assert len(result.time) == 101


def test_save_load_round_trip(tmp_path, paper_graph, tracking_gains):
    controller = DelayedFormationTracking(paper_graph, SinusoidReference.paper(), **tracking_gains)
    result = simulate(controller, SimulationSettings(duration=0.2, control_period=1e-3, record_every=10))
    assert len(result.time) == 21
    np.testing.assert_allclose(np.diff(result.time), 0.01)
    loaded = SimulationResult.load(result.save(tmp_path / "result.npz"))
    assert loaded.status == result.status and loaded.leader == "1"
    assert loaded.arrays().keys() == result.arrays().keys()
    for key, array in result.arrays().items():
        np.testing.assert_array_equal(loaded.arrays()[key], array, err_msg=key)
    assert "q/1" in result.arrays() and "residual/1-2" in result.arrays()


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # numpy on inf input
def test_non_finite_state_stops_without_a_state_limit():
    graph = FormationGraph(planar_arms(2), [Edge("1", "2", JointSynchronization(), 20.0)], leader="1")
    controller = FormationRegulation(graph, [0.5, 0.5], damping=3.0, leader_stiffness=20.0)
    settings = SimulationSettings(duration=1.0, control_period=1e-3, state_limit=None)
    result = simulate(controller, settings, initial_states(graph, {"2": [np.inf, 0.0]}))
    assert result.status == "diverged" and "non-finite" in result.stop_reason


@pytest.mark.parametrize("limit", [None, np.inf, 10.0])
def test_non_finite_states_diverge_whatever_the_state_limit(limit):
    from formation.control import RobotState
    from formation.simulation import _divergence

    for q, v in ((np.array([np.inf, 0.0]), np.zeros(2)), (np.zeros(2), np.array([0.0, np.nan]))):
        assert _divergence({"a": RobotState(np.zeros(2), np.zeros(2)), "b": RobotState(q, v)}, limit) == (
            "non-finite state of robot 'b'"
        )
