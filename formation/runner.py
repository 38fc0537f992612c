"""One run of a scenario, as a library call: load → build → simulate → write the output folder.

:func:`run_scenario` is everything ``formation-run`` does except parsing
arguments, drawing progress and choosing the exit code. It writes, into one
output directory:

* ``result.npz``: :meth:`SimulationResult.save` (partial when the run diverged or was interrupted);
* ``summary.json``: see :func:`summarize`;
* ``scenario.yaml``: a copy of the scenario file as run;
* figures, SVG by default (``outputs.figure_format``: ``svg`` or ``png``):
  ``leader_error.svg`` (cf. the paper's Fig. 3), ``formation_errors.svg``
  (Fig. 4), ``joints.svg`` and, for regulation, ``lyapunov.svg`` (V(t) of
  eq. 16); see :mod:`formation.viz.figures`;
* with ``replay=True`` (``formation-run`` always): ``replay.html``, the run
  in the browser, offline (:mod:`formation.viz.replay`), and ``scene.json``,
  what ``formation-replay DIR`` needs to redraw it.

With a ``viewer`` (:class:`formation.viz.live.LiveView`) the run also streams
to the browser as it is simulated.

An existing output directory is never overwritten: it must not exist or be
empty (:class:`OutputDirectoryError` otherwise). The run claims it before it
simulates (:class:`formation.output_folder.OutputFolder`: a second run into it
is refused at once, and so is a folder that cannot be written), writes each file
whole, and ``summary.json`` last, listing the files; a stop signal that comes
while the folder is written is held until it is complete (:mod:`formation.signals`).
:func:`write_output_folder` is that writing, for a caller that simulated itself.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from .json_values import strict_json
from .errors import FormationError, list_choices, one_line
from .output_folder import OutputDirectoryError, OutputFolder
from .run_errors import RunErrors
from .run_margins import margins_along_run
from .results import SimulationResult
from .scenario import BuiltScenario, Scenario, build, load_scenario
from .scenario.spec import plain_values
from .signals import SignalHold, held, stop_reason
from .viz import FIGURE_FORMATS

__all__ = [
    "ENGINES",
    "OutputDirectoryError",
    "RunOutcome",
    "claim_output_dir",
    "default_output_dir",
    "format_summary",
    "run_scenario",
    "simulate_and_summarize",
    "simulate_scenario",
    "summarize",
    "write_output_folder",
]

SUMMARY_VERSION = 1


@dataclass
class RunOutcome:
    """What :func:`run_scenario` produced.

    Attributes:
        scenario: the scenario as run (with any duration override).
        result: the recorded run (partial unless ``result.status == "completed"``).
        summary: the contents of ``summary.json``.
        out_dir: the output directory.
        paths: every file written, by role (``"result"``, ``"summary"``, ``"scenario"``, figure names).
        wall_time: seconds spent simulating.
        notes: what the views had to say (missing meshes drawn as primitives, a replay not written).
    """

    scenario: Scenario
    result: SimulationResult
    summary: dict
    out_dir: Path
    paths: dict[str, Path] = field(default_factory=dict)
    wall_time: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def status(self) -> str:
        return self.result.status

    @property
    def converged(self) -> bool:
        return bool(self.summary["converged"])


def default_output_dir(scenario: Scenario, runs_dir: str | Path = "runs", now: datetime | None = None) -> Path:
    """``runs/<scenario-name>-<YYYYmmdd-HHMMSS>``, with ``-2``, ``-3``, ... if that exists."""
    return next(_default_candidates(scenario, runs_dir, now))


def _default_candidates(scenario: Scenario, runs_dir: str | Path, now: datetime | None = None):
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    base = Path(runs_dir) / f"{scenario.name}-{stamp}"
    candidate, k = base, 1
    while True:
        if not candidate.exists():
            yield candidate
        k += 1
        candidate = base.with_name(f"{base.name}-{k}")


def claim_output_dir(out_dir: str | Path | None, scenario: Scenario, runs_dir: str | Path = "runs") -> OutputFolder:
    """The output folder of a run, claimed (:meth:`OutputFolder.claim`): ``out_dir``, or else
    :func:`default_output_dir`'s (the next free name, also when another run takes one meanwhile).

    Raises:
        OutputDirectoryError: ``out_dir`` is a file, not empty, another run's, or cannot be created or written.
    """
    if out_dir is not None:
        return OutputFolder.claim(out_dir)
    for candidate in _default_candidates(scenario, runs_dir):
        try:
            return OutputFolder.claim(candidate, new=True)
        except OutputDirectoryError:
            if not candidate.exists():  # not taken: it cannot be made (the runs folder is not writable)
                raise


def run_scenario(
    scenario: Scenario | str | Path,
    out_dir: str | Path | None = None,
    *,
    duration: float | str | None = None,
    figures: bool | None = None,
    figure_format: str | None = None,
    observers: Sequence = (),
    runs_dir: str | Path = "runs",
    on_start=None,
    viewer=None,
    replay: bool = False,
    on_note=None,
    engine: str = "auto",
    on_built=None,
    figure_worker=None,
    replay_worker=None,
) -> RunOutcome:
    """Run one scenario and write its output directory.

    Args:
        scenario: a validated :class:`Scenario` or the path of a scenario file.
        out_dir: the output directory (must not exist or be empty); ``None``:
            :func:`default_output_dir` under ``runs_dir``.
        duration: overrides ``simulation.duration`` (s).
        figures: overrides ``outputs.figures``.
        figure_format: overrides ``outputs.figure_format`` (``"svg"`` or ``"png"``).
        observers: passed to :func:`formation.simulation.simulate` (e.g. a progress bar).
        runs_dir: where default output directories go.
        on_start: called as ``on_start(built, out_dir)`` just before simulating.
        on_built: called as ``on_built(built)`` once the scenario is built, before
            the output directory is made or a viewer started (``formation-run``
            prints the stability pre-check here; an exception raised by it
            stops the run with nothing written).
        viewer: a :class:`formation.viz.live.LiveView`, started once the
            scenario is built: the scene is loaded into it and its stream
            observes the run (the caller then calls ``viewer.finish()``; see
            :mod:`formation.viz.live`).
        replay: also write ``replay.html`` and ``scene.json`` (what
            ``formation-replay`` needs to redraw the run); ``formation-run``
            always does.
        on_note: called with each note about the views (a robot drawn with
            primitive shapes because a mesh is missing, a replay not written, ...).
        engine: ``"auto"`` (the compiled loop of :mod:`formation.fast` when it
            was built and computes the formation: the paper's controllers,
            revolute/prismatic/continuous joints, every edge kind of
            :data:`formation.constraints.CONSTRAINT_KINDS`; the per-robot path for anything else),
            ``"fast"`` (or a FormationError saying why not) or ``"reference"``
            (always the per-robot path). They give the same trajectories to 1e-9
            (tests/test_fast_path.py, tests/test_native.py, tests/test_imperfections.py).
        figure_worker: a started :class:`formation.viz.figure_worker.FigureWorker`
            to draw the figures (``formation-run`` starts one before its imports);
            this call closes it. ``None``: one is started here
            (:meth:`~formation.viz.figure_worker.FigureWorker.start_if_wanted`).
        replay_worker: a started :class:`formation.viz.replay_worker.ReplayWorker` to write
            ``replay.html`` (``formation-run`` starts one before its imports); it gets the
            scene once the scenario is built, and loads it while the run simulates; this
            call closes it. ``None``: one is started here when ``replay``
            (:meth:`~formation.viz.replay_worker.ReplayWorker.start_if_wanted`).

    Returns:
        The outcome; ``outcome.result.status`` says whether the run completed,
        diverged or was interrupted (all three write their files).

    Raises:
        ScenarioError: the scenario is invalid (nothing is simulated or written).
        OutputDirectoryError: the output directory exists and is not empty, another run
            is writing it, or it cannot be created or written (nothing is simulated); or
            a file of it cannot be written.
        KeyboardInterrupt: a stop signal came while the output directory was written;
            it was written in full first (:mod:`formation.signals`).
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if duration is not None:
        scenario = scenario.with_duration(duration)
    draw = scenario.outputs.figures if figures is None else figures
    figure_format = scenario.outputs.figure_format if figure_format is None else figure_format
    if figure_format not in FIGURE_FORMATS:
        raise FormationError(f"unknown figure format {figure_format!r}; valid: {list_choices(FIGURE_FORMATS)}")
    # the helper processes import matplotlib and meshcat while the run is built and simulated
    # (formation.viz.figure_worker, formation.viz.replay_worker)
    worker = figure_worker
    if worker is not None and not draw:
        worker.close()
        worker = None
    elif worker is None and draw:
        from .viz.figure_worker import FigureWorker

        worker = FigureWorker.start_if_wanted()
    if replay_worker is not None and not replay:
        replay_worker.close()
        replay_worker = None
    elif replay_worker is None and replay:
        from .viz.replay_worker import ReplayWorker

        replay_worker = ReplayWorker.start_if_wanted()
    try:
        return _run(
            scenario, out_dir, draw, figure_format, worker, replay_worker, observers=observers, runs_dir=runs_dir,
            on_start=on_start, viewer=viewer, replay=replay, on_note=on_note, engine=engine, on_built=on_built,
        )
    finally:
        for helper in (worker, replay_worker):
            if helper is not None:
                helper.close()


def _run(scenario: Scenario, out_dir, draw: bool, figure_format: str, worker, replay_worker, *, observers, runs_dir,
         on_start, viewer, replay, on_note, engine, on_built) -> RunOutcome:
    """:func:`run_scenario` once the scenario is loaded and the helper processes (or ``None``) started."""
    built = build(scenario)
    if on_built is not None:
        on_built(built)
    if worker is not None:  # it makes the empty figures while the run simulates
        worker.prepare(_figure_panels(built))
    folder = claim_output_dir(out_dir, scenario, runs_dir)
    try:
        notes: list[str] = []

        def note(message: str) -> None:
            notes.append(message)
            if on_note is not None:
                on_note(message)

        observers = list(observers)
        # replay.html alone needs no mesh loaded that was loaded before (stand-ins, formation.viz.meshes)
        scene = _scene(built, note, stand_ins=viewer is None) if (viewer is not None or replay) else None
        job = None  # (made once: its cache lookup pickles the scene)
        if replay_worker is not None:
            job = _replay_job(scene, built, folder) if replay and scene is not None else None
            if job is not None and not job.cached:
                replay_worker.take(job)
            else:  # (a scene it cannot be sent, or one the replay cache holds: written here, for less)
                replay_worker.close()
                replay_worker = None
        if viewer is not None and scene is not None:
            stream = viewer.attach(scene, {name: state.q for name, state in built.initial.items()},
                                   leader=built.graph.leader, leader_motion=_leader_motion(built))
            if stream is not None:
                observers.append(stream)
        if on_start is not None:
            on_start(built, folder.path)

        hold = SignalHold()
        try:
            start = time.perf_counter()
            result, _ = _simulate(built, [*observers, _HoldFromTheLastSample(hold, built.settings.samples)], engine)
            wall_time = time.perf_counter() - start
            hold.start()
            if result.status == "interrupted":
                result.stop_reason = stop_reason(result.stop_reason)
            outcome = write_output_folder(
                folder, built, result, wall_time=wall_time, figures=draw, figure_format=figure_format,
                replay=replay and scene is not None, scene=scene, figure_worker=worker, replay_worker=replay_worker,
                on_note=note, replay_job=job,
            )
        except BaseException:
            hold.release(deliver=False)
            raise
        outcome.notes = notes
        hold.release()  # a stop signal that came while the folder was written: now
        return outcome
    finally:
        folder.abandon()  # (nothing once the folder is finished: an interrupted or failed run's files stay)


def _leader_motion(built: BuiltScenario, samples: int = 60) -> list[np.ndarray] | None:
    """The leader's reference configurations at ``samples`` instants of the run, for a live view to frame a team
    that moves about (a robot on a root joint); ``None`` for a team of fixed bases."""
    if all(robot.root is None for robot in built.robots):
        return None
    times = np.linspace(0.0, built.settings.duration, samples)
    return [built.reference.sample(float(t)).position for t in times]


class _HoldFromTheLastSample:
    """An observer that holds stop signals from the run's last sample on: the run is then complete,
    and a signal waits until its result is assembled and its folder written."""

    observe_every = math.inf  # the compiled loop calls it at the first and the last sample only

    def __init__(self, hold: SignalHold, samples: int) -> None:
        self.hold, self.samples = hold, samples

    def __call__(self, k: int, t: float, states, torques) -> None:
        if k >= self.samples:
            self.hold.start()


def write_output_folder(
    out_dir: OutputFolder | str | Path,
    built: BuiltScenario,
    result: SimulationResult,
    *,
    wall_time: float = 0.0,
    figures: bool | None = None,
    figure_format: str | None = None,
    replay: bool = False,
    scene=None,
    figure_worker=None,
    replay_worker=None,
    on_note=None,
    files: Mapping[str, Path] | None = None,
    summary_extra: Mapping[str, Any] | None = None,
    replay_job=None,
) -> RunOutcome:
    """Write a run's output folder from its built scenario and its result: what :func:`run_scenario`
    writes once it has simulated (see the module docstring for the files).

    Each file is written whole under a temporary name and renamed; ``summary.json``
    comes last and lists the files (``files``) and the run's ``status``; then the
    folder's claim is taken away. Stop signals are held meanwhile
    (:func:`formation.signals.held`): one that comes is delivered once the folder is complete.

    Args:
        out_dir: a folder claimed with :func:`claim_output_dir` (or
            :meth:`OutputFolder.claim`), or a path, claimed here.
        built: the scenario as built (:func:`formation.scenario.build`).
        result: the run's record, complete or not (``result.status``).
        wall_time: seconds spent simulating (``summary.json``'s ``wall_time``).
        figures: draw the figures (``None``: ``outputs.figures``).
        figure_format: ``"svg"`` or ``"png"`` (``None``: ``outputs.figure_format``).
        replay: also write ``replay.html`` and ``scene.json``.
        scene: the viewer's scene of ``built`` (a :class:`formation.viz.scene.FormationScene`),
            if one was made already; ``None``: made here when ``replay``.
        figure_worker: a started :class:`formation.viz.figure_worker.FigureWorker` for the figures
            (not closed here), or ``None``: drawn in this process.
        replay_worker: a :class:`formation.viz.replay_worker.ReplayWorker` given ``scene``
            (:meth:`~formation.viz.replay_worker.ReplayWorker.prepare`; not closed here), or
            ``None``: ``replay.html`` is written in this process.
        replay_job: the :class:`~formation.viz.replay_worker.ReplayJob` of ``scene`` if the caller made it
            already (else made here when it is needed).
        on_note: called with each note (a replay or figures not written, and why).
        files: files the caller already wrote whole into the folder, by role (listed in ``summary.json``
            with the others; ``formation-agents`` writes ``agents.npz`` so).
        summary_extra: entries added to ``summary.json`` (``formation-agents``: ``execution``, ``agents``).

    Returns:
        The outcome: the summary and every file written, by role.

    Raises:
        OutputDirectoryError: ``out_dir`` is a path that cannot be claimed; or a file cannot be
            written (the files written until then stay, the folder is no longer claimed).
    """
    scenario = built.scenario
    draw = scenario.outputs.figures if figures is None else figures
    figure_format = scenario.outputs.figure_format if figure_format is None else figure_format
    if figure_format not in FIGURE_FORMATS:
        raise FormationError(f"unknown figure format {figure_format!r}; valid: {list_choices(FIGURE_FORMATS)}")
    folder = out_dir if isinstance(out_dir, OutputFolder) else OutputFolder.claim(out_dir)
    notes: list[str] = []

    def note(message: str) -> None:
        notes.append(message)
        if on_note is not None:
            on_note(message)

    try:
        with held():
            paths, figure_job = _write_files(
                folder, built, result, wall_time, draw, figure_format, replay, scene, figure_worker, replay_worker, note,
                replay_job,
            )
            summary = summarize(built, result, wall_time)  # (while the figure process draws)
            if figure_job is not None:
                paths.update(_drawn_figures(figure_worker, figure_job, note))
            paths.update(files or {})
            summary.update(summary_extra or {})
            paths["summary"] = folder.path / "summary.json"
            summary["files"] = {role: path.name for role, path in paths.items()}
            folder.write_text("summary.json", json.dumps(strict_json(summary), indent=2, allow_nan=False) + "\n")
            folder.finish()
    except OSError as error:
        raise OutputDirectoryError(
            f"cannot write the results into {folder.path}: {error.strerror or error}"
            + (f" (written: {', '.join(sorted(p.name for p in folder.path.iterdir() if not p.name.startswith('.')))})"
               if folder.path.is_dir() else "")
        ) from None
    finally:
        folder.abandon()
    return RunOutcome(scenario, result, summary, folder.path, paths, wall_time, notes)


def _write_files(folder: OutputFolder, built: BuiltScenario, result: SimulationResult, wall_time: float, draw: bool,
                 figure_format: str, replay: bool, scene, worker, replay_worker, note, replay_job=None):
    """Every file of the folder but the figures and ``summary.json``, each whole: their paths by role, and
    the figures' job (``None``: none drawn) whose files :func:`_drawn_figures` gives (the helper processes
    draw the figures and write the replay meanwhile)."""
    scenario = built.scenario
    paths: dict[str, Path] = {}
    if draw and not len(result.time):
        note("figures not drawn: the run kept no sample (replay.html shows its initial pose)" if replay else
             "figures not drawn: the run kept no sample")
    draw = draw and len(result.time) > 0
    if draw:
        from .viz.figures import FigureJob

        figures = FigureJob.of(
            result, folder.path, figure_format, units=built.edge_units(), row_labels=built.edge_row_labels(),
            title=_figure_title(scenario.name, result), dpi=scenario.outputs.dpi,
        )
    if draw and worker is not None:  # it draws while the replay is written
        worker.submit(figures)
    if replay and replay_worker is not None:
        replay_worker.submit(result)
    paths["result"] = result.save(folder.path / "result.npz")  # (after the helpers have their jobs: they work meanwhile)
    if replay:
        if scene is None:
            scene = _scene(built, note, stand_ins=True)
        if scene is not None:
            paths.update(_write_replay(scene, built, result, folder, note, replay_worker, replay_job))
    if scenario.file is not None and scenario.file.is_file():
        paths["scenario"] = folder.write_bytes("scenario.yaml", scenario.file.read_bytes())
    return paths, figures if draw else None


def _figure_panels(built: BuiltScenario) -> dict[str, int]:
    """The panels of the run's figures, as far as they are known before it runs (not V(t)'s: whether the
    controller records it is the simulation's to find)."""
    from .viz.figures import panel_counts

    return panel_counts(len(built.graph.edges), [robot.nq for robot in built.robots], lyapunov=False)


def _figure_title(name: str, result: SimulationResult) -> str:
    """The figures' title: the scenario's name, and the kinds perturbed (the details: summary.json)."""
    from .imperfections import perturbation_kinds

    kinds = perturbation_kinds(result.perturbed)
    return f"{name} [perturbed: {kinds}]" if kinds else name


def _figures(worker, figures, note) -> dict[str, Path]:
    """The figures' paths: the figure process's, or drawn here (also when that process failed, with a note)."""
    if worker is not None:
        from .viz.figure_worker import FigureWorkerError

        try:
            return worker.wait()
        except FigureWorkerError as error:
            note(f"figures drawn in this process instead: {error}")
    return figures.run()


def _drawn_figures(worker, figures, note) -> dict[str, Path]:
    """The figures' paths (:func:`_figures`; each file written whole, :func:`formation.viz.figures.save`);
    those drawn so far, and a note, when they cannot all be drawn (they are a view of ``result.npz``: the
    folder is whole without them)."""
    try:
        return _figures(worker, figures, note)
    except Exception as error:  # (matplotlib's own errors, from an odd dpi say, included)
        note(f"figures not written: {type(error).__name__}: {one_line(error)}")
        from .viz.figures import figure_paths

        paths = figure_paths(figures.names, figures.directory, figures.figure_format)
        return {name: path for name, path in paths.items() if path.is_file()}


def _scene(built: BuiltScenario, note, stand_ins: bool = False):
    """The viewer's scene of a built scenario; ``None`` (with a note) if it cannot be drawn."""
    try:
        from .viz.scene import FormationScene

        scene = FormationScene.from_built(built, stand_ins=stand_ins)
    except (ImportError, FormationError, RuntimeError, ValueError) as error:
        note(f"no browser view of this run: {error}")
        return None
    for message in scene.notes:
        note(message)
    return scene


def initial_pose(built: BuiltScenario) -> dict[str, np.ndarray]:
    """Each robot's initial joint positions: where its replay starts, whatever the run recorded."""
    return {name: state.q for name, state in built.initial.items()}


def _replay_title(name: str) -> str:
    return f"formation replay: {name}"


def _replay_job(scene, built: BuiltScenario, folder: OutputFolder):
    """The replay's :class:`~formation.viz.replay_worker.ReplayJob` (``None``: the scene cannot travel light)."""
    from .viz.replay_worker import ReplayJob

    return ReplayJob.of(scene, initial_pose(built), folder.path / "replay.html", title=_replay_title(built.scenario.name))


def _write_replay(scene, built: BuiltScenario, result: SimulationResult, folder: OutputFolder, note,
                  worker=None, job=None) -> dict[str, Path]:
    """``scene.json`` and ``replay.html`` (the replay process's, else written here: from the replay cache when
    it holds the scene), each whole; a note instead of the replay if it cannot be written."""
    paths: dict[str, Path] = {}
    try:
        with folder.file("scene.json") as partial:
            scene.save(partial)
        paths["scene"] = folder.path / "scene.json"
    except OSError as error:
        note(f"replay.html not written: {error}")
        return paths
    if worker is not None:
        from .viz.replay_worker import ReplayWorkerError

        try:
            paths["replay"] = worker.wait()
            return paths
        except ReplayWorkerError as error:
            if error.reported:  # the replay's own error: this process would meet it again
                note(f"replay.html not written: {error.message}")
                return paths
            note(f"replay.html written in this process instead: {error}")
    try:
        from .viz.replay import write_replay
        from .viz.replay_worker import motion_of

        job = job if job is not None else _replay_job(scene, built, folder)
        if job is not None and job.cached:
            paths["replay"] = job.write(job.page(), motion_of(result))
        else:
            paths["replay"] = write_replay(
                scene, result, folder.path / "replay.html", title=_replay_title(built.scenario.name),
                initial=initial_pose(built),
            )
    except (ImportError, FormationError, OSError, RuntimeError, ValueError) as error:
        note(f"replay.html not written: {error}")
    return paths


ENGINES = ("auto", "fast", "reference")


def _simulate(built: BuiltScenario, observers: Sequence, engine: str, teams=None,
              reduced: bool = False) -> tuple[SimulationResult, RunErrors | None]:
    """Run ``built`` on the engine asked for (see :func:`run_scenario`): ``(result, None)``; ``teams``: see
    :func:`simulate_scenario`. ``reduced``: the compiled loop keeps no time series, ``(its last samples, the
    run's errors)`` (the reference path's whole result is reduced after the run)."""
    from .fast import FastFormation, FastPathUnsupportedError
    from .simulation import simulate

    if engine not in ENGINES:
        raise FormationError(f"unknown engine {engine!r}; valid: {list_choices(ENGINES)}")
    world = built.imperfections
    note = None
    if engine != "reference":
        try:
            fast = FastFormation(built.controller, num_threads="auto") if teams is None else teams.fast(built.controller)
        except FastPathUnsupportedError as error:
            if engine == "fast":
                raise error from None
            note = f"auto chose the reference path: {error}"
        else:
            if reduced and not observers:
                return fast.run_reduced(built.settings, built.initial, world, final_window=built.scenario.outputs.final_window)
            return fast.run(built.settings, built.initial, observers, world), None
    result = simulate(built.controller, built.settings, built.initial, observers=observers, imperfections=world)
    if note is not None:
        result.settings["engine_notes"] = [note]
    return result, (RunErrors.of(result, built.scenario.outputs.final_window) if reduced else None)


def summarize(built: BuiltScenario, result: SimulationResult, wall_time: float, *, margins: bool = True,
              errors: RunErrors | None = None) -> dict:
    """The contents of ``summary.json``.

    Errors are ``max |x|`` over the rows of the leader error ``q_L ⊖ q_Ld``
    (rad; m and rad with a root) or an edge's residual ``Δf_e`` (its constraint's unit), taken over
    the final ``outputs.final_window`` seconds of what was simulated
    (``final_window_max``) and at the last sample (``final``).
    ``converged``: the run completed and every ``final_window_max`` is below
    ``outputs.convergence_tolerance``. ``gains``: every gain the run used, per
    robot (per joint for the damping) and per edge, with ``derived`` (left to
    ``auto``) or given and the rule it came from (``docs/gains.md``);
    ``stability_check``: the sampled-data margins violated at the initial
    state (``violations``, one ``message`` each); ``initial_offsets``: the
    offsets ``offset: initial`` computed, by edge. ``margins``: check the
    margins along the run (``margins_along_run``, :mod:`formation.run_margins`);
    without, that entry is None (a study whose metrics do not ask for it, where
    the check could cost as much as the run). ``errors``: the errors of the
    run reduced as it went (:class:`formation.run_errors.RunErrors`; ``result``
    then holds its last samples only, and ``margins`` must be off); without,
    they are those of ``result``.
    """
    scenario = built.scenario
    outputs = scenario.outputs
    if errors is None:
        errors = RunErrors.of(result, outputs.final_window)
    elif margins:
        raise ValueError("summarize: the margins along a run need its whole result, not its reduced errors")
    units = built.edge_units()
    leader = {"robot": result.leader, "unit": built.leader_unit(), **errors.leader()}
    edges = {name: {"unit": units.get(name, ""), **errors.edge(name)} for name in result.edge_names}
    tolerance = outputs.convergence_tolerance
    converged = (
        result.status == "completed"
        and leader["final_window_max"] < tolerance
        and all(e["final_window_max"] < tolerance for e in edges.values())
    )
    lyapunov = errors.lyapunov()
    if lyapunov is not None:
        lyapunov = {"unit": "J", **lyapunov}
    # the two sections written out (not the whole scenario: a study summarises thousands of runs)
    written = {name: plain_values(getattr(scenario, name)) for name in ("simulation", "controller")}
    return {
        "summary_version": SUMMARY_VERSION,
        "scenario": {
            "name": scenario.name,
            "file": str(scenario.file) if scenario.file else None,
            "description": scenario.description,
        },
        "settings": {
            "simulation": written["simulation"],
            "controller": {k: v for k, v in written["controller"].items() if v is not None},
            "controller_class": type(built.controller).__name__,
            "engine": result.settings.get("engine", "reference"),
            # why auto did not take the compiled loop (a team it does not take yet: robots with a root joint, ...)
            "engine_notes": list(result.settings.get("engine_notes", [])),
            "backend": result.settings.get("backend"),
            # compiled loop: "generated" (formation.codegen's straight-line code) or "generic" (Pinocchio's), threads
            "dynamics": result.settings.get("dynamics"),
            "threads": result.settings.get("threads"),
            "robots": list(result.robot_names),
            "leader": result.leader,
            "edges": list(result.edge_names),
        },
        "status": result.status,
        "stop_time": errors.stop_time,
        "stop_reason": result.stop_reason,
        "samples": errors.samples,
        "wall_time": wall_time,
        "converged": bool(converged),
        "convergence_tolerance": tolerance,
        "final_window": outputs.final_window,
        "leader_error": leader,
        "formation_errors": edges,
        "lyapunov": lyapunov,
        # every gain used, given or derived (auto), and the sampled-data pre-check at the initial state
        # what was perturbed (network, sensing, model error; docs/imperfections.md): {} in the paper's ideal world
        "perturbed": bool(result.perturbed),
        "imperfections": result.perturbed,
        "gains": built.gains.table if built.gains is not None else None,
        "stability_check": built.gains.stability_record() if built.gains is not None else None,
        # the same margins at the configurations the run visited (formation/run_margins.py)
        "margins_along_run": (
            margins_along_run(built.graph, built.controller, result.time, result.q, built.settings.control_period)
            if margins else None
        ),
        "initial_offsets": dict(built.initial_offsets),
    }


def _engine_label(settings: dict) -> str:
    engine = settings.get("engine", "reference")
    if engine == "fast":
        label = "fast path, compiled"
        if settings.get("dynamics"):
            label += f", {settings['dynamics']} dynamics"
        if (settings.get("threads") or 1) > 1:
            label += f", {settings['threads']} threads"
        return label
    from .native import native_available

    if not native_available():  # say why, once per run: pip hides the build's warning
        return f"{engine} path: the compiled loop was not built, see the README's Speed section"
    return f"{engine} path"


def format_summary(summary: dict, out_dir: str | Path | None = None) -> str:
    """The short table ``formation-run`` prints at the end of a run."""
    window = summary["final_window"]
    status = summary["status"]
    line = f"{status} at t = {summary['stop_time']:.3f} s"
    if summary["stop_reason"]:
        line += f" ({summary['stop_reason']})"
    rows = [
        f"scenario   {summary['scenario']['name']}  ({summary['settings']['controller_class']})",
        f"status     {line}",
        f"wall time  {summary['wall_time']:.2f} s for {summary['samples']} samples "
        f"({_engine_label(summary['settings'])})",
        *(f"engine     {note}" for note in summary["settings"].get("engine_notes", [])),
        f"converged  {'yes' if summary['converged'] else 'no'} "
        f"(criterion: completed, every error < {summary['convergence_tolerance']:g} over the final {window:g} s)",
        "",
    ]
    label_width = max(
        [len(f"leader {summary['leader_error']['robot']}")]
        + [len(f"edge {name}") for name in summary["formation_errors"]]
    )
    unit_width = max(len(row["unit"]) for row in [summary["leader_error"], *summary["formation_errors"].values()])
    unit_width = max(4, unit_width)
    header = f"{'':{label_width}}  {'unit':{unit_width}}  {f'max, final {window:g} s':>16}  {'final':>10}"
    rows.append(header)

    def number(value) -> str:
        return "nan" if value is None else f"{value:.3e}"

    leader = summary["leader_error"]
    rows.append(
        f"{'leader ' + leader['robot']:{label_width}}  {leader['unit']:{unit_width}}  "
        f"{number(leader['final_window_max']):>16}  {number(leader['final']):>10}"
    )
    for name, edge in summary["formation_errors"].items():
        rows.append(
            f"{'edge ' + name:{label_width}}  {edge['unit']:{unit_width}}  "
            f"{number(edge['final_window_max']):>16}  {number(edge['final']):>10}"
        )
    if summary.get("imperfections"):
        from .imperfections import perturbation_label

        rows.insert(2, f"perturbed  {perturbation_label(summary['imperfections'])}")
    if summary.get("lyapunov"):
        v = summary["lyapunov"]
        increase = v["max_increase"]
        rows.append("")
        rows.append(
            f"V(t)       {number(v['initial'])} J -> {number(v['final'])} J, "
            f"largest one-sample increase {number(increase) if increase is not None else 'n/a'} J"
        )
    if out_dir is not None:
        rows.append("")
        rows.append(f"output     {out_dir}")
    return "\n".join(rows)


def simulate_scenario(scenario: Scenario, *, engine: str = "auto", observers: Sequence = (),
                      teams=None, margins: bool = True, precheck: bool = True,
                      reduced: bool = False) -> tuple[BuiltScenario, SimulationResult, dict]:
    """Build and simulate ``scenario`` without writing anything: ``(built, result, summary)``.

    What :func:`run_scenario` does before it writes its output directory
    (``formation-study`` with ``keep: none`` needs the summary only); the
    summary is :func:`summarize`'s, with ``wall_time`` the seconds spent simulating.
    ``teams``: what many runs of one team share (a study's worker passes its
    :class:`formation.study.team.TeamCache`): its ``build(scenario, precheck=)``
    builds and its ``fast(controller)`` makes the compiled loop; the result is
    the same bit for bit. ``margins``: as :func:`summarize`'s. ``precheck``: as
    :func:`formation.scenario.build`'s (without, the summary's ``stability_check``
    says it was not run, and its ``gains`` lack the rule's rates and reasons
    where no gain is left to ``auto``). ``reduced``: the
    compiled loop reduces the run to the summary's errors as it goes and keeps
    no time series (:meth:`formation.compiled.CompiledFormation.run_reduced`:
    the memory of a run of any duration is the same; the summary is the same
    bit for bit); the result then holds the run's last samples only, and
    ``margins`` must be off.
    """
    if reduced and margins:
        raise ValueError("simulate_scenario: the margins along a run need its whole result; reduced needs margins=False")
    built = build(scenario, precheck=precheck) if teams is None else teams.build(scenario, precheck=precheck)
    result, summary = simulate_and_summarize(built, engine=engine, observers=observers, teams=teams, margins=margins,
                                             reduced=reduced)
    return built, result, summary


def simulate_and_summarize(built: BuiltScenario, *, engine: str = "auto", observers: Sequence = (), teams=None,
                           margins: bool = True, reduced: bool = False) -> tuple[SimulationResult, dict]:
    """:func:`simulate_scenario` of a scenario already built: ``(result, summary)``."""
    start = time.perf_counter()
    result, errors = _simulate(built, observers, engine, teams, reduced=reduced)
    return result, summarize(built, result, time.perf_counter() - start, margins=margins, errors=errors)
