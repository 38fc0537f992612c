"""The paper's figures of a :class:`SimulationResult`: what each shows, described once, written as SVG or PNG.

* :func:`leader_error_chart`: the leader's tracking error ``q_L − q_Ld`` per
  joint (cf. the paper's Fig. 3), linear and, below, ``|error|`` on a log scale
  so that the steady level (Theorem 3's ``c·Δt``) is visible;
* :func:`formation_errors_chart`: every edge's residual ``Δf_e`` (Fig. 4), one
  panel per edge;
* :func:`lyapunov_chart`: ``V(t)`` of eq. 16 (regulation);
* :func:`joints_chart`: every robot's joint angles with the leader's reference.

Each is a renderer-agnostic :class:`~formation.viz.chart.Chart` (panels,
lines, scales, labels), drawn by :func:`draw` according to the file's
extension: ``.svg`` by :mod:`formation.viz.svg` (the default of a run,
``outputs.figure_format``: milliseconds, no matplotlib), ``.png`` by
:mod:`formation.viz.png` (matplotlib). :func:`write_figures` writes every
figure that applies; ``plot_leader_error`` and its siblings write one.

A result is read through its attributes only (``time``, ``q``, ``residual``,
``edge_names``, ``leader``, ``leader_error``, ``leader_reference``,
``lyapunov``, ``status``), so plain arrays do as well.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .chart import FORMATS, Chart, Line, Panel

if TYPE_CHECKING:  # only read through its attributes (see the module docstring)
    from ..results import SimulationResult

__all__ = [
    "charts",
    "draw",
    "draw_all",
    "figure_paths",
    "formation_errors_chart",
    "joints_chart",
    "leader_error_chart",
    "lyapunov_chart",
    "plot_formation_errors",
    "plot_joints",
    "plot_leader_error",
    "plot_lyapunov",
    "write_figures",
]


def _clean(array: np.ndarray) -> np.ndarray:
    """Non-finite samples (a diverged run's last ones) become gaps."""
    out = np.array(array, dtype=float, copy=True)
    out[~np.isfinite(out)] = np.nan
    return out


def _status_note(result: SimulationResult) -> str:
    if result.status == "completed":
        return ""
    return f" [{result.status} at t = {result.time[-1]:.3f} s]" if len(result.time) else f" [{result.status}]"


def _title(title: str, what: str, result: SimulationResult) -> str:
    return f"{title}: {what}{_status_note(result)}".lstrip(": ")


def _joint_label(k: int, n: int) -> str:
    return f"joint {k + 1}" if n > 1 else "joint"


# -- what each figure shows ----------------------------------------------------------------------


def leader_error_chart(result: SimulationResult, *, title: str = "") -> Chart:
    """The leader's tracking error per joint, rad, against time, s (cf. Fig. 3); ``|error|`` on a log scale below."""
    time = result.time
    error = _clean(result.leader_error)
    n = error.shape[1]
    with np.errstate(invalid="ignore"):
        magnitude = np.where(np.abs(error) > 0, np.abs(error), np.nan)
    linear = Panel(
        tuple(Line(time, error[:, k], _joint_label(k, n)) for k in range(n)),
        ylabel="q_L − q_Ld (rad)", zero_line=True, legend_columns=1, legend_size="small",
    )
    logarithmic = Panel(
        tuple(Line(time, magnitude[:, k], _joint_label(k, n)) for k in range(n)),
        ylabel="|q_L − q_Ld| (rad)", log=True,
    )
    return Chart((linear, logarithmic), title=_title(title, f"leader {result.leader} tracking error", result))


def formation_errors_chart(
    result: SimulationResult,
    *,
    units: Mapping[str, str] | None = None,
    row_labels: Mapping[str, Sequence[str]] | None = None,
    title: str = "",
) -> Chart:
    """Each edge's residual ``Δf_e`` per row against time (cf. Fig. 4); one panel per edge (unit: the constraint's)."""
    units = units or {}
    row_labels = row_labels or {}
    panels = []
    for edge in result.edge_names:
        residual = _clean(result.residual[edge])
        m = residual.shape[1]
        labels = list(row_labels.get(edge, ()))
        if len(labels) != m:
            labels = [f"row {k + 1}" for k in range(m)]
        unit = units.get(edge, "")
        legend = m > 1 or labels[0] != "row 1"
        panels.append(Panel(
            tuple(Line(result.time, residual[:, k], labels[k]) for k in range(m)),
            ylabel=f"Δf {edge}" + (f" ({unit})" if unit else ""), zero_line=True,
            legend_columns=min(m, 3) if legend else 0, legend_size="x-small",
        ))
    if not panels:
        panels.append(Panel(message="no edges"))
    return Chart(tuple(panels), title=_title(title, "formation errors", result), panel_height=1.8)


def lyapunov_chart(result: SimulationResult, *, title: str = "") -> Chart:
    """``V(t)`` of eq. 16, J, against time, s (regulation; Theorem 1 says it never increases).

    On a log scale when V stays positive and spans more than two decades.

    Raises:
        ValueError: the result has no V(t) (only regulation records it).
    """
    if result.lyapunov is None:
        raise ValueError("this result has no Lyapunov function (only regulation records V(t))")
    values = _clean(result.lyapunov)
    positive = values[np.isfinite(values)]
    log = bool(positive.size and positive.min() > 0 and positive.max() / positive.min() > 100)
    panel = Panel((Line(result.time, values),), ylabel="V (J)", log=log)
    return Chart((panel,), title=_title(title, "Lyapunov function V(t), eq. 16", result), panel_height=3.0)


def joints_chart(result: SimulationResult, *, title: str = "") -> Chart:
    """Every robot's joint angles, rad, with the leader's reference dashed; one panel per joint index."""
    n_max = max(q.shape[1] for q in result.q.values())
    panels = []
    for k in range(n_max):
        lines = [
            Line(result.time, _clean(q[:, k]), f"robot {name}", width=1.0)
            for name, q in result.q.items()
            if q.shape[1] > k
        ]
        if result.leader_reference.shape[1] > k:
            lines.append(Line(result.time, result.leader_reference[:, k], "q_Ld", colour="#000000", width=0.8, dashed=True))
        panels.append(Panel(tuple(lines), ylabel=f"q, joint {k + 1} (rad)", legend_columns=3 if k == 0 else 0, legend_size="x-small"))
    return Chart(tuple(panels), title=_title(title, "joint positions", result), panel_height=2.0)


def charts(
    result: SimulationResult,
    *,
    units: Mapping[str, str] | None = None,
    row_labels: Mapping[str, Sequence[str]] | None = None,
    title: str = "",
) -> dict[str, Chart]:
    """Every figure that applies to ``result``, by name (``lyapunov`` for regulation only)."""
    out = {
        "leader_error": leader_error_chart(result, title=title),
        "formation_errors": formation_errors_chart(result, units=units, row_labels=row_labels, title=title),
        "joints": joints_chart(result, title=title),
    }
    if result.lyapunov is not None:
        out["lyapunov"] = lyapunov_chart(result, title=title)
    return out


# -- writing them --------------------------------------------------------------------------------


def draw(chart: Chart, path: str | Path, *, dpi: int = 120) -> Path:
    """Write ``chart`` to ``path`` in the format its extension names: ``.svg`` (ours) or ``.png`` (matplotlib, ``dpi``).

    Raises:
        ValueError: another extension.
    """
    path = Path(path)
    suffix = path.suffix.lower().lstrip(".")
    if suffix == "svg":
        from .svg import write

        return write(chart, path)
    if suffix == "png":
        from .png import write

        return write(chart, path, dpi=dpi)
    raise ValueError(f"a figure is written as {' or '.join('.' + f for f in FORMATS)}, not {path.name!r}")


def figure_paths(names, directory: str | Path, figure_format: str = "svg") -> dict[str, Path]:
    """``directory/<name>.<figure_format>`` for each name."""
    if figure_format not in FORMATS:
        raise ValueError(f"unknown figure format {figure_format!r}; valid: {', '.join(FORMATS)}")
    return {name: Path(directory) / f"{name}.{figure_format}" for name in names}


def draw_all(figures: Mapping[str, Chart], paths: Mapping[str, Path], *, dpi: int = 120) -> dict[str, Path]:
    """Each chart of ``figures`` to its path in ``paths``; returns the paths by name."""
    return {name: draw(chart, paths[name], dpi=dpi) for name, chart in figures.items()}


def write_figures(
    result: SimulationResult,
    directory: str | Path,
    *,
    figure_format: str = "svg",
    units: Mapping[str, str] | None = None,
    row_labels: Mapping[str, Sequence[str]] | None = None,
    dpi: int = 120,
    title: str = "",
) -> dict[str, Path]:
    """Write every figure that applies into ``directory`` as ``<name>.svg`` (or ``.png``); returns their paths by name."""
    figures = charts(result, units=units, row_labels=row_labels, title=title)
    return draw_all(figures, figure_paths(figures, directory, figure_format), dpi=dpi)


def plot_leader_error(result: SimulationResult, path: str | Path, *, dpi: int = 120, title: str = "") -> Path:
    """:func:`leader_error_chart` written to ``path`` (``.svg`` or ``.png``)."""
    return draw(leader_error_chart(result, title=title), path, dpi=dpi)


def plot_formation_errors(
    result: SimulationResult,
    path: str | Path,
    *,
    units: Mapping[str, str] | None = None,
    row_labels: Mapping[str, Sequence[str]] | None = None,
    dpi: int = 120,
    title: str = "",
) -> Path:
    """:func:`formation_errors_chart` written to ``path`` (``.svg`` or ``.png``)."""
    return draw(formation_errors_chart(result, units=units, row_labels=row_labels, title=title), path, dpi=dpi)


def plot_lyapunov(result: SimulationResult, path: str | Path, *, dpi: int = 120, title: str = "") -> Path:
    """:func:`lyapunov_chart` written to ``path`` (``.svg`` or ``.png``)."""
    return draw(lyapunov_chart(result, title=title), path, dpi=dpi)


def plot_joints(result: SimulationResult, path: str | Path, *, dpi: int = 120, title: str = "") -> Path:
    """:func:`joints_chart` written to ``path`` (``.svg`` or ``.png``)."""
    return draw(joints_chart(result, title=title), path, dpi=dpi)
