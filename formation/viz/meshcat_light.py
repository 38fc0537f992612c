"""meshcat's scene description (geometry, commands, paths, animations) without its package's top level.

``import meshcat`` runs the package's ``__init__``, which imports
``meshcat.visualizer`` (and with it zmq, PIL and IPython) and
``meshcat.servers`` (tornado): 0.4-0.6 s on a two-core machine, longer than
the paper's whole simulation. Drawing a scene needs none of that: it needs
the light modules ``meshcat.geometry``, ``meshcat.commands``,
``meshcat.path``, ``meshcat.animation`` and ``meshcat.transformations``
(NumPy and umsgpack only), the viewer's JavaScript file (read from the
installed package, :func:`formation.viz.page._viewer_js`), and something
that turns ``vis[path].set_object(...)`` into commands sent to a window.

* :func:`package` makes the installed ``meshcat`` package importable with
  its ``__init__`` not yet run: ``import meshcat.geometry`` then loads that
  module alone, and so does Pinocchio's ``MeshcatVisualizer`` (whose module
  does ``import meshcat``; ``import meshcat.geometry as mg``). The first use
  of anything else of the package (``meshcat.Visualizer``,
  ``meshcat.viewer_assets_path``, ...) runs its ``__init__`` at that moment
  (:func:`complete`), so any other code in the process sees meshcat as usual.
* :class:`Visualizer` is ``meshcat.Visualizer`` as far as a scene is
  concerned (its path indexing and its ``set_*`` methods, the same
  ``meshcat.commands`` objects handed to the same ``window.send``), without
  the server it would start: the commands, hence ``replay.html``, are the
  ones meshcat's own class gives (tests/test_replay_light.py compares them).
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import sys
import threading
import warnings
from types import ModuleType

import numpy as np

__all__ = ["Visualizer", "complete", "geometry", "package", "pinocchio_visualizer"]

_lock = threading.RLock()


def package() -> ModuleType:
    """The ``meshcat`` package in ``sys.modules``, its submodules importable, its ``__init__`` run only when needed.

    Already imported (by anyone): that module, as it is.

    Raises:
        ImportError: meshcat is not installed.
    """
    with _lock:
        module = sys.modules.get("meshcat")
        if module is not None:
            return module
        spec = importlib.util.find_spec("meshcat")
        if spec is None or spec.loader is None or not spec.submodule_search_locations:
            raise ImportError("meshcat is not installed")
        module = importlib.util.module_from_spec(spec)  # __path__, __spec__, __file__ set; nothing run

        def __getattr__(name: str):  # PEP 562: only for names the module does not hold yet
            if name.startswith("__"):
                raise AttributeError(name)
            if importlib.machinery.PathFinder.find_spec(name, module.__path__) is not None:
                # a submodule (``from . import transformations`` asks the package first): that module alone
                return importlib.import_module(f"meshcat.{name}")
            return getattr(complete(), name)

        module.__getattr__ = __getattr__
        sys.modules["meshcat"] = module
        return module


def complete() -> ModuleType:
    """``import meshcat`` in full (its ``__init__`` run): what a live server or a notebook needs.

    Without the DeprecationWarning pyzmq raises for meshcat's server module.
    """
    with _lock:
        module = package()
        if module.__dict__.pop("__getattr__", None) is not None:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", DeprecationWarning)
                    module.__spec__.loader.exec_module(module)  # the submodules already loaded are reused
            except BaseException:
                # leave no half-run package behind: a later import tries again from the start
                for name in [n for n in sys.modules if n == "meshcat" or n.startswith("meshcat.")]:
                    del sys.modules[name]
                raise
        return module


def geometry() -> ModuleType:
    """``meshcat.geometry`` (light)."""
    package()
    import meshcat.geometry

    return meshcat.geometry


def pinocchio_visualizer() -> type:
    """``pinocchio.visualize.MeshcatVisualizer``, its ``import meshcat`` given the light package."""
    package()
    from pinocchio.visualize import MeshcatVisualizer

    return MeshcatVisualizer


class Visualizer:
    """``meshcat.Visualizer(window=window)`` for drawing: ``vis[path]`` and the commands it sends to ``window``.

    The same path rules (``meshcat.path.Path``: ``/meshcat`` at the root, a
    leading ``/`` restarts from the top) and the same command objects as
    meshcat's class; ``window`` is anything with ``send(command)``
    (:class:`~formation.viz.page.PageRecorder`, :class:`~formation.viz.window.ZmqWindow`,
    :class:`~formation.viz.window.RecordingWindow`).
    """

    __slots__ = ("window", "path")

    def __init__(self, window, path=None) -> None:
        if path is None:
            package()
            from meshcat.path import Path

            path = Path(("meshcat",))
        self.window = window
        self.path = path

    def __getitem__(self, path: str) -> Visualizer:
        return Visualizer(self.window, self.path.append(path))

    def set_object(self, geometry, material=None):
        from meshcat.commands import SetObject

        return self.window.send(SetObject(geometry, material, self.path))

    def set_transform(self, matrix: np.ndarray = np.eye(4)):
        from meshcat.commands import SetTransform

        return self.window.send(SetTransform(matrix, self.path))

    def set_property(self, key: str, value):
        from meshcat.commands import SetProperty

        return self.window.send(SetProperty(key, value, self.path))

    def set_animation(self, animation, play: bool = True, repetitions: int = 1):
        from meshcat.commands import SetAnimation

        return self.window.send(SetAnimation(animation, play=play, repetitions=repetitions))

    def delete(self):
        from meshcat.commands import Delete

        return self.window.send(Delete(self.path))

    def get_image(self):
        """The window's capture (Pinocchio's ``MeshcatVisualizer`` looks for this method)."""
        return self.window.get_image()

    def url(self) -> str:
        return self.window.web_url

    def static_html(self) -> str:
        """The window's static export of its scene (``meshcat.Visualizer.static_html``)."""
        return self.window.get_scene()

    def close(self) -> None:
        self.window.close()

    def __repr__(self) -> str:
        return f"<Visualizer using: {self.window} at path: {self.path.lower()}>"
