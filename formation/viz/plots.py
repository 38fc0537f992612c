"""The paper's figures from a :class:`SimulationResult`, as PNG files, headless.

* :func:`plot_leader_error`: the leader's tracking error ``q_L − q_Ld`` per
  joint (cf. the paper's Fig. 3), linear and, below, ``|error|`` on a log scale
  so that the steady level (Theorem 3's ``c·Δt``) is visible;
* :func:`plot_formation_errors`: every edge's residual ``Δf_e`` (Fig. 4), one
  panel per edge;
* :func:`plot_lyapunov`: ``V(t)`` of eq. 16 (regulation);
* :func:`plot_joints`: every robot's joint angles with the leader's reference.

matplotlib is imported inside the functions and only its object-oriented API
is used (``Figure`` + the Agg canvas): no pyplot, no global backend switch,
nothing opens a window.

Drawn for speed (a figure is a fifth of a second, not a second): the margins
are fixed in inches (:data:`MARGINS`) instead of matplotlib's constrained
layout, which draws every text twice to measure it; log-axis tick labels are
plain Unicode (``10⁻³``), not mathtext, whose parser costs a third of a second
to build; the title is plain text (a ``$`` in a scenario's name is a ``$``).

This module imports nothing of formation (a result is read through its
attributes only): :mod:`formation.viz.figure_worker` loads it on its own, in a
process that needs neither Pinocchio nor the rest of the package.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # only read through its attributes (see the module docstring)
    from ..results import SimulationResult

#: Margins, inches, as matplotlib's constrained layout leaves them for these figures: the x tick
#: labels and the x label (bottom), the title (top), the right edge, ``gap`` between panels sharing
#: the x axis; the left margin is fitted to the y labels by :func:`_fit_left`.
MARGINS = {"right": 0.042, "bottom": 0.475, "top": 0.252, "gap": 0.132}
#: Outer padding, inches (constrained layout's ``w_pad``).
PAD = 0.04167


def _figure(rows: int, height: float = 2.4, width: float = 7.5):
    from matplotlib.figure import Figure

    figure_height = max(2.8, height * rows + 0.6)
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


#: zlib level of the PNG files: 1 compresses a figure in a third of the time of the default 6,
#: for files about 10 % larger (the pixels are the same).
PNG_COMPRESSION = 1


def _save(figure, path: str | Path, dpi: int) -> Path:
    _fit_left(figure, figure.axes)
    path = Path(path)
    figure.savefig(path, dpi=dpi, pil_kwargs={"compress_level": PNG_COMPRESSION})
    return path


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


def _title(axis, text: str) -> None:
    # y=1.0 is where matplotlib puts it when no tick labels are on top (none are here); given, it skips
    # measuring the top axis' ticks to place it (the pixels are the same)
    axis.set_title(text, parse_math=False, y=1.0)


def _clean(array: np.ndarray) -> np.ndarray:
    """Non-finite samples (a diverged run's last ones) become gaps."""
    out = np.array(array, dtype=float, copy=True)
    out[~np.isfinite(out)] = np.nan
    return out


def _status_note(result: SimulationResult) -> str:
    if result.status == "completed":
        return ""
    return f" [{result.status} at t = {result.time[-1]:.3f} s]" if len(result.time) else f" [{result.status}]"


def _joint_label(k: int, n: int) -> str:
    return f"joint {k + 1}" if n > 1 else "joint"


def plot_leader_error(result: SimulationResult, path: str | Path, *, dpi: int = 120, title: str = "") -> Path:
    """The leader's tracking error per joint, rad, against time, s (cf. Fig. 3)."""
    figure, (linear, logarithmic) = _figure(2)
    time = result.time
    error = _clean(result.leader_error)
    n = error.shape[1]
    for k in range(n):
        linear.plot(time, error[:, k], label=_joint_label(k, n))
        logarithmic.plot(time, np.where(np.abs(error[:, k]) > 0, np.abs(error[:, k]), np.nan), label=_joint_label(k, n))
    _log_y(logarithmic)
    linear.axhline(0.0, color="0.6", linewidth=0.6)
    linear.set_ylabel("q_L − q_Ld (rad)")
    linear.legend(loc="upper right", fontsize="small")
    _title(linear, f"{title}: leader {result.leader} tracking error{_status_note(result)}".lstrip(": "))
    logarithmic.set_ylabel("|q_L − q_Ld| (rad)")
    logarithmic.set_xlabel("time (s)")
    logarithmic.grid(True, which="both", alpha=0.3)
    linear.grid(True, alpha=0.3)
    return _save(figure, path, dpi)


def plot_formation_errors(
    result: SimulationResult,
    path: str | Path,
    *,
    units: Mapping[str, str] | None = None,
    row_labels: Mapping[str, Sequence[str]] | None = None,
    dpi: int = 120,
    title: str = "",
) -> Path:
    """Each edge's residual ``Δf_e`` per row against time (cf. Fig. 4); one panel per edge."""
    edges = result.edge_names
    figure, axes = _figure(max(1, len(edges)), height=1.8)
    units = units or {}
    row_labels = row_labels or {}
    for axis, edge in zip(axes, edges):
        residual = _clean(result.residual[edge])
        m = residual.shape[1]
        labels = list(row_labels.get(edge, ()))
        if len(labels) != m:
            labels = [f"row {k + 1}" for k in range(m)]
        for k in range(m):
            axis.plot(result.time, residual[:, k], label=labels[k])
        axis.axhline(0.0, color="0.6", linewidth=0.6)
        unit = units.get(edge, "")
        axis.set_ylabel(f"Δf {edge}" + (f" ({unit})" if unit else ""))
        axis.grid(True, alpha=0.3)
        if m > 1 or labels[0] != "row 1":
            axis.legend(loc="upper right", fontsize="x-small", ncol=min(m, 3))
    if not edges:
        axes[0].text(0.5, 0.5, "no edges", ha="center", va="center", transform=axes[0].transAxes)
    _title(axes[0], f"{title}: formation errors{_status_note(result)}".lstrip(": "))
    axes[-1].set_xlabel("time (s)")
    return _save(figure, path, dpi)


def plot_lyapunov(result: SimulationResult, path: str | Path, *, dpi: int = 120, title: str = "") -> Path:
    """``V(t)`` of eq. 16, J, against time, s (regulation; Theorem 1 says it never increases)."""
    if result.lyapunov is None:
        raise ValueError("this result has no Lyapunov function (only regulation records V(t))")
    figure, (axis,) = _figure(1, height=3.0)
    values = _clean(result.lyapunov)
    axis.plot(result.time, values)
    positive = values[np.isfinite(values)]
    if positive.size and positive.min() > 0 and positive.max() / positive.min() > 100:
        _log_y(axis)
    axis.set_ylabel("V (J)")
    axis.set_xlabel("time (s)")
    axis.grid(True, which="both", alpha=0.3)
    _title(axis, f"{title}: Lyapunov function V(t), eq. 16{_status_note(result)}".lstrip(": "))
    return _save(figure, path, dpi)


def plot_joints(result: SimulationResult, path: str | Path, *, dpi: int = 120, title: str = "") -> Path:
    """Every robot's joint angles, rad, with the leader's reference dashed; one panel per joint index."""
    n_max = max(q.shape[1] for q in result.q.values())
    figure, axes = _figure(n_max, height=2.0)
    for k, axis in enumerate(axes):
        for name, q in result.q.items():
            if q.shape[1] > k:
                axis.plot(result.time, _clean(q[:, k]), label=f"robot {name}", linewidth=1.0)
        if result.leader_reference.shape[1] > k:
            axis.plot(result.time, result.leader_reference[:, k], "k--", linewidth=0.8, label="q_Ld")
        axis.set_ylabel(f"q, joint {k + 1} (rad)")
        axis.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize="x-small", ncol=3)
    _title(axes[0], f"{title}: joint positions{_status_note(result)}".lstrip(": "))
    axes[-1].set_xlabel("time (s)")
    return _save(figure, path, dpi)


def write_figures(
    result: SimulationResult,
    directory: str | Path,
    *,
    units: Mapping[str, str] | None = None,
    row_labels: Mapping[str, Sequence[str]] | None = None,
    dpi: int = 120,
    title: str = "",
) -> dict[str, Path]:
    """Write every figure that applies into ``directory``; returns their paths by name."""
    directory = Path(directory)
    paths = {
        "leader_error": plot_leader_error(result, directory / "leader_error.png", dpi=dpi, title=title),
        "formation_errors": plot_formation_errors(
            result, directory / "formation_errors.png", units=units, row_labels=row_labels, dpi=dpi, title=title
        ),
        "joints": plot_joints(result, directory / "joints.png", dpi=dpi, title=title),
    }
    if result.lyapunov is not None:
        paths["lyapunov"] = plot_lyapunov(result, directory / "lyapunov.png", dpi=dpi, title=title)
    return paths


# -- the figure process (formation.viz.figure_worker) ----------------------------------------------


def warm_up() -> None:
    """Import matplotlib and load its font: what the first figure would otherwise wait for."""
    from matplotlib.backends.backend_agg import RendererAgg
    from matplotlib.figure import Figure  # noqa: F401 - imported to be ready
    from matplotlib.font_manager import FontProperties

    RendererAgg(1, 1, 100).get_text_width_height_descent("0", FontProperties(), ismath=False)


def write_job(job: Mapping) -> dict[str, Path]:
    """:func:`write_figures` of a job made by :func:`formation.viz.figure_worker.job` (plain arrays)."""
    from types import SimpleNamespace

    return write_figures(
        SimpleNamespace(**job["result"]),
        job["directory"],
        units=job["units"],
        row_labels=job["row_labels"],
        dpi=job["dpi"],
        title=job["title"],
    )
