"""The compiled loop with robots that move: planar and free-flyer roots, equal to the reference path.

The kernel keeps each robot's configuration (nq) apart from its velocity (nv), moves a root's
configuration by Pinocchio's ``integrate`` (Munthe-Kaas RK4, ``configuration_space.rk4_step``)
and takes the leader's error by ``difference``. Checked here, to 1e-9 on every recorded array
(state, torque, residuals, V, what the sensors measured, the leader's errors on the group):

* the kernel's Lie-group operations against Pinocchio's on the reference model;
* regulation (the goal a pose), instant and delayed tracking (a leader driving a twist or a
  circle), on a team of holonomic bases, a team of free flyers, and a mixed team of a base, a
  free flyer, an arm of example-robot-data on a planar root and a fixed-base arm;
* the imperfect world: message and state delays, losses, sensing noise (a tangent vector on
  a root), model error and friction;
* joint synchronisation between robots on roots (the roots' relative pose on the group, the
  joints' differences, a continuous joint's wrapped), and a leader following frame waypoints.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import require_native_backend
from formation import native
from formation.compiled import CompiledFormation
from formation.constraints import FramePoseOffset, FramePositionOffset, JointSynchronization
from formation.control import DelayedFormationTracking, FormationRegulation, FormationTracking, RobotState
from formation.example_robots import example_robot_by_name
from formation.frame_path import FrameWaypoints
from formation.frame_reference import FrameReference
from formation.graph import Edge, FormationGraph
from formation.imperfections import Imperfections, ModelError, Network, SensorModel, Sensing
from formation.paper import PLANAR_2DOF_URDF
from formation.robot import Robot, placement
from formation.simulation import SimulationSettings, simulate
from moving_teams import SlidingCircleReference, TwistReference, base, flyer, flying_arm, random_state, wheeled_arm
from test_fast_path import TOL, assert_same

GAIN = 200.0
DURATION = 2.0  # s: 1000 samples at 2 ms (the two engines round alike over runs this long: formation/se2.py)
#: The mixed team under instant tracking is no contracting loop past about 0.2 s: the 2-DOF arm 'a' chases the
#: UR5's tool out of its reach (up to 290 rad/s), where a nudge of 1e-15 of the initial velocities moves its torque
#: by 1e-9 at sample 110 on the reference path alone. Held over 0.1 s.
SHORTER = {("mixed", "instant"): 0.1}


@pytest.fixture(autouse=True)
def native_required():
    require_native_backend()


def ur5_on_wheels(name: str) -> Robot:
    """An arm of example-robot-data on a planar root: a mobile manipulator, nq = 10, n = 9."""
    return Robot.from_urdf(name, example_robot_by_name("ur5"), root_joint="planar")


def critical(graph, scale: float = 1.0):
    """``B_i = scale (40 H_i + 0.1 I)``, H at the neutral pose: damping shaped by the inertia, so that
    ``Δt λ_max(H⁻¹ B)`` stays small on an arm on wheels too (its base's inertia couples to its wrist's)."""
    return {name: scale * (40.0 * r.mass_matrix(r.neutral()) + 0.1 * np.eye(r.n)) for name, r in graph.robots.items()}


def states(graph, seed: int, speed: float = 0.2, spread: float = 0.3):
    """Seeded states: each robot at ``q ⊕ ξ`` from its neutral configuration (ξ normal, × ``spread``), moving."""
    rng = np.random.default_rng(seed)
    out = {}
    for name in graph.robot_names:
        robot = graph.robots[name]
        xi = spread * rng.normal(size=robot.n)
        if robot.root is not None and robot.root.kind == "planar":
            xi[:3] *= (2.0, 2.0, 1.0)  # (the bases apart on the floor)
        if robot.root is None:
            xi += 0.8  # (an arm bent: its neutral, stretched pose is singular)
        out[name] = RobotState(robot.integrate(robot.neutral(), xi), speed * rng.normal(size=robot.n))
    return out


# -- the teams ------------------------------------------------------------------------------------------------


def base_team():
    """Four holonomic bases: b2 and b3 keep offsets from b1 (their tops, a full pose), b4 a relative pose to b3 (joint_sync)."""
    robots = [base("b1"), base("b2"), base("b3"), base("b4")]
    edges = [
        Edge("b2", "b1", FramePositionOffset("top", "top", (-0.8, 0.6, 0.0), axes="xy"), GAIN),
        Edge("b3", "b1", FramePoseOffset("front", "front", (-0.8, -0.6, 0.0), (0.0, 0.0, 0.3)), GAIN),
        Edge("b4", "b3", JointSynchronization([-0.7, -0.4, -0.2]), GAIN),
    ]
    return FormationGraph(robots, edges, leader="b1")


def flyer_team():
    """Three free flyers in a full-pose formation behind f1."""
    robots = [flyer("f1"), flyer("f2"), flyer("f3")]
    edges = [
        Edge("f2", "f1", FramePoseOffset("body", "body", (-1.0, 0.5, 0.2), (0.0, 0.0, 0.2)), GAIN),
        Edge("f3", "f2", FramePoseOffset("nose", "body", (-1.0, -0.5, 0.0), (0.1, 0.0, -0.2)), GAIN),
    ]
    return FormationGraph(robots, edges, leader="f1")


def mixed_team():
    """A base leads a free flyer, a UR5 on a planar root, a fixed 2-DOF arm and two robots built in code."""
    robots = [base("b"), flyer("f"), ur5_on_wheels("w"), Robot.from_urdf("a", PLANAR_2DOF_URDF, placement((1.0, 0.0, 0.0))),
              flying_arm("fa"), wheeled_arm("wa"), flying_arm("fb")]
    edges = [
        Edge("f", "b", FramePoseOffset("body", "top", (0.0, 0.0, 1.0)), GAIN),
        Edge("w", "b", FramePositionOffset("tool0", "front", (0.5, 0.3, 0.4)), GAIN),
        Edge("a", "w", FramePositionOffset("tool", "tool0", (0.1, 0.0, 0.0), axes="xz"), GAIN),
        Edge("fa", "f", FramePositionOffset("tool", "nose", (0.0, 0.5, 0.0)), GAIN),
        Edge("wa", "b", FramePositionOffset("tool", "top", (-0.5, 0.0, 0.2)), GAIN),
        # two free flyers' poses and joints synchronised (a continuous wrist: its row wrapped)
        Edge("fb", "fa", JointSynchronization([0.0, 0.8, 0.0, 0.0, 0.0, 0.3, 0.1, 3.0]), GAIN),
    ]
    return FormationGraph(robots, edges, leader="b")


TEAMS = {"bases": base_team, "flyers": flyer_team, "mixed": mixed_team}


def goal_of(leader: Robot) -> np.ndarray:
    if leader.root.kind == "planar":
        return leader.configuration_from(root_xyz=(0.4, -0.3, 0.0), root_rpy=(0.0, 0.0, 0.7))
    return leader.configuration_from(root_xyz=(0.4, -0.3, 1.2), root_rpy=(0.2, -0.1, 0.7))


def controller_of(kind: str, graph):
    leader = graph.robots[graph.leader]
    if kind == "regulation":
        stiffness = np.diag(np.linspace(50.0, 100.0, leader.n))  # N/m, N·m/rad (a matrix: D₁ᵀ A_L Δq_L)
        return FormationRegulation(graph, goal_of(leader), damping=critical(graph), leader_stiffness=stiffness)
    if leader.root.kind == "planar" and kind == "instant":
        reference = SlidingCircleReference(leader, (-0.5, 0.0), 0.5, 0.25, heading=0.3)
    else:  # a circle while turning (planar), a helix (free flyer)
        twist = np.zeros(leader.n)
        twist[: leader.root.nv] = (0.3, 0.1, 0.4) if leader.root.kind == "planar" else (0.3, 0.1, 0.05, 0.1, -0.2, 0.4)
        reference = TwistReference(leader, goal_of(leader), twist)
    law = FormationTracking if kind == "instant" else DelayedFormationTracking
    return law(graph, reference, damping=critical(graph), lam=3.0, beta=0.5, epsilon=1.0, posture_gain=1.0,
               pinv_damping=1e-2)


def both(controller, initial, imperfections=None, **settings):
    """Both engines' runs of DURATION s, the leader of a tracking law near its reference."""
    leader = controller.graph.leader
    if controller.propagates_reference:  # the leader near its reference (a far one asks kN of the base)
        robot = controller.graph.robots[leader]
        start = controller.reference.sample(0.0).position
        initial = {**initial, leader: RobotState(robot.integrate(start, 0.02 * np.ones(robot.n)), initial[leader].v)}
    run = SimulationSettings(**({"duration": DURATION, "control_period": 2e-3} | settings))
    reference = simulate(controller, run, initial, imperfections=imperfections)
    compiled = CompiledFormation(controller)
    return reference, compiled.run(run, initial, imperfections=imperfections), compiled


def assert_equal_runs(reference, fast):
    assert_same(reference, fast)
    for name in ("measured_q", "measured_v"):
        ref_table, fast_table = getattr(reference, name), getattr(fast, name)
        assert (ref_table is None) == (fast_table is None), name
        for key in ref_table or {}:
            np.testing.assert_allclose(fast_table[key], ref_table[key], rtol=0, atol=TOL, err_msg=f"{name}/{key}")


# -- the kernel's configuration space -------------------------------------------------------------------------


@pytest.mark.parametrize("make", [base, flyer, ur5_on_wheels, flying_arm, wheeled_arm])
def test_the_kernels_group_operations_are_pinocchios(make, rng):
    robot = make("r")
    compiled = native.dynamics_from_model(robot.model, robot.name)
    assert (compiled.nq, compiled.nv, compiled.root_nv) == (robot.nq, robot.n, robot.root.nv)
    for _ in range(5):
        q0, v = random_state(robot, rng)
        q1, _ = random_state(robot, rng)
        np.testing.assert_allclose(compiled.integrate(q0, v), robot.integrate(q0, v), rtol=0, atol=1e-12)
        moved = compiled.integrate(q0, 0.3 * v)  # a round trip: Pinocchio's SE(2) log is exact to about 1e-11
        np.testing.assert_allclose(compiled.difference(q0, moved), robot.difference(q0, moved), rtol=0, atol=1e-12)
        np.testing.assert_allclose(compiled.difference(q0, moved), 0.3 * v, rtol=0, atol=1e-10)
        # the loop wraps continuous joints itself (its model has them revolute); short differences agree unwrapped
        near = robot.integrate(q0, 0.2 * v)
        np.testing.assert_allclose(compiled.difference(q0, near), robot.difference(q0, near), rtol=0, atol=1e-12)
        np.testing.assert_allclose(compiled.difference_jacobian(q0, q1), robot.difference_jacobians(q0, q1)[1],
                                   rtol=0, atol=1e-12)
        # the dynamics in the tangent coordinates
        a = rng.normal(size=robot.n)
        np.testing.assert_allclose(compiled.mass_matrix(q0), robot.mass_matrix(q0), rtol=0, atol=1e-10)
        np.testing.assert_allclose(compiled.aba(q0, v, a), robot.forward_dynamics(q0, v, a), rtol=0, atol=1e-9)


# -- equal to the reference path --------------------------------------------------------------------------------


@pytest.mark.parametrize("dynamics", ["generated", "generic"])
@pytest.mark.parametrize("team", sorted(TEAMS))
@pytest.mark.parametrize("kind", ["regulation", "instant", "delayed"])
def test_every_controller_equals_the_reference(team, kind, dynamics, monkeypatch):
    # both dynamics of the loop: generated per model (the default) and Pinocchio's generic algorithms
    if dynamics == "generic":
        monkeypatch.setenv("FORMATION_CODEGEN", "0")
    graph = TEAMS[team]()
    controller = controller_of(kind, graph)
    reference, fast, compiled = both(controller, states(graph, seed=3), duration=SHORTER.get((team, kind), DURATION))
    assert reference.completed
    assert_equal_runs(reference, fast)
    # the records keep q (nq) and v (nv) as the reference's result does
    for name, robot in graph.robots.items():
        assert fast.q[name].shape == (len(fast.time), robot.nq)
        assert fast.v[name].shape == fast.u[name].shape == (len(fast.time), robot.n)
    rooted = [name for name in compiled.order if graph.robots[name].root is not None]
    assert rooted and all(compiled.generated[compiled.index[name]] == (dynamics == "generated") for name in rooted)


@pytest.mark.parametrize("integrator", ["rk4", "semi_implicit_euler"])
def test_substeps_euler_and_rest_start(integrator):
    graph = mixed_team()
    controller = controller_of("regulation", graph)
    run = SimulationSettings(duration=0.1, control_period=4e-3, integration_step=1e-3, integrator=integrator)
    assert_equal_runs(simulate(controller, run, states(graph, seed=4)), CompiledFormation(controller).run(run, states(graph, seed=4)))
    # without initial states every robot starts at rest at its neutral configuration (a root at its frame's origin)
    assert_equal_runs(simulate(controller, run), CompiledFormation(controller).run(run))


@pytest.mark.parametrize("team", sorted(TEAMS))
def test_the_imperfect_world_equals_the_reference(team):
    graph = TEAMS[team]()
    E = len(graph.edges)
    sensors = {name: SensorModel.make(r.n, q_noise=1e-4, v_noise=1e-3) for name, r in graph.robots.items()}
    names = list(graph.robot_names)
    for kind, message_delay in (("delayed", 2), ("regulation", 0)):  # (regulation sends no messages)
        world = Imperfections(
            network=Network.uniform(E, message_delay=message_delay, state_delay=1, loss=0.1, seed=3),
            sensing=Sensing(sensors, seed=5),
            model_errors={names[1]: ModelError(viscous_friction=0.5, coulomb_friction=0.1), names[-1]: ModelError(mass_scale=0.9)},
        )
        controller = controller_of(kind, graph)
        reference, fast, _ = both(controller, states(graph, seed=8), imperfections=world)
        assert set(reference.perturbed) == {"network", "sensing", "model_error"}
        assert_equal_runs(reference, fast)


def test_quantised_joints_on_a_root_are_the_references():
    graph = mixed_team()
    sensors = {name: SensorModel.make(r.n, q_noise=1e-4, v_noise=1e-3,
                                      q_resolution=np.r_[np.zeros(0 if r.root is None else r.root.nv),
                                                         np.full(r.n - (0 if r.root is None else r.root.nv), 1e-3)])
               for name, r in graph.robots.items()}
    controller = controller_of("instant", graph)
    reference, fast, _ = both(controller, states(graph, seed=9), imperfections=Imperfections(sensing=Sensing(sensors, seed=2)),
                              duration=0.1)
    assert_equal_runs(reference, fast)


def test_divergence_on_a_root_stops_like_the_reference():
    graph = flyer_team()
    controller = controller_of("regulation", graph)
    initial = states(graph, seed=1, speed=3.0)
    run = SimulationSettings(duration=0.5, control_period=2e-3, state_limit=2.5)
    reference, fast = simulate(controller, run, initial), CompiledFormation(controller).run(run, initial)
    assert reference.status == "diverged"
    assert_equal_runs(reference, fast)


@pytest.mark.parametrize("team", ["bases", "flyers"])
def test_a_frame_waypoint_leader_equals_the_reference(team):
    """The leader resolves its frame's waypoints itself, before the run (frame_reference.py); the loop follows it."""
    graph = TEAMS[team]()
    leader = graph.robots[graph.leader]
    initial = states(graph, seed=6, speed=0.2)
    start = initial[graph.leader].q
    frame = "top" if team == "bases" else "body"
    p0 = leader.frame_position(start, leader.frame_id(frame))
    turns = None if team == "bases" else [leader.frame_placement(start, frame).rotation @ pin.rpy.rpyToMatrix(0.0, 0.0, yaw)
                                          for yaw in (0.0, 0.2, 0.4)]
    path = FrameWaypoints([0.0, 0.2, 0.4], [p0, p0 + (0.1, 0.05, 0.0), p0 + (0.2, -0.05, 0.0)], orientations=turns)
    axes = "xy" if team == "bases" else "xyz"
    reference = FrameReference(leader, frame, path, start, 0.4, step=2e-3, axes=axes)
    controller = DelayedFormationTracking(graph, reference, damping=critical(graph, 2.0), lam=3.0, beta=0.5, epsilon=1.0)
    ref, fast, _ = both(controller, initial)
    assert_equal_runs(ref, fast)
