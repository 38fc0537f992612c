"""replay.html's compact meshes: read as meshcat shows them, embedded once per file, still animated in a browser."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from formation.example_robots import example_robot_by_name, example_robot_package_dirs
from formation.runner import run_scenario
from formation.scenario import build, load_scenario
from test_browser import chromium, launch  # noqa: F401  (the browser fixture: skips, or fails in CI, without Chromium)

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FORMATION_CACHE_DIR", str(tmp_path / "cache"))


def visuals(name: str) -> pin.GeometryModel:
    urdf = example_robot_by_name(name)
    model = pin.buildModelFromUrdf(str(urdf))
    return pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.VISUAL, package_dirs=[str(d) for d in example_robot_package_dirs()])


@pytest.mark.parametrize("robot", ["ur5", "panda", "z1", "xarm7"])
def test_the_mesh_reader_gives_the_triangles_pinocchio_loaded(robot):
    """Every visual mesh of the arm (Collada, or STL for the xArm): trimesh's corners span the box of the vertices
    Pinocchio (assimp) loaded, in the file's units; Collada files keep their colours, STL files have none."""
    from formation.viz.meshes import read_mesh

    for g in visuals(robot).geometryObjects:
        corners, colour, colours = read_mesh(g.meshPath)
        loaded = np.asarray(g.geometry.vertices()) / np.asarray(g.meshScale)
        np.testing.assert_allclose(corners.min(axis=0), loaded.min(axis=0), atol=1e-7, err_msg=g.meshPath)
        np.testing.assert_allclose(corners.max(axis=0), loaded.max(axis=0), atol=1e-7, err_msg=g.meshPath)
        assert len(corners) == 3 * len(colour)
        if g.meshPath.lower().endswith(".dae"):
            assert colour.max() < len(colours) and all(0 <= c <= 1 for rgba in colours for c in rgba)
        else:
            assert colours == [] and not colour.any()
        assert len(corners) // 3 >= g.geometry.num_tris  # assimp may drop degenerate triangles, never add


def test_decimation_keeps_the_shape_within_its_grid_and_the_budget():
    from formation.viz.meshes import mesh_from_triangles, read_mesh

    g = next(g for g in visuals("z1").geometryObjects if g.name.startswith("link01"))
    corners, colour, colours = read_mesh(g.meshPath)
    target = len(corners) // 3 // 4
    mesh = mesh_from_triangles(corners, colour, colours, target)
    assert mesh.source_triangles == len(corners) // 3
    assert len(mesh.triangles) <= 1.15 * target  # the grid search stops at the first size under ~target
    low, high = corners.min(axis=0), corners.max(axis=0)
    cell = np.linalg.norm(high - low) / 8  # the coarsest grid the search may reach
    assert np.all(mesh.positions.min(axis=0) >= low - 1e-9) and np.all(mesh.positions.max(axis=0) <= high + 1e-9)
    assert np.all(np.abs(mesh.positions.min(axis=0) - low) < cell) and np.all(np.abs(mesh.positions.max(axis=0) - high) < cell)
    np.testing.assert_allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, atol=1e-9)
    assert sum(count for _, count, _ in mesh.groups) == len(mesh.triangles)
    # what the page rebuilds from 16 bits over the box
    span = mesh.bounds[1] - mesh.bounds[0]
    assert np.abs(mesh.decoded_positions() - mesh.positions).max() <= span.max() / 65535


@pytest.fixture(scope="module")
def z1_replay(tmp_path_factory):
    import os

    os.environ["FORMATION_CACHE_DIR"] = str(tmp_path_factory.mktemp("cache"))
    from formation.viz.meshes import MeshTable
    from formation.viz.replay import replay_html
    from formation.viz.scene import FormationScene

    built = build(load_scenario(ROOT / "scenarios" / "z1_row.yaml").with_duration(0.2))
    outcome = run_scenario(built.scenario, tmp_path_factory.mktemp("z1") / "run", figures=False, replay=False)
    scene = FormationScene.from_built(built)
    table = MeshTable()
    html = replay_html(scene, outcome.result, title="z1", meshes=table)
    return scene, table, html


def page_data(html: str) -> dict:
    text = re.search(r"const FORMATION_REPLAY = (\{.*?\});\n", html, re.S).group(1)
    return json.loads(text.replace("<\\/", "</"))


def test_replay_embeds_each_mesh_file_once(z1_replay):
    """Three Z1s share nine mesh files: nine meshes in the page, each once, and 27 geometries drawing them."""
    scene, table, html = z1_replay
    files = {str(Path(g.meshPath).resolve()) for r in scene.robots for g in r.geometry.geometryObjects}
    assert len(scene.robots) == 3 and sorted(table.files) == sorted(files)
    data = page_data(html)
    assert len(data["meshes"]) == len(files)
    for mesh in data["meshes"]:
        for key in ("position", "normal", "index"):
            assert html.count(mesh[key]) == 1
    uses = [c for c in data["commands"] if "mesh" in c]
    assert len(uses) == sum(r.geometry.ngeoms for r in scene.robots)
    assert {c["mesh"] for c in uses} == set(range(len(files)))
    # the page is the viewer, each mesh once, the commands and the motion: nothing per robot copy of a mesh
    from formation.viz.page import viewer_js_path

    mesh_bytes = sum(len(m[k]) for m in data["meshes"] for k in ("position", "normal", "index"))
    rest = len(json.dumps(data["commands"])) + len(json.dumps(data["animation"]))
    assert len(html) <= len(viewer_js_path().read_text(encoding="utf-8")) + mesh_bytes + rest + 16_000
    assert mesh_bytes < sum(Path(f).stat().st_size for f in files)  # smaller than the files, embedded once


def test_replay_motion_covers_every_node_and_edge(z1_replay):
    scene, _, html = z1_replay
    animation = page_data(html)["animation"]
    paths = {t["path"] for t in animation["tracks"]}
    for r in scene.robots:
        for g in r.geometry.geometryObjects:
            assert f"/meshcat/formation/robots/{r.name}/visuals/{g.name}" in paths
    for e in scene.edges:
        assert f"/meshcat/formation/edges/{e.name}" in paths
    assert animation["frames"] == 7  # 0.2 s at 30 frames per second: t = 0, 1/30, ..., 0.2
    values = np.frombuffer(base64.b64decode(animation["values"]), dtype="<f4")
    assert values.size == animation["frames"] * animation["width"] and np.all(np.isfinite(values))


def test_meshed_replay_animates_in_a_browser(tmp_path, chromium):  # noqa: F811
    """ur5_pandas's replay.html from file://: every robot's meshes drawn, the animation loaded and playing, the UR5 moving."""
    out = tmp_path / "run"
    run_scenario(ROOT / "scenarios" / "ur5_pandas.yaml", out, duration=2.0, figures=False, replay=True)
    context = launch(chromium, tmp_path / "profile")
    requests: list[str] = []
    context.on("request", lambda r: requests.append(r.url))
    try:
        page = context.new_page()
        page.goto((out / "replay.html").resolve().as_uri())
        page.wait_for_function("() => window.viewer && viewer.animator.actions.length > 0 && viewer.animator.playing", timeout=60000)
        counts = page.evaluate("""() => {
          const robots = viewer.scene_tree.children["meshcat"].children["formation"].children["robots"].children;
          const out = {};
          for (const [name, node] of Object.entries(robots)) {
            out[name] = Object.values(node.children["visuals"].children).filter(
              (v) => v.children["<object>"] && v.children["<object>"].object.isMesh
                     && v.children["<object>"].object.geometry.index.count > 0).length;
          }
          return out;
        }""")
        assert counts == {"ur5": 7, "panda_a": 11, "panda_b": 11}, counts
        where = """() => { const f = viewer.scene_tree.children["meshcat"].children["formation"];
          const o = f.children["robots"].children["ur5"].children["visuals"].children["wrist_3_link_0"].object;
          f.object.updateWorldMatrix(true, true); return o.getWorldPosition(new o.position.constructor()).toArray(); }"""
        start = page.evaluate(where)
        page.wait_for_function(
            f"([x, y, z]) => {{ const p = ({where})(); return Math.hypot(p[0] - x, p[1] - y, p[2] - z) > 0.01; }}",
            arg=start, timeout=60000,
        )  # the leader's tool draws its circle: the replay plays
    finally:
        context.close()
    assert [u for u in requests if not u.startswith(("file:", "data:", "blob:", "about:"))] == []
