"""Mathematical checks of `formation.robot.Robot` dynamics (eq. 1: H q̈ + C q̇ + G = u).

* The planar 2-DOF arm against its closed-form Lagrangian dynamics, derived here
  from the URDF's parameters (parsed with xml.etree, not through Pinocchio).
* Ḣ − 2C skew-symmetric (planar arm and UR5 from example-robot-data).
* Base placement: G equals the gradient of the world-frame potential energy.
"""

from __future__ import annotations

from formation.example_robots import example_robot_urdf

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from formation.paper import PLANAR_2DOF_URDF
from formation.robot import WORLD_GRAVITY, Robot, placement

G_ACC = 9.81
N_STATES = 25


# -- helpers ----------------------------------------------------------------------------


def ur5_urdf() -> Path:
    """A missing example-robot-data fails the test (RobotModelError), never skips."""
    return example_robot_urdf("ur_description/urdf/ur5_robot.urdf")


def _floats(text: str) -> np.ndarray:
    return np.array([float(x) for x in text.split()])


def planar_parameters(path: Path = PLANAR_2DOF_URDF) -> dict[str, float]:
    """Masses, COM offsets, iyy inertias and l1 of the planar arm, read from the URDF text.

    Also asserts the structure the closed form below relies on: both joints
    revolute about -y, the shoulder at the base origin, the elbow on link 1's
    x axis, COMs on the links' x axes, diagonal inertia tensors.
    """
    root = ET.parse(path).getroot()
    links = {link.get("name"): link for link in root.findall("link")}
    joints = {joint.get("name"): joint for joint in root.findall("joint")}

    def origin_xyz(element) -> np.ndarray:
        origin = element.find("origin")
        return np.zeros(3) if origin is None else _floats(origin.get("xyz", "0 0 0"))

    def origin_rpy(element) -> np.ndarray:
        origin = element.find("origin")
        return np.zeros(3) if origin is None else _floats(origin.get("rpy", "0 0 0"))

    out: dict[str, float] = {}
    for joint_name, child in (("shoulder", "link1"), ("elbow", "link2")):
        joint = joints[joint_name]
        assert joint.get("type") == "revolute"
        assert joint.find("child").get("link") == child
        np.testing.assert_array_equal(_floats(joint.find("axis").get("xyz")), [0.0, -1.0, 0.0])
        np.testing.assert_array_equal(origin_rpy(joint), np.zeros(3))
    assert joints["shoulder"].find("parent").get("link") == "base_link"
    assert joints["elbow"].find("parent").get("link") == "link1"
    np.testing.assert_array_equal(origin_xyz(joints["shoulder"]), np.zeros(3))
    elbow = origin_xyz(joints["elbow"])
    assert elbow[1] == 0.0 and elbow[2] == 0.0 and elbow[0] > 0.0
    out["l1"] = elbow[0]
    tool = origin_xyz(joints["tool_joint"])
    assert tool[1] == 0.0 and tool[2] == 0.0
    out["l2"] = tool[0]

    for k, link_name in ((1, "link1"), (2, "link2")):
        inertial = links[link_name].find("inertial")
        com = origin_xyz(inertial)
        assert com[1] == 0.0 and com[2] == 0.0
        np.testing.assert_array_equal(origin_rpy(inertial), np.zeros(3))
        inertia = inertial.find("inertia")
        for off in ("ixy", "ixz", "iyz"):
            assert float(inertia.get(off)) == 0.0
        out[f"m{k}"] = float(inertial.find("mass").get("value"))
        out[f"r{k}"] = com[0]
        out[f"I{k}"] = float(inertia.get("iyy"))
    return out


# Closed-form dynamics of the two-link arm in the base x-z plane.
#
# A rotation by q about -y maps x to (cos q, 0, sin q): positive angles lift
# the link towards +z. With c1 = cos q1, c12 = cos(q1 + q2), ...:
#   COM1 = r1 (c1, s1),  COM2 = l1 (c1, s1) + r2 (c12, s12)    [(x, z) of the base]
# the angular velocities are q̇1 and q̇1 + q̇2 about -y (moments iyy about the COMs), so
#   T = ½ q̇ᵀ H q̇,  V = g (m1 r1 s1 + m2 (l1 s1 + r2 s12)).


def closed_form_H(p, q):
    c2 = np.cos(q[1])
    h11 = p["I1"] + p["I2"] + p["m1"] * p["r1"] ** 2 + p["m2"] * (
        p["l1"] ** 2 + p["r2"] ** 2 + 2 * p["l1"] * p["r2"] * c2
    )
    h12 = p["I2"] + p["m2"] * (p["r2"] ** 2 + p["l1"] * p["r2"] * c2)
    h22 = p["I2"] + p["m2"] * p["r2"] ** 2
    return np.array([[h11, h12], [h12, h22]])


def closed_form_C(p, q, v):
    # Christoffel symbols of H: only ∂H11/∂q2 = 2h and ∂H12/∂q2 = h are non-zero.
    h = -p["m2"] * p["l1"] * p["r2"] * np.sin(q[1])
    return np.array([[h * v[1], h * (v[0] + v[1])], [-h * v[0], 0.0]])


def closed_form_G(p, q):
    c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
    g1 = G_ACC * (p["m1"] * p["r1"] * c1 + p["m2"] * (p["l1"] * c1 + p["r2"] * c12))
    g2 = G_ACC * p["m2"] * p["r2"] * c12
    return np.array([g1, g2])


def random_states(robot: Robot, seed: int, count: int = N_STATES):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = rng.uniform(-np.pi, np.pi, robot.n)
        v = rng.uniform(-8.0, 8.0, robot.n)
        yield q, v, rng


@pytest.fixture(scope="module")
def params():
    return planar_parameters()


@pytest.fixture(scope="module")
def planar():
    return Robot.from_urdf("planar", PLANAR_2DOF_URDF)


@pytest.fixture(scope="module")
def ur5():
    return Robot.from_urdf("ur5", ur5_urdf())


# -- closed form ------------------------------------------------------------------------


def test_parsed_parameters_match_documentation(params):
    # The URDF's header documents these; a silent edit of either would show here.
    assert params["l1"] == pytest.approx(0.40) and params["l2"] == pytest.approx(0.30)
    assert params["m1"] == pytest.approx(2.0) and params["m2"] == pytest.approx(1.2)
    assert params["r1"] == pytest.approx(0.20) and params["r2"] == pytest.approx(0.15)
    assert params["I1"] == pytest.approx(2.0 * (0.16 + 0.0025) / 12, rel=1e-9)
    assert params["I2"] == pytest.approx(1.2 * (0.09 + 0.0025) / 12, rel=1e-9)


def test_planar_tool_position_sign_convention(planar, params):
    """Tip at (l1 c1 + l2 c12, 0, l1 s1 + l2 s12): confirms the -y axis convention."""
    for q, _, _ in random_states(planar, seed=1):
        l1, l2 = params["l1"], params["l2"]
        expected = np.array(
            [
                l1 * np.cos(q[0]) + l2 * np.cos(q[0] + q[1]),
                0.0,
                l1 * np.sin(q[0]) + l2 * np.sin(q[0] + q[1]),
            ]
        )
        np.testing.assert_allclose(planar.frame_position(q, "tool"), expected, rtol=0, atol=1e-12)


def test_planar_mass_matrix_closed_form(planar, params):
    worst = 0.0
    for q, _, _ in random_states(planar, seed=2):
        err = np.abs(planar.mass_matrix(q) - closed_form_H(params, q)).max()
        worst = max(worst, err)
    assert worst < 1e-9, worst


def test_planar_mass_matrix_is_symmetric(planar):
    for q, _, _ in random_states(planar, seed=3):
        H = planar.mass_matrix(q)
        np.testing.assert_array_equal(H, H.T)
        assert np.all(np.linalg.eigvalsh(H) > 0)


def test_planar_coriolis_closed_form(planar, params):
    worst = 0.0
    for q, v, _ in random_states(planar, seed=4):
        err = np.abs(planar.coriolis_matrix(q, v) - closed_form_C(params, q, v)).max()
        worst = max(worst, err)
    assert worst < 1e-9, worst


def test_planar_gravity_closed_form(planar, params):
    worst = 0.0
    for q, _, _ in random_states(planar, seed=5):
        err = np.abs(planar.gravity_torque(q) - closed_form_G(params, q)).max()
        worst = max(worst, err)
    assert worst < 1e-9, worst


def test_planar_forward_dynamics_closed_form(planar, params):
    worst = 0.0
    for q, v, rng in random_states(planar, seed=6):
        u = rng.uniform(-1.0, 1.0, 2) * planar.effort_limit
        rhs = u - closed_form_C(params, q, v) @ v - closed_form_G(params, q)
        expected = np.linalg.solve(closed_form_H(params, q), rhs)
        got = planar.forward_dynamics(q, v, u)
        worst = max(worst, np.abs(got - expected).max() / max(1.0, np.abs(expected).max()))
    assert worst < 1e-9, worst


def test_planar_closed_form_is_nontrivial(params):
    """Guard: the closed-form C and G are not (near) zero at the sampled states, so the comparisons bite."""
    rng = np.random.default_rng(7)
    q = rng.uniform(-np.pi, np.pi, 2)
    v = rng.uniform(-8, 8, 2)
    assert np.abs(closed_form_C(params, q, v)).max() > 1e-2
    assert np.abs(closed_form_G(params, q)).max() > 1e-1


# -- Ḣ − 2C skew-symmetric -----------------------------------------------------------


def _skew_defect(robot: Robot, q: np.ndarray, v: np.ndarray, step: float = 1e-6) -> float:
    H_dot = (robot.mass_matrix(q + step * v) - robot.mass_matrix(q - step * v)) / (2 * step)
    N = H_dot - 2.0 * robot.coriolis_matrix(q, v)
    return float(np.linalg.norm(N + N.T))


@pytest.mark.parametrize("which", ["planar", "ur5"])
def test_hdot_minus_2c_is_skew(which, request):
    robot = request.getfixturevalue(which)
    worst = 0.0
    for q, v, _ in random_states(robot, seed=8):
        worst = max(worst, _skew_defect(robot, q, v))
    assert worst < 1e-6, worst


def test_skew_check_detects_a_wrong_factorisation(planar, params):
    """Guard: another C with the same C q̇ but Ḣ − 2C not skew fails the check by far.

    C' = [[2h q̇2, h q̇2], [−h q̇1, 0]] gives C' q̇ = C q̇, but is not the Christoffel form.
    """
    rng = np.random.default_rng(9)
    q, v = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-8, 8, 2)
    h = -params["m2"] * params["l1"] * params["r2"] * np.sin(q[1])
    wrong = np.array([[2 * h * v[1], h * v[1]], [-h * v[0], 0.0]])
    np.testing.assert_allclose(wrong @ v, closed_form_C(params, q, v) @ v, atol=1e-12)
    step = 1e-6
    H_dot = (planar.mass_matrix(q + step * v) - planar.mass_matrix(q - step * v)) / (2 * step)
    N = H_dot - 2.0 * wrong
    assert np.linalg.norm(N + N.T) > 1e-2


# -- base placement -------------------------------------------------------------------


BASE_PLACEMENTS = [
    ((0.0, 0.0, 0.0), (np.pi / 2, 0.0, 0.3)),
    ((0.3, -0.2, 1.0), (0.4, -0.7, 0.3)),
    ((0.0, 0.5, 2.0), (np.pi, 0.0, 0.0)),  # upside down
    ((1.0, 0.0, 0.0), (0.0, np.pi / 2, -1.1)),
]


def _world_potential(model: pin.Model, data: pin.Data, base: pin.SE3, q: np.ndarray) -> float:
    com_base = pin.centerOfMass(model, data, q)
    com_world = base.rotation @ com_base + base.translation
    # data.mass[0]: the mass of the moving bodies that centerOfMass averages over
    # (a body welded to the universe, like UR5's base_link, is not included; it
    # does not move, so it adds nothing to the gradient).
    return data.mass[0] * G_ACC * com_world[2]


@pytest.mark.parametrize("xyz, rpy", BASE_PLACEMENTS)
@pytest.mark.parametrize("which", ["planar", "ur5"])
def test_gravity_is_gradient_of_world_potential(which, xyz, rpy):
    path = PLANAR_2DOF_URDF if which == "planar" else ur5_urdf()
    base = placement(xyz, rpy)
    robot = Robot.from_urdf(which, path, base)
    # An independent model: only its kinematics and masses are used.
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    step = 1e-5
    worst = 0.0
    for q, _, _ in random_states(robot, seed=10, count=10):
        grad = np.empty(robot.n)
        for k in range(robot.n):
            e = np.zeros(robot.n)
            e[k] = step
            grad[k] = (
                _world_potential(model, data, base, q + e) - _world_potential(model, data, base, q - e)
            ) / (2 * step)
        G = robot.gravity_torque(q)
        worst = max(worst, np.abs(G - grad).max() / max(1.0, np.abs(grad).max()))
    assert worst < 1e-7, worst


def test_rotated_base_changes_gravity():
    """Guard: the rotated bases above really change G (so ignoring the rotation would fail)."""
    upright = Robot.from_urdf("a", ur5_urdf())
    q = np.random.default_rng(11).uniform(-np.pi, np.pi, upright.n)
    for xyz, rpy in BASE_PLACEMENTS:
        tilted = Robot.from_urdf("b", ur5_urdf(), placement(xyz, rpy))
        assert np.abs(tilted.gravity_torque(q) - upright.gravity_torque(q)).max() > 1e-1
        np.testing.assert_allclose(
            tilted.model.gravity.linear, tilted.base_placement.rotation.T @ WORLD_GRAVITY, atol=1e-15
        )


def test_planar_base_rotated_into_horizontal_plane_has_no_gravity_torque():
    """rpy=(π/2, 0, 0.3) turns the arm's x-z plane horizontal: gravity is along the joint axes."""
    robot = Robot.from_urdf("p", PLANAR_2DOF_URDF, placement((0, 0, 0), (np.pi / 2, 0.0, 0.3)))
    for q, _, _ in random_states(robot, seed=12):
        np.testing.assert_allclose(robot.gravity_torque(q), 0.0, atol=1e-12)
