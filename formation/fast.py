"""The fast simulation path: all robots at once, in a compiled loop or in batched arrays.

:func:`simulate_fast` runs the same sampled-data closed loop as
:func:`formation.simulation.simulate` (same control laws, same zero-order hold,
same RK4 or semi-implicit Euler plant, same saturation, divergence handling and
recorded :class:`~formation.results.SimulationResult`), but evaluates every
robot in one batch instead of one local view at a time. The per-robot code in
:mod:`formation.control` stays the readable reference; ``tests/test_fast_path.py``,
``tests/test_native.py`` and ``tests/test_compiled.py`` check that the paths
give the same trajectories (to 1e-9).

What it covers, and why only that
---------------------------------
The fast path is exact only where it can batch without approximation. The
controller must be exactly :class:`~formation.control.FormationRegulation`,
:class:`~formation.control.FormationTracking` or
:class:`~formation.control.DelayedFormationTracking` (a subclass may change
the law, so it is refused). Two backends run it (``backend=``;
:attr:`FastFormation.backend` says which):

* ``"native"``: the whole sample loop compiled (:mod:`formation.compiled`,
  ``formation/_native.cpp``): Pinocchio's RNEA, ABA and frame kinematics
  called from C++ on each robot's rebuilt model. It takes **any team** of arms
  whose joints are revolute, prismatic or continuous (different arms and joint counts,
  rotated bases, locked joints) with
  :class:`~formation.constraints.JointSynchronization` and
  :class:`~formation.constraints.FramePositionOffset` edges, and the tracking
  options (damped pseudo-inverse, posture task, singularity warnings).
  Available when the extension was built at install.
* ``"numpy"``: batched Pinocchio calls from NumPy, described below, for
  joint-synchronised formations only (``J_ij = I``, ``J_ji = −I``, all
  Jacobian rates vanish). Every robot must share one ``pin.Model`` (equal
  models, including gravity, i.e. identical arms whose bases differ at most by a
  translation): the dynamics of all robots are one ``pin.rneaInParallel`` /
  ``pin.abaInParallel`` call over a :class:`pin.ModelPool`. No continuous
  joints (their angle errors are wrapped; the compiled backend and the general
  path do it).

``"auto"`` (the default) takes the native backend when it is built and covers
the formation, else NumPy. Anything neither covers (e.g.
:class:`~formation.constraints.FramePoseOffset` edges, whose Jacobian rates are
a finite difference) raises :class:`FastPathUnsupportedError` (a
:class:`~formation.errors.FormationError`) naming what is not supported; the
general path (:func:`formation.simulation.simulate`) covers everything.

How one control sample is computed (both backends on synchronisation edges; the NumPy one in arrays)
----------------------------------------------------------------------------------------------------
Robots are stored in the graph's breadth-first order (the leader first, each
depth level of the tree a contiguous block). Edge terms use arrays of edge
endpoints: ``Δf = Q[i_e] − Q[j_e] − c_e`` is two gathers, and the sums
``Σ_e J_own,eᵀ (…)`` are one ``np.bincount`` over a precomputed oriented
incidence (the contributions are laid out edge by edge, so each robot adds
them in the same order as the reference's loop over its links).

With synchronisation edges the propagated velocity of eq. 32/46 reduces to

    q̇_ip = (q̇_lp + ε_i J_liᵀ Δf_il) / (1 + μ²),   J_liᵀ Δf_il = −σ_i Δf_il,

(σ_i = +1 when robot i is the edge's first robot, −1 otherwise; μ the
pseudo-inverse damping), and likewise q̈_ip with ``ḟ_il`` and ``q̈_lp``. Delayed
propagation is one gather of the previous sample's messages by a parent-index
array; instant propagation is one vectorised operation per depth level (so a
chain of N robots costs N small operations: use delayed mode for deep trees).

The model-based terms of eq. 30/35, ``H q̈_r + C(q, q̇) q̇_r + G``, come from
one batched RNEA call over 2N columns. RNEA gives
``rnea(q, x, a) = H a + b(x, x) + G`` with ``b(v, w) = C(q, v) w``; Pinocchio's
Coriolis matrix is the Christoffel one, so ``b`` is symmetric
(``C(q, v) w = C(q, w) v``) and bilinear. Polarisation with
``x₁ = (v + w)/√5`` and ``x₂ = v − w`` (which is the sliding variable ``s``
when ``w = q̇_r``, so it needs no extra operation):

    5/4 b(x₁, x₁) − 1/4 b(x₂, x₂) = ¼ (b(v,v) + 2b(v,w) + b(w,w)) − ¼ (b(v,v) − 2b(v,w) + b(w,w)) = b(v, w)

the gravity terms add up to ``5/4 G − 1/4 G = G`` and the inertia terms to
``5/4 H (4a/5) = H a``, so

    H a + C(q, v) w + G = 5/4 rnea(q, (v + w)/√5, 4a/5) − 1/4 rnea(q, v − w, 0)   (:func:`rnea_polarised`)

Regulation needs only ``G = rnea(q, 0, 0)`` (and ``rnea(q, 0, q̇) − G = H q̇`` at
recorded samples, for the Lyapunov function). The plant is 4 batched ABA calls
per RK4 step. For small formations the RK4 stages are small matrix products
over the stacked stage derivatives; above :data:`_BLAS_MAX` state entries only
elementwise operations are used (OpenBLAS threads big ``dot`` calls, and waking
its threads between two Pinocchio calls costs milliseconds on a busy machine).
Buffers are allocated once; the loop allocates only the bincount results.
Recording writes into preallocated arrays, every ``settings.record_every``-th
sample.

Thread count: ``num_threads`` goes to the ``*InParallel`` calls. 1 is the
default: on a loaded machine 2 OpenMP threads can be 20x slower (measured:
500 arms, 0.23 ms with 1 thread, 5 ms with 2 at load 2 on 2 cores), and below
~50 arms threading does not pay.

Cost of one sample is linear in the number of robots N and edges E (trees:
E = N − 1; instant propagation adds one small operation per tree level).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .constraints import JointSynchronization
from . import native
from .compiled import EDGE_KINDS, CompiledFormation
from .control.base import FormationController, RobotState
from .control.delayed import DelayedFormationTracking
from .control.regulation import FormationRegulation
from .control.tracking import FormationTracking
from .errors import FastPathUnsupportedError, list_choices
from .results import SimulationResult
from .simulation import Observer, SimulationSettings, check_initial_states, observer_stride, run_settings

__all__ = ["FastPathUnsupportedError", "FastFormation", "simulate_fast", "rnea_polarised", "POLARISATION"]

#: ``(c₁, α, c₂, γ)``: ``H a + C(q,v) w + G = c₁ rnea(q, α(v+w), a/c₁) + c₂ rnea(q, γ(v−w), 0)``
#: (needs ``c₁α² = ¼``, ``c₂γ² = −¼``, ``c₁ + c₂ = 1``; the loop relies on γ = 1).
POLARISATION = (1.25, 1.0 / math.sqrt(5.0), -0.25, 1.0)

#: Arrays longer than this avoid BLAS (np.dot): OpenBLAS threads large dot/gemv calls, and
#: waking its threads between two batched Pinocchio calls costs milliseconds on a busy machine.
_BLAS_MAX = 1024

#: Fast-path backends (:class:`FastFormation`'s ``backend``).
BACKENDS = ("auto", "native", "numpy")

_SUPPORTED_CONTROLLERS = (FormationRegulation, FormationTracking, DelayedFormationTracking)


def rnea_polarised(model: pin.Model, data: pin.Data, q, v, w, a) -> np.ndarray:
    """``H(q) a + C(q, v) w + G(q)`` from two RNEA calls (the polarisation identity above).

    A readable single-robot version of what the batched loop does; the tests
    check it against ``crba``, ``computeCoriolisMatrix`` and ``computeGeneralizedGravity``.
    """
    c1, alpha, c2, gamma = POLARISATION
    first = pin.rnea(model, data, q, alpha * (v + w), a / c1).copy()
    second = pin.rnea(model, data, q, gamma * (v - w), np.zeros_like(a)).copy()
    return c1 * first + c2 * second


def _diagonal_or_full(matrices: np.ndarray):
    """(K, n, n) matrices → their diagonals (K, n) if all are diagonal, else ``None``."""
    diagonal = np.einsum("kii->ki", matrices)
    off = matrices.copy()
    idx = np.arange(matrices.shape[1])
    off[:, idx, idx] = 0.0
    return diagonal.copy() if not np.any(off) else None


class FastFormation:
    """The arrays and buffers of the fast path for one controller; :meth:`run` simulates.

    Args:
        controller: a :class:`FormationRegulation`, :class:`FormationTracking`
            or :class:`DelayedFormationTracking` (what each backend covers: the
            module docstring).
        num_threads: threads of the compiled loop (``"auto"``: see
            :class:`~formation.compiled.CompiledFormation`), or of the batched Pinocchio calls of the NumPy backend
            (1 is usually best below a few hundred robots or on a loaded machine).
        backend: ``"native"`` (the compiled loop, :mod:`formation.compiled`),
            ``"numpy"`` (batched Pinocchio calls from NumPy) or ``"auto"``: native
            when it is built and covers the robots, else numpy. :attr:`backend`
            says which one runs.

    Raises:
        FastPathUnsupportedError: anything the fast path does not compute exactly.
    """

    def __init__(self, controller: FormationController, num_threads: int | str = 1, backend: str = "auto") -> None:
        if type(controller) not in _SUPPORTED_CONTROLLERS:
            raise FastPathUnsupportedError(
                f"the fast path supports the controllers "
                f"{list_choices(c.__name__ for c in _SUPPORTED_CONTROLLERS)} exactly (no subclasses); "
                f"got {type(controller).__name__}: use formation.simulation.simulate"
            )
        if not (num_threads == "auto" or (isinstance(num_threads, int) and num_threads >= 1)):
            raise FastPathUnsupportedError(f"num_threads must be a positive integer or 'auto', got {num_threads!r}")
        self.controller = controller
        self.num_threads = num_threads
        graph = controller.graph
        self.graph = graph
        self.tracking = controller.propagates_reference
        self.delayed = controller.message_delay > 0

        # -- the backend: the compiled loop (formation.compiled), or batched NumPy over one model --
        if backend not in BACKENDS:
            raise FastPathUnsupportedError(f"unknown fast-path backend {backend!r}; valid: {list_choices(BACKENDS)}")
        self._compiled = None
        if backend != "numpy" and (backend == "native" or native.native_available()):
            try:
                self._compiled = CompiledFormation(controller, num_threads=num_threads)
            except FastPathUnsupportedError:
                if backend == "native":
                    raise
        if self._compiled is not None:
            self.backend = "native"
            return
        self.backend = "numpy"
        self.num_threads = num_threads if isinstance(num_threads, int) else 1
        names = graph.robot_names
        continuous = [name for name in names if graph.robots[name].coordinates.continuous.any()]
        if continuous:
            raise FastPathUnsupportedError(
                f"robots {list_choices(continuous)} have continuous joints; the NumPy fast path does not "
                "wrap their angles ("
                + ("the compiled one does" if native.native_available() else native.native_unavailable_reason())
                + "): use formation.simulation.simulate"
            )
        first = graph.robots[names[0]]
        n = first.model.nv
        self.n = n
        for name in names[1:]:
            if not (graph.robots[name].model == first.model):
                raise FastPathUnsupportedError(
                    f"robot {name!r} does not share robot {names[0]!r}'s model (different "
                    "structure, inertias, limits or gravity in the base frame, e.g. a rotated "
                    "base); the NumPy fast path needs identical robots ("
                    + ("the compiled one takes any arms"
                       if native.native_available() else native.native_unavailable_reason())
                    + "): use formation.simulation.simulate for heterogeneous teams"
                )
        self.model = pin.Model(first.model)

        # -- robots in breadth-first order (leader first, tree levels contiguous) ------
        order = graph.order
        self.order = order
        self.index = {name: k for k, name in enumerate(order)}
        N = len(order)
        self.N = N
        #: internal index of each robot in graph.robot_names order
        self.name_to_internal = np.array([self.index[name] for name in names], dtype=np.intp)

        # -- edges --------------------------------------------------------------------
        E = len(graph.edges)
        self.E = E
        ei = np.empty(E, dtype=np.intp)
        ej = np.empty(E, dtype=np.intp)
        offsets = np.zeros((E, n))
        gains = np.empty((E, n, n))
        for k, edge in enumerate(graph.edges):
            if type(edge.constraint) is not JointSynchronization:
                raise FastPathUnsupportedError(
                    f"edge {k} ({edge.name!r}) is a {type(edge.constraint).__name__} "
                    f"({edge.constraint.kind!r}); the NumPy fast path supports only "
                    f"{JointSynchronization.kind!r} edges (the compiled one "
                    f"{list_choices(c.kind for c in EDGE_KINDS)}): use formation.simulation.simulate"
                )
            ei[k], ej[k] = self.index[edge.i], self.index[edge.j]
            offsets[k] = np.broadcast_to(edge.constraint.offset, (n,))
            gains[k] = graph.edge_gain(k)
        self.ei, self.ej = ei, ej
        self.offsets = offsets if np.any(offsets) else None
        self.edge_gain_diag = _diagonal_or_full(gains)
        self.edge_gains = gains
        # Oriented incidence: contribution (e, side) goes to robot (ei, ej)[side] with sign (+, −);
        # laid out edge by edge so every robot sums its edges in edge order, as the reference does.
        flat = np.empty((E, 2, n), dtype=np.intp)
        comps = np.arange(n)
        flat[:, 0, :] = ei[:, None] * n + comps
        flat[:, 1, :] = ej[:, None] * n + comps
        self.scatter_index = flat.ravel()

        # -- per-robot gains -----------------------------------------------------------
        damping = np.array([controller.damping[name] for name in order])
        self.damping_diag = _diagonal_or_full(damping)
        self.damping = damping
        self.leader = graph.leader
        if self.tracking:
            self.lam = np.asarray(controller.lam, dtype=float)
            self.beta = np.array([controller.beta[name] for name in order])[:, None]
            self.mu = controller.pinv_damping
            # Followers 1..N-1: parent, parent edge, σ (+1 if the follower is the edge's first robot).
            parent = np.empty(N - 1, dtype=np.intp)
            parent_edge = np.empty(N - 1, dtype=np.intp)
            sigma = np.empty(N - 1)
            depth = np.zeros(N, dtype=np.intp)
            for k, name in enumerate(order[1:], start=1):
                incidence = graph.parent_incidence(name)
                parent[k - 1] = self.index[incidence.other]
                parent_edge[k - 1] = incidence.edge
                sigma[k - 1] = 1.0 if incidence.side == 0 else -1.0
                depth[k] = depth[parent[k - 1]] + 1
            self.parent, self.parent_edge = parent, parent_edge
            eps = np.array([controller.epsilon[name] for name in order[1:]])
            #: ε_i J_liᵀ = −σ_i ε_i (per follower), applied to Δf_il and ḟ_il
            self.eps_parent = (-sigma * eps)[:, None]
            # Tree levels as contiguous slices of the breadth-first order.
            self.levels = []
            for level in range(1, int(depth.max(initial=0)) + 1):
                members = np.nonzero(depth == level)[0]
                a, b = int(members[0]), int(members[-1]) + 1
                assert b - a == members.size, "breadth-first order must keep tree levels contiguous"
                self.levels.append((a, b))
        else:
            self.leader_stiffness = np.asarray(controller.leader_stiffness, dtype=float)
        #: (N, n) N·m or N, robots in breadth-first order
        self.effort_limit = np.array([graph.robots[name].model.effortLimit for name in order], dtype=float)
        if self.backend == "numpy":
            self.pool = pin.ModelPool(self.model, num_threads if isinstance(num_threads, int) else 1)

    # -- the leader's reference, sampled once for the whole run -----------------------------

    def _reference_table(self, times: np.ndarray):
        return self.controller.reference.sample_many(times)

    # -- the run ---------------------------------------------------------------------------

    def run(
        self,
        settings: SimulationSettings,
        initial: Mapping[str, RobotState] | None = None,
        observers: Sequence[Observer] = (),
        imperfections=None,
    ) -> SimulationResult:
        """Simulate like :func:`formation.simulation.simulate`.

        Observers are called after each sample as there, or every few samples
        when they declare ``observe_every`` (:data:`formation.simulation.Observer`);
        each call builds the per-robot state and torque mappings, a few µs per robot.
        """
        if self._compiled is not None:
            return self._compiled.run(settings, initial, observers, imperfections)
        if imperfections is not None and imperfections.effective(self.controller) is not None:
            raise FastPathUnsupportedError(
                "network delays and losses, sensing and model error run on the compiled loop and the "
                "per-robot path, not on the NumPy backend: use formation.simulation.simulate"
            )
        graph, N, n, E = self.graph, self.N, self.n, self.E
        states = check_initial_states(graph, initial) if initial is not None else None
        samples = settings.samples
        times = np.arange(samples + 1) * settings.control_period  # t_k = k Δt, as the reference
        ref_p, ref_v, ref_a = self._reference_table(times)

        X = np.zeros((2, N, n))  # [q; q̇], robots in breadth-first order
        if states is not None:
            for name in graph.robot_names:
                k = self.index[name]
                X[0, k] = np.asarray(states[name].q, dtype=float)
                X[1, k] = np.asarray(states[name].v, dtype=float)
        every = settings.record_every
        capacity = samples // every + 1
        rec = _Records(
            k=np.empty(capacity, dtype=np.int64),
            X=np.empty((capacity, 2, N, n)),
            U=np.empty((capacity, N, n)),
            R=np.empty((capacity, E, n)),
            V=None if self.tracking else np.empty(capacity),
        )
        loop = self._loop_tracking if self.tracking else self._loop_regulation
        # (the observers travel as an argument: one FastFormation may run on several threads)
        status, reason = loop(settings, X, ref_p, ref_v, ref_a, rec, tuple(observers))
        return self._result(settings, status, reason, times, ref_p, ref_v, rec)

    def _plant(self, settings: SimulationSettings, U: np.ndarray):
        """``(step, X)``: a closure integrating all plants over one control period with ``U``
        held, and the state buffer ``X = [q; q̇]`` (2, N, n) it updates in place."""
        N, n = self.N, self.n
        nt, pool, aba = self.num_threads, self.pool, pin.abaInParallel
        h, substeps = settings.step, settings.substeps
        dot, mul, add = np.dot, np.multiply, np.add
        UT = U.T
        if settings.integrator != "rk4":
            X = np.zeros((2, N, n))
            acc = np.empty((N, n))
            Q, V = X[0], X[1]
            QT, VT, accT = Q.T, V.T, acc.T

            def euler() -> None:
                for _ in range(substeps):
                    aba(nt, pool, QT, VT, UT, accT)
                    mul(acc, h, acc)
                    add(V, acc, V)  # v ← v + h a
                    mul(V, h, acc)
                    add(Q, acc, Q)  # q ← q + h v

            return euler, X

        M = 2 * N * n
        # B = [X, k1, k2, k3, k4], each [q-part, v-part]: the RK4 stages are small matrix products.
        B = np.zeros((5, 2, N, n))
        B_flat = B.reshape(5, M)
        Xs = np.empty((2, N, n))
        Xs_flat = Xs.reshape(M)
        c2 = np.array([1.0, 0.5 * h])
        c3 = np.array([1.0, 0.0, 0.5 * h])
        c4 = np.array([1.0, 0.0, 0.0, h])
        c_final = np.array([1.0, h / 6.0, h / 3.0, h / 3.0, h / 6.0])
        B0, B1, B2, B3, B4 = B[0], B[1], B[2], B[3], B[4]
        X = B0
        B12, B13 = B_flat[:2], B_flat[:3]
        B14 = B_flat[:4]
        XsQT, XsVT, Xs1 = Xs[0].T, Xs[1].T, Xs[1]
        B0QT, B0VT = B0[0].T, B0[1].T
        a1, a2, a3, a4 = B1[1].T, B2[1].T, B3[1].T, B4[1].T

        def rk4() -> None:
            for _ in range(substeps):
                B1[0] = X[1]
                aba(nt, pool, B0QT, B0VT, UT, a1)
                dot(c2, B12, out=Xs_flat)
                B2[0] = Xs1
                aba(nt, pool, XsQT, XsVT, UT, a2)
                dot(c3, B13, out=Xs_flat)
                B3[0] = Xs1
                aba(nt, pool, XsQT, XsVT, UT, a3)
                dot(c4, B14, out=Xs_flat)
                B4[0] = Xs1
                aba(nt, pool, XsQT, XsVT, UT, a4)
                dot(c_final, B_flat, out=Xs_flat)
                X[...] = Xs

        half, sixth = 0.5 * h, h / 6.0

        def rk4_large() -> None:  # the same with elementwise operations only (see _BLAS_MAX)
            for _ in range(substeps):
                B1[0] = X[1]
                aba(nt, pool, B0QT, B0VT, UT, a1)
                mul(B1, half, Xs)
                add(Xs, X, Xs)
                B2[0] = Xs1
                aba(nt, pool, XsQT, XsVT, UT, a2)
                mul(B2, half, Xs)
                add(Xs, X, Xs)
                B3[0] = Xs1
                aba(nt, pool, XsQT, XsVT, UT, a3)
                mul(B3, h, Xs)
                add(Xs, X, Xs)
                B4[0] = Xs1
                aba(nt, pool, XsQT, XsVT, UT, a4)
                add(B2, B3, Xs)
                add(Xs, Xs, Xs)
                add(Xs, B1, Xs)
                add(Xs, B4, Xs)
                mul(Xs, sixth, Xs)
                add(X, Xs, X)

        return (rk4 if M <= _BLAS_MAX else rk4_large), X

    def _edge_buffers(self, quantities: int):
        E, N, n = self.E, self.N, self.n
        scatter = np.concatenate([self.scatter_index + q * N * n for q in range(quantities)])
        W = np.empty((quantities, E, 2, n))
        return scatter, W, W.reshape(-1), quantities * N * n

    def _loop_regulation(self, settings, X_init, ref_p, ref_v, ref_a, rec, observer_list) -> tuple[str, str]:
        N, n, E = self.N, self.n, self.E
        nt, pool, rnea = self.num_threads, self.pool, pin.rneaInParallel
        sub, mul, neg, dot, bincount = np.subtract, np.multiply, np.negative, np.dot, np.bincount
        U = np.empty((N, n))
        U_flat = U.reshape(-1)
        plant, X = self._plant(settings, U)
        X[...] = X_init
        Q, V = X[0], X[1]
        QT, VT = Q.T, V.T
        Q_take = Q.take
        ei, ej, offsets = self.ei, self.ej, self.offsets
        kd, kfull = self.edge_gain_diag, self.edge_gains
        bd, bfull = self.damping_diag, self.damping
        A_L = self.leader_stiffness
        scatter, W, W_flat, minlength = self._edge_buffers(1)
        W0, W1 = W[0, :, 0], W[0, :, 1]
        QA, QB, R, KR = (np.empty((E, n)) for _ in range(4))
        zeros = np.zeros((N, n))
        zT = zeros.T
        G = np.empty((N, n))
        GT = G.T
        HvG = np.empty((N, n))
        e1 = np.empty(n)
        samples, every, dt = settings.samples, settings.record_every, settings.control_period
        small = 2 * N * n <= _BLAS_MAX
        hold = self._torque_hold(settings, small)
        after_sample = self._after_sample(settings, plant, X, U, observer_list)
        try:
            for k in range(samples + 1):
                Q_take(ei, 0, QA, "wrap")
                Q_take(ej, 0, QB, "wrap")
                sub(QA, QB, R)
                if offsets is not None:
                    sub(R, offsets, R)
                if kd is not None:
                    mul(R, kd, KR)
                else:
                    np.matmul(kfull, R[:, :, None], out=KR[:, :, None])
                W0[...] = KR
                neg(KR, W1)
                feedback = bincount(scatter, W_flat, minlength).reshape(N, n)
                rnea(nt, pool, QT, zT, zT, GT)  # G(q)
                if bd is not None:
                    mul(V, bd, U)
                else:
                    np.matmul(bfull, V[:, :, None], out=U[:, :, None])
                sub(G, U, U)
                sub(U, feedback, U)
                sub(Q[0], ref_p[k], e1)
                sub(U[0], dot(A_L, e1), U[0])  # the leader, eq. 11
                problem = hold(U, U_flat, k * dt)
                if problem:
                    return "diverged", problem
                if k % every == 0:
                    rnea(nt, pool, QT, zT, VT, HvG.T)  # H q̇ + G
                    sub(HvG, G, HvG)
                    error = Q[0] - ref_p[k]
                    value = 0.5 * float(error @ A_L @ error) + 0.5 * float(np.einsum("ij,ij->", V, HvG))
                    value += 0.5 * float(np.einsum("ij,ij->", R, KR))
                    rec.append(k, X, U, R, value)
                problem = after_sample(k)
                if problem is not None:
                    if problem:
                        return "diverged", problem
                    break
        except KeyboardInterrupt:
            return "interrupted", "interrupted by the user (SIGINT)"
        return "completed", ""

    def _loop_tracking(self, settings, X_init, ref_p, ref_v, ref_a, rec, observer_list) -> tuple[str, str]:
        N, n, E = self.N, self.n, self.E
        nt, pool, rnea = self.num_threads, self.pool, pin.rneaInParallel
        add, sub, mul, neg, dot, bincount = np.add, np.subtract, np.multiply, np.negative, np.dot, np.bincount
        U = np.empty((N, n))
        U_flat = U.reshape(-1)
        plant, X = self._plant(settings, U)
        X[...] = X_init
        Q, V = X[0], X[1]
        ei, ej, offsets = self.ei, self.ej, self.offsets
        kd, kfull = self.edge_gain_diag, self.edge_gains
        bd, bfull = self.damping_diag, self.damping
        scatter, W, W_flat, minlength = self._edge_buffers(3)
        XA, XB = np.empty((2, E, n)), np.empty((2, E, n))
        # The edge terms [Δf, ḟ, K Δf] are computed in place as W's first-end contributions.
        Y, W1 = W[:, :, 0], W[:, :, 1]
        Y2, R, KR = Y[:2], Y[0], Y[2]
        X_take, Y2_take = X.take, Y2.take
        # Messages [q̇_p, q̈_p] of this sample and of the previous one.
        P, P_prev = np.zeros((2, N, n)), np.zeros((2, N, n))
        tails = {id(P): P[:, 1:], id(P_prev): P_prev[:, 1:]}
        heads = {id(P): P[:, 0], id(P_prev): P_prev[:, 0]}
        term = np.empty((2, N - 1, n))
        gathered = np.empty((2, N - 1, n))
        levels = [(a, b, np.empty((2, b - a, n)), self.parent[a - 1:b - 1]) for a, b in self.levels]
        parent, parent_edge, eps_parent = self.parent, self.parent_edge, self.eps_parent
        mu_scale = 1.0 / (1.0 + self.mu * self.mu) if self.mu > 0.0 else None
        beta = self.beta
        NR = np.empty((2, N, n))  # nominal [q̇_r, q̈_r]
        vel, acc = NR[0], NR[1]
        # Polarised RNEA over 2N columns: [α(q̇ + q̇_r), a/c₁] and [γ(q̇ − q̇_r), 0], γ = 1.
        c1, alpha, c2, _gamma = POLARISATION  # γ = 1: the second column block is s itself
        Qb, Vb, Ab, Tb = np.empty((2, N, n)), np.empty((2, N, n)), np.zeros((2, N, n)), np.empty((2, N, n))
        QbT, VbT, AbT, TbT = (a.reshape(2 * N, n).T for a in (Qb, Vb, Ab, Tb))
        Vb0, s_vec, Ab0 = Vb[0], Vb[1], Ab[0]
        Tb_flat = Tb.reshape(2, N * n)
        Tb0, Tb1 = Tb[0], Tb[1]
        small = 2 * N * n <= _BLAS_MAX
        hold = self._torque_hold(settings, small)
        c12 = np.array([c1, c2])
        inv_c1 = 1.0 / c1
        Bs = np.empty((N, n))
        e2 = np.empty((2, n))
        X0 = X[:, 0]
        ref_pv = np.ascontiguousarray(np.stack([ref_p, ref_v], axis=1))  # (K, 2, n)
        ref_va = np.ascontiguousarray(np.stack([ref_v, ref_a], axis=1))
        lamT = np.ascontiguousarray(self.lam.T)
        samples, every, dt = settings.samples, settings.record_every, settings.control_period
        after_sample = self._after_sample(settings, plant, X, U, observer_list)
        delayed = self.delayed
        followers = N > 1
        try:
            for k in range(samples + 1):
                # Edge terms Δf_e, ḟ_e, K_e Δf_e and their oriented sums at every robot.
                X_take(ei, 1, XA, "wrap")
                X_take(ej, 1, XB, "wrap")
                sub(XA, XB, Y2)
                if offsets is not None:
                    sub(R, offsets, R)
                if kd is not None:
                    mul(R, kd, KR)
                else:
                    np.matmul(kfull, R[:, :, None], out=KR[:, :, None])
                neg(Y, W1)
                # [J_iᵀ Δf_i, d/dt J_iᵀ Δf_i, K_i J_iᵀ Δf_i]
                sums = bincount(scatter, W_flat, minlength).reshape(3, N, n)
                # The leader (eq. 28): [q̇_Lp, q̈_Lp] = [q̇_Ld, q̈_Ld] − λ [Δq_L, Δq̇_L].
                sub(X0, ref_pv[k], e2)
                P_tail = tails[id(P)]
                sub(ref_va[k], dot(e2, lamT), heads[id(P)])
                if followers:  # eq. 32/46 with the parent's message
                    Y2_take(parent_edge, 1, term, "wrap")
                    mul(term, eps_parent, term)
                    if delayed and k > 0:
                        P_prev.take(parent, 1, gathered, "wrap")
                        add(gathered, term, P_tail)
                        if mu_scale is not None:
                            mul(P_tail, mu_scale, P_tail)
                    else:  # instant (and the delayed buffer's seed): level by level
                        for a, b, buf, par in levels:
                            P.take(par, 1, buf, "wrap")
                            add(buf, term[:, a - 1:b - 1], P[:, a:b])
                            if mu_scale is not None:
                                mul(P[:, a:b], mu_scale, P[:, a:b])
                # Nominal reference (eqs. 29, 33): [q̇_r, q̈_r] = [q̇_p, q̈_p] − β [J_iᵀΔf_i, d/dt].
                mul(sums[:2], beta, NR)
                sub(P, NR, NR)
                # u = H q̈_r + C(q, q̇) q̇_r + G − B s − K J_iᵀ Δf_i (eqs. 30, 35).
                Qb[...] = Q
                add(V, vel, Vb0)
                mul(Vb0, alpha, Vb0)
                sub(V, vel, s_vec)  # s = q̇ − q̇_r (γ = 1)
                mul(acc, inv_c1, Ab0)
                rnea(nt, pool, QbT, VbT, AbT, TbT)
                if small:
                    dot(c12, Tb_flat, out=U_flat)
                else:
                    mul(Tb0, c1, U)
                    mul(Tb1, c2, Bs)
                    add(U, Bs, U)
                if bd is not None:
                    mul(s_vec, bd, Bs)
                else:
                    np.matmul(bfull, s_vec[:, :, None], out=Bs[:, :, None])
                sub(U, Bs, U)
                sub(U, sums[2], U)
                P, P_prev = P_prev, P
                problem = hold(U, U_flat, k * dt)
                if problem:
                    return "diverged", problem
                if k % every == 0:
                    rec.append(k, X, U, R)
                problem = after_sample(k)
                if problem is not None:
                    if problem:
                        return "diverged", problem
                    break
        except KeyboardInterrupt:
            return "interrupted", "interrupted by the user (SIGINT)"
        return "completed", ""

    def _after_sample(self, settings: SimulationSettings, plant, X: np.ndarray, U: np.ndarray, observers):
        """``after(k)``, what the NumPy loops do once sample k is held and recorded: tell the
        observers, then integrate to k + 1. Returns None to go on, "" after the last sample,
        or why the run diverged."""
        samples, dt = settings.samples, settings.control_period
        stride = observer_stride(observers, dt)
        X_flat = X.reshape(-1)
        limit = settings.state_limit
        limit2 = None if limit is None else limit ** 2  # inf for a huge or infinite limit: see _check_state

        def after(k: int) -> str | None:
            if observers and (k % stride == 0 or k == samples):
                self._notify(observers, k, k * dt, X, U)
            if k == samples:
                return ""
            plant()
            problem = self._check_state(X, X_flat, limit2, limit)
            return f"{problem} at t = {k * dt + dt:.6g} s" if problem else None

        return after

    def _notify(self, observers, k: int, t: float, X: np.ndarray, U: np.ndarray) -> None:
        """Call the observers with per-robot mappings, as the per-robot path does."""
        index = self.index
        names = self.graph.robot_names
        states = {name: RobotState(X[0, index[name]].copy(), X[1, index[name]].copy()) for name in names}
        torques = {name: U[index[name]].copy() for name in names}
        for observer in observers:
            observer(k, t, states, torques)

    def _torque_hold(self, settings: SimulationSettings, small: bool):
        """``hold(U, U_flat, t) -> problem``: saturate the held torques, then check they are finite."""
        saturate, lim = settings.saturate_torques, self.effort_limit
        neg_lim = -lim
        dot = np.dot

        def hold(U: np.ndarray, U_flat: np.ndarray, t: float) -> str:
            if saturate:
                np.minimum(U, lim, out=U)
                np.maximum(U, neg_lim, out=U)
            if not math.isfinite(dot(U_flat, U_flat) if small else U_flat.sum()):
                bad = self._first_bad_torque(U)
                if bad:
                    return f"non-finite torque of robot {bad!r} at t = {t:.6g} s"
            return ""

        return hold

    def _check_state(self, X, X_flat, limit2, limit) -> str:
        if X_flat.size <= _BLAS_MAX:
            # Σ x² ≤ limit² implies every |x| ≤ limit (and catches inf and NaN): one dot.
            total = float(np.dot(X_flat, X_flat))
            if math.isfinite(total) and (limit2 is None or total <= limit2):
                return ""
        else:
            low, high = float(X_flat.min()), float(X_flat.max())  # NaN propagates
            if math.isfinite(low) and math.isfinite(high) and (limit is None or (-limit <= low and high <= limit)):
                return ""
        return self._divergence(X, limit)

    # -- divergence (the reference's messages and robot order) ------------------------------

    def _first_bad_torque(self, U: np.ndarray) -> str | None:
        # The reference checks torques in the order it computed them.
        names = self.order if self.tracking else self.graph.robot_names
        finite = np.isfinite(U).all(axis=1)
        for name in names:
            if not finite[self.index[name]]:
                return name
        return None

    def _divergence(self, X: np.ndarray, limit: float | None) -> str:
        # After the reference's integration step the states are in graph.robot_names order.
        finite = np.isfinite(X).all(axis=(0, 2))
        for name in self.graph.robot_names:
            i = self.index[name]
            if not finite[i]:
                return f"non-finite state of robot {name!r}"
            if limit is not None and max(np.max(np.abs(X[0, i])), np.max(np.abs(X[1, i]))) > limit:
                return f"robot {name!r} beyond the state limit {limit:g} (rad, rad/s)"
        return ""

    def _result(self, settings, status, reason, times, ref_p, ref_v, rec) -> SimulationResult:
        graph, count = self.graph, rec.count
        ks = rec.k[:count]
        idx = {name: self.index[name] for name in graph.robot_names}
        q = {name: rec.X[:count, 0, i].copy() for name, i in idx.items()}
        v = {name: rec.X[:count, 1, i].copy() for name, i in idx.items()}
        u = {name: rec.U[:count, i].copy() for name, i in idx.items()}
        residual = {edge.name: rec.R[:count, e].copy() for e, edge in enumerate(graph.edges)}
        return SimulationResult.from_recording(
            time=times[ks].copy(),
            q=q,
            v=v,
            u=u,
            residual=residual,
            leader=graph.leader,
            leader_reference=ref_p[ks].copy(),
            leader_velocity_reference=ref_v[ks].copy(),
            lyapunov=None if rec.V is None else rec.V[:count].copy(),
            status=status,
            stop_reason=reason,
            settings=run_settings(settings, self.controller, "fast", backend=self.backend),
        )


@dataclass
class _Records:
    """Preallocated recording arrays (robots in breadth-first order); ``count`` rows are filled."""

    k: np.ndarray
    X: np.ndarray
    U: np.ndarray
    R: np.ndarray
    V: np.ndarray | None
    count: int = 0

    def append(self, k: int, X: np.ndarray, U: np.ndarray, R: np.ndarray, lyapunov: float | None = None) -> None:
        c = self.count
        self.k[c] = k
        self.X[c] = X
        self.U[c] = U
        self.R[c] = R
        if self.V is not None:
            self.V[c] = lyapunov
        self.count = c + 1


def simulate_fast(
    controller: FormationController,
    settings: SimulationSettings,
    initial: Mapping[str, RobotState] | None = None,
    *,
    observers: Sequence[Observer] = (),
    num_threads: int = 1,
    backend: str = "auto",
) -> SimulationResult:
    """:func:`formation.simulation.simulate` with all robots at once (see the module docstring).

    Same arguments, same :class:`SimulationResult` (array names,
    shapes, status and stop reason on divergence or Ctrl-C). Under
    :class:`FormationRegulation`, :class:`FormationTracking` or
    :class:`DelayedFormationTracking`; the compiled backend takes any arms with
    joint-synchronisation and frame-position edges, the NumPy one robots that
    share one ``pin.Model`` with joint-synchronisation edges (see ``backend`` in
    :class:`FastFormation`). Other constraints stay on the general path.

    Raises:
        FastPathUnsupportedError: the formation or controller is outside the fast path.
        SimulationSettingsError: an initial state is missing.
    """
    return FastFormation(controller, num_threads=num_threads, backend=backend).run(settings, initial, observers)
