"""Stand-ins for meshes loaded before: the replay a run writes is the one it writes with every mesh loaded."""

from __future__ import annotations

import base64
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
import umsgpack

from formation.scenario import build, load_scenario
from formation.simulation import simulate
from formation.viz import meshes
from formation.viz.replay import replay_html
from formation.viz.scene import FormationScene
from formation.viz.view import SceneView
from formation.viz.visuals import load_robot_visual

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FORMATION_CACHE_DIR", str(tmp_path / "cache"))


def _content(html: str):
    """The page's commands (unpacked), meshes and motion, without meshcat's random object ids."""
    data = json.loads(re.search(r"const FORMATION_REPLAY = (\{.*?\});\n", html, re.S).group(1).replace("<\\/", "</"))

    def scrub(x):
        if isinstance(x, dict):
            return {k: scrub(v) for k, v in x.items() if k != "uuid" and not (k in ("geometry", "material") and isinstance(v, str))}
        if isinstance(x, list):
            return [scrub(v) for v in x]
        return x

    commands = [scrub(umsgpack.unpackb(base64.b64decode(c["packed"]))) if "packed" in c else scrub(c) for c in data["commands"]]
    return commands, data["meshes"], data["animation"]


@pytest.fixture(scope="module", params=["ur5_pandas", "own_arms"])  # Collada files; STL files (the SO-101's)
def team(request):
    built = build(load_scenario(ROOT / "scenarios" / f"{request.param}.yaml").with_duration(0.1))
    result = simulate(built.controller, built.settings, built.initial)
    return built, result


def test_stand_ins_give_the_replay_of_the_loaded_meshes(team, tmp_path):
    built, result = team
    loaded = FormationScene.from_built(built)  # every mesh loaded (and its facts cached)
    assert not any(r.stand_ins for r in loaded.robots)
    reference = _content(replay_html(loaded, result))
    scene = FormationScene.from_built(built, stand_ins=True)
    meshed = [r for r in scene.robots if any(g.meshPath.endswith((".dae", ".stl", ".STL")) for g in r.geometry.geometryObjects)]
    assert meshed and all(r.stand_ins for r in meshed)
    assert _content(replay_html(scene, result)) == reference
    # compact meshes gone, facts kept: the meshes are read again (Collada by formation, STL through coal), same page
    for compact in (tmp_path / "cache" / "meshes").glob("*.npz"):
        compact.unlink()
    assert _content(replay_html(FormationScene.from_built(built, stand_ins=True), result)) == reference


def test_a_stand_in_is_the_loaded_geometry_but_its_shape(team):
    built, _ = team
    for robot in built.graph.robots.values():
        loaded = load_robot_visual(robot)
        standing = load_robot_visual(robot, stand_ins=True)
        assert len(standing.stand_ins) == sum(type(g.geometry).__name__.startswith("BVH") for g in loaded.geometry.geometryObjects)
        for a, b in zip(loaded.geometry.geometryObjects, standing.geometry.geometryObjects):
            assert (a.name, a.parentJoint, a.parentFrame, a.meshPath, a.overrideMaterial) == (
                b.name, b.parentJoint, b.parentFrame, b.meshPath, b.overrideMaterial
            )
            for x, y in ((a.placement.homogeneous, b.placement.homogeneous), (a.meshScale, b.meshScale), (a.meshColor, b.meshColor)):
                np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(loaded.corners(a), standing.corners(b))


def test_a_changed_mesh_file_is_loaded_again(tmp_path):
    """The facts name each mesh file's size and time: touch one and the URDF is loaded in full."""
    from formation.robot import Robot

    mesh = tmp_path / "tetrahedron.stl"
    corners = ["0 0 0", "0.1 0 0", "0 0.1 0", "0 0 0.1"]
    faces = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    mesh.write_text(
        "solid t\n"
        + "".join(f"facet normal 0 0 0\nouter loop\n" + "".join(f"vertex {corners[k]}\n" for k in f) + "endloop\nendfacet\n" for f in faces)
        + "endsolid t\n"
    )
    arm = (ROOT / "robots" / "planar_2dof.urdf").read_text()
    # the arm's first visual becomes the mesh, scaled
    arm = re.sub(r"(<visual>\s*<origin[^>]*/>\s*<geometry>)\s*<[a-z]+ [^>]*/>", rf'\1<mesh filename="{mesh}" scale="2 2 2"/>', arm, count=1)
    assert arm.count("<mesh") == 1
    (tmp_path / "arm.urdf").write_text(arm)
    robot = Robot.from_urdf("r", tmp_path / "arm.urdf")
    first = load_robot_visual(robot, stand_ins=True)
    assert not first.stand_ins and not first.note
    second = load_robot_visual(robot, stand_ins=True)
    assert second.stand_ins
    assert Path(next(iter(second.stand_ins.values())).path) == mesh
    np.testing.assert_allclose(next(iter(second.stand_ins.values())).high, [0.2, 0.2, 0.2])
    stat = mesh.stat()
    os.utime(mesh, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    assert meshes.load_facts(robot.urdf_path, robot.package_dirs) is None
    assert not load_robot_visual(robot, stand_ins=True).stand_ins


def test_the_live_view_loads_the_real_meshes(team):
    """meshcat draws each mesh from the loaded geometry: a scene with stand-ins gets them loaded first."""
    from formation.viz.page import PageRecorder
    from formation.viz.window import visualizer

    built, _ = team
    load = FormationScene.from_built(built)
    scene = FormationScene.from_built(built, stand_ins=True)
    assert any(r.stand_ins for r in scene.robots)
    SceneView(scene, visualizer(PageRecorder()))
    assert not any(r.stand_ins for r in scene.robots)
    for a, b in zip(load.robots, scene.robots):
        for g, h in zip(a.geometry.geometryObjects, b.geometry.geometryObjects):
            assert type(g.geometry) is type(h.geometry)
            if hasattr(g.geometry, "num_tris"):
                assert g.geometry.num_tris == h.geometry.num_tris


def test_urdf_without_meshes_replaces_link_visual_meshes_only(tmp_path):
    urdf = tmp_path / "r.urdf"
    urdf.write_text(
        '<robot name="r"><link name="a"><visual><geometry><mesh filename="x.stl" scale="2 2 2"/></geometry></visual>'
        '<visual><geometry><box size="1 1 1"/></geometry></visual>'
        '<collision><geometry><mesh filename="c.stl"/></geometry></collision></link>'
        '<gazebo reference="a"><visual><geometry><mesh filename="g.stl"/></geometry></visual></gazebo></robot>'
    )
    text, count = meshes.urdf_without_meshes(urdf)
    assert count == 1
    assert text.count("<mesh") == 2 and text.count("<sphere") == 1 and "x.stl" not in text
