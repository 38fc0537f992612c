"""Visualisation at the edge of the toolkit: matplotlib figures (PNG).

Nothing here is imported by the core, and matplotlib itself is imported only
when a figure is drawn (:mod:`formation.viz.plots`). A meshcat live view and
HTML replay are planned; meshcat is not imported anywhere yet.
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
