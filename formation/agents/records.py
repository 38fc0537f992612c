"""What each agent records, and how the launcher makes one run of them.

An agent records one row per recorded sample (every ``simulation.record_every``-th),
float64, in the columns of its :class:`RecordLayout`::

    q (nq)  v (nv)  u (nv)  measured_q (nq)  measured_v (nv)
    lateness_us  busy_us  missed  skipped
    age_samples, age_us   for each incoming channel (its neighbours' states, then its parent's messages)

``lateness_us``: how late the sample started after its scheduled time (real
time; 0 in lockstep); ``busy_us``: the sample's work, from its start to the
plant integrated; ``missed``: 1 for a deadline miss (real time only): the
work ended after the next sample's scheduled start, or the sample was
``skipped`` (1: it started after its own period was over, so the law did not
run and the last torque was held, :mod:`.clock`). An age is the sample's index
minus the used message's, and the time from its sending to its use (NaN on a
skipped sample: no message was used).

:class:`Gatherer` puts the batches that arrive at the launcher in place;
:meth:`Gatherer.result` replays them through the simulator's recorder, so
that residuals, the leader's errors and V(t) are computed as in-process. A row
an agent did not record (it was lost, or stopped a sample earlier) is NaN.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..control.base import RobotState
from .core import Recorder

TIMING = ("lateness_us", "busy_us", "missed", "skipped")


@dataclass(frozen=True)
class RecordLayout:
    """The columns of one agent's rows.

    Attributes:
        nq, nv: the robot's configuration and velocity sizes.
        channels: labels of its incoming channels (``"state 2"``, ``"reference 1"``), in order.
    """

    nq: int
    nv: int
    channels: tuple[str, ...]

    @property
    def width(self) -> int:
        return 2 * self.nq + 3 * self.nv + len(TIMING) + 2 * len(self.channels)

    def _slices(self):
        nq, nv = self.nq, self.nv
        cuts = np.cumsum([0, nq, nv, nv, nq, nv, len(TIMING)])
        return {name: slice(a, b) for name, a, b in zip(("q", "v", "u", "measured_q", "measured_v", "timing"), cuts[:-1], cuts[1:])}

    def row(self, state: RobotState, torque, measured: RobotState, timing: Sequence[float], ages: Sequence[float]) -> np.ndarray:
        return np.concatenate((state.q, state.v, torque, measured.q, measured.v, timing, ages))

    def column(self, table: np.ndarray, name: str) -> np.ndarray:
        """``table``'s columns ``name`` (``"q"``, ``"v"``, ``"u"``, ``"measured_q"``, ``"measured_v"``, ``"timing"``, ``"ages"``)."""
        if name == "ages":
            return table[:, self.width - 2 * len(self.channels):].reshape(len(table), len(self.channels), 2)
        return table[:, self._slices()[name]]


class Gatherer:
    """Every agent's rows, by robot, as the batches arrive.

    Attributes:
        rows: by robot, (capacity, width) with NaN where nothing arrived.
        received: by robot, the number of distinct rows received.
    """

    def __init__(self, built, layouts: dict[str, RecordLayout]) -> None:
        self.built = built
        self.layouts = layouts
        settings = built.settings
        self.every = settings.record_every
        capacity = settings.samples // self.every + 1
        self.rows = {name: np.full((capacity, layout.width), np.nan) for name, layout in layouts.items()}
        self._have = {name: np.zeros(capacity, bool) for name in layouts}
        self.received = {name: 0 for name in layouts}
        self.last_row = {name: -1 for name in layouts}

    def put(self, name: str, first_sample: int, table: np.ndarray) -> None:
        if name not in self.rows or table.shape[1] != self.layouts[name].width:
            return
        start = first_sample // self.every
        stop = min(start + len(table), len(self.rows[name]))
        self.rows[name][start:stop] = table[: stop - start]
        self._have[name][start:stop] = True
        self.received[name] = int(np.count_nonzero(self._have[name]))  # (a batch sent twice counts once)
        self.last_row[name] = max(self.last_row[name], stop - 1)

    def complete_rows(self) -> int:
        """Rows that every agent has sent (a prefix of the run)."""
        return min(self.last_row.values()) + 1

    def result(self, rows: int, status: str, reason: str, settings: dict):
        """The :class:`~formation.results.SimulationResult` of the first ``rows`` rows."""
        built = self.built
        world = built.imperfections.effective(built.controller) if built.imperfections is not None else None
        sensing = world is not None and world.sensing is not None
        recorder = Recorder(built.graph, built.controller, max(rows, 0), measured=sensing)
        for r in range(rows):
            t, states, torques, measured = self.sample(r)
            recorder.record(t, states, torques, measured if sensing else None)
        return recorder.result(status, reason, settings)

    def sample(self, r: int):
        """Row ``r`` of every agent: ``(t, states, torques, measured)``, by robot."""
        states, torques, measured = {}, {}, {}
        for name, layout in self.layouts.items():
            row = self.rows[name][r : r + 1]
            states[name] = RobotState(layout.column(row, "q")[0], layout.column(row, "v")[0])
            torques[name] = layout.column(row, "u")[0]
            measured[name] = RobotState(layout.column(row, "measured_q")[0], layout.column(row, "measured_v")[0])
        return r * self.every * self.built.settings.control_period, states, torques, measured


    def save(self, path, rows: int) -> Path:
        """``agents.npz``: per robot, ``timing/<robot>`` (rows, 4) and ``ages/<robot>`` (rows, channels, 2),
        with ``meta`` naming the columns and each robot's channels (docs/agents.md)."""
        arrays, channels = {}, {}
        for name, layout in self.layouts.items():
            table = self.rows[name][:rows]
            arrays[f"timing/{name}"] = layout.column(table, "timing")
            arrays[f"ages/{name}"] = layout.column(table, "ages")
            channels[name] = list(layout.channels)
        meta = {"timing": list(TIMING), "ages": ["samples", "us"], "channels": channels, "record_every": self.every}
        with atomic_path(path) as partial:  # whole or not at all, as every file of the folder
            np.savez(partial, meta=np.array(json.dumps(meta)), **arrays)
        return Path(path)


def distribution(values: np.ndarray) -> dict:
    """``{"median", "p99", "max", "count"}`` of the finite values (None when there are none)."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"median": None, "p99": None, "max": None, "count": 0}
    return {
        "median": float(np.median(values)),
        "p99": float(np.percentile(values, 99)),
        "max": float(values.max()),
        "count": int(values.size),
    }


def transport_figures(gatherer: Gatherer, rows: int, statuses: dict[str, dict], control_period: float) -> dict:
    """The summary's ``agents.messages`` (per directed edge, the age distribution) and ``agents.robots``.

    Ages are over the samples after the first (the first waits for every first message).
    """
    messages: dict[str, dict] = {}
    robots: dict[str, dict] = {}
    for name, layout in gatherer.layouts.items():
        table = gatherer.rows[name][:rows]
        recorded = table[np.isfinite(table[:, 0])] if len(table) else table
        ages = layout.column(recorded[1:], "ages") if len(recorded) > 1 else np.empty((0, len(layout.channels), 2))
        for c, label in enumerate(layout.channels):
            kind, sender = label.split(" ", 1)
            messages[f"{kind} {sender}->{name}"] = {
                "samples": distribution(ages[:, c, 0]),
                "us": distribution(ages[:, c, 1]),
            }
        timing = layout.column(recorded, "timing")
        status = statuses.get(name, {})
        wall = status.get("wall_s")
        robots[name] = {
            "samples": int(len(recorded)),
            "deadline_misses": int(np.nansum(timing[:, 2])) if len(timing) else 0,
            "miss_fraction": float(np.nanmean(timing[:, 2])) if len(timing) else 0.0,
            "skipped": int(np.nansum(timing[:, 3])) if len(timing) else 0,
            "lateness_us": distribution(timing[:, 0]),
            "busy_us": distribution(timing[:, 1]),
            "cpu_s": status.get("cpu_s"),
            "cpu_fraction": (status["cpu_s"] / wall) if status.get("cpu_s") is not None and wall else None,
            "host": status.get("host"),
            "scheduling": status.get("scheduling"),
            "endpoints": status.get("endpoints"),
            "lost_neighbours": status.get("lost") or {},
        }
    return {"control_period_us": control_period * 1e6, "messages": messages, "robots": robots}
