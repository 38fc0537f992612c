"""Visualisation at the edge of the toolkit: matplotlib figures (PNG) and the meshcat browser view.

Nothing here is imported by the core. matplotlib is imported only when a
figure is drawn (:mod:`formation.viz.plots`), meshcat only when a scene is
drawn: :mod:`formation.viz.live` (the live view: :mod:`~formation.viz.server`,
:mod:`~formation.viz.scene`, :mod:`~formation.viz.stream`) and
:mod:`formation.viz.replay` (``replay.html``, ``formation-replay``); see
``docs/viewer.md``.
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
