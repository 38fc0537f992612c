"""Studies: parameter sweeps, Monte Carlo and gain tuning of scenarios, run on Dask.

A study file names a base scenario and what to vary in it by dotted key path
(``simulation.control_period``, ``robots[2].initial.q``, ``edges[0].gain``):
a grid (lists, ``linspace``, ``logspace``; product or zip), seeded random
samples (uniform or normal per key, one study seed) or an Optuna search
(``tune:``). Every point is validated as a scenario before anything runs;
the runs go to Dask in tasks of about half a second of runs each, which
simulate on the compiled path and return their rows; rows are keyed by a
hash of the point's resolved scenario, so that a rerun into the same folder
runs only what is missing.

* :mod:`.spec` the study file, :mod:`.overrides` key paths, :mod:`.points`
  the grid and the samples, :mod:`.task` the runs on a worker,
  :mod:`.team` what a worker's runs of one team share (parsed URDFs,
  compiled models), :mod:`.batches` how many runs a task gets, :mod:`.engine` Dask,
  :mod:`.table` the folder (rows.jsonl,
  results.parquet, study.json), :mod:`.figures`, :mod:`.tune`,
  :mod:`.progress`, :mod:`.cli` (``formation-study``).

Needs the ``study`` extra: ``pip install 'formation[study]'``.
"""

from .errors import StudyError
from .run import StudyReport, default_out_dir, run_study
from .spec import StudySpec, load_study, parse_study

__all__ = ["StudyError", "StudyReport", "StudySpec", "default_out_dir", "load_study", "parse_study", "run_study"]
