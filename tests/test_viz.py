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
from processes import HELD_AT_FIRST_PROGRESS, SAFETY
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
    from formation.viz.view import SceneView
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
    from formation.viz.view import SceneView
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
    from formation.viz.posing import residual_colour

    green, yellow, red = residual_colour(1e-4, 1e-2), residual_colour(1e-1, 1e-2), residual_colour(10.0, 1e-2)
    assert green[1] > green[0] and red[0] > red[1] and yellow[0] > 0.8 and yellow[1] > 0.7
    assert residual_colour(math.inf, 1e-2) == red


def test_package_meshes_of_example_robot_data_resolve():
    """double_pendulum.urdf's meshes are package://example-robot-data/... URIs."""
    from formation.viz.scene import FormationScene
    from formation.viz.view import SceneView
    from formation.viz.visuals import load_robot_visual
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
    from formation.viz.scene import FormationScene
    from formation.viz.view import SceneView
    from formation.viz.visuals import load_robot_visual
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
        from formation.viz.posing import Poser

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
        # Beyond the hand-over's 8 rows and the one being shown, every frame was dropped or skipped as stale.
        assert stats.dropped + stats.skipped >= 31 - 8 - 1, stats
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
        if not stopped and stream.sender_pid is not None:
            # The sender process is frozen (SIGSTOP) for the rest of the run: were the observer to
            # wait for it, the run could not complete. Completing is the proof, with no clock.
            os.kill(stream.sender_pid, signal.SIGSTOP)
            stopped.append(stream.sender_pid)

    try:
        result = simulate(paper_built.controller, paper_built.settings, paper_built.initial,
                          observers=[stop_the_sender_after_its_first_row])
        assert result.completed and stopped
        sender = psutil.Process(stream.sender_pid)
        assert sender.pid != os.getpid() and sender.ppid() == os.getpid()  # a process of its own, this one's child
        os.kill(stream.sender_pid, signal.SIGCONT)
        stats = live.finish(wait=True)
        assert stats.error == "" and stats.sent >= 1 and stats.queued == 31, stats
        # The server holds the final pose: robot 1's forearm where the last recorded q puts it.
        html = live.window.get_scene()
        _, commands = normalised(html)
        moved = [c for c in commands if c.get("type") == "set_transform" and c["path"].endswith("/robots/1/visuals/link2_0")]
        assert moved
        from formation.viz.posing import Poser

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
    assert not stream.running


def test_a_stop_signal_never_cuts_a_row_s_hand_over_in_two(paper_scene, paper_built):
    """A signal that comes while the observer hands a row over is raised once the row is handed over.

    Python raises a handler's exception at the next bytecode, inside ``multiprocessing.Queue.put``
    too, whose lost wake-up then kept the stream's stop message from its sender (a run that never
    exited after Ctrl-C). Here the signal comes from inside the hand-over itself.
    """
    from formation.signals import Interrupted, stop_on_signals
    from formation.viz.stream import MeshcatStream

    stream = MeshcatStream(SlowView(paper_scene), speed=math.inf).start()
    put = stream._pacer.put

    def put_with_a_signal_inside(row) -> None:
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(1000):  # (where an undeferred signal is raised)
            pass
        put(row)

    stream._pacer.put = put_with_a_signal_inside
    try:
        with stop_on_signals(), pytest.raises(Interrupted):
            stream(0, 0.0, paper_built.initial, None)
        assert stream._pacer.stats.queued == 1  # the row went in whole, then the signal was raised
    finally:
        stats = stream.finish(wait=False)
    assert stats.queued == 1 and not stream.running


def test_finishing_without_waiting_never_waits_for_a_sender_that_does_not_answer(paper_scene, paper_built, monkeypatch):
    """An interrupted run finishes its stream without waiting: a sender that cannot take the stop message
    (frozen here by SIGSTOP) is killed after STOP_LIMIT s instead of being waited for."""
    import formation.viz.stream as stream_module
    from formation.viz.live import LiveView

    monkeypatch.setattr(stream_module, "STOP_LIMIT", 0.5)
    live = LiveView(speed=1.0)
    stream = live.attach(paper_scene, {name: state.q for name, state in paper_built.initial.items()})
    assert stream.process
    try:
        simulate(paper_built.controller, paper_built.settings, paper_built.initial, observers=[stream])
        os.kill(stream.sender_pid, signal.SIGSTOP)
        stats = live.finish(wait=False)
        assert not stream.running
        assert stats.queued == 31 and "exited with -9" in stats.error, stats  # killed (SIGKILL), not waited for
    finally:
        live.close()


def test_poser_matches_pinocchio_geometry_placements(paper_scene):
    import pinocchio as pin

    from formation.viz.posing import Poser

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

    from formation.viz.window import pack_set_transform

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
    from formation.viz.view import SceneView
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
    # A real process with its live view, a real SIGINT from outside once the loop runs (the event: its first
    # progress line, at which the run is held until the signal: tests/processes.py); the limits bound a hang only.
    out = tmp_path / "out"
    proc = subprocess.Popen(
        HELD_AT_FIRST_PROGRESS + [str(PAPER), "--out", str(out), "--progress", "always", "--no-figures", "--duration", "600"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
    )
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("viewer: http://127.0.0.1:"), url
        port = int(url.rsplit(":", 1)[1].split("/")[0])
        line = "x"
        while line and not line.startswith("progress"):  # (EOF: the process ended first)
            line = proc.stderr.readline()
        assert line.startswith("progress"), line
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=SAFETY)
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


# -- framing: the camera and the floor (formation/viz/framing.py) -----------------------------


def threejs_ndc(camera_position, target, points, *, fov_deg=75.0, aspect=1.0, near=0.01, far=100.0):
    """Normalised device coordinates (N, 3) of world points (N, 3), as three.js computes them.

    An independent re-derivation of what the browser does: ``Object3D.lookAt`` with ``up = +z``
    (the camera's y-up frame seen in meshcat's z-up world) and ``Matrix4.makePerspective``.
    """
    forward = np.asarray(target, float) - np.asarray(camera_position, float)
    z_axis = -forward / np.linalg.norm(forward)  # three.js cameras look down their -z
    x_axis = np.cross([0.0, 0.0, 1.0], z_axis)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    world = np.eye(4)
    world[:3, 0], world[:3, 1], world[:3, 2], world[:3, 3] = x_axis, y_axis, z_axis, camera_position
    f = 1 / math.tan(math.radians(fov_deg) / 2)
    projection = np.array(
        [[f / aspect, 0, 0, 0], [0, f, 0, 0], [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)], [0, 0, -1, 0]]
    )
    homogeneous = np.c_[np.asarray(points, float), np.ones(len(points))]
    clip = (projection @ np.linalg.inv(world) @ homogeneous.T).T
    assert np.all(clip[:, 3] > near), "a point behind the camera"
    return clip[:, :3] / clip[:, 3:]


BOXES = [
    ([-0.06, -0.06, -0.1], [0.7, 2.06, 0.3]),  # the paper's five arms in a row along y
    ([-0.07, -0.63, -0.05], [1.05, 0.63, 1.11]),  # the UR5 and the two Pandas
    ([0.0, 0.0, 0.0], [3.0, 0.3, 0.25]),  # a long row along x
    ([-0.5, -0.5, -1.5], [0.5, 0.5, 0.0]),  # arms hanging under their bases
]


@pytest.mark.parametrize("low, high", BOXES)
@pytest.mark.parametrize("aspect", [1.0, 1.6])
def test_camera_frames_every_corner_of_the_box_at_the_smallest_distance(low, high, aspect):
    from formation.viz.framing import _corners, place_camera

    fill = 0.9
    placement = place_camera(low, high, aspect=aspect, fill=fill)
    np.testing.assert_allclose(placement.target, (np.array(low) + np.array(high)) / 2, atol=1e-12)
    ndc = threejs_ndc(placement.position, placement.target, _corners(np.array(low), np.array(high)), aspect=aspect)
    # Every corner inside the image, within the fill margin; one touches it: no closer camera would do.
    assert np.max(np.abs(ndc[:, :2])) == pytest.approx(fill, abs=1e-9)
    assert np.all(np.abs(ndc[:, 2]) < 1)  # between the near and far planes
    nearer = placement.target + 0.98 * placement.offset
    assert np.max(np.abs(threejs_ndc(nearer, placement.target, _corners(np.array(low), np.array(high)), aspect=aspect)[:, :2])) > fill


def test_a_flat_box_is_framed_as_at_least_20_cm_thick():
    from formation.viz.framing import MIN_EXTENT, place_camera

    flat = place_camera([0, 0, 0], [1, 2, 0])
    assert flat.distance == pytest.approx(place_camera([0, 0, -MIN_EXTENT / 2], [1, 2, MIN_EXTENT / 2]).distance)


@pytest.mark.parametrize("low, high", BOXES[:3])
def test_camera_looks_down_square_to_the_long_side_from_the_front_right(low, high):
    from formation.viz.framing import place_camera

    placement = place_camera(low, high)
    offset = placement.offset
    elevation = math.degrees(math.asin(offset[2] / placement.distance))
    assert elevation == pytest.approx(30.0, abs=1e-9)
    assert offset[0] > 0 and offset[1] < 0  # front right: +x, -y
    extent = np.array(high) - np.array(low)
    azimuth = math.degrees(math.atan2(offset[1], offset[0]))
    # 30 degrees off the normal of the longer horizontal side: -60 (long in x) or -30 (long in y).
    assert azimuth == pytest.approx(-60.0 if extent[0] >= extent[1] else -30.0, abs=1e-9)


def test_camera_rises_above_a_floor_the_box_hangs_under():
    from formation.viz.framing import place_camera

    low, high = BOXES[3]
    placement = place_camera(low, high, floor_z=0.0)
    assert placement.position[2] >= 0.2 * placement.distance
    assert place_camera(low, high).position[2] < 0.2 * placement.distance  # 30 degrees would not have been enough


def test_camera_refuses_a_non_box():
    from formation.viz.framing import place_camera

    with pytest.raises(ValueError, match="not a box"):
        place_camera([0, 0, 1], [1, 1, 0])
    with pytest.raises(ValueError, match="not a box"):
        place_camera([0, 0, 0], [1, math.nan, 1])


def test_threejs_frame_is_meshcat_s_scene_rotation():
    """meshcat rotates its scene by -90 degrees about x (z up); the camera's parent undoes it."""
    from formation.viz.framing import to_threejs

    rx = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=float)  # rotation by -pi/2 about x
    for v in ([1.0, 2.0, 3.0], [0.0, -1.0, 0.5]):
        np.testing.assert_allclose(to_threejs(v), rx @ np.array(v))
    assert to_threejs([0, 0, 1]) == [0, 1, 0]  # z up is three.js's y up


def test_grid_spacing_is_round():
    from formation.viz.framing import grid_spacing

    assert [grid_spacing(e) for e in (2.12, 1.2, 0.3, 12.0, 5.0)] == pytest.approx([0.2, 0.1, 0.025, 1.0, 0.5])


@pytest.mark.parametrize("low, high", BOXES)
def test_floor_is_flat_covers_the_footprint_in_one_cell_segments(low, high):
    from formation.viz.framing import floor_grid

    ends, corners, step = floor_grid(low, high, -0.25)
    assert np.all(ends[:, 2] == -0.25) and np.all(corners[:, 2] == -0.25)
    a, b = ends[0::2], ends[1::2]
    np.testing.assert_allclose(np.linalg.norm(b - a, axis=1), step, rtol=1e-12)
    # Lines on round multiples of the cell, reaching half a cell to a cell and a half past the footprint.
    np.testing.assert_allclose(np.round(ends[:, :2] / step), ends[:, :2] / step, atol=1e-9)
    below, above = np.array(low[:2]) - corners[0, :2], corners[2, :2] - np.array(high[:2])
    assert np.all(below >= 0.5 * step - 1e-12) and np.all(below <= 1.5 * step + 1e-12), below
    assert np.all(above >= 0.5 * step - 1e-12) and np.all(above <= 1.5 * step + 1e-12), above


@pytest.fixture(scope="module")
def ur5_pandas_view():
    from formation.viz.scene import FormationScene
    from formation.viz.view import SceneView
    from formation.viz.window import RecordingWindow, visualizer

    built = build(load_scenario(ROOT / "scenarios" / "ur5_pandas.yaml"))
    window = RecordingWindow()
    view = SceneView(FormationScene.from_built(built), visualizer(window))
    q0 = {name: state.q for name, state in built.initial.items()}
    view.load(q0)
    return view, window, q0


def test_scene_frames_the_whole_team_and_lays_the_floor_under_the_bases(ur5_pandas_view):
    """ur5_pandas: the box holds all three robots' geometry at q0; floor, camera and shift as sent to meshcat."""
    import pinocchio as pin
    import umsgpack

    from formation.viz.framing import to_threejs
    from formation.viz.visuals import local_corners as _local_corners

    view, window, q0 = ur5_pandas_view
    low, high = view.bounds(q0)
    for visual in view.scene.robots:  # every vertex bound of every link, placed by Pinocchio's own geometry placements
        data, gdata = visual.model.createData(), pin.GeometryData(visual.geometry)
        pin.updateGeometryPlacements(visual.model, data, visual.geometry, gdata, q0[visual.name])
        for g, placement in zip(visual.geometry.geometryObjects, gdata.oMg):
            world = visual.base * placement
            corners = (world.rotation @ _local_corners(g).T).T + world.translation
            assert np.all(corners >= low - 1e-9) and np.all(corners <= high + 1e-9), (visual.name, g.name)
    assert low[0] < 0 < 0.9 < high[0] and low[1] < -0.5 and high[1] > 0.5  # the UR5 at 0, the Pandas at x 0.9, y ±0.5
    # The floor: the bottom of the lowest base (the UR5's base mesh reaches 3 mm under its base frame).
    assert view.floor_z == pytest.approx(-0.003, abs=5e-4)
    assert view.floor_z <= min(r.base.translation[2] for r in view.scene.robots)
    tree = window.tree
    floor = tree["Grid"].object
    assert floor is not None and b"LineSegments" in floor
    shift = np.array(umsgpack.unpackb(tree["Grid"].transform)["matrix"]).reshape(4, 4).T
    np.testing.assert_allclose(shift[:3, 3], -view.centre)
    formation = np.array(umsgpack.unpackb(tree["meshcat"]["formation"].transform)["matrix"]).reshape(4, 4).T
    np.testing.assert_allclose(formation, shift)
    camera = [umsgpack.unpackb(p) for p in tree["Cameras"]["default"]["rotated"]["<object>"].properties]
    assert [c["property"] for c in camera] == ["position"]
    np.testing.assert_allclose(camera[0]["value"], to_threejs(view.placement.offset))
    assert view.placement.position[2] > view.floor_z + 0.5  # well above the floor, looking down on it


def test_a_study_histogram_across_decades_has_plain_log_labels_and_is_drawn_once(tmp_path, monkeypatch):
    """A histogram of values over decades is on a log x axis with matplotlib's labels as plain text (no mathtext),
    and the figure is drawn once: its margins are laid out by measuring its labels, not by drawing it first."""
    import matplotlib.figure
    import pandas as pd

    from formation.study.figures import draw_figures
    from formation.study.spec import FigureSpec

    values = 10.0 ** np.random.default_rng(3).uniform(-11, -8, 300)
    frame = pd.DataFrame({"status": ["completed"] * 300, "e": values})
    draws, drawn = [], matplotlib.figure.Figure.draw
    monkeypatch.setattr(matplotlib.figure.Figure, "draw", lambda self, renderer: draws.append(self) or drawn(self, renderer))
    seen = {}
    original_save = __import__("formation.viz.figures", fromlist=["save"]).save

    def save(figure, path, **options):
        seen["axes"] = figure.axes[0]
        return original_save(figure, path, **options)

    monkeypatch.setattr("formation.viz.figures.save", save)
    (path,), _ = draw_figures(frame, [FigureSpec(histogram="e")], tmp_path)
    axis = seen["axes"]
    labels = [label.get_text() for label in axis.get_xticklabels() if label.get_text()]
    assert path.exists() and axis.get_xscale() == "log"
    assert labels and all("$" not in label for label in labels) and "10⁻¹⁰" in labels
    assert len(draws) == 1
    counts = [tick for tick in axis.get_yticks() if axis.get_ylim()[0] <= tick <= axis.get_ylim()[1]]
    assert counts and all(float(tick).is_integer() for tick in counts)  # runs are counted in whole numbers


@pytest.mark.parametrize("kind", ["linear histogram", "log histogram", "log-log lines", "linear lines", "a tick at the right end"])
def test_a_study_figure_keeps_every_label_inside_the_figure(tmp_path, monkeypatch, kind):
    """The study's figures are laid out by measuring their labels (no tight_layout): every tick label, axis
    label and title drawn lies inside the figure, whatever the widths of the numbers at either end."""
    import pandas as pd

    from formation.study.figures import draw_figures
    from formation.study.spec import FigureSpec

    rng = np.random.default_rng(7)
    if kind.endswith("histogram"):
        values = 10.0 ** rng.uniform(-11, -8, 300) if kind.startswith("log") else rng.normal(123456.7, 3000.0, 300)
        frame, spec = pd.DataFrame({"status": ["completed"] * 300, "a.long.metric.name": values}), FigureSpec(histogram="a.long.metric.name")
    else:
        # (the last: matplotlib's 5 % margin puts the x limit, and the tick "0.0020", at the axes' right end)
        x = {"log-log lines": np.linspace(1e-3, 1e-2, 6), "linear lines": np.linspace(4.0, 1600.0, 6)}.get(kind, np.linspace(0.0, 0.002 / 1.05, 6))
        frame = pd.DataFrame({"status": ["completed"] * 6, "simulation.control_period": x, "leader_error.final_window_max": 3e-3 * x ** 1.5})
        spec = FigureSpec(x="simulation.control_period", y="leader_error.final_window_max", loglog=kind.startswith("log"), fit=True)
    seen = {}
    original_save = __import__("formation.viz.figures", fromlist=["save"]).save

    def save(figure, path, **options):
        seen["figure"] = figure
        return original_save(figure, path, **options)

    monkeypatch.setattr("formation.viz.figures.save", save)
    draw_figures(frame, [spec], tmp_path)
    figure = seen["figure"]
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(figure).get_renderer()
    axis = figure.axes[0]
    drawn = figure.get_tightbbox(renderer)  # inches: everything drawn, each axis' drawn tick labels included
    assert axis.get_xlabel() and [t for t in axis.get_xticklabels() if t.get_text()]
    assert drawn.x0 >= 0 and drawn.y0 >= 0 and drawn.x1 <= figure.get_figwidth() and drawn.y1 <= figure.get_figheight(), (kind, drawn)
    # and nothing narrower than it needs: the axes take most of the width
    assert axis.get_position().width > 0.75


def test_a_study_figure_drawn_in_an_empty_figure_made_ahead_is_the_same_file(tmp_path):
    """draw_figures in the empty figures FiguresAhead makes on its thread writes the bytes it writes in figures of
    its own, for a histogram across decades and a log-log fit."""
    import pandas as pd

    from formation.study.figures import FiguresAhead, draw_figures
    from formation.study.spec import FigureSpec

    rng = np.random.default_rng(11)
    x = np.repeat(np.linspace(1e-3, 1e-2, 5), 2)
    frame = pd.DataFrame({"status": ["completed"] * 10, "e": 10.0 ** rng.uniform(-11, -8, 10), "dt": x, "err": 2e-3 * x})
    specs = [FigureSpec(histogram="e"), FigureSpec(x="dt", y="err", loglog=True, fit=True)]
    ahead = FiguresAhead(len(specs))
    assert ahead.take() == []  # (never started: none)
    ahead.start()
    prepared = ahead.take()
    assert len(prepared) == 2
    (tmp_path / "made").mkdir(), (tmp_path / "ahead").mkdir()
    made, _ = draw_figures(frame, specs, tmp_path / "made")
    drawn, _ = draw_figures(frame, specs, tmp_path / "ahead", prepared)
    assert [p.name for p in made] == [p.name for p in drawn]
    for a, b in zip(made, drawn):
        assert a.read_bytes() == b.read_bytes(), a.name
