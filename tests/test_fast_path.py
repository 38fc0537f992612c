"""The fast (batched) path gives the reference path's trajectories, and refuses what it cannot do."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from formation.constraints import FramePoseOffset, FramePositionOffset, JointSynchronization
from formation.control import DelayedFormationTracking, FormationRegulation, FormationTracking
from formation.errors import FormationError
from formation.fast import FastPathUnsupportedError, rnea_polarised, simulate_fast
from formation.graph import Edge, FormationGraph
from formation.paper import PLANAR_2DOF_URDF, planar_arms
from formation.reference import SinusoidReference, WaypointReference
from formation.robot import Robot, placement
from formation.simulation import RobotState, SimulationSettings, initial_states, simulate

TOL = 1e-9


def assert_same(reference, fast, tol=TOL):
    assert fast.status == reference.status
    assert fast.stop_reason == reference.stop_reason
    compiled_only = {key: fast.settings[key] for key in ("dynamics", "threads") if key in fast.settings}
    assert fast.settings == {**reference.settings, "engine": "fast", "backend": fast.settings["backend"], **compiled_only}
    assert fast.leader == reference.leader
    np.testing.assert_array_equal(fast.time, reference.time)
    for table in ("q", "v", "u", "residual"):
        ref_table, fast_table = getattr(reference, table), getattr(fast, table)
        assert list(fast_table) == list(ref_table)
        for key in ref_table:
            assert fast_table[key].shape == ref_table[key].shape
            np.testing.assert_allclose(fast_table[key], ref_table[key], rtol=0, atol=tol, err_msg=f"{table}/{key}")
    for name in ("leader_reference", "leader_velocity_reference", "leader_error", "leader_velocity_error"):
        np.testing.assert_allclose(getattr(fast, name), getattr(reference, name), rtol=0, atol=tol, err_msg=name)
    if reference.lyapunov is None:
        assert fast.lyapunov is None
    else:
        np.testing.assert_allclose(fast.lyapunov, reference.lyapunov, rtol=tol, atol=tol)


# -- the polarisation identity behind the single batched RNEA call -----------------------------


@pytest.mark.parametrize("which", ["planar_2dof", "sample_manipulator"])
def test_polarised_rnea_matches_crba_coriolis_gravity(which, rng):
    if which == "planar_2dof":
        model = pin.buildModelFromUrdf(str(PLANAR_2DOF_URDF))
    else:
        model = pin.buildSampleModelManipulator()
    data = model.createData()
    for _ in range(5):
        q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
        v, w, a = (rng.normal(size=model.nv) for _ in range(3))
        coriolis_v = pin.computeCoriolisMatrix(model, data, q, v).copy()
        coriolis_w = pin.computeCoriolisMatrix(model, data, q, w).copy()
        # Pinocchio's C is the Christoffel one: C(q, v) w = C(q, w) v.
        np.testing.assert_allclose(coriolis_v @ w, coriolis_w @ v, atol=1e-10)
        mass = pin.crba(model, data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        gravity = pin.computeGeneralizedGravity(model, data, q).copy()
        expected = mass @ a + coriolis_v @ w + gravity
        np.testing.assert_allclose(rnea_polarised(model, data, q, v, w, a), expected, atol=1e-10)


# -- formations ----------------------------------------------------------------------------------


def cyclic_graph():
    """Five arms, a ring plus a chord (two cycles), some offsets, mixed edge orientations."""
    robots = planar_arms(5)
    edges = [
        Edge("1", "2", JointSynchronization(), 20.0),
        Edge("3", "2", JointSynchronization([0.1, -0.2]), [15.0, 25.0]),
        Edge("3", "4", JointSynchronization(), 20.0),
        Edge("4", "5", JointSynchronization(0.05), 10.0),
        Edge("5", "1", JointSynchronization(), [[20.0, 3.0], [3.0, 12.0]]),
        Edge("2", "4", JointSynchronization(), 8.0),
    ]
    return FormationGraph(robots, edges, leader="3")


def random_tree(rng, count=12):
    """``count`` arms in a random tree, random edge orientations, offsets and gains; robots shuffled."""
    names = [f"a{k}" for k in range(count)]
    edges = []
    for k in range(1, count):
        parent = names[int(rng.integers(0, k))]
        child = names[k]
        first, second = (parent, child) if rng.random() < 0.5 else (child, parent)
        offset = rng.normal(scale=0.1, size=2) if rng.random() < 0.5 else 0.0
        gain = [[18.0, 2.0], [2.0, 14.0]] if k == 3 else float(rng.uniform(10.0, 25.0))
        edges.append(Edge(first, second, JointSynchronization(offset), gain))
    order = rng.permutation(count)
    robots = [Robot.from_urdf(names[k], PLANAR_2DOF_URDF, placement(xyz=(0.0, 0.5 * k, 0.0))) for k in order]
    return FormationGraph(robots, edges, leader=names[4])


def out_of_formation(graph, rng, speed=0.4):
    q0 = {name: rng.uniform(-0.6, 0.6, size=2) for name in graph.robot_names}
    v0 = {name: rng.normal(scale=speed, size=2) for name in graph.robot_names}
    return initial_states(graph, q0, v0)


def tracking_gains(graph, rng, per_robot):
    if not per_robot:
        return dict(damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)
    names = graph.robot_names
    damping = {name: float(rng.uniform(3.0, 5.0)) for name in names}
    damping[names[1]] = [[4.0, 0.5], [0.5, 3.0]]
    return dict(
        damping=damping,
        lam=[20.0, 15.0],
        beta={name: float(rng.uniform(3.0, 6.0)) for name in names},
        epsilon={name: float(rng.uniform(5.0, 12.0)) for name in names if name != graph.leader},
        pinv_damping=0.1,
    )


# -- same trajectories ------------------------------------------------------------------------


@pytest.mark.parametrize("saturate", [False, True])
def test_regulation_on_a_graph_with_cycles(saturate, rng, fast_backend):
    graph = cyclic_graph()
    controller = FormationRegulation(graph, [0.5, -0.3], damping=4.0, leader_stiffness=[30.0, 20.0])
    settings = SimulationSettings(duration=0.8, control_period=1e-3, saturate_torques=saturate)
    initial = out_of_formation(graph, rng)
    assert_same(simulate(controller, settings, initial), simulate_fast(controller, settings, initial, backend=fast_backend))


@pytest.mark.parametrize("controller_class", [FormationTracking, DelayedFormationTracking])
def test_tracking_on_the_paper_tree(controller_class, paper_graph, out_of_formation, fast_backend):
    controller = controller_class(paper_graph, SinusoidReference.paper(), damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)
    settings = SimulationSettings(duration=0.8, control_period=1e-3, saturate_torques=True)
    reference = simulate(controller, settings, out_of_formation)
    fast = simulate_fast(controller, settings, out_of_formation, backend=fast_backend)
    assert_same(reference, fast)


def test_two_threads_give_the_same_run(paper_graph, out_of_formation):
    # (short: on a loaded machine, OpenMP with 2 threads on 5 robots can be very slow)
    controller = DelayedFormationTracking(paper_graph, SinusoidReference.paper(), damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)
    settings = SimulationSettings(duration=0.05, control_period=1e-3)
    assert_same(simulate(controller, settings, out_of_formation), simulate_fast(controller, settings, out_of_formation, num_threads=2))


@pytest.mark.parametrize("controller_class", [FormationTracking, DelayedFormationTracking])
@pytest.mark.parametrize("per_robot", [False, True])
def test_tracking_on_a_random_tree(controller_class, per_robot, rng, fast_backend):
    graph = random_tree(rng)
    reference_motion = SinusoidReference(offset=[0.3, -0.2], amplitude=[0.5, 0.4], frequency=[0.5, 0.8], phase=[0.0, 1.0])
    controller = controller_class(graph, reference_motion, **tracking_gains(graph, rng, per_robot))
    settings = SimulationSettings(duration=0.5, control_period=2e-3, integration_step=1e-3)
    initial = out_of_formation(graph, rng)
    assert_same(simulate(controller, settings, initial), simulate_fast(controller, settings, initial, backend=fast_backend))


def test_waypoints_semi_implicit_euler_and_decimation(paper_graph, out_of_formation, fast_backend):
    waypoints = WaypointReference([0.0, 0.3, 0.6], [[0.0, 0.0], [0.5, -0.4], [0.2, 0.3]])
    controller = DelayedFormationTracking(paper_graph, waypoints, damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)
    settings = SimulationSettings(duration=0.6, control_period=1e-3, integrator="semi_implicit_euler", record_every=7)
    assert_same(simulate(controller, settings, out_of_formation), simulate_fast(controller, settings, out_of_formation, backend=fast_backend))


def test_divergence_stops_like_the_reference(paper_graph, out_of_formation, fast_backend):
    controller = FormationTracking(paper_graph, SinusoidReference.paper(), damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)
    settings = SimulationSettings(duration=1.0, control_period=1e-3, state_limit=0.75)
    reference = simulate(controller, settings, out_of_formation)
    assert reference.status == "diverged"
    assert_same(reference, simulate_fast(controller, settings, out_of_formation, backend=fast_backend))


def test_default_initial_state(paper_graph, fast_backend):
    controller = FormationRegulation(paper_graph, [0.4, 0.2], damping=4.0, leader_stiffness=25.0)
    settings = SimulationSettings(duration=0.3, control_period=1e-3)
    assert_same(simulate(controller, settings), simulate_fast(controller, settings, backend=fast_backend))


# -- refused ----------------------------------------------------------------------------------


def test_the_numpy_backend_is_retired(paper_graph):
    controller = FormationRegulation(paper_graph, [0.0, 0.0], damping=4.0, leader_stiffness=10.0)
    with pytest.raises(FastPathUnsupportedError, match="valid: 'auto', 'native' .*NumPy backend is retired"):
        simulate_fast(controller, SimulationSettings(duration=0.01, control_period=1e-3), backend="numpy")


def test_pose_edges_run_compiled(fast_backend):
    # frame_pose edges are no longer refused: the compiled loop computes them, their exact Jacobian
    # rates too (more in tests/test_compiled.py)
    robots = planar_arms(2)
    graph = FormationGraph(robots, [Edge("1", "2", FramePoseOffset("tool", "tool", (0.0, 0.5, 0.0)))], "1")
    controller = FormationRegulation(graph, [0.3, 0.4], damping=4.0, leader_stiffness=10.0)
    settings = SimulationSettings(duration=0.2, control_period=1e-3)
    reference = simulate(controller, settings)
    assert np.abs(reference.residual[graph.edges[0].name]).max() > 0.1  # the edge pulls
    assert_same(reference, simulate_fast(controller, settings, backend=fast_backend))


def test_refuses_controller_subclasses(paper_graph, fast_backend):
    class Custom(FormationRegulation):
        pass

    controller = Custom(paper_graph, [0.0, 0.0], damping=4.0, leader_stiffness=10.0)
    with pytest.raises(FastPathUnsupportedError, match="Custom"):
        simulate_fast(controller, SimulationSettings(duration=0.01, control_period=1e-3), backend=fast_backend)


def test_observers_see_the_same_samples_as_on_the_per_robot_path(fast_backend):
    from formation.fast import simulate_fast
    from formation.paper import SECTION6_GAINS as g, section6_graph
    from formation import DelayedFormationTracking, SinusoidReference

    graph = section6_graph()
    controller = DelayedFormationTracking(
        graph, SinusoidReference.paper(), damping=g["damping"], lam=g["lam"], beta=g["beta"], epsilon=g["epsilon"]
    )
    settings = SimulationSettings(duration=0.05, control_period=1e-3)

    def recorder(log):
        return lambda k, t, states, torques: log.append((k, t, list(states), states["4"].q.copy(), torques["4"].copy()))

    fast_log, reference_log = [], []
    simulate_fast(controller, settings, observers=[recorder(fast_log)], backend=fast_backend)
    simulate(controller, settings, observers=[recorder(reference_log)])
    assert len(fast_log) == len(reference_log) == settings.samples + 1
    for (kf, tf, nf, qf, uf), (kr, tr, nr, qr, ur) in zip(fast_log, reference_log):
        assert (kf, tf, nf) == (kr, tr, nr)
        np.testing.assert_allclose(qf, qr, atol=1e-12)
        np.testing.assert_allclose(uf, ur, atol=1e-9)


def test_observers_that_declare_a_period_are_called_at_that_stride(fast_backend, paper_graph, out_of_formation):
    controller = DelayedFormationTracking(paper_graph, SinusoidReference.paper(), damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)
    settings = SimulationSettings(duration=0.105, control_period=1e-3)

    class Sparse:
        observe_every = 0.01  # s: every 10th sample is enough

        def __init__(self):
            self.calls = []

        def __call__(self, k, t, states, torques):
            self.calls.append((k, states["5"].q.copy(), torques["5"].copy()))

    sparse, every = Sparse(), []
    result = simulate_fast(controller, settings, out_of_formation, observers=[sparse], backend=fast_backend)
    simulate_fast(controller, settings, out_of_formation, backend=fast_backend,
                  observers=[lambda k, t, states, torques: every.append(k)])
    assert [k for k, _, _ in sparse.calls] == list(range(0, 101, 10)) + [105]  # and the last sample
    assert every == list(range(106))  # an observer without a period sees every sample
    for k, q, u in sparse.calls:
        np.testing.assert_array_equal(q, result.q["5"][k])
        np.testing.assert_array_equal(u, result.u["5"][k])


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # inf − inf, on purpose
@pytest.mark.parametrize("saturate", [False, True])
def test_a_non_finite_torque_stops_like_the_reference(saturate, fast_backend):
    # Robot 2 starts at q = inf: its torque is NaN, its neighbours' are ±inf (finite once
    # saturated). Every path must stop at once and name the same robot.
    robots = [Robot.from_urdf(str(k), PLANAR_2DOF_URDF, placement(xyz=(0.0, 0.5 * k, 0.0))) for k in range(1, 4)]
    graph = FormationGraph(robots, [Edge("1", "2", JointSynchronization(), 20.0), Edge("3", "2", JointSynchronization(), 20.0)], "3")
    controller = FormationRegulation(graph, [0.5, 0.0], damping=4.0, leader_stiffness=30.0)
    initial = dict(initial_states(graph))
    initial["2"] = RobotState(np.array([np.inf, 0.0]), np.zeros(2))
    settings = SimulationSettings(duration=0.01, control_period=1e-3, saturate_torques=saturate)
    reference = simulate(controller, settings, initial)
    assert reference.status == "diverged" and "non-finite torque" in reference.stop_reason
    fast = simulate_fast(controller, settings, initial, backend=fast_backend)
    assert (fast.status, fast.stop_reason) == (reference.status, reference.stop_reason)


def test_observer_stride_reads_observe_every():
    from formation.simulation import observer_stride

    def with_period(period):
        observer = lambda k, t, states, torques: None  # noqa: E731
        observer.observe_every = period
        return observer

    plain = lambda k, t, states, torques: None  # noqa: E731
    assert observer_stride([with_period(0.02)], 1e-3) == 20
    assert observer_stride([with_period(0.02), with_period(0.005)], 1e-3) == 5  # the most demanding wins
    assert observer_stride([with_period(0.02), plain], 1e-3) == 1  # one that wants every sample
    assert observer_stride([with_period(float("nan"))], 1e-3) == 1
    assert observer_stride([with_period(0.0)], 1e-3) == 1
    assert observer_stride([with_period(1e-4)], 1e-3) == 1
    assert observer_stride([with_period(float("inf"))], 1e-3) >= 10**12  # only the last sample
