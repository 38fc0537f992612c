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
