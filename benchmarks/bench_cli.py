"""Whole ``formation-run SCENARIO --no-viz`` commands, timed as a user sees them, and their replay.html sizes.

For each scenario: one first run with an empty mesh cache (``FORMATION_CACHE_DIR``
set to a fresh folder: what a new install pays once), then ``--runs`` more
(default 5), like hyperfine: wall time of the whole process (interpreter
start, imports, build, simulation, every file written), their median and
minimum; the CPU time the command used (user + system, its figure process
included: on a loaded machine the wall time waits for a core, the CPU time
does not); the simulation's own share (``summary.json``'s ``wall_time``); and
the size of ``replay.html``, each against the issue's targets (paper ≤ 1.0 s,
ur5_pandas ≤ 2.0 s, replay.html ≤ 5 MB for the meshed teams). The load
average (``/proc/loadavg``) is printed before and after: on a shared machine
the times move with it.

The commands run as a user's do after their first: Python writes its bytecode
caches (``PYTHONDONTWRITEBYTECODE`` is dropped for them), and the generated
dynamics of each model are compiled already (their cache is the user's; the
first run after a change of model compiles, see README's *Speed*).

Run:  python benchmarks/bench_cli.py [--runs 5] [--scenarios paper ur5_pandas z1_row]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: whole-command targets, s (issue 14)
TIME_TARGETS = {"paper": 1.0, "ur5_pandas": 2.0}
#: replay.html target for the meshed teams, bytes
REPLAY_TARGET = 5e6
MESHED = ("ur5_pandas", "z1_row")


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def one_run(scenario: str, out: Path, cache: Path) -> tuple[float, float, dict, int]:
    """Wall time, CPU time (the command and its children), summary.json and replay.html's size of one command."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["FORMATION_CACHE_DIR"] = str(cache)
    command = [sys.executable, "-m", "formation.cli", str(ROOT / "scenarios" / f"{scenario}.yaml"), "--no-viz", "--quiet", "--out", str(out)]
    cpu = _children_cpu()
    start = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    cpu = _children_cpu() - cpu
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(command)} exited {proc.returncode}: {proc.stderr}")
    summary = json.loads((out / "summary.json").read_text())
    replay = out / "replay.html"
    return wall, cpu, summary, replay.stat().st_size if replay.is_file() else 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--runs", type=int, default=5, help="runs after the first (default 5)")
    parser.add_argument("--scenarios", nargs="+", default=["paper", "ur5_pandas", "z1_row"])
    args = parser.parse_args(argv)
    print(f"formation-run SCENARIO --no-viz --quiet, whole commands; python {sys.version.split()[0]}, {os.cpu_count()} CPUs")
    print(f"load average (1, 5, 15 min) at start: {loadavg()}")
    print()
    header = (
        f"{'scenario':<11} {'first s':>8} {'median s':>9} {'min s':>7} {'median cpu s':>13} "
        f"{'of which sim s':>15} {'replay.html MB':>15}"
    )
    print(header)
    print("-" * len(header))
    rows = []
    work = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    try:
        for scenario in args.scenarios:
            cache = work / f"cache-{scenario}"
            first, _, _, _ = one_run(scenario, work / f"{scenario}-0", cache)
            walls, cpus, sims, size = [], [], [], 0
            for k in range(1, args.runs + 1):
                wall, cpu, summary, size = one_run(scenario, work / f"{scenario}-{k}", cache)
                walls.append(wall)
                cpus.append(cpu)
                sims.append(summary["wall_time"])
            median = statistics.median(walls)
            rows.append((scenario, median, size))
            print(
                f"{scenario:<11} {first:>8.2f} {median:>9.2f} {min(walls):>7.2f} {statistics.median(cpus):>13.2f} "
                f"{statistics.median(sims):>15.2f} {size / 1e6:>15.2f}"
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print()
    print(f"load average (1, 5, 15 min) at end: {loadavg()}")
    print()
    for scenario, median, size in rows:
        if scenario in TIME_TARGETS:
            target = TIME_TARGETS[scenario]
            print(f"target: {scenario} whole command <= {target:g} s: median {median:.2f} s ({median / target:.2f}x the target) -> {'met' if median <= target else 'NOT met'}")
        if scenario in MESHED:
            print(f"target: {scenario} replay.html <= 5 MB: {size / 1e6:.2f} MB -> {'met' if size <= REPLAY_TARGET else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
