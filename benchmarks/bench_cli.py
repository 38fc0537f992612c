"""Whole ``formation-run SCENARIO --no-viz`` commands, timed as a user sees them, and their replay.html sizes.

For each scenario: one first run with an empty mesh cache (``FORMATION_CACHE_DIR``
set to a fresh folder: what a new install pays once), then ``--runs`` more
(default 5), like hyperfine: wall time of the whole process (interpreter
start, imports, build, simulation, every file written), their median and
minimum; the CPU time the command used (user + system, its figure process
included: on a loaded machine the wall time waits for a core, the CPU time
does not); the simulation's own share (``summary.json``'s ``wall_time``); and
the size of ``replay.html``, each against its target (paper ≤ 1.0 s,
ur5_pandas ≤ 2.0 s, replay.html ≤ 5 MB for the meshed teams). The load
average (``/proc/loadavg``) is printed before and after: on a shared machine
the times move with it.

The commands run as a user's do after their first: Python writes its bytecode
caches (``PYTHONDONTWRITEBYTECODE`` is dropped for them), and the generated
dynamics of each model are compiled already (their cache is the user's; the
first run after a change of model compiles, see README's *Speed*).

The figures are the default SVG, drawn by matplotlib in formation-run's
figure process (formation.viz.figure_worker). ``--baseline DIR`` runs another
source tree alternately with this one, each command of the other tree with
that tree's own interpreter (``DIR/.venv/bin/python`` when it has one, so
that both trees keep their own installed packages and compiled extension):
the ratio of their medians, measured in one run, is what a shared machine
lets one compare. ``--png`` does the same for ``--figure-format png``, and
``--figures-in-process`` for the figures drawn in the command's own process
(``FORMATION_FIGURE_PROCESS=0``).

Run:  python benchmarks/bench_cli.py [--runs 5] [--scenarios paper ur5_pandas z1_row]
          [--baseline DIR] [--png] [--figures-in-process]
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
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: whole-command targets, s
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


def one_run(scenario: str, out: Path, cache: Path, variant: "Variant") -> tuple[float, float, dict, int]:
    """Wall time, CPU time (the command and its children), summary.json and replay.html's size of one command."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["FORMATION_CACHE_DIR"] = str(cache)
    env.update(variant.env)
    if variant.tree is not None:  # an earlier source tree first on the path
        env["PYTHONPATH"] = os.pathsep.join([str(variant.tree), *filter(None, [env.get("PYTHONPATH")])])
    root = variant.tree or ROOT
    command = [
        variant.python, "-m", "formation.cli", str(root / "scenarios" / f"{scenario}.yaml"), "--no-viz", "--quiet",
        "--out", str(out), *variant.args,
    ]
    cpu = _children_cpu()
    start = time.perf_counter()
    # cwd: `python -m` puts the working directory first on sys.path, before PYTHONPATH
    proc = subprocess.run(command, capture_output=True, text=True, env=env, cwd=root)
    wall = time.perf_counter() - start
    cpu = _children_cpu() - cpu
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(command)} exited {proc.returncode}: {proc.stderr}")
    summary = json.loads((out / "summary.json").read_text())
    replay = out / "replay.html"
    return wall, cpu, summary, replay.stat().st_size if replay.is_file() else 0


@dataclass
class Variant:
    """One way of running the commands: this tree, with ``env`` set and ``args`` added, or another source ``tree``."""

    label: str
    env: dict = field(default_factory=dict)
    tree: Path | None = None
    args: tuple[str, ...] = ()

    @property
    def python(self) -> str:
        """The interpreter: the other tree's own venv when it has one, else this one."""
        own = self.tree / ".venv" / "bin" / "python" if self.tree is not None else None
        return str(own) if own is not None and own.is_file() else sys.executable


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--runs", type=int, default=5, help="runs after the first (default 5)")
    parser.add_argument("--scenarios", nargs="+", default=["paper", "ur5_pandas", "z1_row"])
    parser.add_argument(
        "--baseline", type=Path, metavar="DIR",
        help="also run another source tree (e.g. `git archive <commit> | tar -x -C DIR`, with its own venv in "
        "DIR/.venv or its compiled formation/_native*.so copied in), alternating with this one, and print the ratio",
    )
    parser.add_argument("--png", action="store_true", help="also run with --figure-format png (matplotlib), alternating")
    parser.add_argument(
        "--figures-in-process", action="store_true",
        help="also run with FORMATION_FIGURE_PROCESS=0 (the figures drawn in the command's own process)",
    )
    args = parser.parse_args(argv)
    variants = [Variant("this tree")]
    png = ("--figure-format", "png")
    if args.png:
        variants.append(Variant("png", args=png))
    if args.figures_in_process:
        variants.append(Variant("figures in-process", {"FORMATION_FIGURE_PROCESS": "0"}))
    if args.baseline is not None:
        variants.append(Variant(f"baseline {args.baseline}", tree=args.baseline.resolve()))
    print(f"formation-run SCENARIO --no-viz --quiet, whole commands; python {sys.version.split()[0]}, {os.cpu_count()} CPUs")
    print(f"load average (1, 5, 15 min) at start: {loadavg()}")
    if len(variants) > 1:
        print("variants, run alternately (run k of each back to back): " + "; ".join(v.label for v in variants))
    print()
    header = (
        f"{'scenario':<11} {'variant':<20} {'first s':>8} {'median s':>9} {'min s':>7} {'median cpu s':>13} "
        f"{'of which sim s':>15} {'replay.html MB':>15}"
    )
    print(header)
    print("-" * len(header))
    rows = []
    work = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    try:
        for scenario in args.scenarios:
            caches = {v.label: work / f"cache-{scenario}-{k}" for k, v in enumerate(variants)}
            first = {v.label: one_run(scenario, work / f"{scenario}-{k}-0", caches[v.label], v)[0] for k, v in enumerate(variants)}
            measured = {v.label: ([], [], [], 0) for v in variants}
            for run in range(1, args.runs + 1):
                for k, v in enumerate(variants):
                    wall, cpu, summary, size = one_run(scenario, work / f"{scenario}-{k}-{run}", caches[v.label], v)
                    walls, cpus, sims, _ = measured[v.label]
                    walls.append(wall)
                    cpus.append(cpu)
                    sims.append(summary["wall_time"])
                    measured[v.label] = (walls, cpus, sims, size)
            medians = {}
            for v in variants:
                walls, cpus, sims, size = measured[v.label]
                medians[v.label] = (statistics.median(walls), statistics.median(cpus))
                print(
                    f"{scenario:<11} {v.label[:20]:<20} {first[v.label]:>8.2f} {medians[v.label][0]:>9.2f} {min(walls):>7.2f} "
                    f"{medians[v.label][1]:>13.2f} {statistics.median(sims):>15.2f} {size / 1e6:>15.2f}"
                )
            rows.append((scenario, medians, measured[variants[0].label][3]))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print()
    print(f"load average (1, 5, 15 min) at end: {loadavg()}")
    print()
    this = variants[0].label
    for scenario, medians, size in rows:
        median = medians[this][0]
        for v in variants[1:]:
            wall, cpu = medians[v.label]
            print(f"ratio: {scenario} this tree / {v.label}: wall {median / wall:.2f}x, cpu {medians[this][1] / cpu:.2f}x")
        if scenario in TIME_TARGETS:
            target = TIME_TARGETS[scenario]
            print(f"target: {scenario} whole command <= {target:g} s: median {median:.2f} s ({median / target:.2f}x the target) -> {'met' if median <= target else 'NOT met'}")
        if scenario in MESHED:
            print(f"target: {scenario} replay.html <= 5 MB: {size / 1e6:.2f} MB -> {'met' if size <= REPLAY_TARGET else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
