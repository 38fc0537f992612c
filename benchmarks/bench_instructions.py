"""Instructions per robot-step of the compiled sample loop, counted by valgrind's callgrind.

Wall time on a shared machine moves by ±30 % from one run to the next (other
jobs, caches, frequency); the number of instructions the loop executes does
not. This script runs delayed tracking (eq. 46) on a tree of the paper's 2-DOF
arms (``bench_formation.tree_graph``, the trees of ``bench_mujoco.py``) for a
few samples under ``valgrind --tool=callgrind``, reads the inclusive count of
``Kernel::run`` (the C++ sample loop: the laws, the generated dynamics, the
integration, the records; not Python) and prints it per robot-step, for RK4
and semi-implicit Euler. Compare two trees of the code with it (``--python``
of another checkout's venv, or run it in each): a change that cuts the count
cuts the work, whatever the load.

It is not a timing: cache misses, divisions and libm's sincos cost more than
an addition, and instructions do not say so. ``bench_mujoco.py`` gives the
wall-clock ratios.

Run:  python benchmarks/bench_instructions.py [--arms 2000] [--samples 20]   (valgrind on the PATH; a minute or two)
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: What each counted process runs: one compiled run of `samples` samples (the model compiled or cached first).
CHILD = """
import sys
sys.path.insert(0, {here!r})
from bench_formation import tree_graph
from formation.compiled import CompiledFormation
from formation.control import DelayedFormationTracking
from formation.paper import SECTION6_GAINS
from formation.reference import SinusoidReference
from formation.simulation import SimulationSettings
graph = tree_graph({arms})
controller = DelayedFormationTracking(graph, SinusoidReference.paper(),
                                      **{{k: SECTION6_GAINS[k] for k in ("damping", "lam", "beta", "epsilon")}})
settings = SimulationSettings(duration={samples} * 1e-3, control_period=1e-3, saturate_torques=True,
                              integrator={integrator!r})
CompiledFormation(controller, num_threads=1).run(settings)
"""


def loop_instructions(python: str, arms: int, samples: int, integrator: str) -> int:
    """``Kernel::run``'s inclusive instruction count in one run of ``samples`` samples."""
    code = CHILD.format(here=str(HERE), arms=arms, samples=samples, integrator=integrator)
    subprocess.run([python, "-c", code], check=True)  # compile or load the generated model outside the count
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch) / "callgrind.out"
        subprocess.run(
            ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", python, "-c", code],
            check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        report = subprocess.run(["callgrind_annotate", "--inclusive=yes", str(out)],
                                check=True, capture_output=True, text=True).stdout
    for line in report.splitlines():
        if "Kernel::run(" in line:
            return int(re.match(r"\s*([\d,]+)", line).group(1).replace(",", ""))
    raise RuntimeError("callgrind_annotate reported no Kernel::run: was the compiled loop used?")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--arms", type=int, default=2000, help="arms in the tree (default 2000)")
    parser.add_argument("--samples", type=int, default=20, help="samples counted (default 20)")
    parser.add_argument("--python", default=sys.executable, help="the interpreter whose formation is counted")
    args = parser.parse_args(argv)
    if shutil.which("valgrind") is None or shutil.which("callgrind_annotate") is None:
        print("valgrind is not installed (apt-get install valgrind): nothing counted", file=sys.stderr)
        return 2
    print(f"instructions of the compiled sample loop (Kernel::run, callgrind), delayed tracking, {args.arms} 2-DOF arms, "
          f"{args.samples} samples; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} (does not matter here)")
    for integrator in ("rk4", "semi_implicit_euler"):
        count = loop_instructions(args.python, args.arms, args.samples, integrator)
        steps = args.arms * (args.samples + 1)  # samples 0 .. samples, each computed once
        print(f"  {integrator:<20} {count:>14,} instructions, {count / steps:>7.0f} per robot-step")
    return 0


if __name__ == "__main__":
    sys.exit(main())
