"""replay.html without meshcat's top level: the same page as meshcat's own ``Visualizer`` gives, and no IPython, zmq or tornado.

Each case runs in a fresh interpreter (this one has meshcat imported in full
by other tests): it writes the replay the way ``formation-run`` does
(:mod:`formation.viz.meshcat_light`), notes which heavy modules were loaded,
then imports meshcat in full and writes the same replay through
``meshcat.Visualizer``, the code path before. The two pages must be the same
byte for byte except for meshcat's UUIDs (``uuid1``: a new one per object and
per run), which are numbered in order of appearance on both sides.
"""

from __future__ import annotations

import base64
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import umsgpack

ROOT = Path(__file__).resolve().parent.parent

_SCRIPT = r"""
import json, sys
from formation.runner import _simulate
from formation.scenario import build, load_scenario
from formation.viz.replay import replay_html
from formation.viz.scene import FormationScene

built = build(load_scenario(sys.argv[1]).with_duration(float(sys.argv[2])))
result = _simulate(built, [], "auto")
scene = FormationScene.from_built(built, stand_ins=True)  # as run_scenario draws a replay
light = replay_html(scene, result, title="t")
heavy = sorted(m for m in ("IPython", "zmq", "tornado", "PIL", "meshcat.visualizer", "meshcat.servers") if m in sys.modules)

import meshcat  # in full now (the package's __init__ runs on first use)
import formation.viz.window as window

window.visualizer = lambda w: meshcat.Visualizer(window=w)  # meshcat's own class, as before
scene = FormationScene.from_built(built, stand_ins=True)
full = replay_html(scene, result, title="t")
assert "meshcat.visualizer" in sys.modules
json.dump({"heavy": heavy, "light": light, "full": full}, sys.stdout)
"""

_UUID = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")


def normalised(html: str) -> tuple[str, str]:
    """The page with its data replaced by a marker, and the data (packed commands decoded) with UUIDs numbered."""
    match = re.search(r"const FORMATION_REPLAY = (\{.*?\});\n", html, re.S)
    template = html[: match.start(1)] + "DATA" + html[match.end(1):]
    data = json.loads(match.group(1).replace("<\\/", "</"))

    def plain(value):  # msgpack extensions (typed arrays): their type and bytes
        return [value.type, value.data.hex()] if isinstance(value, umsgpack.Ext) else repr(value)

    for command in data["commands"]:
        if "packed" in command:
            command["packed"] = umsgpack.unpackb(base64.b64decode(command["packed"]))
    text = json.dumps(data, default=plain, sort_keys=False)
    numbers: dict[str, str] = {}
    text = _UUID.sub(lambda m: numbers.setdefault(m.group(0), f"uuid{len(numbers)}"), text)
    return template, text


@pytest.mark.parametrize("scenario, duration", [("paper", 0.5), ("z1_row", 0.2)])
def test_replay_is_meshcat_s_page_without_its_heavy_imports(scenario, duration, tmp_path):
    env = {**os.environ, "FORMATION_CACHE_DIR": str(tmp_path / "cache")}
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT, str(ROOT / "scenarios" / f"{scenario}.yaml"), str(duration)],
        capture_output=True, text=True, timeout=300, env=env, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    assert out["heavy"] == []
    light, full = normalised(out["light"]), normalised(out["full"])
    assert light[0] == full[0]  # the viewer's script and the page around the data: byte for byte
    assert light[1] == full[1]  # every command, mesh and motion value
    commands = json.loads(light[1])["commands"]
    assert sum("packed" in c for c in commands) > 20
    assert "uuid0" in light[1]


def test_the_light_package_completes_on_first_use_of_the_rest():
    """After the light import, ``meshcat.Visualizer`` (and the rest of the package) works as usual."""
    code = (
        "import sys\n"
        "from formation.viz.meshcat_light import geometry, package\n"
        "mg = geometry(); assert 'meshcat.visualizer' not in sys.modules\n"
        "import meshcat\n"
        "assert meshcat is package() and meshcat.geometry is mg\n"
        "from meshcat import Visualizer\n"
        "assert 'meshcat.visualizer' in sys.modules and meshcat.Visualizer is Visualizer\n"
        "print(meshcat.viewer_assets_path().endswith('viewer'), hasattr(meshcat, 'servers'))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split() == ["True", "True"]
