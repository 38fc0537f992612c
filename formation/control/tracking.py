"""Formation tracking with reference propagation down a tree (Section IV, eqs. 28-35).

Leader:
    q̇_Lp = q̇_Ld − λ Δq_L                                         (28)
    q̇_Lr = q̇_Lp − β_L J_Lᵀ Δf_L                                  (29)
    s_L  = q̇_L − q̇_Lr                                            (30)
    u_L  = G_L + H_L q̈_Lr + C_L q̇_Lr − B_L s_L − K_L J_Lᵀ Δf_L     (30, second)

Follower i with parent l = l(i):
    q̇_ip = −J_il⁺ J_li (q̇_lp + ε_i J_liᵀ Δf_il)                  (32, bracketed as 46)
    q̇_ir = q̇_ip − β_i J_iᵀ Δf_i                                  (33)
    s_i  = q̇_i − q̇_ir                                            (34)
    u_i  = G_i + H_i q̈_ir + C_i q̇_ir − B_i s_i − K_i J_iᵀ Δf_i     (35)

``J_iᵀ Δf_i = Σ_j J_ijᵀ Δf_ij`` and ``K_i J_iᵀ Δf_i = Σ_j J_ijᵀ K_ij Δf_ij``.

The nominal acceleration q̈_r is the exact time derivative of q̇_r along the
measured motion (no finite difference): with ``ḟ = J_ij q̇_i + J_ji q̇_j``,

    d/dt (J_iᵀ Δf_i) = Σ_j (J̇_ijᵀ Δf_ij + J_ijᵀ ḟ_ij)
    q̈_Lp = q̈_Ld − λ (q̇_L − q̇_Ld)
    q̈_ip = −Ṗ w − P ẇ,   P = J_il⁺ J_li,   w = q̇_lp + ε_i J_liᵀ Δf_il,
           Ṗ = (d/dt J_il⁺) J_li + J_il⁺ J̇_li,   ẇ = q̈_lp + ε_i (J̇_liᵀ Δf_il + J_liᵀ ḟ_il)

where ``q̈_lp`` is the parent's propagated acceleration, sent with ``q̇_lp`` in
its :class:`ReferenceMessage`. The follower evaluates its parent's Jacobian
``J_li`` and its rate from the parent's model and measured state, which it has
as a neighbour: everything stays one hop.

Redundant followers (more joints than their parent constraint has rows) may add
a damped posture task in the null space of J_il (``posture_gain``), an addition
to the paper documented in :meth:`FormationTracking._posture`.

Theorem 2 (asymptotic tracking) holds for this law with instant propagation;
its proof needs J_il of full row rank and, for the β and ε terms to be
dissipative, one scalar gain shared by every edge (K_ij = k I; per-edge or matrix
gains are accepted but outside the proof: docs/equations.md, eq. 42).
The derivation and the choices made where the paper is open: docs/equations.md.

Continuous joints: the leader's ``Δq_L`` and the posture error are the shortest
angle on them (wrapped to (−π, π], ``Robot.difference``), like their
joint-synchronisation residuals; their derivatives are unchanged (the wrap is
locally the identity).

Robots on a root (planar, free flyer): every velocity is a tangent velocity
(the root's body twist first) and ``Δq_L = q_L ⊖ q_Ld`` (``Robot.difference``).
The leader's desired velocity ``q̇_Ld`` is a body twist at ``q_Ld``; seen from
``q_L`` it is ``w = T q̇_Ld`` with ``T = Ad(q_L⁻¹ q_Ld)`` on the root
(``Robot.space.transport``), so eq. 28 reads ``q̇_Lp = w − λ Δq_L``, which makes
``d/dt Δq_L = −λ Δq_L`` exactly when ``q̇_L = q̇_Lp`` (``Δq̇_L = D (q̇_L − w)``,
``D = ∂Δq_L/∂q_L``, ``D Δq_L = Δq_L``), and
``q̈_Lp = T q̈_Ld − ad(q̇_L) w − λ D (q̇_L − w)``. The posture task acts on the
joints only: a root has no posture to return to.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..errors import GainError, SingularityWarning, list_choices
from ..gains import gain_matrix
from ..graph import FormationGraph
from ..linalg import damped_pseudo_inverse, damped_pseudo_inverse_rate, singularity_robust_damping
from ..reference import LeaderReference
from .base import (
    ControlOutput,
    FormationController,
    LocalView,
    ReferenceMessage,
    damping_laws,
    per_robot_scalars,
)


#: μ_s of a scenario's pseudo-inverse (unit of J): at a singularity of J_il the damping grows by
#: this much, equal to the warning's threshold ε = 0.01 (so |J_il⁺| stays below 1/(2μ_s) = 50 there).
SINGULARITY_DAMPING = 1e-2


@dataclass(frozen=True)
class NominalReference:
    """Robot i's nominal reference at one sample.

    Attributes:
        velocity: ``q̇_ir`` (n_i,), rad/s.
        acceleration: ``q̈_ir = d/dt q̇_ir`` (n_i,), rad/s².
        virtual_force_feedback: ``K_i J_iᵀ Δf_i`` (n_i,), N·m.
        message: ``(q̇_ip, q̈_ip)`` for the children.

    >>> from formation.control.base import local_view
    >>> from formation.paper import at_rest, section6_controller
    >>> controller = section6_controller("instant")
    >>> graph = controller.graph
    >>> nominal = controller.nominal_reference(local_view(graph, "1", at_rest(graph), 0.0,
    ...                                                    reference=controller.reference.sample(0.0)))
    >>> nominal.velocity.shape, nominal.message.propagated_velocity.shape  # the leader's, and what it sends
    ((2,), (2,))
    """

    velocity: np.ndarray
    acceleration: np.ndarray
    virtual_force_feedback: np.ndarray
    message: ReferenceMessage


class FormationTracking(FormationController):
    """Tracking with instant reference propagation (eqs. 28-35) on a tree.

    Args:
        graph: a tree rooted at the leader.
        reference: the leader's desired trajectory.
        damping: ``B_i`` (N·m·s/rad), for all robots or a mapping by name.
        inertia_damping: ``γ_i`` (1/s): the damping is ``B_i + γ_i H_i(q)``, re-evaluated at every
            sample, for all robots or a mapping by name (:func:`~formation.control.base.damping_laws`).
        lam: ``λ_L`` (1/s), the leader's position-error rate in eq. 28.
        beta: ``β_i`` (rad/s per unit of ``J_iᵀ Δf_i``) of eqs. 29/33, for all or per robot.
        epsilon: ``ε_i`` of eq. 32/46, for all or per follower.
        pinv_damping: μ of the damped pseudo-inverse ``J_il⁺`` (0: exact inverse,
            which needs J_il of full row rank).
        posture_gain: ``k_n`` (1/s) of the null-space posture task of redundant
            followers (an addition to the paper, see :meth:`_posture`); 0 turns it off.
        postures: per-robot posture (a configuration, nq entries) for that task; default every joint at 0
            (a root's part is not used).
        singularity_threshold: ε: warn (:class:`SingularityWarning`) once per robot when the
            smallest singular value of J_il falls below this, and grow the pseudo-inverse's
            damping below it (:func:`~formation.linalg.singularity_robust_damping`).
        singularity_damping: μ_s, the damping added at a singularity of J_il
            (``μ² = μ₀² + μ_s² (1 − σ_min²/ε²)²`` below ε); 0 keeps μ = ``pinv_damping`` everywhere.

    Raises:
        NotATreeError: the graph has a cycle.
        GainError: a gain is not positive (definite), or per-robot gains miss a robot.

    >>> from formation import SimulationSettings, simulate
    >>> from formation.paper import SECTION6_GAINS as g, section6_graph
    >>> from formation.reference import SinusoidReference
    >>> controller = FormationTracking(section6_graph(), SinusoidReference.paper(), damping=g["damping"],
    ...                                lam=g["lam"], beta=g["beta"], epsilon=g["epsilon"])
    >>> result = simulate(controller, SimulationSettings(duration=1.0, control_period=1e-3))
    >>> result.completed, controller.message_delay
    (True, 0)
    """

    propagates_reference = True
    message_delay = 0

    def __init__(
        self,
        graph: FormationGraph,
        reference: LeaderReference,
        *,
        damping: ArrayLike | Mapping[str, ArrayLike] | None,
        lam: float,
        beta: float | Mapping[str, float],
        epsilon: float | Mapping[str, float],
        pinv_damping: float = 0.0,
        posture_gain: float = 0.0,
        postures: Mapping[str, ArrayLike] | None = None,
        singularity_threshold: float = 1e-2,
        inertia_damping: float | Mapping[str, float] | None = None,
        singularity_damping: float = 0.0,
    ) -> None:
        graph.require_tree("formation tracking with reference propagation")
        super().__init__(graph, reference)
        self.damping, self.inertia_damping = damping_laws(graph, damping, inertia_damping)
        leader = graph.robots[graph.leader]
        self.lam = gain_matrix(lam, leader.n, "lambda (leader convergence rate)")
        self.beta = per_robot_scalars(graph, beta, "beta")
        if isinstance(epsilon, Mapping):
            epsilon = {graph.leader: 1.0, **epsilon}  # the leader has no ε
        self.epsilon = per_robot_scalars(graph, epsilon, "epsilon")
        if pinv_damping < 0.0 or not np.isfinite(pinv_damping):
            raise GainError(f"pinv_damping must be >= 0, got {pinv_damping!r}")
        self.pinv_damping = float(pinv_damping)
        if posture_gain < 0.0 or not np.isfinite(posture_gain):
            raise GainError(f"posture_gain must be >= 0 (1/s), got {posture_gain!r}")
        self.posture_gain = float(posture_gain)
        self.postures = {}
        for name, robot in graph.robots.items():
            value = (postures or {}).get(name)
            posture = (np.zeros(robot.n) if robot.root is None else robot.neutral()) if value is None else np.asarray(value, dtype=float)
            if posture.shape != (robot.nq,):
                raise GainError(f"posture of robot {name!r} must have {robot.nq} entries, got shape {posture.shape}")
            self.postures[name] = posture
        unknown = [name for name in (postures or {}) if name not in graph.robots]
        if unknown:
            raise GainError(f"postures name unknown robots {list_choices(unknown)}; robots: {list_choices(graph.robot_names)}")
        self.singularity_threshold = float(singularity_threshold)
        if not (np.isfinite(singularity_damping) and singularity_damping >= 0.0):
            raise GainError(f"singularity_damping must be >= 0 (unit of J), got {singularity_damping!r}")
        self.singularity_damping = float(singularity_damping)
        self._warned_singular: set[str] = set()

    def nominal_reference(self, view: LocalView) -> NominalReference:
        """``q̇_ir`` (eqs. 29, 33), its exact derivative ``q̈_ir`` and the message for the children."""
        robot, q, v = view.robot, view.state.q, view.state.v

        # Virtual-force terms over all neighbours, and their time derivative.
        direction = np.zeros(robot.n)  # J_iᵀ Δf_i
        direction_rate = np.zeros(robot.n)  # d/dt J_iᵀ Δf_i
        feedback = np.zeros(robot.n)  # K_i J_iᵀ Δf_i
        parent_terms = None
        for link in view.links:
            terms = view.edge_terms(link)
            direction += terms.own_jacobian.T @ terms.residual
            direction_rate += terms.own_jacobian_rate.T @ terms.residual + terms.own_jacobian.T @ terms.rate
            feedback += terms.own_jacobian.T @ (link.gain @ terms.residual)
            if link is view.parent:
                parent_terms = terms

        if view.reference is not None:  # the leader, eq. 28
            ref = view.reference
            if robot.root is None:
                velocity_p = ref.velocity - self.lam @ robot.difference(ref.position, q)
                acceleration_p = ref.acceleration - self.lam @ (v - ref.velocity)
            else:
                velocity_p, acceleration_p = self._leader_on_group(robot, ref, q, v)
        else:  # a follower, eq. 32 bracketed as eq. 46
            if view.message is None or parent_terms is None:
                raise RuntimeError(
                    f"robot {view.name!r} needs its parent's reference message; the simulator must "
                    "evaluate robots in the graph's top-down order"
                )
            mu, mu2_rate = singularity_robust_damping(  # μ grows near a singularity of J_il
                parent_terms.own_jacobian, parent_terms.own_jacobian_rate, self.pinv_damping,
                self.singularity_threshold, self.singularity_damping,
            )
            pinv = damped_pseudo_inverse(parent_terms.own_jacobian, mu)
            pinv_rate = damped_pseudo_inverse_rate(
                parent_terms.own_jacobian, parent_terms.own_jacobian_rate, mu, mu2_rate
            )
            velocity_p, acceleration_p = self._propagate(view, parent_terms, pinv, pinv_rate)

        beta = self.beta[view.name]
        velocity_r = velocity_p - beta * direction  # eqs. 29, 33
        acceleration_r = acceleration_p - beta * direction_rate
        if self.posture_gain and parent_terms is not None and robot.n > parent_terms.residual.shape[0]:
            posture_velocity, posture_acceleration = self._posture(view, parent_terms, pinv, pinv_rate)
            velocity_r = velocity_r + posture_velocity
            acceleration_r = acceleration_r + posture_acceleration
        return NominalReference(
            velocity=velocity_r,
            acceleration=acceleration_r,
            virtual_force_feedback=feedback,
            message=ReferenceMessage(velocity_p, acceleration_p),
        )

    def control(self, view: LocalView) -> ControlOutput:
        robot, q, v = view.robot, view.state.q, view.state.v
        nominal = self.nominal_reference(view)
        s = v - nominal.velocity  # eqs. 30, 34
        acceleration = nominal.acceleration
        rate = self.inertia_damping[view.name]
        if rate:  # B(q) = B + γ H(q): H q̈_r − γ H s = H (q̈_r − γ s)
            acceleration = acceleration - rate * s
        torque = (
            robot.gravity_torque(q)
            + robot.mass_matrix(q) @ acceleration
            + robot.coriolis_matrix(q, v) @ nominal.velocity
            - self.damping[view.name] @ s
            - nominal.virtual_force_feedback
        )  # eqs. 30, 35
        return ControlOutput(torque, nominal.message)

    def _leader_on_group(self, robot, ref, q, v) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 28 and its derivative for a leader on a root: the reference's velocity transported to ``q``."""
        error = robot.difference(ref.position, q)
        jacobian = robot.difference_jacobians(ref.position, q)[1]  # D = ∂Δq_L/∂q_L
        transport = robot.space.transport(ref.position, q)
        w = transport @ ref.velocity
        velocity_p = w - self.lam @ error
        acceleration_p = transport @ ref.acceleration - robot.space.velocity_cross(v, w) - self.lam @ (jacobian @ (v - w))
        return velocity_p, acceleration_p

    def _propagate(self, view: LocalView, terms, pinv, pinv_rate) -> tuple[np.ndarray, np.ndarray]:
        """The propagated velocity ``q̇_ip`` (eq. 32/46) and acceleration ``q̈_ip``.

        ``pinv`` is ``J_il⁺`` and ``pinv_rate`` its time derivative.
        """
        epsilon = self.epsilon[view.name]
        j_parent = terms.other_jacobian
        w = view.message.propagated_velocity + epsilon * j_parent.T @ terms.residual
        w_rate = view.message.propagated_acceleration + epsilon * (
            terms.other_jacobian_rate.T @ terms.residual + j_parent.T @ terms.rate
        )
        projector = pinv @ j_parent
        projector_rate = pinv_rate @ j_parent + pinv @ terms.other_jacobian_rate
        velocity_p = -projector @ w
        acceleration_p = -projector_rate @ w - projector @ w_rate
        if not view.constant_jacobians(view.parent):
            self._check_singularity(view.name, terms.own_jacobian)
        return velocity_p, acceleration_p

    def _posture(self, view: LocalView, terms, pinv, pinv_rate) -> tuple[np.ndarray, np.ndarray]:
        """An addition to the paper for redundant followers: a damped posture task in the null space.

        ``q̇_ir += N z``, ``z = −k_n (q_i − q_posture)``, ``N = I − J_il⁺ J_il``; without it a
        follower with more joints than its parent constraint has rows drifts in its null
        space. ``d/dt (N z) = Ṅ z + N ż`` with ``Ṅ = −(d/dt J_il⁺) J_il − J_il⁺ J̇_il``.
        """
        j_own = terms.own_jacobian
        null = np.eye(j_own.shape[1]) - pinv @ j_own
        null_rate = -(pinv_rate @ j_own + pinv @ terms.own_jacobian_rate)
        robot = view.robot
        z = -self.posture_gain * robot.difference(self.postures[view.name], view.state.q)
        z_rate = -self.posture_gain * view.state.v
        if robot.root is not None:  # no posture for the root: it goes where the formation takes it
            rows = robot.space.root_rows()
            z[rows], z_rate[rows] = 0.0, 0.0
        return null @ z, null_rate @ z + null @ z_rate

    def clear_warnings(self) -> None:
        """Warn again about each robot, as a new controller would (a study's worker runs many points on one)."""
        self._warned_singular.clear()

    def _check_singularity(self, name: str, jacobian: np.ndarray) -> None:
        """Warn once per robot when its parent-edge Jacobian J_il nears a singularity."""
        if name in self._warned_singular:
            return
        m, n = jacobian.shape
        gram = jacobian @ jacobian.T if m <= n else jacobian.T @ jacobian
        sigma_min = float(np.sqrt(max(np.linalg.eigvalsh(gram)[0], 0.0)))
        if sigma_min < self.singularity_threshold:
            warn_singularity(self, name, sigma_min)


def warn_singularity(controller: FormationTracking, name: str, sigma_min: float) -> None:
    """The :class:`SingularityWarning` of robot ``name``, once per robot and controller.

    Both simulation paths (this module's and :mod:`formation.compiled`) warn through
    here, attributed to this module (``warnings.filterwarnings(module=
    "formation.control.tracking")`` catches it whichever path runs).

    >>> import warnings
    >>> from formation.paper import section6_controller
    >>> controller = section6_controller("instant")
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     warn_singularity(controller, "2", 1e-9)
    ...     warn_singularity(controller, "2", 1e-9)  # once per robot
    >>> len(caught), caught[0].category.__name__
    (1, 'SingularityWarning')
    """
    if name in controller._warned_singular:
        return
    controller._warned_singular.add(name)
    bounded = (
        f"the damped pseudo-inverse (pinv_damping = {controller.pinv_damping:g}) keeps its torques bounded"
        if controller.pinv_damping
        else "set pinv_damping > 0 to keep its torques bounded"
    )
    warnings.warn_explicit(
        f"robot {name!r}: its parent-edge Jacobian J_il is near a singularity "
        f"(smallest singular value {sigma_min:.2e} < {controller.singularity_threshold:g}); {bounded}",
        SingularityWarning,
        filename=__file__,
        lineno=warn_singularity.__code__.co_firstlineno,
        module=__name__,
    )
