"""The run's figures (formation.viz.figures, matplotlib): what is drawn is the data, in a second process as in this one.

The checks read the matplotlib figures themselves (their lines' data, scales,
labels, legends) and the files written (well-formed SVG, PNG), so they hold
whatever matplotlib's look; the figure process (formation.viz.figure_worker)
must write the same bytes as this process and leave nothing running.
"""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import psutil
import pytest

from formation.scenario import build, load_scenario
from formation.simulation import simulate
from formation.viz import figures
from formation.viz.figure_worker import (
    FigureWorker, FigureWorkerError, Parts, balanced_parts, draw_in_parts, wanted,
)
from formation.viz.figures import FigureData, FigureJob

ROOT = Path(__file__).resolve().parents[1]
PAPER_FIGURES = {"leader_error", "formation_errors", "joints"}


@pytest.fixture(scope="module")
def paper_run():
    scenario = load_scenario(ROOT / "scenarios" / "paper.yaml").with_duration(1.0)
    built = build(scenario)
    result = simulate(built.controller, built.settings, built.initial)
    options = {"units": built.edge_units(), "row_labels": built.edge_row_labels(), "title": "paper"}
    return result, options


@pytest.fixture(scope="module")
def regulation_run():
    built = build(load_scenario(ROOT / "scenarios" / "regulation.yaml").with_duration(1.0))
    return simulate(built.controller, built.settings, built.initial)


def same_data(drawn, expected) -> None:
    """A line's data is the series, its non-finite samples as gaps (NaN)."""
    expected = np.asarray(expected, dtype=float)
    np.testing.assert_array_equal(np.asarray(drawn, dtype=float), np.where(np.isfinite(expected), expected, np.nan))


def labelled(axis) -> list:
    return [line for line in axis.get_lines() if not line.get_label().startswith("_")]


def parse_svg(path: Path) -> ET.Element:
    root = ET.fromstring(path.read_bytes())  # well-formed XML or this raises
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    return root


# -- what each figure shows ----------------------------------------------------------------------


def test_the_leader_error_figure_draws_the_error_and_its_magnitude_on_a_log_axis(paper_run):
    result, _ = paper_run
    figure = figures.leader_error_figure(result, title="paper")
    linear, logarithmic = figure.axes
    assert linear.get_title() == "paper: leader 1 tracking error"
    assert logarithmic.get_yscale() == "log" and linear.get_yscale() == "linear"
    assert [line.get_label() for line in labelled(linear)] == ["joint 1", "joint 2"]
    for k, (a, b) in enumerate(zip(labelled(linear), labelled(logarithmic))):
        np.testing.assert_array_equal(a.get_xdata(), result.time)
        same_data(a.get_ydata(), result.leader_error[:, k])
        magnitude = np.abs(result.leader_error[:, k])
        same_data(b.get_ydata(), np.where(magnitude > 0, magnitude, np.nan))  # log scale: zeros are gaps
    assert linear.get_xlabel() == "" and logarithmic.get_xlabel() == "time (s)"  # under the last panel only


def test_the_formation_errors_figure_has_one_panel_per_edge_with_its_unit_and_rows(paper_run):
    result, options = paper_run
    figure = figures.formation_errors_figure(result, units=options["units"], row_labels=options["row_labels"])
    assert len(figure.axes) == len(result.edge_names)
    for axis, edge in zip(figure.axes, result.edge_names):
        assert axis.get_ylabel() == f"Δf {edge} (rad)"
        rows = labelled(axis)
        assert len(rows) == result.residual[edge].shape[1]
        for k, line in enumerate(rows):
            same_data(line.get_ydata(), result.residual[edge][:, k])
        # the legend holds every row once, in order
        assert [t.get_text() for t in axis.get_legend().get_texts()] == [line.get_label() for line in rows]


def test_the_joints_figure_has_every_robot_and_the_reference_dashed(paper_run):
    result, _ = paper_run
    figure = figures.joints_figure(result)
    assert len(figure.axes) == 2  # the planar arms' two joints
    for k, axis in enumerate(figure.axes):
        lines = {line.get_label(): line for line in labelled(axis)}
        assert set(lines) == {f"robot {name}" for name in result.q} | {"q_Ld"}
        for name, q in result.q.items():
            same_data(lines[f"robot {name}"].get_ydata(), q[:, k])
        same_data(lines["q_Ld"].get_ydata(), result.leader_reference[:, k])
        assert lines["q_Ld"].get_linestyle() == "--"


def test_the_lyapunov_figure_is_drawn_for_regulation_only(paper_run, regulation_run):
    paper, _ = paper_run
    assert set(figures.figures(paper)) == PAPER_FIGURES
    with pytest.raises(ValueError, match="only regulation records V"):
        figures.lyapunov_figure(paper)
    assert set(figures.figures(regulation_run)) == PAPER_FIGURES | {"lyapunov"}
    (axis,) = figures.lyapunov_figure(regulation_run).axes
    (line,) = axis.get_lines()
    same_data(line.get_ydata(), regulation_run.lyapunov)
    assert axis.get_ylabel() == "V (J)"


def test_a_diverged_run_says_so_in_its_titles_and_its_last_samples_are_gaps(paper_run, tmp_path):
    result, options = paper_run
    data = FigureData.of(result)
    data.q = {name: q.copy() for name, q in data.q.items()}
    data.q["2"][-3:] = np.inf
    data.status = "diverged"
    figure = figures.joints_figure(data, title="paper")
    assert figure.axes[0].get_title() == f"paper: joint positions [diverged at t = {result.time[-1]:.3f} s]"
    robot_2 = next(line for line in figure.axes[0].get_lines() if line.get_label() == "robot 2")
    assert np.all(np.isnan(robot_2.get_ydata()[-3:]))
    paths = figures.write_figures(data, tmp_path, **options)
    for path in paths.values():
        assert b"nan" not in path.read_bytes().lower().replace(b"nano", b"")


def _drawn(plot, result, tmp_path, **options):
    """Draw one figure to PNG and keep the Figure (savefig is where the tick labels are made)."""
    from matplotlib.figure import Figure

    kept = []
    original = Figure.savefig

    def keep(self, *args, **kwargs):
        kept.append(self)
        return original(self, *args, **kwargs)

    Figure.savefig = keep
    try:
        plot(result, tmp_path / "f.png", **options)
    finally:
        Figure.savefig = original
    return kept[0]


def test_log_axes_are_labelled_every_decade_without_mathtext(paper_run, tmp_path):
    result, _ = paper_run
    figure = _drawn(figures.plot_leader_error, result, tmp_path, title="a $ in a name")
    logarithmic = figure.axes[1]
    labels = [t.get_text() for t in logarithmic.yaxis.get_ticklabels() if t.get_text()]
    assert labels and all("$" not in label for label in labels)
    low, high = logarithmic.get_ylim()
    decades = [label for label in labels if label.startswith("10")]
    assert len(decades) >= int(np.floor(np.log10(high)) - np.ceil(np.log10(low)))  # one label per decade or so
    assert figure.axes[0].get_title().startswith("a $ in a name")  # plain text, no math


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
    assert figures._plain_power(label) == plain


def test_fitted_margins_keep_every_label_inside_the_figure(paper_run, tmp_path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    result, _ = paper_run
    for plot in (figures.plot_leader_error, figures.plot_joints, figures.plot_formation_errors):
        figure = _drawn(plot, result, tmp_path, title="paper")
        renderer = FigureCanvasAgg(figure).get_renderer()
        width, height = figure.bbox.width, figure.bbox.height
        for axis in figure.axes:
            box = axis.get_tightbbox(renderer)
            assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= width + 1 and box.y1 <= height + 1
            # and not much room wasted on the left: the label sits within 0.1 in of the edge
            assert box.x0 < 0.1 * figure.dpi


DEGENERATE = {
    "nan": np.full(50, np.nan),
    "constant": np.full(50, 0.3),
    "zero": np.zeros(50),
    "infinite": np.array([1.0, np.inf, -np.inf, 2.0] * 12 + [1.0, 2.0]),
    "huge": np.full(50, 1e12),
    "tiny": np.geomspace(1e-300, 1e-290, 50),
}


@pytest.mark.parametrize("name", sorted(DEGENERATE))
def test_degenerate_series_give_valid_figures(name, tmp_path):
    """Every figure of a run whose series are NaN, constant, zero, infinite, huge or tiny is a valid SVG and PNG."""
    y = DEGENERATE[name]
    t = np.linspace(0.0, 1.0, len(y))
    data = FigureData(
        time=t, q={"a": np.c_[y, y], "b <&>": np.c_[y, -y]}, residual={"a-b <&>": np.c_[y, y, y]},
        edge_names=["a-b <&>"], leader="a", leader_error=np.c_[y, y], leader_reference=np.c_[y, y],
        lyapunov=np.abs(y), status="completed",
    )
    for figure_format in ("svg", "png"):
        folder = tmp_path / figure_format
        folder.mkdir()
        paths = figures.write_figures(data, folder, figure_format=figure_format, title='a <b> & "c" $x$')
        assert set(paths) == PAPER_FIGURES | {"lyapunov"}
        for path in paths.values():
            if figure_format == "svg":
                parse_svg(path)
            else:
                assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_run_without_edges_says_so(paper_run):
    result, _ = paper_run
    data = FigureData.of(result)
    data.edge_names, data.residual = [], {}
    figure = figures.formation_errors_figure(data)
    assert [t.get_text() for t in figure.axes[0].texts] == ["no edges"]


def test_svg_files_are_deterministic_and_keep_their_text(paper_run, tmp_path):
    result, options = paper_run
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    first = figures.write_figures(result, tmp_path / "a", **options)
    second = figures.write_figures(result, tmp_path / "b", **options)
    for name in PAPER_FIGURES:
        assert first[name].read_bytes() == second[name].read_bytes(), name
    texts = [t.text for t in parse_svg(first["formation_errors"]).iter("{http://www.w3.org/2000/svg}text")]
    assert "paper: formation errors" in texts and "Δf 1-2 (rad)" in texts


def test_the_file_s_extension_or_the_format_picks_svg_or_png_and_nothing_else(paper_run, tmp_path):
    result, _ = paper_run
    figure = figures.joints_figure(result)
    assert figures.save(figure, tmp_path / "a.svg").read_bytes().startswith(b"<?xml")
    assert figures.save(figure, tmp_path / "a.png", dpi=40).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="not 'a.gif'"):
        figures.save(figure, tmp_path / "a.gif")
    with pytest.raises(ValueError, match="unknown figure format 'gif'; valid: svg, png"):
        figures.write_figures(result, tmp_path, figure_format="gif")
    with pytest.raises(ValueError, match="unknown figure format 'gif'"):
        FigureJob.of(result, tmp_path, "gif")


# -- the figure process --------------------------------------------------------------------------


@pytest.mark.parametrize("figure_format", ["svg", "png"])
def test_the_figure_process_draws_the_same_bytes_as_this_process(paper_run, tmp_path, figure_format):
    result, options = paper_run
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir(), there.mkdir()
    with FigureWorker.start() as worker:
        worker.submit(FigureJob.of(result, there, figure_format, dpi=80, **options))
        remote = worker.wait()
    local = FigureJob.of(result, here, figure_format, dpi=80, **options).run()
    assert set(remote) == set(local) == PAPER_FIGURES
    for name, path in local.items():
        assert path.name == f"{name}.{figure_format}" and remote[name] == there / path.name
        assert remote[name].read_bytes() == path.read_bytes(), name


#: the paper's figures' panels as the run has them, and foreseen wrong (one of other panels, one missing, one
#: the run does not have)
FORESEEN = [
    {"leader_error": 2, "formation_errors": 4, "joints": 2},
    {"formation_errors": 3, "joints": 2, "lyapunov": 1},
]


@pytest.mark.parametrize("panels", FORESEEN)
def test_figures_made_before_their_data_are_the_same_bytes(paper_run, tmp_path, panels):
    """FigureWorker.prepare: the empty figures made (in the figure process and its parts' forks) before the job
    comes; the files are those an unprepared job writes in this process, byte for byte, whatever was foreseen."""
    result, options = paper_run
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir(), there.mkdir()
    with FigureWorker.start() as worker:
        worker.prepare(panels)
        with pytest.raises(FigureWorkerError, match="takes the panels once"):
            worker.prepare(panels)
        worker.submit(FigureJob.of(result, there, **options))
        remote = worker.wait()
    local = FigureJob.of(result, here, **options).run()
    assert set(remote) == set(local) == PAPER_FIGURES
    for name, path in local.items():
        assert remote[name].read_bytes() == path.read_bytes(), name


@pytest.mark.parametrize("panels", FORESEEN)
def test_prepared_figures_drawn_here_are_the_same_bytes(paper_run, tmp_path, panels):
    """figures.prepare in this process: each prepared figure used is taken out; same bytes as figures made anew."""
    result, options = paper_run
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir(), there.mkdir()
    prepared = figures.prepare(panels)
    drawn = FigureJob.of(result, there, **options).run(prepared=prepared)
    assert set(prepared) == set(panels) - PAPER_FIGURES  # (the lyapunov one: the run has no V(t))
    for name, path in FigureJob.of(result, here, **options).run().items():
        assert drawn[name].read_bytes() == path.read_bytes(), name


def test_parts_whose_job_never_comes_end(paper_run):
    """Parts started from the panels alone, then closed (the run needs no figures after all): the forks, which
    were making their empty figures or waiting for the job, have exited and been reaped."""
    parts = Parts({"leader_error": 2, "formation_errors": 4, "joints": 2}, cpus=2)
    pids = [pid for pid, _, _ in parts._forks]
    assert len(pids) == 1 and parts.ours == ["formation_errors"]
    parts.close()
    for pid in pids:
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)  # reaped by close(): no such child any more


def test_the_figure_process_reports_its_error(paper_run, tmp_path):
    result, options = paper_run
    with FigureWorker.start() as worker:
        worker.submit(FigureJob.of(result, tmp_path / "missing" / "folder", **options))
        with pytest.raises(FigureWorkerError, match=r"figure process failed: FileNotFoundError: .*missing/folder"):
            worker.wait()


def test_an_unused_figure_process_is_stopped():
    worker = FigureWorker.start()
    pid = worker.pid
    worker.close()
    assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    worker.close()  # idempotent


def test_the_figure_process_ends_with_its_parent_killed():
    """A parent killed with SIGKILL (no atexit, no close) leaves no figure process behind."""
    code = (
        "import sys, time\n"
        "from formation.viz.figure_worker import FigureWorker\n"
        "if __name__ == '__main__':\n"
        "    worker = FigureWorker.start()\n"
        "    print(worker.pid, flush=True)\n"
        "    time.sleep(600)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        child = psutil.Process(int(parent.stdout.readline()))
        parent.kill()
        parent.wait(60)
        child.wait(120)  # returns when it has exited (an event); the bound only catches a hang
    finally:
        if parent.poll() is None:
            parent.kill()


def test_the_figure_module_loads_without_pinocchio():
    """The figure process imports formation.viz.figures: NumPy and matplotlib, not Pinocchio nor the core."""
    code = (
        "import sys; from formation.viz import figures; figures.warm_up(); "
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


def test_a_daemon_process_draws_its_figures_itself(tmp_path):
    """A pool's or a cluster's worker (a study's) is a daemon: no figure process of its own, the figures drawn there."""
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    with context.Pool(1) as pool:  # pool workers are daemons
        started, drawn = pool.apply(_daemon_draws, (str(tmp_path),))
    assert started is None and drawn == sorted(f"{name}.svg" for name in PAPER_FIGURES)


def _daemon_draws(folder: str):
    built = build(load_scenario(ROOT / "scenarios" / "paper.yaml").with_duration(0.1))
    result = simulate(built.controller, built.settings, built.initial)
    started = FigureWorker.start_if_wanted()
    paths = FigureJob.of(result, folder).run()
    return started, sorted(p.name for p in paths.values())


def test_the_figure_process_is_used_unless_told_not_to():
    assert wanted({}) and wanted({"FORMATION_FIGURE_PROCESS": "1"})
    assert not any(wanted({"FORMATION_FIGURE_PROCESS": v}) for v in ("0", "off", "False", " no "))


def test_a_failed_figure_process_falls_back_to_this_process(paper_run, tmp_path):
    from formation.runner import _figures

    result, options = paper_run

    class Broken:
        def wait(self):
            raise FigureWorkerError("the figure process is gone")

    notes = []
    paths = _figures(Broken(), FigureJob.of(result, tmp_path, "png", dpi=80, **options), notes.append)
    assert set(paths) == PAPER_FIGURES
    assert all(path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for path in paths.values())
    assert notes == ["figures drawn in this process instead: the figure process is gone"]


def _children():
    return [p for p in psutil.Process().children(recursive=True) if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]


@pytest.mark.parametrize("figure_format", ["svg", "png"])
@pytest.mark.parametrize("draw", [True, False])
def test_formation_run_leaves_no_figure_process_behind(tmp_path, monkeypatch, draw, figure_format):
    """formation-run starts the figure process before it reads the scenario; it ends with the run either way."""
    from formation.cli import main

    monkeypatch.setenv("FORMATION_FIGURE_PROCESS", "1")
    text = (ROOT / "scenarios" / "paper.yaml").read_text().replace("figures: true", f"figures: {str(draw).lower()}")
    text = text.replace("../robots/", str(ROOT / "robots") + "/")
    (tmp_path / "s.yaml").write_text(text)
    before = {p.pid for p in _children()}
    arguments = [str(tmp_path / "s.yaml"), "--no-viz", "--quiet", "--duration", "0.2", "--out", str(tmp_path / "run")]
    assert main(arguments + ["--figure-format", figure_format]) == 0
    assert (tmp_path / "run" / f"joints.{figure_format}").is_file() == draw
    assert {p.pid for p in _children()} <= before


def test_the_figures_are_split_in_parts_of_about_equal_cost():
    assert balanced_parts({"leader_error": 2, "formation_errors": 4, "joints": 2}, 2) == [
        ["formation_errors"], ["leader_error", "joints"]
    ]
    assert balanced_parts({"leader_error": 2, "formation_errors": 4, "joints": 2}, 3) == [
        ["formation_errors"], ["leader_error"], ["joints"]
    ]
    assert balanced_parts({"leader_error": 2, "formation_errors": 1, "joints": 6, "lyapunov": 1}, 2) == [
        ["joints"], ["leader_error", "formation_errors", "lyapunov"]
    ]
    assert balanced_parts({"joints": 3}, 3) == [["joints"]]


def test_a_part_a_fork_could_not_draw_is_drawn_here(paper_run, tmp_path, monkeypatch):
    """draw_in_parts: when a forked part fails (here: children that exit 1 having drawn nothing), this process
    draws that part too, and every file is the one an undivided job writes, byte for byte."""
    import os

    result, options = paper_run
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir(), there.mkdir()
    monkeypatch.setattr(os, "fork", lambda: subprocess.Popen([sys.executable, "-c", "raise SystemExit(1)"]).pid)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    paths = draw_in_parts(FigureJob.of(result, there, **options))
    local = FigureJob.of(result, here, **options).run()
    assert list(paths) == list(local) and set(paths) == PAPER_FIGURES
    for name, path in local.items():
        assert paths[name].read_bytes() == path.read_bytes(), name


def test_the_figure_process_s_lighter_import_draws_the_same_bytes(paper_run, tmp_path):
    """warm_up in a fresh process defines matplotlib's artists without their generated set() docstrings; the
    figures are byte for byte those of a process that imported matplotlib as usual, and the hook is put back."""
    import pickle

    result, options = paper_run
    job = tmp_path / "job.pickle"
    job.write_bytes(pickle.dumps(FigureData.of(result)))
    draw = (
        "import pickle, sys\n"
        "{first}\n"
        "from formation.viz.figures import FigureJob, warm_up\n"
        "warm_up()\n"
        "import matplotlib.artist as a, matplotlib.text as t\n"
        "print(t.Text.set.__doc__ is None, a.Artist._update_set_signature_and_docstring.__name__)\n"
        "data = pickle.loads(open(sys.argv[1], 'rb').read())\n"
        "FigureJob.of(data, sys.argv[2], units={units!r}, row_labels={rows!r}).run()\n"
    )
    outputs = {}
    for label, first in (("light", "pass"), ("usual", "import matplotlib.figure")):
        out = tmp_path / label
        out.mkdir()
        code = draw.format(first=first, units=options["units"], rows=options["row_labels"])
        proc = subprocess.run([sys.executable, "-c", code, str(job), str(out)], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        outputs[label] = (proc.stdout.split(), {p.name: p.read_bytes() for p in out.iterdir()})
    assert outputs["light"][0] == ["True", "_update_set_signature_and_docstring"]
    assert outputs["usual"][0] == ["False", "_update_set_signature_and_docstring"]
    assert set(outputs["light"][1]) == {f"{name}.svg" for name in PAPER_FIGURES}
    assert outputs["light"][1] == outputs["usual"][1]
