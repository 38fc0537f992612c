"""A figure as data: stacked panels sharing one x axis, each holding line series.

What a figure shows is described once (:mod:`formation.viz.plots` builds a
:class:`Chart` per figure from a result) and drawn by either renderer:
:mod:`formation.viz.svg` (the default: our own, milliseconds, no import
beyond NumPy) or :mod:`formation.viz.png` (matplotlib). Nothing here
depends on a renderer, and everything pickles (the PNG renderer may run in
a second process, :mod:`formation.viz.figure_worker`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FORMATS", "PALETTE", "Chart", "Line", "Panel"]

#: Figure formats a run can write (``outputs.figure_format``).
FORMATS = ("svg", "png")

#: Line colours in order (matplotlib's default cycle, ``tab10``): a line without its own colour takes
#: the next one of its panel.
PALETTE = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
)


@dataclass(frozen=True, eq=False)  # arrays: compared by identity
class Line:
    """One series: ``y`` (n,) against ``x`` (n,); NaN or infinite entries are gaps (and, on a log axis, ``y <= 0``).

    ``colour``: a CSS colour, or ``None`` for the panel's next :data:`PALETTE` colour;
    ``width`` in points (1/72 in); ``dashed``: a dashed stroke.
    """

    x: np.ndarray
    y: np.ndarray
    label: str = ""
    colour: str | None = None
    width: float = 1.5
    dashed: bool = False

    def __post_init__(self) -> None:
        x = np.asarray(self.x, dtype=float).reshape(-1)
        y = np.asarray(self.y, dtype=float).reshape(-1)
        if x.shape != y.shape:
            raise ValueError(f"a line needs as many x as y values, got {x.shape[0]} and {y.shape[0]}")
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)


@dataclass(frozen=True)
class Panel:
    """One axes box: its lines, the y axis's label and scale (``log``), a zero line, a legend.

    ``legend_columns``: 0 for no legend, else the legend's columns (upper right corner);
    ``legend_size``: ``"small"`` or ``"x-small"`` text; ``message``: a text in the middle
    of the box (a panel with nothing to show says why).
    """

    lines: tuple[Line, ...] = ()
    ylabel: str = ""
    log: bool = False
    zero_line: bool = False
    legend_columns: int = 0
    legend_size: str = "small"
    message: str = ""

    def colours(self) -> list[str]:
        """Each line's colour: its own, or the next of :data:`PALETTE` (lines with their own colour take none)."""
        out, k = [], 0
        for line in self.lines:
            if line.colour is None:
                out.append(PALETTE[k % len(PALETTE)])
                k += 1
            else:
                out.append(line.colour)
        return out


@dataclass(frozen=True)
class Chart:
    """Panels stacked top to bottom, sharing the x axis (its label under the last), a title over the first.

    ``width`` and ``panel_height`` in inches; the figure's height is
    :attr:`height` (panels, plus room for the title and the x axis).
    """

    panels: tuple[Panel, ...]
    title: str = ""
    xlabel: str = "time (s)"
    width: float = 7.5
    panel_height: float = 2.4

    @property
    def height(self) -> float:
        """The figure's height, in."""
        return max(2.8, self.panel_height * len(self.panels) + 0.6)
