"""Every number the validator accepts is one that runs: sizes, memory, work and physical bounds.

A scenario whose integers the compiled loop cannot hold, whose memory or
integration steps are past their limits, or that writes a number past its
dimension's physical bound is refused before anything is allocated: exit 2,
one line at the key at fault (with the estimate, for memory and work), and in
well under a second of the child's own CPU time (``os.wait4``, as the
hostile-file tests of tests/test_bad_scenarios.py measure it), never by wall time.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from formation.errors import SimulationSizeError
from formation.shipped import ROBOTS_DIR
from formation.scenario import ScenarioError, build, load_scenario, parse_scenario
from formation.scenario import bounds, sizes

ROOT = Path(__file__).resolve().parent.parent
ARM = str(ROBOTS_DIR / "planar_2dof.urdf")

#: Two planar arms, tracking, a constant goal, 0.2 s: the issue's ``min``.
MIN = {
    "robots": [{"name": "a", "urdf": ARM}, {"name": "b", "urdf": ARM, "base": {"xyz": [0, 0.5, 0]}}],
    "leader": "a",
    "edges": [{"i": "a", "j": "b", "gain": 20}],
    "controller": {"type": "tracking", "damping": 4, "lam": 20, "beta": 5, "epsilon": 10},
    "reference": {"kind": "sinusoid", "offset": 0.1, "amplitude": 0.2, "frequency": 0.5},
    "simulation": {"duration": 0.2, "control_period": 0.001},
}


def _set(doc: dict, path: tuple, value) -> dict:
    doc = copy.deepcopy(doc)
    target = doc
    for key in path[:-1]:
        target = target.setdefault(key, {}) if isinstance(key, str) else target[key]
    target[path[-1]] = value
    return doc


#: ``formation-run`` in a child that writes its own peak resident memory (KiB) to the file named first:
#: /proc's VmHWM is the peak of this process's memory since its exec, where rusage's ru_maxrss also holds
#: the pages of the process it was forked from (pytest's, hundreds of MiB late in a full suite)
PEAK_REPORTER = """
import atexit, sys
assert __name__ == "__main__"  # (-c: a spawned helper process does not run this again)
out = sys.argv.pop(1)
def _record():
    with open("/proc/self/status") as status:
        peak = next(line.split()[1] for line in status if line.startswith("VmHWM:"))
    with open(out, "w") as file:
        file.write(peak)
atexit.register(_record)
sys.argv[0] = "formation-run"
from formation.cli import main
sys.exit(main())
"""


def _measured(args: list[str], tmp: Path, env: dict | None = None) -> tuple[int, str, int]:
    """Run ``formation-run args``; its exit code, stderr and its peak resident memory (KiB)."""
    err, peak = tmp / "err.txt", tmp / "peak.txt"
    with err.open("wb") as stderr:
        proc = subprocess.run([sys.executable, "-c", PEAK_REPORTER, str(peak), *args], stdout=subprocess.DEVNULL,
                              stderr=stderr, env={**os.environ, **(env or {})})
    return proc.returncode, err.read_text(), int(peak.read_text())


@pytest.fixture(scope="module")
def baseline(tmp_path_factory) -> int:
    """The peak memory (KiB) of the same command on a trivially invalid file (interpreter and imports)."""
    tmp = tmp_path_factory.mktemp("baseline")
    path = tmp / "trivial.yaml"
    path.write_text("name: [1\n")
    code, err, peak = _measured([str(path), "--quiet", "--out", str(tmp / "out")], tmp)
    assert code == 2 and "YAML syntax error" in err
    return peak


#: (id, edit of MIN, extra arguments, key path, fragments of the message)
REFUSED = [
    ("duration-1e308", ("simulation", "duration"), 1.0e308, [], "simulation.duration", ["too many samples to count", "64-bit integer"]),
    ("control-period-1e-9", ("simulation", "control_period"), 1e-9, [], "simulation.control_period", ["of memory", "2e+08 samples", "FORMATION_MAX_MEMORY"]),
    ("record-every-2**31", ("simulation", "record_every"), 2147483648, [], "simulation.record_every", ["at most 2147483647", "int"]),
    ("integration-step-1e-9", ("simulation", "integration_step"), 1e-9, [], "simulation.integration_step", ["4e+08 integration steps", "2 robots × 200 samples × 1000000 steps", "FORMATION_MAX_STEPS"]),
    ("message-delay-1e12", ("network", "message_delay"), 10**12, [], "network.message_delay", ["longer than the run", "at most 200"]),
    ("state-delay-1e12", ("network", "state_delay"), 10**12, [], "network.state_delay", ["longer than the run"]),
    ("edge-delay", ("edges", 0, "network"), {"state_delay": 201}, [], "edges[0].network.state_delay", ["at most 200"]),
    ("option-duration-1e308", ("simulation", "duration"), 0.2, ["--duration", "1e308"], "--duration", ["too many samples to count"]),
    ("option-duration-1e9", ("simulation", "duration"), 0.2, ["--duration", "1e9"], "--duration", ["204 TiB of memory", "1e+12 samples"]),
    ("damping-1e308", ("controller", "damping"), 1e308, [], "controller.damping", ["at most 4e+12", "4 I/Δt²"]),
    ("robot-damping-entry", ("robots", 1, "gains"), {"damping": [4, 1e308]}, [], "robots[1].gains.damping[1]", ["at most 4e+12"]),
    ("amplitude", ("reference", "amplitude"), 1e308, [], "reference.amplitude", ["at most 1e+06", "beyond any joint's range"]),
    ("frequency", ("reference", "frequency"), 1e308, [], "reference.frequency", ["at most 500", "Nyquist"]),
    ("offset", ("reference", "offset"), 1e308, [], "reference.offset", ["at most 1e+06"]),
    ("edge-gain", ("edges", 0, "gain"), 1e308, [], "edges[0].gain", ["at most 4e+12"]),
    ("beta", ("controller", "beta"), 1e308, [], "controller.beta", ["at most 4e+12"]),
    ("dpi", ("outputs", "dpi"), 10**9, [], "outputs.dpi", ["at most 1200"]),
    ("sqrt-of-minus-one", ("reference", "amplitude"), "sqrt(-1)", [], "reference.amplitude", ["'sqrt(-1)' cannot be evaluated"]),
]


@pytest.mark.parametrize("case_id, path, value, options, key_path, fragments", REFUSED, ids=[c[0] for c in REFUSED])
def test_refused_at_once_through_the_real_command(case_id, path, value, options, key_path, fragments, tmp_path, baseline):
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(yaml.safe_dump(_set(MIN, path, value), sort_keys=False))
    code, err, peak = _measured([str(scenario), "--quiet", "--no-viz", "--out", str(tmp_path / "out"), *options], tmp_path)
    print(f"\n{case_id}: peak {peak / 1024:.0f} MiB (trivially invalid file: {baseline / 1024:.0f} MiB)")
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"formation-run: error: {scenario}: {key_path}: "), err
    assert all(fragment in err for fragment in fragments), err
    assert "Traceback" not in err and "Warning" not in err
    # refused before anything was allocated: the robots' models and the run's modules, not the sizes refused
    # (gigabytes at the least); memory, not time, so that a loaded machine changes nothing
    assert peak < baseline + 256 * 1024
    assert not (tmp_path / "out").exists()


def test_a_size_error_is_a_scenario_error_and_a_simulation_size_error():
    with pytest.raises(SimulationSizeError) as caught:
        parse_scenario(yaml.safe_dump(_set(MIN, ("simulation", "record_every"), 2**31)), ROOT / "x.yaml")
    assert isinstance(caught.value, ScenarioError) and caught.value.path == "simulation.record_every"


def test_the_limits_are_the_environments(monkeypatch):
    """FORMATION_MAX_STEPS and FORMATION_MAX_MEMORY raise (or lower) the limits; a bad value is refused by name."""
    text = yaml.safe_dump(_set(MIN, ("simulation", "integration_step"), 1e-7))  # 2 robots × 2e6 steps
    parse_scenario(text, ROOT / "x.yaml")
    monkeypatch.setenv("FORMATION_MAX_STEPS", "1e6")
    with pytest.raises(ScenarioError, match=r"simulation.integration_step: the run takes 4e\+06 integration steps .* over the limit of 1e\+06"):
        parse_scenario(text, ROOT / "x.yaml")
    monkeypatch.setenv("FORMATION_MAX_STEPS", "many")
    with pytest.raises(ScenarioError, match="FORMATION_MAX_STEPS: expected a positive number, got 'many'"):
        parse_scenario(text, ROOT / "x.yaml")
    monkeypatch.delenv("FORMATION_MAX_STEPS")
    long_run = yaml.safe_dump(_set(MIN, ("simulation", "duration"), 2000.0))  # 2e6 samples: about 0.4 GiB
    parse_scenario(long_run, ROOT / "x.yaml")
    monkeypatch.setenv("FORMATION_MAX_MEMORY", "100M")
    with pytest.raises(ScenarioError, match=r"simulation.duration: the run needs at least .* MiB of memory .* over the limit of 100 MiB"):
        parse_scenario(long_run, ROOT / "x.yaml")
    monkeypatch.setenv("FORMATION_MAX_MEMORY", "16G")
    parse_scenario(long_run, ROOT / "x.yaml")


def test_memory_estimate_counts_what_the_run_allocates():
    """The estimate from above: at least the records the compiled loop writes, per recorded sample, and linear in them."""
    scenario = parse_scenario(yaml.safe_dump(MIN), ROOT / "x.yaml")
    exact = sizes.RunSizes((2, 2), 2, (2,))
    samples = 200
    records = samples + 1
    # k, X (2 M), U (M), R (Σ m_e) float64 per record, and the reference (q, q̇, q̈) per sample: the kernel's arrays
    floor = 8 * (records * (1 + 3 * 4 + 2) + (samples + 1) * 3 * 2)
    memory = sizes.run_memory(scenario, exact)
    assert floor <= memory < 4 * floor
    longer = scenario.with_duration(2.0)
    assert sizes.run_memory(longer, exact) == pytest.approx(10 * memory, rel=0.02)
    sparse = parse_scenario(yaml.safe_dump(_set(MIN, ("simulation", "record_every"), 10)), ROOT / "x.yaml")
    assert sizes.run_memory(sparse, exact) < memory


def test_the_built_models_sizes_are_checked_before_the_reference(monkeypatch, tmp_path):
    """The file's lower bound (one joint per robot without initial.q) passes, the models' six joints do not:
    build refuses before it resolves the reference or allocates the records."""
    doc = copy.deepcopy(MIN)
    for robot in doc["robots"]:
        del robot["urdf"]
        robot["example-robot-data"] = "ur5"
    doc["simulation"]["duration"] = 20.0
    text = yaml.safe_dump(doc)
    scenario = parse_scenario(text, tmp_path / "ur5s.yaml")
    lower = sizes.run_memory(scenario, sizes.lower_bounds(scenario))
    monkeypatch.setenv("FORMATION_MAX_MEMORY", str(int(1.5 * lower)))
    assert parse_scenario(text, tmp_path / "ur5s.yaml") == scenario  # the file alone: under the limit
    with pytest.raises(SimulationSizeError, match=r"simulation.duration: the run needs about .* of memory") as caught:
        build(parse_scenario(text, tmp_path / "ur5s.yaml"))
    assert caught.value.line is not None


def test_shipped_scenarios_are_far_inside_every_bound():
    for path in sorted((ROOT / "scenarios").glob("*.yaml")):
        scenario = load_scenario(path)
        assert sizes.run_memory(scenario, sizes.lower_bounds(scenario)) * 100 < sizes.MAX_MEMORY, path
        settings = scenario.simulation
        assert settings.samples * settings.substeps * 100 < sizes.MAX_STEPS, path


@pytest.mark.parametrize("dimension", sorted(bounds.BOUNDS))
def test_every_bound_is_finite_and_above_what_scenarios_write(dimension):
    bound, why = bounds.BOUNDS[dimension](1e-3)
    assert 100 <= bound < 1e300 and why


def test_a_value_at_its_bound_passes_and_past_it_is_refused():
    at = yaml.safe_dump(_set(MIN, ("reference", "frequency"), 500.0))
    parse_scenario(at, ROOT / "x.yaml")
    with pytest.raises(ScenarioError, match=r"reference.frequency: expected at most 500"):
        parse_scenario(yaml.safe_dump(_set(MIN, ("reference", "frequency"), 501.0)), ROOT / "x.yaml")
    # the bound follows the control period (Nyquist of Δt)
    parse_scenario(yaml.safe_dump(_set(_set(MIN, ("reference", "frequency"), 501.0), ("simulation", "control_period"), 5e-4)), ROOT / "x.yaml")


def test_an_unstable_but_finite_gain_still_runs_to_its_divergence(tmp_path):
    """Bounds refuse what no run can mean, not what the pre-check warns about: such a run diverges (exit 1)."""
    doc = _set(MIN, ("controller", "damping"), 1e5)  # far past the ZOH bound of a planar arm, far below 4e12
    path = tmp_path / "unstable.yaml"
    path.write_text(yaml.safe_dump(doc))
    proc = subprocess.run([sys.executable, "-m", "formation.cli", str(path), "--quiet", "--no-viz", "--no-figures", "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "stability pre-check" in proc.stderr and "Traceback" not in proc.stderr and "RuntimeWarning" not in proc.stderr


def test_a_urdf_path_that_is_a_folder_says_so():
    with pytest.raises(ScenarioError, match=r"robots\[0\].urdf: .* is a directory; expected a URDF file"):
        parse_scenario(yaml.safe_dump(_set(MIN, ("robots", 0, "urdf"), str(ROBOTS_DIR))), ROOT / "x.yaml")


def test_dev_null_and_a_pipe_are_read_as_files(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "formation.cli", "/dev/null", "--check"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.strip() == "formation-run: error: /dev/null: the file is empty; expected a mapping of scenario keys"
    text = yaml.safe_dump(MIN)
    proc = subprocess.run([sys.executable, "-m", "formation.cli", "/dev/stdin", "--check", "--quiet"], input=text, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


#: Every other dimension of formation/scenario/bounds.py, in process: (edit of MIN, key path, bound in the message)
DIMENSIONS = [
    (("robots", 1, "model_error"), {"payload": {"frame": "link2", "mass": 1e7}}, "robots[1].model_error.payload.mass", "at most 1e+06"),
    (("robots", 1, "model_error"), {"mass_scale": 1e4}, "robots[1].model_error.mass_scale", "at most 1000"),
    (("reference",), {"kind": "waypoints", "times": [0, 1e10], "positions": [[0, 0], [0, 0]]}, "reference.times[1]", "at most 1e+09"),
    (("robots", 0, "base"), {"xyz": [0, 0, 1e7]}, "robots[0].base.xyz[2]", "at most 1e+06"),
    (("robots", 0, "base"), {"rpy": [0, 1e7, 0]}, "robots[0].base.rpy[1]", "at most 1e+06"),
    (("robots", 0, "locked_joints"), {"elbow": 1e7}, "robots[0].locked_joints.elbow", "at most 1e+06"),
    (("sensing",), {"q_noise": 1e7}, "sensing.q_noise", "at most 1e+06"),
    (("controller", "lam"), [1, 1e13], "controller.lam[1]", "at most 4e+12"),
]


@pytest.mark.parametrize("path, value, key_path, fragment", DIMENSIONS, ids=[d[2] for d in DIMENSIONS])
def test_every_dimension_is_bounded_at_its_own_key(path, value, key_path, fragment):
    with pytest.raises(ScenarioError) as caught:
        parse_scenario(yaml.safe_dump(_set(MIN, path, value)), ROOT / "x.yaml")
    assert caught.value.path == key_path and fragment in caught.value.detail, caught.value


def test_ik_gain_is_bounded_by_rk4_on_the_resolution_grid():
    circle = {"kind": "circle", "frame": "tool", "center": [0, 0, 0], "radius": 0.1, "frequency": 0.5}
    parse_scenario(yaml.safe_dump(_set(MIN, ("reference",), dict(circle, ik_gain=1000))), ROOT / "x.yaml")
    with pytest.raises(ScenarioError, match=r"reference.ik_gain: expected at most 1392 in magnitude \(RK4's stability limit"):
        parse_scenario(yaml.safe_dump(_set(MIN, ("reference",), dict(circle, ik_gain=2000))), ROOT / "x.yaml")


def _peak_kb(args: list[str], tmp: Path) -> int:
    # Generated dynamics off: the first run of a model compiles it (a peak of its own); the records are the same
    code, err, peak = _measured(args, tmp, {"FORMATION_CODEGEN": "0"})
    assert code == 0, err
    return peak


def test_the_memory_estimate_bounds_what_a_run_holds(tmp_path):
    """The child's peak resident memory grows with the run by at most the estimate's growth (and by more than half of it)."""
    paper = ROOT / "scenarios" / "paper.yaml"
    peaks = {}
    for k, duration in enumerate((1, 200)):
        peaks[duration] = _peak_kb([str(paper), "--duration", str(duration), "--no-viz", "--no-figures", "--quiet",
                                    "--out", str(tmp_path / f"out{k}")], tmp_path)
    scenario = load_scenario(paper)
    built = build(scenario.with_duration(1))
    graph = built.graph
    exact = sizes.RunSizes(tuple(graph.robots[r.name].n for r in scenario.robots), graph.robots[scenario.leader].n,
                           tuple(e.constraint.dimension(graph.robots[e.i], graph.robots[e.j]) for e in graph.edges))
    estimate = sizes.run_memory(scenario.with_duration(200), exact) - sizes.run_memory(scenario.with_duration(1), exact)
    growth = 1024 * (peaks[200] - peaks[1])
    print(f"\npeak growth {growth / 2**20:.1f} MiB, estimated {estimate / 2**20:.1f} MiB")
    assert 0.5 * estimate < growth <= estimate
