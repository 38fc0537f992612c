"""The hostile user's reproducers: values the validator used to let through, each refused in one line now.

Each is a change to a valid scenario (the paper, or ``min``: two planar arms of ``robots/``,
tracking, a constant goal, 0.2 s) or study, run as a real process (what crashed took the
process with it: an abort, a ``MemoryError`` of gigabytes) whose address space is limited
to :data:`MEMORY`, so that a size nobody refused fails fast here instead of taking the
machine. What must hold: exit 2 (nothing runs), one line on stderr, naming the key path
where the value was written (and, for sizes, how much it would take), no traceback.

The model defects, the output folder and the signals have their own files
(tests/test_model_checks.py, tests/test_output_folder.py, tests/test_signals.py).
"""

from __future__ import annotations

import copy
import re
import resource
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from fuzz_mutants import _absolute_scenario
from formation.shipped import ROBOTS_DIR, SCENARIOS_DIR

MEMORY = 6 << 30  # bytes of address space for each process
SAFETY = 120.0  # s: only a run nobody refused reaches it (a refusal takes a second or two)
MIN = {
    "name": "min",
    "robots": [{"name": "a", "urdf": str(ROBOTS_DIR / "planar_2dof.urdf")},
               {"name": "b", "urdf": str(ROBOTS_DIR / "planar_2dof.urdf"), "base": {"xyz": [0, 0.5, 0]}}],
    "leader": "a",
    "edges": [{"i": "a", "j": "b", "gain": "auto"}],
    "controller": {"type": "tracking"},
    "reference": {"kind": "constant", "position": [0.3, 0.2]},
    "simulation": {"duration": 0.2, "control_period": 0.001, "integration_step": 0.001, "integrator": "rk4"},
}
WRITTEN_GAINS = {"type": "tracking", "damping": 4, "lam": 20, "beta": 5, "epsilon": 10}


def _limited() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))


def run(*args: str) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "formation.study.cli" if args[0].startswith("study:") else "formation.cli"]
    args = (args[0].removeprefix("study:"), *args[1:])
    return subprocess.run(command + list(args), capture_output=True, text=True, timeout=SAFETY, preexec_fn=_limited)


def _set(document: dict, path: str, value) -> None:
    keys = [int(k) if k.isdigit() else k for k in re.findall(r"[^.\[\]]+", path)]
    node = document
    for key in keys[:-1]:
        if isinstance(key, str) and key not in node:
            node[key] = {}
        node = node[key]
    node[keys[-1]] = value


def scenario(tmp_path: Path, changes: dict, base: str = "min") -> str:
    """``base`` (``min`` or a shipped scenario's name) with ``changes`` (``{"a.b[1]": value}``), written out."""
    if base == "min":
        document = copy.deepcopy(MIN)
    else:
        document = _absolute_scenario(yaml.safe_load((SCENARIOS_DIR / f"{base}.yaml").read_text()), SCENARIOS_DIR)
    for path, value in changes.items():
        _set(document, path, value)
    path = tmp_path / f"{base}-changed.yaml"
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return str(path)


def study(tmp_path: Path, text: str) -> str:
    path = tmp_path / "study.yaml"
    path.write_text(f"scenario: {SCENARIOS_DIR / 'paper.yaml'}\n{text}", encoding="utf-8")
    return "study:" + str(path)


def assert_refused(proc: subprocess.CompletedProcess, key: str, *, mentions: str | None = None) -> str:
    """Exit 2, one line naming ``key`` (and ``mentions``, a regular expression), no traceback; the line."""
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(lines) == 1, proc.stderr[-2000:]
    assert f": {key}" in lines[0], lines[0]
    if mentions is not None:
        assert re.search(mentions, lines[0]), lines[0]
    return lines[0]


# -- 1. sizes the compiled loop cannot hold ----------------------------------------------------------------

SIZE = r"\d(\.\d+)? ?([KMGTP]i?B|bytes|samples)|int|integer|limit"


@pytest.mark.parametrize("key", ["message_delay", "state_delay"])
def test_a_delay_past_the_loops_integers_is_refused(tmp_path, key):
    proc = run(scenario(tmp_path, {f"network.{key}": 1_000_000_000_000}), "--no-viz", "--out", str(tmp_path / "out"))
    assert_refused(proc, f"network.{key}", mentions=SIZE)
    assert not (tmp_path / "out").exists()


def test_a_delay_past_the_loops_integers_in_a_study_is_refused(tmp_path):
    proc = run(study(tmp_path, "set: {network.message_delay: 1000000000000, simulation.duration: 0.2}\n"), "--check")
    assert_refused(proc, "set")


def test_a_record_stride_past_cs_int_is_refused(tmp_path):
    proc = run(scenario(tmp_path, {"simulation.record_every": 2147483648}), "--no-viz", "--out", str(tmp_path / "out"))
    assert_refused(proc, "simulation.record_every", mentions=SIZE)


# -- 3. sizes that cannot be allocated ----------------------------------------------------------------------


def test_an_infinite_duration_in_the_file_is_refused(tmp_path):
    assert_refused(run(scenario(tmp_path, {"simulation.duration": 1.0e308}), "--check"), "simulation.duration")


@pytest.mark.parametrize("duration", ["1e308", "1e9", "1e5"])
def test_a_duration_on_the_command_line_that_cannot_be_held_is_refused_before_running(tmp_path, duration):
    proc = run(str(SCENARIOS_DIR / "paper.yaml"), "--duration", duration, "--no-viz", "--out", str(tmp_path / "out"))
    assert_refused(proc, "--duration", mentions=SIZE)  # the key path is the override's, as the user wrote it
    assert not (tmp_path / "out").exists()


def test_a_control_period_that_needs_gigabytes_is_refused_with_the_estimate(tmp_path):
    proc = run(scenario(tmp_path, {"simulation.control_period": 1e-9, "simulation.integration_step": 1e-9}), "--no-viz",
               "--out", str(tmp_path / "out"))
    assert_refused(proc, "simulation.control_period", mentions=r"\d(\.\d+)? ?[KMGTP]i?B")


def test_an_integration_step_of_hundreds_of_millions_of_steps_is_refused(tmp_path):
    proc = run(scenario(tmp_path, {"simulation.integration_step": 1e-9}, base="own_arms"), "--no-viz", "--out", str(tmp_path / "out"))
    assert_refused(proc, "simulation.integration_step")


def test_an_infinite_duration_in_a_studys_set_is_refused(tmp_path):
    assert_refused(run(study(tmp_path, "set: {simulation.duration: 1.0e+308}\n"), "--check"), "set")


@pytest.mark.parametrize(
    "axis,key",
    [("linspace: [0.001, 0.002, 1000000000]", "vary"), ("logspace: [-3, -2, 100000000]", "vary")],
)
def test_a_grid_too_large_to_hold_is_refused_before_it_is_made(tmp_path, axis, key):
    proc = run(study(tmp_path, f"set: {{simulation.duration: 0.2}}\nvary:\n  simulation.control_period: {{{axis}}}\n"), "--check")
    assert_refused(proc, key, mentions=SIZE)


def test_a_uniform_range_past_the_floats_is_refused(tmp_path):
    text = "seed: 1\nrandom:\n  samples: 4\n  keys:\n    robots[1].initial.q: {uniform: [-1.0e+308, 1.0e+308]}\n"
    assert_refused(run(study(tmp_path, text), "--check"), "random")


# -- 4. huge finite numbers --------------------------------------------------------------------------------


def test_a_huge_derived_damping_is_refused_at_its_own_key(tmp_path):
    proc = run(scenario(tmp_path, {"controller.damping": 1.0e308}), "--check")
    assert_refused(proc, "controller.damping")


def test_a_huge_written_damping_is_refused_at_its_own_key(tmp_path):
    proc = run(scenario(tmp_path, {"controller": {**WRITTEN_GAINS, "damping": 1.0e308}, "edges[0].gain": 20}), "--check")
    assert_refused(proc, "controller.damping")


def test_a_huge_per_joint_damping_is_refused_not_a_linear_algebra_error(tmp_path):
    proc = run(scenario(tmp_path, {"robots[1].gains.damping[1]": 1.0e308}, base="ur5_pandas"), "--no-viz", "--out", str(tmp_path / "out"))
    assert_refused(proc, "robots[1].gains.damping[1]")


@pytest.mark.parametrize("key", ["reference.amplitude", "reference.frequency", "reference.offset", "edges[0].gain"])
def test_a_huge_reference_or_edge_gain_is_refused_without_overflow_warnings(tmp_path, key):
    proc = run(scenario(tmp_path, {key: 1.0e308, "simulation.duration": 0.2}, base="paper"), "--no-viz", "--out", str(tmp_path / "out"))
    assert "overflow" not in proc.stderr and "invalid value" not in proc.stderr  # (NumPy's RuntimeWarnings)
    assert_refused(proc, key)  # before: diverged at t = 0 after the warnings
    assert not (tmp_path / "out").exists()


def test_a_huge_beta_gets_a_bound_that_is_a_bound(tmp_path):
    proc = run(scenario(tmp_path, {"controller": {**WRITTEN_GAINS, "beta": 1.0e308}, "edges[0].gain": 20}), "--check")
    assert "Traceback" not in proc.stderr and proc.returncode in (0, 2)
    assert not re.search(r"bound -\d", proc.stdout + proc.stderr)  # before: "exceeds its bound -1.018e+308"
    if proc.returncode == 2:
        assert_refused(proc, "controller.beta")


def test_a_resolution_matplotlib_cannot_draw_is_refused_before_running(tmp_path):
    proc = run(scenario(tmp_path, {"outputs.dpi": 1000000000, "outputs.figure_format": "png"}), "--no-viz", "--out", str(tmp_path / "out"))
    assert_refused(proc, "outputs.dpi")
    assert not (tmp_path / "out").exists()


# -- 6. wording ------------------------------------------------------------------------------------------------


def test_a_math_domain_error_quotes_the_expression(tmp_path):
    line = assert_refused(run(scenario(tmp_path, {"reference.position[0]": "sqrt(-1)"}), "--check"), "reference.position[0]")
    assert "sqrt(-1)" in line


def test_too_many_trials_are_reported_under_tune_trials(tmp_path):
    text = (SCENARIOS_DIR.parent / "studies" / "tune_ur5_pandas.yaml").read_text()
    text = re.sub(r"(?m)^(\s*trials:).*$", r"\1 1000000000", text)
    text = text.replace("../scenarios/", f"{SCENARIOS_DIR}/")
    path = tmp_path / "tune.yaml"
    path.write_text(text)
    line = assert_refused(run("study:" + str(path), "--check"), "tune.trials")
    assert "random.samples" not in line


def test_a_scenario_on_a_pipe_or_device_is_read(tmp_path):
    proc = run("/dev/null", "--check")
    line = assert_refused(proc, "") if proc.returncode == 2 else ""
    assert "no such scenario file" not in line and "empty" in line


def test_a_planar_joint_is_run_or_refused_under_its_own_name(tmp_path):
    arm = (ROBOTS_DIR / "planar_2dof.urdf").read_text().replace('<joint name="elbow" type="revolute">', '<joint name="elbow" type="planar">')
    (tmp_path / "planar.urdf").write_text(arm)
    proc = run(scenario(tmp_path, {"robots[1].urdf": str(tmp_path / "planar.urdf")}), "--check")
    assert "Traceback" not in proc.stderr and proc.returncode in (0, 2)
    if proc.returncode == 2:
        line = assert_refused(proc, "robots[1].urdf")
        assert "'elbow'" in line and "mobile root" not in line  # a joint in the chain is no root
