"""Study throughput on 1 and 2 workers, and the study machinery's per-run overhead against a bare run.

    python benchmarks/bench_study.py [--points 24] [--duration 10]

Prints, measured in this one run (a ratio of two timings taken minutes apart
on a shared machine means little, so both sides of each ratio are timed here):

* throughput: runs per second of the same study (paper.yaml, ``--points``
  values of controller.epsilon, ``--duration`` simulated seconds each) on a
  LocalCluster of 1 and of 2 worker processes, and their ratio (target >= 1.7x
  on a 2-core machine). Each cluster is started and warmed up (one study of
  two points, so that the workers have imported everything) before it is timed;
  the timed span is the ``run_study`` call: validation, submission, runs,
  rows.jsonl and the table.
* per-run overhead: the study's time per run on 1 worker against a bare
  ``run_scenario`` of the same points one after the other in this process
  (figures off; it writes result.npz and summary.json), as a percentage
  (target <= 10 %).

/proc/loadavg is printed before and after: other work on the machine shows there.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.yaml"


def loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return "n/a"


def study_text(points: int, duration: float, low: float = 4.0, high: float = 16.0) -> str:
    return (
        f"scenario: {PAPER}\nset: {{simulation.duration: {duration}, outputs.figures: false}}\n"
        f"vary:\n  controller.epsilon: {{linspace: [{low}, {high}, {points}]}}\n"
    )


def timed_study(client, folder: Path, text: str) -> tuple[float, int]:
    from formation.study import parse_study, run_study

    file = folder / "study.yaml"
    file.write_text(text, encoding="utf-8")
    out = folder / "out"
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    table = run_study(parse_study(text, file), client, out=out)
    elapsed = time.perf_counter() - start
    assert set(table["status"]) == {"completed"}, table["status"].value_counts()
    return elapsed, len(table)


def on_cluster(workers: int, folder: Path, points: int, duration: float) -> float:
    import distributed

    from formation.study.engine import local_cluster  # the cluster formation-study starts by itself

    with local_cluster(workers) as cluster, distributed.Client(cluster, set_as_default=False) as client:
        client.wait_for_workers(workers)
        timed_study(client, folder, study_text(2, 0.2, 1.0, 2.0))  # warm-up: imports, first builds
        elapsed, n = timed_study(client, folder, study_text(points, duration))
    return elapsed


def bare(points: int, duration: float, folder: Path) -> float:
    from formation.runner import run_scenario
    from formation.study import parse_study
    from formation.study.points import BaseScenario, resolve_point, study_points

    file = folder / "bare.yaml"
    text = study_text(points, duration)
    file.write_text(text, encoding="utf-8")
    spec = parse_study(text, file)
    base = BaseScenario(PAPER)
    scenarios = [resolve_point(spec, base, p).scenario for p in study_points(spec, base)]
    run_scenario(scenarios[0], folder / "warm", figures=False)
    start = time.perf_counter()
    for k, scenario in enumerate(scenarios):
        run_scenario(scenario, folder / f"bare-{k}", figures=False)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=24)
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (paper.yaml: 10)")
    args = parser.parse_args()
    print(f"loadavg before: {loadavg()}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        one = on_cluster(1, folder, args.points, args.duration)
        two = on_cluster(2, folder, args.points, args.duration)
        reference = bare(args.points, args.duration, folder)
    n = args.points
    print(f"study of {n} runs of paper.yaml, {args.duration:g} s simulated each")
    print(f"  1 worker : {one:7.2f} s  {n / one:6.2f} runs/s")
    print(f"  2 workers: {two:7.2f} s  {n / two:6.2f} runs/s")
    print(f"  throughput ratio 2 / 1 workers: {one / two:.2f}x (target >= 1.7x)")
    print(f"bare run_scenario, one after the other: {reference:7.2f} s  {reference / n * 1e3:7.1f} ms per run")
    print(f"study on 1 worker:                      {one:7.2f} s  {one / n * 1e3:7.1f} ms per run")
    print(f"  per-run overhead of the study machinery: {100 * (one - reference) / reference:+.1f} % (target <= 10 %)")
    print(f"loadavg after: {loadavg()}")


if __name__ == "__main__":
    main()
