"""The compiled loop on task-space formations (formation/compiled.py): the reference's runs, to 1e-9.

Joint-synchronised teams are compared on both fast-path backends in
``test_fast_path.py`` and ``test_native.py``; this file covers what the compiled
loop adds: frame kinematics rebuilt in C++ (against the robots' own, and
against finite differences), robots of different joint counts in one loop,
frame-position edges (wide, square and tall edge Jacobians, some axes only),
the damped pseudo-inverse, the null-space posture task and the singularity
warnings of the tracking laws; frame_pose (SE(3)) edges: the kernel's Jlog6 and
its exact rate against formation.log6, its frames' placements, LOCAL Jacobians
and their rates against the robots' own (generic and generated code), and whole
runs against the reference (a Panda leading an xArm7, planar chains).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from conftest import require_native_backend
from formation import native
from formation.compiled import CompiledFormation
from formation import codegen, log6
from formation.constraints import FramePoseOffset, FramePositionOffset, JointSynchronization, _local_jacobian_and_rate
from formation.control import DelayedFormationTracking, FormationRegulation, FormationTracking
from formation.errors import SingularityWarning
from formation.example_robots import ARM_ALIASES, example_robot_by_name
from formation.fast import FastFormation, simulate_fast
from formation.graph import Edge, FormationGraph
from formation.paper import PLANAR_2DOF_URDF
from formation.reference import SinusoidReference
from formation.robot import Robot, placement
from formation.scenario import build, load_scenario
from formation.simulation import SimulationSettings, initial_states, simulate
from pose_teams import panda_xarm7
from test_fast_path import assert_same

pytestmark = pytest.mark.usefixtures("native_required")

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
ARMS = sorted(ARM_ALIASES) + ["planar_2dof"]


@pytest.fixture
def native_required():
    require_native_backend()


def arm(name: str, base=None) -> Robot:
    path = PLANAR_2DOF_URDF if name == "planar_2dof" else example_robot_by_name(name)
    return Robot.from_urdf(name, path, base)


# -- frame kinematics in C++ ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ARMS)
def test_frame_terms_equal_the_robots_and_finite_differences(name, rng):
    robot = arm(name)  # base at the origin: the compiled frame terms are in the base frame
    compiled = native.dynamics_from_model(robot.model, name)
    frames = [f.name for f in robot.model.frames if f.parentJoint > 0]
    for frame_name in (frames[len(frames) // 2], frames[-1]):
        frame = robot.model.frames[robot.frame_id(frame_name)]
        fid = compiled.add_frame(int(frame.parentJoint), frame.placement.homogeneous)
        for _ in range(3):
            q = rng.uniform(-1.5, 1.5, robot.n)
            v = rng.normal(size=robot.n)
            p, J, Jdot = compiled.frame_terms(q, v, fid)
            np.testing.assert_allclose(p, robot.frame_position(q, frame_name), rtol=0, atol=1e-12)
            np.testing.assert_allclose(J, robot.frame_jacobian(q, frame_name)[:3], rtol=0, atol=1e-12)
            np.testing.assert_allclose(Jdot, robot.frame_jacobian_time_variation(q, v, frame_name)[:3],
                                       rtol=0, atol=1e-11 * (1 + np.abs(Jdot).max()))
            # J = ∂p/∂q and J̇ = d/dt J along v, by central differences (error O(h²))
            h = 1e-6
            columns = [(compiled.frame_terms(q + h * e, v, fid)[0] - compiled.frame_terms(q - h * e, v, fid)[0]) / (2 * h)
                       for e in np.eye(robot.n)]
            np.testing.assert_allclose(np.array(columns).T, J, rtol=0, atol=1e-8)
            rate = (compiled.frame_terms(q + h * v, v, fid)[1] - compiled.frame_terms(q - h * v, v, fid)[1]) / (2 * h)
            np.testing.assert_allclose(rate, Jdot, rtol=0, atol=1e-7 * (1 + np.abs(Jdot).max()))


# -- the UR5 and two Pandas of scenarios/ur5_pandas.yaml ---------------------------------------------------


@pytest.fixture(scope="module")
def ur5_pandas():
    return build(load_scenario(SCENARIOS / "ur5_pandas.yaml"))


SHORT = SimulationSettings(duration=0.3, control_period=1e-3, saturate_torques=True)


def test_heterogeneous_task_space_team_runs_compiled(ur5_pandas):
    # 6 and 7 joints, locked fingers, rotated bases, frame-position edges, posture task, μ > 0
    assert FastFormation(ur5_pandas.controller).backend == "native"
    reference = simulate(ur5_pandas.controller, SHORT, ur5_pandas.initial)
    assert reference.completed
    assert_same(reference, simulate_fast(ur5_pandas.controller, SHORT, ur5_pandas.initial))


def instant_twin(delayed: DelayedFormationTracking) -> FormationTracking:
    """Instant propagation (eqs. 28-35) with every gain of the delayed controller ``delayed``."""
    return FormationTracking(
        delayed.graph, delayed.reference, damping=delayed.damping, lam=delayed.lam, beta=delayed.beta,
        epsilon=delayed.epsilon, pinv_damping=delayed.pinv_damping, posture_gain=delayed.posture_gain,
        postures=dict(delayed.postures), inertia_damping=dict(delayed.inertia_damping),
        singularity_damping=delayed.singularity_damping,
    )


def test_heterogeneous_task_space_team_instant_tracking(ur5_pandas):
    delayed = ur5_pandas.controller
    controller = instant_twin(delayed)
    assert_same(simulate(controller, SHORT, ur5_pandas.initial), simulate_fast(controller, SHORT, ur5_pandas.initial))


def test_heterogeneous_task_space_regulation_on_a_cycle(ur5_pandas):
    graph = ur5_pandas.controller.graph
    edges = list(graph.edges) + [
        Edge("panda_a", "panda_b", FramePositionOffset("panda_hand_tcp", "panda_hand_tcp", (0.0, 0.5, 0.0)), 100.0)
    ]
    cycle = FormationGraph(list(graph.robots.values()), edges, leader="ur5")
    controller = FormationRegulation(cycle, ur5_pandas.initial["ur5"].q + 0.1,
                                     damping=ur5_pandas.controller.damping, leader_stiffness=50.0)
    reference = simulate(controller, SHORT, ur5_pandas.initial)
    assert reference.completed and reference.lyapunov is not None
    assert_same(reference, simulate_fast(controller, SHORT, ur5_pandas.initial))


def test_observers_get_each_robots_own_joints(ur5_pandas):
    seen = []

    def observer(k, t, states, torques):
        seen.append((k, {name: (state.q.copy(), torques[name].copy()) for name, state in states.items()}))

    result = CompiledFormation(ur5_pandas.controller).run(SHORT, ur5_pandas.initial, [observer])
    assert [k for k, _ in seen] == list(range(SHORT.samples + 1))
    for k, states in seen[::50]:
        for name, (q, u) in states.items():
            np.testing.assert_array_equal(q, result.q[name][k])
            np.testing.assert_array_equal(u, result.u[name][k])


# -- planar arms: every shape of edge Jacobian, mixed edges, the integrators -----------------------------


def planar_team(edges_of, bases=None):
    bases = bases or [placement(xyz=(0.0, 0.5 * k, 0.0)) for k in range(3)]
    robots = [Robot.from_urdf(str(k + 1), PLANAR_2DOF_URDF, base) for k, base in enumerate(bases)]
    return FormationGraph(robots, edges_of, leader="1")


def tracking(cls, graph, **options):
    return cls(graph, SinusoidReference.paper(), damping=2.0, lam=10.0, beta=2.0, epsilon=5.0, **options)


@pytest.mark.parametrize("cls", [FormationTracking, DelayedFormationTracking])
@pytest.mark.parametrize(
    "axes, options",
    [
        ("xz", {}),  # square J_il (2 × 2)
        ("z", {"posture_gain": 2.0, "postures": {"2": [0.2, 1.0], "3": [-0.3, 1.4]}}),  # wide: 1 row, 2 joints
        ("xyz", {"pinv_damping": 1e-2}),  # tall: 3 rows (one always zero), 2 joints
    ],
)
def test_frame_edges_of_every_shape_match_the_reference(cls, axes, options, rng):
    offsets = {"xz": (0.0, 0.0), "z": (0.05,), "xyz": (0.0, -0.5, 0.0)}[axes]
    graph = planar_team([
        Edge("1", "2", FramePositionOffset("tool", "tool", offsets, axes=axes), 20.0),
        Edge("2", "3", FramePositionOffset("tool", "tool", offsets, axes=axes), 15.0),
    ])
    controller = tracking(cls, graph, **options)
    initial = initial_states(graph, {name: rng.uniform(0.3, 1.2, 2) for name in graph.robot_names})
    settings = SimulationSettings(duration=0.4, control_period=1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SingularityWarning)  # the tall J is rank 2 of 3 rows: compared below
        reference = simulate(controller, settings, initial)
        fast = simulate_fast(controller, settings, initial, backend="native")
    assert reference.completed
    assert_same(reference, fast)


def test_mixed_edges_rotated_bases_euler_substeps(rng):
    bases = [placement(), placement(xyz=(0.0, 0.6, 0.0), rpy=(0.0, 0.0, 0.4)), placement(xyz=(0.5, 0.0, 0.1))]
    graph = planar_team([
        Edge("1", "2", JointSynchronization((0.1, -0.1)), 20.0),
        Edge("1", "3", FramePositionOffset("tool", "tool", (-0.5, -0.1), axes="xz"), np.diag([30.0, 10.0])),
    ], bases)
    controller = tracking(DelayedFormationTracking, graph, pinv_damping=1e-3)
    initial = initial_states(graph, {name: rng.uniform(0.3, 1.2, 2) for name in graph.robot_names})
    settings = SimulationSettings(duration=0.4, control_period=2e-3, integration_step=5e-4,
                                  integrator="semi_implicit_euler", saturate_torques=True, record_every=3)
    assert_same(simulate(controller, settings, initial), simulate_fast(controller, settings, initial))


def test_divergence_on_a_task_space_team_stops_like_the_reference(rng):
    graph = planar_team([
        Edge("1", "2", FramePositionOffset("tool", "tool", (0.0, 0.0), axes="xz"), 20.0),
        Edge("1", "3", FramePositionOffset("tool", "tool", (0.0, 0.0), axes="xz"), 20.0),
    ])
    controller = tracking(FormationTracking, graph)
    initial = initial_states(graph, {name: rng.uniform(0.3, 1.2, 2) for name in graph.robot_names})
    settings = SimulationSettings(duration=0.5, control_period=1e-3, state_limit=2.0)
    reference = simulate(controller, settings, initial)
    assert reference.status == "diverged"
    assert_same(reference, simulate_fast(controller, settings, initial))


def test_singularity_warnings_are_the_references(rng):
    # A threshold above every singular value: each follower warns once, on both paths, with the same text.
    def run(path):
        graph = planar_team([
            Edge("1", "2", FramePositionOffset("tool", "tool", (0.0, 0.0), axes="xz"), 20.0),
            Edge("2", "3", FramePositionOffset("tool", "tool", (0.0, 0.0), axes="xz"), 20.0),
        ])
        controller = tracking(DelayedFormationTracking, graph, singularity_threshold=10.0, pinv_damping=1e-2)
        initial = initial_states(graph, {name: np.array([0.5, 1.0]) for name in graph.robot_names})
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            path(controller, SimulationSettings(duration=0.05, control_period=1e-3), initial)
        return [str(w.message) for w in caught if issubclass(w.category, SingularityWarning)]

    expected = run(simulate)
    assert len(expected) == 2 and "robot '2'" in expected[0] and "robot '3'" in expected[1]
    assert run(lambda c, s, i: CompiledFormation(c).run(s, i)) == expected


def test_ctrl_c_keeps_the_singularity_warnings(monkeypatch):
    # The compiled loop raises KeyboardInterrupt out of run(); what it found until then is still warned.
    def team():
        graph = planar_team([
            Edge("1", "2", FramePositionOffset("tool", "tool", (0.0, 0.0), axes="xz"), 20.0),
            Edge("2", "3", FramePositionOffset("tool", "tool", (0.0, 0.0), axes="xz"), 20.0),
        ])
        return graph, tracking(DelayedFormationTracking, graph, singularity_threshold=10.0, pinv_damping=1e-2)

    make_kernel = native.kernel

    class Interrupted:  # runs the samples, then is interrupted
        def __init__(self, compiled):
            self.compiled = compiled

        def __getattr__(self, name):  # what it does not change: the kernel's own
            return getattr(self.compiled, name)

        def start(self, options):
            return self.compiled.start(options)

        def run(self, *args):
            self.compiled.run(*args)
            raise KeyboardInterrupt

        def take_singularities(self):
            return self.compiled.take_singularities()

        @property
        def count(self):
            return self.compiled.count

    monkeypatch.setattr(native, "kernel", lambda team: Interrupted(make_kernel(team)))
    graph, controller = team()
    initial = initial_states(graph, {name: np.array([0.5, 1.0]) for name in graph.robot_names})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = CompiledFormation(controller).run(SimulationSettings(duration=0.05, control_period=1e-3), initial)
    assert result.status == "interrupted"
    assert sorted(str(w.message).split("'")[1] for w in caught if issubclass(w.category, SingularityWarning)) == ["2", "3"]
    assert controller._warned_singular == {"2", "3"}


def test_an_exactly_singular_edge_without_damping_diverges_like_the_reference():
    # The planar arms move in x-z: a "y" edge has J_il = 0, and with μ = 0 its Gram matrix is
    # singular. Both paths then stop on a non-finite torque (NaN pseudo-inverse), keeping the samples.
    def run(path):
        graph = planar_team([Edge("1", "2", FramePositionOffset("tool", "tool", (0.5,), axes="y"), 20.0),
                             Edge("2", "3", FramePositionOffset("tool", "tool", (0.5,), axes="y"), 20.0)])
        controller = tracking(FormationTracking, graph)
        initial = initial_states(graph, {name: np.array([0.5, 1.0]) for name in graph.robot_names})
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = path(controller, SimulationSettings(duration=0.05, control_period=1e-3), initial)
        return result, [str(w.message) for w in caught if issubclass(w.category, SingularityWarning)]

    reference, expected = run(simulate)
    assert reference.status == "diverged" and "non-finite torque of robot '2'" in reference.stop_reason
    assert "robot '2'" in expected[0]
    fast, seen = run(lambda c, s, i: CompiledFormation(c).run(s, i))
    assert seen == expected
    assert_same(reference, fast)


@pytest.mark.parametrize("path", ["reference", "native"])
def test_initial_states_of_the_wrong_shape_are_refused(path):
    from formation.errors import SimulationSettingsError

    graph = planar_team([Edge("1", "2", JointSynchronization(), 20.0), Edge("2", "3", JointSynchronization(), 20.0)])
    controller = tracking(FormationTracking, graph)
    initial = initial_states(graph, {name: np.zeros(2) for name in graph.robot_names})
    initial["3"] = type(initial["3"])(np.zeros(1), np.zeros(2))
    settings = SimulationSettings(duration=0.01, control_period=1e-3)
    with pytest.raises(SimulationSettingsError, match=r"robot '3': q must have shape \(2,\), got shape \(1,\)"):
        if path == "reference":
            simulate(controller, settings, initial)
        else:
            simulate_fast(controller, settings, initial, backend=path)


# -- frame_pose (SE(3)) edges --------------------------------------------------------------------------------


def test_the_kernels_jlog6_and_rate_are_formation_log6s(rng):
    from formation import _native

    for theta in (0.0, 1e-7, 2e-4, 1e-3, 0.3, log6.SERIES_BELOW * (1 - 1e-12), log6.SERIES_BELOW, 2.0, 3.0):
        for _ in range(4):
            axis = rng.normal(size=3)
            E = pin.SE3(pin.exp3(theta * axis / np.linalg.norm(axis)), rng.normal(size=3))
            xi = rng.normal(size=6)
            jlog, rate = _native.jlog6_terms(placement=E.homogeneous, twist=xi)
            np.testing.assert_allclose(jlog, log6.jlog6(E), rtol=0, atol=1e-14)
            np.testing.assert_allclose(rate, log6.jlog6_rate(E, xi), rtol=0, atol=1e-13)


def _pose_frame(robot: Robot) -> tuple[str, int, pin.SE3]:
    """The robot's last frame on a moving joint: its name, parent joint and placement there."""
    frames = [f.name for f in robot.model.frames if f.parentJoint > 0]
    frame = robot.model.frames[robot.frame_id(frames[-1])]
    return frames[-1], int(frame.parentJoint), pin.SE3(frame.placement)


@pytest.mark.parametrize(
    "name, generated", [(name, False) for name in ARMS] + [("xarm7", True), ("planar_2dof", True), ("kinova", True)]
)
def test_frame_pose_terms_equal_the_robots(name, generated, rng):
    robot = arm(name)  # base at the origin: the compiled terms are in the base frame
    compiled = native.dynamics_from_model(robot.model, name)
    frame_name, parent, where = _pose_frame(robot)
    fid = compiled.add_frame(parent, where.homogeneous)
    if generated:
        compiled.use_generated(str(codegen.library_path(robot.model, frames=[(parent, where)], name=name)))
    assert compiled.generated == generated
    for _ in range(3):
        q = rng.uniform(-1.5, 1.5, robot.n)
        v = rng.normal(size=robot.n)
        R, p, J, Jdot = compiled.frame_pose_terms(q, v, fid)
        placement = robot.frame_placement(q, frame_name)
        np.testing.assert_allclose(R, placement.rotation, rtol=0, atol=1e-12)
        np.testing.assert_allclose(p, placement.translation, rtol=0, atol=1e-12)
        local, rate = _local_jacobian_and_rate(robot, q, v, frame_name)
        np.testing.assert_allclose(J, local, rtol=0, atol=1e-12)
        np.testing.assert_allclose(Jdot, rate, rtol=0, atol=1e-11 * (1 + np.abs(rate).max()))


@pytest.fixture(scope="module")
def pose_team():
    return panda_xarm7(0.3)


def _pulls(result, graph) -> float:
    return float(np.abs(result.residual[graph.edges[0].name][0]).max())


@pytest.mark.parametrize("dynamics", ["generated", "generic"])
def test_a_pose_edge_runs_compiled_equal_to_the_reference(pose_team, dynamics, monkeypatch):
    # a Panda leading an xArm7 (7 + 7 joints): a wide 6 × 7 edge Jacobian, its damped pseudo-inverse, the posture task
    if dynamics == "generic":
        monkeypatch.setenv("FORMATION_CODEGEN", "0")
    assert FastFormation(pose_team.controller).backend == "native"
    reference = simulate(pose_team.controller, pose_team.settings, pose_team.initial)
    assert reference.completed and _pulls(reference, pose_team.graph) > 0.02
    fast = simulate_fast(pose_team.controller, pose_team.settings, pose_team.initial)
    assert fast.settings["dynamics"] == dynamics
    assert_same(reference, fast)


def test_a_pose_edge_under_instant_tracking_and_regulation(pose_team):
    delayed = pose_team.controller
    instant = instant_twin(delayed)
    settings = SimulationSettings(duration=0.2, control_period=1e-3, saturate_torques=True)
    assert_same(simulate(instant, settings, pose_team.initial), simulate_fast(instant, settings, pose_team.initial))
    regulation = FormationRegulation(delayed.graph, pose_team.initial["panda"].q + 0.1, damping=delayed.damping,
                                     leader_stiffness=50.0, inertia_damping=dict(delayed.inertia_damping))
    reference = simulate(regulation, settings, pose_team.initial)
    assert reference.completed and reference.lyapunov is not None
    assert_same(reference, simulate_fast(regulation, settings, pose_team.initial))


@pytest.mark.parametrize("cls", [FormationTracking, DelayedFormationTracking])
def test_pose_edges_on_a_planar_chain(cls, rng):
    # frame_offset.yaml's three planar arms with full poses instead of x-z positions: tall 6 × 2 edge
    # Jacobians (rank 2), a rotated base, and the desired poses the arms reach with equal joint angles
    bases = [placement(xyz=(0.0, 0.5 * k, 0.0)) for k in range(3)]
    bases[2] = placement(xyz=(0.1, 1.0, 0.0), rpy=(0.0, 0.0, 0.3))
    graph = planar_team([
        Edge("1", "2", FramePoseOffset("tool", "tool", (0.0, -0.5, 0.0)), 20.0),
        Edge("2", "3", FramePoseOffset("tool", "tool", (0.02, -0.5, 0.01), (0.0, 0.05, -0.3)), np.diag([20.0, 20, 20, 5, 5, 5])),
    ], bases)
    controller = tracking(cls, graph, pinv_damping=1e-2)
    initial = initial_states(graph, {name: rng.uniform(0.3, 1.2, 2) for name in graph.robot_names})
    settings = SimulationSettings(duration=0.4, control_period=1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SingularityWarning)
        reference = simulate(controller, settings, initial)
        fast = simulate_fast(controller, settings, initial, backend="native")
    assert reference.completed
    assert_same(reference, fast)


def test_formation_run_in_process_puts_the_compile_notice_back(tmp_path, capsys):
    # formation-run routes "compiling generated dynamics ..." to its notes while it runs; called in a process
    # that goes on (a test, a notebook), it must put the hook back: the note would later write to a stream
    # that may be closed by then (seen: a ValueError in a later test that compiled a new model)
    from formation import compiled
    from formation.cli import main

    before = compiled.compile_notice
    for arguments in ([], ["--check"]):
        code = main(["paper", "--duration", "0.05", "--out", str(tmp_path / f"run{len(arguments)}"),
                     "--no-viz", "--no-figures", "--quiet", *arguments])
        assert code == 0
        assert compiled.compile_notice is before
    assert main(["no-such-scenario", "--quiet"]) == 2  # an error path as well
    assert compiled.compile_notice is before


# -- followers beyond the kernel's inline 7 × 7 scratch ---------------------------------------------------


def chain_urdf(directory: Path, joints: int) -> Path:
    """A serial arm of ``joints`` revolute joints (axes z, y, x in turn), 0.15 m links, a ``tip`` link at its end."""
    links = ['<link name="base"/>']
    parts = []
    for k in range(joints):
        links.append(f'<link name="l{k}"><inertial><origin xyz="0 0 0.075"/><mass value="{1.0 - 0.05 * k:.2f}"/>'
                     '<inertia ixx="0.004" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.001"/></inertial></link>')
        parent = "base" if k == 0 else f"l{k - 1}"
        axis = ("0 0 1", "0 1 0", "1 0 0")[k % 3]
        parts.append(f'<joint name="j{k}" type="revolute"><parent link="{parent}"/><child link="l{k}"/>'
                     f'<origin xyz="0 0 {0.0 if k == 0 else 0.15}"/><axis xyz="{axis}"/>'
                     '<limit lower="-3" upper="3" effort="50" velocity="5"/></joint>')
    links.append('<link name="tip"/>')
    parts.append(f'<joint name="tip_joint" type="fixed"><parent link="l{joints - 1}"/><child link="tip"/>'
                 '<origin xyz="0 0 0.15"/></joint>')
    path = directory / f"chain{joints}.urdf"
    path.write_text(f'<robot name="chain{joints}">' + "".join(links + parts) + "</robot>")
    return path


@pytest.mark.parametrize("cls", [FormationTracking, DelayedFormationTracking])
def test_followers_beyond_seven_joints_match_the_reference(cls, tmp_path, rng, monkeypatch):
    # a 6-joint leader, a 9-joint follower (n > 7: the kernel's dynamic-size scratch) and a 7-joint one
    # (the inline one), on frame-position edges with the posture task: both propagation paths in one run
    monkeypatch.setenv("FORMATION_CODEGEN", "0")  # (generic dynamics: no compile of three new models)
    robots = [Robot.from_urdf(name, chain_urdf(tmp_path, n), placement(xyz=(0.0, 0.4 * k, 0.0)))
              for k, (name, n) in enumerate([("lead", 6), ("nine", 9), ("seven", 7)])]
    graph = FormationGraph(robots, [
        Edge("nine", "lead", FramePositionOffset("tip", "tip", (0.0, 0.4, 0.0)), 30.0),
        Edge("seven", "nine", FramePositionOffset("tip", "tip", (0.0, 0.4, 0.0)), 30.0),
    ], leader="lead")
    controller = cls(graph, SinusoidReference(offset=np.full(6, 0.3), amplitude=np.full(6, 0.1), frequency=np.full(6, 0.5)),
                     damping=1.0, lam=5.0, beta=1.0, epsilon=5.0, pinv_damping=1e-3, posture_gain=2.0)
    initial = initial_states(graph, {name: 0.3 + rng.uniform(-0.05, 0.05, graph.robots[name].n) for name in graph.robot_names})
    settings = SimulationSettings(duration=0.3, control_period=1e-3)
    reference = simulate(controller, settings, initial)
    assert reference.completed and float(np.abs(reference.residual[graph.edges[0].name][0]).max()) > 0.01
    fast = simulate_fast(controller, settings, initial, backend="native")
    assert fast.settings["dynamics"] == "generic"
    assert_same(reference, fast)


# -- sizes the loop cannot hold: refused before the run, never a crash (formation/kernel/common.hpp) -------------


def _paper():
    from formation.paper import section6_graph

    graph = section6_graph()
    return graph, DelayedFormationTracking(graph, SinusoidReference.paper(), damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)


def test_sizes_past_the_loops_integers_or_memory_are_size_errors():
    from formation.errors import SimulationSizeError

    _, controller = _paper()
    compiled = CompiledFormation(controller)
    for settings, expected in (
        (SimulationSettings(duration=1e308, control_period=1e-3), "more samples than the loop can count"),
        (SimulationSettings(duration=1e12, control_period=1e-3), "GiB, more than the"),
        (SimulationSettings(duration=1.0, control_period=1e-3, record_every=2**63), "record_every 9223372036854775808 is past the loop's integers"),
        (SimulationSettings(duration=1.0, control_period=1.0, integration_step=2.0**-31), "sub-steps"),
    ):
        with pytest.raises(SimulationSizeError, match=expected):
            compiled.run(settings)
    # a stride past C++'s int is no longer past the loop's: the run keeps sample 0, as every stride past its end
    kept = compiled.run(SimulationSettings(duration=0.05, control_period=1e-3, record_every=2**31))
    assert kept.status == "completed" and kept.time.tolist() == [0.0]


def test_an_allocation_that_fails_is_a_size_error(monkeypatch):
    from formation.errors import SimulationSizeError

    _, controller = _paper()

    def refused(shapes, threads=1):
        raise MemoryError("std::bad_alloc")

    monkeypatch.setattr(native, "record_arrays", refused)
    with pytest.raises(SimulationSizeError, match=r"could not be allocated \(std::bad_alloc; it needs about"):
        CompiledFormation(controller).run(SimulationSettings(duration=0.05, control_period=1e-3))


@pytest.mark.parametrize("field", ["message_delay", "state_delay"])
def test_a_delay_past_the_run_is_a_delay_to_its_first_sample(field):
    # 10¹² samples crashed the loop (its rings were sized by the delay: Eigen's resize freed the old block and
    # kept pointing at it when the new one could not be had). A delay at or past the run's last sample reaches
    # sample 0 from every sample, so it gives the same run bit for bit as a delay of the run's length.
    from formation.imperfections import Imperfections, Network

    graph, controller = _paper()
    settings = SimulationSettings(duration=0.2, control_period=1e-3)
    compiled = CompiledFormation(controller)

    def world(delay):
        return Imperfections(network=Network.uniform(len(graph.edges), **{field: delay}))

    far, run_length = compiled.run(settings, imperfections=world(10**12)), compiled.run(settings, imperfections=world(200))
    assert far.status == run_length.status == "completed"
    for name in graph.robot_names:
        np.testing.assert_array_equal(far.q[name], run_length.q[name])
        np.testing.assert_array_equal(far.u[name], run_length.u[name])
    shorter = compiled.run(settings, imperfections=world(150))
    assert not np.array_equal(shorter.q["4"], far.q["4"])  # (a delay inside the run is another run)


def test_the_loops_polarisation_is_formations():
    from formation import _native
    from formation.polarisation import POLARISATION

    assert _native.POLARISATION == POLARISATION  # the C++ constants and the ones codegen folds, bit for bit
