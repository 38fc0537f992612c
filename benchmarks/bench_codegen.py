"""Generated straight-line dynamics (formation.codegen) against the compiled generic Pinocchio calls, per arm.

For every arm of the shipped scenarios (loaded as ``formation-run`` loads them:
locked joints, joint selection, base placement and so gravity), prints µs per
call of

* ``pin rnea`` / ``pin aba``: ``formation._native.Dynamics`` (Pinocchio's
  templated RNEA and ABA, compiled into the kernel, sign flips included), timed
  from C++ by ``formation._probes.dynamics_floor``;
* ``gen rnea`` / ``gen aba``: the generated library's ``formation_rnea`` /
  ``formation_aba``, timed from C by a small harness compiled here with the same
  loop (same states, same calls, a sink so nothing is optimised away);

and their ratios (generated / generic), all in one run, with the load average
before and after. Also the generated polarised RNEA (``H a + C(q, v) w + G``,
one call) against the two generic RNEA calls the kernel makes for it, and the
generated frame terms (p, J, J̇) of the arm's task-space frame.

Each figure is the best of ``--repeat`` timings (3).

Run:  python benchmarks/bench_codegen.py [--calls 200000] [--cflags "-O3 -fPIC -shared ..."]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import casadi

from formation import _native, _probes, native
from formation.codegen import build as codegen_build
from formation.codegen import generated_dynamics
from formation.robot import Robot

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from shipped_arms import SHIPPED_ARMS, shipped_arm  # noqa: E402  (every distinct shipped arm, as the tests load them)

# The same loop as _probes.dynamics_floor: `steps` times, every state, one call, a sink.
HARNESS = r"""
#include <time.h>
typedef void (*dyn_fn)(const double *, const double *, const double *, double *);
typedef void (*pol_fn)(const double *, const double *, const double *, const double *, double *);
typedef int (*frame_fn)(int, const double *, const double *, double *, double *, double *);
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }
volatile double sink;
double time_dyn(dyn_fn f, int n, int N, const double *Q, const double *V, const double *T, long steps) {
  double out[64], s = 0.0, t0 = now();
  for (long k = 0; k < steps; ++k)
    for (int i = 0; i < N; ++i) { f(Q + i * n, V + i * n, T + i * n, out); s += out[0]; }
  sink = s; return now() - t0;
}
double time_pol(pol_fn f, int n, int N, const double *Q, const double *V, const double *T, long steps) {
  double out[64], s = 0.0, t0 = now();
  for (long k = 0; k < steps; ++k)
    for (int i = 0; i < N; ++i) { f(Q + i * n, V + i * n, T + i * n, T + i * n, out); s += out[0]; }
  sink = s; return now() - t0;
}
double time_frame(frame_fn f, int n, int N, const double *Q, const double *V, long steps) {
  double p[3], J[3 * 64], Jd[3 * 64], s = 0.0, t0 = now();
  for (long k = 0; k < steps; ++k)
    for (int i = 0; i < N; ++i) { f(0, Q + i * n, V + i * n, p, J, Jd); s += p[0] + J[0] + Jd[0]; }
  sink = s; return now() - t0;
}
"""


def arm_and_frames(scenario_name: str, robot_name: str) -> tuple[Robot, list[str]]:
    """The arm as a run loads it, and the frames its edges name (else its last frame, the tool)."""
    robot, frames = shipped_arm(scenario_name, robot_name)
    return robot, frames or [robot.model.frames[robot.model.nframes - 1].name]


def compile_harness(directory: Path) -> ctypes.CDLL:
    source, library = directory / "harness.c", directory / "harness.so"
    source.write_text(HARNESS)
    subprocess.run([*codegen_build.compiler(), "-O2", "-fPIC", "-shared", "-o", str(library), str(source)], check=True)
    harness = ctypes.CDLL(str(library))
    for name in ("time_dyn", "time_pol", "time_frame"):
        getattr(harness, name).restype = ctypes.c_double
    return harness


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200_000, help="calls per figure (default 200000)")
    parser.add_argument("--states", type=int, default=50, help="distinct random states cycled through (default 50)")
    parser.add_argument("--repeat", type=int, default=3, help="best of this many timings per figure (default 3)")
    parser.add_argument("--cflags", help="compile the generated code with these flags instead (another cache key)")
    args = parser.parse_args(argv)
    if args.cflags:
        codegen_build.CFLAGS = tuple(args.cflags.split())
    if not native.native_available():
        print(native.native_unavailable_reason())
        return 1
    print(
        f"generated dynamics benchmark: casadi {casadi.__version__}, pinocchio {_native.PINOCCHIO_VERSION}, "
        f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs; flags {' '.join(codegen_build.CFLAGS)}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        harness = compile_harness(Path(tmp))
        # build (or find in the cache) every library before the first timing
        arms = []
        for scenario_name, robot_name in SHIPPED_ARMS:
            robot, frame_names = arm_and_frames(scenario_name, robot_name)
            frame = robot.model.frames[robot.frame_id(frame_names[0])]
            start = time.perf_counter()
            generated = generated_dynamics(
                robot.model, [(frame.parentJoint, frame.placement)], f"{scenario_name}/{robot_name}",
                on_compile=lambda message: print("  " + message, flush=True),
            )
            arms.append((f"{scenario_name}/{robot_name}", robot, generated, frame_names[0], time.perf_counter() - start))
        load_before = open("/proc/loadavg").read().split()[:3]
        print(f"load average (1, 5, 15 min) before: {', '.join(load_before)}")
        header = (
            f"{'arm':<20} {'n':>2}  {'pin rnea':>8} {'gen rnea':>8} {'ratio':>6}  {'pin aba':>8} {'gen aba':>8} {'ratio':>6}"
            f"  {'2 rnea':>8} {'gen pol':>8} {'ratio':>6}  {'gen frame':>9}  {'build s':>7}  frame"
        )
        print(header)
        print("-" * len(header))
        rng = np.random.default_rng(0)
        for label, robot, generated, frame_name, build_seconds in arms:
            n, N = robot.n, args.states
            steps = max(1, args.calls // N)
            Q = np.ascontiguousarray(rng.uniform(-1.0, 1.0, (N, n)))
            V, T = (np.ascontiguousarray(rng.uniform(-1.0, 1.0, (N, n))) for _ in range(2))
            compiled = native.dynamics_from_model(robot.model, robot.name)
            per_call = 1e6 / (steps * N)
            pointers = [x.ctypes.data_as(ctypes.c_void_p) for x in (Q, V, T)]
            lib = generated._lib
            fn = lambda name: ctypes.cast(getattr(lib, name), ctypes.c_void_p)  # noqa: E731
            best = lambda timing: min(timing() for _ in range(args.repeat))  # noqa: E731
            floor = lambda r, a: _probes.dynamics_floor(  # noqa: E731
                robots=[compiled] * N, q=Q, v=V, tau=T, steps=steps, rnea_calls=r, aba_calls=a
            )
            # interleaved, generic then generated, so that a change of load hits both alike
            pin_rnea = best(lambda: floor(1, 0))
            gen_rnea = best(lambda: harness.time_dyn(fn("formation_rnea"), n, N, *pointers, ctypes.c_long(steps)))
            pin_aba = best(lambda: floor(0, 1))
            gen_aba = best(lambda: harness.time_dyn(fn("formation_aba"), n, N, *pointers, ctypes.c_long(steps)))
            gen_pol = best(lambda: harness.time_pol(fn("formation_rnea_polarised"), n, N, *pointers, ctypes.c_long(steps)))
            gen_frame = best(lambda: harness.time_frame(fn("formation_frame"), n, N, *pointers[:2], ctypes.c_long(steps)))
            print(
                f"{label:<20} {n:>2}  {pin_rnea * per_call:8.3f} {gen_rnea * per_call:8.3f} {gen_rnea / pin_rnea:6.2f}"
                f"  {pin_aba * per_call:8.3f} {gen_aba * per_call:8.3f} {gen_aba / pin_aba:6.2f}"
                f"  {2 * pin_rnea * per_call:8.3f} {gen_pol * per_call:8.3f} {gen_pol / (2 * pin_rnea):6.2f}"
                f"  {gen_frame * per_call:9.3f}  {build_seconds:7.2f}  {frame_name}",
                flush=True,
            )
        load_after = open("/proc/loadavg").read().split()[:3]
        print(f"load average (1, 5, 15 min) after:  {', '.join(load_after)}")
        print("µs per call; ratio = generated / generic (below 1: generated is faster); "
              "'2 rnea' = the two generic RNEA calls of the kernel's polarised RNEA; "
              "build s = generation + compile, or the cache lookup when cached")
    return 0


if __name__ == "__main__":
    sys.exit(main())
