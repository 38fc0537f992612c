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
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..results import SimulationResult


def _figure(rows: int, height: float = 2.4, width: float = 7.5):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, max(2.8, height * rows + 0.6)), layout="constrained")
    axes = figure.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return figure, axes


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
        logarithmic.semilogy(time, np.where(np.abs(error[:, k]) > 0, np.abs(error[:, k]), np.nan), label=_joint_label(k, n))
    linear.axhline(0.0, color="0.6", linewidth=0.6)
    linear.set_ylabel("q_L − q_Ld (rad)")
    linear.legend(loc="upper right", fontsize="small")
    linear.set_title(f"{title}: leader {result.leader} tracking error{_status_note(result)}".lstrip(": "))
    logarithmic.set_ylabel("|q_L − q_Ld| (rad)")
    logarithmic.set_xlabel("time (s)")
    logarithmic.grid(True, which="both", alpha=0.3)
    linear.grid(True, alpha=0.3)
    path = Path(path)
    figure.savefig(path, dpi=dpi)
    return path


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
    axes[0].set_title(f"{title}: formation errors{_status_note(result)}".lstrip(": "))
    axes[-1].set_xlabel("time (s)")
    path = Path(path)
    figure.savefig(path, dpi=dpi)
    return path


def plot_lyapunov(result: SimulationResult, path: str | Path, *, dpi: int = 120, title: str = "") -> Path:
    """``V(t)`` of eq. 16, J, against time, s (regulation; Theorem 1 says it never increases)."""
    if result.lyapunov is None:
        raise ValueError("this result has no Lyapunov function (only regulation records V(t))")
    figure, (axis,) = _figure(1, height=3.0)
    values = _clean(result.lyapunov)
    axis.plot(result.time, values)
    positive = values[np.isfinite(values)]
    if positive.size and positive.min() > 0 and positive.max() / positive.min() > 100:
        axis.set_yscale("log")
    axis.set_ylabel("V (J)")
    axis.set_xlabel("time (s)")
    axis.grid(True, which="both", alpha=0.3)
    axis.set_title(f"{title}: Lyapunov function V(t), eq. 16{_status_note(result)}".lstrip(": "))
    path = Path(path)
    figure.savefig(path, dpi=dpi)
    return path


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
    axes[0].set_title(f"{title}: joint positions{_status_note(result)}".lstrip(": "))
    axes[-1].set_xlabel("time (s)")
    path = Path(path)
    figure.savefig(path, dpi=dpi)
    return path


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
