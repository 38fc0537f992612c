"""Mathematical checks of `formation.constraints` and `formation.linalg`.

* ``jacobians()`` against central finite differences of ``residual()``;
* ``jacobian_rates()`` against central finite differences of ``jacobians()``
  along (q̇_i, q̇_j): J̇ = Σ_k ∂J/∂q_k q̇_k = d/dδ J(q + δ q̇) at δ = 0;
* the damped pseudo-inverse rate against finite differences of the damped
  pseudo-inverse;
* construction errors.
"""

from __future__ import annotations

from formation.example_robots import example_robot_urdf

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from formation.constraints import (
    CONSTRAINT_KINDS,
    Constraint,
    FrameDistance,
    FramePoseOffset,
    FramePositionOffset,
    JointSynchronization,
)
from formation.errors import ConstraintDimensionError, UnknownFrameError
from formation.linalg import damped_pseudo_inverse, damped_pseudo_inverse_rate
from formation.paper import PLANAR_2DOF_URDF
from formation.robot import Robot, placement

FD_STEP = 1e-6
TOLERANCE = 1e-6
N_CONFIGS = 8


# -- helpers ----------------------------------------------------------------------------


def erd_urdf(relative: str) -> Path:
    """An example-robot-data URDF; a missing package fails the test (RobotModelError), never skips."""
    return example_robot_urdf(relative)


URDFS = {
    "planar": lambda: PLANAR_2DOF_URDF,
    "z1": lambda: erd_urdf("z1_description/urdf/z1.urdf"),
    "xarm7": lambda: erd_urdf("xarm_description/urdf/xarm7.urdf"),
    "ur5": lambda: erd_urdf("ur_description/urdf/ur5_robot.urdf"),
    "panda": lambda: erd_urdf("panda_description/urdf/panda.urdf"),
}


def make_robot(kind: str, name: str, xyz, rpy) -> Robot:
    return Robot.from_urdf(name, URDFS[kind](), placement(xyz, rpy))


def relative_error(approx: np.ndarray, exact: np.ndarray) -> float:
    return float(np.linalg.norm(approx - exact) / max(1.0, np.linalg.norm(exact)))


def fd_jacobians(constraint: Constraint, ri: Robot, qi, rj: Robot, qj, step=FD_STEP):
    """Central differences of residual() in q_i and in q_j."""
    m = constraint.dimension(ri, rj)
    out = []
    for which, (robot, q) in enumerate(((ri, qi), (rj, qj))):
        J = np.empty((m, robot.n))
        for k in range(robot.n):
            e = np.zeros(robot.n)
            e[k] = step
            if which == 0:
                plus = constraint.residual(ri, qi + e, rj, qj)
                minus = constraint.residual(ri, qi - e, rj, qj)
            else:
                plus = constraint.residual(ri, qi, rj, qj + e)
                minus = constraint.residual(ri, qi, rj, qj - e)
            J[:, k] = (plus - minus) / (2 * step)
        out.append(J)
    return tuple(out)


def fd_jacobian_rates(constraint: Constraint, ri: Robot, qi, vi, rj: Robot, qj, vj, step=FD_STEP):
    """Central difference of jacobians() along the motion (q_i + δ v_i, q_j + δ v_j)."""
    plus = constraint.jacobians(ri, qi + step * vi, rj, qj + step * vj)
    minus = constraint.jacobians(ri, qi - step * vi, rj, qj - step * vj)
    return tuple((p - m) / (2 * step) for p, m in zip(plus, minus))


def random_configuration(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    lower, upper = robot.position_limits
    lower = np.maximum(lower, -np.pi)
    upper = np.minimum(upper, np.pi)
    return rng.uniform(lower, upper)


# -- the cases ------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    id: str
    constraint_factory: object  # () -> Constraint
    robot_i: tuple  # (kind, xyz, rpy)
    robot_j: tuple


BASE_A = ((0.3, -0.5, 0.2), (0.2, -0.4, 1.1))
BASE_B = ((-0.7, 1.2, 0.9), (np.pi, 0.3, -0.6))
BASE_C = ((1.5, 0.4, -0.3), (np.pi / 2, 0.0, 0.3))
BASE_D = ((0.0, -1.0, 0.5), (-0.9, 1.2, 2.5))

CASES = [
    Case("sync-zero-planar", lambda: JointSynchronization(), ("planar", *BASE_A), ("planar", *BASE_B)),
    Case(
        "sync-vector-offset-planar",
        lambda: JointSynchronization([0.3, -1.1]),
        ("planar", *BASE_C),
        ("planar", *BASE_A),
    ),
    Case("sync-scalar-offset-ur5", lambda: JointSynchronization(0.25), ("ur5", *BASE_B), ("ur5", *BASE_D)),
    Case(
        "sync-vector-offset-ur5",
        lambda: JointSynchronization([0.1, -0.2, 0.3, -0.4, 0.5, -0.6]),
        ("ur5", *BASE_A),
        ("ur5", *BASE_C),
    ),
    Case(
        "offset-xyz-planar-planar",
        lambda: FramePositionOffset("tool", "tool", (0.1, -0.3, 0.2), "xyz"),
        ("planar", *BASE_A),
        ("planar", *BASE_B),
    ),
    Case(
        "offset-xz-planar-planar",
        lambda: FramePositionOffset("tool", "tool", (0.4, 0.0, -0.1), "xz"),
        ("planar", *BASE_C),
        ("planar", *BASE_D),
    ),
    Case(
        "offset-xyz-planar-ur5",
        lambda: FramePositionOffset("tool", "tool0", (0.0, 0.5, 0.0), "xyz"),
        ("planar", *BASE_B),
        ("ur5", *BASE_A),
    ),
    Case(
        "offset-xz-ur5-planar",
        lambda: FramePositionOffset("tool0", "tool", (0.2, 0.0, 0.3), "xz"),
        ("ur5", *BASE_D),
        ("planar", *BASE_C),
    ),
    Case(
        "offset-zx-ur5-panda",
        lambda: FramePositionOffset("tool0", "panda_hand_tcp", (0.2, 0.3), "zx"),
        ("ur5", *BASE_C),
        ("panda", *BASE_B),
    ),
    Case(
        "offset-xyz-z1-xarm7",
        lambda: FramePositionOffset("gripperStator", "link_eef", (0.05, -0.2, 0.1), "xyz"),
        ("z1", *BASE_A),
        ("xarm7", *BASE_D),
    ),
    Case(
        "offset-y-xarm7-z1",
        lambda: FramePositionOffset("link_eef", "gripperMover", (0.3,), "y"),
        ("xarm7", *BASE_C),
        ("z1", *BASE_B),
    ),
    Case(
        "pose-ur5-panda",
        lambda: FramePoseOffset("tool0", "panda_hand_tcp", (0.1, -0.2, 0.3), (0.3, -0.5, 1.2)),
        ("ur5", *BASE_A),
        ("panda", *BASE_C),
    ),
    Case(
        "pose-z1-xarm7",
        lambda: FramePoseOffset("gripperStator", "link_eef", (0.0, 0.0, 0.05), (np.pi, 0.0, 0.0)),
        ("z1", *BASE_B),
        ("xarm7", *BASE_D),
    ),
    Case("distance-planar-planar", lambda: FrameDistance("tool", "tool", 0.7), ("planar", *BASE_A), ("planar", *BASE_B)),
    Case("distance-ur5-panda", lambda: FrameDistance("tool0", "panda_hand_tcp", 0.4), ("ur5", *BASE_C), ("panda", *BASE_A)),
    Case("distance-z1-xarm7", lambda: FrameDistance("gripperStator", "link_eef", 1.1), ("z1", *BASE_D), ("xarm7", *BASE_B)),
    Case(
        "offset-xyz-panda-ur5-mid-chain",
        lambda: FramePositionOffset("panda_link4", "wrist_1_link", (0.1, 0.1, 0.1), "xyz"),
        ("panda", *BASE_D),
        ("ur5", *BASE_B),
    ),
]


def build(case: Case):
    ri = make_robot(case.robot_i[0], "i", case.robot_i[1], case.robot_i[2])
    rj = make_robot(case.robot_j[0], "j", case.robot_j[1], case.robot_j[2])
    constraint = case.constraint_factory()
    constraint.check(ri, rj)
    return constraint, ri, rj


def test_every_constraint_kind_is_covered():
    covered = {type(case.constraint_factory()) for case in CASES}
    assert covered == set(CONSTRAINT_KINDS.values())
    for kind, cls in CONSTRAINT_KINDS.items():
        assert cls.kind == kind


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_jacobians_match_finite_differences(case):
    constraint, ri, rj = build(case)
    rng = np.random.default_rng(100 + CASES.index(case))
    m = constraint.dimension(ri, rj)
    worst = 0.0
    for _ in range(N_CONFIGS):
        qi, qj = random_configuration(ri, rng), random_configuration(rj, rng)
        assert constraint.residual(ri, qi, rj, qj).shape == (m,)
        J_i, J_j = constraint.jacobians(ri, qi, rj, qj)
        assert J_i.shape == (m, ri.n) and J_j.shape == (m, rj.n)
        fd_i, fd_j = fd_jacobians(constraint, ri, qi, rj, qj)
        worst = max(worst, relative_error(J_i, fd_i), relative_error(J_j, fd_j))
    assert worst < TOLERANCE, worst


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_jacobian_rates_match_finite_differences(case):
    constraint, ri, rj = build(case)
    rng = np.random.default_rng(200 + CASES.index(case))
    worst = 0.0
    for _ in range(N_CONFIGS):
        qi, qj = random_configuration(ri, rng), random_configuration(rj, rng)
        vi, vj = rng.uniform(-2.0, 2.0, ri.n), rng.uniform(-2.0, 2.0, rj.n)
        R_i, R_j = constraint.jacobian_rates(ri, qi, vi, rj, qj, vj)
        fd_i, fd_j = fd_jacobian_rates(constraint, ri, qi, vi, rj, qj, vj)
        assert R_i.shape == fd_i.shape and R_j.shape == fd_j.shape
        worst = max(worst, relative_error(R_i, fd_i), relative_error(R_j, fd_j))
    assert worst < TOLERANCE, worst


@pytest.mark.parametrize(
    "case", [c for c in CASES if c.id.startswith("offset")], ids=lambda c: c.id
)
def test_frame_offset_residual_is_world_frame_difference(case):
    """f = S (p_i − p_j − d) with p from the base-frame placement and world_T_base applied by hand."""
    constraint, ri, rj = build(case)
    rng = np.random.default_rng(300 + CASES.index(case))
    rows = ["xyz".index(a) for a in constraint.axes]
    for _ in range(3):
        qi, qj = random_configuration(ri, rng), random_configuration(rj, rng)
        p = []
        for robot, q, frame in ((ri, qi, constraint.frame_i), (rj, qj, constraint.frame_j)):
            model = pin.buildModelFromUrdf(str(robot.urdf_path))
            data = model.createData()
            pin.framesForwardKinematics(model, data, q)
            try:
                fid = model.getFrameId(frame)
            except ValueError:  # a link and its fixed joint share the name (Z1): the link
                fid = model.getFrameId(frame, pin.FrameType.BODY)
            p_base = data.oMf[fid].translation
            p.append(robot.base_placement.rotation @ p_base + robot.base_placement.translation)
        expected = (p[0] - p[1])[rows] - constraint.offset
        np.testing.assert_allclose(constraint.residual(ri, qi, rj, qj), expected, rtol=0, atol=1e-12)


def test_joint_sync_residual_and_constant_jacobians():
    ri = make_robot("planar", "a", *BASE_A)
    rj = make_robot("planar", "b", *BASE_B)
    c = JointSynchronization([0.3, -1.1])
    qi, qj = np.array([0.5, 0.2]), np.array([-0.4, 1.0])
    np.testing.assert_allclose(c.residual(ri, qi, rj, qj), qi - qj - np.array([0.3, -1.1]))
    J_i, J_j = c.jacobians(ri, qi, rj, qj)
    np.testing.assert_array_equal(J_i, np.eye(2))
    np.testing.assert_array_equal(J_j, -np.eye(2))
    assert c.constant_jacobians
    assert not FramePositionOffset.constant_jacobians


def test_finite_difference_check_detects_a_wrong_rate():
    """Guard: the rate check is sensitive; J̇ with the sign of v flipped fails it."""
    constraint, ri, rj = build(CASES[6])
    rng = np.random.default_rng(7)
    qi, qj = random_configuration(ri, rng), random_configuration(rj, rng)
    vi, vj = rng.uniform(-2, 2, ri.n), rng.uniform(-2, 2, rj.n)
    R_i, R_j = constraint.jacobian_rates(ri, qi, -vi, rj, qj, -vj)
    fd_i, fd_j = fd_jacobian_rates(constraint, ri, qi, vi, rj, qj, vj)
    assert max(relative_error(R_i, fd_i), relative_error(R_j, fd_j)) > 1e-2


# -- damped pseudo-inverse rate -------------------------------------------------------


def _well_conditioned(rng: np.random.Generator, m: int, n: int) -> np.ndarray:
    U, _ = np.linalg.qr(rng.standard_normal((m, m)))
    V, _ = np.linalg.qr(rng.standard_normal((n, n)))
    S = np.zeros((m, n))
    k = min(m, n)
    S[np.arange(k), np.arange(k)] = rng.uniform(0.5, 2.0, k)
    return U @ S @ V.T


@pytest.mark.parametrize("shape", [(3, 5), (4, 4), (6, 3), (1, 4), (5, 1)], ids=str)
@pytest.mark.parametrize("damping", [0.0, 0.1])
def test_damped_pseudo_inverse_rate_matches_finite_differences(shape, damping):
    rng = np.random.default_rng(400 + shape[0] * 10 + shape[1])
    worst = 0.0
    for _ in range(5):
        J = _well_conditioned(rng, *shape)
        J_dot = rng.standard_normal(shape)
        rate = damped_pseudo_inverse_rate(J, J_dot, damping)
        assert rate.shape == (shape[1], shape[0])
        fd = (
            damped_pseudo_inverse(J + FD_STEP * J_dot, damping)
            - damped_pseudo_inverse(J - FD_STEP * J_dot, damping)
        ) / (2 * FD_STEP)
        worst = max(worst, relative_error(rate, fd))
    assert worst < TOLERANCE, worst


@pytest.mark.parametrize("shape", [(3, 5), (4, 4), (6, 3)], ids=str)
def test_undamped_pseudo_inverse_is_moore_penrose(shape):
    rng = np.random.default_rng(500 + shape[0])
    J = _well_conditioned(rng, *shape)
    np.testing.assert_allclose(damped_pseudo_inverse(J, 0.0), np.linalg.pinv(J), atol=1e-12)


def test_damped_pseudo_inverse_formula():
    rng = np.random.default_rng(501)
    for shape in ((3, 5), (6, 3)):
        J = _well_conditioned(rng, *shape)
        mu = 0.1
        m, n = shape
        expected = (
            J.T @ np.linalg.inv(J @ J.T + mu**2 * np.eye(m))
            if m <= n
            else np.linalg.inv(J.T @ J + mu**2 * np.eye(n)) @ J.T
        )
        np.testing.assert_allclose(damped_pseudo_inverse(J, mu), expected, atol=1e-12)
        # Both forms are the same matrix: (JᵀJ + μ²I)⁻¹Jᵀ = Jᵀ(JJᵀ + μ²I)⁻¹.
        other = np.linalg.inv(J.T @ J + mu**2 * np.eye(n)) @ J.T
        np.testing.assert_allclose(expected, other, atol=1e-12)


# -- bad construction -----------------------------------------------------------------


def test_joint_sync_between_different_joint_counts_raises():
    planar = make_robot("planar", "planar", *BASE_A)
    ur5 = make_robot("ur5", "ur5", *BASE_B)
    with pytest.raises(ConstraintDimensionError) as info:
        JointSynchronization().check(planar, ur5)
    assert "'planar'" in str(info.value) and "'ur5'" in str(info.value)
    with pytest.raises(ConstraintDimensionError):
        JointSynchronization().check(ur5, planar)


def test_joint_sync_offset_of_wrong_length_raises():
    a, b = make_robot("planar", "a", *BASE_A), make_robot("planar", "b", *BASE_B)
    with pytest.raises(ConstraintDimensionError):
        JointSynchronization([0.1, 0.2, 0.3]).check(a, b)
    with pytest.raises(ConstraintDimensionError):
        JointSynchronization(np.zeros((2, 2)))


@pytest.mark.parametrize("side", ["i", "j"])
def test_unknown_frame_raises_and_lists_valid_frames(side):
    planar = make_robot("planar", "planar", *BASE_A)
    ur5 = make_robot("ur5", "ur5", *BASE_B)
    if side == "i":
        constraint, culprit = FramePositionOffset("no_such_frame", "tool0"), planar
    else:
        constraint, culprit = FramePositionOffset("tool", "no_such_frame"), ur5
    with pytest.raises(UnknownFrameError) as info:
        constraint.check(planar, ur5)
    message = str(info.value)
    assert "no_such_frame" in message
    for frame in culprit.frame_names:
        assert repr(frame) in message


@pytest.mark.parametrize("axes", ["xw", "", "xx", "xyzx", "XY", ["x", "q"]])
def test_bad_axes_raise(axes):
    with pytest.raises(ConstraintDimensionError):
        FramePositionOffset("tool", "tool", axes=axes)


def test_bad_offset_shape_raises():
    with pytest.raises(ConstraintDimensionError):
        FramePositionOffset("tool", "tool", offset=(0.1, 0.2), axes="xyz")
    with pytest.raises(ConstraintDimensionError):
        FramePositionOffset("tool", "tool", offset=(0.1, 0.2, 0.3, 0.4), axes="xz")
    # Three entries with two axes are read as (x, y, z) and the constrained ones picked.
    np.testing.assert_array_equal(
        FramePositionOffset("tool", "tool", offset=(0.1, 0.2, 0.3), axes="zx").offset, [0.3, 0.1]
    )


def test_frame_pose_residual_vanishes_at_the_desired_pose():
    rng = np.random.default_rng(7)
    ri = make_robot("ur5", "i", *BASE_A)
    rj = make_robot("panda", "j", *BASE_C)
    qi, qj = random_configuration(ri, rng), random_configuration(rj, rng)
    # Ask for exactly the relative pose the robots are in: the residual is zero.
    j_T_i = rj.frame_placement(qj, "panda_hand_tcp").inverse() * ri.frame_placement(qi, "tool0")
    constraint = FramePoseOffset("tool0", "panda_hand_tcp", j_T_i.translation, pin.rpy.matrixToRpy(j_T_i.rotation))
    np.testing.assert_allclose(constraint.residual(ri, qi, rj, qj), 0.0, atol=1e-9)
    # A 0.1 m shift of the desired position along frame_j's x shows up as 0.1 m in the residual.
    shifted = FramePoseOffset("tool0", "panda_hand_tcp", j_T_i.translation + np.array([0.1, 0.0, 0.0]), pin.rpy.matrixToRpy(j_T_i.rotation))
    assert np.linalg.norm(shifted.residual(ri, qi, rj, qj)[:3]) == pytest.approx(0.1, rel=1e-9)


def sixth_order_jacobian_rates(constraint, ri, qi, vi, rj, qj, vj, step=1e-3):
    """d/dδ jacobians(q_i + δ v_i, q_j + δ v_j) at δ = 0, sixth-order central difference (truncation O(step⁶))."""
    at = {k: constraint.jacobians(ri, qi + k * step * vi, rj, qj + k * step * vj) for k in (-3, -2, -1, 1, 2, 3)}
    weights = {-3: -1, -2: 9, -1: -45, 1: 45, 2: -9, 3: 1}
    return tuple(sum(w * at[k][side] for k, w in weights.items()) / (60 * step) for side in (0, 1))


def near_desired_pose(constraint_case, rng, angle):
    """A pose constraint whose desired pose is the current one turned by ``angle`` rad: E is that close to I."""
    constraint, ri, rj = build(constraint_case)
    qi, qj = random_configuration(ri, rng), random_configuration(rj, rng)
    j_T_i = rj.frame_placement(qj, constraint.frame_j).inverse() * ri.frame_placement(qi, constraint.frame_i)
    axis = rng.normal(size=3)
    desired = j_T_i * pin.SE3(pin.exp3(angle * axis / np.linalg.norm(axis)), 1e-3 * rng.normal(size=3))
    near = FramePoseOffset(constraint.frame_i, constraint.frame_j, desired.translation, pin.rpy.matrixToRpy(desired.rotation))
    return near, ri, qi, rj, qj


@pytest.mark.parametrize("case", [c for c in CASES if c.id.startswith("pose")], ids=lambda c: c.id)
@pytest.mark.parametrize("angle", [None, 0.0, 3e-4, 3e-3, 0.05])
def test_frame_pose_rates_are_exact(case, angle):
    """J̇ in closed form: 1e-7 from the central difference (its O(h²) + ε/h error), 1e-9 from a
    sixth-order one; also near convergence (E close to I, ``angle`` rad), where the formation runs."""
    rng = np.random.default_rng(400 + CASES.index(case) + int(1e5 * (angle or 0)))
    for _ in range(4):
        if angle is None:
            constraint, ri, rj = build(case)
            qi, qj = random_configuration(ri, rng), random_configuration(rj, rng)
        else:
            constraint, ri, qi, rj, qj = near_desired_pose(case, rng, angle)
        vi, vj = rng.uniform(-2.0, 2.0, ri.n), rng.uniform(-2.0, 2.0, rj.n)
        exact = constraint.jacobian_rates(ri, qi, vi, rj, qj, vj)
        central = fd_jacobian_rates(constraint, ri, qi, vi, rj, qj, vj)
        sixth = sixth_order_jacobian_rates(constraint, ri, qi, vi, rj, qj, vj)
        for side in (0, 1):
            assert relative_error(exact[side], central[side]) < 1e-7
            assert relative_error(exact[side], sixth[side]) < 1e-9


@pytest.mark.parametrize("case", [c for c in CASES if c.id.startswith("pose")], ids=lambda c: c.id)
@pytest.mark.parametrize("angle", [0.0, 2e-4, 1e-3, 5e-3])
def test_frame_pose_jacobians_near_convergence(case, angle):
    """∂f/∂q to 1e-8 where E is near I: the band where ``pin.Jlog6`` (4.1) cancels."""
    rng = np.random.default_rng(500 + CASES.index(case) + int(1e5 * angle))
    for _ in range(4):
        constraint, ri, qi, rj, qj = near_desired_pose(case, rng, angle)
        J_i, J_j = constraint.jacobians(ri, qi, rj, qj)
        fd_i, fd_j = fd_jacobians(constraint, ri, qi, rj, qj)
        assert relative_error(J_i, fd_i) < 1e-8 and relative_error(J_j, fd_j) < 1e-8


# -- distance ----------------------------------------------------------------------------


@pytest.mark.parametrize("case", [c for c in CASES if c.id.startswith("distance")], ids=lambda c: c.id)
def test_distance_residual_is_the_frames_world_distance(case):
    constraint, ri, rj = build(case)
    rng = np.random.default_rng(500 + CASES.index(case))
    for _ in range(N_CONFIGS):
        qi, qj = random_configuration(ri, rng), random_configuration(rj, rng)
        delta = ri.frame_placement(qi, constraint.frame_i).translation - rj.frame_placement(qj, constraint.frame_j).translation
        residual = constraint.residual(ri, qi, rj, qj)
        assert residual.shape == (1,)
        assert residual[0] == pytest.approx(np.linalg.norm(delta) - constraint.distance, abs=1e-12)
        # its gradient is along the frames' direction: moving p_i along u changes f at unit rate
        J_i, _ = constraint.jacobians(ri, qi, rj, qj)
        world = ri.frame_jacobian(qi, constraint.frame_i)[:3]
        assert np.allclose(J_i[0], (delta / np.linalg.norm(delta)) @ world, atol=1e-12)


@pytest.mark.parametrize("distance", [0.0, -0.3, float("nan"), float("inf")])
def test_distance_must_be_positive(distance):
    with pytest.raises(ConstraintDimensionError, match="positive number of metres"):
        FrameDistance("tool", "tool", distance)


def test_jacobians_at_many_samples_equal_each_one():
    """Constraint.jacobians_many (frames evaluated for all rows in one call where a kind overrides it) equals
    jacobians row by row, for every kind, on arms of different models and on robots with roots."""
    from formation.constraints import FrameDistance, FramePoseOffset, FramePositionOffset, JointSynchronization
    from formation.example_robots import example_robot_urdf
    from formation.robot import Robot
    from moving_teams import mobile_arm, random_state

    rng = np.random.default_rng(3)
    panda = Robot.from_urdf("panda", example_robot_urdf("panda_description/urdf/panda.urdf"),
                            locked_joints={"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02})
    ur5 = Robot.from_urdf("ur5", example_robot_urdf("ur_description/urdf/ur5_robot.urdf"),
                          pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, 0.7), np.array([0.6, -0.2, 0.1])))
    a, b = mobile_arm("a"), mobile_arm("b")
    cases = [
        (FramePositionOffset("panda_hand_tcp", "tool0", offset=(0.0, 0.25, 0.1)), panda, ur5),
        (FramePositionOffset("panda_hand_tcp", "tool0", axes="xz"), panda, ur5),
        (FrameDistance("panda_hand_tcp", "tool0", 0.4), panda, ur5),
        (FramePoseOffset("panda_hand_tcp", "tool0"), panda, ur5),
        (FrameDistance("tool", "tool", 0.5), a, b),
        (JointSynchronization(), a, b),
    ]
    for constraint, robot_i, robot_j in cases:
        q_i = np.array([random_state(robot_i, rng)[0] for _ in range(12)])
        q_j = np.array([random_state(robot_j, rng)[0] for _ in range(12)])
        many = constraint.jacobians_many(robot_i, q_i, robot_j, q_j)
        m = constraint.dimension(robot_i, robot_j)
        assert many[0].shape == (12, m, robot_i.n) and many[1].shape == (12, m, robot_j.n)
        for k in range(12):
            one = constraint.jacobians(robot_i, q_i[k], robot_j, q_j[k])
            for got, want in zip(many, one):
                np.testing.assert_allclose(got[k], want, rtol=0, atol=1e-12, err_msg=repr(constraint))
