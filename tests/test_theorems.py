"""The paper's three theorems, in the numbers of sampled-data simulations.

Theorem 1 (regulation, any connected graph): V of eq. 16 never increases and
Δq_L, q̇_i, Δf all converge to zero. Theorem 2 (instant propagation): the
leader tracks and every formation error converges. Theorem 3 (delayed
propagation): steady errors are bounded by c·Δt.

Theorem 1 runs on the readable per-robot path. Theorems 2 and 3 need long
runs at several sampling periods, so they run on ``formation.fast`` (the same
laws, batched), which tests/test_fast_path.py holds equal to the per-robot
path to 1e-9 for every controller.
"""

from __future__ import annotations

import numpy as np
import pytest

from formation import (
    DelayedFormationTracking,
    Edge,
    FormationGraph,
    FormationRegulation,
    FormationTracking,
    JointSynchronization,
    SimulationSettings,
    SinusoidReference,
    initial_states,
    simulate,
)
from formation.fast import simulate_fast
from formation.paper import planar_arms

# Four arms on a square with one diagonal: two cycles, not a tree.
CYCLE_EDGES = (("1", "2"), ("2", "3"), ("3", "4"), ("4", "1"), ("1", "3"))
REGULATION_Q0 = {"1": [0.3, 0.2], "2": [-0.5, 0.8], "3": [1.0, -0.3], "4": [-0.2, -0.9]}
REGULATION_V0 = {"2": [1.0, -0.5], "4": [-0.7, 0.4]}
GOAL = [0.6, -0.4]


def _regulation_run(integration_step: float | None):
    graph = FormationGraph(
        planar_arms(4), [Edge(a, b, JointSynchronization(), 20.0) for a, b in CYCLE_EDGES], leader="1"
    )
    assert not graph.is_tree
    controller = FormationRegulation(graph, GOAL, damping=3.0, leader_stiffness=20.0)
    settings = SimulationSettings(duration=10.0, control_period=1e-3, integration_step=integration_step)
    return simulate(controller, settings, initial_states(graph, REGULATION_Q0, REGULATION_V0))


@pytest.fixture(scope="module")
def regulation_runs():
    return _regulation_run(None), _regulation_run(0.5e-3)


def test_theorem1_lyapunov_never_increases(regulation_runs):
    result, finer = regulation_runs
    V = result.lyapunov
    assert V[0] > 10.0  # the run starts far from the formation (V(0) = 89 J)
    # Integration error of V, measured: the same run with half the RK4 step
    # (same zero-order-hold control). V may rise by at most that much.
    integration_error = float(np.max(np.abs(V - finer.lyapunov)))
    increase = float(np.max(np.diff(V)))
    assert increase <= integration_error, (increase, integration_error)
    # and it does decrease overall, by many orders of magnitude.
    assert V[-1] < 1e-12 * V[0]


def test_theorem1_convergence(regulation_runs):
    result, _ = regulation_runs
    assert result.completed
    assert np.max(np.abs(result.leader_error[-1])) < 1e-3
    for name in result.robot_names:
        assert np.max(np.abs(result.v[name][-1])) < 1e-3, name
    for edge in result.edge_names:
        assert np.max(np.abs(result.residual[edge][-1])) < 1e-3, edge
    # The leader converges to the goal, the formation to synchronisation.
    np.testing.assert_allclose(result.q["4"][-1], GOAL, atol=1e-3)


def test_theorem2_instant_propagation(paper_graph, tracking_gains, out_of_formation):
    controller = FormationTracking(paper_graph, SinusoidReference.paper(), **tracking_gains)
    result = simulate_fast(controller, SimulationSettings(duration=10.0, control_period=1e-3), out_of_formation)
    assert result.completed
    # the run starts out of formation, so convergence is not trivial
    assert result.max_formation_error() >= 0.5
    late = result.window(5.0)
    assert result.max_leader_error(last_seconds=5.0) < 1e-3
    assert np.max(np.abs(result.leader_velocity_error[late])) < 1e-2
    for edge in result.edge_names:
        assert result.max_formation_error(edge, last_seconds=5.0) < 1e-3, edge


PERIODS = (0.5e-3, 1e-3, 2e-3, 4e-3)


@pytest.fixture(scope="module")
def delayed_runs(paper_graph):
    from formation.paper import SECTION6_GAINS as g

    runs = {}
    for period in PERIODS:
        controller = DelayedFormationTracking(
            paper_graph,
            SinusoidReference.paper(),
            damping=g["damping"],
            lam=g["lam"],
            beta=g["beta"],
            epsilon=g["epsilon"],
        )
        # The paper's initial state: every arm at rest at q = 0.
        runs[period] = simulate_fast(controller, SimulationSettings(duration=8.0, control_period=period))
    return runs


def _slope(periods, errors):
    return float(np.polyfit(np.log(periods), np.log(errors), 1)[0])


def test_theorem3_errors_proportional_to_sampling_period(delayed_runs):
    # Steady error bound: max over the last 4 s (two periods of eq. 48).
    leader = [delayed_runs[p].max_leader_error(last_seconds=4.0) for p in PERIODS]
    formation = [delayed_runs[p].max_formation_error(last_seconds=4.0) for p in PERIODS]
    assert all(r.completed for r in delayed_runs.values())
    assert 0.5 <= _slope(PERIODS, leader) <= 1.5, leader
    assert 0.5 <= _slope(PERIODS, formation) <= 1.5, formation
    # errors are really there (delay creates formation errors from q = 0) ...
    assert min(formation) > 0.0
    # ... and small at 1 ms
    assert leader[1] < 1e-2 and formation[1] < 1e-2
