"""The errors a run's summary reports, reduced from its samples as they come.

:func:`formation.runner.summarize` reports, for the leader error ``q_L ⊖ q_Ld``
and each edge's residual ``Δf_e``, the largest ``|x|`` over the final
``outputs.final_window`` seconds of what was simulated and at the last sample,
and for regulation the Lyapunov function's first, last and largest one-sample
increase. :class:`RunErrors` computes exactly those numbers from consecutive
parts of a run: only the samples that can still fall in the final window
(those at or after the latest time minus the window: the run's last time is
never earlier) are reduced to their largest ``|x|`` on arrival and kept.
Its memory is then that of the window, whatever the run's duration: a study's
point with ``keep: none`` runs the compiled loop a block of samples at a time
(:meth:`formation.compiled.CompiledFormation.run_reduced`) and keeps no time
series.

The numbers equal those of the whole result bit for bit: a maximum does not
depend on how its entries are grouped, and a non-finite entry makes a row's
largest ``|x|`` infinite, as :func:`formation.runner.summarize` treats a window.

>>> import numpy as np
>>> from formation.run_errors import largest_per_row
>>> largest_per_row(np.array([[1.0, -3.0], [np.nan, 0.0]]))
array([ 3., inf])
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["RunErrors", "largest_per_row"]


def largest_per_row(array: np.ndarray) -> np.ndarray:
    """``max |x|`` of each row of ``array`` (K, m): (K,); a row with a non-finite entry gives ``inf``, one of no entry 0."""
    array = np.asarray(array, dtype=float)
    rows = array.reshape(len(array), -1)
    if rows.shape[1] == 0:
        return np.zeros(len(rows))
    out = np.abs(rows).max(axis=1)  # (a maximum is NaN where a row holds a NaN, inf where it holds ±inf)
    out[np.isnan(out)] = math.inf
    return out


class RunErrors:
    """The summary's errors of one run, from its samples in consecutive parts (:meth:`add`).

    Args:
        final_window: the final window's length (s; ``outputs.final_window``).
        edge_names: the edges, in the result's order.

    Attributes:
        samples: samples seen.
        stop_time: the last sample's time (s); 0 before any.
    """

    def __init__(self, final_window: float, edge_names: Sequence[str]) -> None:
        self.final_window = float(final_window)
        self.edge_names = tuple(edge_names)
        self.samples = 0
        self.stop_time = 0.0
        # the samples of the final window so far (all a later sample can leave in it): time, and per sample the largest |x|
        # of the leader error, the leader's velocity error and each edge's residual (rows of `_tail`)
        self._time = np.empty(0)
        self._tail = np.empty((2 + len(self.edge_names), 0))
        self._lyapunov: list[float] | None = None  # (first, last, largest increase): regulation only
        self._done: dict | None = None  # the errors as the kernel reduced them (:meth:`reduced`)

    @classmethod
    def reduced(cls, final_window: float, edge_names: Sequence[str], values: dict) -> RunErrors:
        """The errors the compiled loop reduced as it ran (``formation._native.Kernel.errors``: the same
        operations in C++, ``formation/kernel/reduction.hpp``)."""
        errors = cls(final_window, edge_names)
        errors.samples, errors.stop_time = int(values["samples"]), float(values["stop_time"])
        window, last, rate = values["leader"]
        errors._done = {
            "leader": {"final_window_max": float(window), "final": float(last), "velocity_final_window_max": float(rate)},
            "edges": {name: {"final_window_max": float(w), "final": float(f)}
                      for name, w, f in zip(errors.edge_names, values["edges_window"], values["edges_last"])},
        }
        if values["lyapunov"] is not None:
            first, final, increase = values["lyapunov"]
            errors._lyapunov = [float(first), float(final), None if increase is None else float(increase)]
        return errors

    @classmethod
    def of(cls, result, final_window: float) -> RunErrors:
        """The errors of a whole :class:`~formation.results.SimulationResult`."""
        errors = cls(final_window, result.edge_names)
        errors.add(result)
        return errors

    def add(self, result) -> None:
        """Take the samples of ``result`` (a :class:`~formation.results.SimulationResult`), the run's next ones."""
        if self._done is not None:
            raise ValueError("RunErrors.add: these errors were reduced by the kernel, whole")
        if len(result.time) == 0:
            return
        part = np.asarray(result.time, dtype=float)
        # only this part's samples at or after its own last time minus the window can end in the final window
        # (those before it are before every later threshold too): a whole run reduces its window's rows only
        cut = int(np.searchsorted(part, part[-1] - self.final_window, side="left"))
        rows = np.vstack([
            largest_per_row(result.leader_error[cut:]),
            largest_per_row(result.leader_velocity_error[cut:]),
            *(largest_per_row(result.residual[name][cut:]) for name in self.edge_names),
        ]).reshape(2 + len(self.edge_names), len(part) - cut)
        time = np.concatenate([self._time, part[cut:]])
        tail = np.concatenate([self._tail, rows], axis=1)
        # a sample before the latest time minus the window is before the run's final window too
        start = int(np.searchsorted(time, time[-1] - self.final_window, side="left"))
        self._time, self._tail = time[start:], tail[:, start:]
        self.samples += len(part)
        self.stop_time = float(time[-1])
        V = result.lyapunov
        if V is not None and len(V):
            V = np.asarray(V, dtype=float)
            if self._lyapunov is None:
                first, increases = float(V[0]), np.diff(V)
                largest = None if len(V) < 2 else float(np.max(increases))
                self._lyapunov = [first, float(V[-1]), largest]
            else:
                increases = np.diff(np.concatenate([[self._lyapunov[1]], V]))
                largest = float(np.max(increases))
                earlier = self._lyapunov[2]
                # (np.max: a NaN increase stays NaN, as over the whole series)
                self._lyapunov[1:] = [float(V[-1]), largest if earlier is None else float(np.max([earlier, largest]))]

    @staticmethod
    def _largest(rows: np.ndarray) -> float:
        return float(rows.max()) if rows.size else 0.0

    def leader(self) -> dict[str, float]:
        """``final_window_max``, ``final`` and ``velocity_final_window_max`` of the leader error."""
        if self._done is not None:
            return dict(self._done["leader"])
        window = self._tail  # (add keeps only the samples of the final window)
        return {
            "final_window_max": self._largest(window[0]),
            "final": self._largest(self._tail[0, -1:]),
            "velocity_final_window_max": self._largest(window[1]),
        }

    def edge(self, name: str) -> dict[str, float]:
        """``final_window_max`` and ``final`` of edge ``name``'s residual."""
        if self._done is not None:
            return dict(self._done["edges"][name])
        row = 2 + self.edge_names.index(name)
        return {"final_window_max": self._largest(self._tail[row]), "final": self._largest(self._tail[row, -1:])}

    def lyapunov(self) -> dict[str, float | None] | None:
        """``initial``, ``final`` and ``max_increase`` (J) of V (regulation); None for tracking."""
        if self._lyapunov is None:
            return None
        first, last, increase = self._lyapunov
        return {"initial": first, "final": last, "max_increase": increase}
