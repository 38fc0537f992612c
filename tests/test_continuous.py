"""Continuous joints (revolute without limits; Pinocchio's nq = 2, nv = 1): angles, wraps, both paths.

formation keeps one lifted angle θ per continuous joint (formation/robot.py) and
gives Pinocchio ``(cos θ, sin θ)``. What is checked here: the conversion and
``pin.integrate``; wrap-aware residuals against ``pin.difference`` and their
Jacobians against finite differences on the manifold; Kinova's H, C, G; two
Kinovas whose leader's continuous joint sweeps across ±π under the three
controllers (the follower goes the short way, the errors converge); the
compiled loop equal to the reference path to 1e-9; spherical and floating
joints still refused by name; the viewer posing.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import require_native_backend
from formation.constraints import FramePositionOffset, JointSynchronization
from formation.control import DelayedFormationTracking, FormationRegulation, FormationTracking
from formation.errors import FastPathUnsupportedError, RobotModelError
from formation.example_robots import example_robot_by_name
from formation.graph import Edge, FormationGraph
from formation.reference import SinusoidReference
from formation.results import SimulationResult
from formation.robot import Robot, placement, wrap_angles
from formation.simulation import SimulationSettings, initial_states, simulate
from test_fast_path import assert_same

KINOVA = example_robot_by_name("kinova")
#: Kinova's joints 0, 3 and 5 are continuous (JointModelRUBZ), 1, 2 and 4 revolute
CONTINUOUS = [True, False, False, True, False, True]
#: a pose inside the revolute joints' limits (joints 1, 2 and 4 at π)
HOME = np.array([np.pi, np.pi, np.pi, 0.0, np.pi, 0.0])
TOL = 1e-9  # compiled == reference (as tests/test_compiled.py)


def kinova(name: str = "k", xyz=(0.0, 0.0, 0.0)) -> Robot:
    return Robot.from_urdf(name, KINOVA, placement(xyz))


def urdf_model(tmp_path, joint_type: str, axis: str = "0 0 1") -> Robot:
    urdf = tmp_path / f"{joint_type}.urdf"
    urdf.write_text(
        "<robot name='w'><link name='a'/><link name='b'><inertial><mass value='1'/>"
        "<inertia ixx='1' iyy='1' izz='1' ixy='0' ixz='0' iyz='0'/></inertial></link>"
        f"<joint name='spin' type='{joint_type}'><parent link='a'/><child link='b'/>"
        f"<axis xyz='{axis}'/><limit effort='1' velocity='1' lower='-1' upper='1'/></joint></robot>"
    )
    return Robot.from_urdf("w", urdf)


# -- the coordinates ------------------------------------------------------------------------------------


def test_kinova_has_three_continuous_joints_and_six_angles():
    robot = kinova()
    assert (robot.n, robot.model.nq) == (6, 9)
    assert robot.continuous.tolist() == CONTINUOUS
    lower, upper = robot.position_limits
    assert lower.shape == upper.shape == (6,)
    assert np.all(np.isinf(lower[CONTINUOUS])) and np.all(np.isfinite(lower[~np.array(CONTINUOUS)]))


def test_configuration_round_trip_and_pin_integrate(rng):
    robot = kinova()
    for _ in range(20):
        q = rng.uniform(-10.0, 10.0, robot.n)  # lifted: several turns
        v = rng.normal(size=robot.n)
        dt = rng.uniform(0.0, 0.5)
        configuration = robot.configuration(q)
        assert configuration.shape == (robot.model.nq,)
        # the same point of the manifold as Pinocchio's own reading of the angles
        for j in range(1, robot.model.njoints):
            joint = robot.model.joints[j]
            c, angle = joint.idx_q, q[joint.idx_v]
            expected = [np.cos(angle), np.sin(angle)] if CONTINUOUS[joint.idx_v] else [angle]
            np.testing.assert_array_equal(configuration[c:c + joint.nq], expected)
        # back: continuous angles come back wrapped to (−π, π], the others as they were
        np.testing.assert_allclose(robot.joint_coordinates(configuration), wrap_angles(q, robot.continuous),
                                   rtol=0, atol=1e-12)
        # integrating the lifted angle is pin.integrate on SO(2)
        np.testing.assert_allclose(robot.configuration(q + v * dt),
                                   pin.integrate(robot.model, configuration, v * dt), rtol=0, atol=1e-12)


def test_a_robot_without_continuous_joints_keeps_its_vector():
    robot = Robot.from_urdf("u", example_robot_by_name("ur5"))
    q = np.linspace(-1, 1, robot.n)
    assert robot.configuration(q) is q  # no copy, no conversion
    assert not robot.continuous.any()


def test_wrap_is_half_open_and_matches_pin_difference(rng):
    np.testing.assert_array_equal(wrap_angles(np.array([np.pi, -np.pi, 3 * np.pi, 0.0])), [np.pi, np.pi, np.pi, 0.0])
    robot = kinova()
    for _ in range(50):
        a, b = rng.uniform(-12, 12, robot.n), rng.uniform(-12, 12, robot.n)
        np.testing.assert_allclose(robot.joint_difference(a, b),
                                   pin.difference(robot.model, robot.configuration(a), robot.configuration(b)),
                                   rtol=0, atol=1e-12)


# -- wrap-aware joint synchronisation ---------------------------------------------------------------------


def test_three_and_minus_three_differ_by_the_short_way():
    robot_i, robot_j = kinova("i"), kinova("j")
    q_i, q_j = np.full(6, 3.0), np.full(6, -3.0)
    residual = JointSynchronization().residual(robot_i, q_i, robot_j, q_j)
    np.testing.assert_allclose(residual[CONTINUOUS], 6.0 - 2 * np.pi, rtol=0, atol=1e-15)  # −0.283 rad
    np.testing.assert_allclose(np.abs(residual[CONTINUOUS]), 0.2831853071795862, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(residual[~np.array(CONTINUOUS)], 6.0)  # revolute: 6 rad


def test_sync_residual_is_pin_difference_with_offsets(rng):
    robot_i, robot_j = kinova("i"), kinova("j")
    for _ in range(30):
        offset = rng.uniform(-4, 4, 6)
        constraint = JointSynchronization(offset)
        q_i, q_j = rng.uniform(-10, 10, 6), rng.uniform(-10, 10, 6)
        expected = pin.difference(robot_i.model, robot_j.configuration(q_j + offset), robot_i.configuration(q_i))
        np.testing.assert_allclose(constraint.residual(robot_i, q_i, robot_j, q_j), expected, rtol=0, atol=1e-12)


def test_sync_with_one_continuous_side_wraps_that_row(tmp_path):
    wheel, hinge = urdf_model(tmp_path, "continuous"), urdf_model(tmp_path, "revolute")
    constraint = JointSynchronization()
    np.testing.assert_allclose(constraint.residual(hinge, np.array([3.0]), wheel, np.array([-3.0])), [6 - 2 * np.pi])
    np.testing.assert_allclose(constraint.residual(hinge, np.array([3.0]), hinge, np.array([-3.0])), [6.0])


def _manifold_jacobians(constraint, robot_i, q_i, robot_j, q_j, h=1e-6):
    """Central differences of the residual on the manifold: perturb the lifted angle, wrap the residual's change."""
    wrap = lambda x: wrap_angles(x, JointSynchronization.wrapped_rows(robot_i, robot_j))
    if not isinstance(constraint, JointSynchronization):
        wrap = lambda x: x  # task-space rows are not angles
    columns = []
    for robot, q, side in ((robot_i, q_i, 0), (robot_j, q_j, 1)):
        block = []
        for e in np.eye(robot.n):
            args_plus = (q_i + h * e, q_j) if side == 0 else (q_i, q_j + h * e)
            args_minus = (q_i - h * e, q_j) if side == 0 else (q_i, q_j - h * e)
            plus = constraint.residual(robot_i, args_plus[0], robot_j, args_plus[1])
            minus = constraint.residual(robot_i, args_minus[0], robot_j, args_minus[1])
            block.append(wrap(plus - minus) / (2 * h))
        columns.append(np.array(block).T)
    return columns


def test_jacobians_against_finite_differences_on_the_manifold(rng):
    robot_i, robot_j = kinova("i"), kinova("j", (0.9, 0.1, 0.0))
    constraints = [
        JointSynchronization(rng.uniform(-1, 1, 6)),
        FramePositionOffset("j2s6s200_end_effector", "j2s6s200_end_effector", (0.9, 0.0, 0.0)),
    ]
    for constraint in constraints:
        for _ in range(5):
            # lifted angles anywhere, residuals near the cut included (the FD wraps its difference)
            q_i, q_j = rng.uniform(-10, 10, 6), rng.uniform(-10, 10, 6)
            J_i, J_j = constraint.jacobians(robot_i, q_i, robot_j, q_j)
            fd_i, fd_j = _manifold_jacobians(constraint, robot_i, q_i, robot_j, q_j)
            np.testing.assert_allclose(J_i, fd_i, rtol=0, atol=1e-8)
            np.testing.assert_allclose(J_j, fd_j, rtol=0, atol=1e-8)
    # a residual right at the cut: the wrapped difference still gives ±I
    sync = JointSynchronization()
    q_i, q_j = HOME.copy(), HOME.copy()
    q_i[0], q_j[0] = np.pi / 2, -np.pi / 2  # exactly opposite: the residual sits at π
    fd_i, fd_j = _manifold_jacobians(sync, robot_i, q_i, robot_j, q_j)
    np.testing.assert_allclose(fd_i, np.eye(6), rtol=0, atol=1e-8)
    np.testing.assert_allclose(fd_j, -np.eye(6), rtol=0, atol=1e-8)


def test_frame_jacobian_rate_of_a_continuous_joint(rng):
    robot = kinova()
    frame = "j2s6s200_end_effector"
    for _ in range(3):
        q, v = rng.uniform(-10, 10, 6), rng.normal(size=6)
        h = 1e-6
        rate = (robot.frame_jacobian(q + h * v, frame) - robot.frame_jacobian(q - h * v, frame)) / (2 * h)
        np.testing.assert_allclose(robot.frame_jacobian_time_variation(q, v, frame), rate, rtol=0, atol=1e-7)


# -- Kinova's dynamics ---------------------------------------------------------------------------------


def test_kinova_dynamics_through_the_conversion(rng):
    robot = kinova()
    model, data = robot.model, robot.model.createData()
    for _ in range(5):
        q, v, u = rng.uniform(-10, 10, 6), rng.normal(size=6), rng.normal(size=6)
        configuration = np.empty(model.nq)  # Pinocchio's layout, written by hand
        for j in range(1, model.njoints):
            joint = model.joints[j]
            angle = q[joint.idx_v]
            configuration[joint.idx_q:joint.idx_q + joint.nq] = (
                [np.cos(angle), np.sin(angle)] if joint.nq == 2 else [angle]
            )
        H = pin.crba(model, data, configuration)
        H = np.triu(H) + np.triu(H, 1).T
        np.testing.assert_allclose(robot.mass_matrix(q), H, rtol=0, atol=1e-14)
        np.testing.assert_allclose(robot.coriolis_matrix(q, v),
                                   pin.computeCoriolisMatrix(model, data, configuration, v), rtol=0, atol=1e-14)
        np.testing.assert_allclose(robot.gravity_torque(q), pin.rnea(model, data, configuration, np.zeros(6), np.zeros(6)),
                                   rtol=0, atol=1e-14)
        np.testing.assert_allclose(robot.forward_dynamics(q, v, u), pin.aba(model, data, configuration, v, u),
                                   rtol=0, atol=1e-9)
        # Ḣ − 2C skew-symmetric, with Ḣ by central differences of H along v in the lifted angles
        h = 1e-6
        H_dot = (robot.mass_matrix(q + h * v) - robot.mass_matrix(q - h * v)) / (2 * h)
        N = H_dot - 2 * robot.coriolis_matrix(q, v)
        np.testing.assert_allclose(N + N.T, 0.0, rtol=0, atol=1e-8)
        # H, C, G are 2π-periodic in the continuous angles and not in the revolute ones
        turn = 2 * np.pi * np.array(CONTINUOUS, dtype=float)
        np.testing.assert_allclose(robot.mass_matrix(q + turn), robot.mass_matrix(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(robot.gravity_torque(q + turn), robot.gravity_torque(q), rtol=0, atol=1e-12)


def test_the_compiled_model_of_a_continuous_arm(rng, tmp_path):
    require_native_backend()
    from formation import native

    unaligned = urdf_model(tmp_path, "continuous", axis="0 0.6 0.8")
    flipped = urdf_model(tmp_path, "continuous", axis="0 -1 0")
    assert {r.model.joints[1].shortname() for r in (unaligned, flipped)} == {"JointModelRevoluteUnboundedUnaligned"}
    for robot in (kinova(), unaligned, flipped):
        compiled = native.dynamics_from_model(robot.model, robot.name)
        for _ in range(3):
            q, v, a = rng.uniform(-10, 10, robot.n), rng.normal(size=robot.n), rng.normal(size=robot.n)
            tau = pin.rnea(robot.model, robot.data, robot.configuration(q), v, a)
            np.testing.assert_allclose(compiled.rnea(q, v, a), tau, rtol=0, atol=1e-12)
            np.testing.assert_allclose(compiled.mass_matrix(q), robot.mass_matrix(q), rtol=0, atol=1e-12)
            np.testing.assert_allclose(compiled.aba(q, v, a), robot.forward_dynamics(q, v, a), rtol=0,
                                       atol=1e-9 * (1 + np.abs(robot.forward_dynamics(q, v, a)).max()))


@pytest.mark.parametrize("joint", ["j2s6s200_joint_1", "j2s6s200_joint_6"])
def test_a_continuous_joint_can_be_locked_at_an_angle(joint, rng):
    full = kinova("full")
    value = 2.5  # rad: held at (cos 2.5, sin 2.5)
    robot = Robot.from_urdf("r", KINOVA, locked_joints={joint: value})
    assert robot.n == 5 and joint not in robot.joint_names
    locked = full.model.joints[full.model.getJointId(joint)].idx_v
    free = [k for k in range(6) if k != locked]
    assert robot.continuous.tolist() == [CONTINUOUS[k] for k in free]
    for _ in range(3):
        q = rng.uniform(-10, 10, 6)
        q[locked] = value
        np.testing.assert_allclose(robot.mass_matrix(q[free]), full.mass_matrix(q)[np.ix_(free, free)], rtol=0, atol=1e-12)
        np.testing.assert_allclose(robot.frame_position(q[free], "j2s6s200_end_effector"),
                                   full.frame_position(q, "j2s6s200_end_effector"), rtol=0, atol=1e-12)


# -- what stays refused ------------------------------------------------------------------------------------


def test_spherical_joints_stay_refused_with_their_names():
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    model.appendBodyToJoint(joint, pin.Inertia.Random(), pin.SE3.Identity())
    with pytest.raises(RobotModelError, match=r"'ball \(JointModelSpherical\)'.*nq != nv"):
        Robot("s", model)


def test_floating_joints_below_the_root_stay_refused_with_their_names():
    # a free-flyer root moves the robot (tests/test_moving_robots.py); one further down the tree is refused
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "j1")
    model.appendBodyToJoint(joint, pin.Inertia.Random(), pin.SE3.Identity())
    joint = model.addJoint(joint, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "loose")
    model.appendBodyToJoint(joint, pin.Inertia.Random(), pin.SE3.Identity())
    with pytest.raises(RobotModelError, match="'loose' is free_flyer but not the root"):
        Robot("f", model)


# -- two Kinovas, the leader's continuous joint across ±π -----------------------------------------------------

#: Kinova's smallest joint inertias are ~1e-3 kg·m² (the wrist) and its largest ~1.5 (the shoulder): gains
#: scale with H's diagonal at HOME, per joint (the paper's B = 4 makes the wrist diverge in 6 ms at Δt = 2 ms).
_H = np.diag(kinova().mass_matrix(HOME))
DAMPING_REG, STIFFNESS, EDGE_GAIN = 6.0 * _H, 36.0 * _H, 36.0 * _H  # N·m·s/rad, N·m/rad
DAMPING_TRACK = 12.0 * _H
SETTINGS = SimulationSettings(duration=8.0, control_period=2e-3)


def kinova_team(*, gain=EDGE_GAIN) -> FormationGraph:
    robots = [kinova("a"), kinova("b", (0.8, 0.0, 0.0))]
    return FormationGraph(robots, [Edge("a", "b", JointSynchronization(), gain=gain)], leader="a")


def sweeping_reference() -> SinusoidReference:
    """The leader's joint 0 swings π ± 0.6 rad: its wrapped angle jumps between +π and −π twice a period."""
    return SinusoidReference(offset=HOME, amplitude=[0.6, 0.2, 0.2, 0.5, 0.2, 0.5], frequency=0.25)


def tracking_controller(cls, graph):
    return cls(graph, sweeping_reference(), damping=DAMPING_TRACK, lam=4.0, beta=2.0, epsilon=1.0)


def test_regulation_from_three_and_minus_three_converges_the_short_way():
    graph = kinova_team()
    goal = HOME.copy()
    goal[0] = 3.5 - 2 * np.pi  # ≡ 3.5 rad: 0.5 rad ahead of the leader's 3.0, the short way
    controller = FormationRegulation(graph, goal, damping=DAMPING_REG, leader_stiffness=STIFFNESS)
    q0 = {"a": HOME.copy(), "b": HOME.copy()}
    q0["a"][0], q0["b"][0] = 3.0, -3.0  # 0.283 rad apart, not 6
    result = simulate(controller, SimulationSettings(duration=6.0, control_period=2e-3), initial_states(graph, q0))
    assert result.completed
    a, b = result.q["a"][:, 0], result.q["b"][:, 0]
    # the short way: neither lifted angle travels more than 0.6 rad (the long way is ≥ 5.7 rad)
    assert np.abs(a - 3.0).max() < 0.6 and np.abs(b + 3.0).max() < 0.6
    np.testing.assert_allclose([a[-1], b[-1]], [3.5, 3.5 - 2 * np.pi], rtol=0, atol=1e-3)
    # measured at the last second: formation 3.0e-4 rad, leader 2.1e-4 rad
    assert result.max_formation_error(last_seconds=1.0) < 1e-3
    assert result.max_leader_error(last_seconds=1.0) < 1e-3
    np.testing.assert_allclose(result.leader_error, wrap_angles(result.q["a"] - goal, CONTINUOUS), rtol=0, atol=0)
    # V (eq. 16) from the wrapped errors: at rest at t = 0 it is ½ A 0.5² + ½ K (6 − 2π)² on joint 0 alone
    V = result.lyapunov
    np.testing.assert_allclose(V[0], 0.5 * STIFFNESS[0] * 0.5**2 + 0.5 * EDGE_GAIN[0] * (6 - 2 * np.pi) ** 2,
                               rtol=1e-12, atol=0)
    # and it decays; the sampled loop lets it rise by at most 2.9e-9 J = 1.6e-7 V(0) (measured) between samples
    assert V[-1] < 1e-4 * V[0]
    assert result.lyapunov_max_increase() < 1e-6 * V[0]


@pytest.mark.parametrize("cls", [FormationTracking, DelayedFormationTracking])
def test_tracking_across_pi_goes_the_short_way_and_converges(cls):
    graph = kinova_team()
    q0 = {"a": HOME.copy(), "b": HOME.copy()}
    q0["b"][0] = -np.pi + 0.1  # ≡ π + 0.1: 0.1 rad from the leader, the lifted angles 2π − 0.1 apart
    result = simulate(tracking_controller(cls, graph), SETTINGS, initial_states(graph, q0))
    assert result.completed
    a, b = result.q["a"][:, 0], result.q["b"][:, 0]
    assert a.min() < np.pi < a.max()  # the leader's joint did cross π (its wrapped angle ±π)
    # the follower stays a whole turn below the leader: it never took the long way round
    np.testing.assert_allclose(b - a, -2 * np.pi, rtol=0, atol=0.11)
    np.testing.assert_allclose(result.residual["a-b"][0, 0], -0.1, rtol=0, atol=1e-12)  # 2π − 0.1, wrapped
    # measured over the last 2 s (Δt = 2 ms): instant formation 1.3e-12, leader 4.1e-4 rad (the O(Δt) lag
    # of the sampled loop); delayed (Theorem 3, bounded by c Δt) formation 4.3e-4, leader 5.3e-4 rad
    formation_tol = 1e-9 if cls is FormationTracking else 1e-3
    assert result.max_formation_error(last_seconds=2.0) < formation_tol
    assert result.max_leader_error(last_seconds=2.0) < 1e-3


# -- the compiled loop: the reference path to 1e-9 --------------------------------------------------------


def _compiled_equals_reference(controller, initial, settings):
    require_native_backend()
    from formation.fast import FastFormation

    reference = simulate(controller, settings, initial)
    fast = FastFormation(controller)  # engine "auto": the compiled loop
    assert fast.backend == "native"
    assert_same(reference, fast.run(settings, initial), TOL)
    return reference


@pytest.mark.parametrize("which", ["regulation", "tracking", "delayed"])
def test_compiled_equals_reference_on_two_kinovas(which):
    graph = kinova_team()
    q0 = {"a": HOME.copy(), "b": HOME.copy()}
    if which == "regulation":
        goal = HOME.copy()
        goal[0] = 3.5 - 2 * np.pi
        q0["a"][0], q0["b"][0] = 3.0, -3.0
        controller = FormationRegulation(graph, goal, damping=DAMPING_REG, leader_stiffness=STIFFNESS)
    else:
        q0["b"][0] = -np.pi + 0.1
        controller = tracking_controller(FormationTracking if which == "tracking" else DelayedFormationTracking, graph)
    settings = SimulationSettings(duration=2.0, control_period=2e-3)
    reference = _compiled_equals_reference(controller, initial_states(graph, q0), settings)
    assert reference.q["a"][:, 0].max() > np.pi or which == "regulation"  # across ±π within the run


@pytest.mark.parametrize("which", ["regulation", "tracking"])
def test_compiled_equals_reference_on_a_heterogeneous_team(which):
    """A Kinova leader, a second Kinova synchronised to it, a UR5 holding its tool 0.3 m beside the leader's hand."""
    ur5 = Robot.from_urdf("ur5", example_robot_by_name("ur5"), placement((0.3, 0.9, 0.0)))
    robots = [kinova("a"), kinova("b", (0.8, 0.0, 0.0)), ur5]
    edges = [
        Edge("a", "b", JointSynchronization(offset=[0.0, 0.0, 0.0, 0.2, 0.0, -0.2]), gain=EDGE_GAIN),
        Edge("ur5", "a", FramePositionOffset("tool0", "j2s6s200_end_effector", (0.0, 0.3, 0.0)), gain=5.0),
    ]
    graph = FormationGraph(robots, edges, leader="a")
    q_ur5 = np.array([0.0, -1.2, 1.5, -1.8, -1.57, 0.0])
    q0 = {"a": HOME.copy(), "b": HOME.copy(), "ur5": q_ur5}
    q0["b"][0] = -np.pi + 0.1
    damping = {"a": DAMPING_TRACK, "b": DAMPING_TRACK, "ur5": 5.0}
    if which == "regulation":
        goal = HOME.copy()
        goal[0] = 3.5 - 2 * np.pi
        controller = FormationRegulation(graph, goal, damping={**damping, "a": DAMPING_REG, "b": DAMPING_REG},
                                         leader_stiffness=STIFFNESS)
    else:
        controller = FormationTracking(graph, sweeping_reference(), damping=damping, lam=4.0, beta=2.0,
                                       epsilon=1.0, pinv_damping=1e-2, posture_gain=1.0, postures={"ur5": q_ur5})
    settings = SimulationSettings(duration=1.0, control_period=2e-3)
    _compiled_equals_reference(controller, initial_states(graph, q0), settings)


def test_compiled_equals_reference_with_a_turning_joint_beyond_the_state_limit():
    """A lifted angle is not a divergence: it may pass state_limit (its velocity may not) on both paths."""
    graph = kinova_team()
    goal = HOME.copy()
    goal[0] = 12.0  # the leader's joint 0 winds up to 12 rad (lifted), past a state limit of 10
    q0 = {"a": HOME.copy(), "b": HOME.copy()}
    q0["a"][0] = q0["b"][0] = 11.5
    controller = FormationRegulation(graph, goal, damping=DAMPING_REG, leader_stiffness=STIFFNESS)
    settings = SimulationSettings(duration=0.5, control_period=2e-3, state_limit=10.0)
    reference = _compiled_equals_reference(controller, initial_states(graph, q0), settings)
    assert reference.completed and reference.q["a"][-1, 0] > 11.5
    q0["a"][1] = 10.5  # a revolute joint beyond it still stops the run
    reference = _compiled_equals_reference(controller, initial_states(graph, q0), settings)
    assert reference.status == "diverged" and "state limit" in reference.stop_reason


# -- results and the viewer ----------------------------------------------------------------------------


def test_results_keep_lifted_angles_and_wrapped_errors(tmp_path):
    graph = kinova_team()
    goal = HOME.copy()
    goal[0] = -3.0
    controller = FormationRegulation(graph, goal, damping=DAMPING_REG, leader_stiffness=STIFFNESS)
    q0 = {"a": HOME.copy(), "b": HOME.copy()}
    q0["a"][0] = q0["b"][0] = 3.0 + 4 * np.pi  # two turns up: stored as given, not wrapped
    result = simulate(controller, SimulationSettings(duration=0.02, control_period=2e-3), initial_states(graph, q0))
    assert result.q["a"][0, 0] == 3.0 + 4 * np.pi
    np.testing.assert_allclose(result.leader_error[0, 0], 6.0 - 2 * np.pi, rtol=0, atol=1e-12)  # 6 + 4π, wrapped
    again = SimulationResult.load(result.save(tmp_path / "run.npz"))
    assert again.meta()["continuous"] == {"a": [0, 3, 5], "b": [0, 3, 5]}
    assert again.continuous["b"].tolist() == CONTINUOUS
    np.testing.assert_array_equal(again.leader_error, result.leader_error)


def test_the_viewer_poses_a_kinova_at_its_angles(rng):
    from formation.viz.posing import Poser
    from formation.viz.scene import FormationScene

    graph = kinova_team()
    scene = FormationScene.from_graph(graph)
    poser = Poser(scene)
    robot = graph.robots["b"]
    frame = robot.frame_id("j2s6s200_end_effector")
    for _ in range(3):
        qs = [rng.uniform(-10, 10, 6), rng.uniform(-10, 10, 6)]
        poser.pose(qs, [0.0])
        world = poser.frame_world(1, frame)
        np.testing.assert_allclose(world, robot.frame_position(qs[1], frame), rtol=0, atol=1e-12)


def test_the_live_stream_carries_one_angle_per_joint():
    from types import SimpleNamespace

    from formation.viz.scene import FormationScene
    from formation.viz.stream import MeshcatStream, _split

    scene = FormationScene.from_graph(kinova_team())
    stream = MeshcatStream(SimpleNamespace(scene=scene, vis=None), process=False)
    assert stream.sizes == [6, 6] and stream.row_size == 1 + 12 + 1  # nv per robot, not nq = 9
    qs, norms = _split(np.arange(1.0, 15.0), stream.sizes, stream.edges)
    np.testing.assert_array_equal(qs[1], np.arange(8.0, 14.0))
    np.testing.assert_array_equal(norms, [14.0])


def test_a_task_space_reference_resolves_across_pi():
    from formation.task_reference import CirclePath, TaskSpaceReference

    robot = kinova()
    q0 = np.array([np.pi, 2.5, 2.0, 0.3, 2.0, 0.3])
    frame = "j2s6s200_end_effector"
    path = CirclePath(robot.frame_position(q0, frame) - np.array([0.05, 0.0, 0.0]), 0.05, 0.5)
    reference = TaskSpaceReference(robot, frame, path, q0, 2.0)
    assert reference.q[:, 0].min() < np.pi < reference.q[:, 0].max()  # joint 0 (continuous) crosses π
    # the frame stays on the circle (it starts on it; measured: 3.5e-7 m at most)
    error = max(np.linalg.norm(reference.frame_position(t) - path.sample(t)[0]) for t in np.linspace(0.5, 2.0, 31))
    assert error < 1e-5
