"""Scenario → robots, graph, controller, reference, initial states and settings."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from ..control import DelayedFormationTracking, FormationRegulation, FormationTracking
from ..control.base import RobotState
from ..control.tracking import SINGULARITY_DAMPING
from ..errors import FormationError, LockedJointError, list_choices
from ..frame_path import FrameWaypoints
from ..frame_reference import FrameReference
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
    FrameWaypointsReferenceSpec,
    Scenario,
    SinusoidReferenceSpec,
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
    #: What the build derived from the initial states besides the states themselves: ``"offsets"``
    #: (``offset: initial``), ``"gains"`` (the rule, at the initial state), ``"reference"`` (a task-space
    #: path resolved from the leader's start), ``"postures"`` (the null-space postures); empty: nothing,
    #: so that another start of the same scenario is the same team (:func:`with_starts`).
    reads_initial: tuple[str, ...] = ()

    def edge_units(self) -> dict[str, str]:
        """The residual's unit of every edge ``"i-j"`` (:meth:`FormationGraph.residual_unit`)."""
        return {edge.name: self.graph.residual_unit(k) for k, edge in enumerate(self.graph.edges)}

    def leader_unit(self) -> str:
        """The leader error's unit: rad for an arm's joints, m and rad with a root (its pose coordinates)."""
        return "rad" if self.graph.robots[self.graph.leader].root is None else "m, rad"

    def edge_row_labels(self) -> dict[str, list[str]]:
        """A label for each residual row of every edge: joint names, or world axes for frame offsets."""
        return {
            edge.name: kind_of(spec).row_labels(self.graph.robots[edge.i], self.graph.robots[edge.j])
            for edge, spec in zip(self.graph.edges, self.scenario.edges)
        }


def kind_of(spec) -> Any:
    """The :mod:`.edges` model of an edge's constraint (its kind's class, with the parameters as written)."""
    return KINDS[spec.constraint.kind].model_construct(kind=spec.constraint.kind, **spec.constraint.parameters)


def _has_own_root(urdf) -> bool:
    """Whether the URDF's joints include a planar or floating one (its own root)."""
    import pinocchio as pin

    from ..configuration_space import ROOT_JOINTS

    try:
        model = pin.buildModelFromUrdf(str(urdf))
    except (RuntimeError, ValueError):
        return False
    return any(model.joints[j].shortname() in ROOT_JOINTS for j in range(1, model.njoints))


def initial_state(scenario: Scenario, k: int, spec, robot: Robot) -> RobotState:
    """``robots[k]``'s state at t = 0: its root at ``initial.pose`` moving at ``initial.twist`` (body frame),
    its URDF's joints at ``initial.q`` and ``initial.v``; errors at those keys."""
    root_nv = 0 if robot.root is None else robot.root.nv
    joints = robot.n - root_nv
    where = f"robots[{k}].initial"
    for label, vector in (("q", spec.q0), ("v", spec.v0)):
        if vector is not None and len(vector) != joints:
            names = robot.joint_names[1:] if robot.root is not None else robot.joint_names
            after = " after its root" if robot.root is not None else ""
            raise scenario.error(
                f"{where}.{label}",
                f"expected {joints} entries (robot {spec.name!r} has {joints} joints{after}: {list_choices(names)}), got {len(vector)}",
            )
    for label, value in (("pose", spec.pose), ("twist", spec.twist)):
        if value is not None and robot.root is None:
            raise scenario.error(
                f"{where}.{label}",
                f"robot {spec.name!r} has a fixed base (no root_joint): place it with base, or give it root_joint: planar or free_flyer",
            )
    if spec.twist is not None and len(spec.twist) != root_nv:
        what = "[v_x, v_y, ω_z]" if robot.root.kind == "planar" else "[v_x, v_y, v_z, ω_x, ω_y, ω_z]"
        raise scenario.error(
            f"{where}.twist",
            f"expected {root_nv} numbers for a {robot.root.kind} root, {what} in m/s and rad/s (its body frame), got {len(spec.twist)}",
        )
    xyz, rpy = spec.pose if spec.pose is not None else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    try:
        q = robot.configuration_from(spec.q0, root_xyz=xyz, root_rpy=rpy)
    except FormationError as error:
        raise scenario.error(f"{where}.pose", str(error)) from None
    return RobotState(q, robot.velocity_from(spec.v0, root_twist=spec.twist))


def guarded_by(scenario: Scenario) -> Callable[[str, Callable[[], Any]], Any]:
    """``guarded(path, action)``: ``action()``, a core error turned into ``scenario``'s :class:`ScenarioError` at ``path``."""
    def guarded(path: str, action: Callable[[], Any]) -> Any:
        try:
            return action()
        except ScenarioError:
            raise
        except FormationError as error:
            raise scenario.error(path, str(error)) from None
    return guarded


def start_state(scenario: Scenario, k: int, spec, robot: Robot, guarded: Callable) -> RobotState:
    """:func:`initial_state`, and the robot's joint-space inertia checked there (errors at ``robots[k].initial``)."""
    state = initial_state(scenario, k, spec, robot)
    guarded(f"robots[{k}].initial.q", lambda: check_joint_space_inertia(robot, state.q))
    return state


def _reads_initial(scenario: Scenario, offsets: dict, gains, postures_from_start: bool) -> tuple[str, ...]:
    """:attr:`BuiltScenario.reads_initial` of a build."""
    reads = []
    if offsets:
        reads.append("offsets")
    if gains.derived_at_start:
        reads.append("gains")
    if isinstance(scenario.reference, (CircleReferenceSpec, FrameWaypointsReferenceSpec)):
        reads.append("reference")
    if postures_from_start:
        reads.append("postures")
    return tuple(reads)


def with_starts(built: BuiltScenario, scenario: Scenario) -> BuiltScenario:
    """``built`` for ``scenario``, another start of the same team: the same objects, the new initial states.

    ``scenario`` must equal ``built.scenario`` but for its robots' initial states
    (:func:`without_starts`), and the build must have read them for nothing else
    (``built.reads_initial`` empty): then what :func:`build` makes of it is
    ``built`` with other initial states, checked as there. A study's worker
    builds a team once and runs each start of it so (:mod:`formation.study.team`).

    Raises:
        ValueError: ``built`` read its initial states for more than the states (the message says for what).
        ScenarioError: as :func:`build`, for an initial state.
    """
    if built.reads_initial:
        raise ValueError(f"with_starts: the build derived its {', '.join(built.reads_initial)} from the initial states")
    guarded = guarded_by(scenario)
    initial = {spec.name: start_state(scenario, k, spec, robot, guarded)
               for k, (spec, robot) in enumerate(zip(scenario.robots, built.robots))}
    clear = getattr(built.controller, "clear_warnings", None)
    if clear is not None:
        clear()
    return replace(built, scenario=scenario, initial=initial)


#: A robot's initial state, as :class:`~formation.scenario.spec.RobotSpec` holds it.
STARTS = ("q0", "v0", "pose", "twist")


def without_starts(scenario: Scenario) -> Scenario:
    """``scenario`` without its robots' initial states and line numbers: two scenarios equal so differ in their starts only."""
    robots = tuple(replace(robot, **dict.fromkeys(STARTS)) for robot in scenario.robots)
    return replace(scenario, robots=robots, lines={})


def same_but_starts(a: Scenario, b: Scenario) -> bool:
    """``without_starts(a) == without_starts(b)``, field by field, without making either (a study's worker asks it of
    every point)."""
    if a is b:
        return True
    if len(a.robots) != len(b.robots):
        return False
    return (all(_same(getattr(a, name), getattr(b, name)) for name in _scenario_fields())
            and all(_same(getattr(x, name), getattr(y, name)) for x, y in zip(a.robots, b.robots) for name in _robot_fields()))


def _same(x: Any, y: Any) -> bool:
    # (a study's points share most values as the same objects: SectionReuse)
    return x is y or x == y


@functools.cache
def _scenario_fields() -> tuple[str, ...]:
    return tuple(f.name for f in fields(Scenario) if f.name not in ("robots", "lines"))


@functools.cache
def _robot_fields() -> tuple[str, ...]:
    from .spec import RobotSpec

    return tuple(f.name for f in fields(RobotSpec) if f.name not in STARTS)


def leader_reference(scenario: Scenario, leader: Robot, q_start: np.ndarray, guarded: Callable) -> Any:
    """The leader's reference from ``reference:`` (errors at its keys).

    Joint-space kinds list the URDF's joints; a leader with a root takes a
    constant goal (its root part ``pose``) or a frame's path (``circle``,
    ``frame_waypoints``), which it resolves alone on its configuration manifold
    (:class:`formation.frame_reference.FrameReference`).
    """
    ref = scenario.reference
    root = leader.root
    joints = leader.n - (0 if root is None else root.nv)
    after = "" if root is None else " after its root"

    def per_joint(value: Any, key: str) -> Any:
        if isinstance(value, tuple) and len(value) != joints:
            raise scenario.error(
                f"reference.{key}",
                f"expected a number or {joints} entries (the leader {leader.name!r} has {joints} joints{after}), got {len(value)}",
            )
        return value

    if root is not None and not isinstance(ref, (ConstantReferenceSpec, CircleReferenceSpec, FrameWaypointsReferenceSpec)):
        raise scenario.error(
            "reference.kind",
            f"the leader {leader.name!r} moves on a {root.kind} root: its reference is 'constant' (with a root pose), "
            f"'circle' or 'frame_waypoints', not {ref.kind!r} (a joint-space path has no meaning on its root)",
        )
    if isinstance(ref, ConstantReferenceSpec):
        if ref.position is None and joints:
            raise scenario.error(
                "reference.position",
                f"required key missing; expected the goal q_Ld (rad): a number or {joints} entries (the leader {leader.name!r} has {joints} joints{after})",
            )
        position = per_joint(0.0 if ref.position is None else ref.position, "position")
        vector = np.full(joints, position) if not isinstance(position, tuple) else np.asarray(position)
        if root is None:
            if ref.pose is not None:
                raise scenario.error("reference.pose", f"the leader {leader.name!r} has a fixed base (no root_joint): its goal is position alone")
            return guarded("reference", lambda: ConstantReference(vector))
        xyz, rpy = ref.pose if ref.pose is not None else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        goal = guarded("reference.pose", lambda: leader.configuration_from(vector, root_xyz=xyz, root_rpy=rpy))
        return guarded("reference", lambda: ConstantReference(goal, velocity_size=leader.n))
    if isinstance(ref, SinusoidReferenceSpec):
        for key in ("offset", "amplitude", "frequency", "phase"):
            per_joint(getattr(ref, key), key)
        return guarded(
            "reference", lambda: SinusoidReference(ref.offset, ref.amplitude, ref.frequency, ref.phase, size=joints),
        )
    duration = scenario.simulation.duration + 0.01  # past the last sample: no hold inside the run
    if isinstance(ref, CircleReferenceSpec):
        guarded("reference.frame", lambda: leader.frame_id(ref.frame))
        path = CirclePath(ref.center, ref.radius, ref.frequency, ref.normal, ref.phase)
        if root is None:  # (an arm: the compiled resolution of formation/task_reference.py)
            return guarded("reference", lambda: TaskSpaceReference(leader, ref.frame, path, q_start, duration, ik_gain=ref.ik_gain))
        return guarded("reference", lambda: FrameReference(leader, ref.frame, path, q_start, duration, ik_gain=ref.ik_gain))
    if isinstance(ref, FrameWaypointsReferenceSpec):
        guarded("reference.frame", lambda: leader.frame_id(ref.frame))
        path = guarded("reference", lambda: FrameWaypoints(ref.times, ref.positions, ref.orientations))
        return guarded(
            "reference", lambda: FrameReference(leader, ref.frame, path, q_start, duration, ik_gain=ref.ik_gain, axes=ref.axes),
        )
    for k, row in enumerate(ref.positions):
        if len(row) != joints:
            raise scenario.error(
                f"reference.positions[{k}]",
                f"expected {joints} entries (the leader {leader.name!r} has {joints} joints), got {len(row)}",
            )
    return guarded("reference", lambda: WaypointReference(ref.times, ref.positions))


def _each_file_parsed_once() -> Callable[..., Robot]:
    """:meth:`Robot.from_urdf` for one build, parsing each URDF (with its locked joints and root joint) once.

    A later robot of the same file is a new :class:`Robot` around (a copy of) the first one's model, its own
    data, base placement and gravity, which is what ``from_urdf`` ends with: the paper's five arms are one
    parse, not five (about half a millisecond each).
    """
    first: dict[tuple, Robot] = {}

    def load(name, urdf_path, base_placement=None, *, locked_joints=None, root_joint=None) -> Robot:
        key = (str(urdf_path), tuple(sorted((locked_joints or {}).items())), root_joint)
        known = first.get(key)
        if known is None:
            first[key] = known = Robot.from_urdf(name, urdf_path, base_placement, locked_joints=locked_joints,
                                                 root_joint=root_joint)
            return known
        return Robot(name, known.model, base_placement, urdf_path=known.urdf_path, package_dirs=known.package_dirs)

    return load


def build(scenario: Scenario, *, load_robot: Callable[..., Robot] = Robot.from_urdf,
          precheck: bool = True) -> BuiltScenario:
    """Load the robots and build the graph, controller, reference, initial states and settings.

    ``load_robot`` loads each robot, with :meth:`Robot.from_urdf`'s arguments
    (by default ``from_urdf`` parsing each file once for the build; a study's
    worker passes one that parses each URDF once for all its points:
    :class:`formation.study.team.TeamCache`). ``precheck``: run the
    sampled-data pre-check at the initial state (False: a study's point whose
    metrics read neither it nor the gains' record, see
    :func:`formation.scenario.resolve_gains.resolve_gains`; the controller is
    the same).

    Raises:
        ScenarioError: anything the core rejects, at the key path of the item
            that caused it (e.g. ``robots[2].urdf`` for a URDF that does not
            parse, ``edges[1].gain`` for a gain of the wrong size).
    """

    guarded = guarded_by(scenario)
    if load_robot == Robot.from_urdf:  # (a bound classmethod: a new object at each access, equal to the others)
        load_robot = _each_file_parsed_once()

    # robots
    robots = []
    initial = {}
    locks = {}
    for k, spec in enumerate(scenario.robots):
        locks[spec.name] = selection_locks(scenario, k, spec)
        try:
            robot = load_robot(
                spec.name, spec.urdf, placement(spec.xyz, spec.rpy), locked_joints=locks[spec.name],
                root_joint=spec.root_joint or "urdf",  # (no key: the URDF's own planar or floating root, if it has one)
            )
        except LockedJointError as error:
            raise scenario.error(f"robots[{k}].locked_joints", str(error)) from None
        except FormationError as error:
            if spec.root_joint is not None and _has_own_root(spec.urdf):
                raise scenario.error(
                    f"robots[{k}].root_joint",
                    f"the URDF {spec.urdf.name} has its own planar or floating joint, which is the robot's root: leave "
                    f"root_joint out to move it on that joint (root_joint: {spec.root_joint} would add a second root)",
                ) from None
            raise scenario.error(f"robots[{k}].{spec.source}", str(error)) from None
        robots.append(robot)
        initial[spec.name] = start_state(scenario, k, spec, robot, guarded)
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

    reference = leader_reference(scenario, by_name[scenario.leader], initial[scenario.leader].q, guarded)

    # controller gains, per robot, checked here so that errors name the right key; auto ones derived
    ctrl = scenario.controller
    gains = resolve_gains(scenario, graph, initial, guarded, precheck=precheck)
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
    postures_from_start = False
    if ctrl.type != "regulation":
        beta, epsilon = gains.beta, gains.epsilon
        law = DelayedFormationTracking if ctrl.propagation == "delayed" else FormationTracking
        postures = {}
        for k, spec in enumerate(scenario.robots):
            if spec.posture is not None and len(spec.posture) != by_name[spec.name].n:
                raise scenario.error(
                    f"robots[{k}].posture", f"expected {by_name[spec.name].n} joint positions, got {len(spec.posture)}"
                )
            postures[spec.name] = initial[spec.name].q if spec.posture is None else np.asarray(spec.posture, dtype=float)
        postures_from_start = gains.posture_gain > 0.0 and any(spec.posture is None for spec in scenario.robots)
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
        scenario, robots, graph, controller, reference, initial, settings, locks, offsets, gains, imperfections,
        _reads_initial(scenario, offsets, gains, postures_from_start),
    )
