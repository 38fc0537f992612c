"""Study throughput against the loop's own time: 1 and 2 workers, short and 10 s runs, a bare run; optionally
against another tree (the code before a change), in one run.

    python benchmarks/bench_study.py [--before TREE] [--rounds 2] [--points 24] [--duration 10] [--samples 1200]

Each *side* (this tree; with ``--before``, also the ``formation`` of TREE, imported from it through
``PYTHONPATH``, with this file's measurements) is measured in a process of its own, the sides in
alternation round after round, so that a change in the machine's load falls on both. A side measures:

* **cluster start**: a LocalCluster of 2 single-threaded worker processes started and connected to
  (``formation.study.engine.local_cluster``), on its own; and the CPU it uses while it waits, idle, for
  3 s (its scheduler's, nannies' and workers' periodic callbacks): what it takes from the runs of a study;
* **short runs**: ``studies/random_starts.yaml`` raised to ``--samples`` samples (2.5 s runs of
  ``paper_instant.yaml``) on 2 workers and on 1; its **loop time**, the seconds its runs spend in the
  compiled sample loop (``CompiledFormation.loop_seconds``, measured here on every 10th point and
  scaled), is what the study would cost with no machinery at all. Target: the 2-worker study within
  1.5x of loop time / 2 + the cluster's start, and 2 workers >= 1.8x one; the CPU seconds of the
  client (with the LocalCluster's scheduler and nannies, in the same process) during the 2-worker
  study, which on a machine with as many cores as workers the workers share;
* **10 s runs**: ``--points`` values of ``controller.epsilon`` of ``paper.yaml`` on 1 and 2 workers
  (target 2 workers >= 1.8x one), and the same runs by bare ``run_scenario`` calls one after the other
  (the machinery's per-run overhead);
* **a bare 10 s run**: ``run_scenario`` of ``paper.yaml`` (figures off) against its loop time
  (target within 1.3x).
* **a moving team**: ``fleet_v.yaml`` (robots on planar roots, the leader's base on a path of poses
  resolved before the run) at ``--moving-points`` control periods from 1 to 3 ms, 7.5 s each, on 2
  workers: most periods fall between the resolution's 2 ms grid points. A tree that cannot run it
  (one from before the moving robots) shows n/a.

/proc/loadavg is printed before, after and with each side's round.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.yaml"
INSTANT = ROOT / "scenarios" / "paper_instant.yaml"
RANDOM_STARTS = ROOT / "studies" / "random_starts.yaml"
FLEET = ROOT / "scenarios" / "fleet_v.yaml"


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def ten_second_study(points: int, duration: float, low: float = 4.0, high: float = 16.0) -> str:
    return (
        f"scenario: {PAPER}\nset: {{simulation.duration: {duration}, outputs.figures: false}}\n"
        f"vary:\n  controller.epsilon: {{linspace: [{low}, {high}, {points}]}}\n"
    )


def short_study(samples: int) -> str:
    """``studies/random_starts.yaml`` with ``samples`` samples (its base scenario's path made absolute)."""
    text = RANDOM_STARTS.read_text(encoding="utf-8")
    text = text.replace("scenario: ../scenarios/paper_instant.yaml", f"scenario: {INSTANT}")
    return text.replace("samples: 240", f"samples: {samples}")


def moving_study(points: int) -> str:
    """``fleet_v.yaml`` at ``points`` control periods from 1 to 3 ms, 7.5 s each."""
    return (
        f"name: moving\nscenario: {FLEET}\nset: {{simulation.duration: 7.5, outputs.figures: false}}\n"
        f"vary:\n  simulation.control_period: {{linspace: [0.001, 0.003, {points}]}}\n"
        "metrics: [leader_error.final_window_max, formation_errors.*.final_window_max]\n"
    )


def timed_study(client, folder: Path, text: str, cpu: dict | None = None) -> tuple[float, float]:
    """Seconds of ``run_study``, and the mean seconds a run spent simulating on its worker (study.json); ``cpu``
    gets the CPU seconds of this process meanwhile (``"client"``: the client, and the LocalCluster's scheduler and
    nannies, which live here), what the workers share the cores with."""
    from formation.study import parse_study, run_study

    folder.mkdir(parents=True, exist_ok=True)
    file = folder / "study.yaml"
    file.write_text(text, encoding="utf-8")
    out = folder / "out"
    shutil.rmtree(out, ignore_errors=True)
    start, used = time.perf_counter(), time.process_time()
    table = run_study(parse_study(text, file), client, out=out)
    elapsed = time.perf_counter() - start
    if cpu is not None:
        cpu["client"] = time.process_time() - used
    assert set(table["status"]) <= {"completed", "diverged"}, table["status"].value_counts()
    return elapsed, json.loads((out / "study.json").read_text())["timings"]["run_time_mean"]


def cluster(workers: int, stack: contextlib.ExitStack, folder: Path) -> tuple[object, float]:
    """A warmed-up client of a LocalCluster of ``workers`` processes, and the seconds its start took."""
    import distributed

    from formation.study.engine import local_cluster

    start = time.perf_counter()
    made = stack.enter_context(local_cluster(workers))
    client = stack.enter_context(distributed.Client(made, set_as_default=False))
    client.wait_for_workers(workers)
    started = time.perf_counter() - start
    timed_study(client, folder, ten_second_study(2, 0.2, 1.0, 2.0))  # warm-up: imports, first builds
    return client, started


def idle_cpu(seconds: float = 3.0) -> float:
    """Cores' worth of CPU this process and its children (a LocalCluster's workers) use in ``seconds`` of doing nothing."""
    import psutil

    def used() -> dict[int, float]:
        out = {}
        for process in [psutil.Process(), *psutil.Process().children(recursive=True)]:
            with contextlib.suppress(psutil.Error):
                times = process.cpu_times()
                out[process.pid] = times.user + times.system
        return out

    before, start = used(), time.perf_counter()
    time.sleep(seconds)
    after, elapsed = used(), time.perf_counter() - start
    return sum(t - before.get(pid, t) for pid, t in after.items()) / elapsed


def scenarios_of(text: str, folder: Path):
    from formation.study import parse_study
    from formation.study.points import BaseScenario, resolve_point, study_points

    file = folder / "points.yaml"
    file.write_text(text, encoding="utf-8")
    spec = parse_study(text, file)
    base = BaseScenario(spec.scenario_file)
    return [resolve_point(spec, base, p).scenario for p in study_points(spec, base)]


def bare(text: str, folder: Path) -> float:
    """Seconds of a bare ``run_scenario`` of each point, one after the other."""
    from formation.runner import run_scenario

    scenarios = scenarios_of(text, folder)
    target = folder / "bare"
    shutil.rmtree(target, ignore_errors=True)
    start = time.perf_counter()
    for k, scenario in enumerate(scenarios):
        run_scenario(scenario, target / f"{k}", figures=False)
    return time.perf_counter() - start


def loop_seconds(scenario) -> float:
    """Seconds ``scenario``'s run spends in the compiled sample loop (built and run here)."""
    from formation.compiled import CompiledFormation
    from formation.scenario import build

    built = build(scenario)
    compiled = CompiledFormation(built.controller, num_threads="auto")
    compiled.run(built.settings, built.initial, (), built.imperfections)
    return compiled.loop_seconds


def short_loop_time(text: str, folder: Path, every: int = 10) -> float:
    """The loop time of every point of the study, from every ``every``-th point's."""
    scenarios = scenarios_of(text, folder)
    measured = [loop_seconds(s) for s in scenarios[::every]]
    return statistics.fmean(measured) * len(scenarios)


def bare_paper_run(folder: Path, repeats: int = 3) -> tuple[float, float]:
    """Median seconds of ``run_scenario(paper.yaml)`` (figures off), and of its loop."""
    from formation.runner import run_scenario
    from formation.scenario import load_scenario

    scenario = load_scenario(PAPER)
    walls, loops = [], []
    for k in range(repeats):
        target = folder / f"paper-{k}"
        shutil.rmtree(target, ignore_errors=True)
        start = time.perf_counter()
        run_scenario(scenario, target, figures=False)
        walls.append(time.perf_counter() - start)
        loops.append(loop_seconds(scenario))
    return statistics.median(walls), statistics.median(loops)


def measure_side(args) -> dict:
    """One round of one side, in this process (the formation it imports is the side's)."""
    import formation

    out: dict = {"formation": str(Path(formation.__file__).parent.parent), "load_before": loadavg()}
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        folder = Path(tmp)
        two, out["cluster_start"] = cluster(2, stack, folder / "two")
        out["idle_2"] = idle_cpu()
        one, _ = cluster(1, stack, folder / "one")
        short = short_study(args.samples)
        cpu: dict = {}
        out["short_2"], _ = timed_study(two, folder / "short2", short, cpu)
        out["short_2_client_cpu"] = cpu["client"]
        out["short_1"], _ = timed_study(one, folder / "short1", short)
        out["short_loop"] = short_loop_time(short, folder)
        ten = ten_second_study(args.points, args.duration)
        out["ten_1"], out["ten_sim_1"] = timed_study(one, folder / "ten1", ten)
        out["ten_2"], out["ten_sim_2"] = timed_study(two, folder / "ten2", ten)
        out["ten_bare"] = bare(ten, folder)
        out["paper_wall"], out["paper_loop"] = bare_paper_run(folder)
        try:  # (a tree from before the moving robots cannot build the team)
            out["moving_2"], _ = timed_study(two, folder / "moving", moving_study(args.moving_points))
        except Exception as error:  # noqa: BLE001 - any failure of the old tree means "cannot run it"
            out["moving_2"], out["moving_error"] = None, f"{type(error).__name__}: {error}"[:200]
    out["load_after"] = loadavg()
    return out


def run_side(tree: Path, args) -> dict:
    """:func:`measure_side` in a process that imports ``formation`` from ``tree``."""
    env = os.environ | {"PYTHONPATH": str(tree)}
    command = [sys.executable, str(Path(__file__).resolve()), "--side", "--points", str(args.points),
               "--duration", str(args.duration), "--samples", str(args.samples), "--moving-points", str(args.moving_points)]
    done = subprocess.run(command, env=env, capture_output=True, text=True, cwd=tree)
    if done.returncode != 0:
        raise SystemExit(f"the side of {tree} failed:\n{done.stderr}")
    side = json.loads(done.stdout.strip().splitlines()[-1])
    if Path(side["formation"]).resolve() != tree.resolve():
        raise SystemExit(f"the side of {tree} imported formation from {side['formation']}")
    return side


def report(name: str, sides: list[dict], args) -> None:
    def med(key: str) -> float:
        return statistics.median(s[key] for s in sides)

    n, samples = args.points, args.samples
    target_short = 1.5 * (med("short_loop") / 2 + med("cluster_start"))
    print(f"{name} ({sides[0]['formation']}), medians of {len(sides)} rounds:")
    print(f"  cluster start (2 workers)                 {med('cluster_start'):7.2f} s")
    if all("idle_2" in s for s in sides):
        print(f"    idle, its CPU                           {100 * med('idle_2'):7.1f} % of a core")
    print(f"  short runs: {samples} x 2.5 s of paper_instant")
    print(f"    loop time                               {med('short_loop'):7.2f} s  ({1e3 * med('short_loop') / samples:.2f} ms per run)")
    print(f"    on 2 workers                            {med('short_2'):7.2f} s  (target <= 1.5 x (loop / 2 + start) = {target_short:.2f} s:"
          f" {med('short_2') / (med('short_loop') / 2 + med('cluster_start')):.2f}x of loop / 2 + start)")
    print(f"    on 1 worker                             {med('short_1'):7.2f} s  ({1e3 * med('short_1') / samples:.2f} ms per run)")
    print(f"    2 workers / 1                           {statistics.median(s['short_1'] / s['short_2'] for s in sides):7.2f}x (target >= 1.8x)")
    if all("short_2_client_cpu" in s for s in sides):
        print(f"    client + scheduler CPU, 2 workers       {med('short_2_client_cpu'):7.2f} s  (the 2 workers share the cores with it)")
    print(f"  10 s runs: {n} x {args.duration:g} s of paper")
    print(f"    on 1 worker                             {med('ten_1'):7.2f} s  ({1e3 * med('ten_1') / n:.1f} ms per run)")
    print(f"    on 2 workers                            {med('ten_2'):7.2f} s")
    print(f"    2 workers / 1                           {statistics.median(s['ten_1'] / s['ten_2'] for s in sides):7.2f}x (target >= 1.8x)")
    print(f"    bare run_scenario, one after the other  {med('ten_bare'):7.2f} s; 1 worker's study {statistics.median(100 * (s['ten_1'] / s['ten_bare'] - 1) for s in sides):+.1f} % of it")
    print(f"    a run's simulation on 2 workers / on 1  {statistics.median(s['ten_sim_2'] / s['ten_sim_1'] for s in sides):7.2f}x (1.00x on two free cores)")
    print(f"  a bare 10 s paper run                     {1e3 * med('paper_wall'):7.1f} ms, its loop {1e3 * med('paper_loop'):.1f} ms:"
          f" {statistics.median(s['paper_wall'] / s['paper_loop'] for s in sides):.2f}x (target <= 1.3x)")
    moving = _moving(sides)
    print(f"  a moving team: {args.moving_points} control periods of fleet_v, 2 workers "
          + (f"{moving:7.2f} s" if moving is not None else f"    n/a ({sides[0].get('moving_error', '')})"))


def _moving(sides: list[dict]) -> float | None:
    """The median moving-team study, or None where the side could not run it."""
    times = [s.get("moving_2") for s in sides]
    return statistics.median(times) if all(t is not None for t in times) else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, help="another tree of formation (e.g. `git worktree add /tmp/before main`) to measure too")
    parser.add_argument("--rounds", type=int, default=2, help="rounds of each side, in alternation; medians printed")
    parser.add_argument("--points", type=int, default=24, help="points of the 10 s study")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run of the 10 s study")
    parser.add_argument("--samples", type=int, default=1200, help="samples of the short-run study (random_starts)")
    parser.add_argument("--moving-points", type=int, default=9, help="control periods of the moving team's study (fleet_v)")
    parser.add_argument("--side", action="store_true", help=argparse.SUPPRESS)  # one round of one side, as JSON
    args = parser.parse_args()
    if args.side:
        print(json.dumps(measure_side(args)))
        return
    trees = {"this tree": ROOT} | ({"before": args.before} if args.before else {})
    results: dict[str, list[dict]] = {name: [] for name in trees}
    print(f"loadavg before: {loadavg()}")
    print("round  side        start s  idle %  short 2w s  short 1w s  loop s   10s 1w s  10s 2w s   bare s   paper ms  loop ms  moving s"
          "   loadavg (start -> end)")
    for k in range(args.rounds):
        for name, tree in (reversed(trees.items()) if k % 2 else trees.items()):
            s = run_side(tree, args)
            results[name].append(s)
            print(f"{k:5d}  {name:10s} {s['cluster_start']:8.2f} {100 * s['idle_2']:7.1f} {s['short_2']:11.2f} {s['short_1']:11.2f} {s['short_loop']:7.2f} {s['ten_1']:10.2f} "
                  f"{s['ten_2']:9.2f} {s['ten_bare']:8.2f} {1e3 * s['paper_wall']:10.1f} {1e3 * s['paper_loop']:8.1f} "
                  f"{'n/a' if s.get('moving_2') is None else format(s['moving_2'], '.2f'):>9}   "
                  f"{s['load_before']} -> {s['load_after']}", flush=True)
    for name, sides in results.items():
        report(name, sides, args)
    if args.before:
        mine, theirs = results["this tree"], results["before"]
        for key, label in (("short_2", "short-run study, 2 workers"), ("ten_2", "10 s study, 2 workers"), ("paper_wall", "bare 10 s run")):
            ratio = statistics.median(t[key] for t in theirs) / statistics.median(m[key] for m in mine)
            print(f"speed-up of this tree over before, {label}: {ratio:.2f}x")
        if _moving(mine) is not None and _moving(theirs) is not None:
            print(f"speed-up of this tree over before, moving team's study, 2 workers: {_moving(theirs) / _moving(mine):.2f}x")
    print(f"loadavg after: {loadavg()}")


if __name__ == "__main__":
    main()
