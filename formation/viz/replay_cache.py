"""The loaded scene of a ``replay.html`` kept between runs of one team at one initial pose.

A replay page is meshcat's viewer, the scene's commands at the run's initial
pose, each distinct mesh once, and the recorded motion
(:mod:`formation.viz.page`). Everything but the motion is the same for every
run of a team of fixed bases that starts from the same pose: a scenario run
again with other gains, another duration, another controller. Loading it costs
meshcat's import and Pinocchio's visualizers, a few times the paper's whole
simulation; a page whose loaded scene is here costs the motion only.

An entry is keyed by a hash of everything its content is made from
(:func:`entry_key`): the scene as pickled (models, geometry, edges, colours),
the initial pose, the edges' norms there, and the source of the code that
turns them into commands (formation's viewer modules, meshcat's geometry,
Pinocchio's meshcat visualizer), so that a changed scene, pose or library
misses and is loaded afresh. Teams that move are never cached: their floor
and camera are framed over the recorded motion. The page is the same bytes
whether its scene came from here or was loaded (a test holds them equal).

Entries live in ``replay/`` beside the compact meshes' folder
(:func:`formation.viz.meshes.cache_dir`, under ``FORMATION_CACHE_DIR``), each written whole (:mod:`formation.atomic`); at
most :data:`MAX_ENTRIES` are kept, the least recently used removed first.
``FORMATION_REPLAY_CACHE=0`` turns the cache off.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import time
from collections.abc import Mapping, Sequence
from importlib.util import find_spec
from pathlib import Path

import numpy as np

__all__ = ["MAX_ENTRIES", "CachedScene", "entry_key", "holds", "load", "save", "wanted"]

#: Entries kept (a meshed team's is about a megabyte).
MAX_ENTRIES = 32
#: ``FORMATION_REPLAY_CACHE=0``: every replay loads its scene.
VARIABLE = "FORMATION_REPLAY_CACHE"
#: formation's modules whose code makes a loaded scene's commands and meshes.
_OWN_SOURCES = ("framing.py", "meshes.py", "page.py", "posing.py", "scene.py", "view.py", "visuals.py", "window.py")


def wanted(environ=None) -> bool:
    """Whether to use the cache: unless ``FORMATION_REPLAY_CACHE`` is ``0`` (or ``false``, ``no``, ``off``)."""
    from .processes import wanted as variable_wanted

    return variable_wanted(VARIABLE, environ)


class CachedScene:
    """A loaded scene: meshcat's commands (as :class:`~formation.viz.page.PageRecorder` keeps them), the
    encoded meshes (:meth:`~formation.viz.meshes.MeshTable.encoded`) and the path of meshcat's viewer bundle."""

    def __init__(self, commands: list[dict], meshes: list[dict], viewer_js: str) -> None:
        self.commands, self.meshes, self.viewer_js = commands, meshes, viewer_js


def _source_files() -> list[Path]:
    here = Path(__file__).resolve().parent
    files = [here / name for name in _OWN_SOURCES]
    for package, names in (("meshcat", ("geometry.py",)), ("pinocchio", ("visualize/meshcat_visualizer.py",))):
        spec = find_spec(package)  # (a top-level package: found, not imported)
        if spec is not None and spec.submodule_search_locations:
            files += [Path(next(iter(spec.submodule_search_locations))) / name for name in names]
    return files


def entry_key(scene, initial: Mapping[str, np.ndarray] | None, norms: Sequence[float] | None) -> str:
    """The hash (hex SHA-256) of what a loaded scene is made from (see the module docstring)."""
    digest = hashlib.sha256(pickle.dumps(scene, protocol=pickle.HIGHEST_PROTOCOL))
    for name in sorted(initial or {}):
        digest.update(name.encode("utf-8"))
        digest.update(np.ascontiguousarray(initial[name], dtype="<f8").tobytes())
    digest.update(np.asarray([float("nan") if n is None else float(n) for n in (norms or [])], dtype="<f8").tobytes())
    for path in _source_files():
        digest.update(path.name.encode("utf-8"))
        try:
            digest.update(path.read_bytes())
        except OSError:
            digest.update(b"missing")
    return digest.hexdigest()


def _directory() -> Path:
    from .meshes import cache_dir

    return cache_dir().parent / "replay"  # (beside the meshes' folder)


def holds(key: str) -> bool:
    """Whether there is an entry ``key`` (:func:`load` may still find it damaged: a miss then)."""
    return (_directory() / f"{key}.json").is_file()


def load(key: str) -> CachedScene | None:
    """The entry ``key``, or ``None`` (none, unreadable, or its viewer bundle gone)."""
    path = _directory() / f"{key}.json"
    try:
        entry = json.loads(path.read_text(encoding="utf-8"))
        scene = CachedScene(entry["commands"], entry["meshes"], entry["viewer_js"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not Path(scene.viewer_js).is_file():
        return None
    _touch(path)  # recently used
    return scene


def _touch(path: Path) -> None:
    """``path``'s times set to now, to the nanosecond: the order of use (a file's own times come from the kernel's
    coarse clock, a few milliseconds a tick, so a save and a load within one tick tied, and the wrong entry went)."""
    now = time.time_ns()
    try:
        os.utime(path, ns=(now, now))
    except OSError:
        pass


def save(key: str, scene: CachedScene) -> None:
    """Keep ``scene`` as entry ``key`` (whole or not at all), then drop the least recently used past
    :data:`MAX_ENTRIES`. A cache that cannot be written is skipped: the replay does not need it."""
    from ..atomic import write_bytes_atomically

    directory = _directory()
    text = json.dumps({"commands": scene.commands, "meshes": scene.meshes, "viewer_js": scene.viewer_js},
                      separators=(",", ":"), allow_nan=False)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        write_bytes_atomically(directory / f"{key}.json", text.encode("utf-8"))
        _touch(directory / f"{key}.json")
        entries = sorted(directory.glob("*.json"), key=lambda p: p.stat().st_mtime, reverse=True)
        for stale in entries[MAX_ENTRIES:]:
            stale.unlink(missing_ok=True)
    except (OSError, ValueError):
        pass
