"""``formation-run`` end to end, as a real subprocess: files, contents and exit codes.

The short runs are started together (module fixture) so that the suite stays
fast on a few cores; each test then checks one run's outputs.
"""

from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from formation.cli import main
from formation.results import SimulationResult
from processes import HELD_AT_FIRST_PROGRESS

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((ROOT / "scenarios").glob("*.yaml"))
SHORT = 0.5  # s: shipped scenarios shortened with --duration
COMMAND = [sys.executable, "-m", "formation.cli"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def start(args, cwd=None, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        COMMAND + [str(a) for a in args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        env=ENV,
        **kwargs,
    )


class Run:
    def __init__(self, proc: subprocess.Popen, out: Path | None) -> None:
        self.stdout, self.stderr = proc.communicate(timeout=120)
        self.code = proc.returncode
        self.out = out

    def summary(self) -> dict:
        return json.loads((self.out / "summary.json").read_text())


def plain_yaml(path: Path) -> dict:
    """The scenario as plain YAML (independent of formation.scenario)."""
    return yaml.safe_load(path.read_text())


def assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    length, kind = struct.unpack(">I4s", data[8:16])
    width, height = struct.unpack(">II", data[16:24])
    assert kind == b"IHDR" and length == 13 and width > 100 and height > 100
    assert data[-8:-4] == b"IEND", f"{path.name} is truncated"


def assert_svg(path: Path) -> None:
    """A whole SVG document (parsed), of a figure's size, with its panels' lines drawn."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(path.read_bytes())
    assert root.tag == "{http://www.w3.org/2000/svg}svg", f"{path.name} is not an SVG"
    size = [float(root.get(side).removesuffix("pt")) for side in ("width", "height")]  # matplotlib's are in points
    assert size[0] > 100 and size[1] > 100
    lines = root.findall(".//{http://www.w3.org/2000/svg}g[@id]")
    assert [g for g in lines if g.get("id").startswith("line2d")], f"{path.name} draws no line"


def diverging_scenario(tmp: Path, **simulation) -> Path:
    """paper.yaml with a damping far beyond the sampled-data stability limit, no saturation."""
    doc = plain_yaml(ROOT / "scenarios" / "paper.yaml")
    for robot in doc["robots"]:
        robot["urdf"] = str(ROOT / "robots" / "planar_2dof.urdf")
    doc["name"] = "diverging"
    doc["controller"]["damping"] = 30  # B dt = 0.03 > 2 lambda_min(H) = 0.022: unstable when sampled
    doc["simulation"].update(saturate_torques=False, **simulation)
    path = tmp / "diverging.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every run the checks below need, started at once and awaited together."""
    tmp = tmp_path_factory.mktemp("runs")
    pending: dict[str, tuple[subprocess.Popen, Path | None]] = {}
    for path in SCENARIOS:
        out = tmp / f"short-{path.stem}"
        if path.stem == "regulation":
            out.mkdir()  # an existing but empty directory is accepted
        pending[path.stem] = (start([path, "--duration", SHORT, "--out", out, "--no-viz"]), out)
    # paper.yaml as shipped (full 10 s): converges
    pending["paper-full"] = (start([ROOT / "scenarios" / "paper.yaml", "--out", tmp / "full", "--no-viz"]), tmp / "full")
    # determinism: the same scenario again
    pending["paper-again"] = (start([ROOT / "scenarios" / "paper.yaml", "--duration", SHORT, "--out", tmp / "again", "--quiet", "--no-viz"]), tmp / "again")
    # default output directory under the current directory, quiet
    default_cwd = tmp / "cwd"
    default_cwd.mkdir()
    pending["default-dir"] = (
        start([ROOT / "scenarios" / "regulation.yaml", "--duration", 0.1, "--quiet", "--no-viz"], cwd=default_cwd),
        default_cwd,
    )
    # divergence: by instability (non-finite or beyond 1000), and by a small state limit
    pending["diverged"] = (start([diverging_scenario(tmp), "--out", tmp / "diverged", "--no-viz"]), tmp / "diverged")
    limit_dir = tmp / "limit"
    limit_dir.mkdir()
    limit_scenario = ROOT / "scenarios" / "paper.yaml"
    doc = plain_yaml(limit_scenario)
    for robot in doc["robots"]:
        robot["urdf"] = str(ROOT / "robots" / "planar_2dof.urdf")
    doc["simulation"]["state_limit"] = 0.9  # the leader's reference reaches pi/4 + pi/3 = 1.83 rad
    (limit_dir / "limit.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    pending["png"] = (
        start([ROOT / "scenarios" / "regulation.yaml", "--duration", 0.1, "--quiet", "--no-viz", "--figure-format", "png", "--out", tmp / "png"]),
        tmp / "png",
    )
    pending["state-limit"] = (start([limit_dir / "limit.yaml", "--out", limit_dir / "out", "--no-figures", "--no-viz"]), limit_dir / "out")
    return {name: Run(proc, out) for name, (proc, out) in pending.items()}


def test_there_are_shipped_scenarios():
    names = {p.stem for p in SCENARIOS}
    assert {"paper", "paper_instant", "regulation"} <= names
    assert len(names) >= 4


def _built_robots(path: Path):
    """The scenario's robot specs and built robots (for their joint counts)."""
    from formation.scenario import build, load_scenario

    built = build(load_scenario(path))
    return built.scenario.robots, built.robots


@pytest.mark.parametrize("scenario", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_shipped_scenario_runs_and_writes_everything(scenario, runs):
    run = runs[scenario.stem]
    assert run.code == 0, run.stderr
    assert "Traceback" not in run.stderr
    doc = plain_yaml(scenario)
    robots = [str(r["name"]) for r in doc["robots"]]
    edges = [f"{e['i']}-{e['j']}" for e in doc["edges"]]
    regulation = doc["controller"]["type"] == "regulation"
    samples = int(round(SHORT / doc["simulation"]["control_period"])) + 1
    specs, built_robots = _built_robots(scenario)
    joints = {spec.name: robot.n for spec, robot in zip(specs, built_robots)}
    # a robot on a root joint has more configuration coordinates (nq) than velocities (n)
    coordinates = {spec.name: robot.nq for spec, robot in zip(specs, built_robots)}

    # result.npz: names and shapes
    with np.load(run.out / "result.npz") as data:
        names = set(data.files)
        expected = {"time", "meta", "leader_reference", "leader_velocity_reference", "leader_error", "leader_velocity_error"}
        expected |= {f"{p}/{r}" for p in ("q", "v", "u") for r in robots}
        expected |= {f"residual/{e}" for e in edges}
        if regulation:
            expected.add("lyapunov")
        if "sensing" in doc or any("sensing" in r for r in doc["robots"]):  # what the controllers measured
            expected |= {f"measured_{x}/{r}" for x in ("q", "v") for r in robots}
        assert names == expected
        assert data["time"].shape == (samples,)
        assert data["time"][0] == 0.0 and data["time"][-1] == pytest.approx(SHORT)
        for r in robots:
            assert data[f"q/{r}"].shape == (samples, coordinates[r])
            assert data[f"v/{r}"].shape == data[f"u/{r}"].shape == (samples, joints[r])
            assert np.all(np.isfinite(data[f"u/{r}"]))
        for e in edges:
            assert data[f"residual/{e}"].shape[0] == samples
        assert data["leader_error"].shape == (samples, joints[str(doc["leader"])])
        first = next(r for r in doc["robots"] if str(r["name"]) == str(doc["leader"]))
        q0 = first.get("initial", {}).get("q")
        if q0 is not None:
            from formation.scenario.expressions import evaluate_expression

            q0 = [evaluate_expression(v) if isinstance(v, str) else v for v in q0]  # 'pi', 'pi/4', ...
            assert np.allclose(data[f"q/{doc['leader']}"][0], q0)
    result = SimulationResult.load(run.out / "result.npz")
    assert result.status == "completed" and result.leader == str(doc["leader"])

    # summary.json
    summary = run.summary()
    assert summary["scenario"]["name"] == doc["name"]
    assert summary["status"] == "completed" and summary["stop_reason"] == ""
    assert summary["stop_time"] == pytest.approx(SHORT)
    assert summary["samples"] == samples
    assert summary["settings"]["simulation"]["duration"] == SHORT
    assert summary["settings"]["simulation"]["control_period"] == doc["simulation"]["control_period"]
    assert summary["settings"]["controller"]["type"] == doc["controller"]["type"]
    assert summary["wall_time"] > 0
    assert isinstance(summary["converged"], bool)
    assert set(summary["formation_errors"]) == set(edges)
    for name, values in summary["formation_errors"].items():
        assert values["final_window_max"] == pytest.approx(float(np.max(np.abs(result.residual[name][result.window(1.0)]))))
        assert values["final"] == pytest.approx(float(np.max(np.abs(result.residual[name][-1]))))
    assert summary["leader_error"]["final_window_max"] == pytest.approx(result.max_leader_error(1.0))
    if regulation:
        assert summary["lyapunov"]["max_increase"] <= 1e-9  # Theorem 1: V never increases
        assert summary["lyapunov"]["final"] < summary["lyapunov"]["initial"]
    else:
        assert summary["lyapunov"] is None

    # figures and the scenario copy
    figures = {"leader_error.svg", "formation_errors.svg", "joints.svg"} | ({"lyapunov.svg"} if regulation else set())
    for name in figures:
        assert_svg(run.out / name)
    assert (run.out / "lyapunov.svg").exists() == regulation
    assert not list(run.out.glob("*.png"))
    assert (run.out / "scenario.yaml").read_text() == scenario.read_text()
    assert set(summary["files"].values()) == figures | {"result.npz", "scenario.yaml", "summary.json", "replay.html", "scene.json"}

    # the summary table
    assert "converged" in run.stdout
    for e in edges:
        assert re.search(rf"edge {re.escape(e)}\s+(rad|m|m, rad)\s+\S+e[-+]\d\d", run.stdout), run.stdout  # m, rad: frame_pose


def test_paper_as_shipped_converges(runs):
    """Section VI, 10 s at 1 ms with delayed propagation: Theorem 3's O(dt) bound, measured ~6e-4 rad."""
    run = runs["paper-full"]
    assert run.code == 0, run.stderr
    summary = run.summary()
    assert summary["status"] == "completed"
    assert summary["samples"] == 10001 and summary["stop_time"] == pytest.approx(10.0)
    assert summary["converged"] is True
    assert summary["final_window"] == 1.0
    assert summary["leader_error"]["final_window_max"] < 1e-2
    assert set(summary["formation_errors"]) == {"1-2", "1-3", "2-4", "2-5"}
    for values in summary["formation_errors"].values():
        assert values["final_window_max"] < 1e-2
    # and it is not trivially zero: the one-sample delay creates formation errors (Fig. 4)
    assert max(v["final_window_max"] for v in summary["formation_errors"].values()) > 1e-5
    assert summary["settings"]["controller_class"] == "DelayedFormationTracking"
    assert "converged  yes" in run.stdout


def test_same_scenario_twice_gives_identical_results(runs):
    first, second = runs["paper"], runs["paper-again"]
    assert first.code == 0 and second.code == 0
    assert second.stdout == ""  # --quiet
    with np.load(first.out / "result.npz") as a, np.load(second.out / "result.npz") as b:
        assert a.files == b.files
        for name in a.files:
            assert np.array_equal(a[name], b[name]), name


def test_default_output_directory(runs):
    run = runs["default-dir"]
    assert run.code == 0, run.stderr
    assert run.stdout == "" and run.stderr == ""
    made = list((run.out / "runs").iterdir())
    assert len(made) == 1
    assert re.fullmatch(r"regulation-\d{8}-\d{6}", made[0].name)
    assert (made[0] / "result.npz").is_file() and (made[0] / "summary.json").is_file()


def test_divergence_exits_1_and_keeps_partial_results(runs):
    run = runs["diverged"]
    assert run.code == 1, (run.stdout, run.stderr)
    assert "Traceback" not in run.stderr
    assert "diverged" in run.stderr
    summary = run.summary()
    assert summary["status"] == "diverged" and summary["converged"] is False
    assert summary["stop_reason"] and summary["stop_time"] < 10.0
    result = SimulationResult.load(run.out / "result.npz")
    assert result.status == "diverged"
    assert 1 < len(result.time) < 10001
    assert summary["samples"] == len(result.time)
    assert summary["stop_time"] == pytest.approx(result.time[-1])
    assert_svg(run.out / "leader_error.svg")


def test_png_figures_on_request(runs):
    """--figure-format png: the same figures, as PNG (matplotlib), and nothing else changes."""
    run = runs["png"]
    assert run.code == 0, run.stderr
    figures = {"leader_error.png", "formation_errors.png", "joints.png", "lyapunov.png"}
    for name in figures:
        assert_png(run.out / name)
    assert not list(run.out.glob("*.svg"))
    assert set(run.summary()["files"].values()) == figures | {"result.npz", "scenario.yaml", "summary.json", "replay.html", "scene.json"}


def test_state_limit_stops_the_run(runs):
    run = runs["state-limit"]
    assert run.code == 1, run.stderr
    summary = run.summary()
    assert summary["status"] == "diverged"
    assert "state limit 0.9" in summary["stop_reason"]
    result = SimulationResult.load(run.out / "result.npz")
    assert len(result.time) < 10001
    assert not list(run.out.glob("leader_error.*"))  # --no-figures


def test_existing_output_directory_is_not_overwritten(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    proc = subprocess.run(
        COMMAND + [str(ROOT / "scenarios" / "paper.yaml"), "--duration", "0.01", "--out", str(out), "--no-viz"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "not empty" in proc.stderr and "Traceback" not in proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert (out / "keep.txt").read_text() == "mine"


def test_sigint_exits_130_with_partial_results(tmp_path):
    out = tmp_path / "out"
    # SIGINT once the loop runs (the event: its first progress line, at which the run is held until the signal,
    # tests/processes.py: a 600 s run could otherwise end before the signal came).
    proc = subprocess.Popen(
        HELD_AT_FIRST_PROGRESS + [str(ROOT / "scenarios" / "paper.yaml"), "--out", str(out), "--progress", "always",
                                  "--no-figures", "--no-viz", "--duration", "600"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
    )
    try:
        deadline = time.monotonic() + 60
        line = ""
        while time.monotonic() < deadline:  # the first progress line comes once the loop is running
            line = proc.stderr.readline()
            if line.startswith("progress") or not line:
                break
        assert line.startswith("progress"), line
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert "interrupted" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["converged"] is False
    result = SimulationResult.load(out / "result.npz")
    assert result.status == "interrupted"
    assert 0 < len(result.time) < 600001
    assert summary["samples"] == len(result.time)
    assert "interrupted" in stdout  # the summary table still printed


def test_check_only_validates(tmp_path):
    proc = subprocess.run(
        COMMAND + [str(ROOT / "scenarios" / "frame_offset.yaml"), "--check"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "valid" in proc.stdout
    assert not (tmp_path / "runs").exists()


def test_console_script_is_installed():
    script = Path(sys.executable).with_name("formation-run")
    if not script.exists():
        pytest.skip("console script not installed in this environment")
    proc = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    for option in ("--out", "--duration", "--no-viz", "--quiet", "exit codes"):
        assert option in proc.stdout


def test_strict_exits_3_when_not_converged(tmp_path, capsys):
    """In-process: 0.2 s of regulation is far from converged; --strict turns that into exit 3."""
    from formation.cli import main

    scenario = ROOT / "scenarios" / "regulation.yaml"
    assert main([str(scenario), "--duration", "0.2", "--out", str(tmp_path / "a"), "--no-figures", "--quiet"]) == 0
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["converged"] is False
    code = main([str(scenario), "--duration", "0.2", "--out", str(tmp_path / "b"), "--no-figures", "--quiet", "--strict"])
    assert code == 3
    assert "did not converge" in capsys.readouterr().err


def test_progress_bar_lines_on_a_pipe():
    import io

    from formation.cli import ProgressBar

    stream = io.StringIO()
    bar = ProgressBar(stream, terminal=False, interval=0.0)
    bar.start(100, 0.1)
    for k in range(101):
        bar(k, k * 1e-3, None, None)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert lines and all(line.startswith("progress t = ") for line in lines)
    assert "100%" in lines[-1] and "100/100" in lines[-1] and "t = 0.10/0.10 s" in lines[-1]
    assert "\r" not in stream.getvalue()


def test_progress_bar_on_a_terminal_redraws_one_line_and_clears_it():
    import io

    from formation.cli import ProgressBar

    stream = io.StringIO()
    bar = ProgressBar(stream, terminal=True, rate=1e9)  # draw at every call that may draw
    bar.start(100, 0.1)
    for k in range(101):
        bar(k, k * 1e-3, None, None)
    drawn = stream.getvalue()
    assert "\n" not in drawn and "\r" in drawn, repr(drawn)  # one line, redrawn in place
    assert "t = 0.10/0.10 s" in drawn and "100%" in drawn, repr(drawn)
    bar.close()
    cleared = stream.getvalue()[len(drawn):]
    assert cleared.startswith("\r") and cleared.endswith("\r") and cleared.strip() == "", repr(cleared)  # the line is blanked


def test_list_names_every_shipped_scenario_with_its_headline(capsys):
    from formation.shipped import shipped_scenarios

    assert main(["--list"]) == 0
    out = capsys.readouterr().out
    for name in shipped_scenarios():
        assert any(line.split()[0] == name for line in out.splitlines() if line.strip()), (name, out)
    assert "The paper's Section VI" in out


def test_a_shipped_scenario_runs_by_name_from_any_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # no scenarios/ folder here
    assert main(["paper", "--duration", "0.05", "--out", str(tmp_path / "out"), "--no-viz", "--no-figures", "--quiet"]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    from formation.shipped import shipped_scenarios

    assert summary["scenario"]["name"] == "paper" and summary["status"] == "completed"
    assert summary["scenario"]["file"] == str(shipped_scenarios()["paper"])
    assert (tmp_path / "out" / "scenario.yaml").read_text().startswith("#")  # the shipped file, copied


@pytest.mark.parametrize("argv", [["papr"], []])
def test_an_unknown_name_or_no_scenario_is_bad_input(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "--list" in err or "shipped scenarios: " in err, err


def test_a_warning_is_one_clean_line_on_stderr(monkeypatch, capsys, tmp_path):
    import warnings

    import formation.runner
    from formation.errors import SingularityWarning
    from formation.scenario import ScenarioError

    def warn_then_fail(*args, **kwargs):
        warnings.warn("robot '2' is near a singularity:\n  sigma_min = 1e-9", SingularityWarning, stacklevel=2)
        raise ScenarioError("x.yaml", "robots[1]", "stop here")

    monkeypatch.setattr(formation.runner, "run_scenario", warn_then_fail)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        code = main([str(ROOT / "scenarios" / "paper.yaml"), "--no-viz", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "warning" in line]
    assert lines == ["formation-run: warning (SingularityWarning): robot '2' is near a singularity: sigma_min = 1e-9"], err
    assert "warnings.warn" not in err and "Traceback" not in err  # no source line, no traceback
    assert code == 2


def test_a_run_without_viewer_imports_no_server_machinery(tmp_path):
    """The viewer's default address comes from its server module, which imports asyncio, tornado and zmq only in
    the server's own process: importing the command loads none of them, nor IPython or matplotlib; a --no-viz run
    draws its figures and writes replay.html in their own processes (no matplotlib, no meshcat here)."""
    heavy = "sorted(m for m in ('asyncio', 'tornado', 'zmq', 'IPython', 'matplotlib', 'meshcat') if m in sys.modules)"
    code = (
        f"import sys; from formation.cli import DEFAULT_HOST, main; before = {heavy}; "
        f"code = main([{str(ROOT / 'scenarios' / 'paper.yaml')!r}, '--no-viz', '--quiet', '--duration', '0.2', "
        f"'--out', {str(tmp_path / 'run')!r}]); "
        f"print(code, DEFAULT_HOST, before, {heavy})"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=ENV)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().split() == ["0", "127.0.0.1", "[]", "[]"]
    assert (tmp_path / "run" / "replay.html").is_file() and (tmp_path / "run" / "joints.svg").is_file()


@pytest.mark.parametrize("as_command", [True, False])
def test_only_the_command_freezes_the_garbage_collector_before_it_ends(tmp_path, as_command):
    """main() as the command (argv from the process) freezes the GC's objects for the interpreter's exit;
    main(argv) from Python code leaves its caller's collector alone."""
    argv = [str(ROOT / "scenarios" / "paper.yaml"), "--no-viz", "--quiet", "--duration", "0.1", "--out", str(tmp_path / "run")]
    call = "main()" if as_command else f"main({argv!r})"
    code = f"import gc, sys; sys.argv = ['formation-run'] + {argv!r}; from formation.cli import main; c = {call}; print(c, gc.get_freeze_count() > 0)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=ENV)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["0", str(as_command)]
    assert (tmp_path / "run" / "summary.json").is_file()


def test_the_command_quiets_blas_only_where_the_user_chose_nothing():
    """formation-run sets OPENBLAS_NUM_THREADS=1 when no BLAS thread count is set and NumPy is not imported yet
    (then its helpers are forked after NumPy and Pinocchio, sharing them); a user's own choice is kept, and a
    process that has NumPy already is left alone."""
    from formation.cli import _quiet_blas

    code = (
        "import os, sys; from formation.cli import _quiet_blas; environ = {'PATH': '/bin'}; "
        "first = _quiet_blas(environ); print(first, environ.get('OPENBLAS_NUM_THREADS'), "
        "_quiet_blas({'OMP_NUM_THREADS': '4'}), _quiet_blas({'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '4'}))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=ENV)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["True", "1", "False", "True"]
    environ: dict = {}
    assert "numpy" in sys.modules and _quiet_blas(environ) is False and environ == {}


def test_the_commands_helpers_share_numpy_and_pinocchio(tmp_path):
    """With BLAS quiet, the figure and replay processes are forked after this process imported NumPy (and, for the
    replay's, Pinocchio): each child starts with them in sys.modules (the figures' sooner, without Pinocchio)."""
    code = (
        "import sys, multiprocessing as mp\n"
        "from formation.viz import processes\n"
        "seen = []\n"
        "original = processes.Helper.start.__func__\n"
        "def start(cls):\n"
        "    seen.append((cls.__name__, processes.helper_context().get_start_method(), 'numpy' in sys.modules,\n"
        "                 'pinocchio' in sys.modules))\n"
        "    return original(cls)\n"
        "processes.Helper.start = classmethod(start)\n"
        "from formation.cli import main\n"
        f"sys.argv = ['formation-run', {str(ROOT / 'scenarios' / 'paper.yaml')!r}, '--no-viz', '--quiet',"
        f" '--duration', '0.2', '--out', {str(tmp_path / 'run')!r}]\n"
        "code = main()\n"
        "print(code, sorted(seen))\n"
    )
    env = {k: v for k, v in ENV.items() if k not in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "0 [('FigureWorker', 'fork', True, False), ('ReplayWorker', 'fork', True, True)]"
    assert (tmp_path / "run" / "replay.html").is_file() and (tmp_path / "run" / "joints.svg").is_file()
