"""The compiled fast path (formation._native): its dynamics are Pinocchio's, its runs the reference's.

The trajectories of the paper's controllers are compared on both fast-path
backends in ``test_fast_path.py``; this file covers what only the compiled one
does: rebuilding each arm's model (checked against Pinocchio's own RNEA, ABA and
CRBA for every example arm), teams of different arms in one loop, and Ctrl-C
inside the compiled loop.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time

import numpy as np
import pinocchio as pin
import pytest

from conftest import require_native_backend
from formation import native
from formation.constraints import JointSynchronization
from formation.control import DelayedFormationTracking, FormationRegulation, FormationTracking
from formation.errors import FastPathUnsupportedError, FormationError
from formation.example_robots import ARM_ALIASES, example_robot_by_name
from formation.fast import FastFormation, simulate_fast
from formation.graph import Edge, FormationGraph
from formation.paper import PLANAR_2DOF_URDF, section6_graph
from formation.reference import SinusoidReference
from formation.robot import Robot, placement
from formation.simulation import SimulationSettings, initial_states, simulate
from test_fast_path import assert_same

pytestmark = pytest.mark.usefixtures("native_required")


@pytest.fixture
def native_required():
    require_native_backend()


ARMS = sorted(ARM_ALIASES) + ["planar_2dof"]


def arm_model(name: str) -> pin.Model:
    path = PLANAR_2DOF_URDF if name == "planar_2dof" else example_robot_by_name(name)
    return pin.buildModelFromUrdf(str(path))


@pytest.mark.parametrize("arm", ARMS)
def test_rebuilt_dynamics_equal_pinocchio(arm, rng):
    model = arm_model(arm)
    # a tilted gravity and some armature, so that every term of the rebuild is exercised
    model.gravity.linear = np.array([1.2, -0.7, -9.7])
    model.armature = rng.uniform(0.0, 0.05, model.nv)
    data = model.createData()
    compiled = native.dynamics_from_model(model, arm)
    assert compiled.nv == model.nv
    for _ in range(10):
        q = rng.uniform(-2.0, 2.0, model.nq)
        v, a, tau = (rng.normal(size=model.nv) for _ in range(3))
        tau_pin = pin.rnea(model, data, q, v, a).copy()
        ddq_pin = pin.aba(model, data, q, v, tau).copy()
        mass_pin = pin.crba(model, data, q).copy()
        mass_pin = np.triu(mass_pin) + np.triu(mass_pin, 1).T
        # relative to the size of each quantity: the rebuild only reorders floating-point work
        np.testing.assert_allclose(compiled.rnea(q, v, a), tau_pin, rtol=0, atol=1e-12 * (1 + np.abs(tau_pin).max()))
        np.testing.assert_allclose(compiled.aba(q, v, tau), ddq_pin, rtol=0, atol=1e-11 * (1 + np.abs(ddq_pin).max()))
        np.testing.assert_allclose(compiled.mass_matrix(q), mass_pin, rtol=0, atol=1e-13 * (1 + np.abs(mass_pin).max()))


def test_negative_axes_are_rebuilt_as_aligned_joints_with_a_sign():
    # The planar arm's joints turn about (0, -1, 0): Pinocchio's parser makes them generic
    # RevoluteUnaligned joints, the rebuild an RY joint on −q. Its dynamics are checked above;
    # here the reparametrisation itself, on a model with one joint of each negative axis.
    model = pin.Model()
    parent = 0
    for k, axis in enumerate(np.eye(3)):
        joint = pin.JointModelRevoluteUnaligned(-axis)
        parent = model.addJoint(parent, joint, pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.2 * k])), f"r{k}")
        model.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
    prismatic = model.addJoint(parent, pin.JointModelPrismaticUnaligned(np.array([0.0, 0.0, -1.0])), pin.SE3.Identity(), "p")
    model.appendBodyToJoint(prismatic, pin.Inertia.Random(), pin.SE3.Identity())
    data = model.createData()
    compiled = native.dynamics_from_model(model)
    rng = np.random.default_rng(3)
    q, v, tau = (rng.normal(size=model.nv) for _ in range(3))
    np.testing.assert_allclose(compiled.aba(q, v, tau), pin.aba(model, data, q, v, tau), rtol=1e-11, atol=1e-11)


def test_joints_it_cannot_rebuild_are_named():
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelHelicalUnaligned(np.array([0.0, 0.0, 1.0]), 0.01), pin.SE3.Identity(), "screw")
    model.appendBodyToJoint(joint, pin.Inertia.Random(), pin.SE3.Identity())
    with pytest.raises(FastPathUnsupportedError, match="screw.*HelicalUnaligned.*JointModelRX") as error:
        native.dynamics_from_model(model, "r1")
    assert isinstance(error.value, FormationError)


# -- teams of different arms: one compiled loop ------------------------------------------------------------


def synchronised_team(robots, leader):
    names = [robot.name for robot in robots]
    edges = [Edge(names[0], name, JointSynchronization(), 20.0) for name in names[1:]]
    return FormationGraph(robots, edges, leader=leader)


def test_rotated_bases_run_natively_and_match_the_reference(rng):
    robots = [
        Robot.from_urdf("1", PLANAR_2DOF_URDF),
        Robot.from_urdf("2", PLANAR_2DOF_URDF, placement(xyz=(0.0, 0.6, 0.0), rpy=(0.3, 0.0, 0.0))),
        Robot.from_urdf("3", PLANAR_2DOF_URDF, placement(xyz=(0.0, 1.2, 0.0), rpy=(0.0, 0.0, 1.0))),
    ]
    graph = synchronised_team(robots, "1")
    controller = DelayedFormationTracking(graph, SinusoidReference.paper(), damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)
    fast = FastFormation(controller)
    assert fast.backend == "native"
    settings = SimulationSettings(duration=0.5, control_period=1e-3, saturate_torques=True)
    initial = initial_states(graph, {name: rng.uniform(-0.5, 0.5, 2) for name in graph.robot_names})
    assert_same(simulate(controller, settings, initial), fast.run(settings, initial))


@pytest.mark.parametrize("controller_class", [FormationRegulation, FormationTracking, DelayedFormationTracking])
def test_different_six_joint_arms_match_the_reference(controller_class, rng):
    robots = [
        Robot.from_urdf("ur5", example_robot_by_name("ur5")),
        Robot.from_urdf("ur3", example_robot_by_name("ur3"), placement(xyz=(0.8, 0.0, 0.0))),
        Robot.from_urdf("ur10", example_robot_by_name("ur10"), placement(xyz=(0.0, 1.2, 0.0), rpy=(0.0, 0.0, 0.5))),
    ]
    if controller_class is FormationRegulation:  # a cycle, with an offset on one edge
        edges = [
            Edge("ur5", "ur3", JointSynchronization(), 20.0),
            Edge("ur3", "ur10", JointSynchronization(0.1), 15.0),
            Edge("ur10", "ur5", JointSynchronization(), 10.0),
        ]
        graph = FormationGraph(robots, edges, leader="ur5")
        controller = FormationRegulation(graph, np.full(6, 0.2), damping=1.0, leader_stiffness=20.0)
    else:
        graph = synchronised_team(robots, "ur5")
        reference = SinusoidReference(offset=np.zeros(6), amplitude=np.full(6, 0.2), frequency=np.full(6, 0.5))
        controller = controller_class(graph, reference, damping=1.0, lam=10.0, beta=2.0, epsilon=5.0)
    settings = SimulationSettings(duration=0.2, control_period=1e-3)
    initial = initial_states(graph, {name: rng.uniform(-0.3, 0.3, 6) for name in graph.robot_names})
    reference_run = simulate(controller, settings, initial)
    assert reference_run.status == "completed"
    assert_same(reference_run, simulate_fast(controller, settings, initial, backend="native"))


# -- Ctrl-C inside the compiled loop ----------------------------------------------------------------------


def test_sigint_inside_the_compiled_loop_keeps_what_was_computed(monkeypatch, python_sigint):
    # A real SIGINT from another process, sent once the compiled loop is demonstrably inside its long
    # C++ call: a thread watches the kernel's live count of recorded samples (the loop releases the
    # GIL) and launches the kill when it has passed 200. An event, not a delay racing the set-up.
    graph = section6_graph()
    controller = DelayedFormationTracking(graph, SinusoidReference.paper(), damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)
    settings = SimulationSettings(duration=600.0, control_period=1e-3, record_every=10)  # seconds of work
    killers, kernels = [], []
    make_kernel = native.kernel

    def kernel_watched(team):
        kernels.append(make_kernel(team))
        return kernels[-1]

    def kill_when_running() -> None:
        deadline = time.monotonic() + 120  # bounds a loop that never starts
        while time.monotonic() < deadline and not (kernels and kernels[0].count > 200):
            time.sleep(0.001)
        killers.append(subprocess.Popen(["kill", "-INT", str(os.getpid())]))

    monkeypatch.setattr(native, "kernel", kernel_watched)
    watcher = threading.Thread(target=kill_when_running)
    watcher.start()
    result = simulate_fast(controller, settings, backend="native")
    watcher.join()
    killers[0].wait(timeout=10)
    assert result.status == "interrupted", result.stop_reason
    assert 0 < result.time.size < settings.samples // 10 + 1  # it stopped before the end of the run
    # what was kept is the run itself: the same samples as an uninterrupted run of that length
    monkeypatch.setattr(native, "kernel", make_kernel)
    stop = float(result.time[-1])
    again = simulate_fast(controller, SimulationSettings(duration=stop, control_period=1e-3, record_every=10), backend="native")
    for name in graph.robot_names:
        np.testing.assert_array_equal(result.q[name], again.q[name])


def test_the_compiled_loop_releases_the_gil(monkeypatch, python_sigint):
    # A thread that needs the interpreter sends SIGINT once the compiled loop has begun. If the
    # loop held the GIL, the thread could only do so after the loop ended: the run would have
    # computed every sample. With the GIL released it stops early.
    graph = section6_graph()
    controller = DelayedFormationTracking(graph, SinusoidReference.paper(), damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)
    settings = SimulationSettings(duration=600.0, control_period=1e-3, record_every=100)  # seconds of work
    entered = threading.Event()
    make_kernel = native.kernel

    class Watched:  # the kernel, telling the thread when run() is called
        def __init__(self, compiled):
            self.compiled = compiled

        def __getattr__(self, name):  # what it does not change: the kernel's own
            return getattr(self.compiled, name)

        def start(self, options):
            return self.compiled.start(options)

        def run(self, *args):
            entered.set()
            return self.compiled.run(*args)

        def take_singularities(self):
            return self.compiled.take_singularities()

        @property
        def count(self):
            return self.compiled.count

    monkeypatch.setattr(native, "kernel", lambda team: Watched(make_kernel(team)))
    thread = threading.Thread(target=lambda: entered.wait(30) and os.kill(os.getpid(), signal.SIGINT))
    thread.start()
    result = simulate_fast(controller, settings, backend="native")
    thread.join()
    assert result.status == "interrupted"
    assert result.time.size < settings.samples // 100 + 1


def test_one_fast_formation_runs_on_two_threads_at_once(paper_graph):
    # Each run's kernel has its own copies of the models, and each run its own observers.
    controller = DelayedFormationTracking(paper_graph, SinusoidReference.paper(), damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)
    settings = SimulationSettings(duration=2.0, control_period=1e-3)
    fast = FastFormation(controller, backend="native")
    alone = fast.run(settings)
    results, seen = [None, None], [[], []]

    class Seen:
        observe_every = 0.5

        def __init__(self, log):
            self.log = log

        def __call__(self, k, t, states, torques):
            self.log.append((k, states["4"].q.copy()))

    def work(slot):
        results[slot] = fast.run(settings, observers=[Seen(seen[slot])] if slot == 0 else [])

    threads = [threading.Thread(target=work, args=(slot,)) for slot in (0, 1)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for result in results:
        for name in paper_graph.robot_names:
            np.testing.assert_array_equal(result.q[name], alone.q[name])
    assert [k for k, _ in seen[0]] == [0, 500, 1000, 1500, 2000] and seen[1] == []
    for k, q in seen[0]:
        np.testing.assert_array_equal(q, alone.q["4"][k])


# -- the Python side of the backends ----------------------------------------------------------------------


def test_the_fast_path_is_the_compiled_loop(paper_graph):
    controller = FormationRegulation(paper_graph, [0.1, 0.2], damping=4.0, leader_stiffness=10.0)
    assert FastFormation(controller).backend == "native"
    with pytest.raises(FastPathUnsupportedError, match="valid: 'auto', 'native'"):
        FastFormation(controller, backend="fortran")


def test_native_requested_without_the_extension_says_how_to_get_it(paper_graph, monkeypatch):
    monkeypatch.setattr(native, "_native", None)
    monkeypatch.setattr(native, "_IMPORT_ERROR", "ImportError: no module")
    controller = FormationRegulation(paper_graph, [0.1, 0.2], damping=4.0, leader_stiffness=10.0)
    with pytest.raises(FastPathUnsupportedError, match="not built.*compiler"):
        FastFormation(controller, backend="native")
    with pytest.raises(FastPathUnsupportedError, match="not built.*compiler"):
        FastFormation(controller)  # and formation-run takes the per-robot path (tests/test_scenario_selection.py)


def _two_arm_team(**changes):
    """The kernel options of two planar arms on one joint-synchronisation edge, regulation; ``changes``:
    ``group__field=value`` (e.g. ``edges__rows=...``)."""
    compiled = native.dynamics_from_model(arm_model("planar_2dof"))
    groups = dict(
        robots=dict(models=[compiled, compiled], base_rotation=np.tile(np.eye(3), (2, 1, 1)),
                    base_translation=np.zeros((2, 3)), continuous=np.zeros(4, dtype=np.int64), damping=np.zeros(8),
                    effort_limit=np.ones(4)),
        edges=dict(kinds=["joint_sync"], i=np.array([0]), j=np.array([1]), rows=np.array([2]),
                   frame_i=np.array([-1]), frame_j=np.array([-1]), gains=np.zeros(4), parameters=np.zeros(2),
                   parameter_counts=np.array([2]), wrap=np.zeros(2, dtype=np.int64)),
        law=dict(tracking=False, leader_stiffness=np.eye(2)),
        plant=dict(control_period=1e-3, step=1e-3, substeps=1, rk4=True),
        world=dict(),
    )
    for key, value in changes.items():
        group, field = key.split("__")
        groups[group][field] = value
    return native.options("TeamOptions", **{
        group: native.options(f"{group.capitalize()}Options", **fields) for group, fields in groups.items()
    })


def _run_options(**changes):
    """One run's arrays for the two-arm team: 2 samples recorded, sample-major."""
    arrays = dict(X=np.zeros(8), U=np.zeros(4), R=np.zeros(2), ref_p=np.zeros((2, 2)), ref_v=np.zeros((2, 2)),
                  ref_a=np.zeros((2, 2)), rec_k=np.zeros(2, dtype=np.int64), rec_X=np.zeros((2, 8)),
                  rec_U=np.zeros((2, 4)), rec_R=np.zeros((2, 2)), rec_V=np.zeros(2), record_every=1)
    return native.options("RunOptions", **{**arrays, **changes})


def test_kernel_checks_array_sizes():
    native.kernel(_two_arm_team())
    with pytest.raises(ValueError, match="continuous"):
        native.kernel(_two_arm_team(robots__continuous=np.zeros(3, dtype=np.int64)))
    with pytest.raises(ValueError, match="edges.wrap"):
        native.kernel(_two_arm_team(edges__wrap=np.zeros(1, dtype=np.int64)))
    with pytest.raises(ValueError, match="damping"):
        native.kernel(_two_arm_team(robots__damping=np.zeros((1, 2, 2))))
    with pytest.raises(ValueError, match="endpoint"):
        native.kernel(_two_arm_team(edges__j=np.array([2])))
    with pytest.raises(ValueError, match="edges.gains"):
        native.kernel(_two_arm_team(edges__rows=np.array([3])))
    with pytest.raises(ValueError, match="synchronisation joins robots"):
        native.kernel(_two_arm_team(edges__rows=np.array([1]), edges__parameters=np.zeros(1),
                                    edges__parameter_counts=np.array([1]), edges__gains=np.zeros(1),
                                    edges__wrap=np.zeros(1, dtype=np.int64)))
    with pytest.raises(ValueError, match="edge kind 'spring': the loop computes 'joint_sync', 'frame_position', 'frame_pose', 'distance', 'root_sync'"):
        native.kernel(_two_arm_team(edges__kinds=["spring"]))
    with pytest.raises(ValueError, match=r"rows: 1 \(distance\)"):  # a distance edge has one row
        native.kernel(_two_arm_team(edges__kinds=["distance"]))
    with pytest.raises(ValueError, match="6 .frame pose"):  # a frame-pose edge has 6 rows
        native.kernel(_two_arm_team(edges__kinds=["frame_pose"]))
    pose = dict(edges__kinds=["frame_pose"], edges__rows=np.array([6]), edges__gains=np.zeros(36),
                edges__wrap=np.zeros(6, dtype=np.int64))
    with pytest.raises(ValueError, match="T_d⁻¹"):  # its parameter is T_d⁻¹, 16 values
        native.kernel(_two_arm_team(**pose))
    with pytest.raises(ValueError, match="frame_i, frame_j"):
        native.kernel(_two_arm_team(**pose, edges__parameters=np.eye(4).ravel(), edges__parameter_counts=np.array([16])))
    with pytest.raises(ValueError, match="each robot must come after its parent"):
        native.kernel(_two_arm_team(law__tracking=True, law__lam=np.eye(2), law__beta=np.zeros(2), law__epsilon=np.zeros(2),
                                    law__parent=np.array([1]), law__parent_edge=np.array([0]), law__postures=np.zeros(4)))
    with pytest.raises(ValueError, match="edges.rows"):
        native.kernel(_two_arm_team(edges__rows=np.array([-1])))
    with pytest.raises(TypeError, match="no field 'edge_dim'; its fields: .*rows"):
        _two_arm_team(edges__edge_dim=np.array([2]))
    kernel = native.kernel(_two_arm_team())
    with pytest.raises(ValueError, match="record_every"):
        kernel.start(_run_options(record_every=0))
    with pytest.raises(ValueError, match="X .2 M.: expected a writeable C-contiguous array of float64"):
        kernel.start(_run_options(X=np.zeros(8, dtype=np.float32)))  # (written in place: never a converted copy)
    with pytest.raises(ValueError, match="rec_X"):
        kernel.start(_run_options(rec_X=np.zeros((3, 8))))
    with pytest.raises(RuntimeError, match="before Kernel.start"):
        kernel.run(0, 1, False)  # (no run started: every check above refused before starting one)
    with pytest.raises(ValueError, match="at least one joint"):
        native.kernel(_two_arm_team(robots__models=[native.dynamics_from_model(pin.Model())] * 2))


def test_sizes_past_the_loops_types_are_refused_before_anything_is_allocated():
    # a record stride past int64 is a TypeError of the option itself; sizes whose products do not fit
    # the loop's indices, and allocations that fail, are _native.SizeError (a ValueError) or MemoryError,
    # never a crash: formation.compiled raises SimulationSizeError for both (tests/test_compiled.py)
    from formation import _native

    kernel = native.kernel(_two_arm_team())
    with pytest.raises(TypeError):
        _run_options(record_every=2**63)
    # a delay past the run's samples reaches sample 0, as one of the run's length does: no ring longer than the run
    delayed = _two_arm_team(law__tracking=True, law__delayed=True, law__lam=np.eye(2), law__beta=np.zeros(2),
                            law__epsilon=np.zeros(2), law__parent=np.array([0]), law__parent_edge=np.array([0]),
                            law__postures=np.zeros(4), world__message_delay=np.array([10**12]),
                            world__state_delay=np.array([0]))
    kernel = native.kernel(delayed)
    kernel.start(_run_options(rec_V=np.empty(0)))
    assert kernel.run(0, 2, False) == (native.STATUS_OK, 1)
    assert issubclass(_native.SizeError, ValueError) and native.size_errors() == (MemoryError, _native.SizeError)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_full_recording_stops_the_run_on_any_thread_count(threads):
    # on 2 threads the samples run inside one OpenMP region (formation/kernel/threads.hpp): what the
    # loop throws there still reaches Python, and the samples recorded so far stay counted
    if threads > 1 and not native.openmp_available():
        pytest.skip("this build has no OpenMP")
    kernel = native.kernel(_two_arm_team())
    kernel.start(_run_options(ref_p=np.zeros((10, 2)), ref_v=np.zeros((10, 2)), ref_a=np.zeros((10, 2)), threads=threads))
    with pytest.raises(RuntimeError, match="recording arrays are full"):
        kernel.run(0, 5, False)
    assert kernel.count == 2


def probes():
    """formation._probes (the benchmarks' probes), built beside formation._native."""
    return pytest.importorskip("formation._probes")


def _segments(begin: int, end: int, threads: int) -> list[range]:
    """The threads' own segments of items begin .. end-1 (spin_team::Shares: equal shares in order)."""
    items = end - begin
    return [range(begin + items * t // threads, begin + items * (t + 1) // threads) for t in range(threads)]


@pytest.mark.parametrize(("begin", "end", "threads", "grain"), [(0, 100, 2, 8), (5, 1005, 3, 7), (0, 3, 2, 8), (4, 4, 2, 8)])
def test_shares_give_every_item_to_one_thread_its_owner_first(begin, end, threads, grain):
    # how every parallel phase of the compiled loop hands out its robots (formation/kernel/threads.hpp)
    if not native.openmp_available():
        pytest.skip("this build has no OpenMP")
    items = list(range(begin, end))
    # free-running: every item exactly once (the probe also counts items taken twice, and raises)
    taker, order = probes().shares_probe(begin=begin, end=end, threads=threads, grain=grain)
    assert sorted(order) == items and all(0 <= t < threads for t in taker)
    # one thread alone before the others start: it takes its own segment from the front, then each
    # other's from its back, in grains, the next thread's first; the others find nothing left
    segments = _segments(begin, end, threads)
    for first in range(threads):
        taker, order = probes().shares_probe(begin=begin, end=end, threads=threads, grain=grain, first=first)
        expected = list(segments[first])
        for d in range(1, threads):
            other = segments[(first + d) % threads]
            for hi in range(other.stop, other.start, -grain):
                expected += range(max(other.start, hi - grain), hi)
        assert order == expected and taker == [first] * len(items)
    with pytest.raises(ValueError, match="grain >= 1"):
        probes().shares_probe(begin=0, end=10, threads=2, grain=0)


def test_dynamics_check_vector_sizes():
    compiled = native.dynamics_from_model(arm_model("planar_2dof"))
    for call in (lambda: compiled.rnea(np.zeros(3), np.zeros(2), np.zeros(2)),
                 lambda: compiled.aba(np.zeros(2), np.zeros(1), np.zeros(2)),
                 lambda: compiled.mass_matrix(np.zeros(5))):
        with pytest.raises(ValueError, match="nv = 2"):
            call()
