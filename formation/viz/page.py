"""``replay.html`` itself: meshcat's viewer, the scene's commands, each mesh once, the motion as arrays.

The page is the one meshcat's static export makes (``Visualizer.static_html()``:
meshcat's JavaScript with three.js inlined, ``var viewer = new MeshCat.Viewer(...)``,
then the scene's commands), with three differences that keep it small and
quick to write:

* every distinct mesh is embedded **once** (:class:`~formation.viz.meshes.MeshTable`:
  quantised, decimated to a budget), and each robot geometry using it is a
  ``set_object`` command the page builds from the table: a three.js
  ``BufferGeometry`` with one material per Collada colour;
* the motion is one float32 array per replay (columns: each animated
  node's position, quaternion and, for edges, scale; rows: frames) from
  which the page builds meshcat's ``set_animation`` command, the same
  command ``meshcat.animation.Animation`` lowers to (keys ``{time, value}``,
  ``fps``, play looping), so meshcat's "Animations" controls work as before;
* the commands run in order, synchronously, after the viewer is made: the
  animation is loaded after the objects it moves.

Everything is inline (``data`` only in the page's own script): it opens from
``file://`` with no server and no network.
"""

from __future__ import annotations

import base64
import json
import math
from html import escape
from pathlib import Path

import numpy as np

__all__ = ["PageRecorder", "page_html", "viewer_js_path"]


class PageRecorder:
    """A meshcat ``ViewerWindow`` for :func:`page_html`: keeps every command, in order, packed as meshcat sends it.

    No server code runs (meshcat's ``servers`` package, tornado and zmq are
    not needed).
    """

    web_url = ""

    def __init__(self) -> None:
        self.commands: list[dict] = []

    def send(self, command) -> None:
        from .meshes import MeshObject

        if isinstance(command, MeshObject):
            self.commands.append({"mesh": command.mesh, "path": command.path, "materials": command.materials})
            return
        import umsgpack

        self.commands.append({"packed": base64.b64encode(umsgpack.packb(command.lower())).decode("ascii")})

    def flush(self) -> bytes:
        return b"ok"

    def close(self) -> None:
        pass


def viewer_js_path() -> Path:
    """meshcat's viewer bundle (three.js included), the file its static export inlines."""
    from .window import import_meshcat

    return Path(import_meshcat().viewer_assets_path()) / "dist" / "main.min.js"


# The page's own script: decodes the table and the motion, then runs the commands in order.
_BOOT = r"""
(function () {
  const data = FORMATION_REPLAY;
  function bytes(text) {
    const raw = atob(text), out = new Uint8Array(raw.length);
    for (let i = 0; i < raw.length; i++) out[i] = raw.charCodeAt(i);
    return out;
  }
  const geometries = [];
  function geometry(k) {  // the k-th mesh as three.js BufferGeometry JSON (decoded once)
    if (geometries[k] === undefined) {
      const m = data.meshes[k];
      const q = new Uint16Array(bytes(m.position).buffer), n = new Int8Array(bytes(m.normal).buffer);
      const position = new Float32Array(q.length), normal = new Float32Array(n.length);
      for (let i = 0; i < q.length; i++) position[i] = m.low[i % 3] + q[i] * (m.span[i % 3] / 65535);
      for (let i = 0; i < n.length; i++) normal[i] = n[i] / 127;
      const raw = bytes(m.index);
      const index = m.index_type === "Uint32Array" ? new Uint32Array(raw.buffer) : new Uint16Array(raw.buffer);
      geometries[k] = {
        position: {itemSize: 3, type: "Float32Array", array: position, normalized: false},
        normal: {itemSize: 3, type: "Float32Array", array: normal, normalized: false},
        index: {type: m.index_type, array: index},
        groups: m.groups.map(([start, count, materialIndex]) => ({start, count, materialIndex})),
      };
    }
    return geometries[k];
  }
  let serial = 0;
  function meshCommand(c) {
    const g = geometry(c.mesh), id = "formation-mesh-" + (serial++);
    const materials = c.materials.map((m, i) => Object.assign({}, m, {uuid: id + "-material-" + i}));
    return {type: "set_object", path: c.path, object: {
      metadata: {version: 4.5, type: "Object"},
      geometries: [{uuid: id + "-geometry", type: "BufferGeometry", data: {
        attributes: {position: g.position, normal: g.normal}, index: g.index, groups: g.groups}}],
      materials: materials,
      object: {uuid: id, type: "Mesh", geometry: id + "-geometry",
               material: materials.length === 1 ? materials[0].uuid : materials.map((m) => m.uuid)},
    }};
  }
  for (const c of data.commands) {
    if (c.packed !== undefined) viewer.handle_command_bytearray(bytes(c.packed));
    else viewer.handle_command(meshCommand(c));
  }
  const a = data.animation;
  if (a && a.frames > 0) {
    const values = new Float32Array(bytes(a.values).buffer), width = a.width;
    const clips = {};
    for (const t of a.tracks) {
      const keys = [];
      if (t.keys !== undefined) {
        for (const [time, value] of t.keys) keys.push({time: time, value: value});
      } else {
        for (let f = 0; f < a.frames; f++) {
          const at = f * width + t.column;
          keys.push({time: f, value: Array.from(values.subarray(at, at + t.size))});
        }
      }
      (clips[t.path] = clips[t.path] || []).push({name: t.name, type: t.type, keys: keys});
    }
    viewer.handle_command({
      type: "set_animation", path: "",
      animations: Object.entries(clips).map(([path, tracks]) => ({path: path, clip: {fps: a.fps, name: "default", tracks: tracks}})),
      options: {play: true, repetitions: a.repetitions === null ? Infinity : a.repetitions},
    });
  }
})();
"""


def page_html(commands: list[dict], meshes: list[dict], animation: dict | None, *, title: str = "MeshCat",
              viewer_js: str | Path | None = None) -> str:
    """The page: ``commands`` from a :class:`PageRecorder`, ``meshes`` encoded by the table, ``animation`` (see below).

    ``viewer_js``: the path of meshcat's viewer bundle (default :func:`viewer_js_path`, which imports meshcat).

    ``animation``: ``{"fps", "frames", "width", "values" (base64 float32, frames × width),
    "tracks": [{"path", "name", "type", "column", "size"} | {"path", "name", "type", "keys": [[frame, value], ...]}],
    "repetitions" (None: forever)}``.
    """
    data = {"commands": commands, "meshes": meshes, "animation": animation}
    script = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    return (
        "<!DOCTYPE html>\n<html>\n<head> <meta charset=utf-8> <title>" + escape(title) + "</title> </head>\n<body>\n"
        '<div id="meshcat-pane"></div>\n'
        "<script>\n" + Path(viewer_js or viewer_js_path()).read_text(encoding="utf-8") + "\n</script>\n"
        '<script>\nvar viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));\n</script>\n'
        "<script>\nconst FORMATION_REPLAY = " + script + ";\n" + _BOOT + "</script>\n"
        "<style> body {margin: 0; } #meshcat-pane { width: 100vw; height: 100vh; overflow: hidden; } </style>\n"
        "</body>\n</html>\n"
    )


def pack_motion(columns: list[np.ndarray]) -> tuple[str, int]:
    """Float32 rows (frames × Σ widths) of per-track arrays (frames × width each), base64; and the row width."""
    if not columns:
        return "", 0
    block = np.ascontiguousarray(np.concatenate(columns, axis=1), dtype="<f4")
    return base64.b64encode(block.tobytes()).decode("ascii"), block.shape[1]


def repetitions(value: float) -> int | None:
    return None if math.isinf(value) else int(value)
