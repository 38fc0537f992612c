"""Formation regulation with virtual-force feedback (Section III, eqs. 11, 13, 16).

Leader (eq. 11):    u_L = G_L − B_L q̇_L − D_Lᵀ A_L Δq_L − K_L J_Lᵀ Δf_L,   Δq_L = q_L ⊖ q_Ld
Follower (eq. 13):  u_i = G_i − B_i q̇_i − K_i J_iᵀ Δf_i

``K_i J_iᵀ Δf_i`` is read as ``Σ_{j ∈ Neig(i)} J_ijᵀ K_ij Δf_ij`` (docs/equations.md).
``Δq_L = Robot.difference(q_Ld, q_L)``: ``q_L − q_Ld`` for a fixed-base arm (the
shortest angle on continuous joints, like their joint-synchronisation
residuals), ``pin.difference`` on a root, whose goal is then a pose.
``D_L = ∂Δq_L/∂q_L`` (``Robot.difference_jacobians``) is the identity for an arm;
on a root it is ``Jlog`` of the pose error, and ``D_Lᵀ A_L Δq_L`` is the exact
gradient of the leader's term of V, so V̇ = −Σ q̇ᵀ B q̇ still holds.

Theorem 1: on any connected graph, Δq_L → 0, q̇_i → 0 and Δf → 0, with the
Lyapunov function (eq. 16, each edge counted once)

    V = ½ Δq_Lᵀ A_L Δq_L + ½ Σ_i q̇_iᵀ H_i q̇_i + ½ Σ_e Δf_eᵀ K_e Δf_e,   V̇ = −Σ_i q̇_iᵀ B_i q̇_i.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike

from ..gains import gain_matrix
from ..graph import FormationGraph
from ..reference import ConstantReference, LeaderReference
from .base import ControlOutput, FormationController, LocalView, RobotState, damping_laws


def virtual_force_feedback(view: LocalView) -> np.ndarray:
    """``K_i J_iᵀ Δf_i = Σ_j J_ijᵀ K_ij Δf_ij`` (eqs. 8-9), shape (n_i,), N·m.

    >>> from formation.control.base import local_view
    >>> from formation.paper import at_rest, section6_graph
    >>> graph = section6_graph(edge_gain=20.0)
    >>> virtual_force_feedback(local_view(graph, "2", at_rest(graph, {"2": [0.1, 0.0]}), 0.0))  # K J_21ᵀ Δf: 20 · 0.1 · 3 edges
    array([6., 0.])
    """
    feedback = np.zeros(view.robot.n)
    for link in view.links:
        residual, jacobian = view.edge_residual(link)
        feedback += jacobian.T @ (link.gain @ residual)
    return feedback


class FormationRegulation(FormationController):
    """PD plus virtual-force feedback towards a constant leader goal (eqs. 11, 13).

    Args:
        graph: any connected formation graph.
        goal: the leader's desired configuration ``q_Ld`` (nq,), or a :class:`ConstantReference`.
        damping: ``B_i`` (N·m·s/rad): a scalar, per-joint values or a matrix, for
            every robot or as a mapping by robot name.
        leader_stiffness: ``A_L`` (N·m/rad) of the leader.
        inertia_damping: ``γ_i`` (1/s): the damping is ``B_i + γ_i H_i(q)``, re-evaluated at every
            sample (:func:`~formation.control.base.damping_laws`).

    >>> from formation import SimulationSettings, simulate
    >>> from formation.paper import section6_graph
    >>> controller = FormationRegulation(section6_graph(), [0.5, -0.3], damping=3.0, leader_stiffness=20.0)
    >>> result = simulate(controller, SimulationSettings(duration=1.0, control_period=1e-3))
    >>> result.completed, bool(result.lyapunov[-1] <= result.lyapunov[0])  # V never increases (Theorem 1)
    (True, True)
    """

    def __init__(
        self,
        graph: FormationGraph,
        goal: ArrayLike | LeaderReference,
        *,
        damping: ArrayLike | Mapping[str, ArrayLike] | None,
        leader_stiffness: ArrayLike,
        inertia_damping: float | Mapping[str, float] | None = None,
    ) -> None:
        if isinstance(goal, LeaderReference):
            reference = goal
        else:
            reference = ConstantReference(goal, velocity_size=graph.robots[graph.leader].n)
        super().__init__(graph, reference)
        self.damping, self.inertia_damping = damping_laws(graph, damping, inertia_damping)
        leader = graph.robots[graph.leader]
        self.leader_stiffness = gain_matrix(leader_stiffness, leader.n, "leader stiffness A_L")

    def control(self, view: LocalView) -> ControlOutput:
        q, v = view.state.q, view.state.v
        torque = (
            view.robot.gravity_torque(q)
            - self.damping[view.name] @ v
            - virtual_force_feedback(view)
        )
        rate = self.inertia_damping[view.name]
        if rate:  # B(q) = B + γ H(q)
            torque -= rate * (view.robot.mass_matrix(q) @ v)
        if view.reference is not None:  # the leader, eq. 11
            robot = view.robot
            error = robot.difference(view.reference.position, q)
            if robot.root is None:
                torque -= self.leader_stiffness @ error
            else:  # the gradient of ½ Δqᵀ A Δq in tangent coordinates
                torque -= robot.difference_jacobians(view.reference.position, q)[1].T @ (self.leader_stiffness @ error)
        return ControlOutput(torque)

    def lyapunov(self, states: Mapping[str, RobotState], time: float) -> float:
        """V of eq. 16 (J), each edge counted once."""
        graph = self.graph
        leader = graph.robots[graph.leader]
        leader_error = leader.difference(self.reference.sample(time).position, states[graph.leader].q)
        value = 0.5 * leader_error @ self.leader_stiffness @ leader_error
        for name, robot in graph.robots.items():
            v = states[name].v
            value += 0.5 * v @ robot.mass_matrix(states[name].q) @ v
        for index, edge in enumerate(graph.edges):
            robot_i, robot_j = graph.edge_robots(index)
            residual = edge.constraint.residual(robot_i, states[edge.i].q, robot_j, states[edge.j].q)
            value += 0.5 * residual @ graph.edge_gain(index) @ residual
        return float(value)
