"""What a robot sees when it computes its torque: its *local view*.

The paper's controllers are distributed: robot ``i`` computes ``u_i`` from its
own state, the states of its neighbours ``Neig(i)`` (one hop) and, in the
tracking problems, one reference message from its parent ``l(i)``. A
:class:`LocalView` holds exactly that and nothing else, so a law that reaches
for a non-neighbour cannot be written; :func:`local_view` builds it from the
graph, and the simulator decides which message goes in (this sample's for
instant propagation, the previous sample's for delayed propagation).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..constraints import Constraint
from ..errors import GainError, LeaderReferenceError, list_choices
from ..gains import gain_matrix, positive_scalar
from ..graph import FormationGraph
from ..reference import LeaderReference, ReferenceSample
from ..robot import Robot


@dataclass(frozen=True)
class RobotState:
    """A robot's configuration ``q`` (nq,) and tangent velocity ``v`` (n,): joint positions (rad, m) and rates
    for an arm, the root's pose coordinates and body twist first for a moving robot (:class:`Robot`).

    >>> import numpy as np
    >>> state = RobotState(q=np.array([0.1, -0.2]), v=np.array([0.0, 0.5]))
    >>> state.q, state.v
    (array([ 0.1, -0.2]), array([0. , 0.5]))
    """

    q: np.ndarray
    v: np.ndarray


@dataclass(frozen=True)
class ReferenceMessage:
    """What a robot sends its children: its propagated velocity and acceleration.

    Attributes:
        propagated_velocity: ``q̇_ip`` (eqs. 28, 32, 46), shape (n_i,), rad/s.
        propagated_acceleration: ``q̈_ip = d/dt q̇_ip``, shape (n_i,), rad/s².

    >>> import numpy as np
    >>> message = ReferenceMessage(np.array([0.1, 0.0]), np.zeros(2))
    >>> message.propagated_velocity
    array([0.1, 0. ])
    """

    propagated_velocity: np.ndarray
    propagated_acceleration: np.ndarray


@dataclass(frozen=True)
class NeighbourLink:
    """One edge at robot i, with the neighbour's measured state (one hop).

    Attributes:
        neighbour: the neighbour's name.
        robot: the neighbour's model (to evaluate ``J_ji`` from its state).
        state: the neighbour's measured state.
        constraint: the edge's constraint.
        gain: ``K_ij``, shape (m, m).
        side: 0 if robot i is the edge's first robot, 1 if it is the second.

    >>> from formation.paper import at_rest, section6_graph
    >>> graph = section6_graph()
    >>> link = local_view(graph, "2", at_rest(graph), 0.0).links[0]  # robot 2's first edge
    >>> link.neighbour, link.side, link.gain.shape
    ('1', 1, (2, 2))
    """

    neighbour: str
    robot: Robot
    state: RobotState
    constraint: Constraint
    gain: np.ndarray
    side: int


@dataclass(frozen=True)
class EdgeTerms:
    """One edge evaluated from robot i's side.

    ``residual`` is ``Δf_e`` (m,), ``own_jacobian`` is ``∂f_e/∂q_i`` (m, n_i),
    ``other_jacobian`` is ``∂f_e/∂q_j`` (m, n_j), ``rate`` is ``ḟ_e`` (m,), and
    the ``*_jacobian_rate`` fields are their time derivatives.

    >>> from formation.paper import at_rest, section6_graph
    >>> graph = section6_graph()
    >>> states = at_rest(graph, {"2": [0.1, 0.0]})
    >>> view = local_view(graph, "2", states, 0.0)
    >>> terms = view.edge_terms(view.links[0])
    >>> terms.residual, terms.own_jacobian  # f = q_1 − q_2 seen from robot 2: ∂f/∂q_2 = −I
    (array([-0.1,  0. ]), array([[-1., -0.],
           [-0., -1.]]))
    """

    residual: np.ndarray
    own_jacobian: np.ndarray
    other_jacobian: np.ndarray
    rate: np.ndarray
    own_jacobian_rate: np.ndarray
    other_jacobian_rate: np.ndarray


@dataclass(frozen=True)
class LocalView:
    """Everything robot i may use at one sample.

    Attributes:
        time: s.
        name: robot i's name.
        robot: robot i's model.
        state: robot i's measured state.
        links: its edges with the neighbours' states (``Neig(i)``).
        parent: the link to ``l(i)`` among ``links`` (tracking only, ``None`` at the leader).
        message: the parent's reference message (tracking only).
        reference: the leader's desired motion (the leader only).

    >>> from formation.paper import at_rest, section6_graph
    >>> graph = section6_graph()
    >>> view = local_view(graph, "2", at_rest(graph), 0.0)
    >>> view.name, [link.neighbour for link in view.links]  # robot 2 sees its parent 1 and children 4, 5 only
    ('2', ['1', '4', '5'])
    """

    time: float
    name: str
    robot: Robot
    state: RobotState
    links: tuple[NeighbourLink, ...]
    parent: NeighbourLink | None = None
    message: ReferenceMessage | None = None
    reference: ReferenceSample | None = None

    def edge_residual(self, link: NeighbourLink) -> tuple[np.ndarray, np.ndarray]:
        """``(Δf_e, ∂f_e/∂q_i)`` for one link (what regulation needs)."""
        first, second = self._ordered(link)
        residual = link.constraint.residual(*first, *second)
        jacobians = link.constraint.jacobians(*first, *second)
        return residual, jacobians[link.side]

    def edge_terms(self, link: NeighbourLink) -> EdgeTerms:
        """Residual, both Jacobians, ``ḟ_e`` and the Jacobians' rates for one link."""
        if self.constant_jacobians(link):
            first, second = self._ordered(link)
            residual = link.constraint.residual(*first, *second)
            jacobians = link.constraint.jacobians(*first, *second)
            rates = (np.zeros_like(jacobians[0]), np.zeros_like(jacobians[1]))
        else:
            (ri, qi, vi), (rj, qj, vj) = self._ordered(link, with_velocity=True)
            residual, jacobians, rates = link.constraint.terms(ri, qi, vi, rj, qj, vj)
        own, other = link.side, 1 - link.side
        v_own, v_other = self.state.v, link.state.v
        rate = jacobians[own] @ v_own + jacobians[other] @ v_other  # eq. 5
        return EdgeTerms(residual, jacobians[own], jacobians[other], rate, rates[own], rates[other])

    def constant_jacobians(self, link: NeighbourLink) -> bool:
        """Whether the link's constraint has constant Jacobians between these two robots (zero rates)."""
        robots = (self.robot, link.robot) if link.side == 0 else (link.robot, self.robot)
        return link.constraint.has_constant_jacobians(*robots)

    def _ordered(self, link: NeighbourLink, with_velocity: bool = False):
        own = (self.robot, self.state.q) + ((self.state.v,) if with_velocity else ())
        other = (link.robot, link.state.q) + ((link.state.v,) if with_velocity else ())
        return (own, other) if link.side == 0 else (other, own)


def local_view(
    graph: FormationGraph,
    name: str,
    states: Mapping[str, RobotState],
    time: float,
    *,
    parent: str | None = None,
    message: ReferenceMessage | None = None,
    reference: ReferenceSample | None = None,
    delivered: Mapping[int, RobotState] | None = None,
) -> LocalView:
    """Build robot ``name``'s view: its state and its neighbours' states only.

    ``delivered``: the neighbour state received on each of its edges, by edge index
    (a network with delays or losses, :class:`formation.imperfections.Delivery`);
    ``None``: the neighbours' states in ``states``.

    >>> from formation.paper import at_rest, section6_graph
    >>> graph = section6_graph()
    >>> sorted(link.neighbour for link in local_view(graph, "1", at_rest(graph), 0.0).links)
    ['2', '3']
    """
    links = tuple(
        NeighbourLink(
            neighbour=inc.other,
            robot=graph.robots[inc.other],
            state=states[inc.other] if delivered is None else delivered[inc.edge],
            constraint=graph.edges[inc.edge].constraint,
            gain=graph.edge_gain(inc.edge),
            side=inc.side,
        )
        for inc in graph.incident(name)
    )
    parent_link = next((link for link in links if link.neighbour == parent), None) if parent else None
    return LocalView(
        time=time,
        name=name,
        robot=graph.robots[name],
        state=states[name],
        links=links,
        parent=parent_link,
        message=message,
        reference=reference,
    )


@dataclass(frozen=True)
class ControlOutput:
    """A robot's torque ``u_i`` (n_i,), N·m, and the message for its children (tracking).

    >>> import numpy as np
    >>> out = ControlOutput(torque=np.array([0.0, 1.5]))
    >>> out.torque, out.message is None
    (array([0. , 1.5]), True)
    """

    torque: np.ndarray
    message: ReferenceMessage | None = None


class FormationController(ABC):
    """A distributed formation control law.

    Attributes:
        graph: the formation.
        reference: the leader's desired motion.
        propagates_reference: True for the tracking laws (messages go down the tree).
        message_delay: samples between a parent computing a message and its
            children using it: 0 for instant propagation, 1 for delayed (eq. 46).

    >>> from formation.paper import at_rest, section6_controller
    >>> controller = section6_controller("instant")
    >>> isinstance(controller, FormationController), controller.propagates_reference
    (True, True)
    """

    propagates_reference: bool = False
    message_delay: int = 0

    def __init__(self, graph: FormationGraph, reference: LeaderReference) -> None:
        self.graph = graph
        self.reference = reference
        leader = graph.robots[graph.leader]
        if reference.size != leader.nq or reference.velocity_size != leader.n:
            sizes = f"{leader.n} joints" if leader.root is None else f"{leader.nq} coordinates and {leader.n} velocities"
            given = f"{reference.size}" if reference.velocity_size == reference.size else f"{reference.size} and {reference.velocity_size}"
            raise LeaderReferenceError(f"the leader {graph.leader!r} has {sizes}, its reference has {given}")

    @abstractmethod
    def control(self, view: LocalView) -> ControlOutput:
        """Robot ``view.name``'s torque (and message) from its local view alone."""

    def damping_torque(self, name: str, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``B_i(q) v`` (n_i,), N·m: robot ``name``'s damping ``B_i + γ_i H_i(q)`` applied to ``v``
        (what damps a robot to rest when it holds, e.g. an agent whose parent is lost).

        Examples:
            >>> import numpy as np
            >>> from formation.control import FormationRegulation
            >>> from formation.graph import FormationGraph
            >>> from formation.paper import PLANAR_2DOF_URDF
            >>> from formation.robot import Robot
            >>> robot = Robot.from_urdf("a", PLANAR_2DOF_URDF)
            >>> law = FormationRegulation(FormationGraph([robot], [], leader="a"), [0.0, 0.0], damping=None,
            ...                           leader_stiffness=1.0, inertia_damping=30.0)
            >>> q, v = np.array([0.2, 0.4]), np.array([1.0, 0.0])
            >>> bool(np.allclose(law.damping_torque("a", q, v), 30.0 * robot.mass_matrix(q) @ v))
            True
        """
        torque = self.damping[name] @ v
        rate = getattr(self, "inertia_damping", {}).get(name, 0.0)
        return torque + rate * (self.graph.robots[name].mass_matrix(q) @ v) if rate else torque

    def lyapunov(self, states: Mapping[str, RobotState], time: float) -> float | None:
        """The Lyapunov function of the law's theorem, if the law has one to record."""
        return None


def _per_robot(graph: FormationGraph, value, name: str, convert) -> dict:
    """Apply ``convert(value, robot, label)`` for every robot; ``value`` may be a mapping by name."""
    if isinstance(value, Mapping):
        missing = [r for r in graph.robot_names if r not in value]
        unknown = [r for r in value if r not in graph.robots]
        if unknown or missing:
            raise GainError(
                f"{name}: per-robot values must name every robot exactly once; unknown: "
                f"{list_choices(unknown) or 'none'}; missing: {list_choices(missing) or 'none'}"
            )
        return {r: convert(value[r], graph.robots[r], f"{name} of robot {r!r}") for r in graph.robot_names}
    return {r: convert(value, graph.robots[r], f"{name} of robot {r!r}") for r in graph.robot_names}


def per_robot_gains(graph: FormationGraph, value, name: str) -> dict[str, np.ndarray]:
    """A gain for all robots, or a mapping by robot name, as (n_i, n_i) SPD matrices.

    >>> from formation.paper import section6_graph
    >>> gains = per_robot_gains(section6_graph(), {"1": 2.0, "2": 3.0, "3": 3.0, "4": 3.0, "5": 3.0}, "damping")
    >>> gains["1"]
    array([[2., 0.],
           [0., 2.]])
    """
    return _per_robot(graph, value, name, lambda v, robot, label: gain_matrix(v, robot.n, label))


def damping_laws(graph: FormationGraph, damping, inertia_damping) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Each robot's damping ``B_i(q) = B_i + γ_i H_i(q)``: the constant ``B_i`` (n_i, n_i) and ``γ_i`` (1/s).

    ``inertia_damping`` is ``γ_i ≥ 0``, for all robots or a mapping by name (robots not named: 0);
    ``None``: 0 for every robot, the paper's constant ``B_i``. Where ``γ_i > 0`` the constant part
    may be left out of ``damping`` (a mapping without that robot, or ``damping=None``): it is then 0,
    and ``B_i(q) = γ_i H_i(q)`` damps every mode of the robot at the rate γ_i whatever its
    configuration (``λ(H⁻¹B) = γ_i``; docs/equations.md, the damping along the motion). The proofs
    need only ``B_i(q)`` positive definite, which ``γ_i H_i(q)`` is.

    Examples:
        >>> from formation.graph import FormationGraph
        >>> from formation.paper import PLANAR_2DOF_URDF
        >>> from formation.robot import Robot
        >>> graph = FormationGraph([Robot.from_urdf("a", PLANAR_2DOF_URDF)], [], leader="a")
        >>> constant, rates = damping_laws(graph, None, 30.0)   # B_a(q) = 30 H_a(q), no constant part
        >>> constant["a"].tolist(), rates
        ([[0.0, 0.0], [0.0, 0.0]], {'a': 30.0})
    """
    rates = {name: 0.0 for name in graph.robot_names}
    if inertia_damping is not None:
        if isinstance(inertia_damping, Mapping):
            unknown = [r for r in inertia_damping if r not in graph.robots]
            if unknown:
                raise GainError(f"inertia_damping names unknown robots {list_choices(unknown)}; robots: {list_choices(graph.robot_names)}")
            items = dict(inertia_damping)
        else:
            items = {name: inertia_damping for name in graph.robot_names}
        for name, value in items.items():
            rate = float(value)
            if not (np.isfinite(rate) and rate >= 0.0):
                raise GainError(f"inertia_damping of robot {name!r}: expected a number >= 0 (1/s), got {value!r}")
            rates[name] = rate
    shaped = [name for name, rate in rates.items() if rate > 0.0]
    if damping is None or (isinstance(damping, Mapping) and shaped):
        given = dict(damping or {})
        missing = [r for r in graph.robot_names if r not in given and r not in shaped]
        if missing:
            raise GainError(f"damping B: robots {list_choices(missing)} have neither a damping nor an inertia_damping > 0")
        constant = {}
        for name, robot in graph.robots.items():
            value = given.get(name)
            if value is None or (name in shaped and not np.any(np.asarray(value, dtype=float))):
                constant[name] = np.zeros((robot.n, robot.n))  # (a controller's own damping, handed on, has these zeros)
            else:
                constant[name] = gain_matrix(value, robot.n, f"damping B of robot {name!r}")
        return constant, rates
    return per_robot_gains(graph, damping, "damping B"), rates


def per_robot_scalars(graph: FormationGraph, value, name: str) -> dict[str, float]:
    """A positive scalar for all robots, or a mapping by robot name.

    >>> from formation.paper import section6_graph
    >>> per_robot_scalars(section6_graph(), 5.0, "beta")["4"]
    5.0
    """
    return _per_robot(graph, value, name, lambda v, robot, label: positive_scalar(v, label))
