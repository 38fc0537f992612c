"""Jupyter helpers: run a scenario, show its replay and figures inline, run a study in the kernel.

A thin layer over :func:`formation.runner.run_scenario` and
:func:`formation.study.run_study` for notebooks (``examples/*.ipynb``).
IPython, PyYAML and Dask are imported when a helper needs them, never by
``import formation``. A run's series as a ``pandas.DataFrame`` is
:meth:`SimulationResult.to_frame <formation.results.SimulationResult.to_frame>`.

Examples
--------
>>> from formation import notebook
>>> doc = notebook.document("paper")  # the shipped scenario, as plain values to edit
>>> doc["network"] = {"message_delay": 5}
>>> outcome = notebook.run(doc, duration=2.0)  # writes runs/paper-<timestamp>/
>>> late = outcome.result.to_frame().loc[1.0:]  # the final second
>>> bool(late["leader_error"].abs().to_numpy().max() < 1e-2)  # rad
True

In a notebook, ``notebook.show_replay(outcome)`` then shows the replay and
``notebook.show_figures(outcome)`` the figures.
"""

from __future__ import annotations

import html
import os
from collections.abc import Mapping
from pathlib import Path

from .runner import RunOutcome, run_scenario
from .scenario import Scenario, load_scenario, parse_scenario
from .shipped import resolve_scenario

#: The figure files a run writes that a notebook shows (the run's own matplotlib figures).
_IMAGE_SUFFIXES = (".png", ".svg")


def document(scenario: str | Path) -> dict:
    """The YAML document of a shipped scenario (by name) or a scenario file, as plain values.

    Edit it (``doc["network"] = {"message_delay": 5}``) and hand it to :func:`load`
    or :func:`run`; relative URDF paths in it stay relative to the file it came from.

    Parameters
    ----------
    scenario : str or pathlib.Path
        A shipped scenario's name (``"paper"``, ``"own_arms"``) or a file.

    Returns
    -------
    dict
        The document; ``doc["_file"]`` holds the file it was read from.

    Examples
    --------
    >>> from formation import notebook
    >>> doc = notebook.document("paper")
    >>> doc["controller"]["propagation"], len(doc["robots"])
    ('delayed', 5)
    """
    import yaml  # the scenario loader's own dependency

    path = resolve_scenario(scenario)
    values = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    values["_file"] = str(Path(path).resolve())
    return values


def load(scenario: str | Path | Mapping | Scenario, *, relative_to: str | Path | None = None) -> Scenario:
    """A validated :class:`~formation.scenario.Scenario` from a name, a file, YAML text or a document.

    Parameters
    ----------
    scenario : str, pathlib.Path, dict or Scenario
        A shipped scenario's name or a file (as ``formation-run`` takes them),
        YAML text (anything with a line break), or a document from
        :func:`document` (edited or not). A ``Scenario`` is returned as it is.
    relative_to : str or pathlib.Path, optional
        The file that relative URDF paths in YAML text or a document are
        relative to (default: the document's ``_file``, else the current folder).

    Raises
    ------
    formation.scenario.ScenarioError
        The scenario is invalid: the message names the key path and what was expected.

    Examples
    --------
    >>> from formation import notebook
    >>> notebook.load("regulation").controller.type
    'regulation'
    >>> text = notebook.yaml_text(notebook.document("paper")).replace("duration: 10", "duration: 2")
    >>> notebook.load(text, relative_to=notebook.document("paper")["_file"]).simulation.duration
    2.0
    """
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, Mapping):
        file = relative_to if relative_to is not None else scenario.get("_file")
        return parse_scenario(yaml_text(scenario), file or Path.cwd() / "notebook.yaml")
    if isinstance(scenario, str) and "\n" in scenario:
        return parse_scenario(scenario, relative_to or Path.cwd() / "notebook.yaml")
    return load_scenario(resolve_scenario(scenario))


def yaml_text(document: Mapping) -> str:
    """``document`` as scenario YAML (without the ``_file`` that :func:`document` adds).

    Examples
    --------
    >>> from formation import notebook
    >>> print(notebook.yaml_text({"name": "mine", "leader": "1"}), end="")
    name: mine
    leader: '1'
    """
    import yaml

    return yaml.safe_dump({k: v for k, v in document.items() if k != "_file"}, sort_keys=False)


def run(
    scenario: str | Path | Mapping | Scenario,
    out: str | Path | None = None,
    *,
    duration: float | None = None,
    engine: str = "auto",
    figures: bool = True,
    replay: bool = True,
    relative_to: str | Path | None = None,
) -> RunOutcome:
    """Run a scenario as ``formation-run --no-viz`` does and return its outcome.

    The run writes its folder (``result.npz``, ``summary.json``, PNG figures
    drawn by matplotlib, ``replay.html``) like the command line; no viewer is
    started. A scenario given as YAML text or a document is written into the
    folder as ``scenario.yaml`` as it was run.

    Parameters
    ----------
    scenario : str, pathlib.Path, dict or Scenario
        As :func:`load` takes it.
    out : str or pathlib.Path, optional
        The output folder (must not exist or be empty); default
        ``runs/<scenario>-<timestamp>`` under the current folder.
    duration : float, optional
        Overrides ``simulation.duration`` (s).
    engine : {"auto", "fast", "reference"}
        As ``formation-run --engine``.
    figures, replay : bool
        Draw the figures (PNG) and write ``replay.html``.
    relative_to : str or pathlib.Path, optional
        As :func:`load`.

    Returns
    -------
    formation.runner.RunOutcome
        ``outcome.result`` (a :class:`~formation.results.SimulationResult`),
        ``outcome.summary`` (``summary.json``), ``outcome.paths``, ``outcome.out_dir``.

    Examples
    --------
    >>> from formation import notebook
    >>> outcome = notebook.run("paper", duration=1.0, figures=False, replay=False)
    >>> outcome.status, float(outcome.result.time[-1])
    ('completed', 1.0)
    """
    loaded = load(scenario, relative_to=relative_to)
    outcome = run_scenario(loaded, out, duration=duration, figures=figures, figure_format="png", replay=replay,
                           engine=engine)
    if isinstance(scenario, (Mapping, str)) and not isinstance(scenario, Path) and (
        isinstance(scenario, Mapping) or "\n" in scenario
    ):
        written = outcome.out_dir / "scenario.yaml"
        written.write_text(yaml_text(scenario) if isinstance(scenario, Mapping) else scenario, encoding="utf-8")
        outcome.paths["scenario"] = written
    return outcome


def _run_dir(run: RunOutcome | str | Path) -> Path:
    return run.out_dir if isinstance(run, RunOutcome) else Path(run)


def show_replay(run: RunOutcome | str | Path, *, height: int = 420):
    """The run's ``replay.html`` inline: the same self-contained page, in an iframe (offline).

    Parameters
    ----------
    run : formation.runner.RunOutcome or str or pathlib.Path
        What :func:`run` returned, or a run's folder.
    height : int
        The frame's height in pixels (its width is the cell's).

    Returns
    -------
    IPython.display.HTML
        Shown when it is a cell's last value; ``IPython.display.display`` it otherwise.

    Raises
    ------
    FileNotFoundError
        The run wrote no ``replay.html`` (run with ``replay=True``; its notes say why not).

    Examples
    --------
    >>> from formation import notebook
    >>> outcome = notebook.run("paper", duration=0.5, figures=False)
    >>> frame = notebook.show_replay(outcome, height=300)  # a cell's last value: the replay, inline
    >>> frame.data.startswith('<div><iframe srcdoc="')
    True
    """
    from IPython.display import HTML

    page = _run_dir(run) / "replay.html"
    if not page.is_file():
        raise FileNotFoundError(f"{page}: no replay in this run's folder (notebook.run(..., replay=True) writes it)")
    document = html.escape(page.read_text(encoding="utf-8"), quote=True)
    # (inside a div: IPython.display.IFrame takes a URL, and a bare <iframe> makes HTML warn that it should)
    return HTML(
        f'<div><iframe srcdoc="{document}" style="width: 100%; height: {int(height)}px; border: 0" '
        'title="formation replay" sandbox="allow-scripts"></iframe></div>'
    )


def figure_files(run: RunOutcome | str | Path) -> list[Path]:
    """The figures a run wrote (``leader_error``, ``formation_errors``, ``joints``, ``lyapunov``), in order.

    Examples
    --------
    >>> from formation import notebook
    >>> outcome = notebook.run("paper", duration=0.5, replay=False)
    >>> [path.name for path in notebook.figure_files(outcome)][:2]
    ['leader_error.png', 'formation_errors.png']
    >>> notebook.figure_files(outcome.out_dir) == notebook.figure_files(outcome)  # a run's folder: the same
    True
    """
    if isinstance(run, RunOutcome):
        return [p for p in run.paths.values() if p.suffix in _IMAGE_SUFFIXES]
    folder = Path(run)
    summary = folder / "summary.json"
    if summary.is_file():  # the order the run wrote them in
        import json

        names = json.loads(summary.read_text(encoding="utf-8")).get("files", {}).values()
        return [folder / name for name in names if Path(name).suffix in _IMAGE_SUFFIXES]
    return sorted(p for p in folder.iterdir() if p.suffix in _IMAGE_SUFFIXES)


def show_figures(run: RunOutcome | str | Path) -> list[Path]:
    """Display the run's figures inline, one after the other; return their files.

    Examples
    --------
    >>> from formation import notebook
    >>> outcome = notebook.run("regulation", duration=0.5, replay=False)
    >>> shown = notebook.show_figures(outcome)  # in a notebook: the images (here: their reprs)
    <IPython.core.display.Image object>
    ...
    >>> [path.stem for path in shown]
    ['leader_error', 'formation_errors', 'joints', 'lyapunov']
    """
    from IPython.display import SVG, Image, display

    paths = figure_files(run)
    for path in paths:
        display(Image(filename=str(path)) if path.suffix == ".png" else SVG(filename=str(path)))
    return paths


def study_client(threads: int | None = None):
    """A Dask client whose workers are threads of this kernel: a study starts in a second, not a cluster's ten.

    Hand it to :func:`formation.study.run_study` (``client=``); close it when
    done (``with notebook.study_client() as client: ...``). For more than one
    machine's cores, or runs kept apart in processes, give ``run_study`` a
    ``distributed.Client`` of your cluster instead.

    Parameters
    ----------
    threads : int, optional
        Worker threads (default: one per core this process may use).

    Examples
    --------
    >>> from formation import notebook
    >>> from formation.study import parse_study, run_study
    >>> study = parse_study('''
    ... scenario: paper
    ... set: {simulation.duration: 1, outputs.figures: false}
    ... vary: {controller.epsilon: [5, 10]}
    ... ''')
    >>> with notebook.study_client(threads=1) as client:
    ...     table = run_study(study, client=client)  # into runs/study-<name>/
    >>> table["controller.epsilon"].tolist(), table["status"].tolist()
    ([5, 10], ['completed', 'completed'])
    """
    import logging

    import distributed

    if threads is None:
        threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    # processes=False: the scheduler and its worker talk over in-process queues. Each still serves HTTP
    # (health, metrics) even without a dashboard, on every interface unless told: 127.0.0.1, a free port.
    # The client made this cluster, so closing the client closes it.
    return distributed.Client(
        processes=False,
        n_workers=1,
        threads_per_worker=threads,
        dashboard_address="127.0.0.1:0",
        worker_dashboard_address="127.0.0.1:0",
        scheduler_kwargs={"dashboard": False},
        silence_logs=logging.CRITICAL,
        set_as_default=False,
    )


__all__ = ["document", "figure_files", "load", "run", "show_figures", "show_replay", "study_client", "yaml_text"]
