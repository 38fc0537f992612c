"""Every edge kind on moving robots: residuals, Jacobians and their rates in tangent coordinates.

Pairs: two holonomic bases, two free flyers, a mobile manipulator with a fixed
arm, a free flyer with a base, a wheeled arm (planar root and a continuous joint)
with another; edges: ``frame_offset`` (all axes and ``axes="xy"``), ``frame_pose``,
and ``joint_sync`` between roots of one kind (the difference on the group).
Jacobians are checked against central differences along ``q ⊕ ε δ``, rates against
differences of the Jacobians along ``q ⊕ t v`` (every difference by
``pin.integrate``/``pin.difference``); the residuals against their definitions.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from formation.configuration_space import root_offset_pose
from formation.constraints import FrameDistance, FramePoseOffset, FramePositionOffset, JointSynchronization
from formation.errors import ConstraintDimensionError
from formation.paper import PLANAR_2DOF_URDF
from formation.robot import Robot, placement
from moving_teams import built_robot, along, base, flyer, flying_arm, mobile_arm, random_state, wheeled_arm

EPS = 1e-6


def arm(name="arm", where=None):
    return Robot.from_urdf(name, PLANAR_2DOF_URDF, where)


#: (id, robot i, robot j, constraint)
CASES = [
    ("bases-offset", base("a"), base("b", placement((1, 0, 0))), FramePositionOffset("front", "top", (0.3, -0.2, 0.1))),
    ("bases-offset-xy", base("a"), base("b", placement((1, 0, 0))), FramePositionOffset("front", "front", (0.3, -0.2), axes="xy")),
    ("bases-pose", base("a"), base("b"), FramePoseOffset("base_link", "front", (0.5, 0.2, 0.0), (0.0, 0.0, 0.4))),
    ("bases-sync", base("a"), base("b", placement((0, 1, 0), (0, 0, 0.7))), JointSynchronization([0.4, -0.3, 0.5])),
    ("flyers-pose", flyer("a"), flyer("b", placement((0, 0, 1))), FramePoseOffset("nose", "body", (0.5, 0.2, -0.1), (0.3, -0.2, 0.4))),
    ("flyers-offset", flyer("a"), flyer("b"), FramePositionOffset("nose", "body", (0.5, 0.2, -0.1))),
    ("flyers-sync", flyer("a"), flyer("b"), JointSynchronization([0.5, 0.2, -0.1, 0.3, -0.2, 0.4])),
    ("flyer-base", flyer("a"), base("b"), FramePositionOffset("body", "top", (0.0, 0.0, 1.0))),
    ("flyer-base-pose", flyer("a"), base("b"), FramePoseOffset("body", "top", (0.2, 0.0, 1.0), (0.0, 0.1, 0.0))),
    ("bases-distance", base("a"), base("b", placement((1, 0, 0))), FrameDistance("front", "top", 0.8)),
    ("flyer-base-distance", flyer("a"), base("b"), FrameDistance("nose", "top", 1.2)),
    ("mobile-arm-distance", mobile_arm("a"), arm("b", placement((1, 0, 0))), FrameDistance("tool", "tool", 0.5)),
    ("mobile-arm-offset", mobile_arm("a"), arm("b", placement((1, 0, 0))), FramePositionOffset("tool", "tool", (0.1, 0.2, 0.0))),
    ("mobile-arm-pose", mobile_arm("a"), arm("b", placement((1, 0, 0))), FramePoseOffset("tool", "tool")),
    ("arm-flying-pose", arm("a"), flying_arm("b"), FramePoseOffset("tool", "tool", (0.1, 0.0, 0.2), (0.2, 0.3, -0.1))),
    ("mobile-sync", mobile_arm("a"), mobile_arm("b", placement((2, 0, 0))), JointSynchronization([0.1, 0.2, 0.3, 0.4, -0.5])),
    ("wheeled-sync", wheeled_arm("a"), wheeled_arm("b"), JointSynchronization([0.1, 0.2, 0.3, 3.0, -0.5])),
    ("flying-sync", flying_arm("a"), flying_arm("b"), JointSynchronization(np.linspace(-0.4, 0.4, 8))),
]


@pytest.fixture(params=CASES, ids=[case[0] for case in CASES])
def case(request):
    _, robot_i, robot_j, constraint = request.param
    constraint.check(robot_i, robot_j)
    return robot_i, robot_j, constraint


def _states(robot_i, robot_j, rng):
    return random_state(robot_i, rng) + random_state(robot_j, rng)


def _near(robot_i, q_i, robot_j, q_j, constraint, rng):
    """For joint_sync on roots: ``q_i`` near the formation (the roots' relative pose away from log's half turn)."""
    if not (isinstance(constraint, JointSynchronization) and robot_i.root is not None):
        return q_i
    root = robot_i.root
    offset = np.broadcast_to(constraint.offset, (robot_i.n,))
    pose = robot_i.base_placement.inverse() * robot_j.root_placement(q_j) * root_offset_pose(root.kind, offset[: root.nv])
    q = q_i.copy()
    q[: root.nq] = robot_i.space.root_coordinates(pose)
    q[root.nq:] = q_j[root.nq:] + offset[root.nv:]
    assert np.max(np.abs(constraint.residual(robot_i, q, robot_j, q_j))) < 1e-12
    return robot_i.integrate(q, 0.5 * rng.normal(size=robot_i.n))


def test_jacobians_against_differences_on_the_manifold(case, rng):
    robot_i, robot_j, constraint = case
    m = constraint.dimension(robot_i, robot_j)
    for _ in range(4):
        q_i, _, q_j, _ = _states(robot_i, robot_j, rng)
        q_i = _near(robot_i, q_i, robot_j, q_j, constraint, rng)
        J_i, J_j = constraint.jacobians(robot_i, q_i, robot_j, q_j)
        assert J_i.shape == (m, robot_i.n) and J_j.shape == (m, robot_j.n)
        for robot, J, moved in ((robot_i, J_i, 0), (robot_j, J_j, 1)):
            direction = rng.normal(size=robot.n)

            def f(x):
                return constraint.residual(robot_i, x, robot_j, q_j) if moved == 0 else constraint.residual(robot_i, q_i, robot_j, x)

            q = q_i if moved == 0 else q_j
            numeric = (f(robot.integrate(q, EPS * direction)) - f(robot.integrate(q, -EPS * direction))) / (2 * EPS)
            np.testing.assert_allclose(J @ direction, numeric, atol=2e-7)


def test_jacobian_rates_against_differences_along_the_motion(case, rng):
    robot_i, robot_j, constraint = case
    for _ in range(4):
        q_i, v_i, q_j, v_j = _states(robot_i, robot_j, rng)
        q_i = _near(robot_i, q_i, robot_j, q_j, constraint, rng)
        rates = constraint.jacobian_rates(robot_i, q_i, v_i, robot_j, q_j, v_j)
        ahead = constraint.jacobians(robot_i, along(robot_i, q_i, v_i, EPS), robot_j, along(robot_j, q_j, v_j, EPS))
        behind = constraint.jacobians(robot_i, along(robot_i, q_i, v_i, -EPS), robot_j, along(robot_j, q_j, v_j, -EPS))
        for rate, a, b in zip(rates, ahead, behind):
            np.testing.assert_allclose(rate, (a - b) / (2 * EPS), atol=2e-7)
        # terms() is the three at once
        residual, jacobians, together = constraint.terms(robot_i, q_i, v_i, robot_j, q_j, v_j)
        np.testing.assert_allclose(residual, constraint.residual(robot_i, q_i, robot_j, q_j), rtol=0, atol=0)
        for x, y in zip(jacobians + together, constraint.jacobians(robot_i, q_i, robot_j, q_j) + rates):
            np.testing.assert_allclose(x, y, rtol=0, atol=0)
        assert constraint.has_constant_jacobians(robot_i, robot_j) is False


def test_joint_sync_on_roots_is_the_relative_pose_on_the_group(rng):
    a, b = base("a"), base("b", placement((1.0, -0.5, 0.0), (0.0, 0.0, 0.4)))
    sync = JointSynchronization([0.6, -0.3, 0.8])
    for _ in range(5):
        q_a, _, q_b, _ = _states(a, b, rng)
        residual = sync.residual(a, q_a, b, q_b)
        desired = placement((0.6, -0.3, 0.0), (0.0, 0.0, 0.8))
        error = desired.inverse() * b.root_placement(q_b).inverse() * a.root_placement(q_a)
        np.testing.assert_allclose(residual, pin.log6(error).vector[[0, 1, 5]], rtol=0, atol=1e-14)
    # zero exactly where root a sits at the desired pose in root b's frame; offset_at gives that offset
    q_b, _ = random_state(b, rng)
    pose = b.root_placement(q_b) * placement((0.6, -0.3, 0.0), (0.0, 0.0, 0.8))
    q_a = a.configuration_from(root_xyz=pose.translation, root_rpy=pin.rpy.matrixToRpy(pose.rotation))
    assert np.max(np.abs(sync.residual(a, q_a, b, q_b))) < 1e-12
    np.testing.assert_allclose(sync.offset_at(a, q_a, b, q_b), [0.6, -0.3, 0.8], atol=1e-12)
    # the joints' rows of a mobile manipulator are the arm's joint synchronisation, wrapped where continuous
    w_a, w_b = wheeled_arm("a"), wheeled_arm("b")
    q_a, _, q_b, _ = _states(w_a, w_b, rng)
    q_a[4], q_b[4] = 3.0, -3.0
    offset = np.array([0.0, 0.0, 0.0, 0.1, 0.2])
    rows = JointSynchronization(offset).residual(w_a, q_a, w_b, q_b)[3:]
    np.testing.assert_allclose(rows, [6.0 - 0.1 - 2 * np.pi, q_a[5] - q_b[5] - 0.2], atol=1e-14)


def test_joint_sync_refuses_roots_it_cannot_compare():
    planar_six = built_robot("p", pin.JointModelPlanar(), ("root", "j1", "j2", "j3"), (pin.JointModelRY(),) * 3, None)
    with pytest.raises(ConstraintDimensionError, match=r"'f' \(root: free_flyer\) and 'p' \(root: planar\) needs the same kind"):
        JointSynchronization().check(flyer("f"), planar_six)
    with pytest.raises(ConstraintDimensionError, match="root: none, a fixed base"):
        JointSynchronization().check(base("a"), Robot.from_urdf("c", _three_joint_urdf()))
    with pytest.raises(ConstraintDimensionError, match="give the offset as 3 values, the root's pose first"):
        JointSynchronization(0.2).check(base("a"), base("b"))
    with pytest.raises(ConstraintDimensionError, match="z axes must be parallel"):
        JointSynchronization().check(base("a"), base("b", placement(rpy=(0.3, 0.0, 0.0))))
    # a zero offset given as one number is the identity pose
    JointSynchronization(0.0).check(base("a"), base("b"))


def test_wrapped_rows_never_wrap_a_root():
    assert JointSynchronization.wrapped_rows(wheeled_arm("a"), wheeled_arm("b")).tolist() == [False, False, False, True, False]


def _three_joint_urdf():
    import tempfile
    from pathlib import Path

    path = Path(tempfile.mkdtemp()) / "three.urdf"
    links = "".join(
        f"<link name='l{k}'><inertial><mass value='1'/><inertia ixx='1' iyy='1' izz='1' ixy='0' ixz='0' iyz='0'/></inertial></link>"
        for k in range(4)
    )
    joints = "".join(
        f"<joint name='j{k}' type='revolute'><parent link='l{k}'/><child link='l{k + 1}'/><axis xyz='0 0 1'/>"
        "<limit effort='1' velocity='1' lower='-3' upper='3'/></joint>"
        for k in range(3)
    )
    path.write_text(f"<robot name='three'>{links}{joints}</robot>")
    return path
