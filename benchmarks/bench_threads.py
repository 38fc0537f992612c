"""Threads of the compiled loop: 1 against 2 (or more) threads, measured in one run.

For trees of 500 and 5000 synchronised 2-DOF planar arms (the random
recursive trees of bench_formation.py) under the three controllers, prints
the time in the sample loop (``CompiledFormation.loop_seconds``) and µs per robot-step with 1 thread
and with ``--threads`` threads (default: every core), their ratio (the
speed-up; issue target ≥ 1.7× with 2 threads at N = 5000), and whether the
two runs gave the same result bit for bit (they must). Each figure is the best
of ``--repeat`` runs, taken alternately, so that a load spike hits both
counts alike. The machine load (``os.getloadavg()``) is printed before and
after: on a loaded machine the speed-up shrinks.

At each of ``--sizes`` also delayed tracking recording every 1000th sample
(``delayed/1000``). ``whole run`` is the same ratio for the whole ``run``
(the kernel's construction, the arrays around the loop, the result). From the
second run of a size on, the recording is written into memory an earlier run
released (``formation.native.record_pool``); the first run's fresh memory is
touched before the loop, by the run's threads.

Beside them, what the machine itself gives work of that shape, measured in the same run
(``formation._native.threads_probe``): 1 against ``--threads`` threads on a data-parallel
update of 40 doubles per robot (about what one sample touches of a 2-DOF arm: state, torque,
sums, messages, reference, record), and on a chain of 64 multiply-adds per robot (pure
arithmetic), each in 3 parallel regions per sample (delayed tracking's: integration, edges,
torques). On a shared virtual machine the first can
fall far below 2× while the second stays near it: the cores are there, the memory they share is
not theirs alone.

Also prints the team size from which ``num_threads="auto"`` uses every core
(``formation.compiled.AUTO_THREADS_MIN_JOINTS``) against the ratio measured
at N = 50, 100 and 200: below it, one thread.

Run:  python benchmarks/bench_threads.py [--threads 2] [--sizes 500 5000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_formation import make_controller, tree_graph  # noqa: E402

from formation import native  # noqa: E402
from formation.compiled import AUTO_THREADS_MIN_JOINTS, CompiledFormation  # noqa: E402
from formation.simulation import SimulationSettings, initial_states  # noqa: E402

DURATIONS = {50: 4.0, 100: 2.0, 200: 1.0, 500: 1.0, 5000: 0.4}


def timed(controller, settings, initial, threads: int):
    """Seconds in the sample loop (``CompiledFormation.loop_seconds``: the kernel), seconds of the whole run, result."""
    compiled = CompiledFormation(controller, num_threads=threads)
    start = time.perf_counter()
    result = compiled.run(settings, initial)
    return compiled.loop_seconds, time.perf_counter() - start, result


def same(a, b) -> bool:
    return all(np.array_equal(a.q[k], b.q[k]) and np.array_equal(a.u[k], b.u[k]) for k in a.q) and all(
        np.array_equal(a.residual[e], b.residual[e]) for e in a.residual
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    parser.add_argument("--threads", type=int, default=max(2, cores))
    parser.add_argument("--sizes", type=int, nargs="+", default=[500, 5000])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    native.require_native()
    if not native.openmp_available():
        print("this build of formation._native has no OpenMP: one thread only")
        return 1
    print(f"load before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}   cores: {cores}   threads: 1 vs {args.threads}")
    print(f"{'controller':13} {'N':>5} {'samples':>7}  {'1 thread µs/rs':>14}  {f'{args.threads} threads µs/rs':>15}  {'speed-up':>8}  "
          f"{'whole run':>9}  identical")
    speedups = {}
    for count in list(args.sizes) + [n for n in (50, 100, 200) if n not in args.sizes]:
        graph = tree_graph(count)
        rng = np.random.default_rng(count)
        q0 = {name: rng.uniform(-0.3, 0.3, 2) for name in graph.robot_names}
        initial = initial_states(graph, q0)
        settings = SimulationSettings(duration=DURATIONS.get(count, 0.2), control_period=1e-3, saturate_torques=True)
        kinds = ("regulation", "tracking", "delayed") if count in args.sizes else ("delayed",)
        # and delayed tracking recording every 1000th sample: what the recording's writes (every
        # sample: 8 doubles per arm) cost each thread count
        runs = [(kind, settings) for kind in kinds]
        if count in args.sizes:
            runs.append(("delayed", dataclasses.replace(settings, record_every=1000)))
        for kind, settings in runs:
            label = kind if settings.record_every == 1 else f"{kind}/1000"
            controller = make_controller(kind, graph)
            best = {1: np.inf, args.threads: np.inf}
            whole = dict(best)
            results = {}
            for _ in range(args.repeat):
                for threads in (1, args.threads):
                    loop, wall, results[threads] = timed(controller, settings, initial, threads)
                    best[threads] = min(best[threads], loop)
                    whole[threads] = min(whole[threads], wall)
            steps = count * settings.samples
            one, many = (1e6 * best[t] / steps for t in (1, args.threads))
            speedups[(label, count)] = one / many
            print(
                f"{label:13} {count:5d} {settings.samples:7d}  {one:14.3f}  {many:15.3f}  {one / many:7.2f}x  "
                f"{whole[1] / whole[args.threads]:8.2f}x  {'yes' if same(results[1], results[args.threads]) else 'NO'}"
            )
    for count in args.sizes:
        samples = round(DURATIONS.get(count, 0.2) / 1e-3)
        for label, compute in (("data-parallel update", False), ("pure arithmetic", True)):
            best = {1: np.inf, args.threads: np.inf}
            for _ in range(args.repeat):
                for threads in (1, args.threads):
                    seconds = native.threads_probe(doubles=count if compute else 40 * count, regions=3 * samples,
                                                   threads=threads, compute=compute)
                    best[threads] = min(best[threads], seconds)
            print(f"machine, N = {count:5d}: {label:21} 1 thread {1e3 * best[1]:8.2f} ms, {args.threads} threads "
                  f"{1e3 * best[args.threads]:8.2f} ms: {best[1] / best[args.threads]:.2f}x")
    print(f"load after:  {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(
        f"num_threads='auto' uses every core from {AUTO_THREADS_MIN_JOINTS} joints ({AUTO_THREADS_MIN_JOINTS // 2} "
        "of these arms) on a machine with an idle core; delayed speed-ups measured above at "
        + ", ".join(f"N = {n}: {speedups[('delayed', n)]:.2f}x" for n in (50, 100, 200, 500, 5000) if ("delayed", n) in speedups)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
