"""The output folder of an agents' run: the files ``formation-run`` writes, from :mod:`formation.runner`.

``result.npz``, the figures, ``replay.html`` and ``scene.json``, a copy of the
scenario and ``summary.json`` (last), with ``execution: agents`` and the
transport's figures under ``agents``. The writing is :mod:`formation.runner`'s;
this module is the one place that calls it, so that moving to its public
writer is one edit here.
"""

from __future__ import annotations

from .. import runner as _runner

claim_output_dir = _runner.claim_output_dir
format_summary = _runner.format_summary


def scene_of(built, note, stand_ins: bool = False):
    """The viewer's scene of the run (``None``, with a note, if it cannot be drawn)."""
    return _runner._scene(built, note, stand_ins=stand_ins)


def write_output(built, result, folder, *, wall_time: float, extra: dict, files: dict | None = None,
                 figures: bool = True, figure_format: str = "svg", replay: bool = True,
                 note=lambda message: None) -> tuple[dict, dict]:
    """Write the run into ``folder`` (claimed with :func:`claim_output_dir`) as ``formation-run`` does
    (:func:`formation.runner.write_output_folder`: each file whole, ``summary.json`` last); ``(summary, paths)``.

    ``files``: files already written there, by role; ``extra``: the summary's agents' entries.
    """
    outcome = _runner.write_output_folder(
        folder, built, result, wall_time=wall_time, figures=figures, figure_format=figure_format, replay=replay,
        on_note=note, files=files, summary_extra=extra,
    )
    return outcome.summary, outcome.paths


def simulate_built(built):
    """Simulate a built scenario in-process on the fastest engine that computes it (``formation-run``'s choice)."""
    return _runner._simulate(built, (), "auto")[0]
