"""Batching of a study's points into Dask tasks: the budget, the shrinking at the end, every point once, measured rates."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from formation.scenario import load_scenario
from formation.study.batches import MIN_BATCH_SECONDS, WINDOW, BatchPlanner, robot_steps
from formation.study.task import RunTask

ROOT = Path(__file__).resolve().parents[1]
PAPER = load_scenario(ROOT / "scenarios" / "paper.yaml")  # 5 robots, 10 s, Δt = h = 1 ms


def task(k: int, duration: float = 1.0) -> RunTask:
    return RunTask(f"point-{k}", PAPER.with_duration(duration), ())


def test_robot_steps_are_robots_times_integration_steps():
    assert robot_steps(RunTask("a", PAPER, ())) == pytest.approx(5 * 10.0 / 1e-3)
    finer = RunTask("b", PAPER.with_duration(2.0), ())
    assert robot_steps(finer) == pytest.approx(5 * 2.0 / 1e-3)
    from dataclasses import replace

    substeps = replace(PAPER, simulation=replace(PAPER.simulation, integration_step=2.5e-4))
    assert robot_steps(RunTask("c", substeps, ())) == pytest.approx(5 * 10.0 / 2.5e-4)


def drain(planner: BatchPlanner, threads: int, seconds_of) -> list[list[RunTask]]:
    """Every batch the planner hands out, each recorded as finished in ``seconds_of(task)`` as soon as it is taken."""
    batches = []
    while len(planner):
        batch = planner.next_batch(threads)
        batches.append(batch)
        for item in batch:
            planner.record(item, seconds_of(item))
    return batches


def test_one_point_per_task_until_a_point_is_measured():
    tasks = [task(k) for k in range(6)]
    planner = BatchPlanner(tasks, seconds=10.0)
    assert planner.rate() is None and planner.expected(tasks[0]) is None
    assert [planner.next_batch(2) for _ in range(3)] == [[tasks[0]], [tasks[1]], [tasks[2]]]
    planner.record(tasks[0], 0.05)
    assert planner.rate() == pytest.approx(0.05 / robot_steps(tasks[0]))
    assert planner.next_batch(1) == tasks[3:5]  # within the budget; three left on one thread: at most ceil(3 / 2)
    assert planner.next_batch(1) == tasks[5:]


def test_batches_hold_every_point_once_in_order_within_the_budget():
    rng = np.random.default_rng(3)
    durations = rng.uniform(0.2, 4.0, size=200)
    tasks = [task(k, float(d)) for k, d in enumerate(durations)]
    rate = 2e-7  # s per robot-step: 1 s simulated of paper.yaml (5000 robot-steps) takes 1 ms
    budget = 0.05
    planner = BatchPlanner(tasks, seconds=budget)
    batches, lefts = [], []
    while len(planner):
        lefts.append(len(planner))
        batches.append(planner.next_batch(2))
        for item in batches[-1]:
            planner.record(item, rate * robot_steps(item))
    assert [t.key for b in batches for t in b] == [t.key for t in tasks]  # each point once, in the study's order
    assert batches[0] == [tasks[0]]
    cost = lambda t: rate * robot_steps(t)  # noqa: E731
    following = iter([t for b in batches[1:] for t in b][1:] + [None])
    for batch, left in zip(batches[1:], lefts[1:]):
        expected = sum(cost(t) for t in batch)
        assert len(batch) == 1 or expected <= budget * (1 + 1e-12)
        for _ in batch:
            after = next(following)
        # full: the next point would exceed the budget, or the batch is at the end's cap (but no smaller than
        # MIN_BATCH_SECONDS of its first point's cost), or nothing is left
        cap = max(math.ceil(left / 4), math.ceil(MIN_BATCH_SECONDS / cost(batch[0])))
        assert after is None or expected + cost(after) > budget or len(batch) == cap
    sizes = [len(b) for b in batches]
    assert max(sizes) > 10  # the budget holds ~24 points of 2 ms on average: batching took place


def test_a_batch_stops_where_the_next_point_would_exceed_the_budget():
    tasks = [task(k, 1.0) for k in range(40)]
    planner = BatchPlanner(tasks, seconds=0.5)
    planner.next_batch(1)
    planner.record(tasks[0], 0.1)  # 0.1 s per point of 1 s
    assert len(planner.next_batch(1)) == 5  # 5 × 0.1 s = 0.5 s; a sixth would make 0.6 s
    long = [task(0, 20.0), task(1, 1.0)]
    planner = BatchPlanner(long, seconds=0.5)
    planner.record(long[1], 0.1)
    assert planner.next_batch(1) == [long[0]]  # expected 2 s: a batch of its own, never none


def test_batches_shrink_towards_the_end_so_the_workers_finish_together():
    tasks = [task(k) for k in range(100)]
    planner = BatchPlanner(tasks, seconds=1e9)  # only the cap limits
    planner.record(tasks[0], 0.05)  # (points of 50 ms: the least batch, MIN_BATCH_SECONDS, is one point)
    sizes = []
    while len(planner):
        left = len(planner)
        batch = planner.next_batch(threads=2)
        assert len(batch) == max(1, math.ceil(left / 4))
        sizes.append(len(batch))
    assert sizes[:3] == [25, 19, 14] and sizes[-1] == 1 and sum(sizes) == 100


def test_batches_shrink_no_further_than_a_round_trip_of_work():
    """Points of 1 ms: a batch at the end holds at least MIN_BATCH_SECONDS of them (or all that are left), not one
    point whose worker would then wait on the client for the next."""
    tasks = [task(k) for k in range(100)]
    planner = BatchPlanner(tasks, seconds=1e9)
    planner.record(tasks[0], 0.001)
    least = math.ceil(MIN_BATCH_SECONDS / 0.001)
    sizes = []
    while len(planner):
        left = len(planner)
        batch = planner.next_batch(threads=2)
        assert len(batch) == min(left, max(least, math.ceil(left / 4)))
        sizes.append(len(batch))
    assert sum(sizes) == 100 and min(sizes[:-1]) >= least


def test_zero_seconds_is_one_point_per_task():
    tasks = [task(k) for k in range(10)]
    planner = BatchPlanner(tasks, seconds=0.0)
    batches = drain(planner, 2, lambda t: 0.001)
    assert [len(b) for b in batches] == [1] * 10


def test_the_rate_is_the_median_of_the_last_points_not_a_first_slow_run():
    tasks = [task(k) for k in range(WINDOW + 10)]
    planner = BatchPlanner(tasks, seconds=0.5)
    steps = robot_steps(tasks[0])
    planner.record(tasks[0], 3.0)  # a worker's first run: its imports
    for item in tasks[1:4]:
        planner.record(item, 0.01)
    assert planner.rate() == pytest.approx(0.01 / steps)
    planner.record(tasks[4], math.nan)  # a lost point says nothing
    assert planner.rate() == pytest.approx(0.01 / steps)
    for item in tasks[5 : 5 + WINDOW]:
        planner.record(item, 0.02)
    assert planner.rate() == pytest.approx(0.02 / steps)  # only the last WINDOW points count


def test_points_of_a_lost_batch_come_back_first_one_per_batch():
    tasks = [task(k) for k in range(12)]
    planner = BatchPlanner(tasks, seconds=1e9)
    planner.record(tasks[0], 0.01)
    first = planner.next_batch(1)
    assert len(first) > 1
    planner.retry_alone(first)
    again = [planner.next_batch(1) for _ in first]
    assert again == [[t] for t in first]
    assert [t.key for b in drain(planner, 1, lambda t: 0.01) for t in b] == [t.key for t in tasks[len(first) :]]


def test_a_batch_of_kept_points_stays_within_its_chunk():
    """Points validated and kept on the workers run where their chunk is: a batch never spans two chunks (it
    would copy one between workers), and the workers' chunks are handed out in turns."""
    from types import SimpleNamespace

    from formation.study.run import ValidatedPoints, _holders, _turns
    from formation.study.task import KeptTask

    steps = robot_steps(task(0))
    kept = [KeptTask(f"point-{k}", k // 5, k % 5, steps, ()) for k in range(15)]
    planner = BatchPlanner(kept, seconds=1e9)
    planner.record(kept[0], 0.01)
    batches = drain(planner, 1, lambda t: 0.01)
    assert [len({t.chunk for t in b}) for b in batches] == [1] * len(batches)  # (the last ones shrink as ever)
    assert [[t.chunk for t in b] for b in batches[:2]] == [[0] * 5, [1] * 5]
    assert [t.key for b in batches for t in b] == [t.key for t in kept]

    class Client:  # chunks 0, 2 on worker a; 1, 3, 4 on b
        def who_has(self, futures):
            return {f.key: ["tcp://a" if f.key in ("c0", "c2") else "tcp://b"] for f in futures}

    chunks = [SimpleNamespace(key=f"c{n}") for n in range(5)]
    turns = _turns(_holders(Client(), chunks))
    assert sorted(turns, key=turns.get) == [0, 1, 2, 3, 4]  # a, b, a, b, then b alone
    validated = ValidatedPoints([], {}, chunks, {0: 0, 1: 1, 2: 2, 3: 3, 4: 4})
    mixed = [KeptTask("x", 3, 0, steps, ()), task(9), KeptTask("y", 0, 0, steps, ())]
    assert [getattr(t, "chunk", None) for t in validated.in_hand_out_order(mixed)] == [None, 0, 3]


def test_a_kept_chunk_is_released_once_each_of_its_points_has_its_row():
    """A worker frees a chunk of validated points as soon as their runs are done, not at the study's end."""
    from formation.study.engine import Engine
    from formation.study.task import KeptTask

    class Future:
        released = False

        def release(self):
            self.released = True

    chunks = [Future(), Future()]
    kept = [KeptTask(f"point-{k}", k // 2, k % 2, 1.0, ()) for k in range(4)]
    engine = Engine(None, chunks, [task(9)] + kept)
    engine.finished([task(9), kept[0]])
    assert [c.released for c in chunks] == [False, False]
    engine.finished(kept[1:3])
    assert [c.released for c in chunks] == [True, False]
    engine.finished(kept[3:])
    assert [c.released for c in chunks] == [True, True]


def test_a_worker_is_given_batches_of_its_own_chunks_first_then_the_others():
    """The next batch for a worker starts at the first point of a chunk it holds while there is one (it runs
    without a copy); then at the first point left, wherever its chunk is. The worker given a batch is the
    holder with the fewest in flight, while it has fewer than two per thread; one no longer in the cluster is
    given none."""
    from collections import Counter

    from formation.study.engine import Engine
    from formation.study.task import KeptTask

    steps = robot_steps(task(0))
    kept = [KeptTask(f"point-{k}", k // 5, k % 5, steps, ()) for k in range(15)]  # chunks 0, 1, 2
    planner = BatchPlanner(kept, seconds=1e9)
    planner.record(kept[0], 0.01)
    assert [t.key for t in planner.next_batch(1, chunks={2})] == [t.key for t in kept[10:15]]
    assert [t.chunk for t in planner.next_batch(1, chunks={2})] == [0] * 5  # its own are done: the first left
    assert [t.key for t in planner.next_batch(1, chunks=None)] == [t.key for t in kept[5:8]]  # (shrunk: 5 left)

    class Client:
        def nthreads(self):
            return {"a": 1, "b": 2}

    engine = Engine(Client(), holders={0: "a", 1: "b", 2: "a", 3: "gone"})
    assert engine.held_by("a") == {0, 2} and engine.held_by(None) is None
    assert engine.free_holder(Counter()) == "a"  # (a tie: by address)
    assert engine.free_holder(Counter(a=1)) == "b"
    assert engine.free_holder(Counter(a=1, b=2)) == "a"  # b: 2 of 4 in flight, a: 1 of 2
    assert engine.free_holder(Counter(a=2, b=4)) is None


def test_a_point_to_run_alone_again_is_handed_out_first_whatever_its_chunk():
    from formation.study.task import KeptTask

    steps = robot_steps(task(0))
    kept = [KeptTask(f"point-{k}", k // 5, k % 5, steps, ()) for k in range(15)]
    planner = BatchPlanner(kept, seconds=1e9)
    planner.record(kept[0], 0.01)
    first = planner.next_batch(1, chunks={0})
    planner.retry_alone(first[:2])
    assert planner.next_batch(1, chunks={2}) == [first[0]] and planner.next_batch(1, chunks={2}) == [first[1]]
    assert {t.chunk for t in planner.next_batch(1, chunks={2})} == {2}
