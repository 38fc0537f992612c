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

All functions take formation's coordinates ``q``: a continuous joint's angle θ,
not Pinocchio's ``(cos θ, sin θ)``; a planar or free-flyer root (joint 1) its
Pinocchio coordinates, ``(x, y, cos θ, sin θ)`` or ``(x, y, z, qx, qy, qz, qw)``,
whose velocity is the body twist (``v`` of Pinocchio's JointModelPlanar /
JointModelFreeFlyer: a constant subspace in the joint's frame, no bias). For a
root ``q̇ ≠ v``: the rates of the Jacobians are taken along ``q̇(q, v)``
(:meth:`Symbols.configuration_rate`), and the Coriolis term is Pinocchio's
``computeCoriolisMatrix`` written as a bilinear form (:meth:`Symbols.coriolis`),
since ``C(q, v) w ≠ C(q, w) v`` with a body twist and the polarisation identity
does not hold.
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
    """``X_J(q)``, the joint's own motion: a rotation about its axis, a translation along it, or a root's pose."""
    if joint.root is not None:
        return _root_motion(joint.root, qi)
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


def _root_motion(kind: str, qi: ca.SX) -> tuple[ca.SX, ca.SX]:
    """A root's pose from its coordinates, as Pinocchio's joints compute it: planar ``(x, y, c, s)``
    a turn about z by ``(c, s)`` at ``(x, y, 0)``; free flyer ``(p, quaternion xyzw)`` Eigen's
    ``toRotationMatrix`` of the quaternion (exact for a unit one) at ``p``."""
    if kind == "planar":
        c, s = qi[2], qi[3]
        R = ca.SX.eye(3)
        R[0, 0], R[0, 1], R[1, 0], R[1, 1] = c, -s, s, c
        return R, ca.vertcat(qi[0], qi[1], 0)
    x, y, z, w = qi[3], qi[4], qi[5], qi[6]
    tx, ty, tz = 2 * x, 2 * y, 2 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    R = ca.SX(3, 3)
    R[0, 0], R[0, 1], R[0, 2] = 1 - (tyy + tzz), txy - twz, txz + twy
    R[1, 0], R[1, 1], R[1, 2] = txy + twz, 1 - (txx + tzz), tyz - twx
    R[2, 0], R[2, 1], R[2, 2] = txz - twy, tyz + twx, 1 - (txx + tyy)
    return R, qi[:3]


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
    """The motion subspace S in the joint's frame: ``[0; a]`` (6,) revolute, ``[a; 0]`` (6,) prismatic;
    a root's (6, nv): planar ``[e_vx, e_vy, e_ωz]``, free flyer the identity."""
    if joint.root == "planar":
        return np.eye(6)[:, [0, 1, 5]]
    if joint.root == "free_flyer":
        return np.eye(6)
    a = np.asarray(joint.axis, dtype=float)
    return np.concatenate([np.zeros(3), a]) if joint.revolute else np.concatenate([a, np.zeros(3)])


def _force_action_matrix(R, p) -> ca.SX:
    """6 × 6 matrix taking a child-frame force to the parent frame: ``[[R, 0], [[p]× R, R]]``."""
    P = ca.skew(p)
    return ca.vertcat(ca.horzcat(R, ca.SX.zeros(3, 3)), ca.horzcat(ca.mtimes(P, R), R))


def _spd_solve(D: ca.SX, b: ca.SX) -> ca.SX:
    """``D⁻¹ b`` for a small symmetric positive definite ``D`` (k, k), by LDLᵀ written out (straight-line
    code, no pivoting: D is a root's articulated inertia, positive definite)."""
    k = D.shape[0]
    L = [[None] * k for _ in range(k)]
    d = [None] * k
    for j in range(k):
        d[j] = D[j, j] - sum((L[j][m] * L[j][m] * d[m] for m in range(j)), ca.SX(0))
        for i in range(j + 1, k):
            L[i][j] = (D[i, j] - sum((L[i][m] * L[j][m] * d[m] for m in range(j)), ca.SX(0))) / d[j]
    y = [None] * k
    for i in range(k):
        y[i] = b[i] - sum((L[i][m] * y[m] for m in range(i)), ca.SX(0))
    x = [None] * k
    for i in reversed(range(k)):
        x[i] = y[i] / d[i] - sum((L[m][i] * x[m] for m in range(i + 1, k)), ca.SX(0))
    return ca.vertcat(*x)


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
        self.q, self.v, self.a = ca.SX.sym("q", model.nq), ca.SX.sym("v", nv), ca.SX.sym("a", nv)
        # each joint's first entry of q and of v (index 0 is the base)
        self.iq, self.iv = [None], [None]
        nq = nv = 0
        for joint in model.joints:
            self.iq.append(nq)
            self.iv.append(nv)
            nq, nv = nq + joint.nq, nv + joint.nv
        # liMi and oMi (base ← joint i) for every joint; index 0 is the base
        self.local = [None]
        self.world = [(ca.SX.eye(3), ca.SX.zeros(3, 1))]
        for i, joint in enumerate(model.joints, start=1):
            R, p = _joint_transform(joint, self.coordinates(self.q, i))
            self.local.append((R, p))
            Rp, pp = self.world[joint.parent]
            self.world.append((ca.mtimes(Rp, R), pp + ca.mtimes(Rp, p)))

    def coordinates(self, x: ca.SX, i: int) -> ca.SX:
        """Joint i's entries of the configuration ``x`` (nq,): one, or a root's nq."""
        joint = self.model.joints[i - 1]
        return x[self.iq[i]] if joint.root is None else x[self.iq[i] : self.iq[i] + joint.nq]

    def rates(self, x: ca.SX, i: int) -> ca.SX:
        """Joint i's entries of the velocity-sized ``x`` (nv,): one, or a root's nv."""
        joint = self.model.joints[i - 1]
        return x[self.iv[i]] if joint.root is None else x[self.iv[i] : self.iv[i] + joint.nv]

    def joint_motion(self, i: int, x: ca.SX) -> tuple[ca.SX, ca.SX]:
        """``S_i x_i`` for joint i's entries of ``x`` (nv,), body frame: its (linear, angular) halves."""
        S = _subspace(self.model.joints[i - 1])
        xi = self.rates(x, i)
        if S.ndim == 1:
            return _const(S[:3].reshape(3, 1)) * xi, _const(S[3:].reshape(3, 1)) * xi
        return ca.mtimes(_const(S[:3]), xi), ca.mtimes(_const(S[3:]), xi)

    def configuration_rate(self, v: ca.SX) -> ca.SX:
        """``q̇`` (nq,) at ``self.q`` for the velocity ``v`` (nv,): ``v`` itself without a root; a root's
        coordinates move by its body twist (planar: ``(R(θ) v_xy, −s ω, c ω)``; free flyer: ``(R v_lin,
        ½ quaternion ⊗ (ω, 0))``)."""
        if self.model.root is None:
            return v
        k = self.model.joints[0].nq
        qr, vr = self.q[:k], v[: self.model.joints[0].nv]
        R, _ = _root_motion(self.model.root, qr)
        if self.model.root == "planar":
            c, s = qr[2], qr[3]
            root = ca.vertcat(c * vr[0] - s * vr[1], s * vr[0] + c * vr[1], -s * vr[2], c * vr[2])
        else:
            xyz, w, omega = qr[3:6], qr[6], vr[3:6]
            root = ca.vertcat(ca.mtimes(R, vr[:3]), 0.5 * (w * omega + ca.cross(xyz, omega)), -0.5 * ca.dot(xyz, omega))
        return ca.vertcat(root, v[self.model.joints[0].nv :])

    def _forward_motion(self, i: int, parent: tuple[ca.SX, ca.SX], v: ca.SX):
        """Joint i's part of the forward pass both algorithms make, body frame, ``[linear; angular]`` halves:
        the joint's velocity ``S_i q̇_i``; the body velocity ``v_i = iXλ v_λ + S_i q̇_i`` from the parent's
        ``parent``; the velocity-product acceleration ``v_i × S_i q̇_i``; the bias force ``v_i ×* I_i v_i``."""
        joint = self.model.joints[i - 1]
        R, p = self.local[i]
        Jv, Jw = self.joint_motion(i, v)
        pv, pw = parent
        vi, wi = _motion_act_inv(R, p, pv, pw)
        vi, wi = vi + Jv, wi + Jw
        if joint.root is not None:  # on the base, v_i = S q̇_i: v_i × S q̇_i is zero (exactly, in Pinocchio too)
            cv = cw = ca.SX.zeros(3, 1)
        else:
            cv, cw = _motion_cross(vi, wi, Jv, Jw)
        hf, hn = _inertia_times(joint, vi, wi)
        return (vi, wi), (cv, cw), _force_cross(vi, wi, hf, hn)

    # τ = H(q) q̈ + C(q, q̇) q̇ + G(q)  (eq. 1)
    def rnea(self, v: ca.SX, a: ca.SX) -> ca.SX:
        model = self.model
        zero = ca.SX.zeros(3, 1)
        vel = [(zero, zero)]
        acc = [(_const(-model.gravity.reshape(3, 1)), zero)]  # the base accelerates up: gravity
        forces = [None]
        for i, joint in enumerate(model.joints, start=1):
            (vi, wi), (cv, cw), (bf, bn) = self._forward_motion(i, vel[joint.parent], v)
            R, p = self.local[i]
            pa, paw = acc[joint.parent]
            ai, aw = _motion_act_inv(R, p, pa, paw)
            Av, Aw = self.joint_motion(i, a)
            ai, aw = ai + Av + cv, aw + Aw + cw
            vel.append((vi, wi))
            acc.append((ai, aw))
            f, n = _inertia_times(joint, ai, aw)
            forces.append([f + bf, n + bn])
        tau = [None] * len(model.joints)
        for i in range(len(model.joints), 0, -1):
            joint = model.joints[i - 1]
            S = _subspace(joint)
            f, n = forces[i]
            if joint.root is None:
                tau[i - 1] = ca.dot(_const(S[:3]), f) + ca.dot(_const(S[3:]), n) + joint.armature * a[self.iv[i]]
            else:
                tau[i - 1] = ca.mtimes(_const(S.T), ca.vertcat(f, n)) + _const(joint.armature) * self.rates(a, i)
            self._pass_to_parent(forces, i)
        return ca.vertcat(*tau)

    def _pass_to_parent(self, forces: list, i: int) -> None:
        """The backward pass's step at joint i: its body's force ``[f; n]`` added to its parent's, moved
        by ``liMi`` (in place on ``forces``, one ``[f, n]`` per body, index 0 the base)."""
        parent = self.model.joints[i - 1].parent
        if parent > 0:
            pf, pn = _force_act(*self.local[i], *forces[i])
            forces[parent][0] = forces[parent][0] + pf
            forces[parent][1] = forces[parent][1] + pn

    # q̈ = H⁻¹ (τ − C q̇ − G): articulated-body algorithm
    def aba(self, v: ca.SX, tau: ca.SX, split: bool = False) -> ca.SX:
        """``split``: articulated inertias go to the parent through X_J(q) then the constant
        placement (cheaper when placements are mostly 0/±1), else through liMi(q) itself."""
        model = self.model
        J = len(model.joints)
        zero = ca.SX.zeros(3, 1)
        vel = [(zero, zero)]
        bias = [None]
        IA = [None]
        pA = [None]
        for i, joint in enumerate(model.joints, start=1):
            (vi, wi), (cv, cw), (bf, bn) = self._forward_motion(i, vel[joint.parent], v)
            vel.append((vi, wi))
            bias.append(ca.vertcat(cv, cw))
            IA.append(_const(_inertia_matrix(joint)))
            pA.append(ca.vertcat(bf, bn))
        U, D, u = [None] * (J + 1), [None] * (J + 1), [None] * (J + 1)
        for i in range(J, 0, -1):
            joint = model.joints[i - 1]
            S = _const(_subspace(joint))
            U[i] = ca.mtimes(IA[i], S)
            if joint.root is not None:  # (k, k) and k entries; on the base: nothing to pass on
                D[i] = ca.mtimes(S.T, U[i]) + ca.diag(_const(joint.armature))
                u[i] = self.rates(tau, i) - ca.mtimes(S.T, pA[i])
                continue
            D[i] = ca.dot(S, U[i]) + joint.armature
            u[i] = tau[self.iv[i]] - ca.dot(S, pA[i])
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
                    Rj, pj = _joint_motion(joint, self.coordinates(self.q, i))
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
            if joint.root is not None:
                qdd[i - 1] = _spd_solve(D[i], u[i] - ca.mtimes(U[i].T, ai))
                acc.append(ai + ca.mtimes(_const(_subspace(joint)), qdd[i - 1]))
                continue
            qdd[i - 1] = (u[i] - ca.dot(U[i], ai)) / D[i]
            acc.append(ai + _const(_subspace(model.joints[i - 1])) * qdd[i - 1])
        return ca.vertcat(*qdd)

    # C(q, v) w: Pinocchio's Coriolis matrix (computeCoriolisMatrix) times w, for a model with a root
    def coriolis(self, v: ca.SX, w: ca.SX) -> ca.SX:
        """``C(q, v) w`` (nv,) with Pinocchio's C (``Ḣ − 2C`` skew), as a bilinear form.

        Pinocchio's C is ``Σ_b J_bᵀ (I_b J̇_b + B_b J_b)`` over the bodies b (world frame; ``J̇_b``'s
        column of joint k is ``v_k × J_k``, ``B_b = ½ (v_b ×* I_b − I_b v_b× + (I_b v_b)×*)``). Applied
        to ``w`` it is an RNEA-like pass in each body's frame (the spatial algebra is frame-covariant):
        ``w_i = iXλ w_λ + S_i w_i``, ``d_i = iXλ d_λ + v_i × S_i w_i``,
        ``f_i = I_i d_i + ½ (v_i ×* I_i w_i − I_i (v_i × w_i) + w_i ×* I_i v_i)``, then
        ``(C w)_i = S_iᵀ Σ_{b ⪰ i} f_b`` backwards.
        """
        model = self.model
        zero = ca.SX.zeros(3, 1)
        vel, wel, dal = [(zero, zero)], [(zero, zero)], [(zero, zero)]
        forces = [None]
        for i, joint in enumerate(model.joints, start=1):
            R, p = self.local[i]
            Jv, Jw = self.joint_motion(i, v)
            Wv, Ww = self.joint_motion(i, w)
            vi, wi = _motion_act_inv(R, p, *vel[joint.parent])
            vi, wi = vi + Jv, wi + Jw
            xi, yi = _motion_act_inv(R, p, *wel[joint.parent])
            xi, yi = xi + Wv, yi + Ww
            di, ei = _motion_act_inv(R, p, *dal[joint.parent])
            cv, cw = _motion_cross(vi, wi, Wv, Ww)
            di, ei = di + cv, ei + cw
            vel.append((vi, wi))
            wel.append((xi, yi))
            dal.append((di, ei))
            f, n = _inertia_times(joint, di, ei)
            Iwf, Iwn = _inertia_times(joint, xi, yi)
            Ivf, Ivn = _inertia_times(joint, vi, wi)
            a1f, a1n = _force_cross(vi, wi, Iwf, Iwn)
            a2f, a2n = _inertia_times(joint, *_motion_cross(vi, wi, xi, yi))
            a3f, a3n = _force_cross(xi, yi, Ivf, Ivn)
            forces.append([f + 0.5 * (a1f - a2f + a3f), n + 0.5 * (a1n - a2n + a3n)])
        out = [None] * len(model.joints)
        for i in range(len(model.joints), 0, -1):
            joint = model.joints[i - 1]
            f, n = forces[i]
            out[i - 1] = ca.mtimes(_const(np.reshape(_subspace(joint), (6, -1)).T), ca.vertcat(f, n))
            self._pass_to_parent(forces, i)
        return ca.vertcat(*out)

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
            if joint.root is not None:  # each column [s_v; s_ω] of S: R_i s_v + (R_i s_ω) × (p − p_i)
                S = _subspace(joint)
                for c in range(joint.nv):
                    axis = ca.mtimes(Ri, _const(S[3:, c].reshape(3, 1)))
                    Jp[:, self.iv[i] + c] = ca.mtimes(Ri, _const(S[:3, c].reshape(3, 1))) + ca.cross(axis, p - pi)
                continue
            axis = ca.mtimes(Ri, _const(np.reshape(joint.axis, (3, 1))))
            # ∂p/∂q_i: ω_i × (p − p_i) for a revolute joint, its axis for a prismatic one
            Jp[:, self.iv[i]] = ca.cross(axis, p - pi) if joint.revolute else axis
        return p, Jp, ca.jtimes(Jp, self.q, self.configuration_rate(self.v))

    def frame_pose_terms(self, k: int) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        """Frame k's ``R`` (3, 3), ``p`` (3,), LOCAL Jacobian ``J^L`` (6, nv: ``[v; ω]`` in the frame) and ``J̇^L``."""
        Rf, pf = self.frame_placement(k)
        JL = ca.SX.zeros(6, self.model.nv)
        for i in self._ancestors(self.model.frames[k].parent):
            joint = self.model.joints[i - 1]
            Ri, pi = self.world[i]
            if joint.root is not None:  # fMi · [s_v; s_ω] = [R_fᵀ R_i s_v + (R_fᵀ (p_i − p_f)) × ω; ω], ω = R_fᵀ R_i s_ω
                S = _subspace(joint)
                for c in range(joint.nv):
                    axis = ca.mtimes(Rf.T, ca.mtimes(Ri, _const(S[3:, c].reshape(3, 1))))
                    linear = ca.mtimes(Rf.T, ca.mtimes(Ri, _const(S[:3, c].reshape(3, 1))))
                    JL[:3, self.iv[i] + c] = linear + ca.cross(ca.mtimes(Rf.T, pi - pf), axis)
                    JL[3:, self.iv[i] + c] = axis
                continue
            axis = ca.mtimes(Rf.T, ca.mtimes(Ri, _const(np.reshape(joint.axis, (3, 1)))))  # in the frame
            if joint.revolute:  # fMi · [0; a] = [(R_fᵀ (p_i − p_f)) × ω; ω]
                JL[:3, self.iv[i]] = ca.cross(ca.mtimes(Rf.T, pi - pf), axis)
                JL[3:, self.iv[i]] = axis
            else:
                JL[:3, self.iv[i]] = axis
        return Rf, pf, JL, ca.jtimes(JL, self.q, self.configuration_rate(self.v))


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
    if model.root is None:  # Pinocchio's C is Christoffel's here: symmetric, two RNEA give C(q, v) w
        polarised = c1 * sym.rnea(alpha * (v + w), a / c1) + c2 * sym.rnea(gamma * (v - w), ca.SX.zeros(model.nv))
    else:
        polarised = sym.rnea(ca.SX.zeros(model.nv), a) + sym.coriolis(v, w)
    functions = [
        ca.Function(prefix + "rnea", [q, v, a], [sym.rnea(v, a)]),
        # the two ways of moving articulated inertias to the parent: whichever is shorter for this model
        min((ca.Function(prefix + "aba", [q, v, tau], [sym.aba(v, tau, split)]) for split in (False, True)), key=_length),
        ca.Function(prefix + "rnea_polarised", [q, v, w, a], [polarised]),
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
