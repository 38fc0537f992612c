"""`FormationGraph`: the robots, the constraint edges between them, and the leader.

Each edge ``e = (i, j)`` carries one constraint ``f_e(q_i, q_j)`` and one gain
``K_e``, used by both ends (the proofs of Theorems 1-2 need ``K_ij = K_ji``).
Robot ``i`` sees its edges through :meth:`FormationGraph.incident`, which says
on which side of each edge it sits so that it can take ``∂f_e/∂q_i``.

Regulation works on any connected graph; reference propagation (tracking)
needs a tree rooted at the leader, for which the graph gives each robot's
parent, children and a top-down order.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike

from .constraints import Constraint
from .errors import (
    ConstraintDimensionError,
    DisconnectedGraphError,
    DuplicateEdgeError,
    FormationError,
    NotATreeError,
    UnknownRobotError,
    list_choices,
)
from .gains import gain_matrix
from .robot import Robot


@dataclass(frozen=True, eq=False)
class Edge:
    """One formation constraint between robots ``i`` and ``j``.

    Attributes:
        i: name of the first robot (the constraint's ``q_i``).
        j: name of the second robot (the constraint's ``q_j``).
        constraint: the residual ``f_ij(q_i, q_j)``.
        gain: ``K_ij = K_ji``, a positive scalar, one value per residual row,
            or an SPD matrix; stored as an (m, m) matrix once in a graph.

    >>> from formation.constraints import JointSynchronization
    >>> edge = Edge("1", "2", JointSynchronization(), gain=20.0)
    >>> edge.name, edge.constraint.kind
    ('1-2', 'joint_sync')
    """

    i: str
    j: str
    constraint: Constraint
    gain: ArrayLike = 1.0

    @property
    def name(self) -> str:
        """``"i-j"``, the edge's name in results and files."""
        return f"{self.i}-{self.j}"


@dataclass(frozen=True)
class Incidence:
    """How one robot sees one of its edges.

    Attributes:
        edge: index of the edge in :attr:`FormationGraph.edges`.
        side: 0 if the robot is the edge's ``i`` (it uses ``J_ij``), 1 if it is ``j``.
        other: the neighbour at the other end.

    >>> from formation.paper import section6_graph
    >>> section6_graph().parent_incidence("4")  # robot 4's edge to its parent 2
    Incidence(edge=2, side=1, other='2')
    """

    edge: int
    side: int
    other: str


@dataclass
class _Tree:
    parent: dict[str, str | None] = field(default_factory=dict)
    parent_incidence: dict[str, Incidence] = field(default_factory=dict)
    children: dict[str, tuple[str, ...]] = field(default_factory=dict)
    order: tuple[str, ...] = ()


class FormationGraph:
    """Robots, constraint edges and the leader of a formation.

    Args:
        robots: the robots, each with a unique name.
        edges: the constraint edges; each pair of robots at most once.
        leader: the name of the group leader ``L``.

    Raises:
        UnknownRobotError: an edge or the leader names a robot that is not given.
        DuplicateEdgeError: a pair of robots is joined twice, or a robot to itself.
        ConstraintDimensionError: a constraint does not fit its two robots.
        GainError: an edge gain is not SPD of the constraint's dimension.
        DisconnectedGraphError: some robot is not connected to the leader.

    >>> from formation.constraints import JointSynchronization
    >>> from formation.paper import planar_arms
    >>> arms = planar_arms(3)
    >>> graph = FormationGraph(arms, [Edge("1", "2", JointSynchronization()), Edge("1", "3", JointSynchronization())], leader="1")
    >>> graph.neighbours("1"), graph.parent("3") == "1"
    (('2', '3'), True)
    """

    def __init__(self, robots: Sequence[Robot], edges: Sequence[Edge], leader: str) -> None:
        self.robots: dict[str, Robot] = {}
        for robot in robots:
            if robot.name in self.robots:
                raise FormationError(f"two robots are named {robot.name!r}; names must be unique")
            self.robots[robot.name] = robot
        self.robot_names: tuple[str, ...] = tuple(self.robots)
        self.leader = self._known(leader, "the leader")

        normalised: list[Edge] = []
        seen: dict[frozenset[str], str] = {}
        for index, edge in enumerate(edges):
            try:
                normalised.append(self._checked_edge(index, edge, normalised, seen))
            except FormationError as error:
                error.edge_index = index  # the item at fault, for callers that map it (scenario files)
                raise
        self.edges: tuple[Edge, ...] = tuple(normalised)

        incident: dict[str, list[Incidence]] = {name: [] for name in self.robot_names}
        for index, edge in enumerate(self.edges):
            incident[edge.i].append(Incidence(index, 0, edge.j))
            incident[edge.j].append(Incidence(index, 1, edge.i))
        self._incident = {name: tuple(items) for name, items in incident.items()}

        self._tree = self._breadth_first()
        unreachable = [name for name in self.robot_names if name not in self._tree.parent]
        if unreachable:
            raise DisconnectedGraphError(
                f"robots {list_choices(unreachable)} are not connected to the leader "
                f"{self.leader!r} by any chain of edges"
            )
        self.is_tree = len(self.edges) == len(self.robot_names) - 1

    def _checked_edge(self, index: int, edge: Edge, normalised: list[Edge], seen: dict[frozenset[str], str]) -> Edge:
        """``edge`` with its gain normalised, after the checks of one edge (``seen``: pairs so far)."""
        where = f"edge {index} ({edge.i!r}, {edge.j!r})"
        robot_i = self.robots[self._known(edge.i, where)]
        robot_j = self.robots[self._known(edge.j, where)]
        if edge.i == edge.j:
            raise DuplicateEdgeError(f"{where} joins robot {edge.i!r} to itself")
        pair = frozenset((edge.i, edge.j))
        if pair in seen:
            raise DuplicateEdgeError(f"{where} joins the same robots as edge {seen[pair]}; one edge per pair")
        seen[pair] = f"{len(normalised)} ({edge.i!r}, {edge.j!r})"
        if not isinstance(edge.constraint, Constraint):
            raise ConstraintDimensionError(
                f"{where}: constraint must be a formation.constraints.Constraint, "
                f"got {type(edge.constraint).__name__}"
            )
        edge.constraint.check(robot_i, robot_j)
        m = edge.constraint.dimension(robot_i, robot_j)
        return replace(edge, gain=gain_matrix(edge.gain, m, f"{where} gain"))

    def _known(self, name: str, where: str) -> str:
        if name not in self.robots:
            raise UnknownRobotError(
                f"{where} names robot {name!r}, which is not in the formation; robots: "
                f"{list_choices(self.robot_names)}"
            )
        return name

    def _breadth_first(self) -> _Tree:
        tree = _Tree(parent={self.leader: None})
        order = [self.leader]
        queue = deque([self.leader])
        while queue:
            name = queue.popleft()
            for incidence in self._incident[name]:
                if incidence.other not in tree.parent:
                    tree.parent[incidence.other] = name
                    side = 1 - incidence.side  # the child's side of the same edge
                    tree.parent_incidence[incidence.other] = Incidence(incidence.edge, side, name)
                    order.append(incidence.other)
                    queue.append(incidence.other)
        tree.order = tuple(order)
        children: dict[str, list[str]] = {name: [] for name in self.robot_names}
        for name in order[1:]:  # breadth-first, so each list is in top-down order
            children[tree.parent[name]].append(name)
        tree.children = {name: tuple(kids) for name, kids in children.items()}
        return tree

    # -- any graph --------------------------------------------------------------------

    def incident(self, name: str) -> tuple[Incidence, ...]:
        """The edges at robot ``name``, as seen from it."""
        return self._incident[self._known(name, "incident()")]

    def neighbours(self, name: str) -> tuple[str, ...]:
        """``Neig(i)``: the robots that share an edge with ``name``."""
        return tuple(inc.other for inc in self.incident(name))

    def edge_robots(self, index: int) -> tuple[Robot, Robot]:
        edge = self.edges[index]
        return self.robots[edge.i], self.robots[edge.j]

    # -- trees (reference propagation) ------------------------------------------------

    def require_tree(self, purpose: str = "reference propagation") -> None:
        """Raise :class:`NotATreeError` unless the graph is a tree rooted at the leader."""
        if self.is_tree:
            return
        tree_edges = {inc.edge for inc in self._tree.parent_incidence.values()}
        extra = [self.edges[k].name for k in range(len(self.edges)) if k not in tree_edges]
        raise NotATreeError(
            f"{purpose} needs a tree: {len(self.robot_names)} robots need exactly "
            f"{len(self.robot_names) - 1} edges, got {len(self.edges)}; edges "
            f"{list_choices(extra)} close a cycle"
        )

    def parent(self, name: str) -> str | None:
        """``l(i)``, the robot's parent in the tree (``None`` for the leader)."""
        self.require_tree()
        return self._tree.parent[self._known(name, "parent()")]

    def parent_incidence(self, name: str) -> Incidence:
        """The edge to the robot's parent, seen from the robot."""
        self.require_tree()
        if name == self.leader:
            raise FormationError(f"the leader {name!r} has no parent")
        return self._tree.parent_incidence[self._known(name, "parent_incidence()")]

    def children(self, name: str) -> tuple[str, ...]:
        self.require_tree()
        return self._tree.children[self._known(name, "children()")]

    @property
    def order(self) -> tuple[str, ...]:
        """Robots in top-down (breadth-first) order from the leader: parents before children."""
        return self._tree.order

    @property
    def depth_first_order(self) -> tuple[str, ...]:
        """Robots in depth-first preorder from the leader: parents before children, each subtree contiguous.

        Over the breadth-first spanning tree (the tree itself when the graph is one), children in
        ``order``. The compiled loop lays its robots out so: a thread's consecutive share of them
        is then whole subtrees but for a few robots, and few edges join two threads' shares.
        """
        out, stack = [], [self.leader]
        while stack:
            name = stack.pop()
            out.append(name)
            stack.extend(reversed(self._tree.children[name]))
        return tuple(out)

    def ancestors(self, name: str) -> tuple[str, ...]:
        """The robot's ancestors, its parent first and the leader last."""
        chain = []
        current = self.parent(name)
        while current is not None:
            chain.append(current)
            current = self._tree.parent[current]
        return tuple(chain)

    def residual_unit(self, index: int) -> str:
        """The unit of edge ``index``'s residual: its constraint's, but m and rad for a joint
        synchronisation of robots on a root (its rows are the roots' pose difference, then joints)."""
        edge = self.edges[index]
        if edge.constraint.kind == "joint_sync" and self.robots[edge.i].root is not None:
            return "m, rad"
        return edge.constraint.unit

    def edge_gain(self, index: int) -> np.ndarray:
        """``K_e`` of edge ``index``, shape (m, m)."""
        return np.asarray(self.edges[index].gain)

    def __repr__(self) -> str:
        return (
            f"FormationGraph(robots={list(self.robot_names)}, "
            f"edges={[e.name for e in self.edges]}, leader={self.leader!r})"
        )
