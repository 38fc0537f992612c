"""The sampled-data simulation: controllers at a fixed period, the plant by ABA in between.

At each control sample ``t_k = k Δt`` every robot computes its torque from its
local view; the torques are held (zero-order hold) while each robot's plant
``q̈ = ABA(q, q̇, u)`` is integrated with a fixed step ``h ≤ Δt`` (``Δt`` a
whole multiple of ``h``). The plants are independent: robots interact only
through their controllers, as in the paper.

:func:`control_step` is where the local views are wired together: in the
graph's top-down order within the sample for instant propagation, with the
parent's message from the previous sample for delayed propagation (eq. 46).

Positions move on each robot's configuration manifold: ``q ← q ⊕ h v``
(``Robot.integrate``), RK4 in Munthe-Kaas's form (stages ``q ⊕ ξ`` from the step's
start, :func:`formation.configuration_space.rk4_step`). For a fixed-base arm that
is the classical RK4 on ``(q, q̇)``: continuous joints hold their angles lifted to
ℝ, where ``q + h v`` is ``pin.integrate`` on SO(2) exactly
(tests/test_continuous.py). Their lifted angles are not held to ``state_limit``
(a joint may turn for ever); their velocities are. A root (planar, free flyer)
moves by ``pin.integrate`` on SE(2) or SE(3).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import ArrayLike

from .control.base import FormationController, ReferenceMessage, RobotState, local_view
from .errors import FormationError, SimulationSettingsError, list_choices
from .graph import FormationGraph
from .imperfections import Delivery, Imperfections, friction_torque
from .results import SimulationResult
from .configuration_space import rk4_step
from .robot import Robot

INTEGRATORS = ("rk4", "semi_implicit_euler")


@dataclass(frozen=True)
class SimulationSettings:
    """How a run is sampled and integrated.

    Attributes:
        duration: s, > 0.
        control_period: Δt, s, > 0: the controllers' sampling period.
        integration_step: h, s, ``0 < h ≤ Δt`` with Δt/h a whole number;
            ``None`` means h = Δt.
        integrator: ``"rk4"`` (classical 4th order) or ``"semi_implicit_euler"``.
        saturate_torques: clip torques to the URDF's effort limits.
        state_limit: stop as diverged when any |q| (rad) or |q̇| (rad/s)
            exceeds this (not the lifted angles of continuous joints);
            ``None``: only non-finite states stop a run.
        record_every: keep every k-th control sample (1 keeps all).
    """

    duration: float
    control_period: float
    integration_step: float | None = None
    integrator: str = "rk4"
    saturate_torques: bool = False
    state_limit: float | None = 1e3
    record_every: int = 1

    def __post_init__(self) -> None:
        for name in ("duration", "control_period"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise SimulationSettingsError(f"{name} must be a positive number of seconds, got {value!r}")
        step = self.step
        if not (np.isfinite(step) and 0 < step <= self.control_period * (1 + 1e-12)):
            raise SimulationSettingsError(
                f"integration_step must be in (0, control_period = {self.control_period}], got {step!r}"
            )
        ratio = self.control_period / step
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise SimulationSettingsError(
                f"control_period ({self.control_period} s) must be a whole multiple of "
                f"integration_step ({step} s)"
            )
        if self.integrator not in INTEGRATORS:
            raise SimulationSettingsError(
                f"unknown integrator {self.integrator!r}; valid: {list_choices(INTEGRATORS)}"
            )
        if not (isinstance(self.record_every, int) and self.record_every >= 1):
            raise SimulationSettingsError(f"record_every must be a positive integer, got {self.record_every!r}")
        if self.state_limit is not None and not (self.state_limit > 0):
            raise SimulationSettingsError(f"state_limit must be positive or None, got {self.state_limit!r}")

    @property
    def step(self) -> float:
        """The integration step h, s."""
        return self.control_period if self.integration_step is None else float(self.integration_step)

    @property
    def substeps(self) -> int:
        return int(round(self.control_period / self.step))

    @property
    def samples(self) -> int:
        """Number of control periods in the run."""
        return int(round(self.duration / self.control_period))


#: ``observer(k, t, states, torques)`` is called after each control sample.
#:
#: An observer may declare ``observe_every`` (seconds of simulated time): being called at
#: least that often is enough for it (a view drawing 30 frames a second, a progress bar).
#: :mod:`formation.fast` then calls it only every ``floor(observe_every / Δt)`` samples and at
#: the last one, instead of building per-robot mappings at every sample; this per-robot path
#: calls every observer at every sample.
Observer = Callable[[int, float, Mapping[str, RobotState], Mapping[str, np.ndarray]], None]


def observer_stride(observers: Sequence[Observer], control_period: float) -> int:
    """Samples between observer calls that every observer accepts (1 if one wants them all)."""
    periods = [getattr(observer, "observe_every", None) for observer in observers]
    if not periods or any(p is None or not p > 0 for p in periods):  # None, NaN, ≤ 0: every sample
        return 1
    return max(1, int(min(min(periods), 1e12 * control_period) / control_period + 1e-9))  # inf: the last only


def control_step(
    controller: FormationController,
    states: Mapping[str, RobotState],
    time: float,
    previous_messages: Mapping[str, ReferenceMessage] | None = None,
    *,
    delivery: Delivery | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, ReferenceMessage]]:
    """Every robot's torque at one sample, each from its own local view.

    Args:
        controller: the formation controller.
        states: every robot's measured state at ``time``.
        time: s.
        previous_messages: the messages sent at the previous sample (delayed
            propagation); ``None`` at the first sample, where each child uses
            its parent's first message (the buffer's seed).
        delivery: a network with per-edge delays and losses
            (:class:`formation.imperfections.Delivery`, already at this sample):
            it then decides which neighbour states and which parent message each
            robot has, and ``previous_messages`` is not used.

    Returns:
        ``(torques, messages)``: per robot, the torque (n_i,) and, for tracking,
        the message it sends to its children at this sample.
    """
    graph = controller.graph
    reference = controller.reference.sample(time)
    torques: dict[str, np.ndarray] = {}
    messages: dict[str, ReferenceMessage] = {}
    delivered = (lambda name: None) if delivery is None else delivery.neighbour_states
    if not controller.propagates_reference:
        for name in graph.robot_names:
            view = local_view(
                graph, name, states, time, reference=reference if name == graph.leader else None,
                delivered=delivered(name),
            )
            torques[name] = controller.control(view).torque
        return torques, messages

    delayed = controller.message_delay > 0 and previous_messages is not None
    for name in graph.order:  # parents before children
        parent = graph.parent(name)
        incoming = None
        if parent is not None:
            if delivery is not None:
                incoming = delivery.message(name, parent, graph.parent_incidence(name).edge)
            else:
                incoming = previous_messages[parent] if delayed else messages[parent]
        view = local_view(
            graph,
            name,
            states,
            time,
            parent=parent,
            message=incoming,
            reference=reference if parent is None else None,
            delivered=delivered(name),
        )
        output = controller.control(view)
        torques[name] = output.torque
        messages[name] = output.message
        if delivery is not None:
            delivery.sent(name, output.message)
    return torques, messages


def _integrate(
    robot: Robot, q: np.ndarray, v: np.ndarray, u: np.ndarray, h: float, steps: int, method: str, friction=None
):
    """Integrate one robot's plant over ``steps`` steps of ``h`` with the torque ``u`` held.

    ``friction``: ``(F_v, F_c)`` of the plant's joints (model error), or ``None``:
    the plant then feels ``u − F_v q̇ − F_c sign(q̇)`` at every stage.
    """
    if friction is None:
        dynamics = robot.forward_dynamics
    else:
        dynamics = lambda q, v, u: robot.forward_dynamics(q, v, u - friction_torque(*friction, v))  # noqa: E731
    space = robot.space
    plant = lambda c, q, v: (v, dynamics(q, v, u))  # noqa: E731  (q̇ = v, v̇ = ABA: the torque held)
    for _ in range(steps):
        if method == "rk4":
            q, v = rk4_step(space, q, v, h, plant)
        else:  # semi-implicit (symplectic) Euler
            v = v + h * dynamics(q, v, u)
            q = space.integrate(q, h * v)
    return q, v


class _Recorder:
    """Preallocated arrays for every recorded sample; truncated when a run stops early."""

    def __init__(self, graph: FormationGraph, controller: FormationController, capacity: int, measured: bool = False) -> None:
        self.graph = graph
        self.controller = controller
        self.count = 0
        leader = graph.robots[graph.leader]
        self.time = np.empty(capacity)
        self.q = {name: np.empty((capacity, r.nq)) for name, r in graph.robots.items()}
        self.v = {name: np.empty((capacity, r.n)) for name, r in graph.robots.items()}
        self.u = {name: np.empty((capacity, r.n)) for name, r in graph.robots.items()}
        # what the sensors measured (sensing on): the controllers' q and q̇
        self.measured_q = {name: np.empty((capacity, r.nq)) for name, r in graph.robots.items()} if measured else None
        self.measured_v = {name: np.empty((capacity, r.n)) for name, r in graph.robots.items()} if measured else None
        self.residual = {
            edge.name: np.empty((capacity, edge.constraint.dimension(*graph.edge_robots(k))))
            for k, edge in enumerate(graph.edges)
        }
        self.reference = np.empty((capacity, leader.nq))
        self.velocity_reference = np.empty((capacity, leader.n))
        record_v = controller.lyapunov(_zero_states(graph), 0.0) is not None
        self.lyapunov = np.empty(capacity) if record_v else None

    def record(
        self,
        t: float,
        states: Mapping[str, RobotState],
        torques: Mapping[str, np.ndarray],
        measured: Mapping[str, RobotState] | None = None,
    ) -> None:
        """Sample ``t``: the true ``states`` (residuals, V from them too) and, with sensing, the ``measured`` ones."""
        k = self.count
        self.time[k] = t
        for name in self.graph.robot_names:
            self.q[name][k] = states[name].q
            self.v[name][k] = states[name].v
            self.u[name][k] = torques[name]
            if self.measured_q is not None:
                self.measured_q[name][k] = measured[name].q
                self.measured_v[name][k] = measured[name].v
        for index, edge in enumerate(self.graph.edges):
            robot_i, robot_j = self.graph.edge_robots(index)
            self.residual[edge.name][k] = edge.constraint.residual(
                robot_i, states[edge.i].q, robot_j, states[edge.j].q
            )
        sample = self.controller.reference.sample(t)
        self.reference[k] = sample.position
        self.velocity_reference[k] = sample.velocity
        if self.lyapunov is not None:
            self.lyapunov[k] = self.controller.lyapunov(states, t)
        self.count += 1

    def result(self, status: str, reason: str, settings: dict) -> SimulationResult:
        n = self.count
        cut = lambda table: {key: array[:n].copy() for key, array in table.items()}  # noqa: E731
        result = SimulationResult.from_recording(
            measured_q=None if self.measured_q is None else cut(self.measured_q),
            measured_v=None if self.measured_v is None else cut(self.measured_v),
            time=self.time[:n].copy(),
            q=cut(self.q),
            v=cut(self.v),
            u=cut(self.u),
            residual=cut(self.residual),
            leader=self.graph.leader,
            leader_reference=self.reference[:n].copy(),
            leader_velocity_reference=self.velocity_reference[:n].copy(),
            lyapunov=None if self.lyapunov is None else self.lyapunov[:n].copy(),
            status=status,
            stop_reason=reason,
            settings=settings,
            continuous={name: robot.continuous for name, robot in self.graph.robots.items()},
        )
        return leader_errors_on_group(result, self.graph.robots[self.graph.leader])


def leader_errors_on_group(result: SimulationResult, leader: Robot) -> SimulationResult:
    """``result`` with the leader's errors on its manifold when it has a root (both engines' results).

    ``q_L ⊖ q_Ld`` (n), and ``q̇_L`` against ``q̇_Ld`` seen from ``q_L`` (the reference's body
    twist transported), as the tracking law compares them; ``result`` itself for a fixed base.
    """
    if leader.root is None:
        return result
    q, v, q_d = result.q[result.leader], result.v[result.leader], result.leader_reference
    seen = leader.transports(q_d, q, result.leader_velocity_reference)
    return replace(result, leader_error=leader.differences(q_d, q), leader_velocity_error=v - seen)


def _zero_states(graph: FormationGraph) -> dict[str, RobotState]:
    """Every robot at rest at its neutral configuration (q = 0 for an arm, a root at its base frame's origin)."""
    return {name: RobotState(_rest(r), np.zeros(r.n)) for name, r in graph.robots.items()}


def _rest(robot: Robot) -> np.ndarray:
    return np.zeros(robot.n) if robot.root is None else robot.neutral()


def initial_states(
    graph: FormationGraph,
    q0: Mapping[str, ArrayLike] | None = None,
    v0: Mapping[str, ArrayLike] | None = None,
) -> dict[str, RobotState]:
    """Initial states by robot name; robots not named start at rest at q = 0 (a root at its base frame's origin).

    ``q0[name]`` is a configuration (nq entries: :meth:`Robot.configuration_from` places a root
    from a pose), ``v0[name]`` a velocity (n entries).
    """
    states = {}
    for name, robot in graph.robots.items():
        q = _rest(robot) if not q0 or name not in q0 else np.asarray(q0[name], dtype=float)
        v = np.zeros(robot.n) if not v0 or name not in v0 else np.asarray(v0[name], dtype=float)
        for label, vector, size in (("q", q, robot.nq), ("v", v, robot.n)):
            if vector.shape != (size,):
                raise SimulationSettingsError(
                    f"initial {label} of robot {name!r} must have {size} entries, got shape {vector.shape}"
                )
        _check_root(robot, q, f"initial q of robot {name!r}")
        states[name] = RobotState(q.copy(), v.copy())
    return states


def _check_root(robot: Robot, q: np.ndarray, label: str) -> None:
    try:
        robot.space.check(q, label)
    except FormationError as error:
        raise SimulationSettingsError(str(error)) from None


def check_initial_states(graph, initial: Mapping[str, RobotState]) -> dict[str, RobotState]:
    """Every robot's initial state, as float arrays of its sizes (q: nq, v: n).

    Raises:
        SimulationSettingsError: a robot has no initial state, a ``q`` or ``v`` of the wrong shape,
            or a root whose rotation is not a unit quaternion (or (cos θ, sin θ)).
    """
    missing = [name for name in graph.robot_names if name not in initial]
    if missing:
        raise SimulationSettingsError(f"no initial state for robots {list_choices(missing)}")
    states = {}
    for name in graph.robot_names:
        robot = graph.robots[name]
        q, v = (np.asarray(x, dtype=float) for x in (initial[name].q, initial[name].v))
        for label, x, size in (("q", q, robot.nq), ("v", v, robot.n)):
            if x.shape != (size,):
                raise SimulationSettingsError(
                    f"initial state of robot {name!r}: {label} must have shape ({size},), got shape {x.shape}"
                )
        _check_root(robot, q, f"initial state of robot {name!r}")
        states[name] = RobotState(q, v)
    return states


def simulate(
    controller: FormationController,
    settings: SimulationSettings,
    initial: Mapping[str, RobotState] | None = None,
    *,
    observers: Sequence[Observer] = (),
    imperfections: Imperfections | None = None,
) -> SimulationResult:
    """Run the sampled-data closed loop and record it.

    Args:
        controller: the formation controller (it holds the graph and the reference).
        settings: duration, sampling, integrator, saturation, divergence limit.
        initial: initial state per robot; ``None``: everyone at rest at q = 0.
        observers: called after each control sample (e.g. a live view), with the true states.
        imperfections: network delays and losses, sensor noise, model error
            (:mod:`formation.imperfections`); ``None`` or ideal settings: the
            paper's perfect world, the very same computation.

    Returns:
        The result. A run that diverges (non-finite state or beyond
        ``settings.state_limit``) or is interrupted (Ctrl-C) stops early and
        returns what it computed, with ``status`` and ``stop_reason`` set.
    """
    graph = controller.graph
    states = check_initial_states(graph, initial) if initial is not None else _zero_states(graph)
    samples = settings.samples
    world = imperfections.effective(controller) if imperfections is not None else None
    sensing = world.sensing if world is not None else None
    recorder = _Recorder(graph, controller, samples // settings.record_every + 1, measured=sensing is not None)
    limits = {name: robot.effort_limit for name, robot in graph.robots.items()}
    bounded = {name: ~robot.continuous for name, robot in graph.robots.items()}  # q entries under state_limit
    h, substeps = settings.step, settings.substeps
    plants = {name: (robot, None) for name, robot in graph.robots.items()}
    delivery = noise = None
    if world is not None:
        for name, error in world.model_errors.items():
            friction = error.friction(graph.robots[name].n)
            plants[name] = (error.plant(graph.robots[name]), friction if any(f.any() for f in friction) else None)
        if world.network is not None:
            delivery = Delivery(graph, world.network, world.network.draw(samples + 1))
        if sensing is not None:
            sizes = {name: robot.n for name, robot in graph.robots.items()}
            noise = sensing.draw(graph.robot_names, sizes, samples + 1)
    status, reason = "completed", ""
    messages = None
    try:
        for k in range(samples + 1):
            t = k * settings.control_period
            measured = states
            if sensing is not None:
                measured = {
                    name: RobotState(*sensing.measure(name, state.q, state.v, noise[name], k, graph.robots[name]))
                    for name, state in states.items()
                }
            if delivery is not None:
                delivery.begin(k, measured)
            torques, messages = control_step(controller, measured, t, messages, delivery=delivery)
            if settings.saturate_torques:
                torques = {name: np.clip(u, -limits[name], limits[name]) for name, u in torques.items()}
            bad = _first_bad_torque(torques)
            if bad:
                status, reason = "diverged", f"non-finite torque of robot {bad!r} at t = {t:.6g} s"
                break
            if k % settings.record_every == 0:
                recorder.record(t, states, torques, measured)
            for observer in observers:
                observer(k, t, states, torques)
            if k == samples:
                break
            states = {
                name: RobotState(
                    *_integrate(plant, states[name].q, states[name].v, torques[name], h, substeps, settings.integrator, friction)
                )
                for name, (plant, friction) in plants.items()
            }
            problem = _divergence(states, settings.state_limit, bounded)
            if problem:
                status = "diverged"
                reason = f"{problem} at t = {t + settings.control_period:.6g} s"
                break
    except KeyboardInterrupt:
        status, reason = "interrupted", "interrupted by the user (SIGINT)"
    return recorder.result(status, reason, run_settings(settings, controller, "reference", world=world))


_SETTINGS_FIELDS = tuple(f.name for f in fields(SimulationSettings))


def run_settings(
    settings: SimulationSettings, controller: FormationController, engine: str, *, world: Imperfections | None = None, **extra
) -> dict:
    """``SimulationResult.settings``: the settings, the controller, the engine and what was perturbed.

    ``imperfections`` is present only when something was (:meth:`Imperfections.describe`).
    """
    out = {
        **{name: getattr(settings, name) for name in _SETTINGS_FIELDS},  # (asdict's deep copy, of numbers and words)
        "controller": type(controller).__name__,
        "message_delay": controller.message_delay,
        "engine": engine,
        **extra,
    }
    if world is not None:
        out["imperfections"] = world.describe(controller.graph, controller.message_delay)
    return out


def _first_bad_torque(torques: Mapping[str, np.ndarray]) -> str | None:
    for name, torque in torques.items():
        if not np.all(np.isfinite(torque)):
            return name
    return None


def _divergence(
    states: Mapping[str, RobotState], limit: float | None, bounded: Mapping[str, np.ndarray] | None = None
) -> str:
    # inf and NaN fail either way (also with state_limit = inf); np.maximum keeps a NaN.
    # bounded[name]: the q entries the limit applies to (not continuous joints' lifted angles; all if None).
    bound = np.finfo(float).max if limit is None else min(limit, np.finfo(float).max)
    for name, state in states.items():
        position = np.abs(state.q)
        if bounded is not None and not bounded[name].all():
            position = np.where(bounded[name] | ~np.isfinite(position), position, 0.0)
        largest = np.maximum(position.max(), np.abs(state.v).max())
        if largest <= bound:  # False for NaN: one comparison covers both checks
            continue
        if not (np.all(np.isfinite(state.q)) and np.all(np.isfinite(state.v))):
            return f"non-finite state of robot {name!r}"
        return f"robot {name!r} beyond the state limit {limit:g} (rad, rad/s)"
    return ""
