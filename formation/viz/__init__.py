"""Visualisation at the edge of the toolkit: the run's figures (matplotlib) and the meshcat browser view.

Nothing here is imported by the core, and importing this package imports
nothing else: matplotlib comes with the first figure
(:mod:`formation.viz.figures`; ``formation-run`` draws them in a second
process, :mod:`formation.viz.figure_worker`), meshcat with the first scene
drawn (:mod:`formation.viz.live`: the live view, with
:mod:`~formation.viz.server`, :mod:`~formation.viz.view`,
:mod:`~formation.viz.stream`; :mod:`formation.viz.replay`: ``replay.html``
and ``formation-replay``); see ``docs/viewer.md``.
"""

from __future__ import annotations

__all__ = [
    "FIGURE_FORMATS",
    "playback_speed",
    "plot_formation_errors",
    "plot_joints",
    "plot_leader_error",
    "plot_lyapunov",
    "write_figures",
]

#: Figure formats a run can write (``outputs.figure_format``), both drawn by matplotlib.
FIGURE_FORMATS = ("svg", "png")

_FIGURES = ("plot_formation_errors", "plot_joints", "plot_leader_error", "plot_lyapunov", "write_figures")


def __getattr__(name: str):  # PEP 562: the figures' functions, imported on first use
    if name in _FIGURES:
        from . import figures

        return getattr(figures, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def playback_speed(text: str) -> float:
    """``--speed`` of the viewers: a positive factor, or ``max`` (also ``inf``, ``fastest``) for no pacing."""
    import math

    from ..arguments import checked_number

    if text.strip().lower() in ("inf", "max", "fastest"):
        return math.inf
    return checked_number(text, float, lambda value: value > 0, "a positive number or 'max'")
