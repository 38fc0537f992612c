"""The memory of one study point by its duration: ``keep: none`` (reduced in the loop) against ``keep: summary``.

``python benchmarks/study_memory.py`` runs one point of the paper's five arms (``scenarios/paper.yaml``,
the compiled loop) as a study's worker does (:func:`formation.study.task.run_task`), each in a fresh
process: after a first run of 1 s (imports, caches, the first allocations), how far the resident
memory rises during the measured run above where it was before it (Linux: the peak, ``VmHWM``, is
reset first), and that peak itself. A run with
``keep: none`` keeps no time series (:meth:`formation.compiled.CompiledFormation.run_reduced`), so its
rise does not depend on the duration; one with ``keep: summary`` records every sample (the
margins along the run read them).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

POINT = """
import sys
from pathlib import Path
from formation.study import parse_study
from formation.study.points import BaseScenario, resolve_point, study_points
from formation.study.task import task_for, run_task
scenario, keep, duration, runs = sys.argv[1], sys.argv[2], float(sys.argv[3]), Path(sys.argv[4])
def task(seconds):
    text = (f"scenario: {scenario}\\nkeep: {keep}\\nset: {{simulation.duration: {seconds}, outputs.figures: false}}\\n"
            "metrics: [leader_error.final_window_max, formation_errors.*.final_window_max]\\n")
    spec = parse_study(text, runs / "study.yaml")
    base = BaseScenario(spec.scenario_file)
    return task_for(spec, resolve_point(spec, base, study_points(spec, base)[0]), runs)
def status(key):
    with open("/proc/self/status") as lines:
        return next(int(line.split()[1]) for line in lines if line.startswith(key))
run_task(task(1.0))
measured = task(duration)
with open("/proc/self/clear_refs", "w") as clear:
    clear.write("5")  # (the peak resident memory, VmHWM, reset to the resident memory now)
before = status("VmRSS:")
row = run_task(measured)
peak = status("VmHWM:")
assert row["status"] == "completed", row
print(peak - before, peak)
"""


def measure(keep: str, duration: float, runs: str) -> tuple[int, int]:
    out = subprocess.run([sys.executable, "-c", POINT, str(ROOT / "scenarios" / "paper.yaml"), keep, str(duration), runs],
                         capture_output=True, text=True, check=True)
    growth, peak = (int(x) for x in out.stdout.split())
    return growth, peak


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--durations", type=float, nargs="+", default=[10.0, 100.0], help="s")
    parser.add_argument("--keep", nargs="+", default=["none", "summary"], choices=["none", "summary"])
    args = parser.parse_args(argv)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("paper.yaml (5 arms, 1 ms), one study point per fresh process, after a first point of 1 s")
    print(f"{'keep':8s} {'duration s':>10s} {'samples':>8s} {'rise MB':>8s} {'peak MB':>8s}")
    with tempfile.TemporaryDirectory() as runs:
        for keep in args.keep:
            for duration in args.durations:
                growth, peak = measure(keep, duration, runs)
                samples = int(round(duration / 0.001)) + 1
                print(f"{keep:8s} {duration:10g} {samples:8d} {growth / 1024:8.1f} {peak / 1024:8.1f}")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
