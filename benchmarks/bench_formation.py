"""Benchmark of the fast simulation path against the batched-Pinocchio floor, in one run.

Prints, for the full formation controllers (regulation, instant and delayed
tracking):

* the paper scenario (Section VI: 5 arms, 10 s at 1 kHz, RK4 with h = Δt,
  torques saturated), and trees of 50, 500 and 5000 synchronised 2-DOF planar
  arms (fewer simulated seconds for the big ones);
* wall time, µs per robot-step and real-time factor of ``simulate_fast`` (the
  compiled loop, formation/kernel/, with generated dynamics where
  formation.codegen writes them); the loop, buffers and result are timed, the
  controller and the graph are built beforehand;
* the *floor*: the batched Pinocchio calls one step of the fast
  path makes, with nothing else, timed in the same run with the same thread
  count (tracking: one ``rneaInParallel`` over 2N columns for H q̈_r + C q̇_r + G,
  four ``abaInParallel`` over N for RK4; regulation: one RNEA over N for G and
  the four ABA), and each figure as a ratio to it;
* the *compiled floor*: the same RNEA and ABA calls made from C++ on the
  compiled loop's models (``_probes.dynamics_floor``), i.e. what Pinocchio's
  algorithms cost with no Python at all, and the ratio to it;
* the reference (per-robot) path on the paper scenario (1 s of it, delayed);
* the machine load (``os.getloadavg()``) before and after: the figures are
  only comparable on an idle machine.

Run:  python benchmarks/bench_formation.py [--threads 1] [--sizes 50 500 5000]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
import os
import sys
import time

import numpy as np
import pinocchio as pin

try:
    from formation import _native, _probes  # noqa: F401  (_probes uses _native's models)
except ImportError:  # the compiled extension is optional
    _native = _probes = None

from formation.constraints import JointSynchronization
from formation.control import DelayedFormationTracking, FormationRegulation, FormationTracking
from formation import native
from formation.fast import FastFormation
from formation.graph import Edge, FormationGraph
from formation.paper import PLANAR_2DOF_URDF, SECTION6_GAINS, section6_graph
from formation.reference import SinusoidReference
from formation.robot import Robot, placement
from formation.simulation import SimulationSettings, initial_states, simulate

TRACKING_GAINS = {key: SECTION6_GAINS[key] for key in ("damping", "lam", "beta", "epsilon")}
CONTROLLERS = ("regulation", "tracking", "delayed")
#: simulated seconds per tree size (1 kHz)
DURATIONS = {50: 1.0, 500: 0.5, 5000: 0.2}


def tree_graph(count: int, seed: int = 7) -> FormationGraph:
    """``count`` planar arms in a random recursive tree (each robot's parent drawn among the earlier ones)."""
    rng = np.random.default_rng(seed)
    base = Robot.from_urdf("0", PLANAR_2DOF_URDF)
    robots = [Robot(str(k), base.model, placement(xyz=(0.0, 0.5 * k, 0.0))) for k in range(count)]
    edges = [
        Edge(str(int(rng.integers(0, k))), str(k), JointSynchronization(), SECTION6_GAINS["edge_gain"])
        for k in range(1, count)
    ]
    return FormationGraph(robots, edges, leader="0")


def make_controller(kind: str, graph: FormationGraph):
    if kind == "regulation":
        return FormationRegulation(
            graph, [np.pi / 4, np.pi / 4], damping=SECTION6_GAINS["damping"], leader_stiffness=30.0
        )
    cls = FormationTracking if kind == "tracking" else DelayedFormationTracking
    return cls(graph, SinusoidReference.paper(), **TRACKING_GAINS)


def floor_seconds(model: pin.Model, count: int, steps: int, kind: str, threads: int, aba_calls: int = 4) -> float:
    """Wall time of the batched Pinocchio calls of ``steps`` fast-path steps, nothing else.

    ``aba_calls``: 4 for RK4, 1 for semi-implicit Euler.
    """
    pool = pin.ModelPool(model, max(1, threads))
    rng = np.random.default_rng(0)
    columns = 2 * count if kind != "regulation" else count
    q2 = np.ascontiguousarray(rng.uniform(-1, 1, (columns, model.nq)))
    v2 = np.ascontiguousarray(rng.uniform(-1, 1, (columns, model.nv)))
    a2 = np.zeros((columns, model.nv))
    t2 = np.empty((columns, model.nv))
    q, v, u = q2[:count], v2[:count], rng.uniform(-1, 1, (count, model.nv))
    acc = np.empty((count, model.nv))
    q2T, v2T, a2T, t2T = q2.T, v2.T, a2.T, t2.T
    qT, vT, uT, accT = q.T, v.T, u.T, acc.T
    rnea, aba = pin.rneaInParallel, pin.abaInParallel
    start = time.perf_counter()
    for _ in range(steps):
        rnea(threads, pool, q2T, v2T, a2T, t2T)
        for _ in range(aba_calls):
            aba(threads, pool, qT, vT, uT, accT)
    return time.perf_counter() - start


def compiled_floor_seconds(model: pin.Model, count: int, steps: int, kind: str, aba_calls: int = 4) -> float:
    """Wall time of the same RNEA and ABA calls made from C++ (no Python), or NaN without the extension."""
    if not native.native_available():
        return float("nan")
    compiled = native.dynamics_from_model(model)
    rng = np.random.default_rng(0)
    q, v, tau = (rng.uniform(-1, 1, (count, model.nv)) for _ in range(3))
    return _probes.dynamics_floor(robots=[compiled] * count, q=q, v=v, tau=tau, steps=steps,
                                  rnea_calls=1 if kind == "regulation" else 2, aba_calls=aba_calls)


def run_fast(controller, settings, initial, threads: int, backend: str):
    start = time.perf_counter()
    fast = FastFormation(controller, num_threads=threads, backend=backend)
    setup = time.perf_counter() - start
    start = time.perf_counter()
    result = fast.run(settings, initial)
    return time.perf_counter() - start, setup, result


def row(label, kind, backend, count, settings, wall, floor, compiled_floor, status, extra=""):
    steps = settings.samples  # integration steps (the sample at t = T is controlled, not integrated)
    per = wall / (count * steps) * 1e6
    floor_per = floor / (count * steps) * 1e6
    compiled_per = compiled_floor / (count * steps) * 1e6
    rtf = settings.duration / wall
    print(
        f"{label:<10} {kind:<11} {backend:<7} {count:>5} {steps:>6} {wall:>9.4f} {per:>9.3f} {rtf:>9.2f} "
        f"{floor_per:>9.3f} {per / floor_per:>6.2f} {compiled_per:>9.3f} {per / compiled_per:>6.2f}  {status}{extra}",
        flush=True,
    )
    return per, per / floor_per


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="threads of the batched Pinocchio calls")
    parser.add_argument("--sizes", type=int, nargs="*", default=[50, 500, 5000])
    parser.add_argument("--repeat", type=int, default=3, help="paper scenario: best of this many runs")
    parser.add_argument("--repeat-trees", type=int, default=2, help="trees: best of this many runs")
    args = parser.parse_args(argv)
    threads = args.threads
    if not native.native_available():  # the fast path is the compiled loop (the NumPy backend is retired)
        print("the compiled loop is not available (" + native.native_unavailable_reason() + "): nothing to measure")
        return 1
    backends = ("native",)

    print(f"formation benchmark: pinocchio {pin.__version__}, numpy {np.__version__}, "
          f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, {threads} thread(s) per batched call")
    if not native.native_available():
        print("compiled backend: not available (" + native.native_unavailable_reason() + ")")
    print("load average (1, 5, 15 min) at start: " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    print()
    header = (f"{'scenario':<10} {'controller':<11} {'backend':<7} {'N':>5} {'steps':>6} {'wall s':>9} "
              f"{'us/r-step':>9} {'RT factor':>9} {'floor us':>9} {'ratio':>6} {'C++ floor':>9} {'ratio':>6}  status")
    print(header)
    print("-" * len(header))

    figures = {}
    # -- the paper scenario ---------------------------------------------------------------
    graph = section6_graph()
    paper_settings = SimulationSettings(duration=10.0, control_period=1e-3, saturate_torques=True)
    model = graph.robots[graph.leader].model
    for kind in CONTROLLERS:
        controller = make_controller(kind, graph)
        floor = min(floor_seconds(model, 5, paper_settings.samples, kind, threads) for _ in range(args.repeat))
        compiled = min(compiled_floor_seconds(model, 5, paper_settings.samples, kind) for _ in range(args.repeat))
        for backend in backends:
            walls = []
            for _ in range(args.repeat):
                wall, setup, result = run_fast(controller, paper_settings, None, threads, backend)
                walls.append(wall)
            figures[("paper", kind, backend)] = row("paper", kind, backend, 5, paper_settings, min(walls), floor,
                                                    compiled, result.status, f" (best of {args.repeat})")
    # The same, delayed, with semi-implicit Euler (one ABA per step): MuJoCo's default integrator,
    # the one behind the MuJoCo comparison. Its accuracy: the largest joint-angle gap to RK4.
    euler_settings = dataclasses.replace(paper_settings, integrator="semi_implicit_euler")
    controller = make_controller("delayed", graph)
    floor = min(floor_seconds(model, 5, euler_settings.samples, "delayed", threads, 1) for _ in range(args.repeat))
    compiled = min(compiled_floor_seconds(model, 5, euler_settings.samples, "delayed", 1) for _ in range(args.repeat))
    rk4_result = FastFormation(controller, backend=backends[0]).run(paper_settings)
    walls = []
    for _ in range(args.repeat):
        wall, setup, euler_result = run_fast(controller, euler_settings, None, threads, backends[0])
        walls.append(wall)
    euler_gap = max(float(np.max(np.abs(euler_result.q[name] - rk4_result.q[name]))) for name in rk4_result.q)
    figures["paper-euler"] = row("paper", "delayed", backends[0], 5, euler_settings, min(walls), floor, compiled,
                                 euler_result.status, f" (best of {args.repeat}) <- semi-implicit Euler; "
                                 f"max |q - q_RK4| = {euler_gap:.1e} rad")
    # the reference path, 1 s of the same scenario (delayed)
    short = SimulationSettings(duration=1.0, control_period=1e-3, saturate_torques=True)
    controller = make_controller("delayed", graph)
    start = time.perf_counter()
    reference = simulate(controller, short)
    wall_ref = time.perf_counter() - start
    floor = floor_seconds(model, 5, short.samples, "delayed", threads)
    compiled = compiled_floor_seconds(model, 5, short.samples, "delayed")
    per_ref, _ = row("paper-ref", "delayed", "-", 5, short, wall_ref, floor, compiled, reference.status,
                     "  <- reference per-robot path")

    # -- heterogeneous teams -----------------------------------------------------------------------
    from formation.scenario import build as build_scenario, load_scenario

    built = build_scenario(load_scenario(Path(__file__).resolve().parent.parent / "scenarios" / "ur5_pandas.yaml"))
    hetero = SimulationSettings(duration=1.0, control_period=1e-3, saturate_torques=True)
    start = time.perf_counter()
    result = simulate(built.controller, hetero, built.initial)
    wall_het = time.perf_counter() - start
    per_het = wall_het / (len(built.robots) * hetero.samples) * 1e6
    print(f"{'ur5_pandas':<10} {'delayed':<11} {'-':<7} {len(built.robots):>5} {hetero.samples:>6} {wall_het:>9.4f} "
          f"{per_het:>9.3f} {hetero.duration / wall_het:>9.2f}  <- reference path (UR5 + 2 Pandas, task-space edges), "
          f"{result.status}")
    hetero_per = None
    if "native" in backends:
        # built once (its models compiled or loaded from the cache), then the run alone, best of --repeat:
        # what "µs per robot-step" counts
        fast = FastFormation(built.controller, backend="native")
        wall = np.inf
        for _ in range(args.repeat):
            start = time.perf_counter()
            compiled_result = fast.run(hetero, built.initial)
            wall = min(wall, time.perf_counter() - start)
        gap = max(float(np.max(np.abs(compiled_result.q[name] - result.q[name]))) for name in result.q)
        hetero_per = wall / (len(built.robots) * hetero.samples) * 1e6
        print(f"{'ur5_pandas':<10} {'delayed':<11} {'native':<7} {len(built.robots):>5} {hetero.samples:>6} "
              f"{wall:>9.4f} {hetero_per:>9.3f} {hetero.duration / wall:>9.2f}  <- the same, compiled (best of "
              f"{args.repeat}), {compiled_result.status}; max |q - q_ref| = {gap:.1e} rad")
    ur_team = ur_synchronised_team()
    controller = DelayedFormationTracking(ur_team, SinusoidReference(offset=np.zeros(6), amplitude=np.full(6, 0.2),
                                          frequency=np.full(6, 0.5)), damping=1.0, lam=10.0, beta=2.0, epsilon=5.0)
    for backend in ("ref",) + (("native",) if "native" in backends else ()):
        if backend == "ref":
            start = time.perf_counter()
            result = simulate(controller, hetero)
            wall = time.perf_counter() - start
        else:
            fast = FastFormation(controller, backend=backend)
            wall = np.inf
            for _ in range(args.repeat):
                start = time.perf_counter()
                result = fast.run(hetero)
                wall = min(wall, time.perf_counter() - start)
        per = wall / (len(ur_team.robots) * hetero.samples) * 1e6
        print(f"{'ur3-5-10':<10} {'delayed':<11} {backend:<7} {len(ur_team.robots):>5} {hetero.samples:>6} {wall:>9.4f} "
              f"{per:>9.3f} {hetero.duration / wall:>9.2f}  <- UR3 + UR5 + UR10, joint synchronisation, {result.status}")

    # -- trees of N arms -------------------------------------------------------------------------
    for count in args.sizes:
        start = time.perf_counter()
        graph = tree_graph(count)
        build = time.perf_counter() - start
        depth = max(len(graph.ancestors(name)) for name in graph.robot_names)
        model = graph.robots[graph.leader].model
        rng = np.random.default_rng(count)
        initial = initial_states(graph, {name: rng.uniform(-0.5, 0.5, 2) for name in graph.robot_names})
        duration = DURATIONS.get(count, 200.0 / count if count > 1000 else 1.0)
        settings = SimulationSettings(duration=duration, control_period=1e-3, saturate_torques=True,
                                      record_every=10)
        for kind in CONTROLLERS:
            controller = make_controller(kind, graph)
            walls = {backend: [] for backend in backends}
            floors, compiled = [], []
            for _ in range(args.repeat_trees):  # interleaved, best of each: the load varies
                for backend in backends:
                    wall, setup, result = run_fast(controller, settings, initial, threads, backend)
                    walls[backend].append(wall)
                floors.append(floor_seconds(model, count, settings.samples, kind, threads))
                compiled.append(compiled_floor_seconds(model, count, settings.samples, kind))
            for backend in backends:
                figures[(count, kind, backend)] = row(
                    "tree", kind, backend, count, settings, min(walls[backend]), min(floors), min(compiled),
                    result.status, f" (best of {args.repeat_trees}; depth {depth}, graph built in {build:.2f} s)")
    print()
    print("load average (1, 5, 15 min) at end: " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))

    # -- the targets -----------------------------------------------------------------------------
    print()
    best = backends[0]
    paper_per, paper_ratio = figures[("paper", "delayed", best)]
    paper_floor_per = paper_per / paper_ratio
    paper_wall = paper_per * 5 * paper_settings.samples * 1e-6
    print(f"reference path, paper scenario (delayed): {per_ref:.2f} us per robot-step; "
          f"fast path ({best}) {paper_per:.2f} us ({per_ref / paper_per:.0f}x faster)")
    print(f"target: paper scenario 10 s delayed under 0.1 s wall (<= 2 us/robot-step): "
          f"{paper_wall:.3f} s, {paper_per:.2f} us ({best}) -> {'met' if paper_wall < 0.1 else 'NOT met'} "
          f"(the batched floor alone is {paper_floor_per:.2f} us/robot-step at N = 5)")
    euler_per = figures["paper-euler"][0]
    print(f"  with semi-implicit Euler (MuJoCo's default integrator, 1 ABA per step): "
          f"{euler_per * 5 * euler_settings.samples * 1e-6:.3f} s, {euler_per:.2f} us ({backends[0]}), "
          f"max joint-angle gap to RK4 {euler_gap:.1e} rad")
    if hetero_per is not None:
        print(f"target: UR5 + 2 Pandas (task-space edges) <= 5 us per robot-step, compiled: {hetero_per:.2f} us "
              f"-> {'met' if hetero_per <= 5.0 else 'NOT met'}")
    for backend in backends:
        for count in (500, 5000):
            if (count, "delayed", backend) in figures:
                ratios = ", ".join(f"{kind} {figures[(count, kind, backend)][1]:.2f}x" for kind in CONTROLLERS)
                worst = max(figures[(count, kind, backend)][1] for kind in CONTROLLERS)
                print(f"target: N = {count} within 1.5x of the batched floor ({backend}): {ratios} -> "
                      f"{'met' if worst <= 1.5 else 'NOT met'}")
        if (50, "delayed", backend) in figures and (5000, "delayed", backend) in figures:
            ratios = {kind: figures[(5000, kind, backend)][0] / figures[(50, kind, backend)][0] for kind in CONTROLLERS}
            text = ", ".join(f"{kind} {r:.2f}x" for kind, r in ratios.items())
            print(f"target: cost per robot-step at 5000 within 1.5x of 50 ({backend}): {text} -> "
                  f"{'met' if max(ratios.values()) <= 1.5 else 'NOT met'}")
    return 0


def ur_synchronised_team() -> FormationGraph:
    """A UR5 leader and a UR3 and a UR10 follower (different models, 6 joints each)."""
    from formation.example_robots import example_robot_by_name

    robots = [
        Robot.from_urdf("ur5", example_robot_by_name("ur5")),
        Robot.from_urdf("ur3", example_robot_by_name("ur3"), placement(xyz=(0.8, 0.0, 0.0))),
        Robot.from_urdf("ur10", example_robot_by_name("ur10"), placement(xyz=(0.0, 1.2, 0.0))),
    ]
    edges = [Edge("ur5", name, JointSynchronization(), 20.0) for name in ("ur3", "ur10")]
    return FormationGraph(robots, edges, leader="ur5")


if __name__ == "__main__":
    raise SystemExit(main())
