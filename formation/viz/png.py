"""A :class:`~formation.viz.chart.Chart` drawn by matplotlib, as PNG (``outputs.figure_format: png``).

The default figures are SVG (:mod:`formation.viz.svg`): importing matplotlib
costs longer than most simulations. PNG stays for whoever needs a raster
image; ``formation-run`` then draws it in a second process while the run
goes on (:mod:`formation.viz.figure_worker`).

matplotlib is imported inside the functions and only its object-oriented API
is used (``Figure`` + the Agg canvas): no pyplot, no global backend switch,
nothing opens a window.

Drawn for speed (a figure is a fifth of a second, not a second): the margins
are fixed in inches (:data:`MARGINS`) instead of matplotlib's constrained
layout, which draws every text twice to measure it; log-axis tick labels are
plain Unicode (``10⁻³``), not mathtext, whose parser costs a third of a second
to build; the title is plain text (a ``$`` in a scenario's name is a ``$``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

from .chart import Chart

__all__ = ["warm_up", "write", "write_job"]

#: Margins, inches, as matplotlib's constrained layout leaves them for these figures: the x tick
#: labels and the x label (bottom), the title (top), the right edge, ``gap`` between panels sharing
#: the x axis; the left margin is fitted to the y labels by :func:`_fit_left`.
MARGINS = {"right": 0.042, "bottom": 0.475, "top": 0.252, "gap": 0.132}
#: Outer padding, inches (constrained layout's ``w_pad``).
PAD = 0.04167
#: zlib level of the PNG files: 1 compresses a figure in a third of the time of the default 6,
#: for files about 10 % larger (the pixels are the same).
PNG_COMPRESSION = 1


def _figure(chart: Chart):
    from matplotlib.figure import Figure

    rows = max(1, len(chart.panels))
    width, figure_height = chart.width, chart.height
    figure = Figure(figsize=(width, figure_height))
    m = MARGINS
    panel = (figure_height - m["top"] - m["bottom"] - (rows - 1) * m["gap"]) / rows
    figure.subplots_adjust(
        left=0.1, right=1 - m["right"] / width,
        bottom=m["bottom"] / figure_height, top=1 - m["top"] / figure_height,
        hspace=m["gap"] / panel,
    )
    axes = figure.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return figure, axes


def _fit_left(figure, axes) -> None:
    """Set the left margin to the widest y tick label plus the ticks, the pads and the y label.

    What constrained layout finds by drawing the figure twice, measured on the
    labels alone (the tick labels the axis will draw, formatted now; the y
    labels' heights), with a renderer of one pixel.
    """
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import RendererAgg
    from matplotlib.font_manager import FontProperties

    dpi = figure.dpi
    renderer = RendererAgg(1, 1, dpi)
    tick_font = FontProperties(size=mpl.rcParams["ytick.labelsize"])
    label_font = FontProperties(size=mpl.rcParams["axes.labelsize"])

    def width(text: str, font) -> float:
        return renderer.get_text_width_height_descent(text, font, ismath=False)[0] / dpi if text else 0.0

    left = 0.0
    for axis in axes:
        low, high = sorted(axis.get_ylim())
        labels = []
        for locations, formatter in (
            (axis.yaxis.get_majorticklocs(), axis.yaxis.get_major_formatter()),
            (axis.yaxis.get_minorticklocs(), axis.yaxis.get_minor_formatter()),
        ):
            inside = [x for x in locations if low <= x <= high]
            labels += formatter.format_ticks(inside) if inside else []
        ticks = max((width(label, tick_font) for label in labels), default=0.0)
        ticks += (mpl.rcParams["ytick.major.size"] + mpl.rcParams["ytick.major.pad"]) / 72
        ylabel = axis.get_ylabel()
        if ylabel:  # a rotated line of text: its height, as matplotlib lays a line out (1.2 line spacing)
            ascent = renderer.get_text_width_height_descent("lp", label_font, ismath=False)[1] / dpi
            ticks += mpl.rcParams["axes.labelpad"] / 72 + ascent
        left = max(left, ticks)
    figure.subplots_adjust(left=(left + PAD) / figure.get_figwidth())


_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")
_MATHTEXT_POWER = re.compile(r"^\$\\mathdefault\{(-?)(?:([0-9.]+)\\times)?([0-9.]+)(?:\^\{(-?[0-9]+)\})?\}\$$")


def _plain_power(label: str) -> str:
    """``$\\mathdefault{2\\times10^{-3}}$`` (matplotlib's log tick label) as ``2×10⁻³``; others unchanged."""
    match = _MATHTEXT_POWER.match(label)
    if match is None:
        return label
    sign, coefficient, base, exponent = match.groups()
    text = ("−" if sign else "") + (f"{coefficient}×" if coefficient else "") + base
    return text + exponent.translate(_SUPERSCRIPT) if exponent is not None else text


def _log_y(axis) -> None:
    """A log y axis whose tick labels are matplotlib's own, as plain text (no mathtext parse)."""
    from matplotlib.ticker import LogFormatterSciNotation

    class PlainLogFormatter(LogFormatterSciNotation):
        def __call__(self, x, pos=None):
            return _plain_power(super().__call__(x, pos))

    axis.set_yscale("log")
    # the formatters log scale installs (matplotlib.scale.LogScale), labels made plain
    axis.yaxis.set_major_formatter(PlainLogFormatter(10))
    axis.yaxis.set_minor_formatter(PlainLogFormatter(10, labelOnlyBase=False))


def write(chart: Chart, path: str | Path, *, dpi: int = 120) -> Path:
    """Draw ``chart`` with matplotlib and save it as PNG at ``dpi``."""
    figure, axes = _figure(chart)
    for axis, panel in zip(axes, chart.panels):
        for line, colour in zip(panel.lines, panel.colours()):
            axis.plot(line.x, line.y, label=line.label or None, color=colour, linewidth=line.width,
                      linestyle="--" if line.dashed else "-")
        if panel.log:
            _log_y(axis)
        if panel.zero_line:
            axis.axhline(0.0, color="0.6", linewidth=0.6)
        if panel.ylabel:
            axis.set_ylabel(panel.ylabel)
        axis.grid(True, which="both" if panel.log else "major", alpha=0.3)
        if panel.legend_columns and any(line.label for line in panel.lines):
            axis.legend(loc="upper right", fontsize=panel.legend_size, ncol=panel.legend_columns)
        if panel.message:
            axis.text(0.5, 0.5, panel.message, ha="center", va="center", transform=axis.transAxes)
    if chart.title:
        # y=1.0 is where matplotlib puts it when no tick labels are on top (none are here); given, it skips
        # measuring the top axis' ticks to place it (the pixels are the same)
        axes[0].set_title(chart.title, parse_math=False, y=1.0)
    if chart.xlabel:
        axes[-1].set_xlabel(chart.xlabel)
    _fit_left(figure, figure.axes)
    path = Path(path)
    figure.savefig(path, dpi=dpi, pil_kwargs={"compress_level": PNG_COMPRESSION})
    return path


# -- the figure process (formation.viz.figure_worker) ----------------------------------------------


def warm_up() -> None:
    """Import matplotlib and load its font: what the first figure would otherwise wait for."""
    from matplotlib.backends.backend_agg import RendererAgg
    from matplotlib.figure import Figure  # noqa: F401 - imported to be ready
    from matplotlib.font_manager import FontProperties

    RendererAgg(1, 1, 100).get_text_width_height_descent("0", FontProperties(), ismath=False)


def write_job(job: Mapping) -> dict[str, Path]:
    """Each chart of a :func:`formation.viz.figure_worker.job` to its path; the paths by name."""
    return {name: write(chart, job["paths"][name], dpi=job["dpi"]) for name, chart in job["charts"].items()}
