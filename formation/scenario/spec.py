"""The validated scenario: plain frozen dataclasses, no robot model loaded yet."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any, Union

from ..simulation import SimulationSettings
from .errors import GainValue, ScenarioError


# -- the validated scenario ----------------------------------------------------------------


@dataclass(frozen=True)
class LinkSpec:
    """``edges[k].network``: this edge's overrides of ``network`` (``None``: the global value)."""

    message_delay: int | None = None
    state_delay: int | None = None
    loss: float | None = None


@dataclass(frozen=True)
class NetworkSpec:
    """``network:``: delays in samples, a loss probability, the seed of the loss draws.

    ``message_delay`` ``None``: the propagation's (1 delayed, 0 instant).
    """

    message_delay: int | None = None
    state_delay: int = 0
    loss: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class SensorSpec:
    """``robots[k].sensing``: this robot's overrides of ``sensing`` (``None``: the global value); rad, rad/s."""

    q_noise: float | tuple[float, ...] | None = None
    v_noise: float | tuple[float, ...] | None = None
    q_resolution: float | tuple[float, ...] | None = None


@dataclass(frozen=True)
class SensingSpec:
    """``sensing:``: noise standard deviations (rad, rad/s), encoder resolution (rad), seed."""

    q_noise: float | tuple[float, ...] = 0.0
    v_noise: float | tuple[float, ...] = 0.0
    q_resolution: float | tuple[float, ...] = 0.0
    seed: int = 0


@dataclass(frozen=True)
class PayloadSpec:
    """``robots[k].model_error.payload``: kg, m (in the frame), kg·m² (principal moments about the com)."""

    frame: str
    mass: float
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ModelErrorSpec:
    """``robots[k].model_error``: how the plant differs from the controller's model."""

    mass_scale: float = 1.0
    payload: PayloadSpec | None = None
    viscous_friction: float | tuple[float, ...] = 0.0
    coulomb_friction: float | tuple[float, ...] = 0.0


@dataclass(frozen=True)
class RobotSpec:
    """One robot of ``robots:``.

    Attributes:
        name: its name in the formation.
        urdf: the URDF file (absolute; written relative to the scenario file, or
            resolved from an ``example-robot-data`` name).
        xyz: base position in the world, m.
        rpy: base orientation, roll-pitch-yaw, rad.
        q0, v0: initial joint positions (rad) and velocities (rad/s); ``None`` = zeros.
        damping, beta, epsilon: per-robot overrides of the controller's gains.
        locked_joints: (joint, value) pairs the formation does not move.
        joints: the joints this robot controls (URDF order), every other one
            locked (at its ``locked_joints`` value or 0); ``None`` = all joints.
        posture: the null-space posture of a redundant follower, rad; ``None``
            = its initial q (used only when the controller's ``posture_gain`` is set).
        root_joint: ``"planar"`` or ``"free_flyer"`` (added under the URDF's first link),
            or ``None`` (a fixed base, or the URDF's own planar or floating joint).
        pose: the root's initial pose in the base frame, ``((x, y, z) m, (roll, pitch, yaw) rad)``;
            ``None`` = the base frame's origin.
        twist: the root's initial velocity in its body frame (3 planar, 6 free flyer; m/s, rad/s);
            ``None`` = zeros.
    """

    name: str
    urdf: Path
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q0: tuple[float, ...] | None = None
    v0: tuple[float, ...] | None = None
    damping: GainValue | None = None
    beta: float | None = None
    epsilon: float | None = None
    locked_joints: tuple[tuple[str, float], ...] = ()
    posture: tuple[float, ...] | None = None
    source: str = "urdf"  #: the key the URDF came from: "urdf" or "example-robot-data"
    joints: tuple[str, ...] | None = None
    sensing: SensorSpec | None = None  #: overrides of ``sensing`` for this robot
    model_error: ModelErrorSpec | None = None  #: its plant's difference from its model
    root_joint: str | None = None
    pose: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    twist: tuple[float, ...] | None = None


@dataclass(frozen=True)
class ConstraintSpec:
    """An edge's constraint: its kind (a key of ``CONSTRAINT_KINDS``) and its parameters."""

    kind: str
    parameters: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class EdgeSpec:
    """One edge of ``edges:``: robots ``i`` and ``j``, the constraint ``f(q_i, q_j)`` and ``K_ij``."""

    i: str
    j: str
    constraint: ConstraintSpec
    gain: GainValue
    network: LinkSpec | None = None  #: overrides of ``network`` for this edge


@dataclass(frozen=True)
class ControllerSpec:
    """``controller:``. Gains not used by ``type`` are ``None``.

    Attributes:
        type: ``"regulation"`` (eqs. 11, 13) or ``"tracking"`` (eqs. 28-35).
        propagation: ``"instant"`` or ``"delayed"`` (eq. 46); tracking only.
        damping: B_i, N·m·s/rad.
        leader_stiffness: A_L, N·m/rad (regulation).
        lam: λ_L, 1/s (tracking).
        beta: β_i (tracking).
        epsilon: ε_i, 1/s (tracking).
        pinv_damping: μ of the damped pseudo-inverse J_il⁺ (tracking).
        posture_gain: k_n, 1/s, of the null-space posture task of redundant
            followers (tracking; an addition to the paper; 0 = off).
    """

    type: str
    propagation: str | None
    damping: GainValue
    leader_stiffness: GainValue | None = None
    lam: GainValue | None = None
    beta: float | None = None
    epsilon: float | None = None
    pinv_damping: float | None = None
    posture_gain: float = 0.0


@dataclass(frozen=True)
class ConstantReferenceSpec:
    """A constant leader goal ``q_Ld`` (rad): a scalar for every joint or one per joint; with a root,
    its goal ``pose`` ``((x, y, z) m, (roll, pitch, yaw) rad)`` in the base frame (``None``: the origin)."""

    position: float | tuple[float, ...] | None  #: ``None``: a leader that is a root alone (no other joint)
    kind: str = "constant"
    pose: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None


@dataclass(frozen=True)
class SinusoidReferenceSpec:
    """``q_Ld = offset + amplitude sin(2π frequency t + phase)``; each a scalar or per joint."""

    offset: float | tuple[float, ...]
    amplitude: float | tuple[float, ...]
    frequency: float | tuple[float, ...]
    phase: float | tuple[float, ...] = 0.0
    kind: str = "sinusoid"


@dataclass(frozen=True)
class WaypointReferenceSpec:
    """Minimum-jerk segments through ``positions[k]`` (rad) reached at ``times[k]`` (s)."""

    times: tuple[float, ...]
    positions: tuple[tuple[float, ...], ...]
    kind: str = "waypoints"


@dataclass(frozen=True)
class CircleReferenceSpec:
    """The leader's ``frame`` draws a circle (world frame), resolved to joints by the leader."""

    frame: str
    center: tuple[float, float, float]
    radius: float
    frequency: float
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    phase: float = 0.0
    ik_gain: float = 10.0
    kind: str = "circle"


@dataclass(frozen=True)
class FrameWaypointsReferenceSpec:
    """The leader's ``frame`` through ``positions[k]`` (m, world) and optionally ``orientations[k]``
    (roll-pitch-yaw, rad) at ``times[k]`` (s), minimum-jerk in between, resolved by the leader alone."""

    frame: str
    times: tuple[float, ...]
    positions: tuple[tuple[float, ...], ...]
    orientations: tuple[tuple[float, ...], ...] | None = None
    axes: str = "xyz"
    ik_gain: float = 10.0
    kind: str = "frame_waypoints"


ReferenceSpec = Union[
    ConstantReferenceSpec, SinusoidReferenceSpec, WaypointReferenceSpec, CircleReferenceSpec, FrameWaypointsReferenceSpec
]


@dataclass(frozen=True)
class OutputSpec:
    """``outputs:``.

    Attributes:
        convergence_tolerance: a run has converged when it completed and the
            leader error (rad) and every formation error (the constraint's
            unit) stayed below this over the final window.
        final_window: s, the window at the end of the run the errors are measured on.
        figures: write the figures.
        figure_format: ``"svg"`` (drawn by formation.viz.svg, milliseconds) or
            ``"png"`` (matplotlib, about a second more).
        dpi: resolution of PNG figures, dots per inch.
    """

    convergence_tolerance: float = 1e-2
    final_window: float = 1.0
    figures: bool = True
    figure_format: str = "svg"
    dpi: int = 120


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file. Plain values only: nothing is loaded or built yet."""

    name: str
    file: Path | None
    robots: tuple[RobotSpec, ...]
    leader: str
    edges: tuple[EdgeSpec, ...]
    controller: ControllerSpec
    reference: ReferenceSpec
    simulation: SimulationSettings  #: validated here first, so errors carry key paths
    outputs: OutputSpec = OutputSpec()
    description: str = ""
    network: NetworkSpec | None = None  #: ``None``: every message on time
    sensing: SensingSpec | None = None  #: ``None``: exact sensors (unless a robot has its own)
    #: The line of each key path (``"edges[3].gain"`` → 41), for errors found later.
    lines: Mapping[str, int] = field(default_factory=dict, compare=False, repr=False)

    def robot(self, name: str) -> RobotSpec:
        return next(r for r in self.robots if r.name == name)

    def robot_index(self, name: str) -> int:
        return next(k for k, r in enumerate(self.robots) if r.name == name)

    def error(self, path: str, detail: str) -> ScenarioError:
        """A :class:`ScenarioError` at ``path`` (e.g. ``"edges[3].gain"``), with its line if known."""
        probe = path
        line = None
        while probe:
            if probe in self.lines:
                line = self.lines[probe]
                break
            cut = max(probe.rfind("."), probe.rfind("["))
            probe = probe[:cut] if cut > 0 else ""
        return ScenarioError(str(self.file) if self.file else "<string>", path, detail, line)

    def with_duration(self, duration: Any, *, key: str = "--duration") -> "Scenario":
        """A copy with another ``simulation.duration``, validated like the file's (its sizes too, :mod:`.sizes`)."""
        from .sizes import check_sizes
        from .values import Refusal, read_number

        file = str(self.file) if self.file else "<string>"
        try:
            seconds = read_number(duration, "a duration in seconds", positive=True)
        except Refusal as refusal:
            raise ScenarioError(file, key, refusal.detail) from None
        if seconds < self.simulation.control_period:
            raise ScenarioError(file, key, f"must be at least the control period ({self.simulation.control_period:g} s), got {seconds:g}")
        shorter = replace(self, simulation=replace(self.simulation, duration=seconds))
        check_sizes(shorter, duration_key=key)
        return shorter

    def to_dict(self) -> dict:
        """Plain JSON-able values (paths as strings), e.g. for ``summary.json``.

        What ``dataclasses.asdict`` and a walk to plain values give, in one walk
        without asdict's deep copy.
        """
        data = plain_values(self)
        data.pop("lines")
        return data


@functools.lru_cache(maxsize=None)
def _field_names(kind: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(kind))


#: Values :func:`plain_values` returns as they are (looked up by exact type first: a study hashes every
#: point's scenario, and most of its values are these).
_PLAIN = frozenset({float, int, str, bool, type(None)})


def plain_values(value: Any) -> Any:
    """Dataclasses as dicts of their fields, mappings with string keys, tuples as lists, paths as strings
    (a scenario's section as :meth:`Scenario.to_dict` writes it)."""
    kind = type(value)
    if kind in _PLAIN:
        return value
    if kind is tuple or kind is list:
        return [plain_values(v) for v in value]
    if is_dataclass(value) and not isinstance(value, type):
        return {name: plain_values(getattr(value, name)) for name in _field_names(kind)}
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): plain_values(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_values(v) for v in value]
    return value
