"""replay.html written by the replay process (formation.viz.replay_worker): the page this process writes, its
scene sent light, its errors reported once, nothing left running; the helper processes' start and signals
(formation.viz.processes); a run that keeps no sample."""

from __future__ import annotations

import dataclasses
import json
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from formation.runner import initial_pose, write_output_folder
from formation.scenario import build, load_scenario
from formation.simulation import simulate
from formation.viz.replay import replay_html
from formation.viz.replay_worker import ReplayWorker, ReplayWorkerError
from formation.viz.scene import FormationScene
from test_mesh_stand_ins import _content

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FORMATION_CACHE_DIR", str(tmp_path / "cache"))


def _run(name: str, duration: float = 0.2):
    built = build(load_scenario(ROOT / "scenarios" / f"{name}.yaml").with_duration(duration))
    return built, simulate(built.controller, built.settings, built.initial)


def _written_there(scene, built, result, path: Path) -> Path:
    with ReplayWorker.start() as worker:
        assert worker.prepare(scene, initial_pose(built), path, title="t")
        worker.submit(result)
        return worker.wait()


@pytest.mark.parametrize("name", ["paper", "ur5_pandas"])
@pytest.mark.parametrize("stand_ins", [True, False])
def test_the_replay_process_writes_the_page_this_process_writes(name, stand_ins, tmp_path):
    """The same commands, meshes and motion (meshcat's random ids aside), whether the scene's meshes were loaded
    (they travel as stand-ins) or stood in already."""
    built, result = _run(name)
    scene = FormationScene.from_built(built, stand_ins=stand_ins)
    path = _written_there(scene, built, result, tmp_path / "replay.html")
    assert path == tmp_path / "replay.html"
    here = replay_html(scene, result, title="t", initial=initial_pose(built))
    assert _content(path.read_text(encoding="utf-8")) == _content(here)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "cache") == ["replay.html"]  # no partial file left


def test_a_scene_travels_light_with_its_meshes_as_stand_ins():
    """A UR5 and two Pandas with every mesh loaded pickle as hundreds of MB; their stand-ins as kilobytes."""
    built, _ = _run("ur5_pandas", 0.01)
    scene = FormationScene.from_built(built)
    assert not any(r.stand_ins for r in scene.robots)
    light = scene.for_replay()
    assert all(r.stand_ins for r in light.robots)
    assert len(pickle.dumps(light)) < 1e6
    for loaded, stood in zip(scene.robots, light.robots):  # the same geometry objects, but the meshes' shapes
        assert [g.name for g in loaded.geometry.geometryObjects] == [g.name for g in stood.geometry.geometryObjects]
        for g, s in zip(loaded.geometry.geometryObjects, stood.geometry.geometryObjects):
            assert (g.meshPath, g.parentJoint, g.parentFrame) == (s.meshPath, s.parentJoint, s.parentFrame)
            np.testing.assert_array_equal(g.placement.homogeneous, s.placement.homogeneous)
            np.testing.assert_array_equal(g.meshScale, s.meshScale)
            np.testing.assert_array_equal(g.meshColor, s.meshColor)
    assert all(e.constraint is None for e in light.edges)  # a replay reads the recorded residuals


def test_the_replay_process_reports_the_replay_s_own_error(tmp_path):
    built, result = _run("paper")
    scene = FormationScene.from_built(built, stand_ins=True)
    with pytest.raises(ReplayWorkerError, match=r"replay process failed: FileNotFoundError") as caught:
        _written_there(scene, built, result, tmp_path / "missing" / "replay.html")
    assert caught.value.reported and "missing" in caught.value.message


def test_a_replay_the_process_cannot_write_is_one_note(tmp_path, monkeypatch):
    """The replay's own error is said once, as when it is written here; a process that died is replaced by this one."""
    from formation.runner import _write_replay
    from formation.output_folder import OutputFolder

    built, result = _run("paper")
    scene = FormationScene.from_built(built, stand_ins=True)

    class Failing:
        def __init__(self, **error) -> None:
            self.error = error

        def wait(self):
            raise ReplayWorkerError("the replay process failed: ViewerError: too many", **self.error)

    notes: list[str] = []
    paths = _write_replay(scene, built, result, OutputFolder.claim(tmp_path / "a"), notes.append,
                          Failing(reported=True, message="too many"))
    assert notes == ["replay.html not written: too many"] and "replay" not in paths
    notes.clear()
    paths = _write_replay(scene, built, result, OutputFolder.claim(tmp_path / "b"), notes.append, Failing())
    assert notes == ["replay.html written in this process instead: the replay process failed: ViewerError: too many"]
    assert paths["replay"].is_file()


def _alive(pid: int) -> bool:
    return psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE


def test_an_unused_replay_process_is_stopped():
    worker = ReplayWorker.start()
    pid = worker.pid
    worker.close()
    assert not _alive(pid)
    worker.close()  # idempotent


def test_the_replay_process_ends_with_its_parent_killed():
    """A parent killed with SIGKILL (no atexit, no close) leaves no replay process behind."""
    code = (
        "import sys, time\n"
        "from formation.viz.replay_worker import ReplayWorker\n"
        "if __name__ == '__main__':\n"
        "    worker = ReplayWorker.start()\n"
        "    print(worker.pid, flush=True)\n"
        "    time.sleep(600)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        child = psutil.Process(int(parent.stdout.readline()))
        parent.kill()
        parent.wait(60)
        child.wait(120)  # returns when it has exited (an event); the bound only catches a hang
    finally:
        if parent.poll() is None:
            parent.kill()


def _ignored(pid: int) -> set[int]:
    """The signals a process ignores, from the kernel's own record of it."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigIgn:"):
            mask = int(line.split()[1], 16)
            return {n for n in range(1, 64) if mask >> (n - 1) & 1}
    return set()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_helper_ignores_the_stop_signals_and_still_does_its_job(tmp_path):
    """SIGINT, SIGTERM, SIGHUP are the run's to decide on (a terminal's Ctrl-C reaches the whole process group)."""
    built, result = _run("paper")
    scene = FormationScene.from_built(built, stand_ins=True)
    stops = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    with ReplayWorker.start() as worker:
        process = psutil.Process(worker.pid)
        while not stops <= _ignored(worker.pid):  # the process's own state, set once it has started
            assert process.is_running()
            time.sleep(0.01)
        for signum in stops:
            process.send_signal(signum)
        assert worker.prepare(scene, initial_pose(built), tmp_path / "replay.html")
        worker.submit(result)
        assert worker.wait().is_file()


def test_helpers_are_forked_from_a_process_of_one_thread_and_spawned_from_any_other():
    code = (
        "import threading, time\n"
        "from formation.viz.processes import helper_context\n"
        "first = helper_context().get_start_method()\n"
        "threading.Thread(target=time.sleep, args=(2,), daemon=True).start()\n"
        "print(first, helper_context().get_start_method())\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    expected = "fork spawn" if sys.platform.startswith("linux") else "spawn spawn"
    assert proc.stdout.split() == expected.split()


def test_formation_run_forks_its_helpers_before_numpy(tmp_path):
    """formation-run starts them first thing: nothing but the command's own light modules is imported yet,
    so they are forks (no new interpreter, none of the parent's imports paid twice)."""
    code = (
        "import sys\n"
        "import formation.viz.processes as processes\n"
        "seen = []\n"
        "original = processes.helper_context\n"
        "def spy():\n"
        "    context = original()\n"
        "    seen.append((context.get_start_method(), 'numpy' in sys.modules))\n"
        "    return context\n"
        "processes.helper_context = spy\n"
        "from formation.cli import main\n"
        f"code = main([{str(ROOT / 'scenarios' / 'paper.yaml')!r}, '--no-viz', '--quiet', '--duration', '0.1', "
        f"'--out', {str(tmp_path / 'run')!r}])\n"
        "print(code, seen)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    method = "fork" if sys.platform.startswith("linux") else "spawn"
    assert proc.stdout.strip() == f"0 [('{method}', False), ('{method}', False)]"
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert {"replay", "joints"} <= set(summary["files"])


def _no_samples(result):
    """``result`` as a run that kept no sample (agents that never reported, say) leaves it."""
    fields = {}
    for f in dataclasses.fields(result):
        value = getattr(result, f.name)
        if isinstance(value, np.ndarray):
            fields[f.name] = value[:0]
        elif f.name in ("q", "v", "u", "residual"):
            fields[f.name] = {k: v[:0] for k, v in value.items()}
    return dataclasses.replace(result, **fields, status="interrupted")


@pytest.mark.parametrize("in_a_process", [False, True])
def test_a_run_that_keeps_no_sample_gets_a_replay_of_its_initial_pose(tmp_path, in_a_process):
    from formation.output_folder import OutputFolder

    built, result = _run("paper")
    empty = _no_samples(result)
    assert len(empty.time) == 0
    folder = OutputFolder.claim(tmp_path / "run")
    scene = FormationScene.from_built(built, stand_ins=True)
    notes: list[str] = []
    worker = ReplayWorker.start() if in_a_process else None
    try:
        if worker is not None:
            assert worker.prepare(scene, initial_pose(built), folder.path / "replay.html", title="formation replay: paper")
        outcome = write_output_folder(folder, built, empty, replay=True, scene=scene, replay_worker=worker,
                                      on_note=notes.append)
    finally:
        if worker is not None:
            worker.close()
    assert notes == ["figures not drawn: the run kept no sample (replay.html shows its initial pose)"]
    assert {"replay", "scene", "result", "summary"} <= set(outcome.paths)
    html = outcome.paths["replay"].read_text(encoding="utf-8")
    _, _, animation = _content(html)
    assert animation is None  # nothing to play: the robots stand at their initial pose
    posed = replay_html(scene, result, initial=initial_pose(built))  # the same first pose as a run that kept samples
    commands, _, _ = _content(html)
    assert commands == _content(posed)[0]
    assert "<title>formation replay: paper</title>" in html


def test_the_replay_warm_up_skips_trimesh_for_an_absent_viser_and_trimesh_still_loads():
    """warm_up imports Pinocchio's meshcat visualizer without the trimesh import that only serves viser, where
    viser is not installed; trimesh loads as usual afterwards, for a mesh read for the first time."""
    code = (
        "import sys; from importlib.util import find_spec\n"
        "from formation.viz.replay import warm_up\n"
        "warm_up()\n"
        "import pinocchio.visualize as pv\n"
        "print(find_spec('viser') is None, 'trimesh' in sys.modules, pv.MeshcatVisualizer.__name__)\n"
        "import trimesh\n"
        "print(trimesh.creation.box().vertices.shape)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.split("\n")
    viser_absent, trimesh_loaded, visualizer = lines[0].split()
    assert trimesh_loaded == str(viser_absent != "True") and visualizer == "MeshcatVisualizer"
    assert lines[1] == "(8, 3)"
