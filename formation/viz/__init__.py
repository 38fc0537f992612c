"""Visualisation at the edge of the toolkit: the run's figures (SVG, or PNG) and the meshcat browser view.

Nothing here is imported by the core. A figure's content is described once
(:mod:`formation.viz.plots`, :mod:`formation.viz.chart`) and drawn as SVG by
:mod:`formation.viz.svg` (the default: NumPy only) or as PNG by
:mod:`formation.viz.png`, the only module that imports matplotlib. meshcat is
imported only when a scene is drawn, and then only its scene-description
modules (:mod:`formation.viz.meshcat_light`): :mod:`formation.viz.live` (the
live view: :mod:`~formation.viz.server`, :mod:`~formation.viz.scene`,
:mod:`~formation.viz.stream`) and :mod:`formation.viz.replay`
(``replay.html``, ``formation-replay``); see ``docs/viewer.md``.
"""

from .plots import (
    plot_formation_errors,
    plot_joints,
    plot_leader_error,
    plot_lyapunov,
    write_figures,
)

__all__ = [
    "plot_formation_errors",
    "plot_joints",
    "plot_leader_error",
    "plot_lyapunov",
    "write_figures",
]


def playback_speed(text: str) -> float:
    """``--speed`` of the viewers: a positive factor, or ``max`` (also ``inf``, ``fastest``) for no pacing."""
    import argparse
    import math

    if text.strip().lower() in ("inf", "max", "fastest"):
        return math.inf
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number or 'max', got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number or 'max', got {text!r}")
    return value
