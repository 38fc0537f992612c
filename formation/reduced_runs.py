"""Runs of the compiled loop that keep no time series: reduced to their summary's errors as they go.

A study's point with ``keep: none`` reads a few numbers of its run (the
errors over the final window, the last ones, V's for regulation:
:class:`formation.run_errors.RunErrors`); recording its every sample would
make its memory grow with its duration. So the loop runs a block of samples
at a time (:data:`formation.compiled.REDUCED_BLOCK`), holding that block's
rows of the leader's reference only (``Kernel.hold_reference``), and:

* for a team whose leader is on a fixed base without continuous joints, the
  kernel reduces each kept sample itself (``formation/kernel/reduction.hpp``,
  one row of recording, written again at each sample). Several starts of one
  team (a study's points that differ in their initial states only) then run
  side by side, one call of the loop per block for all of them
  (:func:`run_reduced_many`, ``Kernel.sibling``, ``run_side_by_side``);
* for the others (a leader on a root, whose error is taken on its group, or
  with continuous joints, whose error is wrapped) the kernel records a block,
  Python reduces it, and the rows are written again by the next block.

Either way every sample is the one :meth:`CompiledFormation.run` computes, and
the errors equal those of the whole run's result bit for bit
(``tests/test_run_reduced.py``). The memory is that of one block and of the
final window, whatever the duration; the imperfect world's draws (a few
numbers per sample, made before the run as the reference path makes them)
are the exception.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

import numpy as np

from . import native
from .run_errors import RunErrors

__all__ = ["kernel_reduces", "run_reduced", "run_reduced_many"]


def kernel_reduces(compiled) -> bool:
    """Whether the kernel reduces ``compiled``'s runs itself: a leader on a fixed base, without continuous joints."""
    leader = compiled.graph.robots[compiled.graph.leader]
    return leader.root is None and not np.any(leader.continuous)


def run_reduced(compiled, settings, initial: Mapping | None, imperfections, *, final_window: float,
                block: int) -> tuple:
    """One run of ``compiled`` (a :class:`~formation.compiled.CompiledFormation`), reduced:
    ``(a SimulationResult of its last samples, its RunErrors)``.

    The result holds the last kept sample (the last block's, where Python
    reduces); its status, reason and settings are the run's.
    """
    _check_block(block)
    if kernel_reduces(compiled):
        return run_reduced_many(compiled, settings, [initial], imperfections, final_window=final_window, block=block)[0]
    return _reduced_in_python(compiled, settings, initial, imperfections, final_window, block)


def run_reduced_many(compiled, settings, initials: Sequence[Mapping | None], imperfections, *, final_window: float,
                     block: int) -> list[tuple]:
    """:func:`run_reduced` of each of ``initials``: runs of one team and world that start apart.

    Where the kernel reduces (:func:`kernel_reduces`), the runs go side by
    side: one kernel per run, sharing the team's model, the reference's rows
    and the world's draws, and one call of the loop per block for all of
    them; each run is the same as alone, bit for bit. Elsewhere they run one
    after the other. ``compiled.loop_seconds`` is the loop's seconds for all.
    """
    _check_block(block)
    if not initials:
        return []
    if not kernel_reduces(compiled):
        return [_reduced_in_python(compiled, settings, x, imperfections, final_window, block) for x in initials]
    runs = [compiled._start(settings, initials[0], imperfections, block, final_window=final_window)]
    runs += [compiled._start(settings, x, imperfections, block, final_window=final_window, team=runs[0])
             for x in initials[1:]]
    rows, dt = settings.samples + 1, settings.control_period
    stopped: list[tuple[str, str] | None] = [None] * len(runs)
    live = list(range(len(runs)))
    start = time.perf_counter()
    k, end = 0, min(block, rows)
    while live:
        try:
            statuses = native.run_side_by_side([runs[i].kernel for i in live], k, end, k > 0)
        except KeyboardInterrupt:  # (each run keeps what it computed: its errors so far)
            for i in live:
                compiled._warn_singularities(runs[i].kernel)
                stopped[i] = ("interrupted", "interrupted by the user (SIGINT)")
            break
        for i, (status, last) in zip(live, statuses):
            stopped[i] = compiled._stopped(runs[i].kernel, settings, status, last)
            if stopped[i] is None and end == rows:
                stopped[i] = ("completed", "")
        live = [i for i in live if stopped[i] is None]
        if live:
            k, end = end, min(end + block, rows)
            reference = compiled._reference_rows(np.arange(k, end) * dt)  # t_k = k Δt, as run() samples them
            for i in live:
                runs[i].kernel.hold_reference(*reference, k)
    compiled.loop_seconds = time.perf_counter() - start
    return [(_last_sample(compiled, settings, run, *stop),
             RunErrors.reduced(final_window, compiled._edge_names, run.kernel.errors()))
            for run, stop in zip(runs, stopped)]


def _last_sample(compiled, settings, run, status: str, reason: str):
    """The result of a kernel-reduced run: its last kept sample (row 0 of its one row of recording)."""
    count = run.kernel.count
    k = int(run.records["k"][0]) if count else 0
    times = np.array([k]) * settings.control_period
    ref_p, ref_v, _ = compiled._reference_rows(times)
    return compiled._result(settings, status, reason, times, ref_p, ref_v, run.records, count, run.world, first=k)


def _reduced_in_python(compiled, settings, initial, imperfections, final_window: float, block: int) -> tuple:
    """A block of samples recorded, reduced here, and its rows written again by the next block."""
    run = compiled._start(settings, initial, imperfections, block)
    errors = RunErrors(final_window, compiled._edge_names)
    kernel, rows = run.kernel, settings.samples + 1
    start = time.perf_counter()
    k, end = 0, min(block, rows)
    times, ref_p, ref_v = run.times, run.ref_p, run.ref_v
    while True:
        try:
            status, last = kernel.run(k, end, k > 0)
            stopped = compiled._stopped(kernel, settings, status, last)
        except KeyboardInterrupt:
            compiled._warn_singularities(kernel)
            stopped = ("interrupted", "interrupted by the user (SIGINT)")
        if stopped is None and end == rows:
            stopped = ("completed", "")
        part = compiled._result(settings, *(stopped or ("completed", "")), times, ref_p, ref_v, run.records,
                                kernel.count, run.world, first=k)
        errors.add(part)
        if stopped is not None:
            compiled.loop_seconds = time.perf_counter() - start
            return part, errors
        k, end = end, min(end + block, rows)
        times = np.arange(k, end) * settings.control_period  # t_k = k Δt, as run() samples them
        ref_p, ref_v, ref_a = compiled._reference_rows(times)
        kernel.hold_reference(ref_p, ref_v, ref_a, k)
        kernel.clear_records()


def _check_block(block: int) -> None:
    if not (isinstance(block, (int, np.integer)) and block >= 1):
        raise ValueError(f"run_reduced: block must be a whole number of samples, at least 1, got {block!r}")
