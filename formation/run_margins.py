"""The sampled-data margins at the configurations a run visits, not only at its initial state.

The pre-check (:func:`formation.auto_gains.stability_margins`) evaluates the
zero-order-hold bounds of ``docs/gains.md`` at t = 0. Along the motion the
inertia ``H_i(q)`` and the Jacobians change, and with them what a constant
damping or an edge gain allows. :func:`first_margin_lost` re-evaluates, at
recorded samples of a finished run, the two bounds that carry the loop:

* every robot: ``(λ_max(H_i⁻¹ B_i(q)) + r_i) Δt < 2``, with ``B_i(q) = B_i + γ_i H_i(q)``
  (the controller's damping, :func:`formation.control.base.damping_laws`) and
  ``r_i`` the tracking laws' outer rate (``λ`` at the leader,
  ``β_i λ_max(J_iᵀJ_i) + ε_i λ_max(J_li J_liᵀ)`` at a follower; 0 under regulation);
* every edge: ``ρ(M_e K_e) Δt < 2 − r Δt``, ``M_e = Σ_ends J B(q)⁻¹ Jᵀ``.

It returns the first sample where one stops holding, or ``None``. It reads
only the recorded states, so it costs the loop nothing; it checks every
``stride``-th recorded sample, chosen so that the checks stay a small share of
the run (:func:`check_stride`). A damping shaped by the inertia
(``B = γ H``) keeps ``λ(H⁻¹B) = γ`` at every sample by construction, so what
such a run can lose is an edge's or an outer rate's margin.

Units: rates 1/s, Δt s, times s.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

#: Simulated time between two coarse checks, s: the inertia and the Jacobians change on the motion's
#: time scale (the shipped references are at most 0.5 Hz: 50 ms is a fortieth of their period); where
#: a coarse check fails, the samples since the last one that held are all checked.
CHECK_INTERVAL = 0.05


@dataclass(frozen=True)
class MarginLost:
    """The first checked sample where a sampled-data margin does not hold.

    Attributes:
        time: s. sample: the control sample's index ``k`` (``t = k Δt``).
        subject: ``"robot 'xarm'"`` or ``"edge 'xarm-panda'"``.
        quantity: what is bounded (``"(λ_max(H⁻¹B) + r) Δt"`` or ``"(ρ(M_e K_e) + r) Δt"``).
        value: its value there (dimensionless); bound: 2.
        message: the one line ``formation-run`` prints.
    """

    time: float
    sample: int
    subject: str
    quantity: str
    value: float
    bound: float
    message: str

    def record(self) -> dict:
        """``summary.json``'s ``margins_along_run.first_lost``."""
        return {"time": self.time, "sample": self.sample, "subject": self.subject, "quantity": self.quantity,
                "value": self.value, "bound": self.bound, "message": self.message}


#: At most this many robot evaluations (one H, its share of the edges' Jacobians) in the coarse pass
#: over a run, whatever its length and team size (a long run or a large team is checked sparser).
EVALUATIONS = 1000


def check_stride(recorded_every: float, samples: int, robots: int, interval: float = CHECK_INTERVAL) -> int:
    """Recorded samples between two coarse checks: every ``interval`` s of simulated time, or sparser
    so that ``samples / stride × robots`` stays within :data:`EVALUATIONS`.

    Examples:
        >>> check_stride(1e-3, 10001, 2)     # a 10 s run of two robots recorded at 1 ms: every 50 ms
        50
        >>> check_stride(1e-3, 10001, 500)   # five hundred robots: sparser, within the budget
        5001
    """
    by_time = max(1, int(round(interval / recorded_every))) if recorded_every > 0 else 1
    by_cost = int(np.ceil(samples * max(robots, 1) / EVALUATIONS))
    return max(by_time, by_cost, 1)


def margins_along_run(graph, controller, times: np.ndarray, positions: Mapping[str, np.ndarray],
                      control_period: float) -> dict:
    """``summary.json``'s ``margins_along_run``: the first recorded sample where a margin is lost, if any.

    A coarse pass every :func:`check_stride` recorded samples, then every recorded sample since the
    last coarse check that held, so ``first_lost`` is the first recorded sample where a margin fails
    (where it fails between two coarse checks and holds again by the next, it is not seen).
    Samples after the run's states stop being finite (a divergence) are not checked.
    """
    finite = len(times)
    for name in graph.robot_names:
        if np.isfinite(positions[name].sum()):  # (a sum is finite only when every entry is: one pass, no mask)
            continue
        bad = np.flatnonzero(~np.all(np.isfinite(positions[name]), axis=1))
        if bad.size:
            finite = min(finite, int(bad[0]))
    recorded_every = float(times[1] - times[0]) if len(times) > 1 else control_period
    stride = check_stride(recorded_every, finite, len(graph.robot_names))
    lost = first_margin_lost(graph, controller, times[:finite], positions, control_period, stride)
    if lost is not None and stride > 1:
        start = max(0, int(np.searchsorted(times, lost.time)) - stride + 1)
        lost = first_margin_lost(graph, controller, times[start:finite], {n: p[start:] for n, p in positions.items()},
                                 control_period, 1) or lost
    return {
        "checked_every": stride * recorded_every,
        "unit": "s",
        "first_lost": None if lost is None else lost.record(),
    }


def first_margin_lost(graph, controller, times: np.ndarray, positions: Mapping[str, np.ndarray],
                      control_period: float, stride: int = 1) -> MarginLost | None:
    """The first of every ``stride``-th recorded sample where a robot's or an edge's margin fails.

    Args:
        graph: the run's formation (its edges' gains are the run's).
        controller: the run's :class:`~formation.control.base.FormationController` (its damping,
            ``inertia_damping`` and, for tracking, λ, β, ε).
        times: the recorded times, (T,), s.
        positions: each robot's recorded configurations, (T, nq_i).
        control_period: Δt, s.
        stride: check every ``stride``-th recorded sample (the first and the last always).

    The models are evaluated at all the checked samples in one call each where the compiled model
    serves (:meth:`~formation.robot.Robot.mass_matrices`, :meth:`~formation.constraints.Constraint.jacobians_many`),
    and the eigenvalues of all the checked samples at once, robot by robot and edge by edge.
    """
    count = len(times)
    if count == 0:
        return None
    indices = np.arange(0, count, max(1, stride))
    if indices[-1] != count - 1:
        indices = np.append(indices, count - 1)
    tracking = hasattr(controller, "beta")
    rates = getattr(controller, "inertia_damping", {})
    names = graph.robot_names
    lam = float(np.max(np.linalg.eigvalsh(controller.lam))) if tracking else 0.0

    # the models at every checked sample: H_i (K, n, n) and each edge's two Jacobians (K, m, n)
    inertia = {name: robot.mass_matrices(positions[name][indices]) for name, robot in graph.robots.items()}
    jacobians = []
    for index, edge in enumerate(graph.edges):
        robot_i, robot_j = graph.edge_robots(index)
        if edge.constraint.has_constant_jacobians(robot_i, robot_j):  # (a joint synchronisation of arms: once)
            pair = edge.constraint.jacobians(robot_i, positions[edge.i][0], robot_j, positions[edge.j][0])
            jacobians.append(tuple(np.broadcast_to(J, (len(indices), *J.shape)) for J in pair))
            continue
        jacobians.append(edge.constraint.jacobians_many(robot_i, positions[edge.i][indices], robot_j, positions[edge.j][indices]))

    outer = {name: np.zeros(len(indices)) for name in names}
    if tracking:
        for name in names:
            incident = graph.incident(name)
            if incident:
                gram = sum(np.swapaxes(jacobians[c.edge][c.side], 1, 2) @ jacobians[c.edge][c.side] for c in incident)
                outer[name] = outer[name] + controller.beta[name] * np.linalg.eigvalsh(gram)[:, -1]
            if name == graph.leader:
                outer[name] = outer[name] + lam
            else:
                c = graph.parent_incidence(name)
                parent = jacobians[c.edge][1 - c.side]
                outer[name] = outer[name] + controller.epsilon[name] * np.linalg.eigvalsh(parent @ np.swapaxes(parent, 1, 2))[:, -1]

    margins, acting = [], {}
    for name in names:
        rate, constant = float(rates.get(name, 0.0)), controller.damping[name]
        acting[name] = constant[None] + rate * inertia[name]
        if rate > 0.0 and not np.any(constant):
            largest = np.full(len(indices), rate)  # λ(H⁻¹ γH) = γ exactly
        else:
            largest = np.max(np.real(np.linalg.eigvals(np.linalg.solve(inertia[name], acting[name]))), axis=1)
        margins.append((f"robot {name!r}", "(λ_max(H⁻¹B) + r) Δt", (largest + outer[name]) * control_period))
    for index, edge in enumerate(graph.edges):
        mobility = sum(j @ np.linalg.solve(acting[r], np.swapaxes(j, 1, 2)) for j, r in zip(jacobians[index], (edge.i, edge.j)))
        largest = np.max(np.real(np.linalg.eigvals(mobility @ graph.edge_gain(index))), axis=1)
        value = (largest + np.maximum(outer[edge.i], outer[edge.j])) * control_period
        margins.append((f"edge {edge.name!r}", "(ρ(M_e K_e) + r) Δt", value))

    first = None
    for subject, quantity, value in margins:  # the earliest sample; at one sample, robots before edges
        failing = np.flatnonzero(~(value < 2.0))
        if failing.size and (first is None or failing[0] < first[0]):
            first = (int(failing[0]), subject, quantity, float(value[failing[0]]))
    if first is None:
        return None
    at, subject, quantity, value = first
    return _lost(times[indices[at]], control_period, subject, quantity, value)


def _lost(time, control_period, subject, quantity, value) -> MarginLost:
    sample = int(round(float(time) / control_period))
    message = (f"sampled-data margin lost at t = {float(time):.3f} s (sample {sample}): {subject}: "
               f"{quantity} = {value:.3g} reaches the zero-order hold's bound 2")
    return MarginLost(float(time), sample, subject, quantity, float(value), 2.0, message)

