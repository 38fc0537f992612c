"""Scenario → robots, graph, controller, reference, initial states and settings."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control import DelayedFormationTracking, FormationRegulation, FormationTracking
from ..control.base import RobotState
from ..control.tracking import SINGULARITY_DAMPING
from ..errors import FormationError, LockedJointError, list_choices
from ..gains import gain_matrix
from ..graph import Edge, FormationGraph
from ..model_checks import check_joint_space_inertia
from ..reference import ConstantReference, SinusoidReference, WaypointReference
from ..robot import Robot, placement
from ..simulation import SimulationSettings
from ..task_reference import CirclePath, TaskSpaceReference
from .errors import ScenarioError
from .build_imperfections import build_imperfections
from .edges import INITIAL_WORD, KINDS
from .resolve_gains import resolve_gains
from .values import AUTO
from .selection import selection_locks
from .sizes import check_built
from .spec import (
    CircleReferenceSpec,
    ConstantReferenceSpec,
    Scenario,
    SinusoidReferenceSpec,
    _constraint_units,
)

# -- building the core objects -------------------------------------------------------------


@dataclass
class BuiltScenario:
    """The core objects of a scenario, ready for :func:`formation.simulation.simulate`."""

    scenario: Scenario
    robots: list
    graph: Any  # FormationGraph
    controller: Any  # FormationController
    reference: Any  # LeaderReference
    initial: dict  # name -> RobotState
    settings: SimulationSettings
    #: Every locked joint of each robot with its value (rad or m): ``locked_joints`` and the joints ``joints:`` leaves out.
    locked_joints: dict = field(default_factory=dict)
    #: The offsets ``offset: initial`` computed, by edge name: ``{parameter: value}`` (see :meth:`.edges.Kind.initial_offset`).
    initial_offsets: dict = field(default_factory=dict)
    #: Every gain used, given or derived, and the stability pre-check (:class:`.resolve_gains.ResolvedGains`).
    gains: Any = None
    #: The network, sensing and model error of the run (:class:`formation.imperfections.Imperfections`); ``None``: ideal.
    imperfections: Any = None

    def edge_units(self) -> dict[str, str]:
        """The residual's unit of every edge ``"i-j"``."""
        return {
            f"{e.i}-{e.j}": _constraint_units().get(e.constraint.kind, "")
            for e in self.scenario.edges
        }

    def edge_row_labels(self) -> dict[str, list[str]]:
        """A label for each residual row of every edge: joint names, or world axes for frame offsets."""
        return {
            edge.name: kind_of(spec).row_labels(self.graph.robots[edge.i], self.graph.robots[edge.j])
            for edge, spec in zip(self.graph.edges, self.scenario.edges)
        }


def kind_of(spec) -> Any:
    """The :mod:`.edges` model of an edge's constraint (its kind's class, with the parameters as written)."""
    return KINDS[spec.constraint.kind].model_construct(kind=spec.constraint.kind, **spec.constraint.parameters)


def build(scenario: Scenario, *, load_robot: Callable[..., Robot] = Robot.from_urdf) -> BuiltScenario:
    """Load the robots and build the graph, controller, reference, initial states and settings.

    ``load_robot`` loads each robot, with :meth:`Robot.from_urdf`'s arguments
    (a study's worker passes one that parses each URDF once:
    :class:`formation.study.team.TeamCache`).

    Raises:
        ScenarioError: anything the core rejects, at the key path of the item
            that caused it (e.g. ``robots[2].urdf`` for a URDF that does not
            parse, ``edges[1].gain`` for a gain of the wrong size).
    """

    def guarded(path: str, action: Callable[[], Any]) -> Any:
        try:
            return action()
        except ScenarioError:
            raise
        except FormationError as error:
            raise scenario.error(path, str(error)) from None

    # robots
    robots = []
    initial = {}
    locks = {}
    for k, spec in enumerate(scenario.robots):
        locks[spec.name] = selection_locks(scenario, k, spec)
        try:
            robot = load_robot(
                spec.name, spec.urdf, placement(spec.xyz, spec.rpy), locked_joints=locks[spec.name]
            )
        except LockedJointError as error:
            raise scenario.error(f"robots[{k}].locked_joints", str(error)) from None
        except FormationError as error:
            raise scenario.error(f"robots[{k}].{spec.source}", str(error)) from None
        robots.append(robot)
        vectors = {}
        for label, vector in (("q", spec.q0), ("v", spec.v0)):
            if vector is not None and len(vector) != robot.n:
                raise scenario.error(
                    f"robots[{k}].initial.{label}",
                    f"expected {robot.n} entries (robot {spec.name!r} has {robot.n} joints: "
                    f"{list_choices(robot.joint_names)}), got {len(vector)}",
                )
            vectors[label] = np.zeros(robot.n) if vector is None else np.asarray(vector, dtype=float)
        initial[spec.name] = RobotState(vectors["q"], vectors["v"])
        guarded(f"robots[{k}].initial.q", lambda robot=robot, q=vectors["q"]: check_joint_space_inertia(robot, q))
    by_name = {r.name: r for r in robots}

    # edges
    edges = []
    offsets = {}
    for k, spec in enumerate(scenario.edges):
        where = f"edges[{k}].constraint"
        robot_i, robot_j = by_name[spec.i], by_name[spec.j]
        # offset: initial (the kind's initial_key) is computed once the constraint is known to fit the robots (below)
        kind = kind_of(spec)
        from_initial = spec.constraint.parameters.get(kind.initial_key) == INITIAL_WORD
        parameters = {key: v for key, v in spec.constraint.parameters.items() if not (from_initial and key == kind.initial_key)}
        constraint = guarded(where, lambda p=parameters, kind=kind: kind.constraint(p))
        for frame_key, robot in (("frame_i", robot_i), ("frame_j", robot_j)):
            frame = spec.constraint.parameters.get(frame_key)
            if frame is not None:
                guarded(f"{where}.{frame_key}", lambda robot=robot, frame=frame: robot.frame_id(frame))
        problem = kind.misfit(robot_i, robot_j)
        if problem is not None:
            raise scenario.error(f"{where}.{problem[0]}", problem[1])
        guarded(where, lambda c=constraint, a=robot_i, b=robot_j: c.check(a, b))
        if from_initial:
            computed = kind.initial_offset(constraint, robot_i, initial[spec.i].q, robot_j, initial[spec.j].q)
            offsets[f"{spec.i}-{spec.j}"] = computed
            constraint = guarded(f"{where}.{kind.initial_key}", lambda p={**parameters, **computed}, kind=kind: kind.constraint(p))
        m = constraint.dimension(robot_i, robot_j)
        if spec.gain == AUTO:  # derived below, once the graph is known; a placeholder until then
            edges.append(Edge(spec.i, spec.j, constraint, 1.0))
            continue
        guarded(f"edges[{k}].gain", lambda spec=spec, m=m: gain_matrix(spec.gain, m, f"edge {spec.i}-{spec.j} gain K_ij (size {m})"))
        edges.append(Edge(spec.i, spec.j, constraint, spec.gain))

    def graph_error_path(error: FormationError) -> str:
        return "edges" if error.edge_index is None else f"edges[{error.edge_index}]"

    try:
        graph = FormationGraph(robots, edges, scenario.leader)
    except FormationError as error:
        raise scenario.error(graph_error_path(error), str(error)) from None
    check_built(scenario, by_name, edges)  # the exact sizes, before the reference and the records are made

    # leader reference
    leader = by_name[scenario.leader]
    n_leader = leader.n
    ref = scenario.reference

    def per_joint(value: Any, key: str) -> Any:
        if isinstance(value, tuple) and len(value) != n_leader:
            raise scenario.error(
                f"reference.{key}",
                f"expected a number or {n_leader} entries (the leader {leader.name!r} has {n_leader} joints), got {len(value)}",
            )
        return value

    if isinstance(ref, ConstantReferenceSpec):
        position = per_joint(ref.position, "position")
        vector = np.full(n_leader, position) if not isinstance(position, tuple) else np.asarray(position)
        reference = guarded("reference", lambda: ConstantReference(vector))
    elif isinstance(ref, SinusoidReferenceSpec):
        for key in ("offset", "amplitude", "frequency", "phase"):
            per_joint(getattr(ref, key), key)
        reference = guarded(
            "reference",
            lambda: SinusoidReference(ref.offset, ref.amplitude, ref.frequency, ref.phase, size=n_leader),
        )
    elif isinstance(ref, CircleReferenceSpec):
        guarded("reference.frame", lambda: leader.frame_id(ref.frame))
        reference = guarded(
            "reference",
            lambda: TaskSpaceReference(
                leader,
                ref.frame,
                CirclePath(ref.center, ref.radius, ref.frequency, ref.normal, ref.phase),
                initial[leader.name].q,
                scenario.simulation.duration + 0.01,  # past the last sample: no hold inside the run
                ik_gain=ref.ik_gain,
            ),
        )
    else:
        for k, row in enumerate(ref.positions):
            if len(row) != n_leader:
                raise scenario.error(
                    f"reference.positions[{k}]",
                    f"expected {n_leader} entries (the leader {leader.name!r} has {n_leader} joints), got {len(row)}",
                )
        reference = guarded("reference", lambda: WaypointReference(ref.times, ref.positions))

    # controller gains, per robot, checked here so that errors name the right key; auto ones derived
    ctrl = scenario.controller
    gains = resolve_gains(scenario, graph, initial, guarded)
    if any(spec.gain == AUTO for spec in scenario.edges):
        edges = [Edge(e.i, e.j, e.constraint, gains.edge_gains[e.name]) for e in graph.edges]
        graph = FormationGraph(robots, edges, scenario.leader)
    damping = gains.damping
    if ctrl.type == "regulation":
        controller = guarded(
            "controller",
            lambda: FormationRegulation(graph, reference, damping=damping, leader_stiffness=gains.leader_stiffness,
                                        inertia_damping=gains.inertia_damping or None),
        )
    else:
        beta, epsilon = gains.beta, gains.epsilon
        law = DelayedFormationTracking if ctrl.propagation == "delayed" else FormationTracking
        postures = {}
        for k, spec in enumerate(scenario.robots):
            if spec.posture is not None and len(spec.posture) != by_name[spec.name].n:
                raise scenario.error(
                    f"robots[{k}].posture", f"expected {by_name[spec.name].n} joint positions, got {len(spec.posture)}"
                )
            postures[spec.name] = initial[spec.name].q if spec.posture is None else np.asarray(spec.posture, dtype=float)
        controller = guarded(
            "controller",
            lambda: law(
                graph,
                reference,
                damping=damping,
                lam=gains.lam,
                beta=beta,
                epsilon=epsilon,
                pinv_damping=ctrl.pinv_damping or 0.0,
                posture_gain=gains.posture_gain,
                postures=postures,
                inertia_damping=gains.inertia_damping or None,
                singularity_damping=SINGULARITY_DAMPING,
            ),
        )

    settings = scenario.simulation
    imperfections = build_imperfections(scenario, graph, guarded)
    return BuiltScenario(
        scenario, robots, graph, controller, reference, initial, settings, locks, offsets, gains, imperfections
    )
