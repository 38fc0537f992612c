"""Figures drawn from a study's table: a metric against a varied key (log-log with its fitted slope), or a histogram.

A fit is the least-squares line through ``(log10 x, log10 y)`` of the
completed runs with finite, positive values, one per value of ``by``:
its slope is the exponent ``p`` of ``y ≈ c x^p`` (Theorem 3: ``p ≈ 1`` for
the errors against the sampling period Δt).
"""

from __future__ import annotations

import contextlib
import math
import re
from pathlib import Path
from typing import Any

import numpy as np


def fit_slope(x, y) -> tuple[float, float, int]:
    """``(slope, intercept, n)`` of ``log10 y = slope · log10 x + intercept`` over the finite positive pairs."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    keep = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if keep.sum() < 2:
        return math.nan, math.nan, int(keep.sum())
    slope, intercept = np.polyfit(np.log10(x[keep]), np.log10(y[keep]), 1)
    return float(slope), float(intercept), int(keep.sum())


def _file_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")


#: A study figure's size, inches.
WIDTH, HEIGHT = 6.4, 4.4
#: Ticks an empty study figure makes ahead on its x and y axes (:func:`empty_figures`; matplotlib makes any
#: others while drawing, about a millisecond each).
PREPARED_TICKS = (8, 8)


def empty_figures(count: int) -> list[tuple[Any, Any]]:
    """``count`` empty study figures, ``(figure, axis)`` each: what a figure costs before its data (its axes and
    first ticks), made while the last runs finish (:class:`FiguresAhead`) and drawn in by :func:`draw_figures`."""
    from ..viz.figures import new_figure

    made = []
    for _ in range(count):
        fig, (ax,) = new_figure(width=WIDTH, height=HEIGHT)
        ax.xaxis.get_major_ticks(PREPARED_TICKS[0])
        ax.yaxis.get_major_ticks(PREPARED_TICKS[1])
        made.append((fig, ax))
    return made


class FiguresAhead:
    """matplotlib imported and a study's empty figures made on a thread, while the client waits on its workers
    (:meth:`start`), rather than after the last row, when the figures would wait for them (:meth:`take`).

    The import costs a fifth of a second, an empty figure some milliseconds more (several times that in a fresh
    process). What fails here is left for the drawing to report.

    Args:
        count: the study's figures.
    """

    def __init__(self, count: int) -> None:
        self.count = count
        self._thread = None
        self._made: list = []

    def start(self) -> None:
        """Begin on a thread (once; a later call does nothing)."""
        import threading

        if self._thread is not None:
            return

        def make() -> None:
            with contextlib.suppress(Exception):
                from ..viz.figures import warm_up

                warm_up()
                self._made = empty_figures(self.count)
        self._thread = threading.Thread(target=make, name="formation-study-figures", daemon=True)
        self._thread.start()

    #: Seconds :meth:`take` waits for the thread at most (an import stuck on a full disk, say): the drawing then
    #: makes its own figures.
    WAIT = 60.0

    def take(self) -> list[tuple[Any, Any]]:
        """The empty figures, once the thread is done (none if it never started, failed or is still going after
        :attr:`WAIT` s)."""
        if self._thread is None:
            return []
        self._thread.join(self.WAIT)
        if self._thread.is_alive():
            return []
        made, self._made = self._made, []
        return made


def draw_figures(frame, figures, out_dir: str | Path, prepared: list | None = None) -> tuple[list[Path], list[dict]]:
    """Draw each :class:`~formation.study.spec.FigureSpec` into ``out_dir``; returns ``(paths, fits)``.

    ``prepared``: empty figures (:func:`empty_figures`), each taken as a figure is drawn (the same files as
    figures made here). ``fits``: one ``{"x", "y", "by", "group", "slope", "intercept", "points"}`` per line of a
    figure with ``fit: true``.
    """
    from matplotlib.ticker import MaxNLocator

    from ..viz.figures import lay_out, log_scale, new_figure, save

    out_dir = Path(out_dir)
    paths: list[Path] = []
    fits: list[dict] = []
    prepared = list(prepared or [])
    completed = frame[frame["status"] == "completed"]
    for figure in figures:
        if prepared:
            fig, ax = prepared.pop(0)
        else:
            fig, (ax,) = new_figure(width=WIDTH, height=HEIGHT)
        if figure.histogram is not None:
            values = np.asarray(completed[figure.histogram], dtype=float)
            values = values[np.isfinite(values)]
            logarithmic = len(values) and np.all(values > 0) and values.max() / values.min() > 100
            bins = np.logspace(np.log10(values.min()), np.log10(values.max()), 30) if logarithmic else 30
            counts, edges = np.histogram(values, bins=bins)
            # one filled outline and one set of white lines between the bars: what ax.hist draws with a white
            # edge, made in a quarter of its time (two artists, not a Rectangle per bin)
            ax.stairs(counts, edges, fill=True, color="#3b7dd8")
            ax.vlines(edges[1:-1], 0, np.maximum(counts[:-1], counts[1:]), colors="white", linewidth=1.0)
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # counts of runs: no 2.5 runs
            if logarithmic:
                log_scale(ax, "x", bins)
            ax.set_ylabel("runs")
            lay_out(fig, f"{figure.histogram}: {len(values)} completed runs of {len(frame)}", figure.histogram, fit_right=True)
            name = f"hist_{_file_name(figure.histogram)}.png"
        else:
            groups = [(None, completed)] if figure.by is None else [
                (value, completed[completed[figure.by].map(lambda v, value=value: v == value)])
                for value in _unique(completed[figure.by])
            ]
            for value, group in groups:
                group = group.sort_values(figure.x)
                x = np.asarray(group[figure.x], dtype=float)
                y = np.asarray(group[figure.y], dtype=float)
                label = f"{figure.by} = {value}" if figure.by is not None else figure.y
                if figure.fit:
                    slope, intercept, n = fit_slope(x, y)
                    fits.append({"x": figure.x, "y": figure.y, "by": figure.by, "group": value, "slope": slope, "intercept": intercept, "points": n})
                    if math.isfinite(slope):
                        label += f" (slope {slope:.2f})"
                        xs = np.array([x[x > 0].min(), x.max()])
                        ax.plot(xs, 10 ** intercept * xs ** slope, "--", color="gray", linewidth=0.8)
                ax.plot(x, y, "o-", label=label)
            if figure.loglog:
                from matplotlib.ticker import NullFormatter

                log_scale(ax, "x", completed[figure.x])
                log_scale(ax, "y", completed[figure.y])
                ax.xaxis.set_minor_formatter(NullFormatter())  # labels on decades only: the minor ones overlap
            ax.set_ylabel(figure.y)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
            lay_out(fig, "", figure.x, fit_right=True)
            name = f"{_file_name(figure.y)}_vs_{_file_name(figure.x)}.png"
        paths.append(save(fig, out_dir / name, dpi=110))
    return paths, fits


def _unique(series) -> list:
    seen: list = []
    for value in series:
        if not any(value == s for s in seen):
            seen.append(value)
    return seen
