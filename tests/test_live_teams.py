"""The live view of every shipped team with meshes, in a real browser: the replay's floor and camera, from the first frame.

For each shipped scenario whose robots have mesh visuals, ``formation-run``
runs twice, on a pseudo-terminal (as a person starts it, tests/test_terminal.py)
and on a pipe (as a script does), both with ``--wait-for-browser inf`` and
kept open after the run (a terminal's default, ``--keep-open`` on the pipe): on
each, a page connects before the run, and a second page connects once the run
is over and its replay loops. Each page records, as it
handles meshcat's commands (an init script wrapping ``viewer.handle_command``),
a snapshot of what it shows at two events: the first streamed pose (a robot
geometry's transform changing while no animation is loaded: the stream) and the
replay's animation arriving (after the run; the late page's only event). Each
snapshot must show

1. the floor of ``replay.html`` (``/Grid`` is a ``LineSegments`` with the
   replay's vertices), not meshcat's 20 m ``GridHelper``;
2. the camera of ``replay.html`` (the same position), not meshcat's default;
3. every robot's base inside the image, and every floor vertex in front of
   the camera.

The runs and pages are synchronised on events only (lines the run prints, the
page's record of the commands it handled), never on time; the timeouts only
bound a step that never comes. Screenshots of each page (``live_<scenario>_<terminal|pipe>_<streaming|after|late>.png``:
the first page while streaming and after the run, the late page), go to
``$FORMATION_TEST_ARTIFACTS`` (default: pytest's tmp dir).
"""

from __future__ import annotations

import base64
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import umsgpack

from formation.scenario import load_scenario
from formation.shipped import shipped_scenarios
from test_browser import ENV, Process, chromium, launch  # noqa: F401  (chromium: a fixture)
from test_terminal import Terminal

ROOT = Path(__file__).resolve().parent.parent
DURATION = "0.3"  # s simulated: a few streamed frames (a software-rendered page takes each node's pose as a message)
PAGE_TIMEOUT = 600_000  # ms: bounds a page that never gets there (a loaded machine's software renderer is slow)


def _meshed(path: Path) -> bool:
    return any(r.urdf is not None and "<mesh" in Path(r.urdf).read_text(encoding="utf-8") for r in load_scenario(path).robots)


MESHED = sorted(name for name, path in shipped_scenarios().items() if _meshed(path))
#: Teams with a robot on a root joint: their live view is framed before the run over the leader's reference
#: (formation.viz.framing.reference_bounds), their replay over the motion the run made, so the two cameras differ
#: by design; while streaming such a view is checked for what framing means (the line floor, nothing behind the
#: camera, every base in the image), and once the run has ended for the replay's own camera.
MOVING = {name for name, path in shipped_scenarios().items() if any(r.root_joint for r in load_scenario(path).robots)}


def test_the_meshed_teams_are_the_shipped_scenarios_with_example_robots():
    """The list the tests below cover: at least the teams the live view used to leave unframed."""
    assert {"ur5_pandas", "own_arms", "z1_row"} <= set(MESHED)
    assert "paper" not in MESHED  # boxes, no meshes


# Installed before the page's scripts: wraps viewer.handle_command (as tests/test_browser.py does) and takes a
# snapshot of the framing at the first streamed pose and at the first animation (the replay).
RECORD_JS = """(() => {
  const record = {handled: 0, firsts: {}, streaming: null, replaying: null, errors: []};
  window.__formation_live = record;
  function snapshot(v) {
    const tree = v.scene_tree.children;
    const grid = tree["Grid"] && tree["Grid"].children["<object>"] && tree["Grid"].children["<object>"].object;
    const V = v.camera.position.constructor;
    v.camera.updateMatrixWorld(true);
    const bases = {};
    const formation = tree["meshcat"] && tree["meshcat"].children["formation"];
    const robots = formation && formation.children["robots"] ? formation.children["robots"].children : {};
    for (const [name, node] of Object.entries(robots)) {
      node.object.updateWorldMatrix(true, false);
      bases[name] = node.object.getWorldPosition(new V()).project(v.camera).toArray();
    }
    let vertices = 0, behind = 0, sum = 0;
    if (grid && grid.geometry && grid.geometry.attributes.position) {
      grid.updateWorldMatrix(true, false);
      const position = grid.geometry.attributes.position, view = v.camera.matrixWorldInverse;
      for (let i = 0; i < position.count; i++) {
        const w = new V().fromBufferAttribute(position, i);
        sum += w.x + w.y + w.z;
        if (-w.applyMatrix4(grid.matrixWorld).applyMatrix4(view).z <= v.camera.near) behind++;
      }
      vertices = position.count;
    }
    return {grid: grid ? grid.type : null, camera: v.camera.position.toArray(), bases, vertices, behind, sum,
            actions: v.animator.actions.length, handled: record.handled};
  }
  function note(v, cmd) {
    record.handled++;
    if (cmd.type === "set_transform" && cmd.path.includes("/formation/robots/") && cmd.path.includes("/visuals/")) {
      const matrix = JSON.stringify(Array.from(cmd.matrix));
      if (!(cmd.path in record.firsts)) record.firsts[cmd.path] = matrix;
      else if (record.firsts[cmd.path] !== matrix && record.streaming === null && v.animator.actions.length === 0)
        record.streaming = snapshot(v);
    }
    if (cmd.type === "set_animation" && record.replaying === null) record.replaying = snapshot(v);
  }
  let held;
  Object.defineProperty(window, "viewer", {configurable: true, get() { return held; }, set(v) {
    held = v;
    const handle = v.handle_command.bind(v);
    v.handle_command = (cmd) => { handle(cmd); try { note(v, cmd); } catch (e) { record.errors.push(String(e)); } };
  }});
})()"""


def replay_framing(replay: Path) -> dict:
    """The floor and camera ``replay.html`` sets: the camera's position, the floor's vertex count and coordinate sum."""
    html = replay.read_text(encoding="utf-8")
    data = json.loads(re.search(r"const FORMATION_REPLAY = (\{.*?\});\n", html, re.S).group(1).replace("<\\/", "</"))
    out = {}
    for command in data["commands"]:
        if "packed" not in command:
            continue
        c = umsgpack.unpackb(base64.b64decode(command["packed"]))
        if c["type"] == "set_property" and c["path"] == "/Cameras/default/rotated/<object>":
            out["camera"] = c["value"]
        if c["type"] == "set_object" and c["path"] == "/Grid":
            position = c["object"]["geometries"][0]["data"]["attributes"]["position"]
            values = np.frombuffer(position["array"].data, dtype="<f4")
            out["vertices"], out["sum"] = len(values) // 3, float(values.astype(float).sum())
    return out


def check(seen: dict, expected: dict | None, what: str) -> None:
    """``seen`` framed: the line floor, nothing behind the camera, every base in the image, and with ``expected``
    (:func:`replay_framing`) the replay's very camera and floor."""
    assert seen is not None, f"{what}: no snapshot"
    assert seen["grid"] == "LineSegments", (what, seen["grid"])  # the replay's floor, not meshcat's GridHelper
    if expected is not None:
        np.testing.assert_allclose(seen["camera"], expected["camera"], atol=1e-6, err_msg=what)  # the replay's camera
        assert seen["vertices"] == expected["vertices"] and abs(seen["sum"] - expected["sum"]) < 1e-3, (what, seen, expected)
    assert seen["behind"] == 0, (what, seen["behind"])
    assert seen["bases"], what
    for name, (x, y, z) in seen["bases"].items():
        assert abs(x) < 1 and abs(y) < 1 and -1 < z < 1, (what, name, (x, y, z))  # inside the image


def watch(context, url: str):
    page = context.new_page()
    page.add_init_script(RECORD_JS)
    page.goto(url, timeout=PAGE_TIMEOUT)
    return page


def wait_for(page, key: str) -> dict:
    page.wait_for_function(f"() => window.__formation_live && window.__formation_live.{key} !== null", timeout=PAGE_TIMEOUT)
    return page.evaluate(f"() => window.__formation_live.{key}")


def shot(page, artifacts: Path, name: str) -> Path:
    path = artifacts / f"live_{name}.png"
    page.screenshot(path=str(path), timeout=PAGE_TIMEOUT)
    return path


@pytest.mark.parametrize("scenario", MESHED)
def test_the_live_view_on_a_terminal_is_framed_while_streaming_and_after(scenario, chromium, artifacts, tmp_path):
    out = tmp_path / "out"
    term = Terminal(
        [sys.executable, "-m", "formation.cli", scenario, "--duration", DURATION, "--out", str(out),
         "--wait-for-browser", "inf", "--no-figures"],
        tmp_path,
    )
    context = launch(chromium, tmp_path / "profile")
    try:
        url = term.wait_for("viewer: http").split(" ", 1)[1].strip()
        term.wait_for("waiting until a page connects")
        page = watch(context, url)
        streaming = wait_for(page, "streaming")
        streaming_shot = shot(page, artifacts, f"{scenario}_terminal_streaming")
        term.wait_for("replays the finished run", timeout=PAGE_TIMEOUT / 1000)
        replaying = wait_for(page, "replaying")
        after_shot = shot(page, artifacts, f"{scenario}_terminal_after")
        assert page.evaluate("() => window.__formation_live.errors") == []
        page.close()  # (one software-rendered page at a time, as on the pipe)
        late_page = watch(context, url)  # a page that connects once the run is over, as on a pipe
        late = wait_for(late_page, "replaying")
        late_shot = shot(late_page, artifacts, f"{scenario}_terminal_late")
        assert late_page.evaluate("() => window.__formation_live.errors") == []
        print(f"{scenario} (terminal): {streaming_shot}, {after_shot}, {late_shot}")
        term.ctrl_c()
        assert term.proc.wait(120) == 0, term.output
    finally:
        term.close()
        context.close()
    expected = replay_framing(out / "replay.html")
    check(streaming, None if scenario in MOVING else expected, f"{scenario} on a terminal, streaming")
    assert streaming["actions"] == 0  # taken while the stream played, before any replay
    check(replaying, expected, f"{scenario} on a terminal, after the run")
    check(late, expected, f"{scenario} on a terminal, a page connected after the run")


@pytest.mark.parametrize("scenario", MESHED)
def test_the_live_view_on_a_pipe_is_framed_for_pages_before_and_after_the_run(scenario, chromium, artifacts, tmp_path):
    out = tmp_path / "out"
    run = Process(["-m", "formation.cli", scenario, "--duration", DURATION, "--out", str(out),
                   "--wait-for-browser", "inf", "--keep-open", "--no-figures", "--progress", "never"])
    context = launch(chromium, tmp_path / "profile")
    try:
        url = run.wait_line("viewer: ").split(" ", 1)[1].strip()
        before = watch(context, url)
        streaming = wait_for(before, "streaming")
        shot(before, artifacts, f"{scenario}_pipe_streaming")
        run.wait_line(f"viewer: {url} replays", timeout=PAGE_TIMEOUT / 1000)
        replaying = wait_for(before, "replaying")
        shot(before, artifacts, f"{scenario}_pipe_after")
        assert before.evaluate("() => window.__formation_live.errors") == []
        before.close()
        after = watch(context, url)  # a page that connects once the run is over
        late = wait_for(after, "replaying")
        shot(after, artifacts, f"{scenario}_pipe_late")
        assert after.evaluate("() => window.__formation_live.errors") == []
        assert run.interrupt() == 0, run.stderr
    finally:
        run.kill()
        context.close()
    expected = replay_framing(out / "replay.html")
    check(streaming, None if scenario in MOVING else expected, f"{scenario} on a pipe, streaming")
    assert streaming["actions"] == 0
    check(replaying, expected, f"{scenario} on a pipe, after the run")
    check(late, expected, f"{scenario} on a pipe, a page connected after the run")
