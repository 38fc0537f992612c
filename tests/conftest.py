"""Shared fixtures: the paper's formation and states that start out of formation; Python's SIGINT handler."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest

from formation.paper import SECTION6_GAINS, section6_graph
from formation.simulation import initial_states

#: Joint positions (rad) and velocities (rad/s) far from the synchronised formation.
OUT_OF_FORMATION_Q = {"1": [0.0, 0.0], "2": [0.3, -0.2], "3": [-0.4, 0.5], "4": [0.6, 0.1], "5": [-0.2, -0.6]}
OUT_OF_FORMATION_V = {"2": [0.5, -0.3], "3": [-0.4, 0.2], "5": [0.3, 0.6]}


@pytest.fixture(scope="package")  # (all of tests/: one directory, so once per run)
def artifacts(tmp_path_factory) -> Path:
    """Where tests save screenshots and transcripts: ``$FORMATION_TEST_ARTIFACTS``, else pytest's tmp dir."""
    where = os.environ.get("FORMATION_TEST_ARTIFACTS")
    path = Path(where) if where else tmp_path_factory.mktemp("artifacts")
    path.mkdir(parents=True, exist_ok=True)
    return path


@pytest.fixture(scope="package")  # (all of tests/: one directory, so once per run)
def paper_graph():
    return section6_graph()


@pytest.fixture
def tracking_gains():
    return {key: SECTION6_GAINS[key] for key in ("damping", "lam", "beta", "epsilon")}


@pytest.fixture
def out_of_formation(paper_graph):
    return initial_states(paper_graph, OUT_OF_FORMATION_Q, OUT_OF_FORMATION_V)


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


IN_CI = os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def require_native_backend() -> None:
    """Skip (outside CI) or fail (in CI) when the compiled fast path was not built."""
    from formation.native import native_available, native_unavailable_reason

    if not native_available():
        if IN_CI:
            pytest.fail(native_unavailable_reason() + " (CI=true: the compiled path must be tested)")
        pytest.skip(native_unavailable_reason())


@pytest.fixture(params=["native"])
def fast_backend(request):
    """The fast path's backend: the compiled loop (the NumPy backend is retired, formation/fast.py)."""
    require_native_backend()
    return request.param


@pytest.fixture
def python_sigint():
    """Python's own SIGINT handler (KeyboardInterrupt) for the test, whatever this process inherited: a shell's
    background job starts with SIGINT ignored, and Python then installs none."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)
