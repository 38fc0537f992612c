"""Replays: ``replay.html`` (offline, self-contained) and ``formation-replay DIR`` (live).

``replay.html`` is the page meshcat's static export makes (``Visualizer.static_html()``:
the viewer's JavaScript, three.js included, inlined, then every scene
command), written by :mod:`formation.viz.page`: each distinct mesh embedded
once (:mod:`formation.viz.meshes`: quantised, decimated to a budget) and
the motion as float32 arrays from which the page builds meshcat's
``set_animation`` command. It opens from disk with no server and no
network, and plays (looping) at real time; meshcat's "Animations" controls
pause, scrub and change its speed.

``formation-replay DIR`` re-opens a saved run (``DIR/result.npz`` and
``DIR/scene.json``, both written by every ``formation-run``) in the live
viewer, on 127.0.0.1 unless ``--host`` says otherwise, until Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from . import playback_speed
from .server import DEFAULT_HOST, ViewerError

__all__ = [
    "REPLAY_NODE_LIMIT", "ReplayPage", "first_pose", "in_cache", "load_run_scene", "main", "replay_html", "write_replay",
]

#: Teams with more moving parts than this get no replay.html.
REPLAY_NODE_LIMIT = 2000

PROG = "formation-replay"


class ReplayPage:
    """``replay.html`` in two steps: the scene loaded at the run's initial pose (before the run), then its motion.

    The first step (this constructor) sends every object into a
    :class:`~formation.viz.page.PageRecorder` (each distinct mesh into a
    :class:`~formation.viz.meshes.MeshTable`: ``meshes``, a new one by
    default) and poses the robots at ``initial`` (joint positions by robot
    name; missing: zeros), the edges coloured by ``norms`` (the sizes of
    their residuals there; default: from the scene's constraints); the
    second (:meth:`html`) samples the recorded motion and makes the page.
    The replay process (:mod:`formation.viz.replay_worker`) takes the first
    step while the run simulates, with ``cache``: a team of fixed bases whose
    scene was loaded at this pose before takes it from
    :mod:`formation.viz.replay_cache` (meshcat is not even imported; the page
    is the same bytes), any other is loaded (:func:`warm_up` first) and kept there.

    Raises:
        ViewerError: the team is beyond :data:`REPLAY_NODE_LIMIT` or meshcat rejected a command.
    """

    def __init__(self, scene, initial=None, *, title: str = "", meshes=None, norms=None, cache: bool = False) -> None:
        from .posing import Poser

        if scene.node_count > REPLAY_NODE_LIMIT:
            raise ViewerError(
                f"{scene.node_count} moving parts exceed the replay's limit of {REPLAY_NODE_LIMIT}"
            )
        self.scene = scene
        self.title = title
        poser = Poser(scene)
        key = _cache_key(scene, poser, initial, norms) if cache and meshes is None else None
        self._kept = None  # the scene loaded here as kept in the cache (its meshes encoded once, for the page too)
        if key is not None:
            from . import replay_cache

            self.loaded = replay_cache.load(key)
            if self.loaded is not None:  # the scene's commands as loaded before: the motion's poses only
                self.view = _Poses(scene, poser)
                return
        self.loaded = None
        if cache:
            warm_up()  # (the replay process imports meshcat only for a scene it has to load)
        self._load(scene, initial, meshes, norms)
        if key is not None:
            from . import replay_cache
            from .page import viewer_js_path

            self._kept = replay_cache.CachedScene(self.window.commands, self.table.encoded(), str(viewer_js_path()))
            replay_cache.save(key, self._kept)

    def _load(self, scene, initial, meshes, norms) -> None:
        from .meshes import MeshTable
        from .page import PageRecorder
        from .view import SceneView
        from .window import visualizer

        self.window = PageRecorder()
        self.table = MeshTable() if meshes is None else meshes
        self.view = SceneView(scene, visualizer(self.window), meshes=self.table)
        self.view.load(initial, norms=norms)

    def html(self, times, q, residual, *, speed: float = 1.0) -> str:
        """The page of the motion ``q[name]`` (T, n) at ``times`` (T,), edges coloured by ``residual[edge]`` (T, m).

        No sample at all gives the page of the initial pose, still.
        """
        from .motion import animation_fps, motion
        from .page import page_html

        if self.loaded is None:
            self.view.frame_motion(times, q)  # a team on moving roots: the floor and camera over the whole run
        duration = float(times[-1] - times[0]) if len(times) else 0.0
        animated, frames = motion(self.view, times, q, residual, fps=animation_fps(self.scene, duration), speed=speed)
        content = self.loaded or self._kept
        commands, meshes, viewer_js = (
            (content.commands, content.meshes, content.viewer_js) if content is not None
            else (self.window.commands, self.table.encoded(), None)
        )
        return page_html(commands, meshes, animated if frames else None, title=self.title or "MeshCat", viewer_js=viewer_js)


def in_cache(scene, initial=None, norms=None) -> bool:
    """Whether ``ReplayPage(scene, initial, norms=norms, cache=True)`` takes its scene from
    :mod:`formation.viz.replay_cache` (its page then costs the motion only, and no meshcat)."""
    from . import replay_cache
    from .posing import Poser

    key = _cache_key(scene, Poser(scene), initial, norms)
    return key is not None and replay_cache.holds(key)


def _cache_key(scene, poser, initial, norms) -> str | None:
    """The scene's key in the replay cache; ``None`` for one never kept (a team that moves, the cache off)."""
    from . import replay_cache

    if poser.moving or not replay_cache.wanted():
        return None
    return replay_cache.entry_key(scene, initial, norms)


class _Poses:
    """What :func:`formation.viz.motion.motion` reads of a :class:`~formation.viz.view.SceneView`: the scene,
    its poser, the edges' node paths and colour bins (a page whose scene came from the cache draws nothing)."""

    def __init__(self, scene, poser) -> None:
        self.scene, self.poser = scene, poser
        self.edge_paths = [e[0] for e in poser.edges]
        self.colour_bin = poser.colour_bin


def first_pose(result) -> dict | None:
    """Each robot's first recorded joint positions (``None``: the result kept no sample)."""
    return {name: series[0] for name, series in result.q.items()} if len(result.time) else None


def replay_html(scene, result, *, speed: float = 1.0, title: str = "", meshes=None, initial=None) -> str:
    """The self-contained HTML replay of ``result`` (a :class:`~formation.results.SimulationResult`).

    The page is built by :func:`formation.viz.page.page_html`: the scene's
    commands as meshcat sends them, each distinct mesh once
    (``meshes``: a :class:`~formation.viz.meshes.MeshTable`, a new one by
    default), the motion as float32 arrays (see :class:`ReplayPage`). The
    robots are first posed at ``initial`` (joint positions by robot name;
    default: the first sample).

    Raises:
        ViewerError: the team is beyond :data:`REPLAY_NODE_LIMIT` or meshcat rejected a command.
    """
    page = ReplayPage(scene, first_pose(result) if initial is None else initial, title=title, meshes=meshes)
    return page.html(result.time, result.q, result.residual, speed=speed)


def write_replay(scene, result, path: str | Path, *, title: str = "", initial=None) -> Path:
    """Write :func:`replay_html` to ``path``, whole (:func:`formation.atomic.atomic_path`)."""
    from ..atomic import atomic_path

    path = Path(path)
    text = replay_html(scene, result, title=title, initial=initial)
    with atomic_path(path) as partial:
        partial.write_text(text, encoding="utf-8")
    return path


def warm_up() -> None:
    """Import what a replay needs (meshcat, Pinocchio's meshcat visualizer, the page): what the first one would wait for.

    ``pinocchio.visualize`` imports each of its visualizers, and tries viser's by
    importing trimesh first (a tenth of a second of CPU) even where viser is not
    installed; there, trimesh is kept out of that one import (it then fails at
    once, and viser's visualizer is skipped as it would be anyway). A later
    ``import trimesh`` (a mesh read for the first time) loads it as usual. Called
    in the replay process only (a page made with ``cache``), before any other
    thread could import trimesh.
    """
    from importlib.util import find_spec

    skip = "pinocchio.visualize" not in sys.modules and "trimesh" not in sys.modules and find_spec("viser") is None
    if skip:
        sys.modules["trimesh"] = None  # type: ignore[assignment] - `import trimesh` raises ImportError
    try:
        from pinocchio.visualize import MeshcatVisualizer  # noqa: F401
    finally:
        if skip and sys.modules.get("trimesh", 0) is None:
            del sys.modules["trimesh"]

    from . import meshes, motion, page, view  # noqa: F401
    from .window import import_meshcat

    import_meshcat()


def load_run_scene(directory: Path):
    """The scene of a saved run: ``scene.json``, or else the scenario file named in ``summary.json``."""
    from .scene import FormationScene

    saved = directory / "scene.json"
    if saved.is_file():
        return FormationScene.load(saved)
    summary = directory / "summary.json"
    candidates = []
    if summary.is_file():
        try:
            file = json.loads(summary.read_text(encoding="utf-8"))["scenario"]["file"]
            if file:
                candidates.append(Path(file))
        except (OSError, ValueError, KeyError, TypeError):
            pass
    candidates.append(directory / "scenario.yaml")
    from ..errors import FormationError
    from ..scenario import build, load_scenario

    problems = []
    for candidate in candidates:
        if not candidate.is_file():
            continue
        try:
            return FormationScene.from_built(build(load_scenario(candidate)))
        except FormationError as error:
            problems.append(str(error))
    detail = "; ".join(problems) if problems else "no scene.json and no scenario file"
    raise ViewerError(f"cannot rebuild the robots of the run in {directory}: {detail}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description=(
            "Re-open a saved formation-run output directory (result.npz, scene.json) in the live "
            "meshcat viewer; the run plays in a loop until Ctrl-C."
        ),
        epilog="exit codes: 0 stopped with Ctrl-C, 2 the directory is not a saved run or the viewer did not start.",
    )
    parser.add_argument("directory", metavar="DIR", help="a formation-run output directory")
    parser.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help=f"address the viewer listens on (default {DEFAULT_HOST}: loopback only)",
    )
    parser.add_argument(
        "--speed", type=playback_speed, default=1.0, metavar="F", help="playback speed, simulated s per s (default 1)"
    )
    parser.add_argument("--once", action="store_true", help="play once instead of looping")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``formation-replay``."""
    import signal
    import threading

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)

    def fail(message: str) -> int:
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return 2

    from ..errors import FormationError
    from ..results import SimulationResult
    from .live import LiveView

    directory = Path(args.directory)
    if not (directory / "result.npz").is_file():
        return fail(f"{directory} is not a saved run (no result.npz)")
    live = None
    try:
        result = SimulationResult.load(directory / "result.npz")
        scene = load_run_scene(directory)
        live = LiveView(host=args.host, speed=args.speed, log=lambda m: print(f"{PROG}: {m}", file=sys.stderr))
        url = live.start()
        live.attach(scene, first_pose(result))
        frames = live.show_replay(result, loop=not args.once)
        print(f"viewer: {url}", flush=True)
        print(
            f"{PROG}: {directory}: {frames} frames of {result.status} run "
            f"(t = {result.time[0] if len(result.time) else 0:.2f} to {result.time[-1] if len(result.time) else 0:.2f} s) "
            "playing; Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )
        live.serve_forever()
    except KeyboardInterrupt:
        pass
    except (FormationError, OSError, ValueError, KeyError) as error:
        return fail(str(error))
    finally:
        if live is not None:
            live.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
