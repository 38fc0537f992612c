"""Study throughput on 1 and 2 workers, and the study machinery's per-run overhead against a bare run.

    python benchmarks/bench_study.py [--points 24] [--duration 10] [--rounds 3]

Prints, measured in this one run (a ratio of two timings taken minutes apart
on a shared machine means little, so both sides of each ratio are timed here,
in alternation):

* throughput: runs per second of the same study (paper.yaml, ``--points``
  values of controller.epsilon, ``--duration`` simulated seconds each) on a
  LocalCluster of 1 and of 2 worker processes, and their ratio (target >= 1.7x
  on a 2-core machine). Both clusters are started first and warmed up (one
  study of two points, so that the workers have imported everything); the
  timed span is the ``run_study`` call: validation, submission, runs,
  rows.jsonl and the table.
* per-run overhead: the study's time per run on 1 worker against a bare
  ``run_scenario`` of the same points one after the other in this process
  (figures off; it writes result.npz and summary.json), as a percentage
  (target <= 10 %).

Each of ``--rounds`` rounds times the three (1 worker, 2 workers, bare) one
after the other, so that a change in the machine's load falls on all three;
the ratios are printed per round and as the median over the rounds (the
idle cluster of each pair waits meanwhile: a few heartbeats a second).
/proc/loadavg is printed before, after and with each round, and so is the
mean time a run spent simulating on 1 and on 2 workers: on two free cores
they are equal, and the more the 2-worker one exceeds the other, the fewer
cores other work left to the study.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import statistics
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


def timed_study(client, folder: Path, text: str) -> tuple[float, float]:
    """Seconds of ``run_study``, and the mean seconds a run spent simulating on its worker (study.json)."""
    from formation.study import parse_study, run_study

    folder.mkdir(parents=True, exist_ok=True)
    file = folder / "study.yaml"
    file.write_text(text, encoding="utf-8")
    out = folder / "out"
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    table = run_study(parse_study(text, file), client, out=out)
    elapsed = time.perf_counter() - start
    assert set(table["status"]) == {"completed"}, table["status"].value_counts()
    return elapsed, json.loads((out / "study.json").read_text())["timings"]["run_time_mean"]


def cluster(workers: int, stack: contextlib.ExitStack, folder: Path):
    """A warmed-up client of a LocalCluster of ``workers`` processes, the one formation-study starts by itself."""
    import distributed

    from formation.study.engine import local_cluster

    made = stack.enter_context(local_cluster(workers))
    client = stack.enter_context(distributed.Client(made, set_as_default=False))
    client.wait_for_workers(workers)
    timed_study(client, folder, study_text(2, 0.2, 1.0, 2.0))  # warm-up: imports, first builds
    return client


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
    target = folder / "bare"
    shutil.rmtree(target, ignore_errors=True)
    run_scenario(scenarios[0], target / "warm", figures=False)
    start = time.perf_counter()
    for k, scenario in enumerate(scenarios):
        run_scenario(scenario, target / f"{k}", figures=False)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=24)
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (paper.yaml: 10)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of (1 worker, 2 workers, bare), medians printed")
    args = parser.parse_args()
    n = args.points
    text = study_text(n, args.duration)
    print(f"loadavg before: {loadavg()}")
    print(f"study of {n} runs of paper.yaml, {args.duration:g} s simulated each; {args.rounds} rounds")
    print("round   1 worker s  2 workers s     bare s   2/1 workers   overhead   sim ms/run 1w  2w   loadavg")
    ratios, overheads, ones, twos, bares, sims = [], [], [], [], [], []
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        folder = Path(tmp)
        one_client = cluster(1, stack, folder / "one")
        two_client = cluster(2, stack, folder / "two")
        bare(2, 0.2, folder)  # warm-up of this process
        for k in range(args.rounds):
            one, sim_one = timed_study(one_client, folder / "one", text)
            two, sim_two = timed_study(two_client, folder / "two", text)
            reference = bare(n, args.duration, folder)
            ones.append(one)
            twos.append(two)
            bares.append(reference)
            ratios.append(one / two)
            overheads.append(100 * (one - reference) / reference)
            sims.append(sim_two / sim_one)
            print(
                f"{k:5d} {one:11.2f} {two:12.2f} {reference:10.2f} {ratios[-1]:12.2f}x {overheads[-1]:+9.1f} %"
                f"   {1e3 * sim_one:12.1f} {1e3 * sim_two:4.0f}   {loadavg()}"
            )
    one, two, reference = (statistics.median(v) for v in (ones, twos, bares))
    print("medians over the rounds:")
    print(f"  1 worker : {one:7.2f} s  {n / one:6.2f} runs/s  {one / n * 1e3:7.1f} ms per run")
    print(f"  2 workers: {two:7.2f} s  {n / two:6.2f} runs/s")
    print(f"  bare run_scenario, one after the other: {reference:7.2f} s  {reference / n * 1e3:7.1f} ms per run")
    print(f"  throughput ratio 2 / 1 workers: {statistics.median(ratios):.2f}x (target >= 1.7x)")
    print(f"  per-run overhead of the study machinery: {statistics.median(overheads):+.1f} % (target <= 10 %)")
    print(f"  a run's simulation on 2 workers / on 1 worker: {statistics.median(sims):.2f}x (1.00x on two free cores)")
    print(f"loadavg after: {loadavg()}")


if __name__ == "__main__":
    main()
