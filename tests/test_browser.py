"""The viewer in a real browser: headless Chromium driven by Playwright.

One ``formation-run scenarios/paper.yaml --keep-open --wait-for-browser inf``
is watched from start to finish (the tests below run in file order against it).
The run holds until the page is connected (the server's websocket count, an
event, not a guess at how long Chromium takes), and the page records every
command it handles as it handles it (an init script wraps
``viewer.handle_command`` before the page connects). So what the tests check
of the stream is read from that ordered record, however slowly the browser
ran, never from snapshots that race the stream's end:

1. the page's three.js scene has one node per robot with its visual
   geometry, and the poses change while no animation is loaded (the stream,
   not a replay);
2. its sockets listen on 127.0.0.1 only;
3. a screenshot shows every robot (orange forearms found where each robot
   projects on screen), and the same check fails when one robot is hidden;
4. Ctrl-C ends it with exit code 0 and the server goes;
5. its ``replay.html``, opened from ``file://`` with no server, plays and
   makes no network request;
6. ``formation-replay DIR`` shows the saved run live again.

Chromium comes from Debian's ``chromium`` package (``.ci/run`` installs it);
set ``FORMATION_CHROMIUM`` to use another binary. Outside CI the tests skip
when Chromium or Playwright is missing; with ``CI=true`` they fail instead.
Screenshots go to ``$FORMATION_TEST_ARTIFACTS`` (default: pytest's tmp dir).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import psutil
import pytest

from output import CollectedOutput
from sockets import listening_sockets, port_is_listening

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.yaml"
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
IN_CI = os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
]
VIEWPORT = {"width": 1000, "height": 700}
ROBOTS = ["1", "2", "3", "4", "5"]
LIVE_DURATION = 5.0  # s of simulated (and, at --speed 1, streamed) motion

INSTALL_HINT = (
    "the browser tests need Chromium and Playwright's Python package: "
    "`sudo apt-get install -y chromium` (Debian; or set FORMATION_CHROMIUM to a Chromium binary) and "
    "`pip install -e '.[test]'` (playwright); do not run `playwright install`"
)


def chromium_path() -> str | None:
    for candidate in (os.environ.get("FORMATION_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser")):
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return candidate
    return None


@pytest.fixture(scope="module")
def chromium():
    """Playwright and the Chromium binary; skip (outside CI) or fail (in CI) when missing."""
    path = chromium_path()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if path is None or sync_playwright is None:
        missing = "Chromium" if path is None else "playwright"
        message = f"{missing} not found: {INSTALL_HINT}"
        if IN_CI:
            pytest.fail(message + " (CI=true: these tests must run)")
        pytest.skip(message)
    with sync_playwright() as playwright:
        yield playwright, path


def launch(chromium, user_data_dir: Path):
    playwright, path = chromium
    return playwright.chromium.launch_persistent_context(
        str(user_data_dir), executable_path=path, headless=True, args=FLAGS, viewport=VIEWPORT
    )


class Process:
    """A CLI subprocess whose stdout lines are collected by a thread."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV
        )
        self.output = CollectedOutput()
        self.stderr = ""
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.output.add(line)
        self.output.close()

    @property
    def stdout(self) -> list[str]:
        return self.output.lines

    def wait_line(self, prefix: str, timeout: float = 60.0) -> str:
        """The first stdout line (printed so far or to come) that starts with ``prefix``.

        It returns as soon as the line is printed; ``timeout`` only bounds a line that never comes
        (the process ended without it, or hangs).
        """
        line = self.output.first_line(lambda text: text.startswith(prefix), timeout)
        if line is None:
            raise AssertionError(f"no line starting with {prefix!r}; stdout so far: {self.output.text!r}; stderr: {self.finish_stderr()}")
        return line

    def finish_stderr(self) -> str:
        if self.proc.poll() is not None and not self.stderr:
            self.stderr = self.proc.stderr.read()
        return self.stderr

    def interrupt(self, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            code = self.proc.wait(timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        self.finish_stderr()
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def url_port(url: str) -> int:
    return int(url.rsplit(":", 1)[1].split("/")[0])


# The scene as the browser holds it, in the simulation's world frame (meshcat's z-up).
SCENE_JS = """() => {
  const meshcat = viewer.scene_tree.children["meshcat"];
  const formation = meshcat && meshcat.children["formation"];
  if (!formation || !formation.children["robots"]) return null;
  const frame = formation.object;
  frame.updateWorldMatrix(true, true);
  const world = (o) => { const p = o.getWorldPosition(new o.position.constructor()); return frame.worldToLocal(p).toArray(); };
  const robots = {};
  for (const [name, node] of Object.entries(formation.children["robots"].children)) {
    let meshes = 0;
    node.object.traverse((o) => { if (o.isMesh && o.geometry && o.geometry.attributes.position.count > 0) meshes++; });
    const links = {};
    const visuals = node.children["visuals"];
    if (visuals) for (const [g, child] of Object.entries(visuals.children)) links[g] = world(child.object);
    robots[name] = {meshes, visible: node.object.visible, base: world(node.object), links};
  }
  const edges = {};
  const edgeRoot = formation.children["edges"];
  if (edgeRoot) for (const [name, node] of Object.entries(edgeRoot.children)) {
    edges[name] = Object.keys(node.children).filter((c) => node.children[c].object.visible);
  }
  return {robots, edges, actions: viewer.animator.actions.length, playing: viewer.animator.playing,
          connected: viewer.connection !== undefined};
}"""

# Where each robot's forearm (link2) projects in the canvas, in CSS pixels.
PROJECT_JS = """() => {
  const robots = viewer.scene_tree.children["meshcat"].children["formation"].children["robots"].children;
  viewer.render();
  const canvas = viewer.renderer.domElement.getBoundingClientRect();
  const out = {};
  for (const [name, node] of Object.entries(robots)) {
    const o = node.children["visuals"].children["link2_0"].object;
    const p = o.getWorldPosition(new o.position.constructor()).project(viewer.camera);
    out[name] = [canvas.left + (p.x + 1) / 2 * canvas.width, canvas.top + (1 - p.y) / 2 * canvas.height];
  }
  return out;
}"""


# Installed before the page's own scripts: wraps viewer.handle_command as soon as index.html creates
# the viewer (before viewer.connect()), and records, after each set_transform the page handles, the
# leader's forearm position, whether an animation (the replay) is loaded, and how far the five arms
# are from the formation q_i = q_j (each forearm's offset from its base, against the leader's).
RECORD_JS = """(() => {
  const history = [];
  window.__formation_history = history;
  function world(frame, o) { const p = o.getWorldPosition(new o.position.constructor()); return frame.worldToLocal(p).toArray(); }
  function record(viewer, cmd) {
    if (cmd.type !== "set_transform" || !cmd.path.includes("/formation/robots/")) return;
    const m = viewer.scene_tree.children["meshcat"]; const f = m && m.children["formation"];
    const robots = f && f.children["robots"] && f.children["robots"].children;
    if (!robots || !robots["1"] || !robots["1"].children["visuals"]) return;
    f.object.updateWorldMatrix(true, true);
    const offsets = {};
    for (const [name, node] of Object.entries(robots)) {
      const link = node.children["visuals"] && node.children["visuals"].children["link2_0"];
      if (!link) return;
      const tip = world(f.object, link.object), base = world(f.object, node.object);
      offsets[name] = [tip[0] - base[0], tip[1] - base[1], tip[2] - base[2], ...tip];
    }
    const lead = offsets["1"];
    let spread = 0;
    for (const o of Object.values(offsets)) spread = Math.max(spread, Math.hypot(o[0] - lead[0], o[1] - lead[1], o[2] - lead[2]));
    history.push({actions: viewer.animator.actions.length, connected: viewer.connection !== undefined,
                  tip: lead.slice(3), spread});
  }
  let held;
  Object.defineProperty(window, "viewer", {configurable: true, get() { return held; }, set(v) {
    held = v;
    const handle = v.handle_command.bind(v);
    v.handle_command = (cmd) => { handle(cmd); try { record(v, cmd); } catch (e) { history.push({error: String(e)}); } };
  }});
})()"""


# Resolves after the page has rendered a new frame (two animation frames: the viewer's own render
# callback, registered in the previous frame, runs before the second one).
NEXT_FRAME_JS = "() => new Promise((done) => requestAnimationFrame(() => requestAnimationFrame(() => done(true))))"

# The leader's (or any robot's) forearm once it is farther than `min` m from where it was.
MOVED_JS = """([name, from, min]) => {
  const f = viewer.scene_tree.children["meshcat"].children["formation"];
  const o = f.children["robots"].children[name].children["visuals"].children["link2_0"].object;
  f.object.updateWorldMatrix(true, true);
  const p = f.object.worldToLocal(o.getWorldPosition(new o.position.constructor())).toArray();
  return Math.hypot(p[0] - from[0], p[1] - from[1], p[2] - from[2]) > min;
}"""


def rendered(page) -> None:
    """Wait for the page to render what was just changed (an event of the page, not a delay)."""
    page.evaluate(NEXT_FRAME_JS)


def wait_until_moved(page, name: str, timeout: float = 60.0) -> None:
    """Wait until robot ``name``'s forearm has moved more than 1 cm from where it is now."""
    start = page.evaluate(SCENE_JS)["robots"][name]["links"]["link2_0"]
    page.wait_for_function(MOVED_JS, arg=[name, start, 0.01], timeout=timeout * 1000)


def wait_for_robots(page, timeout: float = 30.0) -> dict:
    page.wait_for_function(
        """() => { const m = viewer.scene_tree.children["meshcat"]; const f = m && m.children["formation"];
                  const r = f && f.children["robots"]; if (!r) return false;
                  return Object.values(r.children).filter((n) => { let k = 0; n.object.traverse((o) => { if (o.isMesh) k++; }); return k > 0; }).length >= 5; }""",
        timeout=timeout * 1000,
    )
    return page.evaluate(SCENE_JS)


def orange_pixels(image, centre, half: int = 22) -> int:
    """Pixels of the URDF's orange (0.95, 0.55, 0.15), lit or shaded, in a box around ``centre``."""
    scale = image.width / VIEWPORT["width"]
    cx, cy = int(centre[0] * scale), int(centre[1] * scale)
    data = image.crop((cx - half, cy - half, cx + half, cy + half)).convert("RGB").tobytes()
    pixels = zip(data[0::3], data[1::3], data[2::3])
    return sum(1 for r, g, b in pixels if r > 120 and r > b + 70 and r > g + 25 and g > b)


def robots_seen(png: bytes, projected: dict) -> dict[str, int]:
    from PIL import Image

    image = Image.open(io.BytesIO(png))
    return {name: orange_pixels(image, centre) for name, centre in projected.items()}


def distance(a, b) -> float:
    return sum((x - y) ** 2 for x, y in zip(a, b)) ** 0.5


# -- the live run ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def live(chromium, tmp_path_factory):
    """A browser page watching ``formation-run paper.yaml --keep-open`` from its first frame.

    ``--wait-for-browser inf`` holds the run until the page is connected: the stream cannot
    end before the page is there, however loaded the machine.
    """
    tmp = tmp_path_factory.mktemp("live")
    context = launch(chromium, tmp / "profile")
    out = tmp / "out"
    run = Process(["-m", "formation.cli", str(PAPER), "--duration", str(LIVE_DURATION), "--out", str(out),
                   "--keep-open", "--wait-for-browser", "inf", "--no-figures", "--progress", "never"])
    try:
        url = run.wait_line("viewer: ").split(" ", 1)[1]
        page = context.new_page()
        page.add_init_script(RECORD_JS)
        page.goto(url)
        yield {"run": run, "url": url, "page": page, "out": out, "context": context}
    finally:
        run.kill()
        context.close()


def test_live_page_has_every_robot_and_its_poses_change(live):
    page, run = live["page"], live["run"]
    first = wait_for_robots(page)
    assert first["connected"]
    assert sorted(first["robots"]) == ROBOTS
    for k, name in enumerate(ROBOTS):
        robot = first["robots"][name]
        assert robot["meshes"] == 3, robot  # base, link1, link2 boxes of planar_2dof.urdf
        assert distance(robot["base"], [0.0, 0.5 * k, 0.0]) < 1e-6, robot["base"]
    assert sorted(first["edges"]) == ["1-2", "1-3", "2-4", "2-5"]
    assert all(len(visible) == 1 for visible in first["edges"].values()), first["edges"]

    # The run says when it has been seen through: its replay starts only after the stream is played
    # out to the connected page. Until then the page's record holds the stream alone.
    run.wait_line("viewer: page connected", timeout=120)
    run.wait_line("viewer: " + live["url"] + " replays", timeout=120)
    page.wait_for_function("() => viewer.animator.actions.length > 0", timeout=60000)
    history = page.evaluate("() => window.__formation_history")
    assert not [h for h in history if "error" in h], [h for h in history if "error" in h][:3]
    streamed = [h for h in history if h["actions"] == 0]
    assert streamed and streamed[0] is history[0], "the first poses the page shows are streamed, not replayed"
    assert all(h["connected"] for h in streamed)
    tips = [h["tip"] for h in streamed]
    travel = max(distance(tips[0], tip) for tip in tips)
    assert travel > 0.05, f"the leader's forearm does not move in the streamed poses: {tips[:3]} ... {tips[-3:]}"
    # A frame arrives as one message per node, so poses are shown as they stream; count distinct ones.
    distinct = {tuple(round(x, 4) for x in tip) for tip in tips}
    assert len(distinct) >= 5, f"only {len(distinct)} distinct leader poses were streamed"
    # The five arms keep the formation q_i = q_j once it has converged: each forearm sits at the same
    # place relative to its base. (A record may fall between two nodes of one frame; the minimum over
    # the second half of the stream is a moment when a whole frame was shown.)
    print(f"streamed: {len(streamed)} records, {len(distinct)} distinct leader poses, travel {travel:.3f} m")
    late = [h["spread"] for h in streamed[len(streamed) // 2 :]]
    assert min(late) < 0.01, (min(late), max(late))


def test_live_sockets_listen_on_127_0_0_1_only(live):
    run = live["run"]
    children = psutil.Process(run.proc.pid).children(recursive=True)
    servers = [p for p in children if "formation.viz.server" in " ".join(p.cmdline())]
    assert len(servers) == 1, [p.cmdline() for p in children]
    sockets = listening_sockets(servers[0].pid)
    assert len(sockets) == 2 and url_port(live["url"]) in {port for _, port in sockets}, sockets
    assert {ip for ip, _ in sockets} == {"127.0.0.1"}, sockets
    assert listening_sockets(run.proc.pid) == []  # the run itself listens on nothing


def test_screenshot_shows_every_robot(live, artifacts):
    run, page = live["run"], live["page"]
    # After the stream, --keep-open replays the run; pause it so that the screenshot holds still.
    run.wait_line("viewer: " + live["url"] + " replays", timeout=60)
    page.wait_for_function("() => viewer.animator.actions.length > 0", timeout=10000)
    page.evaluate("() => { viewer.animator.pause(); viewer.animator.seek(0.8); viewer.set_dirty(); }")
    rendered(page)
    projected = page.evaluate(PROJECT_JS)
    shot = artifacts / "live_all_robots.png"
    png = page.screenshot(path=str(shot))
    seen = robots_seen(png, projected)
    print(f"screenshot: {shot} orange pixels per robot: {seen}")
    assert all(seen[name] > 40 for name in ROBOTS), (seen, projected, str(shot))

    # The same check fails when a robot is missing: hide robot 3.
    page.evaluate("() => { viewer.scene_tree.children['meshcat'].children['formation'].children['robots'].children['3'].object.visible = false; viewer.set_dirty(); }")
    rendered(page)
    hidden_shot = artifacts / "live_robot_3_hidden.png"
    hidden = robots_seen(page.screenshot(path=str(hidden_shot)), projected)
    print(f"screenshot: {hidden_shot} orange pixels per robot: {hidden}")
    assert hidden["3"] < 5 and all(hidden[n] > 40 for n in ROBOTS if n != "3"), hidden
    page.evaluate("() => { viewer.scene_tree.children['meshcat'].children['formation'].children['robots'].children['3'].object.visible = true; viewer.set_dirty(); }")
    (artifacts / "screenshots.json").write_text(json.dumps({"all": str(shot), "robot_3_hidden": str(hidden_shot), "orange_pixels": seen, "orange_pixels_hidden": hidden}, indent=2))


def test_ctrl_c_ends_keep_open_with_exit_0(live):
    run = live["run"]
    port = url_port(live["url"])
    assert run.proc.poll() is None, "--keep-open keeps serving"
    code = run.interrupt()
    assert code == 0, run.stderr
    assert "Traceback" not in run.stderr
    assert any(line.startswith("status     completed") for line in run.stdout)
    assert not port_is_listening(port)


def test_replay_html_plays_from_disk_without_network(live, chromium, tmp_path, artifacts):
    run = live["run"]
    if run.proc.poll() is None:
        run.interrupt()
    assert run.proc.poll() is not None  # no server any more
    replay = live["out"] / "replay.html"
    context = launch(chromium, tmp_path / "profile")
    requests: list[str] = []
    context.on("request", lambda request: requests.append(request.url))
    try:
        page = context.new_page()
        page.goto(replay.resolve().as_uri())
        first = wait_for_robots(page)
        assert not first["connected"], "the static page opens no websocket"
        assert sorted(first["robots"]) == ROBOTS and all(r["meshes"] == 3 for r in first["robots"].values())
        page.wait_for_function("() => viewer.animator.actions.length > 0 && viewer.animator.playing", timeout=10000)
        wait_until_moved(page, "1")  # it plays: the leader's forearm moves
        page.screenshot(path=str(artifacts / "replay.png"))
        duration = page.evaluate("() => viewer.animator.duration")
        assert abs(duration - LIVE_DURATION) < 0.1, duration  # the whole run, at real time
    finally:
        context.close()
    foreign = [url for url in requests if not url.startswith(("file:", "data:", "blob:", "about:"))]
    assert foreign == [], foreign
    assert requests and requests[0].startswith("file:")


def test_formation_replay_reopens_the_saved_run(live, chromium, tmp_path):
    out = live["out"]
    assert (out / "scene.json").is_file()
    replay = Process(["-m", "formation.viz.replay", str(out), "--speed", "2"])
    context = launch(chromium, tmp_path / "profile")
    try:
        url = replay.wait_line("viewer: ").split(" ", 1)[1]
        assert url.startswith("http://127.0.0.1:")
        servers = [p for p in psutil.Process(replay.proc.pid).children(recursive=True) if "formation.viz.server" in " ".join(p.cmdline())]
        assert {ip for ip, _ in listening_sockets(servers[0].pid)} == {"127.0.0.1"}
        page = context.new_page()
        page.goto(url)
        first = wait_for_robots(page)
        assert sorted(first["robots"]) == ROBOTS
        page.wait_for_function("() => viewer.animator.actions.length > 0 && viewer.animator.playing", timeout=10000)
        assert abs(page.evaluate("() => viewer.animator.duration") - LIVE_DURATION / 2) < 0.1  # --speed 2
        wait_until_moved(page, "2")  # it plays: a follower's forearm moves
        assert replay.interrupt() == 0, replay.stderr
        assert not port_is_listening(url_port(url))
    finally:
        replay.kill()
        context.close()
