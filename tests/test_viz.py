"""The meshcat view without a browser: server sockets, scene loading, meshes, stream pacing, replays, CLI.

The browser itself is exercised in ``test_browser.py``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from formation.example_robots import example_robot_package_dirs, example_robot_urdf
from formation.robot import Robot
from formation.scenario import build, load_scenario
from formation.simulation import simulate
from sockets import listening_sockets, port_is_listening

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.yaml"
COMMAND = [sys.executable, "-m", "formation.cli"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


@pytest.fixture(scope="module")
def paper_built():
    return build(load_scenario(PAPER).with_duration(1.0))


@pytest.fixture(scope="module")
def paper_scene(paper_built):
    from formation.viz.scene import FormationScene

    return FormationScene.from_built(paper_built)


# -- the server -----------------------------------------------------------------------


def test_server_listens_on_127_0_0_1_only():
    """meshcat's own server listens on every interface; ours binds its web and zmq sockets to 127.0.0.1."""
    from formation.viz.window import ZmqWindow
    from formation.viz.server import MeshcatServer

    with MeshcatServer() as server:
        sockets = listening_sockets(server.pid)
        web_port = int(server.web_url.rsplit(":", 1)[1].split("/")[0])
        zmq_port = int(server.zmq_url.rsplit(":", 1)[1])
        assert sorted(port for _, port in sockets) == sorted([web_port, zmq_port])
        assert {ip for ip, _ in sockets} == {"127.0.0.1"}, sockets
        assert server.web_url.startswith("http://127.0.0.1:")
        window = ZmqWindow(server.zmq_url, server.web_url)
        assert window.clients() == 0
        window.close()
    assert server.process.poll() is not None  # stopped
    assert not port_is_listening(web_port)


def test_server_stops_when_its_parent_dies(tmp_path):
    """The server watches its stdin: a parent killed with SIGKILL leaves no server behind."""
    code = (
        "from formation.viz.server import MeshcatServer; import sys, time; s = MeshcatServer(); "
        "print(s.pid, flush=True); time.sleep(60)"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        pid = int(parent.stdout.readline())
        assert psutil.pid_exists(pid)
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
            time.sleep(0.1)
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    finally:
        if parent.poll() is None:
            parent.kill()


def test_offline_export_is_meshcat_static_html(paper_scene, paper_built):
    """The same commands give the same replay whether recorded here or asked of a live server (static_html)."""
    from formation.viz.scene import SceneView
    from formation.viz.window import RecordingWindow, ZmqWindow, visualizer
    from formation.viz.server import MeshcatServer

    q0 = {name: state.q for name, state in paper_built.initial.items()}
    offline = RecordingWindow()
    SceneView(paper_scene, visualizer(offline)).load(q0)
    with MeshcatServer() as server:
        window = ZmqWindow(server.zmq_url, server.web_url)
        vis = visualizer(window)
        SceneView(paper_scene, vis).load(q0)
        live_html = vis.static_html()
        window.close()
    offline_html = offline.get_scene()
    template, commands = normalised(offline_html)
    assert (template, commands) == normalised(live_html)
    assert len(commands) > 20
    assert "MeshCat.Viewer" in template and len(template) > 500_000  # three.js and meshcat inlined


def normalised(html: str) -> tuple[str, list[str]]:
    """The page without its embedded commands, and the commands with meshcat's random UUIDs numbered."""
    import base64
    import re

    import umsgpack

    pattern = r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)'
    blobs = re.findall(pattern, html)
    template = re.sub(pattern, "fetch()", html)
    def plain(value):  # typed arrays (the floor's vertices) are msgpack extensions: compare their bytes
        return [value.type, value.data.hex()] if isinstance(value, umsgpack.Ext) else repr(value)

    text = json.dumps([umsgpack.unpackb(base64.b64decode(b)) for b in blobs], default=plain)
    numbers: dict[str, str] = {}
    text = re.sub(
        r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}",
        lambda m: numbers.setdefault(m.group(0), f"uuid{len(numbers)}"),
        text,
    )
    return template, json.loads(text)


# -- what is drawn --------------------------------------------------------------------


def test_scene_has_every_robot_under_its_own_node(paper_scene, paper_built):
    from formation.viz.scene import SceneView
    from formation.viz.window import RecordingWindow, visualizer

    window = RecordingWindow()
    view = SceneView(paper_scene, visualizer(window))
    assert view.load() == []
    robots = window.tree["meshcat"]["formation"]["robots"]
    assert sorted(robots) == ["1", "2", "3", "4", "5"]
    for k, name in enumerate(sorted(robots)):
        node = robots[name]
        assert sorted(node["visuals"]) == ["base_link_0", "link1_0", "link2_0"]
        assert all(node["visuals"][g].object is not None for g in node["visuals"])
        import umsgpack

        base = np.array(umsgpack.unpackb(node.transform)["matrix"]).reshape(4, 4).T
        np.testing.assert_allclose(base[:3, 3], [0.0, 0.5 * k, 0.0])
    edges = window.tree["meshcat"]["formation"]["edges"]
    assert sorted(edges) == ["1-2", "1-3", "2-4", "2-5"]


def test_edge_colour_follows_the_residual():
    from formation.viz.scene import residual_colour

    green, yellow, red = residual_colour(1e-4, 1e-2), residual_colour(1e-1, 1e-2), residual_colour(10.0, 1e-2)
    assert green[1] > green[0] and red[0] > red[1] and yellow[0] > 0.8 and yellow[1] > 0.7
    assert residual_colour(math.inf, 1e-2) == red


def test_package_meshes_of_example_robot_data_resolve():
    """double_pendulum.urdf's meshes are package://example-robot-data/... URIs."""
    from formation.viz.scene import FormationScene, SceneView, load_robot_visual
    from formation.viz.window import RecordingWindow, visualizer

    urdf = example_robot_urdf("double_pendulum_description/urdf/double_pendulum.urdf")
    assert "package://" in urdf.read_text()
    robot = Robot.from_urdf("pendulum", urdf, package_dirs=example_robot_package_dirs())
    visual = load_robot_visual(robot)
    assert visual.note == ""
    paths = [g.meshPath for g in visual.geometry.geometryObjects]
    assert paths and all(Path(p).is_file() and p.endswith(".stl") for p in paths)
    window = RecordingWindow()
    messages = SceneView(FormationScene([visual], []), visualizer(window)).load()
    assert messages == []
    import umsgpack

    node = window.tree["meshcat"]["formation"]["robots"]["pendulum"]["visuals"]["link1_0"]
    geometry = umsgpack.unpackb(node.object)["object"]["geometries"][0]
    assert geometry["type"].startswith("_meshfile") and geometry["format"] == "stl" and len(geometry["data"].data) > 1000


def broken_mesh_urdf(tmp_path: Path) -> Path:
    text = (ROOT / "robots" / "planar_2dof.urdf").read_text()
    text = text.replace(
        '<geometry><box size="0.40 0.05 0.05"/></geometry>\n      <material name="blue"/>',
        '<geometry><mesh filename="package://no_such_package/meshes/link1.stl"/></geometry>\n      <material name="blue"/>',
        1,
    )
    assert "no_such_package" in text
    path = tmp_path / "broken_mesh.urdf"
    path.write_text(text)
    return path


def test_missing_mesh_gives_a_worded_fallback(tmp_path):
    from formation.viz.scene import FormationScene, SceneView, load_robot_visual
    from formation.viz.window import RecordingWindow, visualizer

    robot = Robot.from_urdf("arm", broken_mesh_urdf(tmp_path))
    visual = load_robot_visual(robot)
    assert "package://no_such_package/meshes/link1.stl" in visual.note
    assert "drawing primitive shapes" in visual.note and "arm" in visual.note
    names = [g.name for g in visual.geometry.geometryObjects]
    assert "fallback_joint_1" in names and any(n.startswith("fallback_link") for n in names)
    window = RecordingWindow()
    messages = SceneView(FormationScene([visual], []), visualizer(window)).load()
    assert messages == [visual.note]
    assert window.tree["meshcat"]["formation"]["robots"]["arm"]["visuals"]["fallback_joint_1"].object is not None


def test_a_run_with_a_missing_mesh_completes_with_a_note(tmp_path):
    doc = (ROOT / "scenarios" / "paper.yaml").read_text().replace("../robots/planar_2dof.urdf", str(broken_mesh_urdf(tmp_path)))
    scenario = tmp_path / "broken.yaml"
    scenario.write_text(doc)
    out = tmp_path / "out"
    proc = subprocess.run(
        COMMAND + [str(scenario), "--duration", "0.2", "--out", str(out), "--no-figures"],
        capture_output=True, text=True, timeout=120, env=ENV,
    )
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "no_such_package" in proc.stderr and "drawing primitive shapes" in proc.stderr
    assert (out / "replay.html").stat().st_size > 100_000


# -- the stream -----------------------------------------------------------------------


class SlowView:
    """Stands in for SceneView (thread sender): records what is shown, optionally slowly."""

    def __init__(self, scene, delay: float = 0.0) -> None:
        from formation.viz.scene import Poser

        self.scene = scene
        self.poser = Poser(scene)
        self.delay = delay
        self.shown: list[tuple[float, object]] = []

    def norms(self, qs):
        return [0.0] * len(self.scene.edges)

    def show(self, pose) -> None:
        if self.delay:
            time.sleep(self.delay)
        self.shown.append((time.monotonic(), pose))


class BlockedView(SlowView):
    """A viewer whose first frame never finishes showing until the test releases it."""

    def __init__(self, scene) -> None:
        super().__init__(scene)
        self.release = threading.Event()
        self.entered = threading.Event()

    def show(self, pose) -> None:
        self.entered.set()
        self.release.wait()
        super().show(pose)


def test_stream_never_blocks_the_simulation(paper_scene, paper_built):
    """A viewer stuck in its first frame: the run still completes, and the frames it cannot take are dropped.

    Were the observer ever to wait for the viewer, the run could not complete while the viewer
    is stuck: completing at all is the proof, with no clock involved.
    """
    from formation.viz.stream import MeshcatStream

    view = BlockedView(paper_scene)
    stream = MeshcatStream(view, speed=math.inf, capacity=8)
    assert not stream.process
    try:
        result = simulate(paper_built.controller, paper_built.settings, paper_built.initial, observers=[stream])
        assert result.completed
        assert view.shown == []  # the viewer is still stuck in its first frame
        stats = stream._pacer.stats  # the sender thread's live counts
        assert stats.queued + stats.dropped == 31  # 1 s at 30 frames per simulated second
        assert stats.dropped >= 31 - 8 - 1  # beyond the hand-over's 8 rows (and the one being shown): dropped
    finally:
        view.release.set()
    stats = stream.finish(wait=False)
    assert stats.sent <= 2 and stats.dropped + stats.skipped + stats.discarded > 0


class VirtualPacer:
    """The stream's pacer on a virtual clock: its sleeps advance the clock, a show may cost time."""

    def __init__(self, *, speed: float, cost: float = 0.0, max_rate: float = 60.0) -> None:
        from formation.viz.stream import _Pacer

        self.now = 0.0
        self.cost = cost
        self.shown: list[tuple[float, float]] = []  # (clock when shown, simulated t)
        pacer = _Pacer(self._show, speed=speed, max_rate=max_rate, capacity=1000, clock=lambda: self.now)
        pacer._sleep = self._sleep
        self.pacer = pacer

    def _sleep(self, seconds: float) -> None:
        self.now += seconds

    def _show(self, row) -> None:
        self.shown.append((self.now, float(row[0])))
        self.now += self.cost

    def play(self, times) -> None:
        for t in times:
            self.pacer.put(np.array([t, 0.0]))
        self.pacer.close(wait=True)
        self.pacer.run()


def test_stream_is_paced_to_speed_times_real_time():
    # 1 s of motion at 30 frames per simulated second, played at 1.5x on a virtual clock: each frame
    # is shown exactly when due (t / 1.5 after the first), none is skipped.
    times = np.arange(31) / 30.0
    player = VirtualPacer(speed=1.5)
    player.play(times)
    shown = np.array(player.shown)
    np.testing.assert_array_equal(shown[:, 1], times)
    np.testing.assert_allclose(shown[:, 0], times / 1.5, rtol=0, atol=1e-12)
    assert player.pacer.stats.sent == 31 and player.pacer.stats.skipped == 0


def test_a_slow_viewer_skips_to_the_newest_due_frame_and_is_never_early():
    # Each show costs 0.1 s while frames fall due every 1/30 s: the pacer skips stale frames, never
    # shows one before it is due, never falls more than one show behind, and ends on the last frame.
    times = np.arange(31) / 30.0
    player = VirtualPacer(speed=1.0, cost=0.1)
    player.play(times)
    shown = np.array(player.shown)
    stats = player.pacer.stats
    assert stats.sent + stats.skipped == 31 and stats.skipped > 0
    assert np.all(shown[:, 0] >= shown[:, 1] - 1e-12)  # never early
    assert np.all(shown[:, 0] - shown[:, 1] <= 0.1 + 1 / 30 + 1e-12)  # at most one show behind its frame
    assert shown[-1, 1] == times[-1]


def test_stream_plays_at_speed_in_real_time_never_faster(paper_scene, paper_built):
    """The same through MeshcatStream's thread on the wall clock: what load can change, it may only delay."""
    from formation.viz.stream import MeshcatStream

    view = SlowView(paper_scene)
    stream = MeshcatStream(view, speed=1.5)
    states = dict(paper_built.initial)
    for k in range(1001):  # 1 s simulated at 1 ms, offered as fast as possible
        stream(k, k * 1e-3, states, {})
    stats = stream.finish(wait=True)
    assert stats.queued == 31 and stats.sent + stats.skipped == 31
    assert view.shown[-1][0] - view.shown[0][0] >= 1.0 / 1.5 - 1e-3  # the last frame is never early


def test_stream_to_a_live_server_sends_from_its_own_process(paper_scene, paper_built):
    """With a server, posing and sending happen in a sender process: the observer only writes a row."""

    from formation.viz.live import LiveView

    live = LiveView(speed=math.inf)
    stream = live.attach(paper_scene, {name: state.q for name, state in paper_built.initial.items()})
    assert stream.process
    stopped = []

    def stop_the_sender_after_its_first_row(k, t, states, torques):
        stream(k, t, states, torques)
        if not stopped and stream._proc is not None:
            # The sender process is frozen (SIGSTOP) for the rest of the run: were the observer to
            # wait for it, the run could not complete. Completing is the proof, with no clock.
            os.kill(stream._proc.pid, signal.SIGSTOP)
            stopped.append(stream._proc.pid)

    try:
        result = simulate(paper_built.controller, paper_built.settings, paper_built.initial,
                          observers=[stop_the_sender_after_its_first_row])
        assert result.completed and stopped
        sender = psutil.Process(stream._proc.pid)
        assert "formation.viz.stream" in " ".join(sender.cmdline())
        os.kill(stream._proc.pid, signal.SIGCONT)
        stats = live.finish(wait=True)
        assert stats.error == "" and stats.sent >= 1 and stats.queued == 31, stats
        # The server holds the final pose: robot 1's forearm where the last recorded q puts it.
        html = live.window.get_scene()
        _, commands = normalised(html)
        moved = [c for c in commands if c.get("type") == "set_transform" and c["path"].endswith("/robots/1/visuals/link2_0")]
        assert moved
        from formation.viz.scene import Poser

        expected = Poser(paper_scene).pose([result.q[n][-1] for n in Poser(paper_scene).names]).nodes
        matrix = {p: m for p, m, _ in expected}["formation/robots/1/visuals/link2_0"]
        np.testing.assert_allclose(np.array(moved[-1]["matrix"]).reshape(4, 4).T, matrix, atol=1e-12)
    finally:
        for pid in stopped:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        live.close()
    assert stream._proc.poll() is not None


def test_poser_matches_pinocchio_geometry_placements(paper_scene):
    import pinocchio as pin

    from formation.viz.scene import Poser

    poser = Poser(paper_scene)
    rng = np.random.default_rng(3)
    qs = [rng.uniform(-2, 2, r.model.nq) for r in paper_scene.robots]
    pose = poser.pose(qs)
    expected = []
    for r, q in zip(paper_scene.robots, qs):
        data, gdata = r.model.createData(), pin.GeometryData(r.geometry)
        pin.forwardKinematics(r.model, data, q)
        pin.updateGeometryPlacements(r.model, data, r.geometry, gdata)
        expected += [m.homogeneous for m in gdata.oMg]
    for (_, matrix, _), want in zip(pose.nodes, expected):
        np.testing.assert_allclose(matrix, want, atol=1e-12)


def test_packed_commands_are_meshcat_s_bytes():
    import umsgpack
    from meshcat.commands import SetTransform
    from meshcat.path import Path as MeshcatPath

    from formation.viz.scene import pack_set_transform

    rng = np.random.default_rng(0)
    for path in ("/meshcat/formation/robots/1/visuals/link1_0", "/meshcat/" + "x" * 40, "/meshcat/" + "y" * 300):
        matrix = rng.normal(size=(4, 4))
        lowered = SetTransform(matrix, MeshcatPath(tuple(path.strip("/").split("/")))).lower()
        assert pack_set_transform(path, matrix) == umsgpack.packb(lowered)


def test_stream_survives_a_dead_server(paper_scene, paper_built):
    from formation.viz.live import LiveView

    live = LiveView(timeout=0.5)
    live.start()
    stream = live.attach(paper_scene)
    live.server.process.kill()
    live.server.process.wait()
    result = simulate(paper_built.controller, paper_built.settings, paper_built.initial, observers=[stream])
    stats = live.finish(wait=True)
    live.close()
    assert result.completed
    assert "did not answer" in stats.error


# -- replays --------------------------------------------------------------------------


def test_replay_animates_every_geometry_and_edge(paper_scene, paper_built):
    import umsgpack

    from formation.viz.replay import replay_html

    result = simulate(paper_built.controller, paper_built.settings, paper_built.initial)
    html = replay_html(paper_scene, result, title="paper")
    assert "<title>paper</title>" in html
    assert "http://" not in html.split("<script>")[0] and "src=" not in html.split("</script>")[-1]
    from formation.viz.scene import SceneView
    from formation.viz.window import RecordingWindow, visualizer

    window = RecordingWindow()
    view = SceneView(paper_scene, visualizer(window))
    view.load()
    animation, frames = view.animation(result.time, result.q, result.residual, fps=30)
    assert frames == 31
    paths = {str(path.lower()) for path in animation.clips}
    assert "/meshcat/formation/robots/3/visuals/link2_0" in paths
    assert "/meshcat/formation/edges/1-2" in paths
    lowered = umsgpack.unpackb(umsgpack.packb(animation.lower()))
    assert len(lowered) == len(animation.clips)


def test_scene_json_rebuilds_the_scene(paper_scene, tmp_path):
    from formation.viz.replay import load_run_scene

    paper_scene.save(tmp_path / "scene.json")
    again = load_run_scene(tmp_path)
    assert [r.name for r in again.robots] == [r.name for r in paper_scene.robots]
    assert [(e.name, e.frame_i, e.frame_j) for e in again.edges] == [(e.name, e.frame_i, e.frame_j) for e in paper_scene.edges]
    for a, b in zip(again.robots, paper_scene.robots):
        np.testing.assert_allclose(a.base.homogeneous, b.base.homogeneous)
        assert a.geometry.ngeoms == b.geometry.ngeoms


def test_scene_json_keeps_locked_joints_and_task_frames(tmp_path):
    from formation.viz.scene import FormationScene

    built = build(load_scenario(ROOT / "scenarios" / "ur5_pandas.yaml"))
    scene = FormationScene.from_built(built)
    assert scene.notes == []
    data = scene.to_json()
    panda = next(r for r in data["robots"] if r["name"] == "panda_a")
    assert panda["locked_joints"] == {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}
    assert {(e["frame_i"], e["frame_j"]) for e in data["edges"]} == {("panda_hand_tcp", "tool0")}
    again = FormationScene.from_json(json.loads(json.dumps(data)))
    assert [r.model.nq for r in again.robots] == [r.model.nq for r in scene.robots]


# -- the CLI --------------------------------------------------------------------------


def test_default_run_serves_the_viewer_headless_and_exits(tmp_path):
    """No browser, no display: the default (live view on) prints the URL, does not wait, exits 0."""
    out = tmp_path / "out"
    env = {k: v for k, v in ENV.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "BROWSER")}
    proc = subprocess.run(
        COMMAND + [str(PAPER), "--duration", "0.5", "--out", str(out), "--no-figures"],
        capture_output=True, text=True, timeout=120, env=env,
    )
    assert proc.returncode == 0, proc.stderr
    first = proc.stdout.splitlines()[0]
    assert first.startswith("viewer: http://127.0.0.1:") and first.endswith("/static/")
    port = int(first.rsplit(":", 1)[1].split("/")[0])
    assert not port_is_listening(port)  # the server went with the run
    assert "waiting" not in proc.stderr  # a pipe never waits for a browser (tests/test_terminal.py)
    assert {"replay.html", "scene.json", "result.npz", "summary.json"} <= {p.name for p in out.iterdir()}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["files"]["replay"] == "replay.html"


def test_quiet_and_no_viz_start_no_viewer(tmp_path):
    for flags, name in ((["--quiet"], "quiet"), (["--no-viz"], "noviz")):
        proc = subprocess.run(
            COMMAND + [str(PAPER), "--duration", "0.1", "--out", str(tmp_path / name), "--no-figures", *flags],
            capture_output=True, text=True, timeout=120, env=ENV,
        )
        assert proc.returncode == 0, proc.stderr
        assert "viewer:" not in proc.stdout
        assert (tmp_path / name / "replay.html").is_file()


def test_bad_speed_is_bad_input(tmp_path):
    for speed in ("0", "-1", "fast"):
        proc = subprocess.run(
            COMMAND + [str(PAPER), "--speed", speed, "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=60
        )
        assert proc.returncode == 2 and "--speed" in proc.stderr, proc.stderr


def test_sigint_with_the_viewer_on_keeps_partial_results(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        COMMAND + [str(PAPER), "--out", str(out), "--progress", "always", "--no-figures", "--duration", "600"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
    )
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("viewer: http://127.0.0.1:"), url
        port = int(url.rsplit(":", 1)[1].split("/")[0])
        line = ""
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            if line.startswith("progress") or not line:
                break
        assert line.startswith("progress"), line
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
    assert (out / "replay.html").is_file()
    assert not port_is_listening(port)


def test_replay_command_rejects_a_directory_without_a_run(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "formation.viz.replay", str(tmp_path)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert "not a saved run" in proc.stderr and "Traceback" not in proc.stderr


def test_import_of_the_viewer_modules_is_lazy():
    code = (
        "import sys, formation.viz, formation.viz.live, formation.viz.replay, formation.viz.stream; "
        "print('meshcat' in sys.modules)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"
