"""frame_pose (SE(3)) edges: the reference path before and after exact rates, and the compiled loop, in one run.

The team: a Panda (fingers locked) leads along a joint-space sinusoid
and an xArm7 keeps its ``link_eef`` at a fixed pose in the Panda's
``panda_hand_tcp`` (one ``frame_pose`` edge, gains derived;
``scenarios/panda_xarm7_pose.yaml``), delayed tracking (eq. 46), 10 s at 1 kHz, RK4,
torques saturated. Printed, as µs per robot-step (wall time / (2 robots × 10 000
steps)) and as ratios to the first line, all measured here:

* ``reference, central difference``: the per-robot path as it was before exact
  rates (``J̇`` a central difference of the Jacobians with ``pin.Jlog6``; the
  code of main at 2ee835b, restored for this line only); best of ``--reference-repeat``,
  interleaved with:
* ``reference, exact rates``: the per-robot path now (formation/log6.py);
* ``compiled, generated`` / ``compiled, generic``: the compiled loop with the
  generated straight-line code of formation.codegen, and with Pinocchio's
  generic algorithms (``FORMATION_CODEGEN=0``); best of ``--repeat``; ``loop``
  is the sample loop alone (``CompiledFormation.loop_seconds``), ``setup`` the
  construction (cached generated code: no compile);
* ``cpu us``: the same per robot-step in this process's CPU time (``time.process_time``),
  less sensitive than the wall time to other jobs taking the cores;
* the largest joint-angle gap of each line to the exact reference run.

The load average is printed before and after: on a loaded machine the figures
are noisy (the reference lines more than the compiled ones, being longer).

Run:  python benchmarks/bench_frame_pose.py [--reference-duration 10] [--reference-repeat 2] [--repeat 5]   (about 1.5 min)
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import time

import numpy as np
import pinocchio as pin

from formation.compiled import CompiledFormation
from formation.constraints import FramePoseOffset
from formation.scenario import build, load_scenario
from formation.shipped import shipped_scenarios
from formation.simulation import simulate

#: the team (scenarios/panda_xarm7_pose.yaml; the compiled-loop tests run it too, through tests/pose_teams.py)
SCENARIO = shipped_scenarios()["panda_xarm7_pose"]


def _jacobians_before(self, robot_i, q_i, robot_j, q_j):
    error, j_T_i = self._error(robot_i, q_i, robot_j, q_j)
    jlog = pin.Jlog6(error)
    local_i = robot_i.frame_jacobian_local(q_i, self.frame_i)
    local_j = robot_j.frame_jacobian_local(q_j, self.frame_j)
    return jlog @ local_i, -jlog @ j_T_i.inverse().action @ local_j


def _rates_before(self, robot_i, q_i, v_i, robot_j, q_j, v_j):
    h = 1e-6  # the former rate_step, s
    ahead = self.jacobians(robot_i, q_i + h * v_i, robot_j, q_j + h * v_j)
    behind = self.jacobians(robot_i, q_i - h * v_i, robot_j, q_j - h * v_j)
    return (ahead[0] - behind[0]) / (2 * h), (ahead[1] - behind[1]) / (2 * h)


@contextlib.contextmanager
def central_difference_rates():
    """FramePoseOffset as before exact rates (main at 2ee835b): pin.Jlog6, J̇ by a central difference."""
    saved = FramePoseOffset.jacobians, FramePoseOffset.jacobian_rates
    FramePoseOffset.jacobians, FramePoseOffset.jacobian_rates = _jacobians_before, _rates_before
    try:
        yield
    finally:
        FramePoseOffset.jacobians, FramePoseOffset.jacobian_rates = saved


@contextlib.contextmanager
def environment(name: str, value: str | None):
    saved = os.environ.get(name)
    if value is None:
        os.environ.pop(name, None)
    else:
        os.environ[name] = value
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = saved


def _gap(q, q_ref) -> float:
    """Largest |q − q_ref| over the samples both runs have (the reference lines may be shorter), rad."""
    rows = min(len(q_ref[name]) for name in q_ref)
    return max(float(np.max(np.abs(q[name][:rows] - q_ref[name][:rows]))) for name in q)


def load() -> str:
    with open("/proc/loadavg") as handle:
        return " ".join(handle.read().split()[:3])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference-duration", type=float, default=10.0, help="simulated seconds of the reference lines")
    parser.add_argument("--reference-repeat", type=int, default=2, help="reference lines: best of this many (interleaved)")
    parser.add_argument("--repeat", type=int, default=5, help="compiled lines: best of this many runs")
    args = parser.parse_args(argv)

    built = build(load_scenario(SCENARIO))
    robots = len(built.robots)
    settings = built.settings
    short = dataclasses.replace(settings, duration=args.reference_duration)
    print(f"frame_pose benchmark: Panda -> xArm7, one frame_pose edge, delayed tracking, RK4, "
          f"{settings.duration:g} s at {1 / settings.control_period:g} Hz ({robots} robots, {os.cpu_count()} CPUs)")
    print(f"load average (1, 5, 15 min) at start: {load()}")
    print()
    header = (f"{'path':<42} {'sim s':>6} {'wall s':>8} {'us/r-step':>10} {'ratio':>7} {'cpu us':>8} {'loop us':>8} "
              f"{'setup s':>8}  max |q - q_ref|")
    print(header)
    print("-" * len(header))

    lines = []

    def line(label, duration, wall, cpu, q, loop=None, setup=None):
        steps = robots * round(duration / settings.control_period)
        per = wall / steps * 1e6
        lines.append(per)
        loop_text = f"{loop / (robots * settings.samples) * 1e6:8.2f}" if loop is not None else f"{'-':>8}"
        setup_text = f"{setup:8.3f}" if setup is not None else f"{'-':>8}"
        gap = "-" if q is None else f"{_gap(q, exact.q):.1e} rad"
        print(f"{label:<42} {duration:6.1f} {wall:8.3f} {per:10.2f} {lines[0] / per:6.1f}x {cpu / steps * 1e6:8.2f} "
              f"{loop_text} {setup_text}  {gap}", flush=True)

    def timed(run):
        start, cpu = time.perf_counter(), time.process_time()
        result = run()
        return time.perf_counter() - start, time.process_time() - cpu, result

    best_before = best_exact = None
    for _ in range(args.reference_repeat):  # interleaved, best of each: the load varies
        with central_difference_rates():
            run = timed(lambda: simulate(built.controller, short, built.initial))
        best_before = run if best_before is None or run[0] < best_before[0] else best_before
        run = timed(lambda: simulate(built.controller, short, built.initial))
        best_exact = run if best_exact is None or run[0] < best_exact[0] else best_exact
    exact = best_exact[2]
    suffix = f", best of {args.reference_repeat}" if args.reference_repeat > 1 else ""
    line("reference, central difference" + suffix, short.duration, best_before[0], best_before[1], best_before[2].q)
    line("reference, exact rates" + suffix, short.duration, best_exact[0], best_exact[1], None)

    for label, codegen in (("compiled, generated", None), ("compiled, generic (CODEGEN=0)", "0")):
        with environment("FORMATION_CODEGEN", codegen):
            best = None
            for _ in range(args.repeat):
                start = time.perf_counter()
                compiled = CompiledFormation(built.controller)
                setup = time.perf_counter() - start
                start, cpu = time.perf_counter(), time.process_time()
                result = compiled.run(settings, built.initial)
                wall, cpu = time.perf_counter() - start, time.process_time() - cpu
                if best is None or wall < best[0]:
                    best = (wall, cpu, compiled.loop_seconds, setup, result)
            wall, cpu, loop, setup, result = best
            assert compiled.dynamics_label == ("generic" if codegen else "generated"), compiled.codegen_notes
            line(f"{label}, best of {args.repeat}", settings.duration, wall, cpu, result.q, loop, setup)
    print()
    print(f"load average (1, 5, 15 min) at end: {load()}")
    print()
    print(f"compiled (generated) vs the reference before exact rates: {lines[2]:.2f} vs {lines[0]:.1f} us per "
          f"robot-step, {lines[0] / lines[2]:.0f}x faster; vs the exact reference {lines[1] / lines[2]:.0f}x; "
          f"exact rates changed the reference path's cost by {lines[1] / lines[0]:.2f}x")
    if result.status != "completed" or exact.status != "completed":
        print(f"NOTE: status compiled {result.status}, reference {exact.status}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
