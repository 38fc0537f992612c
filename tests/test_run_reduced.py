"""A run reduced as it goes (``CompiledFormation.run_reduced``, a study's ``keep: none``) gives the summary's
errors of the whole run bit for bit, in blocks of any size, on every kind of team and law, when it diverges, and
its memory does not grow with the run's duration."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import require_native_backend
from formation.compiled import CompiledFormation
from formation.control.base import RobotState
from formation.reduced_runs import kernel_reduces
from formation.run_errors import RunErrors, largest_per_row
from formation.runner import summarize
from formation.scenario import build, load_scenario

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def native_required():
    require_native_backend()


def built_run(name: str, duration: float, **settings):
    built = build(load_scenario(ROOT / "scenarios" / f"{name}.yaml"))
    return built, dataclasses.replace(built.settings, duration=duration, **settings)


def same(a, b) -> bool:
    """Equal numbers, NaN equal to NaN (the summary's errors may be non-finite after a divergence)."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def assert_same_errors(got: RunErrors, want: RunErrors) -> None:
    assert (got.samples, got.stop_time) == (want.samples, want.stop_time)
    assert same(got.leader(), want.leader())
    for name in want.edge_names:
        assert same(got.edge(name), want.edge(name)), name
    assert same(got.lyapunov(), want.lyapunov())


# every law (tracking instant, delayed, regulation), an imperfect world (delays, losses, noise), pose edges on
# arms of different models, robots on roots (free flyers on SE(3) waypoints)
CASES = [
    ("paper", 1.5, {}),
    ("paper_instant", 1.5, {"record_every": 3}),
    ("regulation", 1.5, {}),
    ("paper_lossy", 1.5, {}),
    ("ur5_pandas", 1.5, {}),
    ("free_flyers", 1.5, {}),
]


@pytest.mark.parametrize("name, duration, settings", CASES, ids=[case[0] for case in CASES])
@pytest.mark.parametrize("block", [1, 97, 4096])
def test_reduced_run_equals_the_whole_run(name, duration, settings, block):
    built, run_settings = built_run(name, duration, **settings)
    window = built.scenario.outputs.final_window
    assert window < duration  # (samples leave the kept tail)
    compiled = CompiledFormation(built.controller)
    whole = compiled.run(run_settings, built.initial, (), built.imperfections)
    tail, errors = compiled.run_reduced(run_settings, built.initial, built.imperfections, final_window=window, block=block)
    assert_same_errors(errors, RunErrors.of(whole, window))
    assert (tail.status, tail.stop_reason) == (whole.status, whole.stop_reason) == ("completed", "")
    # the result's samples are the run's last ones, the same numbers
    rows = len(tail.time)
    assert 0 < rows <= block
    np.testing.assert_array_equal(tail.time, whole.time[-rows:])
    for robot in whole.robot_names:
        np.testing.assert_array_equal(tail.q[robot], whole.q[robot][-rows:])
        np.testing.assert_array_equal(tail.u[robot], whole.u[robot][-rows:])
    # the summary of either is the same (its wall time aside)
    want = summarize(built, whole, 0.0, margins=False)
    got = summarize(built, tail, 0.0, margins=False, errors=errors)
    assert same(got, want)


@pytest.mark.parametrize("name, gain, limit, block, window", [
    ("regulation", 1500, 1e3, 128, 0.1),  # edge gains past the sampled-data bound: growing oscillations, V rises
    ("paper", 20, 10.0, 3, 0.005),  # the leader's speed past a state limit of 10 rad/s after a few samples
])
def test_a_diverged_run_reduced_has_the_whole_runs_errors(tmp_path, name, gain, limit, block, window):
    """The final window is that of what was simulated: before the divergence, wherever in a block it falls."""
    text = (ROOT / "scenarios" / f"{name}.yaml").read_text(encoding="utf-8")
    file = tmp_path / f"{name}.yaml"
    file.write_text(text.replace("../robots/", f"{ROOT / 'robots'}/").replace("gain: 20", f"gain: {gain}"), encoding="utf-8")
    built = build(load_scenario(file))
    run_settings = dataclasses.replace(built.settings, duration=3.0, state_limit=limit)
    compiled = CompiledFormation(built.controller)
    whole = compiled.run(run_settings, built.initial, (), built.imperfections)
    assert whole.status == "diverged" and len(whole.time) > 3 * block, "the case must diverge after a few blocks"
    tail, errors = compiled.run_reduced(run_settings, built.initial, built.imperfections, final_window=window, block=block)
    assert (tail.status, tail.stop_reason) == (whole.status, whole.stop_reason)
    assert_same_errors(errors, RunErrors.of(whole, window))


def moved(built, by: float, fast: str | None = None) -> dict:
    """The initial states with each arm's last two joints ``by`` further (a root ``by`` further along x), and robot
    ``fast`` moving at 2000 rad/s: past the state limit at once."""
    out = {}
    for name, state in built.initial.items():
        q, v = np.array(state.q, dtype=float), np.array(state.v, dtype=float)
        if built.graph.robots[name].root is None:
            q[-2:] += by
        else:
            q[0] += by
        if name == fast:
            v[:] = 2000.0
        out[name] = RobotState(q, v)
    return out


@pytest.mark.parametrize("name", ["paper", "regulation", "paper_lossy", "ur5_pandas", "free_flyers"])
def test_runs_side_by_side_equal_each_run_alone(name):
    """Starts of one team in one call of the loop per block: each run's errors and last sample are its own run's,
    bit for bit, also when one of them diverges at once and the others go on (where the kernel reduces; a leader on
    a root runs them one after the other)."""
    built, run_settings = built_run(name, 1.5)
    window = built.scenario.outputs.final_window
    compiled = CompiledFormation(built.controller)
    follower = next(robot for robot in built.graph.robot_names if robot != built.graph.leader)
    initials = [built.initial, moved(built, 0.2), moved(built, -0.1, fast=follower)]
    together = compiled.run_reduced_many(run_settings, initials, built.imperfections, final_window=window, block=97)
    assert len(together) == 3
    for initial, (tail, errors) in zip(initials, together):
        whole = compiled.run(run_settings, initial, (), built.imperfections)
        assert (tail.status, tail.stop_reason) == (whole.status, whole.stop_reason)
        assert_same_errors(errors, RunErrors.of(whole, window))
        rows = len(tail.time)
        np.testing.assert_array_equal(tail.time, whole.time[len(whole.time) - rows:])
        for robot in whole.robot_names:
            np.testing.assert_array_equal(tail.q[robot], whole.q[robot][len(whole.time) - rows:])
    assert together[2][0].status == "diverged" and together[0][0].status == "completed"
    assert kernel_reduces(compiled) == (built.graph.robots[built.graph.leader].root is None)


@pytest.mark.parametrize("threads", [1, 2])
def test_runs_packed_into_lanes_across_runs_equal_each_run_alone(threads):
    """Seven starts of the paper's five arms: on one thread the plant's steps of all their 35 arms go four to a
    call across the runs (the last call padded), on two the runs go one after the other; either way every run is
    its run alone, bit for bit, also when one stops at once and one in the middle of a block, which changes the
    packing of the runs still going."""
    built, run_settings = built_run("paper_instant", 0.6, state_limit=32.0)  # (these starts peak at 24-29 rad/s)
    window = built.scenario.outputs.final_window
    compiled = CompiledFormation(built.controller, num_threads=threads)
    follower = next(robot for robot in built.graph.robot_names if robot != built.graph.leader)
    near = moved(built, 0.0)
    near[follower] = RobotState(np.full_like(near[follower].q, 3.0), np.zeros_like(near[follower].v))  # 37 rad/s
    initials = [built.initial, moved(built, 0.1), moved(built, -0.1), moved(built, 0.2, fast=follower), near,
                moved(built, -0.2), moved(built, 0.05)]
    together = compiled.run_reduced_many(run_settings, initials, built.imperfections, final_window=window, block=31)
    stops = []
    for initial, (tail, errors) in zip(initials, together):
        whole = compiled.run(run_settings, initial, (), built.imperfections)
        assert (tail.status, tail.stop_reason) == (whole.status, whole.stop_reason)
        assert_same_errors(errors, RunErrors.of(whole, window))
        np.testing.assert_array_equal(tail.time, whole.time[-len(tail.time):])
        for robot in whole.robot_names:
            np.testing.assert_array_equal(tail.q[robot], whole.q[robot][-len(tail.time):])
            np.testing.assert_array_equal(tail.v[robot], whole.v[robot][-len(tail.time):])
        stops.append((whole.status, len(whole.time)))
    assert stops[3] == ("diverged", 1), "a start past the state limit stops at once"
    assert stops[4][0] == "diverged" and stops[4][1] > 31 and stops[4][1] % 31 != 0, f"within a later block: {stops[4]}"
    assert all(status == "completed" for status, _ in stops[:3] + stops[5:])


def test_errors_of_parts_equal_those_of_the_whole_with_non_finite_samples():
    """Rows with NaN or inf count as infinite, as the summary's windows do; the grouping of rows changes nothing."""
    rng = np.random.default_rng(7)

    class Part:  # what RunErrors reads of a result
        def __init__(self, time, leader, velocity, residual, lyapunov):
            self.time, self.leader_error, self.leader_velocity_error = time, leader, velocity
            self.residual, self.lyapunov, self.edge_names = residual, lyapunov, ("a", "b")

    K = 200
    time = np.arange(K) * 0.01
    leader, velocity = rng.normal(size=(K, 3)), rng.normal(size=(K, 3))
    residual = {"a": rng.normal(size=(K, 2)), "b": rng.normal(size=(K, 0))}
    lyapunov = np.cumsum(rng.normal(size=K))
    leader[190, 1] = np.nan
    velocity[120, 0] = -np.inf
    whole = RunErrors.of(Part(time, leader, velocity, residual, lyapunov), 0.25)
    assert whole.leader()["final_window_max"] == math.inf  # (sample 190 is in the window)
    assert whole.leader()["velocity_final_window_max"] < math.inf  # (sample 120 is not)
    assert whole.edge("b") == {"final_window_max": 0.0, "final": 0.0}
    assert whole.lyapunov()["max_increase"] == float(np.max(np.diff(lyapunov)))
    for cuts in ([1], [7, 8, 9], [100], list(range(1, K))):
        parts = RunErrors(0.25, ("a", "b"))
        for begin, end in zip([0, *cuts], [*cuts, K]):
            rows = slice(begin, end)
            parts.add(Part(time[rows], leader[rows], velocity[rows], {k: v[rows] for k, v in residual.items()},
                           lyapunov[rows]))
        assert_same_errors(parts, whole)
    np.testing.assert_array_equal(largest_per_row(np.array([[0.0, -2.0], [np.inf, 1.0]])), [2.0, np.inf])


# In a fresh process, after a first short run: how far the resident memory rises above where it was during a
# reduced run of 10 s, then one of 100 s, then a whole run of 100 s (kB; Linux: the peak is reset before each).
MEMORY = """
import dataclasses, sys
from formation.compiled import CompiledFormation
from formation.control.base import RobotState
from formation.reduced_runs import kernel_reduces
from formation.scenario import build, load_scenario
built = build(load_scenario(sys.argv[1]))
compiled = CompiledFormation(built.controller)
def status(key):
    with open("/proc/self/status") as lines:
        return next(int(line.split()[1]) for line in lines if line.startswith(key))
def rise(run, duration):
    with open("/proc/self/clear_refs", "w") as clear:
        clear.write("5")  # (the peak resident memory, VmHWM, reset to the resident memory now)
    before = status("VmRSS:")
    run(dataclasses.replace(built.settings, duration=duration), built.initial)
    return status("VmHWM:") - before
compiled.run_reduced(dataclasses.replace(built.settings, duration=1.0), built.initial, final_window=1.0)
reduced = lambda settings, initial: compiled.run_reduced(settings, initial, final_window=1.0)
print(rise(reduced, 10.0), rise(reduced, 100.0), rise(compiled.run, 100.0))
"""


def test_memory_of_a_reduced_run_does_not_grow_with_its_duration():
    """The paper's five arms: a reduced run of 100 s (10⁵ samples) needs no more memory than one of 10 s, where a
    whole run of 100 s holds tens of MB (its recording and reference: 10⁵ rows of about 60 doubles)."""
    if not Path("/proc/self/clear_refs").exists():
        pytest.skip("the peak resident memory is reset through Linux's /proc/self/clear_refs")
    out = subprocess.run([sys.executable, "-c", MEMORY, str(ROOT / "scenarios" / "paper.yaml")],
                         capture_output=True, text=True, check=True, timeout=300)
    ten, hundred, whole = (int(x) for x in out.stdout.split())
    assert whole > 20_000, (ten, hundred, whole)  # (the measure sees a whole run's memory)
    assert hundred <= ten + 1_000, (ten, hundred, whole)  # (equal within a page table's and an allocator's noise)
