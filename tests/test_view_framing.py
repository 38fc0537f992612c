"""What the viewer shows in a real browser: a floor under the bases, seen from above, and the whole formation framed.

Headless Chromium (Playwright, the launch of ``test_browser.py``) opens
``replay.html`` of a short ``paper`` and ``ur5_pandas`` run from ``file://``,
and the live view of ``paper``, and reads the page's three.js scene:

1. every robot's base projects inside the canvas, and the projected
   bounding box of all robots' meshes lies inside it and spans more than
   30 % of its width and of its height;
2. the floor (``/Grid``) is flat, at the bottom of the lowest base (under
   every base, touching the lowest), spans every base, and the camera is
   above it; every one of its segments starts in front of the camera (what
   Chromium's software renderer needs to draw a line at all: meshcat's own
   20 m grid lost every line that ended behind the camera);
3. a screenshot of the floor alone (the robots hidden) has a grey line
   pixel at every one of its segments' midpoints.

Screenshots go to ``$FORMATION_TEST_ARTIFACTS`` (default: pytest's tmp dir).
"""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from test_browser import FLAGS, VIEWPORT, chromium, chromium_path, launch  # noqa: F401  (chromium: a fixture)

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = {
    # scenario: the visual geometry of each robot's base link
    "paper": {name: "base_link_0" for name in ("1", "2", "3", "4", "5")},
    "ur5_pandas": {"ur5": "base_link_0", "panda_a": "panda_link0_0", "panda_b": "panda_link0_0"},
}
NEAR = 0.01  # m, meshcat's default camera


@pytest.fixture(scope="module")
def runs(chromium, tmp_path_factory) -> dict[str, Path]:
    """``replay.html`` of a 0.2 s run of each scenario (made only when the browser is there)."""
    from formation.runner import run_scenario

    out = tmp_path_factory.mktemp("runs")
    replays = {}
    for name in SCENARIOS:
        run_scenario(ROOT / "scenarios" / f"{name}.yaml", out / name, duration=0.2, figures=False, replay=True)
        replays[name] = out / name / "replay.html"
    return replays


# Every robot's meshes loaded (each visual geometry holds at least one mesh) and the floor there.
READY_JS = """() => {
  const m = viewer.scene_tree.children["meshcat"]; const f = m && m.children["formation"];
  const robots = f && f.children["robots"]; const grid = viewer.scene_tree.children["Grid"];
  if (!robots || !grid || !grid.children["<object>"] || grid.children["<object>"].object.type !== "LineSegments") return false;
  const nodes = Object.values(robots.children);
  return nodes.length > 0 && nodes.every((r) => { const v = r.children["visuals"]; return v && Object.values(v.children).every((g) => {
    let k = 0; g.object.traverse((o) => { if (o.isMesh) k++; }); return k > 0; }); });
}"""

# What the camera sees, in canvas pixels and in the simulation's world frame (that of /meshcat/formation).
FRAMING_JS = """(baseLinks) => {
  viewer.render();
  const formation = viewer.scene_tree.children["meshcat"].children["formation"];
  const frame = formation.object;
  frame.updateWorldMatrix(true, true);
  const V = frame.position.constructor;
  const canvas = viewer.renderer.domElement.getBoundingClientRect();
  const pixel = (w) => { const p = w.clone().project(viewer.camera); return [canvas.left + (p.x + 1) / 2 * canvas.width, canvas.top + (1 - p.y) / 2 * canvas.height]; };
  const local = (w) => frame.worldToLocal(w.clone());
  const shown = (o) => { for (; o; o = o.parent) if (!o.visible) return false; return true; };
  const corners = (o) => { o.geometry.computeBoundingBox(); const b = o.geometry.boundingBox; const out = [];
    for (const x of [b.min.x, b.max.x]) for (const y of [b.min.y, b.max.y]) for (const z of [b.min.z, b.max.z])
      out.push(new V(x, y, z).applyMatrix4(o.matrixWorld));
    return out; };
  const bases = {}; const box = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [name, node] of Object.entries(formation.children["robots"].children)) {
    const w = node.object.getWorldPosition(new V());
    let bottom = Infinity;
    node.children["visuals"].children[baseLinks[name]].object.traverse((o) => {
      if (o.isMesh) for (const c of corners(o)) bottom = Math.min(bottom, local(c).z); });
    bases[name] = {pixel: pixel(w), xyz: local(w).toArray(), bottom};
    node.object.traverse((o) => { if (o.isMesh && shown(o)) for (const c of corners(o)) {
      const [x, y] = pixel(c); box[0] = Math.min(box[0], x); box[1] = Math.min(box[1], y); box[2] = Math.max(box[2], x); box[3] = Math.max(box[3], y); } });
  }
  const floor = viewer.scene_tree.children["Grid"].children["<object>"].object;
  floor.updateWorldMatrix(true, false);
  const position = floor.geometry.attributes.position;
  const view = viewer.camera.matrixWorldInverse;
  const zs = []; const xs = []; const ys = []; let behind = 0; const segments = [];
  for (let i = 0; i < position.count; i++) {
    const w = new V().fromBufferAttribute(position, i).applyMatrix4(floor.matrixWorld);
    const p = local(w); zs.push(p.z); xs.push(p.x); ys.push(p.y);
    if (-w.clone().applyMatrix4(view).z <= NEAR_PLANE) behind++;
    if (i % 2 === 1) { const a = new V().fromBufferAttribute(position, i - 1).applyMatrix4(floor.matrixWorld); segments.push(pixel(a.add(w).multiplyScalar(0.5))); }
  }
  const camera = local(viewer.camera.getWorldPosition(new V()));
  return {canvas: [canvas.left, canvas.top, canvas.width, canvas.height], bases, box,
          floor: {visible: shown(floor), count: position.count, z: [Math.min(...zs), Math.max(...zs)],
                  x: [Math.min(...xs), Math.max(...xs)], y: [Math.min(...ys), Math.max(...ys)], behind, segments},
          camera: camera.toArray(), fov: viewer.camera.fov};
}""".replace("NEAR_PLANE", repr(NEAR))

# Render once more and wait for the page's own loop to have drawn it: nothing pending.
HIDE_JS = """() => { viewer.scene_tree.children["meshcat"].object.visible = false;
  viewer.scene_tree.children["Axes"].object.visible = false; viewer.set_dirty(); }"""
SETTLE_JS = "() => { if (viewer.animator.actions.length) { viewer.animator.pause(); viewer.animator.seek(0); } viewer.set_dirty(); }"


def framing(page, scenario: str) -> dict:
    page.wait_for_function(READY_JS, timeout=120_000)
    page.evaluate(SETTLE_JS)
    page.wait_for_function("() => !viewer.needs_render", timeout=10_000)
    return page.evaluate(FRAMING_JS, SCENARIOS[scenario])


def line_pixels(png: bytes, points, *, half: int = 2) -> list[bool]:
    """For each point (CSS px), whether a floor line's pixel lies within ``half`` px of it.

    meshcat's background is a vertical blue gradient, one colour per row (the
    row's most common colour); the floor's lines are grey (0x8c8c8c), so a
    pixel on a line, even antialiased, is at least 25 levels less blue than
    its row's background (blue minus red).
    """
    from collections import Counter

    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("RGB")
    scale = image.width / VIEWPORT["width"]
    rows: dict[int, int] = {}

    def sky(y: int) -> int:
        if y not in rows:
            data = image.crop((0, y, image.width, y + 1)).tobytes()
            r, _, b = Counter(zip(data[0::3], data[1::3], data[2::3])).most_common(1)[0][0]
            rows[y] = b - r
        return rows[y]

    found = []
    for x, y in points:
        cx, cy = int(round(x * scale)), int(round(y * scale))
        found.append(
            any(
                image.getpixel((i, j))[2] - image.getpixel((i, j))[0] < sky(j) - 25
                for i in range(max(0, cx - half), min(image.width, cx + half + 1))
                for j in range(max(0, cy - half), min(image.height, cy + half + 1))
            )
        )
    return found


def check(seen: dict, scenario: str, shot: Path, floor_shot: Path, floor_png: bytes) -> None:
    left, top, width, height = seen["canvas"]
    inside = lambda x, y: left <= x <= left + width and top <= y <= top + height  # noqa: E731
    # 1. every base on screen; the whole team inside the canvas and filling a fair share of it.
    for name, base in seen["bases"].items():
        assert inside(*base["pixel"]), (scenario, name, base, str(shot))
    x0, y0, x1, y1 = seen["box"]
    assert inside(x0, y0) and inside(x1, y1), (scenario, seen["box"], str(shot))
    share = ((x1 - x0) / width, (y1 - y0) / height)
    print(f"{scenario}: {shot} formation spans {share[0]:.0%} of the width, {share[1]:.0%} of the height")
    assert share[0] > 0.3 and share[1] > 0.3, (scenario, share, str(shot))

    # 2. the floor: flat, at the bottom of the lowest base, under every base, seen from above, all in front of the camera.
    floor = seen["floor"]
    assert floor["visible"] and floor["count"] > 0
    z_low, z_high = floor["z"]
    assert z_high - z_low < 1e-6, floor["z"]
    bases = seen["bases"].values()
    assert all(z_high <= b["xyz"][2] + 1e-6 for b in bases), (floor["z"], seen["bases"])
    assert abs(z_low - min(b["bottom"] for b in bases)) < 1e-4, (floor["z"], seen["bases"])
    for b in bases:
        assert floor["x"][0] < b["xyz"][0] < floor["x"][1] and floor["y"][0] < b["xyz"][1] < floor["y"][1], (floor, b)
    assert seen["camera"][2] > z_high + 0.3, (seen["camera"], floor["z"])
    assert floor["behind"] == 0, f"{floor['behind']} floor vertices behind the camera: a software renderer drops their lines"

    # 3. the screenshot of the floor alone (robots and axes hidden) has a grey line at every segment's midpoint.
    on_canvas = [p for p in floor["segments"] if inside(*p)]
    drawn = line_pixels(floor_png, on_canvas)
    print(f"{scenario}: {floor_shot} floor drawn at {sum(drawn)} of {len(drawn)} segment midpoints on the canvas")
    missed = [p for p, d in zip(on_canvas, drawn) if not d]
    assert len(on_canvas) == len(floor["segments"]) > 50 and all(drawn), (missed, len(on_canvas), str(floor_shot))


def screenshots(page, artifacts: Path, name: str) -> tuple[Path, bytes, Path, bytes]:
    """The view as it is, then the floor alone (the formation and the axes hidden), each once drawn."""
    shot, floor_shot = artifacts / f"framing_{name}.png", artifacts / f"framing_{name}_floor.png"
    png = page.screenshot(path=str(shot))
    page.evaluate(HIDE_JS)
    page.wait_for_function("() => !viewer.needs_render", timeout=10_000)
    floor_png = page.screenshot(path=str(floor_shot))
    return shot, png, floor_shot, floor_png


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_replay_frames_the_formation_over_its_floor(scenario, chromium, runs, artifacts, tmp_path):
    context = launch(chromium, tmp_path / "profile")
    try:
        page = context.new_page()
        # committed, not loaded: the page's own event below is what the test waits for (a 4 MB page on a
        # loaded machine can take longer than goto's default bound to fire "load")
        page.goto(runs[scenario].resolve().as_uri(), wait_until="commit")
        page.wait_for_function("() => window.viewer && viewer.animator.actions.length > 0", timeout=120_000)
        seen = framing(page, scenario)
        shot, _, floor_shot, floor_png = screenshots(page, artifacts, f"replay_{scenario}")
    finally:
        context.close()
    assert seen["fov"] == 75  # meshcat's default camera, the one the placement assumes
    check(seen, scenario, shot, floor_shot, floor_png)


def test_live_view_frames_the_formation_over_its_floor(chromium, artifacts, tmp_path):
    from formation.scenario import build, load_scenario
    from formation.viz.live import LiveView
    from formation.viz.scene import FormationScene

    built = build(load_scenario(ROOT / "scenarios" / "paper.yaml"))
    context = launch(chromium, tmp_path / "profile")
    live = LiveView()
    try:
        url = live.start()
        assert live.attach(FormationScene.from_built(built), {n: s.q for n, s in built.initial.items()}) is not None
        page = context.new_page()
        page.goto(url)
        seen = framing(page, "paper")
        shot, _, floor_shot, floor_png = screenshots(page, artifacts, "live_paper")
    finally:
        live.close()
        context.close()
    check(seen, "paper", shot, floor_shot, floor_png)
