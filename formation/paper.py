"""The paper's Section VI setup, built in code: five 2-DOF planar arms in the tree of Fig. 1.

Robot 1 leads, with children 2 and 3; robot 2 has children 4 and 5. Every edge
is the synchronisation ``q_i − q_j = 0`` (eq. 47); the leader follows eq. 48.
The arms stand in a row along the world's y axis, 0.5 m apart, each moving in
its own vertical x-z plane.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .constraints import JointSynchronization
from .graph import Edge, FormationGraph
from .robot import Robot, placement
from .shipped import ROBOTS_DIR

PLANAR_2DOF_URDF = ROBOTS_DIR / "planar_2dof.urdf"

#: The tree of Fig. 1 as (parent, child) pairs.
SECTION6_TREE = (("1", "2"), ("1", "3"), ("2", "4"), ("2", "5"))

#: Gains used for Section VI (the paper gives none): B, λ, β, ε, K.
SECTION6_GAINS: Mapping[str, float] = {
    # B_i, N·m·s/rad. Sampling with a zero-order hold is stable while roughly
    # B·Δt < 2 λ_min(H); λ_min(H) = 0.011 kg·m² (arm stretched), so B = 4 keeps
    # a margin of 1.4 even at Δt = 4 ms, the largest period the tests use.
    "damping": 4.0,
    "lam": 20.0,  # λ_L, 1/s: the leader's position error decays as e^(−λ t) once s = 0
    "beta": 5.0,  # β_i, 1/s per unit of J_iᵀ Δf_i, eqs. 29/33
    "epsilon": 10.0,  # ε_i, 1/s, eq. 32/46
    "edge_gain": 20.0,  # K_ij, N·m/rad
}


def planar_arms(count: int = 5, spacing: float = 0.5, *, load_visuals: bool = False) -> list[Robot]:
    """``count`` copies of ``robots/planar_2dof.urdf`` named "1".."count", ``spacing`` m apart along y.

    Examples
    --------
    >>> from formation.paper import planar_arms
    >>> arms = planar_arms(3)
    >>> [arm.name for arm in arms], arms[0].n  # names, joints per arm
    (['1', '2', '3'], 2)
    """
    return [
        Robot.from_urdf(
            str(k + 1),
            PLANAR_2DOF_URDF,
            placement(xyz=(0.0, spacing * k, 0.0)),
            load_visuals=load_visuals,
        )
        for k in range(count)
    ]


def section6_graph(edge_gain: float = SECTION6_GAINS["edge_gain"], *, load_visuals: bool = False) -> FormationGraph:
    """The five arms of Section VI joined by synchronisation constraints in the tree of Fig. 1.

    Parameters
    ----------
    edge_gain : float
        ``K_ij`` of every edge, N·m/rad.
    load_visuals : bool
        Also load the URDF's visual geometry (for a viewer).

    Examples
    --------
    >>> from formation.paper import section6_graph
    >>> graph = section6_graph()
    >>> graph.leader, graph.robot_names
    ('1', ('1', '2', '3', '4', '5'))
    >>> [(edge.i, edge.j) for edge in graph.edges]  # the tree of Fig. 1
    [('1', '2'), ('1', '3'), ('2', '4'), ('2', '5')]
    """
    edges = [Edge(parent, child, JointSynchronization(), edge_gain) for parent, child in SECTION6_TREE]
    return FormationGraph(planar_arms(5, load_visuals=load_visuals), edges, leader="1")


def at_rest(graph: FormationGraph, q: Mapping[str, np.ndarray] | None = None):
    """Initial states: the given positions (default 0), all velocities 0.

    Examples
    --------
    >>> import numpy as np
    >>> from formation.paper import at_rest, section6_graph
    >>> start = at_rest(section6_graph(), {"2": np.array([0.1, -0.2])})
    >>> start["2"].q, start["2"].v, start["1"].q
    (array([ 0.1, -0.2]), array([0., 0.]), array([0., 0.]))
    """
    from .simulation import initial_states

    return initial_states(graph, q)


def section6_controller(propagation: str = "delayed", *, load_visuals: bool = False):
    """The Section VI controller with :data:`SECTION6_GAINS` on :func:`section6_graph`, tracking eq. 48.

    Parameters
    ----------
    propagation : {"delayed", "instant"}
        ``"delayed"``: eq. 46 (:class:`~formation.control.DelayedFormationTracking`,
        the paper's Section VI); ``"instant"``: eqs. 28-35
        (:class:`~formation.control.FormationTracking`).
    load_visuals : bool
        Also load the arms' visual geometry (for a viewer).

    Raises
    ------
    FormationError
        ``propagation`` is neither; the message lists both.

    Examples
    --------
    >>> from formation import SimulationSettings, simulate
    >>> from formation.paper import section6_controller
    >>> controller = section6_controller()
    >>> type(controller).__name__, controller.graph.leader
    ('DelayedFormationTracking', '1')
    >>> result = simulate(controller, SimulationSettings(duration=2.0, control_period=1e-3))
    >>> result.completed, result.max_formation_error(last_seconds=1.0) < 1e-2  # rad
    (True, True)
    """
    from .control import DelayedFormationTracking, FormationTracking
    from .errors import FormationError, list_choices
    from .reference import SinusoidReference

    laws = {"delayed": DelayedFormationTracking, "instant": FormationTracking}
    if propagation not in laws:
        raise FormationError(f"unknown propagation {propagation!r}; valid: {list_choices(laws)}")
    gains = SECTION6_GAINS
    return laws[propagation](
        section6_graph(gains["edge_gain"], load_visuals=load_visuals),
        SinusoidReference.paper(),
        damping=gains["damping"],
        lam=gains["lam"],
        beta=gains["beta"],
        epsilon=gains["epsilon"],
    )
