"""A scenario's gains: the numbers the file gives, the rest derived (``auto``), and the sampled-data pre-check.

Why here: every gain of a scenario may be left out or written ``auto``
(``controller.damping``, ``lam``, ``beta``, ``epsilon``, ``leader_stiffness``,
each ``edges[k].gain``, per robot ``gains.damping`` / ``beta`` / ``epsilon``, and
single joints of a per-joint damping list). :mod:`formation.auto_gains` derives
them from each robot's model at its initial state and the control period
(the rule: ``docs/gains.md``); numbers written in the file win, per robot and
per joint, exactly as before (a scenario that writes every gain builds the
same controller, bit for bit). Then the given and derived gains together are
checked against the zero-order-hold bounds at the initial state
(:func:`formation.auto_gains.stability_margins`): the violations are what
``formation-run`` warns about before simulating (``--refuse-unstable`` refuses).

Units: B N·m·s/rad (N·s/m on prismatic joints), λ and ε 1/s, K N·m/rad
(joint rows) or N/m (task-space rows), A_L N·m/rad, Δt s.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..auto_gains import DerivedGains, MarginViolation, derive_gains, stability_margins
from ..errors import FormationError, GainError
from ..gains import gain_matrix
from .values import AUTO as AUTO_WORD
from .spec import Scenario


class UnstableGainsError(FormationError):
    """``--refuse-unstable``: the stability pre-check flagged margins, so the run is refused before it starts."""


@dataclass
class ResolvedGains:
    """Every gain the run uses, whether it was given or derived, and what the pre-check found.

    Attributes:
        damping: ``B_i`` by robot, (n_i, n_i) matrices, N·m·s/rad (what the controller gets).
        lam: ``λ_L`` (tracking; as written, or the derived float), 1/s; ``None`` for regulation.
        beta, epsilon: ``β_i``, ``ε_i`` by robot (tracking; ε for followers, and the
            leader's as written when given).
        leader_stiffness: ``A_L`` (regulation), N·m/rad; ``None`` for tracking.
        edge_gains: ``K_e`` by edge name ``"i-j"`` (as written, or derived).
        posture_gain: ``k_n`` (tracking), 1/s: as written, or the rule's for ``auto``.
        inertia_damping: ``γ_i`` (1/s) of the robots whose damping is wholly derived: their
            damping is ``γ_i H_i(q)`` at every sample, and they are not in ``damping``.
        table: the JSON-able record for ``summary.json`` and ``--check``: per robot
            and per edge each gain's ``value``, ``derived`` (per joint for damping)
            and ``rule`` (why that value).
        violations: the margins violated at the initial state (empty: all pass).
        precheck: ``"done"``, or why it could not run.
        derived_at_start: whether the rule was derived, at the initial state (for the
            gains left to ``auto``, or for the pre-check).
    """

    damping: dict[str, np.ndarray]
    lam: Any
    beta: dict[str, float]
    epsilon: dict[str, float]
    leader_stiffness: Any
    edge_gains: dict[str, Any]
    posture_gain: float = 0.0
    inertia_damping: dict[str, float] = field(default_factory=dict)
    table: dict = field(default_factory=dict)
    violations: list[MarginViolation] = field(default_factory=list)
    precheck: str = "done"
    #: the rule was derived (at the initial state): for gains left to auto, or for the pre-check
    derived_at_start: bool = False

    def stability_record(self) -> dict:
        """``summary.json``'s ``stability_check``: every violation with its numbers and its one-line message."""
        return {
            "checked": self.precheck == "done",
            "note": None if self.precheck == "done" else self.precheck,
            "violations": [
                {
                    "subject": v.subject,
                    "gain": v.gain,
                    "value": v.value,
                    "bound": v.bound,
                    "passing_value": v.passing_value,
                    "unit": v.unit,
                    "message": v.message,
                }
                for v in self.violations
            ],
        }


def _is_auto(value: Any) -> bool:
    return isinstance(value, str) and value == AUTO_WORD


def _is_matrix(value: Any) -> bool:
    return isinstance(value, tuple) and bool(value) and isinstance(value[0], tuple)


def _plain(value: Any) -> Any:
    """A gain as JSON: a number, a per-joint list (a diagonal matrix) or rows."""
    array = np.asarray(value, dtype=float)
    if array.ndim == 2 and np.array_equal(array, np.diag(np.diag(array))):
        return np.diag(array).tolist()
    return float(array) if array.ndim == 0 else array.tolist()


def controller_name(scenario: Scenario) -> str:
    """:mod:`formation.auto_gains`'s name of the scenario's law: regulation, tracking or delayed."""
    ctrl = scenario.controller
    if ctrl.type == "regulation":
        return "regulation"
    return "delayed" if ctrl.propagation == "delayed" else "tracking"


#: ``ResolvedGains.precheck`` of a build asked for no pre-check.
PRECHECK_SKIPPED = "not run: nothing of this run reads it (a study's metrics)"


def resolve_gains(scenario: Scenario, graph, initial: dict, guarded: Callable[[str, Callable[[], Any]], Any],
                  *, precheck: bool = True) -> ResolvedGains:
    """The gains of ``scenario`` on ``graph`` (its edges' gains are ignored) at the states ``initial``.

    ``guarded(path, action)`` runs ``action`` and turns a core error into a
    :class:`ScenarioError` at ``path`` (the builder's own helper).
    ``precheck``: check the gains against the sampled-data bounds at the initial
    state. Without, the rule is derived only for gains left to ``auto`` (every
    gain the run uses is the same); the table's rates and reasons are then
    absent, and :attr:`ResolvedGains.precheck` says it was not run.

    Raises:
        ScenarioError: a given gain of the wrong size or not positive definite
            (at its key path), or a gain left to ``auto`` that cannot be derived.
    """
    ctrl = scenario.controller
    tracking = ctrl.type == "tracking"
    dt = scenario.simulation.control_period
    robots = graph.robots
    leader = graph.leader
    derived_paths: list[str] = []

    # what the file says, robot by robot (robots[k].gains override the controller's)
    damping_given: dict[str, Any] = {}
    damping_input: dict[str, Any] = {}
    damping_flags: dict[str, list[bool]] = {}
    damping_paths: dict[str, str] = {}
    for k, spec in enumerate(scenario.robots):
        n = robots[spec.name].n
        value, path = (ctrl.damping, "controller.damping") if spec.damping is None else (spec.damping, f"robots[{k}].gains.damping")
        damping_paths[spec.name] = path
        if _is_auto(value):
            damping_flags[spec.name] = [True] * n
            damping_input[spec.name] = AUTO_WORD
        elif isinstance(value, tuple) and any(_is_auto(v) for v in value):
            if len(value) != n:
                raise scenario.error(path, f"damping B of robot {spec.name!r}: a per-joint gain needs {n} entries, got {len(value)}")
            damping_flags[spec.name] = [_is_auto(v) for v in value]
            damping_input[spec.name] = list(value)
        else:
            matrix = guarded(path, lambda value=value, spec=spec, n=n: gain_matrix(value, n, f"damping B of robot {spec.name!r}"))
            damping_given[spec.name] = matrix
            damping_flags[spec.name] = [False] * n
            damping_input[spec.name] = np.diag(matrix).copy() if _is_matrix(value) else value
        if any(damping_flags[spec.name]):
            derived_paths.append(path if spec.damping is not None else f"{path} ({spec.name})")
    given_value = {s.name: (ctrl.damping if s.damping is None else s.damping) for s in scenario.robots}

    lam_input = None
    if tracking:
        if _is_auto(ctrl.lam):
            derived_paths.append("controller.lam")
        else:
            guarded("controller.lam", lambda: gain_matrix(ctrl.lam, robots[leader].n, "lambda_L"))
            lam_input = ctrl.lam if not isinstance(ctrl.lam, tuple) else None
    beta_written = {s.name: ctrl.beta if s.beta is None else s.beta for s in scenario.robots}
    epsilon_written = {s.name: ctrl.epsilon if s.epsilon is None else s.epsilon for s in scenario.robots}
    if tracking:
        for k, spec in enumerate(scenario.robots):
            if _is_auto(beta_written[spec.name]):
                derived_paths.append(f"robots[{k}].gains.beta" if spec.beta is not None else f"controller.beta ({spec.name})")
            if spec.name != leader and _is_auto(epsilon_written[spec.name]):
                derived_paths.append(f"robots[{k}].gains.epsilon" if spec.epsilon is not None else f"controller.epsilon ({spec.name})")
    if not tracking:
        if _is_auto(ctrl.leader_stiffness):
            derived_paths.append("controller.leader_stiffness")
        else:
            guarded("controller.leader_stiffness", lambda: gain_matrix(ctrl.leader_stiffness, robots[leader].n, "leader stiffness A_L"))
    edge_written = {f"{e.i}-{e.j}": e.gain for e in scenario.edges}
    for k, e in enumerate(scenario.edges):
        if _is_auto(e.gain):
            derived_paths.append(f"edges[{k}].gain")
    edge_input = {name: g for name, g in edge_written.items() if not _is_auto(g) and not isinstance(g, tuple)}

    # the rule, with every number the file gives (it keeps them and derives the rest): for the gains
    # left to auto, and for the pre-check's bounds
    name = controller_name(scenario)
    states = {robot: state.q for robot, state in initial.items()}
    rule: DerivedGains | None = None
    checked_at_start = "done" if precheck else PRECHECK_SKIPPED
    if precheck or derived_paths or (tracking and _is_auto(ctrl.posture_gain)):
        try:
            rule = derive_gains(
                graph,
                dt,
                controller=name,
                initial_states=states,
                damping=damping_input,
                lam=lam_input,
                beta=beta_written if tracking else None,
                epsilon={r: v for r, v in epsilon_written.items() if r != leader} if tracking else None,
                edge_gains=edge_input,
            )
        except (GainError, np.linalg.LinAlgError) as error:  # LinAlgError: a degenerate model, as a backstop
            if derived_paths:
                raise scenario.error(
                    derived_paths[0].split(" (")[0],
                    f"cannot derive the gains left to auto ({', '.join(derived_paths)}): {error}; write them in the file",
                ) from None
            if precheck:
                checked_at_start = f"the stability pre-check could not run: {error}"

    # the values the run uses: the file's, else the rule's
    damping, inertia_damping = {}, {}
    for robot in graph.robot_names:
        if robot in damping_given:
            damping[robot] = damping_given[robot]
        elif rule.inertia_damping.get(robot, 0.0) > 0.0:
            inertia_damping[robot] = float(rule.inertia_damping[robot])
        else:
            damping[robot] = gain_matrix(rule.damping[robot], robots[robot].n, f"damping B of robot {robot!r}")
    lam = beta = epsilon = leader_stiffness = None
    if tracking:
        lam = rule.lam if _is_auto(ctrl.lam) else ctrl.lam
        beta = {r: rule.beta[r] if _is_auto(v) else v for r, v in beta_written.items()}
        epsilon = {r: (rule.epsilon[r] if _is_auto(v) else v) for r, v in epsilon_written.items() if not (r == leader and _is_auto(v))}
    else:
        leader_stiffness = rule.leader_stiffness if _is_auto(ctrl.leader_stiffness) else ctrl.leader_stiffness
    edge_gains = {}
    for edge_name, written in edge_written.items():
        if _is_auto(written):
            value = np.asarray(rule.edge_gains[edge_name], dtype=float)
            edge_gains[edge_name] = float(value) if value.ndim == 0 else value
        else:
            edge_gains[edge_name] = written

    posture_gain = 0.0
    if tracking:
        if _is_auto(ctrl.posture_gain):
            derived_paths.append("controller.posture_gain")
            if rule is None:
                raise scenario.error("controller.posture_gain", "cannot derive posture_gain: auto; write it in the file")
            posture_gain = float(rule.posture_gain)
        else:
            posture_gain = float(ctrl.posture_gain or 0.0)
    resolved = ResolvedGains(
        damping, lam, beta or {}, epsilon or {}, leader_stiffness, edge_gains, posture_gain=posture_gain,
        inertia_damping=inertia_damping, precheck=checked_at_start
    )
    resolved.derived_at_start = rule is not None
    resolved.table = _table(scenario, graph, resolved, rule, damping_flags, given_value, derived_paths, states)

    # the pre-check, on exactly these values
    if rule is not None and precheck:
        checked = rule.with_gains(
            damping={r: damping[r] for r in damping_given if _is_matrix(given_value[r])},
            lam=float(np.max(np.asarray(ctrl.lam, dtype=float))) if tracking and isinstance(ctrl.lam, tuple) else None,
            edge_gains={n: np.asarray(g, dtype=float) for n, g in edge_written.items() if isinstance(g, tuple)},
        )
        if not tracking and not _is_auto(ctrl.leader_stiffness):
            checked = replace(checked, leader_stiffness=gain_matrix(ctrl.leader_stiffness, robots[leader].n, "leader stiffness A_L"))
        try:
            resolved.violations = stability_margins(graph, checked, dt, states)
        except (GainError, np.linalg.LinAlgError) as error:
            resolved.precheck = f"the stability pre-check could not run: {error}"
    return resolved


def velocity_names(robot) -> list[str]:
    """The name of each of ``robot``'s velocity coordinates, in order: its joints', a root's per coordinate
    (``root_joint.v_x``, ..., ``root_joint.ω_z``: body frame)."""
    return [label.split(" (")[0] for label in robot.space.labels()[1]]


def _table(scenario, graph, resolved: ResolvedGains, rule, damping_flags, given_value, derived_paths, initial_q) -> dict:
    """The JSON-able record of every gain: value, derived or given, and the rule it came from."""
    reasons = dict(rule.reasons) if rule is not None else {}
    tracking = scenario.controller.type == "tracking"

    def entry(value, derived, key):
        return {"value": _plain(value), "derived": derived, "rule": reasons.get(key, "given") if derived else "given"}

    robots = {}
    for spec in scenario.robots:
        robot = graph.robots[spec.name]
        flags = damping_flags[spec.name]
        rate = resolved.inertia_damping.get(spec.name)
        item = {
            "joints": velocity_names(robot),
            "damping": {
                # shaped by the inertia: its value at the initial state (the diagonal of γ H(q(0)))
                "value": _plain(resolved.damping[spec.name]) if rate is None else np.diag(rule.damping_matrix(spec.name, robot.mass_matrix(initial_q[spec.name]))).tolist(),
                "derived": flags,
                "rule": reasons.get(f"damping/{spec.name}", "given") if any(flags) else "given",
                **({} if rate is None else {"inertia_damping": rate}),
            },
        }
        if tracking:
            beta_auto = _is_auto(scenario.controller.beta if spec.beta is None else spec.beta)
            item["beta"] = entry(resolved.beta[spec.name], beta_auto, f"beta/{spec.name}")
            if spec.name != graph.leader:
                eps_auto = _is_auto(scenario.controller.epsilon if spec.epsilon is None else spec.epsilon)
                item["epsilon"] = entry(resolved.epsilon[spec.name], eps_auto, f"epsilon/{spec.name}")
        robots[spec.name] = item
    table: dict[str, Any] = {
        "control_period": scenario.simulation.control_period,
        "inner_rate": None if rule is None else rule.inner_rate,
        "outer_rate": None if rule is None else rule.outer_rate,
        "derived": list(derived_paths),
        "robots": robots,
    }
    if tracking:
        table["lam"] = entry(resolved.lam, _is_auto(scenario.controller.lam), "lam")
        table["posture_gain"] = entry(resolved.posture_gain, _is_auto(scenario.controller.posture_gain), "posture_gain")
    else:
        table["leader_stiffness"] = entry(resolved.leader_stiffness, _is_auto(scenario.controller.leader_stiffness), "leader_stiffness")
    units = {"rad": "N·m/rad", "m": "N/m"}
    table["edges"] = {
        name: {
            **entry(value, _is_auto(spec.gain), f"edge/{name}"),
            "unit": units.get(graph.residual_unit(k), "N/m, N·m/rad"),
        }
        for k, (spec, (name, value)) in enumerate(zip(scenario.edges, resolved.edge_gains.items()))
    }
    return table
