"""The SVG figures (formation.viz.svg): what is drawn maps back to the data, ticks are right, nothing crashes.

The drawn coordinates are read back from the SVG itself (xml.etree) and the
axis transform from the tick labels and their positions, so the checks do
not trust the renderer's own numbers.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from formation.viz import plots, svg
from formation.viz.chart import Chart, Line, Panel

ROOT = Path(__file__).resolve().parent.parent
NS = {"s": "http://www.w3.org/2000/svg"}
_POWER = str.maketrans("⁰¹²³⁴⁵⁶⁷⁸⁹⁻", "0123456789-")


def parse(text: str) -> ET.Element:
    root = ET.fromstring(text.encode("utf-8"))  # well-formed XML or this raises
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    return root


def tick_value(label: str) -> float:
    """A tick label back to its number: ``0.25``, ``−1.5``, ``10⁻³``, ``2×10⁻⁵``."""
    label = label.replace("−", "-")
    if "10" in label and any(c in label for c in "⁰¹²³⁴⁵⁶⁷⁸⁹"):
        mantissa, _, power = label.rpartition("10")
        mantissa = float(mantissa.rstrip("×")) if mantissa else 1.0
        return mantissa * 10.0 ** int(power.translate(_POWER))
    return float(label)


def panels(root: ET.Element) -> list[ET.Element]:
    return root.findall(".//s:g[@class='panel']", NS)


def y_ticks(panel: ET.Element) -> tuple[np.ndarray, np.ndarray]:
    """(values, pixel y) of a panel's y tick labels (the label's baseline sits 0.35 em below the tick)."""
    texts = panel.findall("./s:g[@class='yticks']/s:text", NS)
    values = np.array([tick_value(t.text) for t in texts])
    ys = np.array([float(t.get("y")) - 0.35 * svg.FONT["tick"] for t in texts])
    return values, ys


def x_ticks(root: ET.Element) -> tuple[np.ndarray, np.ndarray]:
    texts = root.findall(".//s:g[@class='xticks']/s:text", NS)
    return np.array([tick_value(t.text) for t in texts]), np.array([float(t.get("x")) for t in texts])


def transform_from_ticks(values: np.ndarray, pixels: np.ndarray, log: bool = False):
    """data → px, fitted through the ticks (least squares on a line; log10 first on a log axis)."""
    v = np.log10(values) if log else values
    slope, offset = np.polyfit(v, pixels, 1)
    residual = np.abs(np.polyval([slope, offset], v) - pixels).max()
    assert residual < 0.02, f"ticks are not on one {'log' if log else 'linear'} scale: {residual} px off"
    return lambda data: slope * (np.log10(data) if log else np.asarray(data, dtype=float)) + offset


def polylines(panel: ET.Element) -> list[list[np.ndarray]]:
    """Each line's polylines as (k, 2) arrays of points, in the panel's order of lines."""
    out = []
    for group in panel.findall("./s:g[@class='line']", NS):
        out.append([
            np.array([[float(v) for v in p.split(",")] for p in poly.get("points").split()])
            for poly in group.findall("s:polyline", NS)
        ])
    return out


def one_panel(y, x=None, **panel) -> str:
    x = np.arange(len(y), dtype=float) if x is None else x
    return svg.render(Chart((Panel((Line(x, y, "y"),), **panel),), title="t"))


# -- the drawing maps back to the data --------------------------------------------------------------


def test_every_drawn_point_is_a_sample_through_the_axes_transform():
    t = np.linspace(0.0, 10.0, 10_001)
    y = np.exp(-t) * np.sin(7 * t) + 0.01 * np.sin(300 * t)
    y[4000:4100] = np.nan  # a gap
    y[7000] = 3.0  # a one-sample spike: the peak must survive decimation
    root = parse(one_panel(y, t))
    (panel,) = panels(root)
    X = transform_from_ticks(*x_ticks(root))
    Y = transform_from_ticks(*y_ticks(panel))
    (line,) = polylines(panel)
    assert len(line) == 2  # cut at the gap
    px, py = X(t), Y(y)
    for points in line:
        for x_drawn, y_drawn in points:
            near = np.flatnonzero(np.abs(px - x_drawn) <= 0.5)
            assert near.size and np.nanmin(np.abs(py[near] - y_drawn)) <= 0.5, (x_drawn, y_drawn)
    drawn = np.concatenate(line)
    assert len(drawn) < 2000  # decimated: 10 001 samples, a few hundred points
    # the spike's peak and both ends of each piece are drawn
    assert np.min(np.hypot(drawn[:, 0] - px[7000], drawn[:, 1] - py[7000])) <= 0.5
    for start, stop in ((0, 3999), (4100, 10_000)):
        assert np.min(np.hypot(drawn[:, 0] - px[start], drawn[:, 1] - py[start])) <= 0.5
        assert np.min(np.hypot(drawn[:, 0] - px[stop], drawn[:, 1] - py[stop])) <= 0.5
    # nothing drawn inside the gap
    assert not np.any((drawn[:, 0] > px[4000] + 0.5) & (drawn[:, 0] < px[4099] - 0.5))


def test_the_data_lies_inside_the_panel_with_five_percent_margins():
    y = np.linspace(-2.0, 6.0, 500)
    root = parse(one_panel(y))
    (panel,) = panels(root)
    Y = transform_from_ticks(*y_ticks(panel))
    frame = panel.find("./s:rect[@class='frame']", NS)
    top, height = float(frame.get("y")), float(frame.get("height"))
    # the data's ends sit 5 % of the data's span inside the frame: span/(1 + 2*0.05) of the height
    assert Y(6.0) == pytest.approx(top + 0.05 / 1.1 * height, abs=0.05)
    assert Y(-2.0) == pytest.approx(top + height - 0.05 / 1.1 * height, abs=0.05)


def test_stacked_panels_share_the_x_axis():
    t = np.linspace(0.0, 4.0, 50)
    chart = Chart(tuple(Panel((Line(t, np.sin(k * t)),), ylabel=f"p{k}") for k in range(3)))
    root = parse(svg.render(chart))
    grid_x = []
    for panel in panels(root):
        d = panel.find("./s:path[@class='grid']", NS).get("d")
        grid_x.append(sorted(float(x) for x in re.findall(r"M([0-9.]+) [0-9.]+V", d)))
    assert grid_x[0] == grid_x[1] == grid_x[2] and len(grid_x[0]) >= 3
    assert len(root.findall(".//s:g[@class='xticks']/s:text", NS)) == len(grid_x[0])  # labels under the last only


# -- ticks -----------------------------------------------------------------------------------------


def test_log_axis_ticks_are_the_powers_of_ten_inside_its_range():
    t = np.linspace(0.0, 5.0, 2000)
    y = 0.5 * np.exp(-3 * t) + 1e-7  # from 0.5 down to about 1e-7
    root = parse(one_panel(y, t, log=True))
    (panel,) = panels(root)
    values, pixels = y_ticks(panel)
    exponents = np.log10(values)
    assert np.allclose(exponents, np.round(exponents))  # every major tick is a power of ten
    powers = [int(e) for e in np.round(exponents)]
    assert powers == list(range(powers[0], powers[-1] + 1))  # upwards, each decade once
    low, high = float(y.min()), float(y.max())
    margin = 0.05 * math.log10(high / low)  # the limits: the data's, 5 % of its decades wider each side
    inside = range(math.ceil(math.log10(low) - margin), math.floor(math.log10(high) + margin) + 1)
    assert powers == list(inside)  # every power of ten within the limits, and only those
    transform_from_ticks(values, pixels, log=True)  # equally spaced decades: a log scale
    # and the line is drawn through that log transform
    Y = transform_from_ticks(values, pixels, log=True)
    (line,) = polylines(panel)
    drawn = np.concatenate(line)
    assert drawn[:, 1].min() == pytest.approx(float(Y(high)), abs=0.1)
    assert drawn[:, 1].max() == pytest.approx(float(Y(low)), abs=0.1)


@pytest.mark.parametrize("low, high", [(1e-12, 1e3), (2e-3, 3e-3), (0.3, 2.0), (1e-5, 1e-4)])
def test_log_ticks_lie_inside_the_range(low, high):
    major, minor = svg.log_ticks(low, high)
    assert len(major) >= 2
    assert np.all((major >= low * (1 - 1e-9)) & (major <= high * (1 + 1e-9)))
    assert np.all((minor >= low * (1 - 1e-9)) & (minor <= high * (1 + 1e-9)))
    decades = np.arange(math.ceil(math.log10(low)), math.floor(math.log10(high)) + 1)
    if len(decades) >= 2:
        exponents = np.log10(major)
        assert np.allclose(exponents, np.round(exponents)) and len(major) <= 8
        assert set(np.round(exponents)) <= set(decades)
    for value in major:
        assert tick_value(svg.log_label(value)) == pytest.approx(value, rel=1e-3)


@pytest.mark.parametrize("seed", range(40))
def test_linear_ticks_are_nice_multiples_inside_the_range(seed):
    rng = np.random.default_rng(seed)
    scale = 10.0 ** rng.uniform(-8, 8)
    lo = rng.uniform(-1, 1) * scale
    hi = lo + rng.uniform(1e-3, 2) * scale
    ticks, step = svg.linear_ticks(lo, hi, target=5)
    mantissa = step / 10.0 ** math.floor(math.log10(step) + 1e-12)
    assert min(abs(mantissa - m) for m in (1, 2, 2.5, 5)) < 1e-9
    assert 2 <= len(ticks) <= 11
    assert np.all((ticks >= lo - 1e-9 * step) & (ticks <= hi + 1e-9 * step))
    assert np.allclose(ticks / step, np.round(ticks / step), atol=1e-6)
    assert (hi - lo) / step <= 5 * (1 + 1e-9)  # the smallest nice step that gives at most `target` intervals
    labels, factor = svg.linear_labels(ticks, step)
    power = int(factor.replace("×10", "").translate(_POWER)) if factor else 0
    back = np.array([tick_value(s) for s in labels]) * 10.0**power
    assert np.allclose(back, ticks, rtol=0, atol=step * 1e-6)  # each label reads back as its tick
    assert len(set(labels)) == len(labels)


# -- decimation keeps what is seen ------------------------------------------------------------------


def test_decimation_keeps_every_column_s_first_last_and_extremes():
    rng = np.random.default_rng(3)
    n = 20_000
    px = np.sort(rng.uniform(10.0, 310.0, n))
    py = 100 + 40 * np.sin(px / 7) + rng.normal(0, 3, n)
    py[::997] += 30  # spikes
    kept = svg.decimate(px, py)
    assert np.all(np.diff(kept) > 0)  # in order, no repeats
    column = np.floor(px).astype(int)
    for c in np.unique(column):
        all_ = np.flatnonzero(column == c)
        mine = kept[column[kept] == c]
        assert 1 <= len(mine) <= 4
        assert all_[0] in mine and (all_[-1] in mine or np.ptp(py[all_]) <= 0.5)
        if np.ptp(py[all_]) > 0.5:
            assert py[mine].max() == py[all_].max() and py[mine].min() == py[all_].min()
        else:  # a column within half a pixel: one point, within half a pixel of every other
            assert np.all(np.abs(py[all_] - py[mine[0]]) <= 0.5)


def test_simplification_keeps_every_point_within_its_tolerance():
    rng = np.random.default_rng(5)
    px = np.linspace(0, 600, 2400)
    py = 200 + 80 * np.sin(px / 40) + np.where(rng.uniform(size=px.size) < 0.01, rng.normal(0, 20, px.size), 0)
    kept = svg.simplify(px, py, tolerance=0.2)
    assert kept[0] == 0 and kept[-1] == len(px) - 1 and np.all(np.diff(kept) > 0)
    assert len(kept) < len(px) / 3
    # each point's distance to the kept segment spanning it
    stretch = np.clip(np.searchsorted(kept, np.arange(len(px)), side="right") - 1, 0, len(kept) - 2)
    a, b = kept[stretch], kept[stretch + 1]
    d = np.stack([px[b] - px[a], py[b] - py[a]], axis=1)
    e = np.stack([px - px[a], py - py[a]], axis=1)
    t = np.clip(np.sum(e * d, axis=1) / np.maximum(np.sum(d * d, axis=1), 1e-300), 0, 1)
    assert np.max(np.hypot(*(e - t[:, None] * d).T)) <= 0.2
    # a straight line keeps its ends (and the chunk points) only
    straight = svg.simplify(np.arange(100.0), 2 * np.arange(100.0), tolerance=0.2, chunk=1000)
    assert list(straight) == [0, 99]


def test_a_turn_back_within_a_column_is_kept():
    # down 5 px, back up 2: the point at the bottom lies on the line through the ends, beyond their segment
    kept = svg.simplify(np.array([0.0, 0.0, 0.0]), np.array([0.0, 5.0, 3.0]), tolerance=0.2)
    assert list(kept) == [0, 1, 2]


# -- what must not crash ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "y, log",
    [
        (np.full(50, np.nan), False),
        (np.full(50, np.nan), True),
        (np.full(50, 3.25), False),
        (np.zeros(50), False),
        (np.zeros(50), True),  # nothing positive on a log axis
        (np.full(50, 1e-6), True),
        (np.empty(0), False),
        (np.array([1.0, np.inf, -np.inf, 2.0]), False),
        (np.full(50, 1e12), False),
    ],
    ids=["nan", "nan-log", "constant", "zero", "zero-log", "constant-log", "empty", "infinite", "huge"],
)
def test_degenerate_series_give_a_valid_figure(y, log):
    text = one_panel(y, log=log)
    root = parse(text)
    assert re.search(r"\b(nan|inf)\b", text, re.IGNORECASE) is None
    (panel,) = panels(root)
    values, pixels = y_ticks(panel)
    assert len(values) >= 2 and np.all(np.isfinite(values))
    transform_from_ticks(values, pixels, log=log)
    finite = y[np.isfinite(y) & ((y > 0) if log else True)]
    if finite.size:  # the drawable values lie between the outer ticks' neighbours, inside the frame
        (line,) = polylines(panel)
        frame = panel.find("./s:rect[@class='frame']", NS)
        top, bottom = float(frame.get("y")), float(frame.get("y")) + float(frame.get("height"))
        drawn = np.concatenate(line)
        assert np.all((drawn[:, 1] >= top) & (drawn[:, 1] <= bottom))


@pytest.mark.parametrize("entries, columns", [(1, 3), (4, 3), (5, 3), (6, 3), (7, 2), (3, 1)])
def test_the_legend_holds_every_labelled_line_once(entries, columns):
    t = np.linspace(0, 1, 20)
    lines = tuple(Line(t, t * k, label=f"line {k}") for k in range(entries)) + (Line(t, -t),)  # one unlabelled
    root = parse(svg.render(Chart((Panel(lines, legend_columns=columns),))))
    labels = [e.text for e in root.findall(".//s:g[@class='legend']/s:text", NS)]
    assert labels == [f"line {k}" for k in range(entries)]  # filled column by column, in order
    xs = sorted({float(e.get("x")) for e in root.findall(".//s:g[@class='legend']/s:text", NS)})
    rows = math.ceil(entries / min(columns, entries))
    assert len(xs) == math.ceil(entries / rows) <= columns  # no empty column


def test_an_empty_chart_and_odd_text_are_valid_svg():
    parse(svg.render(Chart(())))
    parse(svg.render(Chart((Panel(message="no edges"),), title='a <b> & "c"', xlabel="x < y")))
    chart = Chart((Panel((Line([0, 1], [0, 1], label="<&>", dashed=True),), ylabel="Δf & <", legend_columns=2),))
    root = parse(svg.render(chart))
    assert root.find(".//s:g[@class='legend']/s:text", NS).text == "<&>"


# -- the run's figures --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_result():
    from formation.scenario import build, load_scenario
    from formation.simulation import simulate

    built = build(load_scenario(ROOT / "scenarios" / "paper.yaml").with_duration(2.0))
    return built, simulate(built.controller, built.settings, built.initial)


def test_the_paper_figures_draw_the_result(paper_result, tmp_path):
    built, result = paper_result
    paths = plots.write_figures(result, tmp_path, units=built.edge_units(), row_labels=built.edge_row_labels(), title="paper")
    assert {name: p.name for name, p in paths.items()} == {
        "leader_error": "leader_error.svg", "formation_errors": "formation_errors.svg", "joints": "joints.svg",
    }
    root = parse(paths["formation_errors"].read_text(encoding="utf-8"))
    assert root.find("s:title", NS).text == "paper: formation errors"
    assert [p.text for p in root.findall(".//s:text[@class='ylabel']", NS)] == [f"Δf {e} (rad)" for e in result.edge_names]
    X = transform_from_ticks(*x_ticks(root))
    for panel, edge in zip(panels(root), result.edge_names):
        Y = transform_from_ticks(*y_ticks(panel))
        for row, pieces in enumerate(polylines(panel)):
            drawn = np.concatenate(pieces)
            data = result.residual[edge][:, row]
            px, py = X(result.time), Y(data)
            k = np.clip(np.searchsorted(px, drawn[:, 0]), 0, len(px) - 1)
            assert np.all(np.abs(px[k] - drawn[:, 0]) <= 0.5)
            near = np.abs(py[k] - drawn[:, 1])  # the sample at that pixel, or its neighbour
            near = np.minimum(near, np.abs(py[np.maximum(k - 1, 0)] - drawn[:, 1]))
            assert np.all(near <= 0.5)
            # the extremes of each row are drawn (within the simplification's tolerance and the 0.1 px written)
            assert drawn[:, 1].min() == pytest.approx(py.min(), abs=svg.SIMPLIFY + 0.1)
            assert drawn[:, 1].max() == pytest.approx(py.max(), abs=svg.SIMPLIFY + 0.1)
    log_panel = panels(parse(paths["leader_error"].read_text(encoding="utf-8")))[1]
    values, _ = y_ticks(log_panel)
    assert np.allclose(np.log10(values), np.round(np.log10(values)))


def test_png_and_svg_are_drawn_from_the_same_chart(paper_result, tmp_path, monkeypatch):
    """One description per figure: the file's extension picks the renderer, both get the very chart."""
    from formation.viz import png

    _, result = paper_result
    seen = []
    monkeypatch.setattr(svg, "write", lambda chart, path: seen.append(("svg", chart)) or Path(path))
    monkeypatch.setattr(png, "write", lambda chart, path, dpi: seen.append(("png", chart)) or Path(path))
    chart = plots.leader_error_chart(result, title="paper")
    plots.draw(chart, tmp_path / "a.svg")
    plots.draw(chart, tmp_path / "a.png", dpi=80)
    assert [(kind, c is chart) for kind, c in seen] == [("svg", True), ("png", True)]
    with pytest.raises(ValueError, match="not 'a.gif'"):
        plots.draw(chart, tmp_path / "a.gif")
    with pytest.raises(ValueError, match="unknown figure format 'gif'"):
        plots.write_figures(result, tmp_path, figure_format="gif")
