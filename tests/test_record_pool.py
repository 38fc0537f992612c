"""The recordings' memory pool (formation/kernel/record_pool.hpp, formation.native.record_pool).

A compiled run writes its recording into a block that an earlier run's result no longer views,
if there is one: the block must then never be one a live result still views, and what a run
returns must not depend on what the block held before (uninitialised memory, as ``np.empty``).
"""

from __future__ import annotations

import gc
import pickle

import numpy as np
import pytest

from conftest import require_native_backend
from formation import native
from formation.compiled import CompiledFormation
from formation.control import DelayedFormationTracking, FormationRegulation
from formation.errors import SimulationSettingsError
from formation.graph import Edge, FormationGraph
from formation.constraints import JointSynchronization
from formation.paper import PLANAR_2DOF_URDF
from formation.reference import SinusoidReference
from formation.robot import Robot, placement
from formation.simulation import SimulationSettings, initial_states

pytestmark = pytest.mark.usefixtures("native_required")


@pytest.fixture
def native_required():
    require_native_backend()


@pytest.fixture
def empty_pool():
    """The pool emptied (the blocks other tests left released), and its limit restored after."""
    limit = native.record_pool()["limit"]
    native.record_pool(limit=0)
    native.record_pool(limit=limit)
    yield
    native.record_pool(limit=limit)


def chain(count: int) -> FormationGraph:
    base = Robot.from_urdf("0", PLANAR_2DOF_URDF)
    robots = [Robot(str(k), base.model, placement(xyz=(0.0, 0.5 * k, 0.0))) for k in range(count)]
    edges = [Edge(str(k - 1), str(k), JointSynchronization(), 20.0) for k in range(1, count)]
    return FormationGraph(robots, edges, leader="0")


def start(graph, seed):
    rng = np.random.default_rng(seed)
    return initial_states(graph, {name: rng.uniform(-0.5, 0.5, 2) for name in graph.robot_names},
                          {name: rng.normal(scale=0.3, size=2) for name in graph.robot_names})


def address(result) -> int:
    return result.q[result.leader].__array_interface__["data"][0]


def snapshot(result) -> dict:
    return {(kind, name): np.array(series) for kind in ("q", "v", "u", "residual")
            for name, series in getattr(result, kind).items()}


def assert_equal_to(result, expected: dict) -> None:
    for (kind, name), series in expected.items():
        np.testing.assert_array_equal(getattr(result, kind)[name], series, err_msg=f"{kind}[{name}]")


# 40 arms x 1001 samples: a 2.6 MB block (huge pages, touched by the threads); 5 arms x 101: 40 KB
@pytest.mark.parametrize("count, duration", [(40, 1.0), (5, 0.1)])
@pytest.mark.parametrize("threads", [1, 2])
def test_a_live_result_is_never_written_over(count, duration, threads, empty_pool):
    graph = chain(count)
    controller = DelayedFormationTracking(graph, SinusoidReference.paper(), damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)
    settings = SimulationSettings(duration=duration, control_period=1e-3, saturate_torques=True)
    compiled = CompiledFormation(controller, num_threads=threads)
    first = compiled.run(settings, start(graph, 1))
    kept = snapshot(first)
    second = compiled.run(settings, start(graph, 2))  # the same size, while `first` is alive
    assert not np.shares_memory(first.q[first.leader], second.q[second.leader])
    assert_equal_to(first, kept)
    assert not np.array_equal(first.q["1"], second.q["1"])  # (two different runs: the check can fail)
    # and a pickled result (what a Dask worker sends) carries its data, not the block
    assert_equal_to(pickle.loads(pickle.dumps(first)), kept)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_released_block_is_reused_and_the_run_does_not_see_its_old_contents(threads, empty_pool):
    graph = chain(40)
    controller = FormationRegulation(graph, [0.4, -0.2], damping=4.0, leader_stiffness=30.0)
    settings = SimulationSettings(duration=1.0, control_period=1e-3, saturate_torques=True)
    compiled = CompiledFormation(controller, num_threads=threads)
    fresh = compiled.run(settings, start(graph, 3))
    expected = snapshot(fresh)
    other = compiled.run(settings, start(graph, 4))  # another run's numbers in a second block
    blocks = (address(fresh), address(other))
    del fresh, other
    gc.collect()
    before = native.record_pool()
    # both blocks kept: each 1001 rows of X (2 x 80), U (80), R (39 edges x 2 rows) doubles, at least
    assert before["kept_bytes"] >= 2 * 1001 * (160 + 80 + 78) * 8
    again = compiled.run(settings, start(graph, 3))
    after = native.record_pool()
    assert after["reused"] == before["reused"] + 1 and after["allocated"] == before["allocated"]
    assert address(again) in blocks  # (which of the two is the pool's choice)
    assert_equal_to(again, expected)


def test_the_limit_bounds_what_is_kept(empty_pool):
    graph = chain(40)
    controller = FormationRegulation(graph, [0.4, -0.2], damping=4.0, leader_stiffness=30.0)
    settings = SimulationSettings(duration=1.0, control_period=1e-3)
    compiled = CompiledFormation(controller)
    native.record_pool(limit=0)
    result = compiled.run(settings, start(graph, 5))
    del result
    gc.collect()
    assert native.record_pool()["kept_bytes"] == 0  # released, not kept
    native.record_pool(limit=1 << 30)
    result = compiled.run(settings, start(graph, 5))
    del result
    gc.collect()
    kept = native.record_pool()["kept_bytes"]
    assert kept > 0
    native.record_pool(limit=kept - 1)  # one byte short: the block goes
    assert native.record_pool()["kept_bytes"] == 0


def test_record_arrays_are_aligned_apart_and_writable():
    arrays = native.record_arrays({"k": ((7,), np.int64), "X": ((3, 5), float), "R": ((0,), float)})
    assert arrays["k"].dtype == np.int64 and arrays["X"].shape == (3, 5) and arrays["R"].shape == (0,)
    for array in arrays.values():
        assert array.__array_interface__["data"][0] % 64 == 0 and array.flags.writeable
    assert not np.shares_memory(arrays["k"], arrays["X"])
    arrays["X"][...] = 1.5
    arrays["k"][...] = -1
    assert (arrays["X"] == 1.5).all() and (arrays["k"] == -1).all()


@pytest.mark.parametrize("limit", [-1, 1.5, "1 GB", True])
def test_a_bad_limit_is_refused_by_name(limit):
    with pytest.raises(SimulationSettingsError, match="record_pool: limit must be a whole number of bytes"):
        native.record_pool(limit=limit)
