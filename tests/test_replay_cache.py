"""replay.html's loaded scene kept between runs (formation.viz.replay_cache): the same page, misses where it must."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formation.runner import initial_pose
from formation.scenario import build, load_scenario
from formation.simulation import simulate
from formation.viz import replay_cache
from formation.viz.replay import ReplayPage, replay_html
from formation.viz.scene import FormationScene
from test_mesh_stand_ins import _content

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FORMATION_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("FORMATION_REPLAY_CACHE", raising=False)


def _run(name: str, duration: float = 0.2):
    built = build(load_scenario(ROOT / "scenarios" / f"{name}.yaml").with_duration(duration))
    return built, simulate(built.controller, built.settings, built.initial)


def _light(built):
    """The scene as the replay process gets it, and the edges' norms at the initial pose (ReplayWorker.prepare).

    A fresh one for each page, as each run's replay process gets (loading a scene fills in its meshes)."""
    scene = FormationScene.from_built(built, stand_ins=True)
    pose = initial_pose(built)
    return scene.for_replay(), pose, [e.residual_norm(pose[e.i], pose[e.j]) for e in scene.edges]


def _page(built, pose=None, norms=None, **options) -> ReplayPage:
    light, initial, initial_norms = _light(built)
    return ReplayPage(light, initial if pose is None else pose, norms=initial_norms if norms is None else norms,
                      cache=True, **options)


def _entries(tmp_path) -> list[Path]:
    return sorted((tmp_path / "cache" / "replay").glob("*.json"))


@pytest.mark.parametrize("name", ["paper", "ur5_pandas"])
def test_a_scene_loaded_once_makes_the_same_page_from_the_cache(name, tmp_path):
    """The second page of a team at the same pose takes its scene from the cache (no meshcat command made) and
    is the first page's bytes; both are the page written in-process (meshcat's random ids aside)."""
    built, result = _run(name)
    light, pose, norms = _light(built)
    first = _page(built, title="t")
    assert first.loaded is None and len(_entries(tmp_path)) == 1
    page = first.html(result.time, result.q, result.residual)
    second = _page(built, title="t")
    assert second.loaded is not None and not hasattr(second, "window")
    assert second.html(result.time, result.q, result.residual) == page
    here = replay_html(FormationScene.from_built(built), result, title="t", initial=pose)
    assert _content(page) == _content(here)


def test_another_pose_another_team_or_other_norms_miss(tmp_path):
    """A pose moved by 1e-12 rad, other edge norms or another team's scene is another entry; the same scenario
    run for another duration draws the same scene, and hits."""
    built, _ = _run("paper")
    light, pose, norms = _light(built)
    _page(built)
    moved = {name: q + (1e-12 if k == 0 else 0.0) for k, (name, q) in enumerate(pose.items())}
    assert _page(built, moved).loaded is None
    assert _page(built, norms=[n + 1e-9 for n in norms]).loaded is None
    assert len(_entries(tmp_path)) == 3
    assert _page(_run("paper", 0.5)[0]).loaded is not None
    other, other_pose, other_norms = _light(_run("ur5_pandas")[0])
    assert replay_cache.entry_key(other, other_pose, other_norms) != replay_cache.entry_key(light, pose, norms)


def test_a_team_that_moves_is_never_cached(tmp_path):
    """Its floor and camera are framed over the recorded motion, so its commands depend on the run."""
    built, result = _run("fleet_v", 0.1)
    light, pose, norms = _light(built)
    for _ in range(2):
        page = _page(built)
        assert page.loaded is None
        page.html(result.time, result.q, result.residual)
    assert _entries(tmp_path) == []


def test_the_cache_is_off_with_formation_replay_cache_0_and_without_cache(tmp_path, monkeypatch):
    built, _ = _run("paper")
    light, pose, norms = _light(built)
    ReplayPage(light, pose, norms=norms)  # (the in-process replay: no cache)
    monkeypatch.setenv("FORMATION_REPLAY_CACHE", "0")
    _page(built)
    assert _entries(tmp_path) == []


def test_the_least_recently_used_entries_go_past_the_limit(tmp_path, monkeypatch):
    monkeypatch.setattr(replay_cache, "MAX_ENTRIES", 2)
    built, _ = _run("paper")
    light, pose, norms = _light(built)
    poses = [{name: q + 0.01 * k for name, q in pose.items()} for k in range(3)]
    _page(built, poses[0])
    _page(built, poses[1])
    assert _page(built, poses[0]).loaded is not None  # used again: now the newest
    _page(built, poses[2])
    assert len(_entries(tmp_path)) == 2
    assert _page(built, poses[0]).loaded is not None
    assert _page(built, poses[1]).loaded is None  # the least recently used went


@pytest.mark.parametrize("damage", ["truncated", "no viewer"])
def test_a_damaged_entry_is_a_miss_and_is_written_again(tmp_path, damage):
    built, result = _run("paper")
    light, pose, norms = _light(built)
    page = _page(built).html(result.time, result.q, result.residual)
    (entry,) = _entries(tmp_path)
    text = entry.read_text(encoding="utf-8")
    if damage == "truncated":
        entry.write_text(text[: len(text) // 2], encoding="utf-8")
    else:
        entry.write_text(text.replace('"viewer_js":"', '"viewer_js":"/nonexistent'), encoding="utf-8")
    again = _page(built)
    assert again.loaded is None
    assert _content(again.html(result.time, result.q, result.residual)) == _content(page)
    assert _page(built).loaded is not None


def test_two_runs_of_a_scenario_write_the_same_replay_and_the_second_loads_no_meshcat(tmp_path):
    """formation-run twice: the first run's replay process loads the scene through meshcat (the command's own
    process imports none); the second finds it in the cache and writes the page itself, asking no replay
    process and importing no meshcat anywhere, byte for byte the first run's replay.html."""
    code = (
        "import sys\n"
        "from formation.viz import replay_worker\n"
        "answer = replay_worker.ReplayWorker.answer\n"
        "def reporting(connection):\n"
        "    reply = answer(connection)\n"
        "    reply['meshcat'] = 'meshcat.geometry' in sys.modules\n"
        "    return reply\n"
        "replay_worker.ReplayWorker.answer = staticmethod(reporting)\n"
        "receive = replay_worker.ReplayWorker.receive\n"
        "def told(self, timeout=600.0):\n"
        "    reply = receive(self, timeout)\n"
        "    print('replay-process-meshcat', reply.get('meshcat'))\n"
        "    return reply\n"
        "replay_worker.ReplayWorker.receive = told\n"
        "from formation.cli import main\n"
        "code = main(sys.argv[1:])\n"
        "print('this-process-meshcat', 'meshcat.geometry' in sys.modules)\n"
        "sys.exit(code)\n"
    )
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        proc = subprocess.run(
            [sys.executable, "-c", code, str(ROOT / "scenarios" / "paper.yaml"), "--no-viz", "--quiet", "--duration", "0.3",
             "--no-figures", "--out", str(out)],
            capture_output=True, text=True, timeout=180,
            env={**__import__("os").environ, "FORMATION_CACHE_DIR": str(tmp_path / "cache")},
        )
        assert proc.returncode == 0, proc.stderr
        outs.append((out, proc.stdout.split()))
    assert outs[0][1] == ["replay-process-meshcat", "True", "this-process-meshcat", "False"]
    assert outs[1][1] == ["this-process-meshcat", "False"]
    assert (outs[0][0] / "replay.html").read_bytes() == (outs[1][0] / "replay.html").read_bytes()
    assert np.array_equal(np.load(outs[0][0] / "result.npz")["time"], np.load(outs[1][0] / "result.npz")["time"])
