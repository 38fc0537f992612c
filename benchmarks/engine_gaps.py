"""How far apart the two engines' runs of each shipped scenario are, kind of array by kind of array.

``python benchmarks/engine_gaps.py DIR`` reads ``DIR/fast/<scenario>/result.npz`` and
``DIR/reference/<scenario>/result.npz`` (a folder written by ``benchmarks/bit_identity.py
run``) and prints, per scenario, the largest absolute difference over the whole run of
each kind of array (``q``, ``v``, ``u``, ``residual``, the leader's reference and errors,
``lyapunov``; in their own units) and the first sample where it exceeds ``--above``
(1e-12 by default). The tests hold the engines to 1e-9 over shorter runs
(tests/test_compiled_roots.py, tests/test_moving_shipped.py); this reads the whole shipped
ones. Two engines that do the same operations in the same order stay at round-off on a
contracting loop; a gap that grows along the run is an operation that differs, or one
that turns round-off into more (formation/se2.py says which one did for planar roots).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def gaps(fast: Path, reference: Path, above: float) -> dict[str, tuple[float, int | None]]:
    """``{kind: (largest |fast − reference|, first sample above ``above`` or None)}`` of two ``result.npz``."""
    out: dict[str, tuple[float, int | None]] = {}
    with np.load(fast, allow_pickle=False) as a, np.load(reference, allow_pickle=False) as b:
        for key in a.files:
            if key == "meta" or key == "time" or key not in b.files or a[key].shape != b[key].shape:
                continue
            gap = np.abs(a[key] - b[key]).reshape(len(a[key]), -1).max(axis=1, initial=0.0)
            kind = key.split("/")[0]
            largest = float(np.max(gap, initial=0.0))
            first = int(np.argmax(gap > above)) if np.any(gap > above) else None
            old_largest, old_first = out.get(kind, (0.0, None))
            firsts = [s for s in (old_first, first) if s is not None]
            out[kind] = (max(old_largest, largest), min(firsts) if firsts else None)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a folder written by benchmarks/bit_identity.py run")
    parser.add_argument("--above", type=float, default=1e-12, help="the gap whose first sample is printed")
    args = parser.parse_args(argv)
    runs = sorted(path.parent.name for path in (args.folder / "fast").glob("*/result.npz"))
    if not runs:
        print(f"engine_gaps: no {args.folder}/fast/<scenario>/result.npz", file=sys.stderr)
        return 2
    for name in runs:
        reference = args.folder / "reference" / name / "result.npz"
        if not reference.exists():
            print(f"{name:20s} no reference run")
            continue
        found = gaps(args.folder / "fast" / name / "result.npz", reference, args.above)
        cells = [f"{kind} {largest:.1e}" + ("" if first is None else f" (>{args.above:g} from sample {first})")
                 for kind, (largest, first) in found.items()]
        print(f"{name:20s} " + ", ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
