"""What the check of the margins along a run costs beside the run, for every shipped scenario.

``python benchmarks/margins_cost.py`` runs each shipped scenario on the fast engine, then
:func:`formation.run_margins.margins_along_run` on its result, and prints both times (the best of
``--repeat``), their ratio, how often the run was checked and the first margin lost, if any. The
check reads the recorded states after the loop: the loop's own speed does not change. The load
average is printed before and after.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

from formation.fast import simulate_fast
from formation.run_margins import margins_along_run
from formation.scenario import build, load_scenario
from formation.shipped import shipped_scenarios


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--scenarios", nargs="*", default=None, help="names (default: every shipped scenario)")
    args = parser.parse_args(argv)
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    print(f"{'scenario':20s} {'robots':>6s} {'samples':>8s} {'run s':>8s} {'check s':>8s} {'ratio':>6s} {'every s':>8s}  first lost")
    for name, path in shipped_scenarios().items():
        if args.scenarios and name not in args.scenarios:
            continue
        built = build(load_scenario(path))
        run = check = float("inf")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in range(args.repeat):
                start = time.perf_counter()
                result = simulate_fast(built.controller, built.settings, built.initial)
                middle = time.perf_counter()
                record = margins_along_run(built.graph, built.controller, result.time, result.q, built.settings.control_period)
                end = time.perf_counter()
                run, check = min(run, middle - start), min(check, end - middle)
        lost = record["first_lost"]
        print(f"{name:20s} {len(built.graph.robot_names):6d} {len(result.time):8d} {run:8.3f} {check:8.3f} {check / run:6.2f} "
              f"{record['checked_every']:8.3g}  {lost['message'] if lost else 'none'}", flush=True)
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
