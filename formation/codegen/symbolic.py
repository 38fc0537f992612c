"""RNEA, ABA and frame kinematics of one model written on ``casadi.SX``, every model number a constant.

The algorithms are Featherstone's, in each joint's own frame, in Pinocchio's
conventions (spatial motion ``[v; ω]``, force ``[f; n]``, linear part first;
``liMi`` the placement of joint i in its parent's frame; gravity by a base
acceleration ``−g``), so that the generated code computes what
``pin.rnea`` / ``pin.aba`` compute, up to the order of floating-point work:

* RNEA (the paper's eq. 1, ``τ = H(q) q̈ + C(q, q̇) q̇ + G(q)``, armature included);
* ABA (``q̈ = H⁻¹ (τ − C q̇ − G)``, the articulated-body recursion, armature in ``D``);
* a frame's origin ``p``, ``J = ∂p/∂q`` (3, nv) and its exact rate ``J̇`` (3, nv),
  in the base frame (what ``Dynamics::frame`` gives the kernel);
* a frame's pose ``(R, p)`` with its LOCAL Jacobian (6, nv; body twist ``[v; ω]``,
  what :class:`formation.constraints.FramePoseOffset` uses) and its exact rate.

Every placement, inertia, axis, armature and gravity is a number here, so
CasADi folds ``0·x``, ``1·x`` and constant arithmetic away: what is left is the
straight-line code of this one model. The rates are automatic differentiation
(``jtimes``: ``J̇ = (∂J/∂q) q̇``), exact, not a finite difference.

All functions take formation's coordinates ``q`` (nv,): a continuous joint's
angle θ, not Pinocchio's ``(cos θ, sin θ)``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..polarisation import POLARISATION
from .model import JointDescription, ModelDescription

__all__ = ["Symbols", "build_functions", "POLARISATION"]


# -- SE(3) and spatial algebra on 3-vectors (SX or numbers) --------------------------------------------------


def _const(x) -> ca.SX:
    return ca.SX(np.asarray(x, dtype=float))


def _joint_transform(joint: JointDescription, qi: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``liMi(q) = placement · X_J(q)``: rotation (3, 3) and translation (3, 1), parent frame ← joint frame."""
    R0, p0 = _const(joint.rotation), _const(joint.translation.reshape(3, 1))
    Rj, pj = _joint_motion(joint, qi)
    return ca.mtimes(R0, Rj), p0 + ca.mtimes(R0, pj)


def _joint_motion(joint: JointDescription, qi: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``X_J(q)``, the joint's own motion: a rotation about its axis, or a translation along it."""
    if not joint.revolute:
        return ca.SX.eye(3), _const(np.reshape(joint.axis, (3, 1))) * qi
    c = ca.cos(qi)
    aligned = joint.aligned
    if aligned is not None:
        # ±e_k: the rotation about e_k by ±q, written out (as formation.native rebuilds it: exact)
        k, sign = aligned
        s = ca.sin(qi) if sign > 0 else -ca.sin(qi)
        i, j = (k + 1) % 3, (k + 2) % 3
        Rj = ca.SX.eye(3)
        Rj[i, i], Rj[j, j], Rj[i, j], Rj[j, i] = c, c, -s, s
    else:
        # Rodrigues, as Pinocchio's RevoluteUnaligned: c I + s [a]× + (1 − c) a aᵀ
        s = ca.sin(qi)
        a = np.asarray(joint.axis, dtype=float)
        Rj = c * ca.SX.eye(3) + s * _const(_skew_numeric(a)) + (1 - c) * _const(np.outer(a, a))
    return Rj, ca.SX.zeros(3, 1)


def _skew_numeric(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _motion_act_inv(R, p, v, w):
    """Motion ``[v; ω]`` of the parent frame expressed in the child frame (``liMi.actInv``)."""
    w2 = ca.mtimes(R.T, w)
    v2 = ca.mtimes(R.T, v - ca.cross(p, w))
    return v2, w2


def _force_act(R, p, f, n):
    """Force ``[f; n]`` of the child frame expressed in the parent frame (``liMi.act``)."""
    f2 = ca.mtimes(R, f)
    n2 = ca.mtimes(R, n) + ca.cross(p, f2)
    return f2, n2


def _motion_cross(v1, w1, v2, w2):
    """``[v1; ω1] × [v2; ω2]`` (motion on motion)."""
    return ca.cross(w1, v2) + ca.cross(v1, w2), ca.cross(w1, w2)


def _force_cross(v, w, f, n):
    """``[v; ω] ×* [f; n]`` (motion on force)."""
    return ca.cross(w, f), ca.cross(w, n) + ca.cross(v, f)


def _inertia_times(joint: JointDescription, v, w):
    """Spatial inertia times a motion: ``f = m (v − c × ω)``, ``n = Ī ω + c × f`` (Pinocchio's Inertia)."""
    c = _const(joint.lever.reshape(3, 1))
    f = joint.mass * (v - ca.cross(c, w))
    n = ca.mtimes(_const(joint.inertia), w) + ca.cross(c, f)
    return f, n


def _inertia_matrix(joint: JointDescription) -> np.ndarray:
    """The 6 × 6 spatial inertia (numbers): ``[[m I, −m [c]], [m [c], Ī − m [c]²]]``."""
    m, C = joint.mass, _skew_numeric(joint.lever)
    return np.block([[m * np.eye(3), -m * C], [m * C, joint.inertia - m * C @ C]])


def _subspace(joint: JointDescription) -> np.ndarray:
    """The motion subspace S (6,) in the joint's frame: ``[0; a]`` revolute, ``[a; 0]`` prismatic."""
    a = np.asarray(joint.axis, dtype=float)
    return np.concatenate([np.zeros(3), a]) if joint.revolute else np.concatenate([a, np.zeros(3)])


def _force_action_matrix(R, p) -> ca.SX:
    """6 × 6 matrix taking a child-frame force to the parent frame: ``[[R, 0], [[p]× R, R]]``."""
    P = ca.skew(p)
    return ca.vertcat(ca.horzcat(R, ca.SX.zeros(3, 3)), ca.horzcat(ca.mtimes(P, R), R))


def _symmetric_congruence(X: ca.SX, A: ca.SX) -> ca.SX:
    """``X A Xᵀ`` for symmetric A, computing the upper triangle once (so the code has each entry once)."""
    T = ca.mtimes(X, A)
    n = X.shape[0]
    out = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(i, n):
            out[i, j] = ca.dot(T[i, :].T, X[j, :].T)
            out[j, i] = out[i, j]
    return out


# -- the algorithms -------------------------------------------------------------------------------------------


class Symbols:
    """The symbolic kinematics of one model at symbolic ``q`` (nv,), shared by every function below."""

    def __init__(self, model: ModelDescription) -> None:
        self.model = model
        nv = model.nv
        self.q, self.v, self.a = ca.SX.sym("q", nv), ca.SX.sym("v", nv), ca.SX.sym("a", nv)
        # liMi and oMi (base ← joint i) for every joint; index 0 is the base
        self.local = [None]
        self.world = [(ca.SX.eye(3), ca.SX.zeros(3, 1))]
        for i, joint in enumerate(model.joints, start=1):
            R, p = _joint_transform(joint, self.q[i - 1])
            self.local.append((R, p))
            Rp, pp = self.world[joint.parent]
            self.world.append((ca.mtimes(Rp, R), pp + ca.mtimes(Rp, p)))

    def _forward_motion(self, i: int, parent: tuple[ca.SX, ca.SX], v: ca.SX):
        """Joint i's part of the forward pass both algorithms make, body frame, ``[linear; angular]`` halves:
        ``S_i``'s halves (Sv, Sw); the body velocity ``v_i = iXλ v_λ + S_i q̇_i`` from the parent's
        ``parent``; the velocity-product acceleration ``v_i × S_i q̇_i``; the bias force ``v_i ×* I_i v_i``."""
        joint = self.model.joints[i - 1]
        R, p = self.local[i]
        S = _subspace(joint)
        Sv, Sw = _const(S[:3].reshape(3, 1)), _const(S[3:].reshape(3, 1))
        pv, pw = parent
        vi, wi = _motion_act_inv(R, p, pv, pw)
        vi, wi = vi + Sv * v[i - 1], wi + Sw * v[i - 1]
        cv, cw = _motion_cross(vi, wi, Sv * v[i - 1], Sw * v[i - 1])
        hf, hn = _inertia_times(joint, vi, wi)
        return (Sv, Sw), (vi, wi), (cv, cw), _force_cross(vi, wi, hf, hn)

    # τ = H(q) q̈ + C(q, q̇) q̇ + G(q)  (eq. 1)
    def rnea(self, v: ca.SX, a: ca.SX) -> ca.SX:
        model = self.model
        J = model.nv
        zero = ca.SX.zeros(3, 1)
        vel = [(zero, zero)]
        acc = [(_const(-model.gravity.reshape(3, 1)), zero)]  # the base accelerates up: gravity
        forces = [None]
        for i, joint in enumerate(model.joints, start=1):
            (Sv, Sw), (vi, wi), (cv, cw), (bf, bn) = self._forward_motion(i, vel[joint.parent], v)
            R, p = self.local[i]
            pa, paw = acc[joint.parent]
            ai, aw = _motion_act_inv(R, p, pa, paw)
            ai, aw = ai + Sv * a[i - 1] + cv, aw + Sw * a[i - 1] + cw
            vel.append((vi, wi))
            acc.append((ai, aw))
            f, n = _inertia_times(joint, ai, aw)
            forces.append([f + bf, n + bn])
        tau = [None] * J
        for i in range(J, 0, -1):
            joint = model.joints[i - 1]
            S = _subspace(joint)
            f, n = forces[i]
            tau[i - 1] = ca.dot(_const(S[:3]), f) + ca.dot(_const(S[3:]), n) + joint.armature * a[i - 1]
            if joint.parent > 0:
                R, p = self.local[i]
                pf, pn = _force_act(R, p, f, n)
                forces[joint.parent][0] = forces[joint.parent][0] + pf
                forces[joint.parent][1] = forces[joint.parent][1] + pn
        return ca.vertcat(*tau)

    # q̈ = H⁻¹ (τ − C q̇ − G): articulated-body algorithm
    def aba(self, v: ca.SX, tau: ca.SX, split: bool = False) -> ca.SX:
        """``split``: articulated inertias go to the parent through X_J(q) then the constant
        placement (cheaper when placements are mostly 0/±1), else through liMi(q) itself."""
        model = self.model
        J = model.nv
        zero = ca.SX.zeros(3, 1)
        vel = [(zero, zero)]
        bias = [None]
        IA = [None]
        pA = [None]
        for i, joint in enumerate(model.joints, start=1):
            _, (vi, wi), (cv, cw), (bf, bn) = self._forward_motion(i, vel[joint.parent], v)
            vel.append((vi, wi))
            bias.append(ca.vertcat(cv, cw))
            IA.append(_const(_inertia_matrix(joint)))
            pA.append(ca.vertcat(bf, bn))
        U, D, u = [None] * (J + 1), [None] * (J + 1), [None] * (J + 1)
        for i in range(J, 0, -1):
            joint = model.joints[i - 1]
            S = _const(_subspace(joint))
            U[i] = ca.mtimes(IA[i], S)
            D[i] = ca.dot(S, U[i]) + joint.armature
            u[i] = tau[i - 1] - ca.dot(S, pA[i])
            if joint.parent > 0:
                Ui = U[i]
                outer = ca.SX.zeros(6, 6)
                for r in range(6):
                    for c in range(r, 6):
                        outer[r, c] = Ui[r] * Ui[c] / D[i]
                        outer[c, r] = outer[r, c]
                Ia = IA[i] - outer
                pa = pA[i] + ca.mtimes(Ia, bias[i]) + Ui * (u[i] / D[i])
                if split:
                    # in two steps, the joint's own motion (sparse) then its placement (numbers:
                    # CasADi folds their zeros and ones), rather than through the product of the two
                    Rj, pj = _joint_motion(joint, self.q[i - 1])
                    XJ = _force_action_matrix(Rj, pj)
                    X0 = _force_action_matrix(_const(joint.rotation), _const(joint.translation.reshape(3, 1)))
                    IA[joint.parent] = IA[joint.parent] + _symmetric_congruence(X0, _symmetric_congruence(XJ, Ia))
                    pA[joint.parent] = pA[joint.parent] + ca.mtimes(X0, ca.mtimes(XJ, pa))
                else:
                    X = _force_action_matrix(*self.local[i])
                    IA[joint.parent] = IA[joint.parent] + _symmetric_congruence(X, Ia)
                    pA[joint.parent] = pA[joint.parent] + ca.mtimes(X, pa)
        acc = [ca.vertcat(_const(-model.gravity.reshape(3, 1)), zero)]
        qdd = [None] * J
        for i, joint in enumerate(model.joints, start=1):
            R, p = self.local[i]
            parent = acc[joint.parent]
            av, aw = _motion_act_inv(R, p, parent[:3], parent[3:])
            ai = ca.vertcat(av, aw) + bias[i]
            qdd[i - 1] = (u[i] - ca.dot(U[i], ai)) / D[i]
            acc.append(ai + _const(_subspace(model.joints[i - 1])) * qdd[i - 1])
        return ca.vertcat(*qdd)

    # -- frames ---------------------------------------------------------------------------------------------

    def _ancestors(self, joint: int) -> list[int]:
        chain = []
        while joint > 0:
            chain.append(joint)
            joint = self.model.joints[joint - 1].parent
        return chain

    def frame_placement(self, k: int) -> tuple[ca.SX, ca.SX]:
        """``oMf`` of frame k: rotation (3, 3) and origin (3, 1), base frame."""
        frame = self.model.frames[k]
        Rj, pj = self.world[frame.parent]
        return ca.mtimes(Rj, _const(frame.rotation)), pj + ca.mtimes(Rj, _const(frame.translation.reshape(3, 1)))

    def frame_position_terms(self, k: int) -> tuple[ca.SX, ca.SX, ca.SX]:
        """Frame k's origin ``p`` (3,), ``J = ∂p/∂q`` (3, nv) and ``J̇ = (∂J/∂q) q̇`` (3, nv), base frame."""
        _, p = self.frame_placement(k)
        Jp = ca.SX.zeros(3, self.model.nv)
        for i in self._ancestors(self.model.frames[k].parent):
            joint = self.model.joints[i - 1]
            Ri, pi = self.world[i]
            axis = ca.mtimes(Ri, _const(np.reshape(joint.axis, (3, 1))))
            # ∂p/∂q_i: ω_i × (p − p_i) for a revolute joint, its axis for a prismatic one
            Jp[:, i - 1] = ca.cross(axis, p - pi) if joint.revolute else axis
        return p, Jp, ca.jtimes(Jp, self.q, self.v)

    def frame_pose_terms(self, k: int) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        """Frame k's ``R`` (3, 3), ``p`` (3,), LOCAL Jacobian ``J^L`` (6, nv: ``[v; ω]`` in the frame) and ``J̇^L``."""
        Rf, pf = self.frame_placement(k)
        JL = ca.SX.zeros(6, self.model.nv)
        for i in self._ancestors(self.model.frames[k].parent):
            joint = self.model.joints[i - 1]
            Ri, pi = self.world[i]
            axis = ca.mtimes(Rf.T, ca.mtimes(Ri, _const(np.reshape(joint.axis, (3, 1)))))  # in the frame
            if joint.revolute:  # fMi · [0; a] = [(R_fᵀ (p_i − p_f)) × ω; ω]
                JL[:3, i - 1] = ca.cross(ca.mtimes(Rf.T, pi - pf), axis)
                JL[3:, i - 1] = axis
            else:
                JL[:3, i - 1] = axis
        return Rf, pf, JL, ca.jtimes(JL, self.q, self.v)


def _length(function: ca.Function) -> int:
    return function.n_instructions()


def build_functions(model: ModelDescription, prefix: str = "") -> dict[str, ca.Function]:
    """The CasADi functions the C library exports (see :mod:`formation.codegen` for their C signatures).

    ``rnea(q, v, a) -> τ``, ``aba(q, v, τ) -> q̈``,
    ``rnea_polarised(q, v, w, a) -> H a + C(q, v) w + G`` (one call for the two
    RNEA of formation's polarisation identity), and per frame k
    ``frame_k(q, v) -> (p, J, J̇)``, ``pose_k(q, v) -> (R, p, J^L, J̇^L)``,
    by these names; each Function is named ``prefix + name`` (its C symbol).
    """
    sym = Symbols(model)
    q, v, a = sym.q, sym.v, sym.a
    w, tau = ca.SX.sym("w", model.nv), ca.SX.sym("tau", model.nv)
    c1, alpha, c2, gamma = POLARISATION
    functions = [
        ca.Function(prefix + "rnea", [q, v, a], [sym.rnea(v, a)]),
        # the two ways of moving articulated inertias to the parent: whichever is shorter for this model
        min((ca.Function(prefix + "aba", [q, v, tau], [sym.aba(v, tau, split)]) for split in (False, True)), key=_length),
        ca.Function(
            prefix + "rnea_polarised",
            [q, v, w, a],
            [c1 * sym.rnea(alpha * (v + w), a / c1) + c2 * sym.rnea(gamma * (v - w), ca.SX.zeros(model.nv))],
        ),
    ]
    for k in range(len(model.frames)):
        functions.append(ca.Function(f"{prefix}frame_{k}", [q, v], list(sym.frame_position_terms(k))))
        functions.append(ca.Function(f"{prefix}pose_{k}", [q, v], list(sym.frame_pose_terms(k))))
    # common subexpressions built twice (the same product reached along two paths) computed once,
    # where that is shorter (for the AD'd rates it can be longer: then as traced)
    functions = [
        min((f, ca.Function(f.name(), f.sx_in(), [ca.cse(out) for out in f.call(f.sx_in())])), key=_length)
        for f in functions
    ]
    return {function.name()[len(prefix):]: function for function in functions}
