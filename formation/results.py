"""`SimulationResult`: every time series of one run, time on axis 0.

Axis order (as in python-control's time responses, but time first):
``q[name]`` is (K, n_i); ``residual[edge]`` is (K, m_e); ``time`` is (K,).
Robots may have different n_i, so per-robot arrays live in dictionaries keyed
by robot name, per-edge arrays in dictionaries keyed by edge name ``"i-j"``.
Sample k holds the state at ``time[k]`` and the torque applied on
``[time[k], time[k] + Δt)`` (zero-order hold).

Saved as ``.npz`` with these array names:

====================================  ===============  ==========
name                                  shape            unit
====================================  ===============  ==========
``time``                              (K,)             s
``q/<robot>``                         (K, n_i)         rad
``v/<robot>``                         (K, n_i)         rad/s
``u/<robot>``                         (K, n_i)         N·m
``residual/<edge>``                   (K, m_e)         constraint unit (rad, m)
``leader_reference``                  (K, n_L)         rad (q_Ld)
``leader_velocity_reference``         (K, n_L)         rad/s (q̇_Ld)
``leader_error``                      (K, n_L)         rad (q_L − q_Ld)
``leader_velocity_error``             (K, n_L)         rad/s (q̇_L − q̇_Ld)
``lyapunov``                          (K,)             J (regulation only)
``measured_q/<robot>``                (K, n_i)         rad (sensing only: what the controller saw)
``measured_v/<robot>``                (K, n_i)         rad/s (sensing only)
====================================  ===============  ==========

plus ``meta``, a JSON string with the robot, edge and leader names, the
settings, the run's status and ``continuous`` (per robot, the indices of its
continuous joints).

Angles: ``q`` of a continuous joint is its angle lifted to ℝ (not wrapped: it
may leave (−π, π] after a turn); the residuals of joint-synchronisation rows on
continuous joints and the leader's ``leader_error`` on them are the shortest
angle, wrapped to (−π, π]. The layout and the convention in full: docs/results.md.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .robot import wrap_angles


class ViewsByName(Mapping):
    """Per-name arrays that are slices of one table, each made when it is asked for.

    ``table`` stacks the names' arrays on axis 0 (``table[index[name]]`` is ``name``'s,
    e.g. (K, n) for a recording's positions); iteration follows ``index``'s order. A compiled
    run of thousands of robots records one table, and making its thousands of views up
    front cost more than the sample loop of a short run. Read it as a dict; a pickled or
    copied one carries only the table.

    >>> import numpy as np
    >>> views = ViewsByName(np.arange(6.0).reshape(3, 2), {"a": 0, "b": 2})
    >>> sorted(views), views["b"]  # row 2 of the table
    (['a', 'b'], array([4., 5.]))
    """

    __slots__ = ("_table", "_index")

    def __init__(self, table: np.ndarray, index: Mapping[str, int]):
        self._table = table
        self._index = dict(index)

    def __getitem__(self, name: str) -> np.ndarray:
        return self._table[self._index[name]]

    def __iter__(self) -> Iterator[str]:
        return iter(self._index)

    def __len__(self) -> int:
        return len(self._index)

    def __contains__(self, name) -> bool:
        return name in self._index

    def __repr__(self) -> str:
        return f"ViewsByName({len(self)} names, each {self._table.shape[1:]} {self._table.dtype})"

    def __reduce__(self):
        # (only the rows the names use, contiguous: a pickle carries the data, not the recording)
        order = np.fromiter(self._index.values(), dtype=np.int64, count=len(self._index))
        return (ViewsByName, (self._table[order], {name: k for k, name in enumerate(self._index)}))


@dataclass
class SimulationResult:
    """The recorded run.

    Attributes:
        time: sample times, (K,), s.
        q, v, u: per robot, (K, n_i): positions (rad), velocities (rad/s), torques (N·m).
        residual: per edge ``"i-j"``, (K, m_e): the virtual force ``Δf_e``.
        leader: the leader's name.
        leader_reference, leader_velocity_reference: ``q_Ld``, ``q̇_Ld``, (K, n_L).
        leader_error, leader_velocity_error: ``q_L − q_Ld``, ``q̇_L − q̇_Ld``, (K, n_L)
            (continuous joints' rows of ``leader_error`` wrapped to (−π, π]).
        lyapunov: V(t) of eq. 16 for regulation, (K,), J; ``None`` otherwise.
        status: ``"completed"``, ``"diverged"`` or ``"interrupted"``.
        stop_reason: why the run stopped early (empty when completed).
        settings: the simulation settings and controller, as plain values.
        continuous: per robot, True for its continuous joints, (n_i,) bool (all False if not given).
        measured_q, measured_v: per robot, (K, n_i): what its sensors measured (rad, rad/s),
            the state its controller used; ``None`` when the sensors are exact (then ``q``, ``v``).

    The per-robot and per-edge tables are read-only mappings from name to array: dicts, or
    for a compiled run of robots of one joint count a :class:`ViewsByName` (views of the
    recording, made on access).

    Examples:
        Two seconds of the paper's Section VI (delayed propagation, eq. 46):

        >>> from formation import SimulationSettings, simulate
        >>> from formation.paper import section6_controller
        >>> result = simulate(section6_controller(), SimulationSettings(duration=2.0, control_period=1e-3))
        >>> result.completed, result.time.shape, result.q["4"].shape  # K = 2001 samples
        (True, (2001,), (2001, 2))
        >>> result.edge_names
        ('1-2', '1-3', '2-4', '2-5')
        >>> late = result.window(last_seconds=1.0)  # the samples of the final second
        >>> bool(result.max_formation_error(last_seconds=1.0) == abs(result.residual["1-2"][late]).max())
        True
        >>> result.max_leader_error(last_seconds=1.0) < 1e-3  # rad
        True
    """

    @property
    def perturbed(self) -> dict:
        """What was perturbed (network, sensing, model error), from ``settings``; empty in the ideal world."""
        return dict(self.settings.get("imperfections") or {})

    time: np.ndarray
    q: Mapping[str, np.ndarray]
    v: Mapping[str, np.ndarray]
    u: Mapping[str, np.ndarray]
    residual: Mapping[str, np.ndarray]
    leader: str
    leader_reference: np.ndarray
    leader_velocity_reference: np.ndarray
    leader_error: np.ndarray
    leader_velocity_error: np.ndarray
    lyapunov: np.ndarray | None = None
    status: str = "completed"
    stop_reason: str = ""
    settings: dict = field(default_factory=dict)
    continuous: Mapping[str, np.ndarray] = field(default_factory=dict)
    measured_q: Mapping[str, np.ndarray] | None = None
    measured_v: Mapping[str, np.ndarray] | None = None

    def __post_init__(self) -> None:
        given = self.continuous
        if isinstance(given, ViewsByName) and list(given) == list(self.q):
            return  # (a compiled run's own flags, one per robot)
        self.continuous = {
            name: np.asarray(given[name], dtype=bool) if name in given else np.zeros(self.q[name].shape[-1], dtype=bool)
            for name in self.q
        }

    @classmethod
    def from_recording(
        cls,
        *,
        time: np.ndarray,
        q: Mapping[str, np.ndarray],
        v: Mapping[str, np.ndarray],
        u: Mapping[str, np.ndarray],
        residual: Mapping[str, np.ndarray],
        leader: str,
        leader_reference: np.ndarray,
        leader_velocity_reference: np.ndarray,
        lyapunov: np.ndarray | None,
        status: str,
        stop_reason: str,
        settings: dict,
        continuous: Mapping[str, np.ndarray] | None = None,
        measured_q: Mapping[str, np.ndarray] | None = None,
        measured_v: Mapping[str, np.ndarray] | None = None,
    ) -> SimulationResult:
        """What a simulator recorded, with the leader's errors ``q_L − q_Ld``, ``q̇_L − q̇_Ld`` derived here.

        ``continuous`` (per robot, (n_i,) bool) marks continuous joints: the leader's
        error on them is the shortest angle, wrapped to (−π, π].
        """
        continuous = continuous or {}
        leader_error = q[leader] - leader_reference
        if leader in continuous and np.any(continuous[leader]):
            leader_error = wrap_angles(leader_error, np.asarray(continuous[leader], dtype=bool))
        return cls(
            time=time,
            q=q,
            v=v,
            u=u,
            residual=residual,
            leader=leader,
            leader_reference=leader_reference,
            leader_velocity_reference=leader_velocity_reference,
            leader_error=leader_error,
            leader_velocity_error=v[leader] - leader_velocity_reference,
            lyapunov=lyapunov,
            status=status,
            stop_reason=stop_reason,
            settings=settings,
            continuous=continuous,
            measured_q=measured_q,
            measured_v=measured_v,
        )

    @property
    def robot_names(self) -> tuple[str, ...]:
        return tuple(self.q)

    @property
    def edge_names(self) -> tuple[str, ...]:
        return tuple(self.residual)

    @property
    def completed(self) -> bool:
        return self.status == "completed"

    def window(self, last_seconds: float) -> slice:
        """The samples of the final ``last_seconds`` of the run."""
        if len(self.time) == 0:
            return slice(0, 0)
        start = int(np.searchsorted(self.time, self.time[-1] - last_seconds, side="left"))
        return slice(start, len(self.time))

    def max_leader_error(self, last_seconds: float | None = None) -> float:
        """max over the window of the leader's largest joint error |q_L − q_Ld|, rad."""
        window = slice(None) if last_seconds is None else self.window(last_seconds)
        return float(np.max(np.abs(self.leader_error[window]), initial=0.0))

    def max_formation_error(self, edge: str | None = None, last_seconds: float | None = None) -> float:
        """max over the window of |Δf_e| (largest row), of one edge or of all edges."""
        window = slice(None) if last_seconds is None else self.window(last_seconds)
        edges = self.edge_names if edge is None else (edge,)
        return max((float(np.max(np.abs(self.residual[e][window]), initial=0.0)) for e in edges), default=0.0)

    def lyapunov_max_increase(self) -> float | None:
        """Largest ``V(t_{k+1}) − V(t_k)`` over the run (J); ≤ 0 when V never increases."""
        if self.lyapunov is None or len(self.lyapunov) < 2:
            return None
        return float(np.max(np.diff(self.lyapunov)))

    def to_frame(self):
        """Every time series as one ``pandas.DataFrame``, indexed by time.

        The columns are a two-level index: the first level is the array's name in
        ``result.npz`` (:meth:`arrays`: ``q/<robot>``, ``residual/<edge>``,
        ``leader_error``, ``lyapunov``, ...), the second the column of that array
        (joint or residual row ``0, 1, ...``; ``""`` for a series of one value per
        sample, so that ``frame["lyapunov"]`` is a ``Series``). ``frame[name]``
        then holds the same numbers as ``result.npz[name]``.

        Returns
        -------
        pandas.DataFrame
            (K, total columns), index ``time`` (s), column levels ``array`` and
            ``column``; units as in :meth:`arrays` (rad, rad/s, N·m, m, J).

        Raises
        ------
        ImportError
            pandas is not installed (``pip install pandas``; the ``study`` and
            ``docs`` extras include it).

        Examples
        --------
        >>> from formation import SimulationSettings, simulate
        >>> from formation.paper import section6_controller
        >>> result = simulate(section6_controller(), SimulationSettings(duration=0.01, control_period=1e-3))
        >>> frame = result.to_frame()
        >>> frame.index.name, len(frame) == len(result.time)
        ('time', True)
        >>> frame["q/2"].shape  # robot 2's two joint angles, rad
        (11, 2)
        >>> bool((frame["residual/1-2"].to_numpy() == result.residual["1-2"]).all())
        True
        """
        import pandas as pd  # lazily: the core does not need pandas

        blocks, names = [], []
        for name, array in self.arrays().items():
            if name == "time":
                continue
            values = np.asarray(array)
            blocks.append(values.reshape(len(values), -1))
            names.extend([(name, "")] if values.ndim == 1 else [(name, k) for k in range(values.shape[1])])
        data = np.concatenate(blocks, axis=1) if blocks else np.empty((len(self.time), 0))
        return pd.DataFrame(
            data,
            index=pd.Index(np.asarray(self.time), name="time"),
            columns=pd.MultiIndex.from_tuples(names, names=["array", "column"]),
        )

    # -- files --------------------------------------------------------------------------

    def arrays(self) -> dict[str, np.ndarray]:
        """Every time series under its documented ``.npz`` name."""
        out: dict[str, np.ndarray] = {"time": self.time}
        for prefix, table in (("q", self.q), ("v", self.v), ("u", self.u), ("residual", self.residual)):
            for key, array in table.items():
                out[f"{prefix}/{key}"] = array
        out["leader_reference"] = self.leader_reference
        out["leader_velocity_reference"] = self.leader_velocity_reference
        for prefix, table in (("measured_q", self.measured_q), ("measured_v", self.measured_v)):
            for key, array in (table or {}).items():
                out[f"{prefix}/{key}"] = array
        out["leader_error"] = self.leader_error
        out["leader_velocity_error"] = self.leader_velocity_error
        if self.lyapunov is not None:
            out["lyapunov"] = self.lyapunov
        return out

    def meta(self) -> dict:
        return {
            "robots": list(self.robot_names),
            "edges": list(self.edge_names),
            "leader": self.leader,
            "status": self.status,
            "stop_reason": self.stop_reason,
            "settings": self.settings,
            "continuous": {name: np.flatnonzero(mask).tolist() for name, mask in self.continuous.items()},
        }

    def save(self, path: str | Path) -> Path:
        """Write the result as a ``.npz`` file at ``path`` (uncompressed, so partial runs save fast).

        The file is written whole under a temporary name beside ``path`` and then renamed
        (:func:`formation.atomic.atomic_path`): a process stopped midway leaves ``path`` as it was.
        """
        path = Path(path)
        with atomic_path(path) as partial, open(partial, "wb") as stream:  # (a stream: no ".npz" appended)
            np.savez(stream, meta=np.array(json.dumps(self.meta())), **self.arrays())
        return path

    @classmethod
    def load(cls, path: str | Path) -> "SimulationResult":
        with np.load(Path(path), allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            table = lambda prefix, keys: {k: data[f"{prefix}/{k}"] for k in keys}  # noqa: E731
            return cls(
                time=data["time"],
                q=table("q", meta["robots"]),
                v=table("v", meta["robots"]),
                u=table("u", meta["robots"]),
                residual=table("residual", meta["edges"]),
                leader=meta["leader"],
                leader_reference=data["leader_reference"],
                leader_velocity_reference=data["leader_velocity_reference"],
                leader_error=data["leader_error"],
                leader_velocity_error=data["leader_velocity_error"],
                lyapunov=data["lyapunov"] if "lyapunov" in data.files else None,
                status=meta["status"],
                stop_reason=meta["stop_reason"],
                settings=meta["settings"],
                continuous={
                    name: np.isin(np.arange(data[f"q/{name}"].shape[-1]), indices)
                    for name, indices in meta.get("continuous", {}).items()
                },
                measured_q=table("measured_q", meta["robots"]) if f"measured_q/{meta['robots'][0]}" in data.files else None,
                measured_v=table("measured_v", meta["robots"]) if f"measured_v/{meta['robots'][0]}" in data.files else None,
            )
