"""Model defects refused when the URDF is loaded, at ``robots[k].urdf`` and naming the link (formation.model_checks).

The reproducers: the ``min`` scenario (two planar arms, tracking, constant goal, 0.2 s) whose
second arm's forearm has zero mass, negative mass, no ``<inertial>``, a negative principal
moment, or ``<axis xyz="0 0 0">``; with the gains derived (before: refused under
``controller.damping``) and written (before: not refused, and the run diverged).
"""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest
import yaml

from formation.cli import main
from formation.errors import RobotModelError
from formation.example_robots import ARM_ALIASES, example_robot_by_name
from formation.model_checks import check_joint_space_inertia, check_rigid_bodies
from formation.robot import Robot
from formation.shipped import ROBOTS_DIR

ARM = (ROBOTS_DIR / "planar_2dof.urdf").read_text()
FOREARM_INERTIAL = ARM[ARM.index("<inertial>", ARM.index('<link name="link2">')):]
FOREARM_INERTIAL = FOREARM_INERTIAL[: FOREARM_INERTIAL.index("</inertial>") + len("</inertial>")]
ELBOW_AXIS = '<origin xyz="0.40 0 0" rpy="0 0 0"/>\n    <axis xyz="0 -1 0"/>'

DEFECTS = {
    "zero mass": (ARM.replace('<mass value="1.2"/>', '<mass value="0"/>'),
                  "link 'link2' (moved by joint 'elbow') and the links beyond it have no mass"),
    "negative mass": (ARM.replace('<mass value="1.2"/>', '<mass value="-1.2"/>'),
                      "link 'link2' (moved by joint 'elbow') has mass -1.2 kg"),
    "no inertial": (ARM.replace(FOREARM_INERTIAL, ""),
                    "link 'link2' (moved by joint 'elbow') and the links beyond it have no mass"),
    "negative moment": (ARM.replace('iyy="0.00925" iyz="0" izz="0.00925"', 'iyy="-0.00925" iyz="0" izz="0.00925"'),
                        "link 'link2' (moved by joint 'elbow') has a rotational inertia with a negative principal moment"),
    "zero axis": (ARM.replace(ELBOW_AXIS, ELBOW_AXIS.replace('xyz="0 -1 0"', 'xyz="0 0 0"')),
                  "joint 'elbow' (of link 'link2') moves nothing: its axis is zero"),
}
WRITTEN = {"type": "tracking", "damping": 4, "lam": 20, "beta": 5, "epsilon": 10}


def minimal_scenario(folder, urdf_text: str, controller: dict, **robot) -> str:
    """The ``min`` scenario of the issue, its second arm from ``urdf_text``."""
    (folder / "arm.urdf").write_text(urdf_text)
    document = {
        "name": "min",
        "robots": [{"name": "a", "urdf": str(ROBOTS_DIR / "planar_2dof.urdf")}, {"name": "b", "urdf": "arm.urdf", **robot}],
        "leader": "a",
        "edges": [{"i": "a", "j": "b", "gain": 20 if "damping" in controller else "auto"}],
        "controller": controller,
        "reference": {"kind": "constant", "position": [0.3, 0.2]},
        "simulation": {"duration": 0.2, "control_period": 0.001, "integration_step": 0.001, "integrator": "rk4"},
    }
    path = folder / "min.yaml"
    path.write_text(yaml.safe_dump(document))
    return str(path)


@pytest.mark.parametrize("gains", ["derived", "written"])
@pytest.mark.parametrize("defect", sorted(DEFECTS))
def test_a_model_defect_is_refused_at_the_urdf_naming_the_link(tmp_path, capfd, defect, gains):
    text, expected = DEFECTS[defect]
    assert text != ARM
    scenario = minimal_scenario(tmp_path, text, WRITTEN if gains == "written" else {"type": "tracking"})
    assert main([scenario, "--no-viz", "--quiet", "--out", str(tmp_path / "out")]) == 2
    err = capfd.readouterr().err  # (file descriptor 2: nothing from urdfdom either)
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"min.yaml: robots[1].urdf: robot 'b': {expected}" in err
    assert not (tmp_path / "out").exists()  # nothing ran


def test_a_joint_space_inertia_singular_at_the_initial_state_is_refused_there(tmp_path, capfd):
    # A massless upper arm and a forearm on the same axis through the same point: turning the two joints
    # by opposite angles moves no mass. Every body passes; H(q) is singular, at every q.
    text = ARM.replace(ARM[ARM.index("<inertial>"): ARM.index("</inertial>") + len("</inertial>")], "", 1)
    text = text.replace(ELBOW_AXIS, ELBOW_AXIS.replace('xyz="0.40 0 0"', 'xyz="0 0 0"'))
    robot = Robot.from_urdf("b", _written(tmp_path, text))
    H = robot.mass_matrix(np.array([0.3, -0.2]))
    null = np.array([1.0, -1.0]) / np.sqrt(2.0)
    assert abs(null @ H @ null) < 1e-12 * np.abs(H).max()  # a motion without kinetic energy
    scenario = minimal_scenario(tmp_path, text, WRITTEN, initial={"q": [0.3, -0.2]})
    assert main([scenario, "--check"]) == 2
    err = capfd.readouterr().err
    assert err.count("\n") == 1
    assert "min.yaml: robots[1].initial.q: robot 'b': the joint-space inertia H(q) is not positive definite at q = (0.3, -0.2)" in err


def test_urdfdoms_own_lines_go_into_the_message_not_to_the_terminal(tmp_path, capfd):
    broken = '<robot name="x"><link name="a"/><joint name="j" type="revolute"><parent link="a"/><child link="b"/></joint></robot>'
    scenario = minimal_scenario(tmp_path, broken, WRITTEN)
    assert main([scenario, "--check"]) == 2
    captured = capfd.readouterr()
    assert captured.err.count("\n") == 1  # (urdfdom wrote up to 7 lines to file descriptor 2 before)
    assert "robots[1].urdf: robot 'b': cannot parse URDF" in captured.err
    assert "(urdfdom: Joint [j] is of type REVOLUTE but it does not specify limits; joint xml is not initialized correctly)" in captured.err


def test_a_urdf_path_that_is_a_folder_says_so(tmp_path, capfd):
    scenario = minimal_scenario(tmp_path, ARM, WRITTEN)
    text = open(scenario).read().replace("urdf: arm.urdf", f"urdf: {tmp_path}")
    open(scenario, "w").write(text)
    assert main([scenario, "--check"]) == 2
    err = capfd.readouterr().err
    assert f"robots[1].urdf: {tmp_path} is a directory; expected a URDF file" in err
    with pytest.raises(RobotModelError, match="is a directory, not a URDF file"):
        Robot.from_urdf("b", tmp_path)


def test_a_massless_link_between_two_axes_is_a_valid_universal_joint(tmp_path):
    # The rule is on the mass a joint carries, not on each link: the "virtual" link between the two
    # axes of a universal joint has none, and H(q) is positive definite all the same (seeded q's).
    text = ARM.replace(ARM[ARM.index("<inertial>"): ARM.index("</inertial>") + len("</inertial>")], "", 1)
    text = text.replace(ELBOW_AXIS, '<origin xyz="0 0 0" rpy="0 0 0"/>\n    <axis xyz="0 0 1"/>')
    robot = Robot.from_urdf("b", _written(tmp_path, text))
    rng = np.random.default_rng(3)
    for q in rng.uniform(-3, 3, (20, 2)):
        check_joint_space_inertia(robot, q)
        assert np.linalg.eigvalsh(robot.mass_matrix(q)).min() > 0


@pytest.mark.parametrize("name", sorted(ARM_ALIASES))
def test_every_example_robot_arm_passes(name):
    model = pin.buildModelFromUrdf(str(example_robot_by_name(name)))
    check_rigid_bodies(model, name)
    robot = Robot(name, model)
    check_joint_space_inertia(robot, np.zeros(robot.n))


def test_the_checks_read_the_inertias_pinocchio_uses():
    # The planar arm's forearm: 1.2 kg, principal moments (5e-4, 9.25e-3, 9.25e-3) kg·m² about its COM (its URDF).
    model = pin.buildModelFromUrdf(str(ROBOTS_DIR / "planar_2dof.urdf"))
    forearm = model.inertias[model.getJointId("elbow")]
    assert forearm.mass == pytest.approx(1.2)
    np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(forearm.inertia)), [5e-4, 9.25e-3, 9.25e-3])
    assert re.search("moves nothing", str(_refusal(model, "elbow")))


def _refusal(model: pin.Model, joint: str) -> RobotModelError:
    """``model`` with ``joint``'s axis made zero, refused."""
    broken = pin.Model(model)
    j = broken.getJointId(joint)
    broken.joints[j] = pin.JointModelRevoluteUnaligned(np.zeros(3))
    broken.joints[j].setIndexes(j, model.joints[j].idx_q, model.joints[j].idx_v)
    with pytest.raises(RobotModelError) as caught:
        check_rigid_bodies(broken, "arm")
    return caught.value


def _written(folder, text: str):
    path = folder / "probe.urdf"
    path.write_text(text)
    return path
