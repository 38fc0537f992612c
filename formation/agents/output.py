"""The output folder of an agents' run: the files ``formation-run`` writes, from :mod:`formation.runner`.

``result.npz``, the figures, ``replay.html`` and ``scene.json``, a copy of the
scenario and ``summary.json`` (last), with ``execution: agents`` and the
transport's figures under ``agents``. The writing is :mod:`formation.runner`'s;
this module is the one place that calls it, so that moving to its public
writer is one edit here.
"""

from __future__ import annotations

import json
from pathlib import Path

from .. import runner as _runner
from ..json_values import strict_json

prepare_output_dir = _runner.prepare_output_dir
default_output_dir = _runner.default_output_dir
format_summary = _runner.format_summary


def scene_of(built, note, stand_ins: bool = False):
    """The viewer's scene of the run (``None``, with a note, if it cannot be drawn)."""
    return _runner._scene(built, note, stand_ins=stand_ins)


def write_output(built, result, target: Path, *, wall_time: float, extra: dict, files: dict | None = None,
                 figures: bool = True, figure_format: str = "svg", replay: bool = True,
                 note=lambda message: None) -> tuple[dict, dict]:
    """Write the run into ``target`` (already prepared); ``(summary, paths)``.

    ``files``: files already written there, by role (listed in the summary with the others).
    """
    scenario = built.scenario
    paths: dict[str, Path] = {"result": result.save(target / "result.npz"), **(files or {})}
    if figures and len(result.time) > 0:
        from ..viz.plots import charts, figure_paths

        drawn = charts(
            result, units=built.edge_units(), row_labels=built.edge_row_labels(),
            title=_runner._figure_title(scenario.name, result),
        )
        paths.update(_runner._figures(None, drawn, figure_paths(drawn, target, figure_format), scenario.outputs.dpi, note))
    if replay:
        scene = scene_of(built, note, stand_ins=True)
        if scene is not None:
            paths.update(_runner._write_replay(scene, result, target, scenario.name, note))
    if scenario.file is not None and scenario.file.is_file():
        paths["scenario"] = target / "scenario.yaml"
        paths["scenario"].write_bytes(scenario.file.read_bytes())
    summary = _runner.summarize(built, result, wall_time)
    summary.update(extra)
    paths["summary"] = target / "summary.json"
    summary["files"] = {role: p.name for role, p in paths.items()}
    paths["summary"].write_text(json.dumps(strict_json(summary), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return summary, paths


def simulate_built(built):
    """Simulate a built scenario in-process on the fastest engine that computes it (``formation-run``'s choice)."""
    return _runner._simulate(built, (), "auto")
