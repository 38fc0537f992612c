"""The compiled loop's speed paths change no result: threads (bit for bit) and generated dynamics (to 1e-12).

* Threads: within one sample the robots are independent (all followers at once
  under delayed propagation, level by level under instant propagation), and each
  robot's arithmetic is the same whichever thread does it, so 1, 2 and 3 threads
  give identical arrays, bit for bit, for every controller, with frame edges (position
  and pose), and in an imperfect world (per-edge delays and losses, sensing, model error).
* Generated dynamics (formation.codegen): the kernel with generated RNEA, ABA and
  frame terms against the same kernel on Pinocchio's generic algorithms
  (``FORMATION_CODEGEN=0``), and both against the per-robot reference path.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from conftest import require_native_backend
from pose_teams import planar_pose_chain

from formation import native
from formation.compiled import CompiledFormation, _threads
from formation.errors import FastPathUnsupportedError
from formation.imperfections import Imperfections, ModelError, Network, SensorModel, Sensing
from formation.scenario import build, load_scenario
from formation.shipped import SCENARIOS_DIR
from formation.simulation import simulate

TEAMS = {
    "paper": ("paper.yaml", 0.5),
    "paper_instant": ("paper_instant.yaml", 0.5),
    "regulation": ("regulation.yaml", 0.5),
    "ur5_pandas": ("ur5_pandas.yaml", 0.1),
    "kinova_pair": ("kinova_pair.yaml", 0.1),
    "panda_xarm7_pose": ("panda_xarm7_pose.yaml", 0.1),  # a Panda leading an xArm7 over one frame_pose edge
}


def random_tree(count: int, seed: int, duration: float = 0.1):
    """``count`` planar 2-DOF arms in a random recursive tree, instant tracking (FormationTracking).

    Each arm's parent is drawn from the arms before it; every third edge holds the tools
    together in the arms' x-z plane (``frame_offset``: a task-space follower), the others synchronise
    the joints. On 2 and 3 threads the followers' runs (the compiled loop's depth-first shares)
    then hang from robots of other runs at many places.
    """
    from types import SimpleNamespace

    from formation.constraints import FramePositionOffset, JointSynchronization
    from formation.control import FormationTracking
    from formation.graph import Edge, FormationGraph
    from formation.paper import PLANAR_2DOF_URDF
    from formation.reference import SinusoidReference
    from formation.robot import Robot, placement
    from formation.simulation import SimulationSettings, initial_states

    rng = np.random.default_rng(seed)
    robots = [Robot.from_urdf(str(k), PLANAR_2DOF_URDF, placement(xyz=(0.0, 0.5 * k, 0.0))) for k in range(count)]
    edges = []
    for k in range(1, count):
        parent = int(rng.integers(0, k))
        constraint = FramePositionOffset("tool", "tool", (0.0, 0.0, 0.0), axes="xz") if k % 3 == 0 else JointSynchronization()
        edges.append(Edge(str(parent), str(k), constraint, 20.0))
    graph = FormationGraph(robots, edges, leader="0")
    controller = FormationTracking(graph, SinusoidReference.paper(), damping=2.0, lam=10.0, beta=2.0, epsilon=5.0,
                                   pinv_damping=1e-2)
    initial = initial_states(graph, {name: rng.uniform(0.3, 1.2, 2) for name in graph.robot_names})
    return SimpleNamespace(graph=graph, controller=controller, settings=SimulationSettings(duration=duration, control_period=1e-3),
                           initial=initial)


#: a team that is not a shipped scenario (tests/pose_teams.py): a chain of six planar arms over five
#: frame_pose edges (edges and their per-side terms spread over threads)
BUILT_TEAMS = {"planar_pose_chain": lambda: planar_pose_chain(6, 0.2)}


@pytest.fixture(scope="module", params=list(TEAMS) + list(BUILT_TEAMS))
def team(request):
    require_native_backend()
    if request.param in BUILT_TEAMS:
        return BUILT_TEAMS[request.param]()
    path, duration = TEAMS[request.param]
    return build(load_scenario(SCENARIOS_DIR / path).with_duration(duration))


def _identical(a, b) -> bool:
    tables = ((a.q, b.q), (a.v, b.v), (a.u, b.u), (a.residual, b.residual))
    same = all(np.array_equal(x[k], y[k]) for x, y in tables for k in x)
    if a.lyapunov is not None:
        same = same and np.array_equal(a.lyapunov, b.lyapunov)
    return same and a.status == b.status


def _world(built) -> Imperfections:
    graph = built.graph
    tracking = built.controller.propagates_reference
    E = len(graph.edges)
    last = graph.robot_names[-1]
    return Imperfections(
        Network.uniform(E, message_delay=2 if tracking else 0, state_delay=1, loss=0.2, seed=3),
        Sensing({last: SensorModel.make(graph.robots[last].n, q_noise=1e-4, v_noise=1e-3)}, seed=4),
        {last: ModelError(mass_scale=1.1, viscous_friction=0.1)},
    )


@pytest.mark.parametrize("world", [False, True], ids=["ideal", "imperfect"])
def test_threads_give_the_same_run_bit_for_bit(team, world):
    # instant propagation's references: each thread its run of the followers, a parent in another
    # run waited for (formation/kernel/tracking.hpp, references_on_threads)
    if not native.openmp_available():
        pytest.skip("this build has no OpenMP")
    imperfections = _world(team) if world else None
    runs = [
        CompiledFormation(team.controller, num_threads=threads).run(team.settings, team.initial, imperfections=imperfections)
        for threads in (1, 2, 3)
    ]
    assert runs[0].settings["threads"] == 1 and runs[2].settings["threads"] == 3
    assert _identical(runs[0], runs[1]) and _identical(runs[0], runs[2])


@pytest.mark.filterwarnings("ignore::formation.errors.SingularityWarning")  # (2-DOF arms' task-space followers pass near σ < 0.01)
@pytest.mark.parametrize("seed", [7, 8])
def test_threads_on_a_random_tree_give_the_same_run_bit_for_bit(seed):
    # 40 arms: on 2 and 3 threads many followers hang from a robot of another thread's run
    if not native.openmp_available():
        pytest.skip("this build has no OpenMP")
    built = random_tree(40, seed)
    runs = [CompiledFormation(built.controller, num_threads=threads).run(built.settings, built.initial)
            for threads in (1, 2, 3)]
    assert runs[0].status == "completed"
    assert _identical(runs[0], runs[1]) and _identical(runs[0], runs[2])


@pytest.mark.parametrize("state_limit", [None, 0.75], ids=["completes", "diverges"])
def test_threads_over_several_blocks_and_a_divergence(state_limit):
    # 2.5 s: three blocks of up to 1024 samples, each one OpenMP region on 2 threads (the signal
    # check between them); with a state limit the run diverges inside a block and stops there
    if not native.openmp_available():
        pytest.skip("this build has no OpenMP")
    built = build(load_scenario(SCENARIOS_DIR / "paper_instant.yaml").with_duration(2.5))
    settings = built.settings if state_limit is None else dataclasses.replace(built.settings, state_limit=state_limit)
    runs = [CompiledFormation(built.controller, num_threads=threads).run(settings, built.initial) for threads in (1, 2)]
    assert runs[0].status == ("completed" if state_limit is None else "diverged")
    assert _identical(runs[0], runs[1]) and runs[0].stop_reason == runs[1].stop_reason


def test_thread_pinning_is_checked_restored_and_changes_no_result(monkeypatch):
    # each thread on a core of its own during the run (formation/kernel/threads.hpp), the caller's
    # affinity as it was afterwards; FORMATION_PIN_THREADS=0 turns it off
    if not native.openmp_available():
        pytest.skip("this build has no OpenMP")
    built = build(load_scenario(SCENARIOS_DIR / "paper_instant.yaml").with_duration(0.3))
    before = os.sched_getaffinity(0)
    runs = []
    for pin in ("1", "0"):
        monkeypatch.setenv("FORMATION_PIN_THREADS", pin)
        runs.append(CompiledFormation(built.controller, num_threads=2).run(built.settings, built.initial))
        assert os.sched_getaffinity(0) == before
    assert _identical(runs[0], runs[1])
    monkeypatch.setenv("FORMATION_PIN_THREADS", "yes")
    with pytest.raises(FastPathUnsupportedError, match="FORMATION_PIN_THREADS must be 0 or 1, got 'yes'"):
        CompiledFormation(built.controller, num_threads=2).run(built.settings, built.initial)


def test_thread_counts_are_checked(team, monkeypatch):
    with pytest.raises(FastPathUnsupportedError, match="positive integer or 'auto'"):
        CompiledFormation(team.controller, num_threads=0)
    assert _threads("auto", 10) == 1  # a small team: one thread
    monkeypatch.setenv("FORMATION_THREADS", "2")
    assert _threads("auto", 10) == (2 if native.openmp_available() else 1) or not native.openmp_available()
    monkeypatch.setenv("FORMATION_THREADS", "two")
    with pytest.raises(FastPathUnsupportedError, match="FORMATION_THREADS must be a positive integer"):
        _threads("auto", 10)


def test_generated_dynamics_equal_the_generic_ones_in_the_loop(team, monkeypatch):
    generated = CompiledFormation(team.controller)
    assert generated.dynamics_label == "generated", generated.codegen_notes
    fast = generated.run(team.settings, team.initial)
    monkeypatch.setenv("FORMATION_CODEGEN", "0")
    generic = CompiledFormation(team.controller)
    assert generic.dynamics_label == "generic"
    slow = generic.run(team.settings, team.initial)
    # to 1e-12 of each series' own scale (velocities reach 5 rad/s, torques 50 N·m)
    for table_a, table_b in ((fast.q, slow.q), (fast.v, slow.v), (fast.u, slow.u), (fast.residual, slow.residual)):
        for key in table_a:
            scale = max(1.0, float(np.max(np.abs(table_b[key]))))
            assert float(np.max(np.abs(table_a[key] - table_b[key]))) <= 1e-12 * scale, key
    reference = simulate(team.controller, team.settings, team.initial)
    for key in fast.q:
        np.testing.assert_allclose(fast.q[key], reference.q[key], rtol=0, atol=1e-9)


@pytest.mark.parametrize("world", [False, True], ids=["ideal", "imperfect"])
def test_lanes_equal_one_robot_per_call(team, world):
    # four robots of one model per generated call (formation.codegen.lanes) against one per call: the
    # same arithmetic lane by lane but for the vector sin/cos (a few ulp), so equal to 1e-12 of each
    # series' scale; padded last chunks (teams of 2, 3, 5, 6 robots) included
    imperfections = _world(team) if world else None
    laned = CompiledFormation(team.controller)
    fast = laned.run(team.settings, team.initial, imperfections=imperfections)
    single = CompiledFormation(team.controller, lanes=False)
    slow = single.run(team.settings, team.initial, imperfections=imperfections)
    robots = len(team.graph.robot_names)
    assert single.plant_lane_plan == (0, robots)
    if laned.dynamics_label == "generated" and native.lanes_available():
        # robots of one model in chunks of four; the model-error plant (imperfect world) is generic: alone
        erring = laned.index[team.graph.robot_names[-1]] if world else None  # _world's model error
        groups: dict[int, int] = {}
        for i, model in enumerate(laned._dynamics):
            if i != erring:
                groups[id(model)] = groups.get(id(model), 0) + 1
        assert laned.plant_lane_plan == (sum(-(-count // 4) for count in groups.values()), 1 if world else 0)
    assert fast.status == slow.status
    for table_a, table_b in ((fast.q, slow.q), (fast.v, slow.v), (fast.u, slow.u), (fast.residual, slow.residual)):
        for key in table_a:
            scale = max(1.0, float(np.max(np.abs(table_b[key]))))
            assert float(np.max(np.abs(table_a[key] - table_b[key]))) <= 1e-12 * scale, key
