"""Each shipped scenario's errors over its final second, in two folders of runs side by side.

``python benchmarks/final_errors.py BEFORE AFTER`` reads the ``result.npz`` of every scenario in
``BEFORE/<engine>/`` and ``AFTER/<engine>/`` (folders written by ``benchmarks/bit_identity.py run``)
and prints, per scenario and engine, the status and the largest leader error (rad) and formation
error (the edges' units) over the final second of each run. A change of a law or of derived gains
says with it what it did to the shipped teams' results.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ENGINES = ("fast", "reference")


def final_second(folder: Path) -> dict | None:
    """``{"status", "leader", "formation"}`` of one run folder, or ``None`` when it has no result."""
    path = folder / "result.npz"
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as data:
        time = data["time"]
        start = int(np.searchsorted(time, time[-1] - 1.0, side="left")) if len(time) else 0
        leader = float(np.max(np.abs(data["leader_error"][start:]), initial=0.0))
        formation = max((float(np.max(np.abs(data[key][start:]), initial=0.0)) for key in data.files
                         if key.startswith("residual/")), default=0.0)
    summary = folder / "summary.json"
    status = json.loads(summary.read_text())["status"] if summary.exists() else "?"
    return {"status": status, "leader": leader, "formation": formation}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    print(f"{'scenario':20s} {'engine':9s} {'status before':>14s} {'leader before':>14s} {'leader after':>13s} "
          f"{'formation before':>17s} {'formation after':>16s} {'status after':>13s}")
    for engine in ENGINES:
        for old in sorted((args.before / engine).iterdir()):
            a, b = final_second(old), final_second(args.after / engine / old.name)
            if a is None or b is None:
                print(f"{old.name:20s} {engine:9s} missing")
                continue
            print(f"{old.name:20s} {engine:9s} {a['status']:>14s} {a['leader']:14.3e} {b['leader']:13.3e} "
                  f"{a['formation']:17.3e} {b['formation']:16.3e} {b['status']:>13s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
