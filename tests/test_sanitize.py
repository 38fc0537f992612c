"""The compiled loop under AddressSanitizer and UndefinedBehaviorSanitizer (``benchmarks/sanitize.py``).

Opt-in (``FORMATION_SANITIZE=1``): the sanitized build of ``formation/kernel/`` takes
minutes, longer than the rest of the suite. It builds into pytest's temporary
folder, never over the installed extension, and runs the loop's error paths
(sizes past its integers, allocations that fail, options of the wrong sizes) and
a run of each law under both sanitizers: any report fails the test.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.skipif(os.environ.get("FORMATION_SANITIZE", "") != "1",
                    reason="a sanitized build takes minutes: FORMATION_SANITIZE=1 runs it")
def test_the_loop_is_clean_under_the_sanitizers(tmp_path):
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "sanitize.py"), "--keep", str(tmp_path)],
                          capture_output=True, text=True, timeout=7200)
    assert done.returncode == 0, done.stdout[-6000:] + done.stderr[-2000:]
    assert done.stdout.count("sanitizer reports: none") == 2
    assert "paths: done" in done.stdout and "allocation: SimulationSizeError" in done.stdout
