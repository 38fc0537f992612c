"""The shipped Python example runs and prints converged error figures."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "paper_section6.py"


def test_paper_example_runs_and_converges():
    out = subprocess.run([sys.executable, str(EXAMPLE)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "status: completed" in out.stdout
    late = [float(x) for x in re.findall(r"last 5 s ([0-9.e+-]+) rad", out.stdout)]
    assert len(late) == 5  # the leader and four edges
    assert max(late) < 1e-2  # Theorem 3's bound at 1 ms, as measured in tests/test_theorems.py
