"""Are the shipped scenarios' results bit for bit what they were? Run them, or compare two runs of them.

``python benchmarks/bit_identity.py run DIR`` runs every shipped scenario on
both engines (``--engine fast`` and ``--engine reference``, no viewer, no
figures) into ``DIR/<engine>/<scenario>/``; ``python benchmarks/bit_identity.py
compare BEFORE AFTER`` then compares every array of every ``result.npz`` in
the two folders bit for bit (NaN equal to NaN, shapes and dtypes too) and
prints one line per scenario and engine. The exit status is 1 when anything
differs. A refactoring that claims to change nothing for users runs the first
command before and after, and the second on the two folders.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

ENGINES = ("fast", "reference")


def shipped_scenarios() -> list[str]:
    """The names ``formation-run --list`` prints."""
    listing = subprocess.run(
        [sys.executable, "-m", "formation.cli", "--list"], check=True, capture_output=True, text=True
    ).stdout
    return [line.split()[0] for line in listing.splitlines() if line[:1].strip() and not line[0].isdigit()]


def run(folder: Path) -> int:
    failures = 0
    for engine in ENGINES:
        for name in shipped_scenarios():
            out = folder / engine / name
            command = [sys.executable, "-m", "formation.cli", name, "--engine", engine, "--no-viz",
                       "--no-figures", "--quiet", "--out", str(out)]
            done = subprocess.run(command, capture_output=True, text=True)
            status = "ok" if done.returncode in (0, 1) else f"exit {done.returncode}: {done.stderr.strip()[-200:]}"
            failures += status != "ok"
            print(f"{engine:9s} {name:20s} {status}", flush=True)
    return 1 if failures else 0


def same(a: np.ndarray, b: np.ndarray) -> bool:
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind in "fc":
        return bool(np.array_equal(a, b, equal_nan=True))
    return bool(np.array_equal(a, b))


def compare(before: Path, after: Path) -> int:
    differing = 0
    for engine in ENGINES:
        for old in sorted((before / engine).glob("*/result.npz")):
            name = old.parent.name
            new = after / engine / name / "result.npz"
            if not new.is_file():
                print(f"{engine:9s} {name:20s} MISSING in {after}")
                differing += 1
                continue
            with np.load(old) as a, np.load(new) as b:
                keys_a, keys_b = set(a.files), set(b.files)
                diff = sorted(k for k in keys_a & keys_b if not same(a[k], b[k]))
                extra = sorted(keys_a ^ keys_b)
                largest = max((float(np.nanmax(np.abs(a[k] - b[k]))) for k in diff
                               if a[k].shape == b[k].shape and a[k].dtype.kind == "f" and a[k].size), default=0.0)
            if diff or extra:
                differing += 1
                print(f"{engine:9s} {name:20s} DIFFERENT: {len(diff)} arrays differ (largest |Δ| {largest:.3g}), "
                      f"{len(extra)} only on one side: {(diff + extra)[:6]}")
            else:
                print(f"{engine:9s} {name:20s} identical: {len(keys_a)} arrays")
    print("all identical" if not differing else f"{differing} results differ")
    return 1 if differing else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("run", help="run every shipped scenario on both engines into DIR").add_argument("dir", type=Path)
    cmp = sub.add_parser("compare", help="compare two folders of runs bit for bit")
    cmp.add_argument("before", type=Path)
    cmp.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    if args.command == "run":
        return run(args.dir)
    return compare(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
