"""The PNG figures (outputs.figure_format: png): drawn without constrained layout or mathtext, in a second process as in this one."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formation.scenario import build, load_scenario
from formation.simulation import simulate
from formation.viz import plots, png
from formation.viz.figure_worker import FigureWorker, FigureWorkerError, job

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def paper_run():
    scenario = load_scenario(ROOT / "scenarios" / "paper.yaml").with_duration(1.0)
    built = build(scenario)
    result = simulate(built.controller, built.settings, built.initial)
    options = {"units": built.edge_units(), "row_labels": built.edge_row_labels(), "title": "paper"}
    return result, options


def test_the_figure_process_draws_the_same_bytes_as_this_process(paper_run, tmp_path):
    result, options = paper_run
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir(), there.mkdir()
    charts = plots.charts(result, **options)
    with FigureWorker.start() as worker:
        worker.submit(job(charts, plots.figure_paths(charts, there, "png"), dpi=80))
        remote = worker.wait()
    local = plots.write_figures(result, here, figure_format="png", dpi=80, **options)
    assert set(remote) == set(local) == {"leader_error", "formation_errors", "joints"}
    for name, path in local.items():
        assert path.name == f"{name}.png" and remote[name] == there / path.name
        assert remote[name].read_bytes() == path.read_bytes(), name


def test_the_figure_process_reports_its_error(paper_run, tmp_path):
    result, options = paper_run
    charts = plots.charts(result, **options)
    with FigureWorker.start() as worker:
        worker.submit(job(charts, plots.figure_paths(charts, tmp_path / "missing" / "folder", "png")))
        with pytest.raises(FigureWorkerError, match=r"figure process failed: FileNotFoundError: .*missing/folder"):
            worker.wait()


def test_an_unused_figure_process_is_stopped():
    worker = FigureWorker.start()
    worker.close()
    assert worker._process.poll() is not None
    worker.close()  # idempotent


def test_the_png_renderer_loads_without_pinocchio():
    """The figure process imports formation.viz.png: matplotlib and the charts' modules, not Pinocchio nor the core."""
    code = (
        "import sys; from formation.viz import png; png.warm_up(); "
        "print(sorted(x for x in ('pinocchio', 'formation.robot', 'formation.simulation', 'yaml', 'matplotlib', 'meshcat') "
        "if x in sys.modules))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "['matplotlib']"


def test_start_if_wanted_draws_here_when_matplotlib_is_loaded_or_asked(monkeypatch):
    """One rule for formation-run and run_scenario: no second process when this one has matplotlib, or when told."""
    import formation.viz.figure_worker as figure_worker

    monkeypatch.setenv("FORMATION_FIGURE_PROCESS", "0")
    assert FigureWorker.start_if_wanted() is None
    monkeypatch.setenv("FORMATION_FIGURE_PROCESS", "1")
    monkeypatch.setitem(sys.modules, "matplotlib", sys.modules.get("matplotlib") or object())
    assert FigureWorker.start_if_wanted() is None
    monkeypatch.delitem(sys.modules, "matplotlib")
    started = []
    monkeypatch.setattr(figure_worker.FigureWorker, "start", classmethod(lambda cls: started.append(cls) or "worker"))
    assert FigureWorker.start_if_wanted() == "worker" and started == [FigureWorker]

    def fail(cls):
        raise FigureWorkerError("no process")

    monkeypatch.setattr(figure_worker.FigureWorker, "start", classmethod(fail))
    assert FigureWorker.start_if_wanted() is None


def test_a_failed_figure_process_falls_back_to_this_process(paper_run, tmp_path):
    from formation.runner import _figures

    result, options = paper_run

    class Broken:
        def wait(self):
            raise FigureWorkerError("the figure process is gone")

    notes = []
    charts = plots.charts(result, **options)
    paths = _figures(Broken(), charts, plots.figure_paths(charts, tmp_path, "png"), 80, notes.append)
    assert set(paths) == {"leader_error", "formation_errors", "joints"}
    assert all(path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for path in paths.values())
    assert notes == ["figures drawn in this process instead: the figure process is gone"]


@pytest.mark.parametrize(
    "label, plain",
    [
        (r"$\mathdefault{10^{-3}}$", "10⁻³"),
        (r"$\mathdefault{10^{0}}$", "10⁰"),
        (r"$\mathdefault{2\times10^{-5}}$", "2×10⁻⁵"),
        (r"$\mathdefault{-10^{12}}$", "−10¹²"),
        (r"$\mathdefault{0.5}$", "0.5"),
        ("", ""),
        (r"$x^2$", r"$x^2$"),  # anything else is left to matplotlib
    ],
)
def test_log_tick_labels_become_plain_text(label, plain):
    assert png._plain_power(label) == plain


def _drawn(figure_path_function, result, tmp_path, **options):
    """Draw one figure and keep the Figure (savefig is where the tick labels are made)."""
    from matplotlib.figure import Figure

    kept = []
    original = Figure.savefig

    def keep(self, *args, **kwargs):
        kept.append(self)
        return original(self, *args, **kwargs)

    Figure.savefig = keep
    try:
        figure_path_function(result, tmp_path / "f.png", **options)
    finally:
        Figure.savefig = original
    return kept[0]


def test_log_axes_are_labelled_every_decade_without_mathtext(paper_run, tmp_path):
    result, _ = paper_run
    figure = _drawn(plots.plot_leader_error, result, tmp_path, title="a $ in a name")
    logarithmic = figure.axes[1]
    assert logarithmic.get_yscale() == "log"
    labels = [t.get_text() for t in logarithmic.yaxis.get_ticklabels() if t.get_text()]
    assert labels and all("$" not in label for label in labels)
    low, high = logarithmic.get_ylim()
    decades = [label for label in labels if label.startswith("10")]
    assert len(decades) >= int(np.floor(np.log10(high)) - np.ceil(np.log10(low)))  # one label per decade or so
    assert figure.axes[0].get_title().startswith("a $ in a name")  # plain text, no math


def test_fitted_margins_keep_every_label_inside_the_figure(paper_run, tmp_path):
    result, options = paper_run
    for draw in (plots.plot_leader_error, plots.plot_joints):
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        figure = _drawn(draw, result, tmp_path, title="paper")
        renderer = FigureCanvasAgg(figure).get_renderer()
        width, height = figure.bbox.width, figure.bbox.height
        for axis in figure.axes:
            box = axis.get_tightbbox(renderer)
            assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= width + 1 and box.y1 <= height + 1
            # and not much room wasted on the left: the label sits within 0.1 in of the edge
            assert box.x0 < 0.1 * figure.dpi


def _children():
    import psutil

    return [p for p in psutil.Process().children(recursive=True) if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]


@pytest.mark.parametrize("figures", [True, False])
def test_formation_run_leaves_no_figure_process_behind(tmp_path, monkeypatch, figures):
    """formation-run --figure-format png starts the figure process before it reads the scenario; it ends with the run
    either way."""
    from formation.cli import main

    monkeypatch.setenv("FORMATION_FIGURE_PROCESS", "1")
    text = (ROOT / "scenarios" / "paper.yaml").read_text().replace("figures: true", f"figures: {str(figures).lower()}")
    text = text.replace("../robots/", str(ROOT / "robots") + "/")
    (tmp_path / "s.yaml").write_text(text)
    before = {p.pid for p in _children()}
    arguments = [str(tmp_path / "s.yaml"), "--no-viz", "--quiet", "--duration", "0.2", "--out", str(tmp_path / "run")]
    code = main(arguments + ["--figure-format", "png"])
    assert code == 0
    assert (tmp_path / "run" / "joints.png").is_file() == figures
    assert {p.pid for p in _children()} <= before


def test_the_figure_process_is_used_with_a_spare_core_or_when_asked():
    from formation.viz.figure_worker import wanted

    assert wanted({}, load=0.3, cores=2) and not wanted({}, load=0.8, cores=2)
    assert wanted({}, load=2.0, cores=4) and not wanted({}, load=3.0, cores=4)
    assert not wanted({}, load=0.0, cores=1)
    assert wanted({"FORMATION_FIGURE_PROCESS": "1"}, load=9.0, cores=1)
    assert not wanted({"FORMATION_FIGURE_PROCESS": "off"}, load=0.0, cores=8)
