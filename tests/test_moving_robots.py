"""Robots on a root joint: their configuration space and their dynamics, in tangent coordinates.

What is checked, on holonomic bases (planar root), free flyers, arms on either root
and a planar root carrying a continuous joint: loading (``root_joint``, a URDF's own
floating joint, TIAGo with its wheels locked), placing the root from a pose and the
errors for poses a planar root cannot take; ``integrate``/``difference`` round trips
and their Jacobians, ``transport`` and ``velocity_cross`` against finite differences
on the manifold (every difference by ``pin.integrate``/``pin.difference``); H, C, G,
frame Jacobians and their rates against finite differences along ``q ⊕ t v``, with
Ḣ − 2C skew; the plant integrator's fourth order on SE(3).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from formation import se2
from formation.configuration_space import rk4_step
from formation.errors import ConfigurationError, LockedJointError, RobotModelError, SimulationSettingsError
from formation.example_robots import example_robot_urdf
from formation.robot import Robot, placement
from moving_teams import BASE_URDF, along, base, flyer, flying_arm, mobile_arm, random_state, wheeled_arm

EPS = 1e-6  # central differences: error ~ EPS² × third derivative

ROBOTS = {"base": base, "flyer": flyer, "mobile_arm": mobile_arm, "flying_arm": flying_arm, "wheeled_arm": wheeled_arm}
FRAMES = {"base": "front", "flyer": "nose", "mobile_arm": "tool", "flying_arm": "tool", "wheeled_arm": "tool"}
TILTED = placement((0.3, -0.2, 0.5), (0.2, -0.3, 0.7))  # a base frame neither level nor at the origin


@pytest.fixture(params=sorted(ROBOTS))
def moving(request):
    return ROBOTS[request.param](request.param, TILTED), FRAMES[request.param]


def central(f, robot, q, direction):
    """``(f(q ⊕ ε δ) − f(q ⊕ −ε δ)) / 2ε``: the derivative of ``f`` along the tangent direction δ."""
    return (f(robot.integrate(q, EPS * direction)) - f(robot.integrate(q, -EPS * direction))) / (2 * EPS)


# -- loading and placing ------------------------------------------------------------------------------------


def test_root_joints_are_pinocchio_s_and_come_first():
    for make, kind, nq, nv in ((base, "planar", 4, 3), (flyer, "free_flyer", 7, 6), (mobile_arm, "planar", 6, 5)):
        robot = make()
        assert (robot.root.kind, robot.nq, robot.n) == (kind, nq, nv)
        assert robot.model.joints[1].shortname() == {"planar": "JointModelPlanar", "free_flyer": "JointModelFreeFlyer"}[kind]
        assert robot.space.root_rows() == slice(0, robot.root.nv)
        assert not robot.continuous.any() and robot.continuous.shape == (robot.nq,)
    arm = Robot.from_urdf("arm", BASE_URDF.with_name("planar_2dof.urdf"))
    assert arm.root is None and arm.space.flat and arm.nq == arm.n == 2


def test_a_urdf_floating_joint_is_refused_unless_asked_for(tmp_path):
    urdf = tmp_path / "floating.urdf"
    urdf.write_text(
        "<robot name='f'><link name='world'/><link name='body'><inertial><mass value='2'/>"
        "<inertia ixx='1' iyy='1' izz='1' ixy='0' ixz='0' iyz='0'/></inertial></link>"
        "<joint name='hull' type='floating'><parent link='world'/><child link='body'/></joint></robot>"
    )
    with pytest.raises(RobotModelError, match="'hull'.*fixed-base manipulators only.*root_joint='urdf'"):
        Robot.from_urdf("f", urdf)
    with pytest.raises(RobotModelError, match="own floating or planar joints 'hull'.*second root"):
        Robot.from_urdf("f", urdf, root_joint="planar")
    robot = Robot.from_urdf("f", urdf, root_joint="urdf")
    assert (robot.root.kind, robot.root.name, robot.n) == ("free_flyer", "hull", 6)
    with pytest.raises(RobotModelError, match="unknown root_joint 'wheels'; valid: None, 'planar', 'free_flyer', 'urdf'"):
        Robot.from_urdf("f", urdf, root_joint="wheels")


def test_tiago_on_a_planar_root_with_its_wheels_locked_is_holonomic():
    urdf = example_robot_urdf("tiago_description/robots/tiago_no_hand.urdf")
    locked = {"wheel_left_joint": 0.0, "wheel_right_joint": 0.0, "head_1_joint": 0.0, "head_2_joint": 0.0}
    tiago = Robot.from_urdf("tiago", urdf, root_joint="planar", locked_joints=locked)
    assert tiago.root.kind == "planar"
    assert tiago.joint_names[0] == "root_joint" and "wheel_left_joint" not in tiago.joint_names
    assert (tiago.nq, tiago.n) == (12, 11)  # root (4 | 3), torso lift, 7 arm joints
    assert not tiago.continuous.any()  # the continuous wheels are gone
    q = tiago.configuration_from(np.full(8, 0.1), root_xyz=(1.0, 2.0, 0.0), root_rpy=(0.0, 0.0, 0.5))
    np.testing.assert_allclose(tiago.root_placement(q).translation, [1.0, 2.0, 0.0], atol=1e-15)
    # the base moves the arm's tool rigidly: turning the root by π/2 about z turns the tool's position about it
    turned = q.copy()
    turned[:4] = tiago.configuration_from(root_xyz=(1.0, 2.0, 0.0), root_rpy=(0.0, 0.0, 0.5 + np.pi / 2))[:4]
    tool, tool_turned = (tiago.frame_position(x, "arm_tool_link") - [1.0, 2.0, 0.0] for x in (q, turned))
    np.testing.assert_allclose(tool_turned, [-tool[1], tool[0], tool[2]], atol=1e-12)
    with pytest.raises(LockedJointError, match="only 1-DOF joints can be locked, 'root_joint'"):
        Robot.from_urdf("tiago", urdf, root_joint="planar", locked_joints={"root_joint": 0.0})


def test_the_root_is_placed_from_a_pose_in_its_base_frame():
    where = placement((1.0, 0.0, 0.25), (0.0, 0.0, 0.3))
    robot = base("b", where)
    q = robot.configuration_from(root_xyz=(0.5, -0.2, 0.0), root_rpy=(0.0, 0.0, 1.1))
    np.testing.assert_allclose(q, [0.5, -0.2, np.cos(1.1), np.sin(1.1)], rtol=0, atol=1e-15)
    expected = where * placement((0.5, -0.2, 0.0), (0.0, 0.0, 1.1))
    assert robot.root_placement(q).isApprox(expected, 1e-12)
    assert robot.frame_placement(q, "base_link").isApprox(expected, 1e-12)
    free = flyer("f", where)
    q = free.configuration_from(root_xyz=(0.5, -0.2, 2.0), root_rpy=(0.3, -0.4, 1.1))
    assert free.frame_placement(q, "body").isApprox(where * placement((0.5, -0.2, 2.0), (0.3, -0.4, 1.1)), 1e-12)
    np.testing.assert_allclose(np.linalg.norm(q[3:7]), 1.0, rtol=0, atol=1e-15)


@pytest.mark.parametrize("xyz, rpy, what", [((0, 0, 0.1), (0, 0, 0), "z = 0.1 m"), ((0, 0, 0), (0.2, 0, 0), "roll = 0.2 rad"),
                                            ((0, 0, 0), (0, -0.3, 0), "pitch = -0.3 rad")])
def test_a_planar_root_refuses_poses_off_its_plane(xyz, rpy, what):
    with pytest.raises(ConfigurationError, match=rf"robot 'b': a planar root moves in its base frame's x-y plane.*{what}"):
        base("b").configuration_from(root_xyz=xyz, root_rpy=rpy)


def test_bad_configurations_and_velocities_are_named():
    with pytest.raises(ConfigurationError, match="joints need 2 entries"):
        mobile_arm("m").configuration_from([0.1, 0.2, 0.3])
    with pytest.raises(ConfigurationError, match="root_twist needs 3 entries, got 6"):
        base("b").velocity_from(root_twist=np.zeros(6))
    with pytest.raises(ConfigurationError, match="fixed base: place it by its base placement"):
        Robot.from_urdf("a", BASE_URDF.with_name("planar_2dof.urdf")).configuration_from(root_xyz=(1, 0, 0))
    with pytest.raises(ConfigurationError, match=r"quaternion .* has norm 2"):
        flyer("f").space.check(np.array([0, 0, 0, 0, 0, 0, 2.0]))
    np.testing.assert_array_equal(mobile_arm("m").velocity_from([1.0, 2.0], root_twist=(3, 4, 5)), [3, 4, 5, 1, 2])
    from formation.simulation import initial_states
    from formation.graph import FormationGraph

    graph = FormationGraph([flyer("f")], [], leader="f")
    with pytest.raises(SimulationSettingsError, match="initial q of robot 'f'.*norm 0"):
        initial_states(graph, {"f": np.zeros(7)})
    with pytest.raises(SimulationSettingsError, match="initial q of robot 'f' must have 7 entries"):
        initial_states(graph, {"f": np.zeros(6)})
    np.testing.assert_array_equal(initial_states(graph)["f"].q, [0, 0, 0, 0, 0, 0, 1])


def test_labels_name_every_coordinate_with_its_unit():
    q_labels, v_labels = mobile_arm().space.labels()
    assert q_labels == ["root_joint.x (m)", "root_joint.y (m)", "root_joint.cos θ", "root_joint.sin θ", "shoulder (rad)", "elbow (rad)"]
    assert v_labels[:3] == ["root_joint.v_x (m/s, body)", "root_joint.v_y (m/s, body)", "root_joint.ω_z (rad/s)"]
    assert len(flyer().space.labels()[0]) == 7 and len(flyer().space.labels()[1]) == 6


# -- integrate and difference ---------------------------------------------------------------------------------


def test_integrate_and_difference_are_pinocchio_s(moving, rng):
    robot, _ = moving
    for _ in range(10):
        q, v = random_state(robot, rng)
        moved = robot.integrate(q, v)
        expected = robot.joint_coordinates(pin.integrate(robot.model, robot.configuration(q), v))
        c = robot.continuous
        np.testing.assert_allclose(moved[~c], expected[~c], rtol=0, atol=1e-14)
        # continuous joints stay lifted: the angle moves by exactly v, the point is Pinocchio's
        np.testing.assert_allclose(robot.configuration(moved), pin.integrate(robot.model, robot.configuration(q), v), atol=1e-14)
        other, _ = random_state(robot, rng)
        ours = robot.difference(q, other)
        pinocchios = pin.difference(robot.model, robot.configuration(q), robot.configuration(other))
        root = 3 if robot.root.kind == "planar" else 0
        np.testing.assert_allclose(ours[root:], pinocchios[root:], rtol=0, atol=1e-14)
        if root:
            # a planar root's log is formation.se2's: it inverts exp to round-off, where Pinocchio's SE(2) log, which
            # cancels, is off by up to 1e-11 on such poses; the gap between the two is Pinocchio's own round trip's
            np.testing.assert_allclose(se2.integrate(q, ours), other[:4], rtol=0, atol=1e-14)
            round_trip = np.abs(np.subtract(se2.integrate(q, pinocchios), other[:4])).max()
            gap_bound = 1e-14 + np.abs(se2.log_jacobian(q, other)).sum(axis=1).max() * round_trip
            assert np.abs(ours[:3] - pinocchios[:3]).max() <= gap_bound


def test_integrate_difference_round_trips(moving, rng):
    robot, _ = moving
    for _ in range(20):
        q, v = random_state(robot, rng, speed=0.5)  # small enough that every angle stays inside (−π, π)
        np.testing.assert_allclose(robot.difference(q, robot.integrate(q, v)), v, rtol=0, atol=1e-12)
        other, _ = random_state(robot, rng)
        back = robot.integrate(q, robot.difference(q, other))
        # the same point of the manifold (continuous angles modulo 2π, a quaternion up to its sign)
        assert np.max(np.abs(robot.difference(other, back))) < 1e-12
        assert robot.root_placement(back).isApprox(robot.root_placement(other), 1e-12)
        np.testing.assert_allclose(robot.configuration(back)[robot.root.nq:], robot.configuration(other)[robot.root.nq:], atol=1e-12)


def test_difference_jacobians_against_differences(moving, rng):
    robot, _ = moving
    for _ in range(5):
        q0, _ = random_state(robot, rng)
        q1 = robot.integrate(q0, rng.uniform(-1.0, 1.0, robot.n))  # away from log's cut locus (a half turn)
        J0, J1 = robot.difference_jacobians(q0, q1)
        direction = rng.normal(size=robot.n)
        np.testing.assert_allclose(J1 @ direction, central(lambda q: robot.difference(q0, q), robot, q1, direction), atol=1e-7)
        np.testing.assert_allclose(J0 @ direction, central(lambda q: robot.difference(q, q1), robot, q0, direction), atol=1e-7)
        # the transport of body velocities is −J₁⁻¹ J₀
        np.testing.assert_allclose(robot.space.transport(q0, q1), -np.linalg.solve(J1, J0), atol=1e-10)
        # difference_rate is J₁ applied to a velocity
        np.testing.assert_allclose(robot.space.difference_rate(q0, q1, direction), J1 @ direction, atol=1e-13)


def test_transported_velocity_and_its_rate(moving, rng):
    """``w(t) = T(q_d(t), q(t)) v_d(t)`` has ``ẇ = T a_d − ad(v) w`` along ``q̇ = v``, ``q̇_d = v_d``, ``v̇_d = a_d``."""
    robot, _ = moving
    for _ in range(5):
        q, v = random_state(robot, rng)
        q_d, v_d = random_state(robot, rng)
        a_d = rng.normal(size=robot.n)

        def w(t):
            # q̇_d = v_d + t a_d: to second order in t, q_d ⊕ (t v_d + ½ t² a_d)
            return robot.space.transport(robot.integrate(q_d, t * v_d + 0.5 * t * t * a_d), along(robot, q, v, t)) @ (v_d + t * a_d)

        rate = (w(EPS) - w(-EPS)) / (2 * EPS)
        T = robot.space.transport(q_d, q)
        np.testing.assert_allclose(rate, T @ a_d - robot.space.velocity_cross(v, T @ v_d), atol=1e-7)


def test_a_flat_space_is_a_vector_space():
    arm = Robot.from_urdf("a", BASE_URDF.with_name("planar_2dof.urdf"))
    q, v = np.array([0.3, -0.2]), np.array([1.0, 2.0])
    np.testing.assert_array_equal(arm.integrate(q, v), q + v)
    J0, J1 = arm.difference_jacobians(q, v)
    np.testing.assert_array_equal(J0, -np.eye(2)) and np.testing.assert_array_equal(J1, np.eye(2))
    assert arm.space.difference_rate(q, v, v) is v
    np.testing.assert_array_equal(arm.space.transport(q, v), np.eye(2))
    np.testing.assert_array_equal(arm.space.velocity_cross(q, v), np.zeros(2))


# -- dynamics and kinematics in tangent coordinates ----------------------------------------------------------


def test_mass_matrix_rate_and_coriolis_skew(moving, rng):
    robot, _ = moving
    for _ in range(5):
        q, v = random_state(robot, rng)
        H = robot.mass_matrix(q)
        assert np.all(np.linalg.eigvalsh(H) > 0) and np.allclose(H, H.T, atol=0)
        H_dot = (robot.mass_matrix(along(robot, q, v, EPS)) - robot.mass_matrix(along(robot, q, v, -EPS))) / (2 * EPS)
        N = H_dot - 2 * robot.coriolis_matrix(q, v)
        np.testing.assert_allclose(N, -N.T, atol=1e-7)
        # C is the Christoffel form: the kinetic energy's rate is vᵀ(u − G) with u = H v̇ + C v + G
        u = rng.normal(size=robot.n)
        a = robot.forward_dynamics(q, v, u)
        np.testing.assert_allclose(H @ a + robot.coriolis_matrix(q, v) @ v + robot.gravity_torque(q), u, atol=1e-9)


def test_gravity_is_the_potential_s_gradient(moving, rng):
    robot, _ = moving

    def potential(q):
        pin.computePotentialEnergy(robot.model, robot.data, robot.configuration(q))
        return robot.data.potential_energy

    for _ in range(5):
        q, _ = random_state(robot, rng)
        direction = rng.normal(size=robot.n)
        np.testing.assert_allclose(robot.gravity_torque(q) @ direction, central(potential, robot, q, direction), atol=1e-6)


def test_frame_jacobians_and_their_rates_in_tangent_coordinates(moving, rng):
    robot, frame = moving
    for _ in range(5):
        q, v = random_state(robot, rng)
        direction = rng.normal(size=robot.n)
        J = robot.frame_jacobian(q, frame)
        np.testing.assert_allclose(J[:3] @ direction, central(lambda x: robot.frame_position(x, frame), robot, q, direction), atol=1e-7)
        # the angular rows: the frame's world rotation moves by exp([J_ω δ] ε)
        R = robot.frame_placement(q, frame).rotation
        turned = robot.frame_placement(robot.integrate(q, EPS * direction), frame).rotation
        np.testing.assert_allclose(pin.log3(turned @ R.T) / EPS, J[3:] @ direction, atol=1e-5)
        rate = (robot.frame_jacobian(along(robot, q, v, EPS), frame) - robot.frame_jacobian(along(robot, q, v, -EPS), frame)) / (2 * EPS)
        np.testing.assert_allclose(robot.frame_jacobian_time_variation(q, v, frame), rate, atol=1e-7)
        local = robot.frame_jacobian_local(q, frame)
        np.testing.assert_allclose(local[3:], R.T @ J[3:], atol=1e-12)


def test_rk4_on_the_manifold_is_fourth_order():
    """A free, tumbling, drifting free flyer (no torque, no gravity): the error of RKMK4 falls as h⁴."""
    robot = flyer("f")
    robot.model.gravity.linear = np.zeros(3)
    robot.data = robot.model.createData()
    q0, v0 = robot.configuration_from(root_xyz=(0.1, 0.2, 0.3), root_rpy=(0.4, -0.2, 0.9)), np.array([0.5, -0.3, 0.2, 2.0, 3.0, -1.5])
    zero = np.zeros(6)

    def run(h, duration=1.0):
        q, v = q0, v0
        for _ in range(int(round(duration / h))):
            q, v = rk4_step(robot.space, q, v, h, lambda c, q, v: (v, robot.forward_dynamics(q, v, zero)))
        return q, v

    exact_q, exact_v = run(1e-3 / 4)
    errors = []
    for h in (4e-2, 2e-2, 1e-2):
        q, v = run(h)
        errors.append(np.linalg.norm(robot.difference(exact_q, q)) + np.linalg.norm(v - exact_v))
    slopes = np.diff(np.log(errors)) / np.log(0.5)
    assert np.all(slopes > 3.7), (errors, slopes)
    # angular momentum in the world frame is conserved (no torque): to the integrator's error
    def momentum(q, v):
        M = robot.root_placement(q)
        return M.rotation @ (robot.mass_matrix(q)[3:, 3:] @ v[3:])

    np.testing.assert_allclose(momentum(*run(1e-2)), momentum(q0, v0), atol=1e-6)
