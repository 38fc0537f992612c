"""Generated dynamics (formation.codegen) equal Pinocchio's generic algorithms; the cache compiles once.

Every arm and every robot on a root (planar base, free flyer, TIAGo on a planar
root) the shipped scenarios use is loaded as ``formation.scenario.build`` loads
it (locked joints, ``joints:`` selection, base placement and so gravity), given
some armature, and its generated RNEA, ABA, polarised RNEA (with a root:
``H a + C w + G`` with Pinocchio's C) and frame kinematics are held to
Pinocchio's to 1e-12 relative to each quantity's size at seeded random states. The exact Jacobian rates are checked against
Pinocchio's and against a central difference of the Jacobian along q̇. A
synthetic tree with every joint type (both axis signs, unaligned axes,
prismatic, continuous, a branch) covers what the arms do not.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from formation.codegen import (
    CodegenUnavailable,
    GeneratedDynamics,
    cache_dir,
    describe,
    generated_dynamics,
    library_path,
)
from formation.codegen.build import ABI_VERSION, library_for
from formation.errors import FormationError
from formation.robot import JointCoordinates
from shipped_arms import SHIPPED_ARMS, SHIPPED_MOVING, shipped_arm

ARMS = SHIPPED_ARMS
ARM_IDS = [f"{s}/{r}" for s, r in ARMS]
ROBOTS = SHIPPED_ARMS + SHIPPED_MOVING
ROBOT_IDS = [f"{s}/{r}" for s, r in ROBOTS]
STATES = 10


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("codegen-cache")


class Arm:
    """One arm with armature, its frames (the scenario's task-space frames, the last frame, a mid-chain joint's frame)."""

    def __init__(self, scenario_name: str, robot_name: str, cache: Path) -> None:
        robot, frame_names = shipped_arm(scenario_name, robot_name)
        self.robot, self.model = robot, robot.model
        rng = np.random.default_rng(zlib.crc32(f"{scenario_name}/{robot_name}".encode()))
        self.model.armature = rng.uniform(0.0, 0.05, self.model.nv)  # every term of the rebuild exercised
        self.data = self.model.createData()
        names = list(dict.fromkeys(frame_names + [self.model.frames[self.model.nframes - 1].name]))
        self.frame_ids = [robot.frame_id(name) for name in names]
        self.frame_ids.append(self.model.getFrameId(self.model.names[max(1, self.model.njoints // 2)]))
        frames = [(self.model.frames[f].parentJoint, self.model.frames[f].placement) for f in self.frame_ids]
        self.generated = generated_dynamics(self.model, frames, f"{scenario_name}/{robot_name}", directory=cache)

    def states(self, seed: int = 20261217):
        rng = np.random.default_rng(seed)
        for _ in range(STATES):
            q = rng.uniform(-2.0, 2.0, self.model.nv)  # formation's coordinates (a continuous joint's angle)
            if self.robot.root is not None:  # a root's coordinates on its group: q ⊕ (that draw) from the neutral
                q = self.robot.integrate(self.robot.neutral(), q)
            yield q, self.robot.configuration(q), *(rng.normal(size=self.model.nv) for _ in range(3))

    def moved(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``q ⊕ dq``: ``q + dq`` for a fixed base (formation's coordinates), ``integrate`` with a root."""
        return q + dq if self.robot.root is None else self.robot.integrate(q, dq)


_ARMS: dict[str, Arm] = {}


def _arm(param, cache) -> Arm:
    key = "/".join(param)
    if key not in _ARMS:
        _ARMS[key] = Arm(*param, cache)
    return _ARMS[key]


@pytest.fixture(params=ROBOTS, ids=ROBOT_IDS)
def robot(request, cache) -> Arm:
    """Every shipped arm and moving robot (the dynamics and the frames)."""
    return _arm(request.param, cache)


@pytest.fixture(params=ARMS, ids=ARM_IDS)
def arm(request, cache) -> Arm:
    """Every shipped fixed-base arm (the plant step and the lanes, which a root's library has not)."""
    return _arm(request.param, cache)


def assert_close(actual, expected, tolerance=1e-12):
    """Equal to ``tolerance`` relative to the size of ``expected`` (absolute near zero)."""
    expected = np.asarray(expected)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=tolerance * (1.0 + np.abs(expected).max()))


# -- dynamics ------------------------------------------------------------------------------------------------


def test_generated_rnea_and_aba_equal_pinocchio(robot):
    arm = robot
    model, data, gen = arm.model, arm.data, arm.generated
    assert gen.nv == model.nv and gen.nq == arm.robot.nq
    for q, configuration, v, a, tau in arm.states():
        assert_close(gen.rnea(q, v, a), pin.rnea(model, data, configuration, v, a))
        assert_close(gen.aba(q, v, tau), pin.aba(model, data, configuration, v, tau))


def test_generated_polarised_rnea_is_h_a_plus_c_w_plus_g(robot):
    # H a + C(q, v) w + G with Pinocchio's C (Ḣ − 2C skew): the kernel's tracking term, in one call
    arm = robot
    model, data, gen = arm.model, arm.data, arm.generated
    for q, configuration, v, w, a in arm.states():
        H = pin.crba(model, data, configuration).copy()
        H = np.triu(H) + np.triu(H, 1).T
        C = pin.computeCoriolisMatrix(model, data, configuration, v).copy()
        G = pin.computeGeneralizedGravity(model, data, configuration).copy()
        assert_close(gen.rnea_polarised(q, v, w, a), H @ a + C @ w + G)


def test_generated_dynamics_take_continuous_joints_as_angles(cache):
    # kinova's joints 1, 4, 6 are continuous: q holds their angles, and θ and θ + 2π are the same arm
    robot, _ = shipped_arm("kinova_pair", "leader")
    assert robot.continuous.any()
    gen = generated_dynamics(robot.model, name="kinova", directory=cache)
    rng = np.random.default_rng(5)
    q, v, a = (rng.normal(size=robot.n) for _ in range(3))
    turned = q + 2 * np.pi * robot.continuous
    assert_close(gen.rnea(turned, v, a), gen.rnea(q, v, a))


# -- frames --------------------------------------------------------------------------------------------------


def test_generated_frame_terms_equal_pinocchio(robot):
    arm = robot
    model, data, gen = arm.model, arm.data, arm.generated
    for q, configuration, v, _, _ in arm.states():
        pin.computeJointJacobiansTimeVariation(model, data, configuration, v)
        pin.updateFramePlacements(model, data)
        for k, fid in enumerate(arm.frame_ids):
            p, J, Jdot = gen.frame_terms(k, q, v)
            assert_close(p, data.oMf[fid].translation)
            assert_close(J, pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3])
            assert_close(Jdot, pin.getFrameJacobianTimeVariation(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3])
            R, p_pose, JL, JLdot = gen.frame_pose(k, q, v)
            assert_close(R, data.oMf[fid].rotation)
            assert_close(p_pose, data.oMf[fid].translation)
            assert_close(JL, pin.getFrameJacobian(model, data, fid, pin.LOCAL))
            assert_close(JLdot, pin.getFrameJacobianTimeVariation(model, data, fid, pin.LOCAL))


def test_frame_rates_are_the_time_derivative_of_the_jacobians(robot):
    # J̇ = d/dt J(q ⊕ t v) at t = 0, checked by a central difference with step h: its error is
    # O(h²) ≈ 1e-12 from truncation plus about ε |J| / h ≈ 1e-10 from rounding, hence 1e-8 relative.
    # With a root, q ⊕ t v is Pinocchio's integrate: its body twist is constant along that path.
    arm = robot
    gen, h = arm.generated, 1e-6
    for q, _, v, _, _ in arm.states(seed=7):
        ahead_q, behind_q = arm.moved(q, h * v), arm.moved(q, -h * v)
        for k in range(gen.nframes):
            _, _, Jdot = gen.frame_terms(k, q, v)
            ahead, behind = gen.frame_terms(k, ahead_q, v)[1], gen.frame_terms(k, behind_q, v)[1]
            assert_close(Jdot, (ahead - behind) / (2 * h), tolerance=1e-8)
            _, _, _, JLdot = gen.frame_pose(k, q, v)
            ahead, behind = gen.frame_pose(k, ahead_q, v)[2], gen.frame_pose(k, behind_q, v)[2]
            assert_close(JLdot, (ahead - behind) / (2 * h), tolerance=1e-8)
            # and the position Jacobian maps v to ṗ: p moves by J v to first order
            p_ahead, p_behind = gen.frame_terms(k, ahead_q, v)[0], gen.frame_terms(k, behind_q, v)[0]
            assert_close(gen.frame_terms(k, q, v)[1] @ v, (p_ahead - p_behind) / (2 * h), tolerance=1e-8)


def test_a_frame_index_out_of_range_is_refused(cache):
    robot, _ = shipped_arm("paper", "1")
    gen = generated_dynamics(robot.model, directory=cache)
    assert gen.nframes == 0
    assert gen._lib.formation_frame(0, None, None, None, None, None) == -1  # the C function says so too
    with pytest.raises(IndexError, match="frame 0"):
        gen.frame_terms(0, np.zeros(2), np.zeros(2))


# -- every joint type --------------------------------------------------------------------------------------


def _continuous_unaligned_joint(axis: str):
    urdf = f"""<robot name="r"><link name="a"/><link name="b"><inertial><mass value="1"/>
      <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
      <joint name="c" type="continuous"><parent link="a"/><child link="b"/><axis xyz="{axis}"/></joint></robot>"""
    joint = pin.buildModelFromXML(urdf).joints[1]
    assert joint.shortname() == "JointModelRevoluteUnboundedUnaligned"
    return joint


def every_joint_tree() -> pin.Model:
    """A branching tree with each joint type the generator writes, both axis signs, random inertias."""
    rng = np.random.default_rng(11)
    model = pin.Model()
    unit = lambda x: np.asarray(x, float) / np.linalg.norm(x)  # noqa: E731
    joints = [
        pin.JointModelRX(), pin.JointModelRY(), pin.JointModelRZ(),
        pin.JointModelRevoluteUnaligned(unit([0.3, -0.5, 0.8])),
        pin.JointModelRevoluteUnaligned(np.array([0.0, -1.0, 0.0])),  # a negative axis (formation.native's sign)
        pin.JointModelPX(), pin.JointModelPY(), pin.JointModelPZ(),
        pin.JointModelPrismaticUnaligned(unit([-0.2, 0.4, 0.9])),
        pin.JointModelPrismaticUnaligned(np.array([0.0, 0.0, -1.0])),
        pin.JointModelRUBZ(),
        _continuous_unaligned_joint("0.6 0 -0.8"),  # the bindings take no axis: from a URDF
    ]
    parents = [0, 1, 2, 3, 4, 5, 3, 7, 8, 2, 10, 11]  # joint 7 branches off joint 3, joint 10 off joint 2
    for k, (joint, parent) in enumerate(zip(joints, parents)):
        where = pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-np.pi, np.pi, 3)), rng.uniform(-0.3, 0.3, 3))
        index = model.addJoint(parent, joint, where, f"j{k + 1}")
        A = rng.normal(size=(3, 3))
        inertia = pin.Inertia(rng.uniform(0.2, 2.0), rng.uniform(-0.1, 0.1, 3), A @ A.T * 0.01 + 1e-3 * np.eye(3))
        model.appendBodyToJoint(index, inertia, pin.SE3.Identity())
    model.gravity.linear = np.array([1.2, -0.7, -9.7])
    model.armature = rng.uniform(0.0, 0.05, model.nv)
    return model


def test_every_joint_type_equals_pinocchio(cache):
    model = every_joint_tree()
    data, coordinates = model.createData(), JointCoordinates(model)
    tip = pin.SE3(pin.rpy.rpyToMatrix(0.1, 0.2, 0.3), np.array([0.05, -0.02, 0.1]))
    frames = [(6, tip), (9, pin.SE3.Identity()), (12, tip), (0, tip)]  # ends of the three branches, the base
    gen = generated_dynamics(model, frames, "tree", directory=cache)
    rng = np.random.default_rng(12)
    for _ in range(STATES):
        q = rng.uniform(-2.0, 2.0, model.nv)
        configuration = coordinates.configuration(q)
        v, a, tau = (rng.normal(size=model.nv) for _ in range(3))
        assert_close(gen.rnea(q, v, a), pin.rnea(model, data, configuration, v, a))
        assert_close(gen.aba(q, v, tau), pin.aba(model, data, configuration, v, tau))
        pin.computeJointJacobiansTimeVariation(model, data, configuration, v)
        for k, (joint, where) in enumerate(frames):
            placement_ = data.oMi[joint] * where
            p, J, Jdot = gen.frame_terms(k, q, v)
            assert_close(p, placement_.translation)
            R, _, JL, JLdot = gen.frame_pose(k, q, v)
            assert_close(R, placement_.rotation)
            expected = _frame_jacobians(model, joint, where, configuration, v)
            assert_close(J, expected[0][:3])
            assert_close(Jdot, expected[1][:3])
            assert_close(JL, expected[2])
            assert_close(JLdot, expected[3])


def _frame_jacobians(model, joint, where, configuration, v):
    """(LWA J, LWA J̇, LOCAL J, LOCAL J̇) of a frame at ``where`` on ``joint``, from Pinocchio."""
    model = model.copy()
    fid = model.addFrame(pin.Frame("probe", joint, where, pin.FrameType.OP_FRAME))
    data = model.createData()
    pin.computeJointJacobiansTimeVariation(model, data, configuration, v)
    pin.updateFramePlacements(model, data)
    return tuple(
        get(model, data, fid, frame).copy()
        for frame in (pin.LOCAL_WORLD_ALIGNED, pin.LOCAL)
        for get in (pin.getFrameJacobian, pin.getFrameJacobianTimeVariation)
    )


# -- what it refuses ---------------------------------------------------------------------------------------


def test_joints_it_does_not_write_are_named():
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelHelicalUnaligned(np.array([0.0, 0.0, 1.0]), 0.01), pin.SE3.Identity(), "screw")
    model.appendBodyToJoint(joint, pin.Inertia(1.0, np.zeros(3), np.eye(3)), pin.SE3.Identity())
    with pytest.raises(CodegenUnavailable, match="'r1'.*'screw'.*HelicalUnaligned.*JointModelRX") as error:
        describe(model, name="r1")
    assert isinstance(error.value, FormationError)


def test_a_root_below_the_first_joint_is_named():
    # a planar joint is written as the root (joint 1 on the base) only: elsewhere its q is no root's
    model = pin.Model()
    first = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "turret")
    model.appendBodyToJoint(first, pin.Inertia(1.0, np.zeros(3), np.eye(3)), pin.SE3.Identity())
    second = model.addJoint(first, pin.JointModelPlanar(), pin.SE3.Identity(), "slider")
    model.appendBodyToJoint(second, pin.Inertia(1.0, np.zeros(3), np.eye(3)), pin.SE3.Identity())
    with pytest.raises(CodegenUnavailable, match="'slider' is a JointModelPlanar.*JointModelFreeFlyer or JointModelPlanar as joint 1"):
        describe(model, name="r1")


def test_a_library_with_a_root_has_no_plant_step_and_no_lanes(cache):
    # the loop steps a root's configuration on its group (plant_step_on_group), with the generated ABA
    arm = _arm(("free_flyers", "a"), cache)
    q, _, v, u, _ = next(arm.states())
    assert arm.generated.lanes == 0 and (arm.generated.nq, arm.generated.nv) == (7, 6)
    with pytest.raises(CodegenUnavailable, match="no generated plant step"):
        arm.generated.integrate(q, v, u, h=1e-3)
    with pytest.raises(ValueError, match=r"q: expected shape \(7,\)"):
        arm.generated.rnea(q[:6], v, u)


def test_models_over_the_size_limit_fall_back_with_the_reason():
    model = every_joint_tree()
    with pytest.raises(CodegenUnavailable, match="12 joints, more than the 4"):
        describe(model, name="tree", max_joints=4)


def test_no_compiler_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    robot, _ = shipped_arm("paper", "1")
    with pytest.raises(CodegenUnavailable, match="cannot run the C compiler"):
        library_path(robot.model, directory=tmp_path)
    assert not list(tmp_path.glob("*.so"))


# -- the cache -----------------------------------------------------------------------------------------------


def test_the_key_is_every_folded_number_and_only_those():
    robot, _ = shipped_arm("paper", "1")
    key = describe(robot.model, name="a").digest()
    assert describe(robot.model, name="another name").digest() == key
    tilted = robot.model.copy()
    tilted.gravity.linear = tilted.gravity.linear + np.array([0.0, 1e-12, 0.0])
    heavier = robot.model.copy()
    heavier.armature = heavier.armature + 1e-9
    with_frame = describe(robot.model, [(2, pin.SE3.Identity())]).digest()
    assert len({key, describe(tilted).digest(), describe(heavier).digest(), with_frame}) == 4


def test_the_cache_dir_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv("FORMATION_CODEGEN_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "formation" / "codegen"
    monkeypatch.setenv("FORMATION_CODEGEN_CACHE", str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"


def test_a_second_build_uses_the_cache_and_says_nothing(tmp_path):
    robot, _ = shipped_arm("paper", "1")
    said = []
    first = library_path(robot.model, name="paper arm", directory=tmp_path, on_compile=said.append)
    assert said == ["compiling generated dynamics for paper arm (once)"]
    before = first.stat()
    second = library_path(robot.model, name="paper arm", directory=tmp_path, on_compile=said.append)
    after = second.stat()
    assert second == first and len(said) == 1  # no second compile announced
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)  # the same file, not rewritten
    assert (tmp_path / f"{first.stem}.c").is_file()  # the source is kept beside it


@pytest.mark.parametrize("damage", ["garbage", "truncated", "record missing"])
def test_a_corrupted_cache_entry_is_rebuilt(tmp_path, damage):
    robot, _ = shipped_arm("paper", "1")
    said = []
    library = library_path(robot.model, directory=tmp_path, on_compile=said.append)
    if damage == "garbage":
        library.write_bytes(b"\x7fELF this is not a library")
    elif damage == "truncated":
        library.write_bytes(library.read_bytes()[:1000])
    else:
        (tmp_path / f"{library.stem}.sha256").unlink()
    rebuilt = library_path(robot.model, directory=tmp_path, on_compile=said.append)
    assert rebuilt == library and len(said) == 2
    gen = GeneratedDynamics(rebuilt, key=rebuilt.stem)
    q, v, a = np.array([0.3, -0.4]), np.array([0.1, 0.2]), np.array([-0.5, 0.7])
    assert_close(gen.rnea(q, v, a), pin.rnea(robot.model, robot.model.createData(), q, v, a))


def test_two_processes_building_the_same_model_compile_it_once(tmp_path):
    # Both start at once; the lock makes the second wait and then find the first one's library.
    script = textwrap.dedent(
        f"""
        import sys
        from formation.codegen import generated_dynamics
        from formation.paper import PLANAR_2DOF_URDF
        from formation.robot import Robot
        robot = Robot.from_urdf("1", PLANAR_2DOF_URDF)
        gen = generated_dynamics(robot.model, name="arm", directory={str(tmp_path)!r},
                                 on_compile=lambda m: print("COMPILE", m, flush=True))
        print("RNEA", *gen.rnea([0.1, 0.2], [0.3, 0.4], [0.5, 0.6]))
        """
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    processes = [
        subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        for _ in range(2)
    ]
    outputs = [process.communicate(timeout=600) for process in processes]
    assert [process.returncode for process in processes] == [0, 0], [err for _, err in outputs]
    lines = [line for out, _ in outputs for line in out.splitlines()]
    assert sum(line.startswith("COMPILE") for line in lines) == 1
    results = [line for line in lines if line.startswith("RNEA")]
    assert len(results) == 2 and results[0] == results[1]
    assert len(list(tmp_path.glob("*.so"))) == 1 and not list(tmp_path.glob("*.tmp"))


# -- the C ABI, as the kernel will call it ---------------------------------------------------------------------


def test_null_inputs_read_as_zeros_and_null_outputs_are_skipped(cache):
    import ctypes

    robot, _ = shipped_arm("ur5_pandas", "ur5")
    frame = robot.model.frames[robot.frame_id("tool0")]
    gen = generated_dynamics(robot.model, [(frame.parentJoint, frame.placement)], directory=cache)
    q = np.random.default_rng(3).uniform(-2, 2, robot.n)
    pointer = lambda x: x.ctypes.data_as(ctypes.POINTER(ctypes.c_double))  # noqa: E731
    gravity = np.empty(robot.n)
    gen._lib.formation_rnea(pointer(q), None, None, pointer(gravity))  # v = a = 0: G(q)
    assert_close(gravity, robot.gravity_torque(q))
    p = np.full(3, np.nan)
    assert gen._lib.formation_frame(0, pointer(q), None, pointer(p), None, None) == 0
    assert_close(p, gen.frame_terms(0, q, np.zeros(robot.n))[0])


def test_the_library_is_called_from_c_through_dlopen(cache, tmp_path):
    # What the kernel will do: dlopen the cached library, dlsym the documented names, call them.
    robot, _ = shipped_arm("paper", "1")
    frame = robot.model.frames[robot.frame_id("tool")]
    library = library_path(robot.model, [(frame.parentJoint, frame.placement)], directory=cache)
    program = tmp_path / "call.c"
    program.write_text(textwrap.dedent(r"""
        #include <dlfcn.h>
        #include <stdio.h>
        int main(int argc, char **argv) {
          void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
          if (!lib) { printf("dlopen: %s\n", dlerror()); return 1; }
          int (*abi)(void) = (int (*)(void))dlsym(lib, "formation_abi_version");
          int (*nv)(void) = (int (*)(void))dlsym(lib, "formation_nv");
          void (*rnea)(const double *, const double *, const double *, double *) =
              (void (*)(const double *, const double *, const double *, double *))dlsym(lib, "formation_rnea");
          void (*aba)(const double *, const double *, const double *, double *) =
              (void (*)(const double *, const double *, const double *, double *))dlsym(lib, "formation_aba");
          int (*frame)(int, const double *, const double *, double *, double *, double *) =
              (int (*)(int, const double *, const double *, double *, double *, double *))dlsym(lib, "formation_frame");
          if (!abi || !nv || !rnea || !aba || !frame) { printf("missing symbol\n"); return 1; }
          printf("hidden %d\n", dlsym(lib, "formation_impl_rnea") == NULL);
          double q[2] = {0.3, -0.4}, v[2] = {0.1, 0.2}, a[2] = {-0.5, 0.7}, out[2], p[3], J[6], Jd[6];
          printf("abi %d nv %d\n", abi(), nv());
          rnea(q, v, a, out);
          printf("rnea %.17g %.17g\n", out[0], out[1]);
          aba(q, v, a, out);
          printf("aba %.17g %.17g\n", out[0], out[1]);
          printf("frame %d %d\n", frame(0, q, v, p, J, Jd), frame(1, q, v, p, J, Jd));
          printf("J %.17g %.17g %.17g %.17g %.17g %.17g\n", J[0], J[1], J[2], J[3], J[4], J[5]);
          return 0;
        }
        """))
    executable = tmp_path / "call"
    from formation.codegen.build import compiler

    subprocess.run([*compiler(), "-o", str(executable), str(program), "-ldl"], check=True)
    lines = dict(
        line.split(" ", 1) for line in subprocess.run([str(executable), str(library)], capture_output=True, text=True, check=True).stdout.splitlines()
    )
    assert lines["hidden"] == "1" and lines["abi"] == f"{ABI_VERSION} nv 2" and lines["frame"] == "0 -1"
    model, data = robot.model, robot.model.createData()
    q, v, a = np.array([0.3, -0.4]), np.array([0.1, 0.2]), np.array([-0.5, 0.7])
    assert_close([float(x) for x in lines["rnea"].split()], pin.rnea(model, data, q, v, a))
    assert_close([float(x) for x in lines["aba"].split()], pin.aba(model, data, q, v, a))
    fid = robot.frame_id("tool")
    J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
    assert_close([float(x) for x in lines["J"].split()], J.ravel(order="F"))  # column-major, 3 × nv


# -- the plant's integration step (formation_integrate) ------------------------------------------------------


def _reference_step(arm: Arm, q, v, u, *, h, substeps, rk4, viscous=None, coulomb=None):
    """One control period by Pinocchio's ABA in formation's coordinates: the kernel's RK4 / semi-implicit Euler."""
    model, data = arm.model, arm.data

    def acceleration(q, v):
        tau = u if viscous is None else u - (viscous * v + coulomb * np.sign(v))
        return pin.aba(model, data, arm.robot.configuration(q), v, tau)

    q, v = q.copy(), v.copy()
    for _ in range(substeps):
        if not rk4:
            v = v + h * acceleration(q, v)
            q = q + h * v
            continue
        a1 = acceleration(q, v)
        v2 = v + 0.5 * h * a1
        a2 = acceleration(q + 0.5 * h * v, v2)
        v3 = v + 0.5 * h * a2
        a3 = acceleration(q + 0.5 * h * v2, v3)
        v4 = v + h * a3
        a4 = acceleration(q + h * v3, v4)
        q, v = q + h / 6 * (v + 2 * v2 + 2 * v3 + v4), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    return q, v


@pytest.mark.parametrize("rk4", [True, False], ids=["rk4", "euler"])
def test_generated_integration_step_equals_pinocchio(arm, rk4):
    # formation_integrate (the kernel's plant step, ABA inlined) against the same step on pin.aba, with and
    # without friction, two substeps of 1 ms: equal to rounding (1e-12 of the state's size)
    rng = np.random.default_rng(7)
    n = arm.model.nv
    for q, _, v, u, _ in arm.states():
        u = 5.0 * u
        for friction in (None, (rng.uniform(0.0, 2.0, n), rng.uniform(0.0, 1.0, n))):
            viscous, coulomb = friction if friction else (None, None)
            got = arm.generated.integrate(q, v, u, h=1e-3, substeps=2, rk4=rk4, viscous=viscous, coulomb=coulomb)
            want = _reference_step(arm, q, v, u, h=1e-3, substeps=2, rk4=rk4, viscous=viscous, coulomb=coulomb)
            assert_close(got[0], want[0])
            assert_close(got[1], want[1])
            assert not np.allclose(got[1], v)  # the step moved the state


def test_generated_integration_step_leaves_inputs_and_checks_friction_pairs(arm):
    q, _, v, u, _ = next(arm.states())
    before = (q.copy(), v.copy(), u.copy())
    arm.generated.integrate(q, v, u, h=1e-3)
    for x, y in zip((q, v, u), before):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="both or neither"):
        arm.generated.integrate(q, v, u, h=1e-3, viscous=np.zeros(arm.model.nv))


# -- four robots per call (formation.codegen.lanes) ------------------------------------------------------------


def _lane_rows(arm, seed):
    """Four robots' states as rows (4, nv) each: q, v, and two more vectors."""
    rng = np.random.default_rng(seed)
    n = arm.model.nv
    return rng.uniform(-2.0, 2.0, (4, n)), *(rng.normal(size=(4, n)) for _ in range(3))


def test_lane_functions_equal_the_scalar_ones_lane_by_lane(arm):
    # each lane is the scalar code's arithmetic; only the vector sin/cos differ (a few ulp)
    gen = arm.generated
    if gen.lanes == 0:
        pytest.skip("no AVX2 on this CPU: the kernel uses the scalar functions")
    assert gen.lanes == 4
    for seed in range(5):
        Q, V, W, A = _lane_rows(arm, seed)
        qdd, polarised = gen.aba_lanes(Q, V, W), gen.rnea_polarised_lanes(Q, V, W, A)
        for lane in range(4):
            assert_close(qdd[lane], gen.aba(Q[lane], V[lane], W[lane]))
            assert_close(polarised[lane], gen.rnea_polarised(Q[lane], V[lane], W[lane], A[lane]))


@pytest.mark.parametrize("rk4", [True, False], ids=["rk4", "euler"])
def test_lane_integration_step_equals_the_scalar_step(arm, rk4):
    gen = arm.generated
    if gen.lanes == 0:
        pytest.skip("no AVX2 on this CPU: the kernel uses the scalar functions")
    rng = np.random.default_rng(11)
    n = arm.model.nv
    Q, V, U, _ = _lane_rows(arm, 3)
    U = 5.0 * U
    for friction in (None, (rng.uniform(0.0, 2.0, (4, n)), rng.uniform(0.0, 1.0, (4, n)))):
        viscous, coulomb = friction if friction else (None, None)
        q, v = gen.integrate_lanes(Q, V, U, h=1e-3, substeps=2, rk4=rk4, viscous=viscous, coulomb=coulomb)
        for lane in range(4):
            want = gen.integrate(Q[lane], V[lane], U[lane], h=1e-3, substeps=2, rk4=rk4,
                                 viscous=None if friction is None else viscous[lane],
                                 coulomb=None if friction is None else coulomb[lane])
            assert_close(q[lane], want[0])
            assert_close(v[lane], want[1])


def test_a_lane_does_not_see_the_others(cache):
    # the same robot in lane 0 beside different neighbours: bit for bit the same result
    arm = Arm("paper", "1", cache)
    gen = arm.generated
    if gen.lanes == 0:
        pytest.skip("no AVX2 on this CPU")
    Q, V, U, _ = _lane_rows(arm, 5)
    first = gen.integrate_lanes(Q, V, U, h=1e-3)
    Q2, V2, U2, _ = _lane_rows(arm, 6)
    Q2[0], V2[0], U2[0] = Q[0], V[0], U[0]
    second = gen.integrate_lanes(Q2, V2, U2, h=1e-3)
    np.testing.assert_array_equal(first[0][0], second[0][0])
    np.testing.assert_array_equal(first[1][0], second[1][0])
    with pytest.raises(ValueError, match=r"expected shape \(4, 2\)"):
        gen.aba_lanes(Q[:3], V[:3], U[:3])
