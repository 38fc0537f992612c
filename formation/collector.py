"""The garbage collector's thresholds in the toolkit's own processes: ``formation-run``, a study's local workers.

A young generation of 50,000 objects, not Python's 700, so that what such a
process makes to keep (its imports' objects; a study worker's validated points,
:class:`formation.study.task.KeptTask`) is not traced over and over by full
collections: 60 ms of CPU of the paper's command in its main process, and
40-60 ms pauses of a study worker after each chunk of 256 validated points
(measured with ``gc.callbacks``). Cyclic garbage is still collected.

>>> THRESHOLDS
(50000, 20, 100)
"""

from __future__ import annotations

import gc

#: ``gc.set_threshold`` arguments: the young generation's size, then how many collections of one
#: generation make one of the next.
THRESHOLDS = (50_000, 20, 100)


def use_process_thresholds() -> None:
    """Set :data:`THRESHOLDS` for this process (one the toolkit owns: not a library caller's)."""
    gc.set_threshold(*THRESHOLDS)


def dask_setup(worker) -> None:
    """What a study's local worker runs as it starts (``LocalCluster(preload=["formation.collector"])``,
    :func:`formation.study.engine.local_cluster`): its process is the toolkit's, its thresholds these
    (this module imports nothing else, so that the workers start as fast as without it)."""
    use_process_thresholds()
