"""The run's figures as SVG, written by this module: line charts with axes, ticks, grid, labels, legends.

Why not matplotlib: importing ``matplotlib.figure`` alone takes longer
(1.3 s on a two-core machine) than the paper's whole simulation (0.1 s),
and each PNG figure then takes about 0.4 s to draw. A run's figures are a
few time series in stacked panels; this module writes them in milliseconds
with nothing but NumPy. SVG is vector (it goes into a paper as it is),
opens in every browser and is text. matplotlib stays available for PNG
(:mod:`formation.viz.png`, ``outputs.figure_format: png``).

What a figure shows is a :class:`~formation.viz.chart.Chart` (built by
:mod:`formation.viz.plots`); :func:`render` draws it:

* panels stacked top to bottom sharing the x axis (tick labels and the x
  label under the last), the title over the first, each panel's y label on
  its left; the left margin is fitted to the widest y tick label (text
  widths estimated from DejaVu Sans' advance widths, :func:`text_width`);
* axes map data to pixels linearly, ``px = start + (v - lo) / (hi - lo) * (end - start)``,
  with ``v = log10(y)`` on a log axis (:class:`Axis`). The x limits are the
  data's (no margin: time axes end at the run's ends); the y limits are the
  data's plus 5 % of their span each side (of the decades' span on a log axis);
* 'nice' linear ticks, steps of 1, 2, 2.5 or 5 × 10^k (:func:`linear_ticks`),
  labelled with as many decimals as the step needs and, for very large or
  small values, a common ``×10ᵏ`` over the axis (:func:`linear_labels`);
  log ticks at the powers of ten inside the limits (every k-th decade when
  there are many), minor ones at 2..9 × 10^k; a log range narrower than two
  decades gets ticks at 1, 2, 5 × 10^k (:func:`log_ticks`);
* each series is cut at its gaps (non-finite values, and values <= 0 on a
  log axis) into polylines, and each polyline decimated to at most four
  points per pixel column, the column's first, last, lowest and highest
  (so peaks are kept), one point where the whole column lies within half a
  pixel (:func:`decimate`), then simplified: points within 0.2 px of the
  line through the others are dropped (:func:`simplify`). A 10 000-sample
  smooth series becomes a few hundred points; coordinates are written to 0.1 px.

The output is deterministic (no random ids) and well-formed XML.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape
from pathlib import Path

import numpy as np

from .chart import Chart, Panel

__all__ = ["Axis", "decimate", "linear_labels", "linear_ticks", "log_label", "log_ticks", "render", "simplify", "text_width", "write"]

#: Pixels (SVG user units) per inch, as CSS.
PX_PER_IN = 96.0
#: Pixels per point (line widths are given in points).
PX_PER_PT = PX_PER_IN / 72.0
#: Font sizes, px.
FONT = {"tick": 12.0, "label": 13.0, "title": 14.0, "small": 11.0, "x-small": 9.5}
FONT_FAMILY = "DejaVu Sans, Helvetica, Arial, sans-serif"
#: Tick length and the gap between a tick and its label, px.
TICK, TICK_PAD = 4.0, 3.0
#: Gaps, px: between stacked panels, around the figure's edge, between a y label and its tick labels.
GAP, EDGE, LABEL_PAD = 12.0, 5.0, 5.0
#: Margin the y limits get on each side, as a fraction of the data's span.
MARGIN = 0.05
#: Colours of the frame, the grid and the zero line.
FRAME, GRID, MINOR_GRID, ZERO = "#333333", "#dcdcdc", "#eeeeee", "#999999"
#: Decimals of the coordinates written.
DECIMALS = 1
#: px: a polyline keeps every one of its points within this of the line drawn (:func:`simplify`).
SIMPLIFY = 0.2

_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")
# DejaVu Sans advance widths, em (the font a browser most likely substitutes; close enough for Helvetica).
_ADVANCE = {
    **dict.fromkeys("0123456789", 0.636), ".": 0.318, ",": 0.318, " ": 0.318, ":": 0.337, "-": 0.361,
    "−": 0.838, "×": 0.838, "+": 0.838, "=": 0.838, "(": 0.390, ")": 0.390, "[": 0.390, "]": 0.390,
    "|": 0.337, "_": 0.5, "/": 0.337, "i": 0.278, "j": 0.278, "l": 0.278, "t": 0.392, "f": 0.352,
    "r": 0.411, "m": 0.974, "w": 0.818, "M": 0.863, "W": 0.989, "Δ": 0.684,
    **dict.fromkeys("⁰¹²³⁴⁵⁶⁷⁸⁹⁻", 0.401),
}


def text_width(text: str, size: float) -> float:
    """Estimated width of ``text`` at ``size`` px, px (DejaVu Sans' advances; other letters 0.6 em, capitals 0.7)."""
    return size * sum(_ADVANCE.get(c, 0.7 if c.isupper() else 0.6) for c in text)


# -- axes and ticks ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Axis:
    """Data limits ``lo < hi`` mapped onto pixels ``start`` → ``end`` (a y axis runs upwards: start > end)."""

    lo: float
    hi: float
    start: float
    end: float
    log: bool = False

    def to_px(self, values) -> np.ndarray:
        """Pixel coordinates of ``values`` (log axis: of ``log10(values)``)."""
        v = np.asarray(values, dtype=float)
        lo, hi = self.lo, self.hi
        if self.log:
            with np.errstate(divide="ignore", invalid="ignore"):
                v = np.log10(v)
            lo, hi = math.log10(lo), math.log10(hi)
        return self.start + (v - lo) / (hi - lo) * (self.end - self.start)


def _drawn(y: np.ndarray, log: bool) -> np.ndarray:
    """Which values can be drawn: finite, and positive on a log axis."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(y) & (y > 0) if log else np.isfinite(y)


def value_limits(values: Sequence[np.ndarray], *, log: bool = False, include: Sequence[float] = ()) -> tuple[float, float]:
    """The range of the drawable ``values`` (and ``include``), widened where it is empty or a single value.

    Nothing drawable: (0, 1), or (1, 10) on a log axis. One value ``v``:
    ``v ± 5 % |v|`` (``±0.05`` when ``v = 0``), or a decade each side on a log axis.
    """
    finite = [np.asarray(v, dtype=float)[_drawn(np.asarray(v, dtype=float), log)] for v in values]
    finite.append(np.asarray([x for x in include if (x > 0 if log else math.isfinite(x))], dtype=float))
    data = np.concatenate(finite) if finite else np.empty(0)
    if data.size == 0:
        return (1.0, 10.0) if log else (0.0, 1.0)
    lo, hi = float(data.min()), float(data.max())
    if log:
        if hi <= lo * (1 + 1e-12):
            return lo / 10.0, hi * 10.0
        return lo, hi
    if hi - lo <= 1e-12 * max(abs(lo), abs(hi)) or hi == lo:
        pad = 0.05 * abs(lo) if lo != 0 else 0.05
        return lo - pad, hi + pad
    return lo, hi


def padded(lo: float, hi: float, *, log: bool = False, margin: float = MARGIN) -> tuple[float, float]:
    """``(lo, hi)`` widened by ``margin`` of its span each side (of its span in decades on a log axis)."""
    if log:
        a, b = math.log10(lo), math.log10(hi)
        d = margin * (b - a)
        return 10.0 ** (a - d), 10.0 ** (b + d)
    d = margin * (hi - lo)
    return lo - d, hi + d


_STEPS = (1.0, 2.0, 2.5, 5.0, 10.0)


def linear_ticks(lo: float, hi: float, target: int = 5) -> tuple[np.ndarray, float]:
    """Ticks inside ``[lo, hi]`` at multiples of a 'nice' step (1, 2, 2.5 or 5 × 10^k), about ``target`` of them.

    The step is the smallest nice number at least ``(hi - lo) / target``. Returns the ticks and the step.
    """
    raw = (hi - lo) / max(1, target)
    magnitude = 10.0 ** math.floor(math.log10(raw))
    step = next(m * magnitude for m in _STEPS if m * magnitude >= raw * (1 - 1e-9))
    first, last = math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9)
    ticks = np.arange(first, last + 1) * step
    ticks[np.abs(ticks) < step * 1e-9] = 0.0  # no "-0.0" from rounding
    return ticks, step


def _minus(text: str) -> str:
    return text.replace("-", "−")


def linear_labels(ticks: np.ndarray, step: float) -> tuple[list[str], str]:
    """Labels of linear ticks ``step`` apart, and the axis' common factor (``"×10⁻⁴"``, or ``""``).

    Values up to 10⁵ and down to 10⁻³ are written out; beyond, every label is
    divided by ``10^k`` (k: the exponent of the largest |tick|) and the factor
    is shown once. Decimals: as many as the step needs (one more for 2.5 × 10^k).
    """
    largest = float(np.max(np.abs(ticks))) if len(ticks) else 0.0
    exponent = math.floor(math.log10(largest)) if largest > 0 else 0
    scale = 0 if -3 <= exponent <= 4 else exponent
    scaled = step / 10.0**scale
    decimals = max(0, -math.floor(math.log10(scaled) + 1e-9))
    if abs(scaled / 10.0 ** math.floor(math.log10(scaled) + 1e-9) - 2.5) < 1e-6:
        decimals += 1
    labels = []
    for t in ticks:
        text = f"{t / 10.0**scale:.{decimals}f}"
        if float(text) == 0:
            text = f"{0:.{decimals}f}"
        labels.append(_minus(text))
    return labels, ("×10" + str(scale).translate(_SUPERSCRIPT)) if scale else ""


def log_label(value: float) -> str:
    """``10⁻³`` for a power of ten, ``2×10⁻⁵`` otherwise (plain numbers between 10⁻³ and 10⁴: ``0.02``, ``500``)."""
    exponent = math.floor(math.log10(value) + 1e-9)
    mantissa = value / 10.0**exponent
    if abs(mantissa - 1) < 1e-6:
        return "10" + str(exponent).translate(_SUPERSCRIPT)
    if -3 <= exponent <= 3:
        return _minus(f"{value:.4g}")
    return f"{mantissa:.3g}×10" + str(exponent).translate(_SUPERSCRIPT)


def log_ticks(lo: float, hi: float, max_major: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Major and minor ticks of a log axis over ``[lo, hi]`` (``0 < lo < hi``).

    Majors: the powers of ten inside, every k-th decade so that at most
    ``max_major`` remain; minors: 2..9 × 10^k inside (and the decades skipped).
    Fewer than two powers of ten inside: majors at 1, 2, 5 × 10^k, minors at
    the other integers × 10^k; fewer than two of those: nice linear ticks.
    """
    a, b = math.log10(lo), math.log10(hi)
    decades = np.arange(math.ceil(a - 1e-9), math.floor(b + 1e-9) + 1)
    all_minor = np.array([m * 10.0**k for k in range(math.floor(a), math.floor(b) + 1) for m in range(2, 10)])
    all_minor = all_minor[(all_minor >= lo * (1 - 1e-9)) & (all_minor <= hi * (1 + 1e-9))]
    if len(decades) >= 2:
        every = max(1, math.ceil(len(decades) / max_major))
        kept = decades[decades % every == 0]
        major = 10.0**kept
        skipped = 10.0 ** decades[decades % every != 0]
        return major, (all_minor if every == 1 else skipped)
    candidates = np.array([m * 10.0**k for k in range(math.floor(a), math.floor(b) + 1) for m in (1, 2, 5)])
    major = candidates[(candidates >= lo * (1 - 1e-9)) & (candidates <= hi * (1 + 1e-9))]
    if len(major) >= 2:
        return major, np.setdiff1d(all_minor, major)
    ticks, _ = linear_ticks(lo, hi)
    return ticks[ticks > 0], np.empty(0)


# -- series --------------------------------------------------------------------------------------


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` of each run of True in ``mask``."""
    padded_mask = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded_mask))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def decimate(px: np.ndarray, py: np.ndarray, *, flat: float = 0.5) -> np.ndarray:
    """Indices of the points of a polyline (pixel coordinates, ``px`` non-decreasing) kept for drawing.

    Per pixel column (``floor(px)``): the first and last points, the lowest
    and highest (the column's extremes: peaks survive), in their order; a
    column whose points all lie within ``flat`` px of each other vertically
    keeps its first point only. A polyline with ``px`` not sorted is kept whole.
    """
    n = len(px)
    if n <= 2 or np.any(np.diff(px) < 0):
        return np.arange(n)
    column = np.floor(px).astype(np.int64)
    new = np.concatenate([[True], column[1:] != column[:-1]])
    starts = np.flatnonzero(new)
    stops = np.concatenate([starts[1:], [n]])
    if len(starts) * 4 >= n:
        return np.arange(n)  # no more than four points per column already
    group = np.cumsum(new) - 1  # each point's column, counted from 0
    low, high = np.minimum.reduceat(py, starts), np.maximum.reduceat(py, starts)
    at_low, at_high = np.flatnonzero(py == low[group]), np.flatnonzero(py == high[group])
    smallest = at_low[np.concatenate([[True], group[at_low][1:] != group[at_low][:-1]])]  # each column's first
    largest = at_high[np.concatenate([group[at_high][1:] != group[at_high][:-1], [True]])]  # and last at its extreme
    tall = (high - low) > flat
    kept = np.zeros(n, dtype=bool)
    kept[starts] = kept[(stops - 1)[tall]] = kept[smallest[tall]] = kept[largest[tall]] = True
    return np.flatnonzero(kept)


def simplify(px: np.ndarray, py: np.ndarray, tolerance: float = 0.2, chunk: int = 32) -> np.ndarray:
    """Indices of the points of a polyline (pixel coordinates) that keep every point within ``tolerance`` px of it.

    Ramer-Douglas-Peucker: the ends are kept; a stretch between two kept
    points keeps its point farthest from the segment joining them (the
    distance to the segment, not to its line, so that a turn back is kept)
    while that distance exceeds ``tolerance``. Each round splits every open
    stretch at once (NumPy over the points of the open stretches only); every
    ``chunk``-th point is kept from the start, which bounds the rounds (the
    depth of the splits) for a few more points kept.
    """
    n = len(px)
    keep = np.zeros(n, dtype=bool)
    keep[::chunk] = True
    keep[n - 1] = True
    open_ = ~keep  # points of stretches not yet within tolerance
    while True:
        points = np.flatnonzero(open_)
        if points.size == 0:
            return np.flatnonzero(keep)
        kept = np.flatnonzero(keep)
        stretch = np.searchsorted(kept, points) - 1  # kept[stretch] < point < kept[stretch + 1]
        a, b = kept[stretch], kept[stretch + 1]
        dx, dy = px[b] - px[a], py[b] - py[a]
        ex, ey = px[points] - px[a], py[points] - py[a]
        length2 = dx * dx + dy * dy
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(length2 > 0, np.minimum(np.maximum((ex * dx + ey * dy) / length2, 0.0), 1.0), 0.0)
        distance = np.hypot(ex - t * dx, ey - t * dy)
        new = np.concatenate([[True], stretch[1:] != stretch[:-1]])
        starts, group = np.flatnonzero(new), np.cumsum(new) - 1
        farthest = np.maximum.reduceat(distance, starts)
        split = farthest > tolerance
        at_max = np.flatnonzero(distance == farthest[group])
        first = at_max[np.concatenate([[True], group[at_max][1:] != group[at_max][:-1]])]  # one per stretch
        chosen = points[first[split[group[first]]]]
        keep[chosen] = True
        open_[points[~split[group]]] = False  # those stretches are done
        open_[chosen] = False


def _points(px: np.ndarray, py: np.ndarray) -> str:
    """``x,y x,y ...`` to :data:`DECIMALS` decimals (one %-format of the whole list: a tenth of the time of a loop)."""
    values = np.column_stack([px, py]).ravel().tolist()
    return " ".join([f"%.{DECIMALS}f,%.{DECIMALS}f"] * len(px)) % tuple(values)


# -- the figure ----------------------------------------------------------------------------------


def _panel_axes(panel: Panel, top: float, bottom: float) -> tuple[Axis, np.ndarray, list[str], np.ndarray, str]:
    """A panel's y axis, its major ticks and their labels, its minor ticks and the axis' common factor."""
    lo, hi = value_limits([line.y for line in panel.lines], log=panel.log, include=(0.0,) if panel.zero_line else ())
    lo, hi = padded(lo, hi, log=panel.log)
    axis = Axis(lo, hi, bottom, top, log=panel.log)
    height = bottom - top
    if panel.log:
        major, minor = log_ticks(lo, hi, max_major=max(2, int(height // 22)))
        return axis, major, [log_label(v) for v in major], minor, ""
    major, step = linear_ticks(lo, hi, target=max(3, min(8, int(height // 30))))
    labels, factor = linear_labels(major, step)
    return axis, major, labels, np.empty(0), factor


def _x_limits(chart: Chart) -> tuple[float, float]:
    xs = [line.x[np.isfinite(line.x)] for panel in chart.panels for line in panel.lines]
    data = np.concatenate(xs) if xs else np.empty(0)
    if data.size == 0:
        return 0.0, 1.0
    lo, hi = float(data.min()), float(data.max())
    if hi <= lo:
        return value_limits([data])
    return lo, hi


def render(chart: Chart) -> str:
    """The SVG document of ``chart``."""
    width, height = chart.width * PX_PER_IN, chart.height * PX_PER_IN
    rows = max(1, len(chart.panels))
    top = EDGE + (FONT["title"] * 1.25 + 6 if chart.title else 6)
    bottom = height - EDGE - FONT["tick"] - TICK - TICK_PAD - (FONT["label"] * 1.25 + 4 if chart.xlabel else 0)
    panel = (bottom - top - (rows - 1) * GAP) / rows
    tops = [top + k * (panel + GAP) for k in range(rows)]
    panels = list(chart.panels) or [Panel()]
    axes = [_panel_axes(p, t, t + panel) for p, t in zip(panels, tops)]
    # the left margin: the widest y tick label, the tick, the y label
    left = EDGE
    for p, (_, _, labels, _, _) in zip(panels, axes):
        needed = max((text_width(s, FONT["tick"]) for s in labels), default=0.0) + TICK + TICK_PAD
        if p.ylabel:
            needed += LABEL_PAD + FONT["label"]
        left = max(left, EDGE + needed)
    right = width - 16.0
    x_lo, x_hi = _x_limits(chart)
    x_axis = Axis(x_lo, x_hi, left, right)
    x_major, x_step = linear_ticks(x_lo, x_hi, target=max(2, min(10, int((right - left) // 80))))
    x_labels, x_factor = linear_labels(x_major, x_step)

    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:g}" height="{height:g}" '
        f'viewBox="0 0 {width:g} {height:g}" font-family="{FONT_FAMILY}" font-size="{FONT["tick"]:g}">',
    ]
    if chart.title:
        out.append(f"<title>{escape(chart.title)}</title>")
    out.append(f'<rect width="{width:g}" height="{height:g}" fill="#ffffff"/>')
    out.append("<defs>" + "".join(
        f'<clipPath id="panel{k}"><rect x="{left:.2f}" y="{t:.2f}" width="{right - left:.2f}" height="{panel:.2f}"/></clipPath>'
        for k, t in enumerate(tops)
    ) + "</defs>")
    x_px = x_axis.to_px(x_major)
    for k, (p, (axis, major, labels, minor, factor)) in enumerate(zip(panels, axes)):
        t, b = tops[k], tops[k] + panel
        out.append(f'<g class="panel" id="panel-{k}">')
        # grid: minor, then major (x and y), under the data
        if len(minor):
            ys = axis.to_px(minor)
            out.append(f'<path stroke="{MINOR_GRID}" stroke-width="0.6" fill="none" d="'
                       + " ".join(f"M{left:.2f} {y:.2f}H{right:.2f}" for y in ys) + '"/>')
        ys = axis.to_px(major)
        out.append(f'<path class="grid" stroke="{GRID}" stroke-width="0.8" fill="none" d="'
                   + " ".join(f"M{left:.2f} {y:.2f}H{right:.2f}" for y in ys)
                   + " " + " ".join(f"M{x:.2f} {t:.2f}V{b:.2f}" for x in x_px) + '"/>')
        if p.zero_line and not p.log:
            y0 = float(axis.to_px(0.0))
            out.append(f'<path class="zero" stroke="{ZERO}" stroke-width="{0.6 * PX_PER_PT:.2f}" d="M{left:.2f} {y0:.2f}H{right:.2f}"/>')
        for line, colour in zip(p.lines, p.colours()):
            out.append(_line(line, colour, x_axis, axis, k))
        out.append(f'<rect class="frame" x="{left:.2f}" y="{t:.2f}" width="{right - left:.2f}" height="{panel:.2f}" '
                   f'fill="none" stroke="{FRAME}" stroke-width="1"/>')
        # y ticks and labels
        out.append(f'<path stroke="{FRAME}" stroke-width="1" d="'
                   + " ".join(f"M{left - TICK:.2f} {y:.2f}H{left:.2f}" for y in ys)
                   + " " + " ".join(f"M{x:.2f} {b:.2f}V{b + TICK:.2f}" for x in x_px) + '"/>')
        out.append('<g class="yticks" text-anchor="end">' + "".join(
            f'<text x="{left - TICK - TICK_PAD:.2f}" y="{y + 0.35 * FONT["tick"]:.2f}">{escape(s)}</text>'
            for y, s in zip(ys, labels)
        ) + "</g>")
        if factor:
            out.append(f'<text x="{left:.2f}" y="{t - 3:.2f}" font-size="{FONT["small"]:g}">{escape(factor)}</text>')
        if p.ylabel:
            x = EDGE + FONT["label"] * 0.8
            out.append(f'<text class="ylabel" transform="translate({x:.2f},{(t + b) / 2:.2f}) rotate(-90)" '
                       f'text-anchor="middle" font-size="{FONT["label"]:g}">{escape(p.ylabel)}</text>')
        if p.message:
            out.append(f'<text x="{(left + right) / 2:.2f}" y="{(t + b) / 2:.2f}" text-anchor="middle" '
                       f'font-size="{FONT["label"]:g}">{escape(p.message)}</text>')
        if p.legend_columns and any(line.label for line in p.lines):
            out.append(_legend(p, right, t))
        out.append("</g>")
    b = tops[-1] + panel
    out.append('<g class="xticks" text-anchor="middle">' + "".join(
        f'<text x="{x:.2f}" y="{b + TICK + TICK_PAD + FONT["tick"] * 0.8:.2f}">{escape(s)}</text>'
        for x, s in zip(x_px, x_labels)
    ) + "</g>")
    if x_factor:
        out.append(f'<text x="{right:.2f}" y="{b + TICK + TICK_PAD + FONT["tick"] * 1.9:.2f}" text-anchor="end" '
                   f'font-size="{FONT["small"]:g}">{escape(x_factor)}</text>')
    if chart.xlabel:
        out.append(f'<text class="xlabel" x="{(left + right) / 2:.2f}" y="{height - EDGE - 3:.2f}" text-anchor="middle" '
                   f'font-size="{FONT["label"]:g}">{escape(chart.xlabel)}</text>')
    if chart.title:
        out.append(f'<text class="title" x="{(left + right) / 2:.2f}" y="{tops[0] - 6:.2f}" text-anchor="middle" '
                   f'font-size="{FONT["title"]:g}">{escape(chart.title)}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def _line(line, colour: str, x_axis: Axis, y_axis: Axis, panel: int) -> str:
    """One series as a group of polylines (one per run between gaps), decimated per pixel column."""
    drawn = _drawn(line.y, y_axis.log) & np.isfinite(line.x)
    px, py = x_axis.to_px(line.x), y_axis.to_px(np.where(drawn, line.y, 1.0))
    dash = f' stroke-dasharray="{3.7 * line.width * PX_PER_PT:.2f},{1.6 * line.width * PX_PER_PT:.2f}"' if line.dashed else ""
    label = f' data-label="{escape(line.label)}"' if line.label else ""
    parts = [f'<g class="line"{label} stroke="{escape(colour)}" stroke-width="{line.width * PX_PER_PT:.2f}"{dash} '
             f'fill="none" stroke-linejoin="round" stroke-linecap="round" clip-path="url(#panel{panel})">']
    for start, stop in runs(drawn):
        x, y = px[start:stop], py[start:stop]
        keep = decimate(x, y)
        x, y = x[keep], y[keep]
        keep = simplify(x, y, SIMPLIFY)
        parts.append(f'<polyline points="{_points(x[keep], y[keep])}"/>')
    parts.append("</g>")
    return "".join(parts)


def _legend(panel: Panel, right: float, top: float) -> str:
    """The legend in the panel's upper right corner: ``legend_columns`` columns, filled top to bottom."""
    size = FONT.get(panel.legend_size, FONT["small"])
    entries = [(line, colour) for line, colour in zip(panel.lines, panel.colours()) if line.label]
    rows = math.ceil(len(entries) / max(1, min(panel.legend_columns, len(entries))))
    columns = math.ceil(len(entries) / rows)  # 4 entries in 3 columns: 2 rows, so 2 columns
    sample, pad, row_height = 2.0 * size, 0.5 * size, 1.3 * size
    widths = []
    for c in range(columns):
        column = entries[c * rows:(c + 1) * rows]
        widths.append(sample + pad + max(text_width(line.label, size) for line, _ in column) + pad)
    box_width = sum(widths) + pad
    box_height = rows * row_height + pad
    x0, y0 = right - 6 - box_width, top + 6
    out = [f'<g class="legend" font-size="{size:g}">',
           f'<rect x="{x0:.2f}" y="{y0:.2f}" width="{box_width:.2f}" height="{box_height:.2f}" rx="3" '
           'fill="#ffffff" fill-opacity="0.85" stroke="#cccccc" stroke-width="0.8"/>']
    x = x0 + pad
    for c in range(columns):
        for r, (line, colour) in enumerate(entries[c * rows:(c + 1) * rows]):
            y = y0 + pad / 2 + (r + 0.5) * row_height
            dash = f' stroke-dasharray="{3.7 * line.width * PX_PER_PT:.2f},{1.6 * line.width * PX_PER_PT:.2f}"' if line.dashed else ""
            out.append(f'<path d="M{x:.2f} {y:.2f}h{sample:.2f}" stroke="{escape(colour)}" '
                       f'stroke-width="{line.width * PX_PER_PT:.2f}"{dash}/>')
            out.append(f'<text x="{x + sample + pad:.2f}" y="{y + 0.35 * size:.2f}">{escape(line.label)}</text>')
        x += widths[c]
    out.append("</g>")
    return "".join(out)


def write(chart: Chart, path: str | Path) -> Path:
    """Write :func:`render` of ``chart`` to ``path`` (UTF-8)."""
    path = Path(path)
    path.write_text(render(chart), encoding="utf-8")
    return path
