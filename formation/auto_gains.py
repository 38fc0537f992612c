"""Gains derived from the robots' models and the control period, and a sampled-data pre-check.

The paper's laws (eqs. 11, 13, 28-35, 46) are continuous-time; they run
sampled, with the torque held over each control period Δt
(:mod:`formation.simulation`). A gain that is right for one arm is wrong for
another: a damping that suits a UR10 shoulder (11 kg·m²) makes an SO-101
wrist (1e-5 kg·m²) diverge in one sample. This module derives every gain from
what each loop actually sees, and checks given gains against the bounds the
zero-order hold (ZOH) imposes. The rule and its reasoning are in
``docs/gains.md``; in short, with ``ω_s = 2π/Δt``:

* inner (damping) rate ``ω_B = ω_s / N`` (``N = 20`` samples per period of the
  fastest loop): each robot's damping ``B_i = diag(c_i / (H_i⁻¹)_jj)``, with
  ``c_i`` chosen so that ``λ_max(H_i⁻¹ B_i) = ω_B`` exactly;
* outer rate ``ω_o = ω_B / S`` (``S = 10``, the separation of the cascade):
  ``λ = ω_o`` (eq. 28), ``ε_i = ω_o / λ_max(J_li J_liᵀ)`` (eq. 32/46),
  ``β_i = (ω_o/2) / λ_max(J_iᵀ J_i)`` (eqs. 29/33), regulation's leader
  stiffness ``A_L = α B_team`` (eq. 11; ``B_team`` the damping of the whole
  formation dragged along, ``α = ω_o`` or less, see
  :func:`derived_leader_stiffness`);
* edge gains from the edge's damping mobility ``M_e = M_i + M_j``,
  ``M_i = J_ij B_i⁻¹ J_ijᵀ`` (how fast the residual moves through the dampers
  per unit of ``K Δf``): under tracking one scalar ``k = min_e ω_o / λ_max(M_e)``
  shared by every edge (what Theorem 2's proof needs, eq. 42), or per edge
  when the edges mix units; under regulation ``K_e = α (M_i⁻¹ + M_j⁻¹)``, so
  that both ends' springs relax at ``ω_o`` (:func:`derived_matrix_edge_gain`).

The bounds, each exact for the 1-DOF loop it comes from (``docs/gains.md``
derives them):

* damping, per joint: ``b_j < (2 − r_i Δt) / (Δt (H_i⁻¹)_jj)``, and per robot
  ``(λ_max(H_i⁻¹ B_i) + r_i) Δt < 2``, where ``r_i`` is the robot's outer rate
  (``λ``, or ``β_i λ_max(J_iᵀJ_i) + ε_i λ_max(J_li J_liᵀ)``; 0 in regulation);
* edge stiffness: ``ρ(M_e K_e) Δt < 2 − r Δt`` (``r`` the larger outer rate of
  the edge's two robots); regulation's ``A_L``: ``ρ(B_L⁻¹ A_L) Δt < 2``.

Units: ``B`` N·m·s/rad (N·s/m for prismatic joints), ``K`` N·m/rad on joint
rows and N/m on task-space rows, ``A_L`` N·m/rad, ``λ``, ``ε`` (joint rows),
``β`` (joint rows), rates ``ω`` 1/s, ``Δt`` s.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike

from .control.base import RobotState
from .errors import GainError, list_choices
from .gains import gain_matrix
from .graph import Edge, FormationGraph

CONTROLLERS = ("regulation", "tracking", "delayed")

#: Written in place of a number, a gain is derived (as is leaving it out).
AUTO = "auto"


@dataclass(frozen=True)
class GainRule:
    """The two numbers the derivation rests on.

    Attributes:
        samples_per_period: ``N``: the fastest (damping) loop's rate is
            ``ω_B = 2π / (N Δt)``, so that each of its time constants spans
            ``N/2π ≈ 3`` samples at N = 20 (a loop pole at ``1 − ω_B Δt = 0.69``,
            6.4 times inside the ZOH limit ``ω Δt < 2``).
        separation: ``S``: the outer loops (λ, β, ε, the edges' springs) run
            ``S`` times slower than the damping loop, ``ω_o = ω_B / S``, so the
            cascade's inner loop has settled before the outer ones act, and
            the one-sample delay of eq. 46 costs a phase of only ``ω_o Δt``.
    """

    samples_per_period: float = 20.0
    separation: float = 10.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.samples_per_period) and self.samples_per_period > np.pi):
            raise GainError(
                f"samples_per_period must exceed π (ω_B Δt < 2), got {self.samples_per_period!r}"
            )
        if not (np.isfinite(self.separation) and self.separation >= 1.0):
            raise GainError(f"separation must be >= 1, got {self.separation!r}")

    def inner_rate(self, control_period: float) -> float:
        """``ω_B = 2π / (N Δt)``, 1/s."""
        return 2.0 * np.pi / (self.samples_per_period * control_period)

    def outer_rate(self, control_period: float) -> float:
        """``ω_o = ω_B / S``, 1/s."""
        return self.inner_rate(control_period) / self.separation


# -- the 1-DOF bounds -------------------------------------------------------------------


def zoh_damping_limit(mass: float, control_period: float, outer_rate: float = 0.0) -> float:
    """The largest damping b (N·m·s/rad) the sampled loop ``m v̇ = −b v(t_k)`` tolerates.

    The plant integrates a torque held over ``[t_k, t_k + Δt)``; with
    ``u_k = −b v_k`` the velocity after one period is exactly
    ``v_{k+1} = (1 − b Δt / m) v_k``, stable iff ``b Δt / m < 2``. Under the
    tracking laws the nominal acceleration ``H q̈_r = −H r ė`` adds ``m r`` to
    the damping (``r`` = λ at the leader, β + ε at a synchronised follower), and
    the condition (Jury's, on the double integrator with damping ``m r + b``
    and stiffness ``b r``) becomes ``(r + b/m) Δt < 2``. Returns
    ``(2 − r Δt) m / Δt`` (≤ 0 when ``r Δt ≥ 2``: no damping is stable).
    """
    return (2.0 - outer_rate * control_period) * mass / control_period


def zoh_stiffness_limit(damping: float, control_period: float, outer_rate: float = 0.0) -> float:
    """The largest stiffness k (N·m/rad) the sampled loop ``m ẍ = −b ẋ(t_k) − k x(t_k)`` tolerates.

    Held over one period, the exact discrete map of the double integrator
    has ``trace = 2 − a − c/2`` and ``det = 1 − a + c/2`` with ``a = b Δt/m``,
    ``c = k Δt²/m``; Jury's conditions reduce to ``a < 2`` and ``c < 2a``, i.e.
    ``k Δt < 2 b``: the mass drops out, the damping alone limits the
    stiffness. With the tracking laws' outer rate ``r`` the condition is
    ``k Δt < b (2 − r Δt) + 2 r m``; this returns the part that does not need
    the mass, ``b (2 − r Δt) / Δt`` (conservative).
    """
    return damping * (2.0 - outer_rate * control_period) / control_period


# -- results ----------------------------------------------------------------------------


@dataclass(frozen=True)
class DerivedGains:
    """Every gain of a formation, with where each one came from.

    Attributes:
        controller: ``"regulation"``, ``"tracking"`` or ``"delayed"``.
        control_period: Δt, s.
        damping: ``B_i`` per robot, shape (n_i,) (a diagonal matrix), N·m·s/rad.
        lam: ``λ`` (1/s), eq. 28 (tracking; also recorded under regulation).
        beta: ``β_i`` per robot, eqs. 29/33 (1/s on joint rows; 1/(m²·s) per
            rad² on task-space rows).
        epsilon: ``ε_i`` per follower, eq. 32/46 (same units as β).
        leader_stiffness: ``A_L`` (n_L, n_L), N·m/rad, eq. 11 (regulation).
        edge_gains: ``K_e`` by edge name: a 0-d array (the scalar of ``K_e I``) or an
            (m, m) SPD matrix, N·m/rad on joint rows, N/m on task-space rows.
        posture_gain: ``k_n`` (1/s) for redundant followers' null-space task.
        inner_rate: ``ω_B``, 1/s; outer_rate: ``ω_o``, 1/s.
        inertia_damping: ``γ_i`` per robot, 1/s: where it is > 0 the robot's damping is
            ``γ_i H_i(q)``, re-evaluated at every sample (``damping_shape="inertia"``), and
            :attr:`damping` is then only the constant rule's value at the initial state (what
            ``damping_shape="constant"`` would use), kept for comparison; 0: ``damping`` is used.
        reasons: one line per gain (keys ``"damping/<robot>"``, ``"lam"``,
            ``"beta/<robot>"``, ``"epsilon/<robot>"``, ``"leader_stiffness"``,
            ``"edge/<i-j>"``, ``"posture_gain"``): the bound or rule it came from,
            or "given".
    """

    controller: str
    control_period: float
    damping: Mapping[str, np.ndarray]
    lam: float
    beta: Mapping[str, float]
    epsilon: Mapping[str, float]
    leader_stiffness: np.ndarray
    edge_gains: Mapping[str, np.ndarray]
    posture_gain: float
    inner_rate: float
    outer_rate: float
    reasons: Mapping[str, str] = field(default_factory=dict)
    inertia_damping: Mapping[str, float] = field(default_factory=dict)

    def damping_matrix(self, name: str, inertia: np.ndarray) -> np.ndarray:
        """Robot ``name``'s damping ``B_i(q)`` (n, n), N·m·s/rad, at a configuration of inertia ``H_i(q)``."""
        rate = float(self.inertia_damping.get(name, 0.0))
        if rate > 0.0:
            return rate * np.asarray(inertia, dtype=float)
        return gain_matrix(np.asarray(self.damping[name], dtype=float), inertia.shape[0], f"damping of robot {name!r}")

    def with_gains(self, *, damping=None, lam=None, beta=None, epsilon=None, edge_gains=None) -> DerivedGains:
        """A copy with some gains replaced (``damping``/``beta``/``epsilon``/``edge_gains``: partial mappings).

        Nothing is re-derived: this is how to write down *given* gains for
        :func:`stability_margins`.
        """
        def merged(old, new, kind):
            if new is None:
                return old
            out = dict(old)
            for key, value in new.items():
                if key not in old:
                    raise GainError(f"{kind}: unknown name {key!r}; names: {list_choices(old)}")
                out[key] = np.asarray(value, dtype=float) if kind in ("damping", "edge") else float(value)
            return MappingProxyType(out)

        reasons = dict(self.reasons)
        for kind, new in (("damping", damping), ("beta", beta), ("epsilon", epsilon), ("edge", edge_gains)):
            for key in new or ():
                reasons[f"{kind}/{key}"] = "given"
        if lam is not None:
            reasons["lam"] = "given"
        shaped = {name: (0.0 if name in (damping or {}) else rate) for name, rate in self.inertia_damping.items()}
        return replace(
            self,
            inertia_damping=MappingProxyType(shaped),
            damping=merged(self.damping, damping, "damping"),
            lam=self.lam if lam is None else float(lam),
            beta=merged(self.beta, beta, "beta"),
            epsilon=merged(self.epsilon, epsilon, "epsilon"),
            edge_gains=merged(self.edge_gains, edge_gains, "edge"),
            reasons=MappingProxyType(reasons),
        )

    def graph(self, graph: FormationGraph) -> FormationGraph:
        """``graph`` rebuilt with these edge gains (the robots are shared, not copied)."""
        edges = [Edge(e.i, e.j, e.constraint, self.edge_gains[e.name]) for e in graph.edges]
        return FormationGraph(list(graph.robots.values()), edges, graph.leader)

    def controller_kwargs(self) -> dict:
        """Keyword arguments for the controller class of :attr:`controller` (besides graph and reference)."""
        shaped = {name: rate for name, rate in self.inertia_damping.items() if rate > 0.0}
        damping = {name: np.asarray(b) for name, b in self.damping.items() if name not in shaped}
        extra = {"inertia_damping": shaped} if shaped else {}
        if self.controller == "regulation":
            return {"damping": damping, "leader_stiffness": np.asarray(self.leader_stiffness), **extra}
        return {
            **extra,
            "damping": damping,
            "lam": self.lam,
            "beta": dict(self.beta),
            "epsilon": dict(self.epsilon),
            "posture_gain": self.posture_gain,
        }


@dataclass(frozen=True)
class MarginViolation:
    """One gain outside a sampled-data bound at the initial state.

    Attributes:
        subject: what it is about, e.g. ``"robot 'so' joint 'shoulder_pan'"``, ``"edge 'a-b'"``.
        gain: which gain (``"damping B"``, ``"edge gain K"``, ...).
        value: the gain given (for a matrix, the number the bound applies to).
        bound: the largest value that is stable (strictly below it passes).
        passing_value: a value that passes (the derived one when that is below the bound).
        unit: the unit of the three numbers.
        message: the whole story in one line.
    """

    subject: str
    gain: str
    value: float
    bound: float
    passing_value: float
    unit: str
    message: str

    def __str__(self) -> str:
        return self.message


# -- the derivation ---------------------------------------------------------------------


def _finite(function):
    """``function`` with NumPy's overflow and invalid operations raised, as a :class:`GainError` (never a warning)."""

    @functools.wraps(function)
    def checked(*args, **kwargs):
        try:
            with np.errstate(over="raise", invalid="raise"):
                return function(*args, **kwargs)
        except FloatingPointError as error:
            raise GainError(f"the gains are too large for the sampled-data arithmetic ({error})") from None

    return checked


@_finite
def derive_gains(
    graph: FormationGraph,
    control_period: float,
    *,
    controller: str = "tracking",
    initial_states: Mapping[str, RobotState | ArrayLike] | None = None,
    rule: GainRule = GainRule(),
    damping: Mapping[str, ArrayLike] | None = None,
    lam: float | str | None = None,
    beta: float | str | Mapping[str, float | str] | None = None,
    epsilon: float | str | Mapping[str, float | str] | None = None,
    edge_gains: Mapping[str, float | str] | None = None,
    edge_gain_form: str = "auto",
    damping_shape: str = "constant",
) -> DerivedGains:
    """Derive every gain from the models at the initial state and the control period.

    Args:
        graph: the formation (its edges' own gains are ignored: they are derived).
        control_period: Δt, s.
        controller: ``"regulation"`` (eqs. 11, 13), ``"tracking"`` (eqs. 28-35) or
            ``"delayed"`` (eq. 46).
        initial_states: per robot a :class:`RobotState` or its ``q`` (rad); the
            models are evaluated there; robots not named at q = 0.
        rule: ``N`` and ``S`` of :class:`GainRule`.
        damping: explicit damping by robot name: a scalar, or one entry per joint
            where ``None``, NaN or ``"auto"`` keeps that joint derived.
        lam, beta, epsilon: explicit values (β, ε: for all robots or by name);
            ``None`` or ``"auto"`` derives them.
        edge_gains: explicit scalar edge gains by edge name ``"i-j"``.
        edge_gain_form: ``"shared"``: one scalar ``K_e = k I`` on every edge, the
            smallest derived one (what Theorem 2's proof needs, eq. 42; all edges
            must have rows of one unit); ``"per_edge"``: each edge its own scalar
            ``ω_o/λ_max(M_e)``; ``"matrix"``: ``K_e = α (M_i⁻¹ + M_j⁻¹)``, both ends'
            springs at ω_o or faster (SPD, covered by Theorem 1). ``"auto"``: ``"matrix"`` for
            regulation; for tracking ``"shared"`` when all edges have one unit,
            else ``"per_edge"``.
        damping_shape: ``"inertia"``: a robot whose damping is wholly derived gets
            ``B_i(q) = ω_B H_i(q)`` (:attr:`DerivedGains.inertia_damping`), which keeps
            ``λ(H⁻¹B) = ω_B`` at every configuration the run visits, the root's coordinates
            included; ``"constant"``: ``b_j = c_i/(H⁻¹)_jj`` at the initial state, held for the run
            (the rule robots with some damping given always get).

    Raises:
        GainError: unknown controller, robot or edge name, a bad explicit value,
            or a shared gain over edges of different units.
    """
    if controller not in CONTROLLERS:
        raise GainError(f"unknown controller {controller!r}; valid: {list_choices(CONTROLLERS)}")
    dt = _period(control_period)
    tracking = controller != "regulation"
    states = _states(graph, initial_states)
    inertia = {name: robot.mass_matrix(states[name].q) for name, robot in graph.robots.items()}
    for name, matrix in inertia.items():
        _require_positive_definite(matrix, name)
    jac = _edge_jacobians(graph, states)
    w_b, w_o = rule.inner_rate(dt), rule.outer_rate(dt)
    reasons: dict[str, str] = {}

    # λ, β, ε: outer-loop rates ω_o, normalised by the Jacobians they multiply.
    lam_value, lam_reason = _explicit_scalar(lam, "lam")
    if lam_value is None:
        lam_value, lam_reason = w_o, f"ω_o = ω_B/S = {w_o:.4g} 1/s"
    reasons["lam"] = lam_reason
    beta_values, epsilon_values = {}, {}
    for name in graph.robot_names:
        given, why = _explicit_scalar(_pick(beta, name, graph, "beta"), f"beta of robot {name!r}")
        if given is None and not graph.incident(name):
            given, why = 0.5 * w_o, f"ω_o/2 = {0.5 * w_o:.4g} 1/s (no edges: β multiplies nothing)"
        elif given is None:
            spread = _largest_eig(_stacked_gram(graph, jac, name))
            given, why = 0.5 * w_o / spread, f"(ω_o/2)/λ_max(J_iᵀJ_i) = {0.5 * w_o:.4g}/{spread:.4g}"
        beta_values[name], reasons[f"beta/{name}"] = given, why
        if not tracking or name == graph.leader:
            continue
        given, why = _explicit_scalar(_pick(epsilon, name, graph, "epsilon"), f"epsilon of robot {name!r}")
        if given is None:
            spread = _largest_eig(_parent_gram(graph, jac, name))
            given, why = w_o / spread, f"ω_o/λ_max(J_li J_liᵀ) = {w_o:.4g}/{spread:.4g}"
        epsilon_values[name], reasons[f"epsilon/{name}"] = given, why

    # B_i: per joint ∝ 1/(H⁻¹)_jj, scaled so that λ_max(H⁻¹B) = ω_B.
    damping_values = {}
    explicit_damping = dict(damping or {})
    unknown = [name for name in explicit_damping if name not in graph.robots]
    if unknown:
        raise GainError(f"damping names unknown robots {list_choices(unknown)}; robots: {list_choices(graph.robot_names)}")
    if damping_shape not in DAMPING_SHAPES:
        raise GainError(f"unknown damping_shape {damping_shape!r}; valid: {list_choices(DAMPING_SHAPES)}")
    inertia_rates: dict[str, float] = {}
    for name, robot in graph.robots.items():
        derived = derived_damping(inertia[name], w_b)
        given = _explicit_vector(explicit_damping.get(name), robot.n, f"damping of robot {name!r}")
        mixed = np.where(np.isnan(given), derived, given)
        damping_values[name] = mixed
        inertia_rates[name] = w_b if damping_shape == "inertia" and np.all(np.isnan(given)) else 0.0
        if inertia_rates[name]:
            reasons[f"damping/{name}"] = f"B(q) = ω_B H(q), ω_B = {w_b:.4g} 1/s, at every sample: λ(H⁻¹B) = ω_B along the motion"
        elif np.all(np.isnan(given)):
            reasons[f"damping/{name}"] = f"λ_max(H⁻¹B) = ω_B = {w_b:.4g} 1/s, b_j ∝ 1/(H⁻¹)_jj"
        else:
            reasons[f"damping/{name}"] = "given" if not np.any(np.isnan(given)) else "given, the rest derived"

    # what the outer gains see of each robot's damping: B_i at the initial state (a matrix where shaped)
    acting = {name: inertia_rates[name] * inertia[name] if inertia_rates[name] else damping_values[name] for name in graph.robot_names}

    # A_L (regulation): it drags the whole formation, so it is scaled on the team's damping.
    leader_stiffness, reasons["leader_stiffness"] = derived_leader_stiffness(graph, jac, acting, w_o, w_b)

    # K_e: the edge's spring relaxes through the dampers at ω_o.
    form = _edge_form(edge_gain_form, controller, graph)
    gains, explicit_edges = {}, dict(edge_gains or {})
    names = [edge.name for edge in graph.edges]
    unknown = [key for key in explicit_edges if key not in names]
    if unknown:
        raise GainError(f"edge_gains name unknown edges {list_choices(unknown)}; edges: {list_choices(names)}")
    derived_scalars = {}
    for index, edge in enumerate(graph.edges):
        mobility = _edge_mobility(jac[index], acting[edge.i], acting[edge.j])
        spread = _largest_eig(mobility)
        derived_scalars[edge.name] = w_o / spread
        if form == "matrix":
            value, why = derived_matrix_edge_gain(jac[index], acting[edge.i], acting[edge.j], w_o, w_b)
        else:
            value = np.asarray(w_o / spread)
            why = f"ω_o/λ_max(M_e) = {w_o:.4g}/{spread:.4g}"
        gains[edge.name], reasons[f"edge/{edge.name}"] = value, why
    if form == "shared" and graph.edges:
        smallest = min(derived_scalars.values())
        for edge in graph.edges:
            gains[edge.name] = np.asarray(smallest)
            reasons[f"edge/{edge.name}"] = f"one shared K = min_e ω_o/λ_max(M_e) = {smallest:.4g} (Theorem 2, eq. 42)"
    for key, item in explicit_edges.items():
        given, _ = _explicit_scalar(item, f"gain of edge {key!r}")
        if given is not None:
            gains[key], reasons[f"edge/{key}"] = np.asarray(given), "given"
    reasons["posture_gain"] = f"ω_o/2 = {0.5 * w_o:.4g} 1/s"

    return DerivedGains(
        controller=controller,
        control_period=dt,
        damping=MappingProxyType(damping_values),
        lam=float(lam_value),
        beta=MappingProxyType(beta_values),
        epsilon=MappingProxyType(epsilon_values),
        leader_stiffness=leader_stiffness,
        edge_gains=MappingProxyType(gains),
        posture_gain=0.5 * w_o,
        inner_rate=w_b,
        outer_rate=w_o,
        reasons=MappingProxyType(reasons),
        inertia_damping=MappingProxyType(inertia_rates),
    )


EDGE_GAIN_FORMS = ("auto", "shared", "per_edge", "matrix")
DAMPING_SHAPES = ("inertia", "constant")


def _edge_form(form: str, controller: str, graph: FormationGraph) -> str:
    if form not in EDGE_GAIN_FORMS:
        raise GainError(f"unknown edge_gain_form {form!r}; valid: {list_choices(EDGE_GAIN_FORMS)}")
    units = {edge.constraint.unit for edge in graph.edges}
    if form == "shared" and len(units) > 1:
        raise GainError(
            f"edge_gain_form 'shared': one scalar K for edges in different units "
            f"({list_choices(sorted(units))}) has no meaning"
        )
    if form != "auto":
        return form
    if controller == "regulation":
        return "matrix"
    return "shared" if len(units) <= 1 else "per_edge"


def derived_leader_stiffness(graph, jac, damping, outer_rate, inner_rate) -> tuple[np.ndarray, str]:
    """Regulation's ``A_L`` (n_L, n_L), N·m/rad: ``α B_team``, and why.

    ``A_L`` pulls the leader to its goal, and the edges drag every follower
    along: in the formation's rigid mode (every ``Δf`` held at 0) the leader's
    velocity ``q̇_L`` moves each robot at ``T_i q̇_L`` and the dampers dissipate
    ``q̇_Lᵀ B_team q̇_L``, ``B_team = Σ_i T_iᵀ B_i T_i``. With ``T_L = I`` and, down
    the breadth-first tree from the leader, the least-dissipation motion that
    keeps a child's edge rate at zero, ``T_c = −B_c⁻¹ J_cpᵀ (J_cp B_c⁻¹ J_cpᵀ)⁻¹ J_pc T_p``
    (the quasi-static response of a damped joint to a spring force). That mode
    relaxes at ``α`` when ``A_L = α B_team``; ``α = ω_o``, unless the leader's own
    sampled loop (over one period only its own dampers act) would then exceed
    the inner rate, ``ρ(B_L⁻¹ A_L) ≤ ω_B``.
    """
    leader = graph.leader
    maps = {leader: np.eye(graph.robots[leader].n)}
    team = _as_matrix(damping[leader]).astype(float)
    queue = [leader]
    while queue:
        parent = queue.pop(0)
        for incidence in graph.incident(parent):
            child = incidence.other
            if child in maps:
                continue
            j_parent = jac[incidence.edge][incidence.side]
            j_child = jac[incidence.edge][1 - incidence.side]
            b = np.asarray(damping[child], dtype=float)
            weighted = (j_child / b).T if b.ndim == 1 else np.linalg.solve(b, j_child.T)  # B_c⁻¹ J_cpᵀ
            maps[child] = -weighted @ (np.linalg.pinv(j_child @ weighted) @ (j_parent @ maps[parent]))
            team += maps[child].T @ (b[:, None] * maps[child] if b.ndim == 1 else b @ maps[child])
            queue.append(child)
    team = 0.5 * (team + team.T)
    b_leader = np.asarray(damping[leader], dtype=float)
    scaled = team / b_leader[:, None] if b_leader.ndim == 1 else np.linalg.solve(b_leader, team)  # B_L⁻¹ B_team
    ratio = float(np.max(np.real(np.linalg.eigvals(scaled))))
    alpha = min(outer_rate, inner_rate / ratio)
    capped = "" if alpha == outer_rate else f", capped by ρ(B_L⁻¹A_L) ≤ ω_B = {inner_rate:.4g} 1/s"
    return alpha * team, f"α B_team, α = {alpha:.4g} 1/s (ρ(B_L⁻¹B_team) = {ratio:.3g}){capped}"


def derived_matrix_edge_gain(jacobians, damping_i, damping_j, outer_rate, inner_rate) -> tuple[np.ndarray, str]:
    """``K_e = α (M_i⁻¹ + M_j⁻¹)`` (m, m), and why: each end's spring relaxes at ``α`` or faster.

    ``M_i = J_ij B_i⁻¹ J_ijᵀ`` is how fast end i's residual moves per unit of
    ``K Δf`` through its dampers. Under regulation the spring is the only thing
    that moves a follower, so the less mobile (more damped) end must relax at
    ``ω_o`` too: ``M_i K_e = α (I + M_i M_j⁻¹) ⪰ α``. The relative mode then runs at
    ``ρ(M_e K_e)``, ``M_e = M_i + M_j``, which is capped at the inner rate ``ω_B``.
    """
    ends = [_edge_mobility(((jacobian,),), (damping,)) for jacobian, damping in zip(jacobians, (damping_i, damping_j))]
    mobility = ends[0] + ends[1]
    if all(_well_conditioned(end) for end in ends):
        stiffness = sum(np.linalg.inv(end) for end in ends)
    elif _well_conditioned(mobility):  # one end cannot move some residual row: the relative mode only
        stiffness = np.linalg.inv(mobility)
    else:
        raise GainError(
            "an edge's residual has a direction neither robot can move at the initial state "
            "(both Jacobians lose rank): no gain acts along it; constrain fewer axes or start elsewhere"
        )
    rate = float(np.max(np.real(np.linalg.eigvals(mobility @ stiffness))))
    alpha = min(outer_rate, inner_rate / rate)
    capped = "" if alpha == outer_rate else f", capped by ρ(M_e K_e) ≤ ω_B = {inner_rate:.4g} 1/s"
    value = alpha * 0.5 * (stiffness + stiffness.T)
    return value, f"α (M_i⁻¹ + M_j⁻¹), α = {alpha:.4g} 1/s (ρ(M_e K_e) = {alpha * rate:.4g} 1/s){capped}"


def derived_damping(inertia: np.ndarray, rate: float) -> np.ndarray:
    """Per-joint damping (n,) with ``b_j ∝ 1/(H⁻¹)_jj`` and ``λ_max(H⁻¹ B) = rate``.

    ``1/(H⁻¹)_jj`` is the inertia joint j presents when the other joints are
    free (they are: each is driven by its own torque), the one its own damping
    loop sees; ``H_jj`` would be the inertia with the others locked, larger. With
    ``B = c diag(H⁻¹)⁻¹``, ``H⁻¹B`` is similar to ``c`` times the correlation
    matrix of ``H⁻¹`` (unit diagonal, largest eigenvalue ρ ∈ [1, n]), so
    ``c = rate / ρ``.
    """
    inverse = np.linalg.inv(inertia)
    scale = 1.0 / np.sqrt(np.diag(inverse))
    correlation = scale[:, None] * inverse * scale[None, :]
    rho = float(np.linalg.eigvalsh(correlation)[-1])
    return rate / rho / np.diag(inverse)


def _require_positive_definite(inertia: np.ndarray, name: str) -> None:
    """Every bound here divides by H; a link without mass (no ``<inertial>``) makes it singular."""
    try:
        np.linalg.cholesky(0.5 * (inertia + inertia.T))
        finite = bool(np.all(np.isfinite(np.linalg.inv(inertia))))
    except np.linalg.LinAlgError:
        finite = False
    if not finite:
        raise GainError(
            f"the joint-space inertia H of robot {name!r} is not positive definite at the initial state "
            "(a moving link without mass or inertia in its URDF?): no sampled-data bound can be computed"
        )


# -- the pre-check ----------------------------------------------------------------------


@_finite
def stability_margins(
    graph: FormationGraph,
    gains: DerivedGains,
    control_period: float | None = None,
    initial_states: Mapping[str, RobotState | ArrayLike] | None = None,
    *,
    rule: GainRule = GainRule(),
) -> list[MarginViolation]:
    """The sampled-data bounds the given gains violate at the initial state (empty: all pass).

    Checked, with the robot's outer rate ``r_i`` (tracking: λ at the leader,
    ``β_i λ_max(J_iᵀJ_i) + ε_i λ_max(J_li J_liᵀ)`` at a follower; regulation: 0):

    1. every joint: ``b_j Δt (H⁻¹)_jj < 2 − r_i Δt`` (necessary: ``λ_max(H⁻¹B) ≥ b_j (H⁻¹)_jj``);
    2. every robot: ``(λ_max(H⁻¹ B) + r_i) Δt < 2`` (the damping loop
       ``v_{k+1} = (I − Δt H⁻¹B) v_k``, exact for the linearised loop);
    3. every edge: ``ρ(M_e K_e) Δt < 2 − r Δt``, ``M_e = J_ij B_i⁻¹ J_ijᵀ + J_ji B_j⁻¹ J_jiᵀ``;
    4. regulation's leader: ``ρ(B_L⁻¹ A_L) Δt < 2``.

    ``gains`` are those of :func:`derive_gains` (possibly altered with
    :meth:`DerivedGains.with_gains`). The passing value offered is the derived
    one for the same item (from ``rule``; for an edge, ``ω_o/λ_max(M_e)`` with
    the dampings given) when that passes, else half the bound. A matrix edge
    gain is reported by its scalar equivalent ``ρ(M_e K_e)/λ_max(M_e)``.
    """
    dt = gains.control_period if control_period is None else _period(control_period)
    tracking = gains.controller != "regulation"
    states = _states(graph, initial_states)
    inertias = {name: robot.mass_matrix(states[name].q) for name, robot in graph.robots.items()}
    for name, matrix in inertias.items():
        _require_positive_definite(matrix, name)
    jac = _edge_jacobians(graph, states)

    @functools.cache
    def reference() -> DerivedGains:
        # the derived gains, for the value that passes: only a violation reads them (a run whose gains
        # pass derives nothing more here)
        return derive_gains(graph, dt, controller=gains.controller, initial_states=states, rule=rule)

    outer = _outer_rates(graph, gains, jac) if tracking else {name: 0.0 for name in graph.robot_names}
    acting = {name: gains.damping_matrix(name, inertias[name]) for name in graph.robot_names}
    out: list[MarginViolation] = []
    for name, robot in graph.robots.items():
        inertia = inertias[name]
        inverse = np.linalg.inv(inertia)
        b_matrix = gains.damping_matrix(name, inertia)
        shaped = gains.inertia_damping.get(name, 0.0) > 0.0
        headroom = 2.0 - outer[name] * dt
        if headroom <= 0.0:
            out.append(_violation(
                f"robot {name!r}", "outer rate (λ, β, ε)", outer[name], 2.0 / dt,
                _outer_rates(graph, reference(), jac)[name], "1/s",
                "no damping is stable when the outer rate r reaches 2/Δt",
            ))
            continue
        diagonal = np.diag(inverse)
        for j, joint in enumerate(() if shaped else robot.joint_names):  # (a bound for a diagonal B)
            value = float(b_matrix[j, j])
            bound = headroom / (dt * diagonal[j])
            if not value < bound:
                passing = float(reference().damping[name][j])
                out.append(_violation(
                    f"robot {name!r} joint {joint!r}", "damping B", value, bound,
                    passing if passing < bound else 0.5 * bound, "N·m·s/rad",
                    f"ZOH bound (2 − rΔt)/(Δt (H⁻¹)_jj), 1/(H⁻¹)_jj = {1.0 / diagonal[j]:.3g} kg·m², "
                    f"Δt = {dt:g} s",
                ))
        rate = float(np.max(np.real(np.linalg.eigvals(inverse @ b_matrix))))
        bound = headroom / dt
        if not rate < bound and not any(v.subject.startswith(f"robot {name!r} joint") for v in out):
            out.append(_violation(
                f"robot {name!r}", "damping rate λ_max(H⁻¹B)", rate, bound,
                reference().inner_rate, "1/s", f"ZOH bound (2 − rΔt)/Δt, Δt = {dt:g} s; scale B down by {rate / (0.5 * bound):.3g}",
            ))
    for index, edge in enumerate(graph.edges):
        mobility = _edge_mobility(jac[index], acting[edge.i], acting[edge.j])
        k = np.asarray(gains.edge_gains[edge.name], dtype=float)
        k_matrix = float(k.item()) * np.eye(mobility.shape[0]) if k.size == 1 else gain_matrix(k, mobility.shape[0], f"gain of edge {edge.name!r}")
        rate = float(np.max(np.real(np.linalg.eigvals(mobility @ k_matrix))))
        headroom = 2.0 - max(outer[edge.i], outer[edge.j]) * dt
        if headroom <= 0.0:  # an end's outer rate leaves no stable stiffness: reported as that robot's violation
            continue
        spread = _largest_eig(mobility)
        bound_k = headroom / (dt * spread)  # in units of K, for a scalar gain
        if not rate * dt < headroom:
            value = float(k.item()) if k.size == 1 else rate / spread  # a matrix: its scalar equivalent
            passing = reference().outer_rate / spread  # the per-edge rule, with the dampings given
            unit = "N/m" if edge.constraint.unit == "m" else "N·m/rad" if edge.constraint.unit == "rad" else "N/m, N·m/rad"
            out.append(_violation(
                f"edge {edge.name!r}", "edge gain K", value, bound_k,
                passing if passing < bound_k else 0.5 * bound_k, unit,
                f"ZOH bound (2 − rΔt)/(Δt λ_max(M_e)), M_e = Σ_ends J B⁻¹ Jᵀ, Δt = {dt:g} s",
            ))
    if not tracking:
        leader = graph.leader
        b_matrix = acting[leader]
        a_matrix = gain_matrix(gains.leader_stiffness, graph.robots[leader].n, "leader stiffness")
        rate = float(np.max(np.real(np.linalg.eigvals(np.linalg.solve(b_matrix, a_matrix)))))
        if not rate * dt < 2.0:
            out.append(_violation(
                f"robot {leader!r}", "leader stiffness rate λ_max(B_L⁻¹A_L)", rate, 2.0 / dt,
                reference().outer_rate, "1/s", f"ZOH bound 2/Δt, Δt = {dt:g} s",
            ))
    return out


def _violation(subject, gain, value, bound, passing, unit, why) -> MarginViolation:
    message = (
        f"{subject}: {gain} = {value:.4g} {unit} exceeds its bound {bound:.4g} {unit} "
        f"({why}); {passing:.4g} {unit} passes"
    )
    return MarginViolation(subject, gain, float(value), float(bound), float(passing), unit, message)


def _outer_rates(graph: FormationGraph, gains: DerivedGains, jac) -> dict[str, float]:
    """``r_i``: the rate the tracking laws' reference terms add to robot i's damping loop (1/s)."""
    rates = {}
    for name in graph.robot_names:
        rate = gains.beta[name] * _largest_eig(_stacked_gram(graph, jac, name)) if graph.incident(name) else 0.0
        if name == graph.leader:
            rate += gains.lam
        else:
            rate += gains.epsilon[name] * _largest_eig(_parent_gram(graph, jac, name))
        rates[name] = float(rate)
    return rates


# -- helpers ----------------------------------------------------------------------------


def _period(control_period: float) -> float:
    value = float(control_period)
    if not (np.isfinite(value) and value > 0.0):
        raise GainError(f"control_period must be a positive number of seconds, got {control_period!r}")
    return value


def _states(graph: FormationGraph, given) -> dict[str, RobotState]:
    states = {}
    for name, robot in graph.robots.items():
        item = (given or {}).get(name)
        q = robot.neutral() if item is None else np.asarray(item.q if isinstance(item, RobotState) else item, dtype=float)
        if q.shape != (robot.nq,):  # (a root's configuration has more coordinates than its velocity: nq ≥ n)
            raise GainError(f"initial q of robot {name!r} must have {robot.nq} entries, got shape {q.shape}")
        states[name] = RobotState(q, np.zeros(robot.n))
    return states


def _edge_jacobians(graph: FormationGraph, states) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for index, edge in enumerate(graph.edges):
        robot_i, robot_j = graph.edge_robots(index)
        out.append(edge.constraint.jacobians(robot_i, states[edge.i].q, robot_j, states[edge.j].q))
    return out


def _stacked_gram(graph: FormationGraph, jac, name: str) -> np.ndarray:
    """``J_iᵀ J_i = Σ_j J_ijᵀ J_ij`` over robot ``name``'s edges (eqs. 8-9), shape (n_i, n_i)."""
    n = graph.robots[name].n
    gram = np.zeros((n, n))
    for incidence in graph.incident(name):
        own = jac[incidence.edge][incidence.side]
        gram += own.T @ own
    return gram


def _parent_gram(graph: FormationGraph, jac, name: str) -> np.ndarray:
    """``J_li J_liᵀ``: the parent's Jacobian of the edge to ``name`` (eq. 32/46), shape (m, m)."""
    incidence = graph.parent_incidence(name)
    parent_side = jac[incidence.edge][1 - incidence.side]
    return parent_side @ parent_side.T


def _edge_mobility(jacobians, *dampings) -> np.ndarray:
    """``M_e = J_ij B_i⁻¹ J_ijᵀ + J_ji B_j⁻¹ J_jiᵀ``, shape (m, m): residual rate per unit of K Δf.

    In the damping-dominated regime each end moves at ``q̇ = −B⁻¹ Jᵀ K Δf``, so
    ``ḟ = −M_e K Δf``: sampled, ``Δf_{k+1} ≈ (I − Δt M_e K) Δf_k``. With one
    Jacobian and one damping, one end's share ``M_i``.
    """
    if len(dampings) == 1:
        jacobians, dampings = jacobians[0], dampings[0]
    out = 0.0
    for jacobian, damping in zip(jacobians, dampings):
        b = np.asarray(damping, dtype=float)
        b_inverse_jt = (jacobian / b).T if b.ndim <= 1 else np.linalg.solve(b, jacobian.T)
        out = out + jacobian @ b_inverse_jt
    return 0.5 * (out + out.T)


def _as_matrix(damping) -> np.ndarray:
    """A damping given per joint (n,) or as a matrix (n, n), as a matrix."""
    b = np.asarray(damping, dtype=float)
    return np.diag(b) if b.ndim == 1 else b


def _well_conditioned(matrix: np.ndarray) -> bool:
    values = np.linalg.eigvalsh(0.5 * (matrix + matrix.T))
    return bool(values[0] > 1e-9 * values[-1] > 0.0)


def _largest_eig(matrix: np.ndarray) -> float:
    value = float(np.linalg.eigvalsh(0.5 * (matrix + matrix.T))[-1])
    if not value > 0.0:
        raise GainError("a constraint Jacobian vanishes at the initial state: no gain can act through it")
    return value


def _pick(value, name: str, graph: FormationGraph, label: str):
    if isinstance(value, Mapping):
        unknown = [key for key in value if key not in graph.robots]
        if unknown:
            raise GainError(f"{label} names unknown robots {list_choices(unknown)}; robots: {list_choices(graph.robot_names)}")
        return value.get(name)
    return value


def _explicit_scalar(value, label: str) -> tuple[float | None, str]:
    if value is None or (isinstance(value, str) and value == AUTO):
        return None, ""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise GainError(f"{label}: expected a positive number or {AUTO!r}, got {value!r}") from None
    if not (np.isfinite(number) and number > 0.0):
        raise GainError(f"{label}: expected a positive number or {AUTO!r}, got {value!r}")
    return number, "given"


def _explicit_vector(value, size: int, label: str) -> np.ndarray:
    """``value`` as (size,) floats, NaN where the joint is left to the rule."""
    if value is None or (isinstance(value, str) and value == AUTO):
        return np.full(size, np.nan)
    if np.ndim(value) == 0:
        number, _ = _explicit_scalar(value, label)
        return np.full(size, number)
    items = list(value)
    if len(items) != size:
        raise GainError(f"{label}: one entry per joint needs {size} entries, got {len(items)}")
    out = np.empty(size)
    for k, item in enumerate(items):
        number, _ = _explicit_scalar(None if isinstance(item, float) and np.isnan(item) else item, f"{label}, joint {k}")
        out[k] = np.nan if number is None else number
    return out
