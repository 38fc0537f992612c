"""The paper's figures of a run, drawn by matplotlib, as SVG (the default) or PNG.

* :func:`leader_error_figure`: the leader's tracking error ``q_L − q_Ld`` per
  joint (cf. the paper's Fig. 3), linear and, below, ``|error|`` on a log
  scale so that the steady level (Theorem 3's ``c·Δt``) is visible;
* :func:`formation_errors_figure`: every edge's residual ``Δf_e`` (Fig. 4),
  one panel per edge;
* :func:`lyapunov_figure`: ``V(t)`` of eq. 16 (regulation);
* :func:`joints_figure`: every robot's joint angles with the leader's reference.

:func:`write_figures` writes every figure that applies, :func:`save` one
figure in the format its file's extension names (:data:`FORMATS`).
``formation-run`` draws them in a second process while it simulates
(:mod:`formation.viz.figure_worker`): a :class:`FigureJob` holds what they
need, :class:`FigureData` the arrays of the result they read. What does not
depend on the data (each figure's panels, their ticks: a quarter of the
drawing) can be made first, while the run simulates (:func:`prepare`, from
the panels :func:`panel_counts` gives), and handed to the drawing
(``prepared``): the files are the same bytes.

A result is read through its attributes only (``time``, ``q``,
``residual``, ``edge_names``, ``leader``, ``leader_error``,
``leader_reference``, ``lyapunov``, ``status``): the functions typed as
taking a :class:`FigureData` take a
:class:`~formation.results.SimulationResult` as well.

matplotlib is imported inside the functions (importing this module costs
NumPy only) and only its object-oriented API is used: ``Figure`` and its
canvases, no pyplot, no global backend, nothing opens a window. For speed
(a figure costs a tenth of a second, not half a second) the margins are
fixed in inches, the left one fitted to the y labels (:func:`lay_out`),
instead of constrained layout, which draws every text twice to measure it;
log-axis tick labels are plain text (``10⁻³``) instead of mathtext, whose
parser costs a third of a second to build; the title is plain text (a ``$``
in a scenario's name is a ``$``). The SVG files are deterministic (no date,
fixed ids) and keep their text as text.
"""

from __future__ import annotations

import contextlib
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..atomic import atomic_path
from . import FIGURE_FORMATS as FORMATS

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "FORMATS",
    "FigureData",
    "FigureJob",
    "figure_paths",
    "figures",
    "formation_errors_figure",
    "joints_figure",
    "leader_error_figure",
    "lyapunov_figure",
    "new_figure",
    "panel_counts",
    "plot_formation_errors",
    "plot_joints",
    "plot_leader_error",
    "plot_lyapunov",
    "prepare",
    "save",
    "warm_up",
    "write_figures",
]

#: Width of a run's figures, in.
WIDTH = 7.5
#: Margins, inches: the x tick labels and the x label (bottom), the title (top), the right edge,
#: ``gap`` between panels sharing the x axis; the left margin is fitted by :func:`_fit_left`.
MARGINS = {"right": 0.042, "bottom": 0.475, "top": 0.252, "gap": 0.132}
#: Outer padding, inches (constrained layout's ``w_pad``).
PAD = 0.04167
#: zlib level of the PNG files: 1 compresses a figure in a third of the time of the default 6,
#: for files about 10 % larger (the pixels are the same).
PNG_COMPRESSION = 1
#: matplotlib settings of every saved figure: SVG text kept as text, SVG ids from a fixed salt.
RC = {"svg.fonttype": "none", "svg.hashsalt": "formation"}
#: Each figure's panel height, in (its panels stacked, sharing the time axis).
PANEL_HEIGHTS = {"leader_error": 2.4, "formation_errors": 1.8, "joints": 2.0, "lyapunov": 3.0}
#: Ticks :func:`prepare` makes on each panel's time and value axes: as many as a run's panels draw at
#: least (matplotlib makes the others while drawing; each costs a millisecond and a half).
PREPARED_TICKS = (8, 5)


# -- the figures' data -----------------------------------------------------------------------


@dataclass
class FigureData:
    """The arrays of a run that the figures read (time axis first; see :class:`~formation.results.SimulationResult`).

    It pickles without Pinocchio (the figure process imports NumPy and matplotlib only).
    """

    time: np.ndarray
    q: dict[str, np.ndarray]
    residual: dict[str, np.ndarray]
    edge_names: list[str]
    leader: str
    leader_error: np.ndarray
    leader_reference: np.ndarray
    lyapunov: np.ndarray | None
    status: str

    @classmethod
    def of(cls, result) -> FigureData:
        """The figures' arrays of ``result`` (a :class:`~formation.results.SimulationResult`), not copied."""
        return cls(
            result.time, dict(result.q), dict(result.residual), list(result.edge_names), result.leader,
            result.leader_error, result.leader_reference, result.lyapunov, result.status,
        )


@dataclass
class FigureJob:
    """Every figure of one run, to be written into ``directory`` as ``<name>.<figure_format>``.

    ``units``: each edge's residual unit; ``row_labels``: each edge's row names;
    ``title``: before each figure's own title; ``dpi``: PNG resolution.
    """

    data: FigureData
    directory: Path
    figure_format: str = "svg"
    units: dict[str, str] = field(default_factory=dict)
    row_labels: dict[str, list[str]] = field(default_factory=dict)
    title: str = ""
    dpi: int = 120

    @classmethod
    def of(cls, result, directory, figure_format: str = "svg", **options) -> FigureJob:
        """The job of ``result`` (a :class:`~formation.results.SimulationResult` or :class:`FigureData`).

        Raises:
            ValueError: an unknown figure format.
        """
        _check_format(figure_format)
        data = result if isinstance(result, FigureData) else FigureData.of(result)
        units = dict(options.pop("units", None) or {})
        rows = {edge: list(labels) for edge, labels in (options.pop("row_labels", None) or {}).items()}
        return cls(data, Path(directory), figure_format, units, rows, **options)

    @property
    def names(self) -> list[str]:
        """The figures this run gets (``lyapunov`` for regulation only)."""
        return _names(self.data)

    @property
    def panels(self) -> dict[str, int]:
        """How many panels each figure has (what its drawing costs, about in proportion)."""
        counts = panel_counts(
            len(self.data.edge_names), [q.shape[1] for q in self.data.q.values()], self.data.lyapunov is not None
        )
        return {name: counts[name] for name in self.names}

    def run(self, names: Sequence[str] | None = None, prepared: dict | None = None) -> dict[str, Path]:
        """Draw and write every figure (or those ``names``); their paths by name.

        ``prepared``: figures made ahead by :func:`prepare`, by name; those used are taken out.
        """
        return write_figures(
            self.data, self.directory, figure_format=self.figure_format, units=self.units,
            row_labels=self.row_labels, dpi=self.dpi, title=self.title, names=names, prepared=prepared,
        )


def panel_counts(edges: int, joints: Sequence[int], lyapunov: bool) -> dict[str, int]:
    """How many panels each figure of a run has: of ``edges`` edges, robots of ``joints`` joint positions each,
    ``lyapunov``: recording V(t) (regulation).

    >>> panel_counts(4, [2, 2, 2], lyapunov=False)
    {'leader_error': 2, 'formation_errors': 4, 'joints': 2}
    """
    counts = {"leader_error": 2, "formation_errors": max(1, edges), "joints": max(joints, default=1)}
    return counts | ({"lyapunov": 1} if lyapunov else {})


# -- what each figure shows --------------------------------------------------------------------


def _clean(array) -> np.ndarray:
    """Non-finite samples (a diverged run's last ones) become gaps."""
    out = np.array(array, dtype=float, copy=True)
    out[~np.isfinite(out)] = np.nan
    return out


def _title(title: str, what: str, result) -> str:
    note = ""
    if result.status != "completed":
        note = f" [{result.status} at t = {result.time[-1]:.3f} s]" if len(result.time) else f" [{result.status}]"
    return f"{title}: {what}{note}".lstrip(": ")


def _joint_label(k: int, n: int) -> str:
    return f"joint {k + 1}" if n > 1 else "joint"


def leader_error_figure(result: FigureData, *, title: str = "", canvas=None) -> Figure:
    """The leader's tracking error per joint, rad, against time, s (cf. Fig. 3); ``|error|`` on a log scale below.

    ``canvas``: the empty figure to draw in (:func:`prepare`; one of other panels is left unused).
    """
    error = _clean(result.leader_error)
    n = error.shape[1]
    with np.errstate(invalid="ignore"):
        magnitude = np.where(np.abs(error) > 0, np.abs(error), np.nan)
    figure, (linear, logarithmic) = _canvas("leader_error", 2, canvas)
    for k in range(n):
        linear.plot(result.time, error[:, k], label=_joint_label(k, n), linewidth=1.5)
        logarithmic.plot(result.time, magnitude[:, k], label=_joint_label(k, n), linewidth=1.5)
    _panel(linear, "q_L − q_Ld (rad)", zero_line=True, legend_columns=1, legend_size="small")
    _panel(logarithmic, "|q_L − q_Ld| (rad)", log=True)
    return lay_out(figure, _title(title, f"leader {result.leader} tracking error", result))


def formation_errors_figure(
    result: FigureData,
    *,
    units: Mapping[str, str] | None = None,
    row_labels: Mapping[str, Sequence[str]] | None = None,
    title: str = "",
    canvas=None,
) -> Figure:
    """Each edge's residual ``Δf_e`` per row against time (cf. Fig. 4); one panel per edge (unit: the constraint's).

    ``canvas``: as :func:`leader_error_figure`'s.
    """
    units, row_labels = units or {}, row_labels or {}
    edges = list(result.edge_names)
    figure, axes = _canvas("formation_errors", max(1, len(edges)), canvas)
    for axis, edge in zip(axes, edges):
        residual = _clean(result.residual[edge])
        m = residual.shape[1]
        labels = list(row_labels.get(edge, ()))
        if len(labels) != m:
            labels = [f"row {k + 1}" for k in range(m)]
        for k in range(m):
            axis.plot(result.time, residual[:, k], label=labels[k], linewidth=1.5)
        unit = units.get(edge, "")
        legend = m > 1 or labels[0] != "row 1"
        _panel(axis, f"Δf {edge}" + (f" ({unit})" if unit else ""), zero_line=True,
               legend_columns=min(m, 3) if legend else 0, legend_size="x-small")
    if not edges:
        axes[0].text(0.5, 0.5, "no edges", ha="center", va="center", transform=axes[0].transAxes)
        _panel(axes[0], "")
    return lay_out(figure, _title(title, "formation errors", result))


def lyapunov_figure(result: FigureData, *, title: str = "", canvas=None) -> Figure:
    """``V(t)`` of eq. 16, J, against time, s (regulation; Theorem 1 says it never increases).

    On a log scale when V stays positive and spans more than two decades. ``canvas``: as
    :func:`leader_error_figure`'s.

    Raises:
        ValueError: the result has no V(t) (only regulation records it).
    """
    if result.lyapunov is None:
        raise ValueError("this result has no Lyapunov function (only regulation records V(t))")
    values = _clean(result.lyapunov)
    positive = values[np.isfinite(values)]
    log = bool(positive.size and positive.min() > 0 and positive.max() / positive.min() > 100)
    figure, (axis,) = _canvas("lyapunov", 1, canvas)
    axis.plot(result.time, values, linewidth=1.5)
    _panel(axis, "V (J)", log=log)
    return lay_out(figure, _title(title, "Lyapunov function V(t), eq. 16", result))


def joints_figure(result: FigureData, *, title: str = "", canvas=None) -> Figure:
    """Every robot's joint angles, rad, with the leader's reference dashed; one panel per joint index.

    ``canvas``: as :func:`leader_error_figure`'s.
    """
    n_max = max(q.shape[1] for q in result.q.values())
    figure, axes = _canvas("joints", n_max, canvas)
    for k, axis in enumerate(axes):
        for name, q in result.q.items():
            if q.shape[1] > k:
                axis.plot(result.time, _clean(q[:, k]), label=f"robot {name}", linewidth=1.0)
        if result.leader_reference.shape[1] > k:
            axis.plot(result.time, result.leader_reference[:, k], "--", label="q_Ld", color="#000000", linewidth=0.8)
        _panel(axis, f"q, joint {k + 1} (rad)", legend_columns=3 if k == 0 else 0, legend_size="x-small")
    return lay_out(figure, _title(title, "joint positions", result))


def _names(result) -> list[str]:
    return ["leader_error", "formation_errors", "joints"] + (["lyapunov"] if result.lyapunov is not None else [])


def figures(
    result: FigureData,
    *,
    units: Mapping[str, str] | None = None,
    row_labels: Mapping[str, Sequence[str]] | None = None,
    title: str = "",
    names: Sequence[str] | None = None,
    prepared: dict | None = None,
) -> dict[str, Figure]:
    """Every figure that applies to ``result`` (or those of ``names``), by name (``lyapunov`` for regulation only).

    ``prepared``: empty figures by name (:func:`prepare`), each taken out as its figure is drawn (in it, where
    its panels fit).
    """
    prepared = {} if prepared is None else prepared
    draw = {
        "leader_error": lambda canvas: leader_error_figure(result, title=title, canvas=canvas),
        "formation_errors": lambda canvas: formation_errors_figure(
            result, units=units, row_labels=row_labels, title=title, canvas=canvas
        ),
        "joints": lambda canvas: joints_figure(result, title=title, canvas=canvas),
        "lyapunov": lambda canvas: lyapunov_figure(result, title=title, canvas=canvas),
    }
    return {name: draw[name](prepared.pop(name, None)) for name in _names(result) if names is None or name in names}


# -- drawing -----------------------------------------------------------------------------------


def new_figure(rows: int = 1, *, width: float = WIDTH, panel_height: float = 2.4, height: float | None = None):
    """A matplotlib ``Figure`` (no pyplot) of ``rows`` panels stacked, sharing their x axis; ``(figure, axes)``.

    ``width``, ``panel_height`` and ``height`` (default: the panels' and the
    margins') in inches; the panels sit in the margins of :data:`MARGINS`
    (:func:`lay_out` then fits the left one to the y labels).
    """
    from matplotlib.figure import Figure

    rows = max(1, int(rows))
    height = max(2.8, panel_height * rows + 0.6) if height is None else float(height)
    figure = Figure(figsize=(width, height))
    m = MARGINS
    panel = (height - m["top"] - m["bottom"] - (rows - 1) * m["gap"]) / rows
    figure.subplots_adjust(
        left=0.1, right=1 - m["right"] / width, bottom=m["bottom"] / height, top=1 - m["top"] / height,
        hspace=m["gap"] / panel,
    )
    axes = figure.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return figure, list(axes)


def prepare(panels: Mapping[str, int]) -> dict[str, tuple[Figure, list]]:
    """The empty figures of ``panels`` (panels by figure name, :func:`panel_counts`), by name: ``(figure, axes)``.

    What a figure costs before its data: the figure, its panels and their
    first ticks (:data:`PREPARED_TICKS`). Handed to :func:`figures` as
    ``prepared``, they are drawn in as the figures would have been made (the
    same bytes); a figure whose data turns out to need other panels is made anew.
    """
    canvases = {}
    for name, rows in panels.items():
        figure, axes = new_figure(rows, panel_height=PANEL_HEIGHTS[name])
        for axis in axes:
            axis.xaxis.get_major_ticks(PREPARED_TICKS[0])
            axis.yaxis.get_major_ticks(PREPARED_TICKS[1])
        canvases[name] = (figure, axes)
    return canvases


def _canvas(name: str, rows: int, canvas):
    """``canvas`` (a figure of :func:`prepare`) if it has ``rows`` panels, else a new figure of them."""
    if canvas is not None and len(canvas[1]) == rows:
        return canvas
    return new_figure(rows, panel_height=PANEL_HEIGHTS[name])


def _panel(axis, ylabel: str, *, log: bool = False, zero_line: bool = False, legend_columns: int = 0,
           legend_size: str = "small") -> None:
    """A panel's scale, zero line, grid, y label and legend (upper right, ``legend_columns`` columns; 0: none)."""
    if log:
        log_y(axis)
    if zero_line:
        axis.axhline(0.0, color="0.6", linewidth=0.6)
    if ylabel:
        axis.set_ylabel(ylabel)
    axis.grid(True, which="both" if log else "major", alpha=0.3)
    if legend_columns and any(not line.get_label().startswith("_") for line in axis.get_lines()):
        axis.legend(loc="upper right", fontsize=legend_size, ncol=legend_columns)


def lay_out(figure, title: str = "", xlabel: str = "time (s)", *, fit_right: bool = False):
    """The title (plain text) over the first panel, ``xlabel`` under the last, and the left margin fitted to the
    y labels (:func:`_fit_left`); with ``fit_right``, the right one widened where the last x tick label would
    reach past the figure's edge (an axis whose limits are not its data's: a histogram's)."""
    axes = figure.axes
    if title:
        # y=1.0 is where matplotlib puts it when no tick labels are on top (none are here); given, it skips
        # measuring the top axis' ticks to place it (the pixels are the same)
        axes[0].set_title(title, parse_math=False, y=1.0)
    axes[-1].set_xlabel(xlabel)
    _fit_left(figure, axes)
    if fit_right:
        _fit_right(figure, axes[-1])
    return figure


def _fit_left(figure, axes) -> None:
    """Set the left margin to the widest y tick label plus the ticks, the pads and the y label.

    What constrained layout finds by drawing the figure twice, measured on the
    labels alone (the tick labels the axis will draw, formatted now; the y
    labels' heights), with a renderer of one pixel.
    """
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import RendererAgg
    from matplotlib.font_manager import FontProperties

    renderer = RendererAgg(1, 1, figure.dpi)
    tick_font = FontProperties(size=mpl.rcParams["ytick.labelsize"])
    label_font = FontProperties(size=mpl.rcParams["axes.labelsize"])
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
        ticks = max((_text_inches(renderer, label, tick_font)[0] for label in labels), default=0.0)
        ticks += (mpl.rcParams["ytick.major.size"] + mpl.rcParams["ytick.major.pad"]) / 72
        if axis.get_ylabel():  # a rotated line of text: its height, as matplotlib lays a line out
            ascent = _text_inches(renderer, "lp", label_font)[1]
            ticks += mpl.rcParams["axes.labelpad"] / 72 + ascent
        left = max(left, ticks)
    figure.subplots_adjust(left=(left + PAD) / figure.get_figwidth())


def _fit_right(figure, axis) -> None:
    """Widen the right margin to hold half the last x tick label (centred on its tick), if it needs more
    than :data:`MARGINS`' ``right``; measured as :func:`_fit_left` measures."""
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import RendererAgg
    from matplotlib.font_manager import FontProperties

    low, high = sorted(axis.get_xlim())
    locations = [x for x in axis.xaxis.get_majorticklocs() if low <= x <= high]
    if not locations:
        return
    labels = axis.xaxis.get_major_formatter().format_ticks(locations)
    to_axes = axis.transAxes.inverted()
    fraction, label = max((to_axes.transform(axis.transData.transform((x, 0)))[0], text) for x, text in zip(locations, labels))
    if not label or fraction <= 0:
        return
    half = _text_inches(RendererAgg(1, 1, figure.dpi), label, FontProperties(size=mpl.rcParams["xtick.labelsize"]))[0] / 2
    width, box = figure.get_figwidth(), axis.get_position()
    room = (1 - box.x0 - fraction * box.width) * width - PAD  # inches from the tick to the edge, less the pad
    if half > room:  # narrow the axes by d: the tick moves left by fraction * d
        figure.subplots_adjust(right=box.x1 - (half - room) / fraction / width)


def _text_inches(renderer, text: str, font) -> tuple[float, float]:
    """``(width, height)`` of a line of plain text (no mathtext) as ``renderer`` lays it out, inches; ``(0, 0)``
    for no text."""
    if not text:
        return 0.0, 0.0
    width, height, _ = renderer.get_text_width_height_descent(text, font, ismath=False)
    return width / renderer.dpi, height / renderer.dpi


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


#: A log axis spanning more decades than this gets no minor ticks (each tick is a few matplotlib
#: artists: 70 of them cost a figure half its drawing time, for lines a decade's grid already gives).
MINOR_DECADES = 3.0


def log_y(axis) -> None:
    """A log y axis whose tick labels are matplotlib's own, as plain text (no mathtext parse).

    Call it once the panel's lines are drawn: whether it gets minor ticks
    depends on the decades their data spans (:data:`MINOR_DECADES`). A panel
    with no positive value to show stays linear (a log scale has nothing to
    place).
    """
    values = np.concatenate([np.asarray(line.get_ydata(), dtype=float) for line in axis.get_lines()] or [np.zeros(0)])
    log_scale(axis, "y", values)


def log_scale(axis, which: str, values) -> None:
    """Axis ``which`` (``"x"`` or ``"y"``) of ``axis`` on a log scale for ``values``, its tick labels
    matplotlib's own as plain text (``10⁻⁹``: no mathtext to parse, about 5 ms a label), no minor ticks
    past :data:`MINOR_DECADES`; left linear if no value is positive."""
    from matplotlib.ticker import LogFormatterSciNotation, NullLocator

    values = np.asarray(values, dtype=float)
    if not np.any(np.isfinite(values) & (values > 0)):
        return

    class PlainLogFormatter(LogFormatterSciNotation):
        def __call__(self, x, pos=None):
            return _plain_power(super().__call__(x, pos))

    getattr(axis, f"set_{which}scale")("log")
    ticks = getattr(axis, f"{which}axis")
    # the formatters log scale installs (matplotlib.scale.LogScale), labels made plain
    ticks.set_major_formatter(PlainLogFormatter(10))
    ticks.set_minor_formatter(PlainLogFormatter(10, labelOnlyBase=False))
    low, high = getattr(axis, f"get_{which}lim")()
    if low > 0 and np.log10(high / low) > MINOR_DECADES:
        ticks.set_minor_locator(NullLocator())


def _check_format(figure_format: str) -> None:
    if figure_format not in FORMATS:
        raise ValueError(f"unknown figure format {figure_format!r}; valid: {', '.join(FORMATS)}")


def save(figure, path: str | Path, *, dpi: int = 120) -> Path:
    """Write ``figure`` to ``path`` in the format its extension names (:data:`FORMATS`; PNG at ``dpi``).

    Raises:
        ValueError: another extension.
    """
    import matplotlib as mpl

    path = Path(path)
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in FORMATS:
        raise ValueError(f"a figure is written as {' or '.join('.' + f for f in FORMATS)}, not {path.name!r}")
    options: dict[str, Any] = (
        {"metadata": {"Date": None}} if suffix == "svg" else {"dpi": dpi, "pil_kwargs": {"compress_level": PNG_COMPRESSION}}
    )
    with mpl.rc_context(RC), atomic_path(path) as partial:  # whole or not at all (formation.atomic)
        figure.savefig(partial, format=suffix, **options)
    return path


def figure_paths(names, directory: str | Path, figure_format: str = "svg") -> dict[str, Path]:
    """``directory/<name>.<figure_format>`` for each name."""
    _check_format(figure_format)
    return {name: Path(directory) / f"{name}.{figure_format}" for name in names}


def write_figures(
    result: FigureData,
    directory: str | Path,
    *,
    figure_format: str = "svg",
    units: Mapping[str, str] | None = None,
    row_labels: Mapping[str, Sequence[str]] | None = None,
    dpi: int = 120,
    title: str = "",
    names: Sequence[str] | None = None,
    prepared: dict | None = None,
) -> dict[str, Path]:
    """Write every figure that applies (or those of ``names``) into ``directory`` as ``<name>.svg`` (or ``.png``);
    returns their paths by name. ``prepared``: as :func:`figures`'."""
    paths = figure_paths(_names(result), directory, figure_format)
    drawn = figures(result, units=units, row_labels=row_labels, title=title, names=names, prepared=prepared)
    return {name: save(figure, paths[name], dpi=dpi) for name, figure in drawn.items()}


def plot_leader_error(result: FigureData, path: str | Path, *, dpi: int = 120, title: str = "") -> Path:
    """:func:`leader_error_figure` written to ``path`` (``.svg`` or ``.png``)."""
    return save(leader_error_figure(result, title=title), path, dpi=dpi)


def plot_formation_errors(
    result: FigureData,
    path: str | Path,
    *,
    units: Mapping[str, str] | None = None,
    row_labels: Mapping[str, Sequence[str]] | None = None,
    dpi: int = 120,
    title: str = "",
) -> Path:
    """:func:`formation_errors_figure` written to ``path`` (``.svg`` or ``.png``)."""
    return save(formation_errors_figure(result, units=units, row_labels=row_labels, title=title), path, dpi=dpi)


def plot_lyapunov(result: FigureData, path: str | Path, *, dpi: int = 120, title: str = "") -> Path:
    """:func:`lyapunov_figure` written to ``path`` (``.svg`` or ``.png``)."""
    return save(lyapunov_figure(result, title=title), path, dpi=dpi)


def plot_joints(result: FigureData, path: str | Path, *, dpi: int = 120, title: str = "") -> Path:
    """:func:`joints_figure` written to ``path`` (``.svg`` or ``.png``)."""
    return save(joints_figure(result, title=title), path, dpi=dpi)


def warm_up() -> None:
    """Import matplotlib and what saving needs, and load its font: what the first figure would otherwise wait for.

    In a process that has not imported matplotlib yet (the figure process), its
    classes are defined without the signature and docstring matplotlib writes
    for each artist's ``set()`` (:func:`_without_set_docstrings`): a third of
    the import's time, for text that only ``help()`` shows.
    """
    with _without_set_docstrings():
        _import_for_figures()


@contextlib.contextmanager
def _without_set_docstrings():
    """While inside, a new ``Artist`` subclass gets no generated ``set()`` signature and docstring.

    matplotlib builds them at class creation (``Artist.__init_subclass__`` calls
    ``_update_set_signature_and_docstring``, which inspects every setter), which
    is most of the cost of importing ``matplotlib.figure``; drawing never reads
    them. The subclass still gets its own ``set`` marked as generated, as
    matplotlib does, so its subclasses are made as they would be. Only where
    matplotlib is not imported yet, and only if it has that hook; the hook is
    put back on the way out.
    """
    if "matplotlib" in sys.modules:
        yield
        return
    import matplotlib.artist as artist

    original = artist.Artist.__dict__.get("_update_set_signature_and_docstring")
    if original is None:
        yield
        return

    def mark_only(cls) -> None:
        cls.set._autogenerated_signature = True

    artist.Artist._update_set_signature_and_docstring = classmethod(mark_only)
    try:
        yield
    finally:
        artist.Artist._update_set_signature_and_docstring = original


def _import_for_figures() -> None:
    import matplotlib.backends.backend_agg  # noqa: F401 - imported to be ready
    import matplotlib.backends.backend_svg  # noqa: F401
    from matplotlib.backends.backend_agg import RendererAgg
    from matplotlib.figure import Figure  # noqa: F401
    from matplotlib.font_manager import FontProperties

    RendererAgg(1, 1, 100).get_text_width_height_descent("0", FontProperties(), ismath=False)
