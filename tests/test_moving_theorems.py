"""The paper's theorems with moving robots, in the numbers of sampled-data runs on the reference path.

Theorem 1 (regulation) on a cycle of two free flyers and two holonomic bases, the
leader's goal a pose: V never rises by more than the integration error (the same
run with half the RK4 step), and it falls with every error; started from rest (a
scenario file with no twist written), V rises over the first sample by the zero-order
hold's own error alone, of order Δt⁴ in the control period. Theorem 2 (instant
propagation) on a tree of bases, free flyers and a mobile manipulator behind a base
that drives a circle: every error converges to the zero-order hold's. Theorem 3
(delayed propagation): the steady errors are proportional to the sampling period
(log-log slope). The imperfect world: sensing noise on the roots, state delays and
model error, the errors bounded.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from formation.constraints import FramePoseOffset, FramePositionOffset, JointSynchronization
from formation.control import DelayedFormationTracking, FormationRegulation, FormationTracking, RobotState
from formation.graph import Edge, FormationGraph
from formation.imperfections import Imperfections, ModelError, Network, SensorModel, Sensing
from formation.scenario import build, parse_scenario
from formation.shipped import ROBOTS_DIR
from formation.simulation import SimulationSettings, simulate
from moving_teams import SlidingCircleReference, base, flyer, mobile_arm

SPEED = 1.0  # m/s, rad/s: the run starts moving (from rest, the zero-order hold lifts V for a few samples)
GAIN = 200.0  # every edge: one scalar gain, as Theorem 2's proof asks


def critical(graph, scale: float = 1.0):
    """``B_i = scale √(K H_i)`` per coordinate (H's diagonal at the neutral pose)."""
    return {name: np.diag(scale * np.sqrt(GAIN * np.diag(r.mass_matrix(r.neutral())))) for name, r in graph.robots.items()}


def place(robot, xyz, yaw=0.0, rpy=None, joints=None):
    if robot.root.kind == "planar":
        return robot.configuration_from(joints, root_xyz=(xyz[0], xyz[1], 0.0), root_rpy=(0.0, 0.0, yaw))
    return robot.configuration_from(joints, root_xyz=xyz, root_rpy=(0.0, 0.0, yaw) if rpy is None else rpy)


# -- Theorem 1 ----------------------------------------------------------------------------------------------


def regulation_cycle():
    robots = [flyer("f1"), flyer("f2"), base("b1"), base("b2")]
    edges = [
        Edge("f1", "f2", FramePoseOffset("body", "body", (0.0, -1.0, 0.0)), GAIN),
        Edge("f2", "b1", FramePositionOffset("body", "top", (0.0, 0.0, 1.0)), GAIN),
        Edge("b1", "b2", JointSynchronization([0.0, 1.0, 0.0]), GAIN),
        Edge("b2", "f1", FramePoseOffset("top", "body", (0.0, 0.0, -1.0)), GAIN),  # a base and a flyer, 6 rows
    ]
    graph = FormationGraph(robots, edges, leader="f1")
    leader = graph.robots["f1"]
    goal = leader.configuration_from(root_xyz=(0.5, -0.3, 1.2), root_rpy=(0.0, 0.0, 0.9))
    # the goal holds the whole formation through the leader alone: stiff, so that the formation's common motion,
    # damped by every robot, is quick (A_L a matrix: the law's D_Lᵀ A_L Δq_L is the exact gradient)
    stiffness = GAIN * np.diag([10.0, 10.0, 10.0, 5.0, 5.0, 5.0])
    controller = FormationRegulation(graph, goal, damping=critical(graph), leader_stiffness=stiffness)
    rng = np.random.default_rng(7)
    initial = {
        "f1": place(leader, (0.0, 0.0, 1.0), rpy=(0.2, -0.1, 0.3)),
        "f2": place(graph.robots["f2"], (0.0, 1.0, 1.0), rpy=(-0.1, 0.25, -0.2)),
        "b1": place(graph.robots["b1"], (-0.3, 0.6), yaw=0.4),
        "b2": place(graph.robots["b2"], (0.2, -0.3), yaw=-0.3),
    }
    return controller, {name: RobotState(q, SPEED * rng.normal(size=graph.robots[name].n)) for name, q in initial.items()}


@pytest.fixture(scope="module")
def regulation_runs():
    controller, initial = regulation_cycle()
    runs = [simulate(controller, SimulationSettings(duration=5.0, control_period=2e-3, integration_step=h), initial) for h in (None, 1e-3)]
    return controller, runs


def test_theorem1_lyapunov_never_rises_on_a_cycle_of_moving_robots(regulation_runs):
    controller, (result, finer) = regulation_runs
    assert not controller.graph.is_tree
    V = result.lyapunov
    assert V[0] > 100.0  # far from the goal and the formation
    integration_error = float(np.max(np.abs(V - finer.lyapunov)))
    assert float(np.max(np.diff(V))) <= integration_error
    assert V[-1] < 1e-6 * V[0]


def test_theorem1_convergence_with_moving_robots(regulation_runs):
    controller, (result, _) = regulation_runs
    assert result.completed
    assert result.leader_error.shape == (len(result.time), 6)  # the pose error, on SE(3)
    assert np.max(np.abs(result.leader_error[-1])) < 1e-3
    for name in result.robot_names:
        assert np.max(np.abs(result.v[name][-1])) < 1e-3, name
    assert result.max_formation_error(last_seconds=0.01) < 1e-3
    # the leader sits at its goal pose, on the manifold (a unit quaternion all along)
    leader = controller.graph.robots["f1"]
    assert np.max(np.abs(leader.difference(result.leader_reference[-1], result.q["f1"][-1]))) < 1e-3
    np.testing.assert_allclose(np.linalg.norm(result.q["f1"][:, 3:7], axis=1), 1.0, atol=1e-12)


def _pose(xyz, rpy):
    return {"pose": {"xyz": list(xyz), "rpy": list(rpy)}}


#: The same cycle as a scenario file writes it: no gain written (derived), no velocity written (from rest).
CYCLE_FROM_REST = {
    "name": "cycle_from_rest",
    "robots": [
        {"name": "f1", "urdf": str(ROBOTS_DIR / "free_flyer.urdf"), "root_joint": "free_flyer",
         "initial": _pose((0, 0, 1), (0.2, -0.1, 0.3))},
        {"name": "f2", "urdf": str(ROBOTS_DIR / "free_flyer.urdf"), "root_joint": "free_flyer",
         "initial": _pose((0, 1, 1), (-0.1, 0.25, -0.2))},
        {"name": "b1", "urdf": str(ROBOTS_DIR / "holonomic_base.urdf"), "root_joint": "planar",
         "initial": _pose((-0.3, 0.6, 0), (0, 0, 0.4))},
        {"name": "b2", "urdf": str(ROBOTS_DIR / "holonomic_base.urdf"), "root_joint": "planar",
         "initial": _pose((0.2, -0.3, 0), (0, 0, -0.3))},
    ],
    "leader": "f1",
    "edges": [
        {"i": "f1", "j": "f2", "constraint": {"kind": "frame_pose", "frame_i": "body", "frame_j": "body", "offset_xyz": [0, -1, 0]}},
        {"i": "f2", "j": "b1", "constraint": {"kind": "frame_offset", "frame_i": "body", "frame_j": "top", "offset": [0, 0, 1]}},
        {"i": "b1", "j": "b2", "constraint": {"kind": "joint_sync", "offset": [0, 1, 0]}},
        {"i": "b2", "j": "f1", "constraint": {"kind": "frame_pose", "frame_i": "top", "frame_j": "body", "offset_xyz": [0, 0, -1]}},
    ],
    "controller": {"type": "regulation"},
    "reference": {"kind": "constant", "pose": {"xyz": [0.5, -0.3, 1.2], "rpy": [0, 0, 0.9]}},
    "simulation": {"duration": 1.0, "control_period": 0.002},
}


def test_theorem1_from_rest_v_rises_at_the_first_sample_by_the_zero_order_hold_alone():
    """From rest the first held torque has no damping in it (``−B v₀ = 0``), so over the first period
    ``V̇ = vᵀ(∇W(q) − ∇W(q₀) − (G(q) − G(q₀))) ≈ aᵀK a t³/2`` (``a`` the first acceleration, ``K`` the
    stiffness of the formation's and the goal's potential ``W``): V gains ``aᵀK a Δt⁴/8``, the sampled-data
    law's own error, of order Δt⁴ in the control period at fixed gains, and not the integrator's (the same
    with a step four times finer). From the second sample on the held torque damps, and V falls.
    docs/equations.md, Theorem 1 in sampled data."""
    built = build(parse_scenario(yaml.safe_dump(CYCLE_FROM_REST)))
    controller, initial = built.controller, built.initial
    assert not controller.graph.is_tree and built.gains.table["derived"]
    assert all(not np.any(state.v) for state in initial.values())
    periods = (4e-3, 2e-3, 1e-3, 5e-4)
    rises = []
    for period in periods:  # the gains derived for 2 ms, fixed
        coarse, fine = (simulate(controller, SimulationSettings(duration=10 * period, control_period=period,
                                                                integration_step=step), initial)
                        for step in (None, period / 4))
        V = coarse.lyapunov
        np.testing.assert_allclose(V[0], controller.lyapunov(initial, 0.0), rtol=1e-14)  # V at the initial state
        rise = V[1] - V[0]
        assert rise > 0.0
        assert abs(rise - (fine.lyapunov[1] - fine.lyapunov[0])) <= 1e-3 * rise, period  # not the integration's error
        assert np.max(np.diff(V)[1:]) < 0.0, period
        rises.append(rise)
    slope = float(np.polyfit(np.log(periods), np.log(rises), 1)[0])
    assert 3.9 <= slope <= 4.1, (slope, rises)
    # over the run, at the period the gains were derived for: V falls from the second sample on, within the
    # integration error (the same run at half the RK4 step)
    period = built.settings.control_period
    runs = [simulate(controller, SimulationSettings(duration=1.0, control_period=period, integration_step=step), initial)
            for step in (None, period / 2)]
    V = runs[0].lyapunov
    integration_error = float(np.max(np.abs(V - runs[1].lyapunov)))
    assert float(np.max(np.diff(V)[1:])) <= integration_error


# -- Theorems 2 and 3 -------------------------------------------------------------------------------------------


def tracking_tree(with_arm: bool = True):
    """b1 slides round a circle (r = 0.5 m, 0.25 Hz); b2 keeps its pose, f hovers over b1, g holds f's pose, m reaches b2's front.

    Without the arm m (``with_arm=False``), the loop takes 4 ms samples: m's wrist (H's smallest eigenvalue 0.012 kg·m²)
    needs Δt λ_max(H⁻¹B) < 2 (docs/equations.md, section 9), which 4 ms breaks with these gains.
    """
    robots = [base("b1"), base("b2"), flyer("f"), flyer("g")] + ([mobile_arm("m")] if with_arm else [])
    edges = [
        Edge("b2", "b1", JointSynchronization([-1.0, 0.8, 0.0]), GAIN),
        Edge("f", "b1", FramePoseOffset("body", "top", (0.0, 0.0, 1.0)), GAIN),
        Edge("g", "f", FramePoseOffset("body", "body", (-0.8, 0.0, 0.2), (0.0, 0.0, 0.4)), GAIN),
    ] + ([Edge("m", "b2", FramePositionOffset("tool", "front", (0.6, 0.0, 0.3)), GAIN)] if with_arm else [])
    graph = FormationGraph(robots, edges, leader="b1")
    leader = graph.robots["b1"]
    reference = SlidingCircleReference(leader, (-0.5, 0.0), 0.5, 0.25)
    initial = {
        "b1": place(leader, (0.1, -0.1), yaw=0.2),
        "b2": place(graph.robots["b2"], (-1.2, 0.6), yaw=-0.3),
        "f": place(graph.robots["f"], (0.2, 0.1, 1.3), rpy=(0.2, 0.0, 0.3)),
        "g": place(graph.robots["g"], (-0.5, 0.3, 1.1), rpy=(0.0, 0.2, 0.1)),
    }
    if with_arm:
        initial["m"] = place(graph.robots["m"], (-1.0, 1.3), yaw=0.2, joints=[0.3, -0.6])
    states = {name: RobotState(q, np.zeros(graph.robots[name].n)) for name, q in initial.items()}
    # β drives the rows a parent cannot move (a base under a flyer's height and tilt): as fast as ε drives the others
    gains = dict(damping=critical(graph, 2.0), lam=3.0, beta=3.0, epsilon=1.0, posture_gain=1.0)
    return graph, reference, states, gains


def _tracking_run(kind, period, duration, imperfections=None, with_arm=True):
    graph, reference, states, gains = tracking_tree(with_arm)
    controller = kind(graph, reference, **gains)
    return simulate(controller, SimulationSettings(duration=duration, control_period=period), states, imperfections=imperfections)


def test_theorem2_instant_propagation_with_moving_robots():
    result = _tracking_run(FormationTracking, 2e-3, 4.0)
    assert result.completed
    assert result.max_formation_error() >= 0.3  # it starts out of formation
    assert result.max_leader_error(last_seconds=2.0) < 2e-3
    assert np.max(np.abs(result.leader_velocity_error[result.window(2.0)])) < 2e-2
    assert result.max_formation_error(last_seconds=2.0) < 2e-3


PERIODS = (2e-3, 4e-3, 8e-3)


def test_theorem3_errors_proportional_to_the_period_with_moving_robots():
    runs = {period: _tracking_run(DelayedFormationTracking, period, 4.0, with_arm=False) for period in PERIODS}
    assert all(run.completed for run in runs.values())
    leader = [runs[p].max_leader_error(last_seconds=1.0) for p in PERIODS]
    formation = [runs[p].max_formation_error(last_seconds=1.0) for p in PERIODS]
    slope = lambda errors: float(np.polyfit(np.log(PERIODS), np.log(errors), 1)[0])  # noqa: E731
    assert 0.5 <= slope(leader) <= 1.5, leader
    assert 0.5 <= slope(formation) <= 1.5, formation
    assert min(formation) > 0.0 and formation[0] < 1e-3 and leader[0] < 1e-3


def test_the_imperfect_world_with_moving_robots():
    graph, _, _, _ = tracking_tree()
    sensors = {name: SensorModel.make(r.n, q_noise=1e-4, v_noise=1e-3) for name, r in graph.robots.items()}
    world = Imperfections(
        network=Network.uniform(len(graph.edges), message_delay=1, state_delay=2, seed=3),
        sensing=Sensing(sensors, seed=5),
        # (no mass error on a flyer: its weight, compensated from the nominal model, would then hang on the edge gains)
        model_errors={"f": ModelError(viscous_friction=0.5), "b2": ModelError(mass_scale=0.9)},
    )
    result = _tracking_run(DelayedFormationTracking, 2e-3, 4.0, world)
    assert result.completed
    assert set(result.perturbed) == {"network", "sensing", "model_error"}
    # what the controllers measured is a pose near the true one (the noise a tangent vector of σ = 1e-4)
    flyer_robot = graph.robots["f"]
    gaps = [flyer_robot.difference(q, m) for q, m in zip(result.q["f"], result.measured_q["f"])]
    assert 0.5e-4 < np.std(gaps) < 2e-4
    np.testing.assert_allclose(np.linalg.norm(result.measured_q["f"][:, 3:7], axis=1), 1.0, atol=1e-12)
    # the formation holds, to the errors the delays, the noise and the model error leave
    assert result.max_formation_error(last_seconds=1.0) < 2e-2
    assert result.max_leader_error(last_seconds=1.0) < 2e-2
