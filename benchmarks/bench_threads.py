"""Threads of the compiled loop: 1 against 2 (or more) threads, measured in one run.

For trees of 500 and 5000 synchronised 2-DOF planar arms (the random
recursive trees of bench_formation.py) under the three controllers, prints
the time in the sample loop (``CompiledFormation.loop_seconds``) and µs per robot-step with 1 thread
and with ``--threads`` threads (default: every core), their ratio (the
speed-up), and whether the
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

The ceiling (the largest of ``--sizes``, each controller, measured right after that controller's
speed-up row: the machine's speed moves from minute to minute): the same 1-thread run in two
processes at once, each pinned to its own core, for ``--window`` seconds from one start signal. They share no
memory, no lock and no barrier: only the machine. ``side by side`` prints each core's best loop
time against the 1-thread best measured just before, and ``ceiling`` the sum of the two cores'
rates over one core's alone: what any 2-thread split of this loop could reach at most, if it
balanced the work perfectly between cores that run at those speeds. Two processes share no
data, so the ceiling misses one cost that threads of one process pay: each cache line one
thread writes and the other then reads (a message, a robot at the end of a share) crosses
between the cores. ``line ns`` is that crossing's price at the same moment: the round trip of
one cache line between two threads pinned as the loop's are (``formation._probes.line_round_trip``).

Beside them, what the machine itself gives work of that shape, measured in the same run
(``formation._probes.threads_probe``): 1 against ``--threads`` threads on a data-parallel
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
import multiprocessing
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_formation import make_controller, tree_graph  # noqa: E402

from formation import _probes, native  # noqa: E402
from formation.compiled import AUTO_THREADS_MIN_JOINTS, CompiledFormation  # noqa: E402
from formation.simulation import SimulationSettings, initial_states  # noqa: E402

DURATIONS = {50: 4.0, 100: 2.0, 200: 1.0, 500: 1.0, 5000: 0.4}


def timed(controller, settings, initial, threads: int):
    """Seconds in the sample loop (``CompiledFormation.loop_seconds``: the kernel), seconds of the whole run, result."""
    compiled = CompiledFormation(controller, num_threads=threads)
    start = time.perf_counter()
    result = compiled.run(settings, initial)
    return compiled.loop_seconds, time.perf_counter() - start, result


def _team(count: int):
    """The tree of ``count`` arms, its settings and its initial states (seeded by ``count``)."""
    graph = tree_graph(count)
    rng = np.random.default_rng(count)
    q0 = {name: rng.uniform(-0.3, 0.3, 2) for name in graph.robot_names}
    settings = SimulationSettings(duration=DURATIONS.get(count, 0.2), control_period=1e-3, saturate_torques=True)
    return graph, settings, initial_states(graph, q0)


def _pinned_runs(kind: str, count: int, core: int, ready, seconds: float, out) -> None:
    """(In a process of its own.) 1-thread runs on ``core`` for ``seconds`` once both processes are ready.

    Sends (loop seconds, CLOCK_MONOTONIC at its end) of each run: the clock is the machine's, so the
    parent can keep the runs that the other process overlapped from start to end.
    """
    os.sched_setaffinity(0, {core})
    graph, settings, initial = _team(count)
    controller = make_controller(kind, graph)
    CompiledFormation(controller, num_threads=1).run(settings, initial)  # (compiled models cached, pool warm)
    ready.wait()  # both built and warm: the window starts in both at once
    runs, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        loop, _, _ = timed(controller, settings, initial, 1)
        runs.append((loop, time.monotonic()))
    out.send(runs)


def side_by_side(kind: str, count: int, seconds: float) -> list[list[float]]:
    """Loop times (s) of 1-thread runs on cores 0 and 1 at once, one list per core.

    Only runs that ended before the other core's last run ended: each was overlapped by the other
    process throughout (it runs back to back from the common start until then).
    """
    context = multiprocessing.get_context("spawn")  # (no fork of a process with OpenMP threads)
    ready = context.Barrier(2)
    pipes = [context.Pipe(duplex=False) for _ in range(2)]
    workers = [context.Process(target=_pinned_runs, args=(kind, count, core, ready, seconds, pipes[core][1]))
               for core in range(2)]
    for worker in workers:
        worker.start()
    runs = [pipes[core][0].recv() for core in range(2)]
    for worker in workers:
        worker.join()
    cutoff = min(core_runs[-1][1] for core_runs in runs)
    return [[loop for loop, ended in core_runs if ended <= cutoff] for core_runs in runs]


def line_round_trip() -> float:
    """ns per round trip of a cache line between the two pinned threads: median of 5 probes of 20 000."""
    return float(np.median([_probes.line_round_trip(rounds=20_000) for _ in range(5)]))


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
    parser.add_argument("--window", type=float, default=6.0, help="seconds of the side-by-side runs (the ceiling)")
    args = parser.parse_args(argv)
    native.require_native()
    if not native.openmp_available():
        print("this build of formation._native has no OpenMP: one thread only")
        return 1
    print(f"load before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}   cores: {cores}   threads: 1 vs {args.threads}")
    print(f"{'controller':13} {'N':>5} {'samples':>7}  {'1 thread µs/rs':>14}  {f'{args.threads} threads µs/rs':>15}  {'speed-up':>8}  "
          f"{'whole run':>9}  identical")
    speedups, alone, ceilings, round_trips = {}, {}, {}, {}
    with_ceiling = cores >= 2 and args.threads == 2
    for count in list(args.sizes) + [n for n in (50, 100, 200) if n not in args.sizes]:
        graph, settings, initial = _team(count)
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
            alone[(label, count)] = best[1]
            print(
                f"{label:13} {count:5d} {settings.samples:7d}  {one:14.3f}  {many:15.3f}  {one / many:7.2f}x  "
                f"{whole[1] / whole[args.threads]:8.2f}x  {'yes' if same(results[1], results[args.threads]) else 'NO'}"
            )
            if with_ceiling and count == max(args.sizes) and label == kind:  # (the same minutes of the machine)
                ceilings[kind] = side_by_side(kind, count, args.window)
                round_trips[kind] = line_round_trip()
    if with_ceiling:
        count = max(args.sizes)
        print(f"ceiling, N = {count}: the 1-thread run in two processes at once, one per core, {args.window:g} s "
              "right after that controller's row (best loop of each core's overlapped runs)")
        print(f"{'controller':13} {'alone ms':>8} {'core 0 ms':>9} {'core 1 ms':>9}  {'runs':>5}  {'ceiling':>7}  "
              f"{'speed-up':>8}  of the ceiling  line ns")
        for kind in ("regulation", "tracking", "delayed"):
            pair = ceilings[kind]
            if not all(pair):
                print(f"{kind:13} (a core had no overlapped run: lengthen --window)")
                continue
            t1 = alone[(kind, count)]
            best0, best1 = (min(times) for times in pair)
            ceiling = t1 / best0 + t1 / best1
            print(f"{kind:13} {1e3 * t1:8.1f} {1e3 * best0:9.1f} {1e3 * best1:9.1f}  {len(pair[0]):2d}/{len(pair[1]):<2d}  "
                  f"{ceiling:6.2f}x  {speedups[(kind, count)]:7.2f}x  {speedups[(kind, count)] / ceiling:6.0%}"
                  f"  {round_trips[kind]:14.0f}")
    for count in args.sizes:
        samples = round(DURATIONS.get(count, 0.2) / 1e-3)
        for label, compute in (("data-parallel update", False), ("pure arithmetic", True)):
            best = {1: np.inf, args.threads: np.inf}
            for _ in range(args.repeat):
                for threads in (1, args.threads):
                    seconds = _probes.threads_probe(doubles=count if compute else 40 * count, regions=3 * samples,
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
