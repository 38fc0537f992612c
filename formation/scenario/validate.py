"""Validation of a scenario document into :class:`Scenario` (key paths in every error).

The keys, their values and the checks within one section are the models of
:mod:`.format`; what stays here is what spans sections (robot names, edges
joining known robots, a tree for tracking, the network's delays against the
controller and the run, the run's sizes) and how the models become the
:mod:`.spec` dataclasses the rest of the code reads.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from ..errors import FormationError
from ..example_robots import example_robot_by_name
from ..simulation import SimulationSettings
from . import format as fmt
from .bounds import check_bounds
from .errors import KeyPath, format_path
from .sizes import check_sizes
from .source import parse_yaml, Source, read_document
from .spec import (
    CircleReferenceSpec,
    ConstantReferenceSpec,
    ConstraintSpec,
    ControllerSpec,
    EdgeSpec,
    FrameWaypointsReferenceSpec,
    LinkSpec,
    ModelErrorSpec,
    NetworkSpec,
    OutputSpec,
    PayloadSpec,
    RobotSpec,
    Scenario,
    SensingSpec,
    SensorSpec,
    SinusoidReferenceSpec,
    WaypointReferenceSpec,
)
from .values import first_refusal, section_reuse, unknown


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Raises:
        ScenarioError: the file cannot be read, is not valid YAML, or any key
            is unknown, missing or of the wrong type or range.
    """
    path = Path(path)
    return parse_scenario(read_document(path, "scenario file"), path)  # size-limited (scenario/limits.py)


def parse_scenario(text: str, file: str | Path | None = None) -> Scenario:
    """Validate scenario YAML ``text``; relative URDF paths are relative to ``file``'s folder.

    Raises:
        ScenarioError: as :func:`load_scenario`.
    """
    file_path = Path(file) if file is not None else None
    source = Source(str(file_path) if file_path is not None else "<string>")
    return scenario_from_document(parse_yaml(text, source), file_path, source)


def validated(model: type, document: Any, error: Any) -> Any:
    """``model`` validated from ``document``; the first refusal raised as ``error(path, detail)``.

    Shared with the study files (:mod:`formation.study.spec`): one way of turning
    pydantic's errors into one message at one key path.
    """
    try:
        return model.model_validate(document)
    except ValidationError as failure:
        refusal = first_refusal(failure)
        raise error(refusal.at, refusal.detail) from None


def scenario_from_document(document: Any, file: str | Path | None = None, source: Source | None = None) -> Scenario:
    """Validate a scenario document of plain values (dicts, lists, numbers, strings), as YAML reads into.

    What :func:`parse_scenario` does after reading the YAML; without a
    ``source`` (from the YAML, with each key's line) errors name no line.
    ``formation-study`` validates its points' documents this way, with no
    YAML text in between. The document is not modified.

    Raises:
        ScenarioError: as :func:`load_scenario`.
    """
    file_path = Path(file) if file is not None else None
    if source is None:
        source = Source(str(file_path) if file_path is not None else "<string>")
    top = validated(fmt.ScenarioFile, document, source.error)
    check_bounds(top, top.simulation.control_period, source.error)
    reuse = section_reuse()
    if file_path is None:
        base_dir = Path.cwd()
    elif reuse is None:
        base_dir = file_path.resolve().parent
    else:
        base_dir = reuse.remembered(("folder", file_path), lambda: file_path.resolve().parent)
    if top.name is not None:
        name = top.name
    else:
        stem = file_path.stem if file_path is not None else "scenario"
        name = re.sub(r"[^A-Za-z0-9_.]+", "_", stem) or "scenario"
    ctrl = top.controller
    # (a section built from sections a study's points share is built once: SectionReuse.built)
    built = reuse.built if reuse is not None else (lambda key, models, build: build())
    robots = [
        built(("robot", k, base_dir, ctrl.type), (robot,), lambda k=k, robot=robot: _robot(source, k, robot, base_dir, ctrl.type))
        for k, robot in enumerate(top.robots)
    ]
    names = [r.name for r in robots]
    for k, robot in enumerate(names):
        if robot in names[:k]:
            raise source.error(("robots", k, "name"), f"robot name {robot!r} is already used by robots[{names.index(robot)}]")
    if top.leader not in names:
        raise source.error(("leader",), unknown(top.leader, names, "robot"))
    leader = names.index(top.leader)
    if robots[leader].epsilon is not None:
        raise source.error(("robots", leader, "gains", "epsilon"), "the leader has no parent, so epsilon (eq. 32/46) does not apply to it")
    edges = built(("edges", tuple(names)), tuple(top.edges), lambda: tuple(_edges(source, top.edges, names)))
    _check_topology(source, edges, names, top.leader, needs_tree=ctrl.type == "tracking")
    tracking = ctrl.type == "tracking"
    controller = built(("controller",), (ctrl,), lambda: ControllerSpec(
        ctrl.type, ctrl.propagation if tracking else None, ctrl.damping,
        leader_stiffness=None if tracking else ctrl.leader_stiffness,
        **({"lam": ctrl.lam, "beta": ctrl.beta, "epsilon": ctrl.epsilon, "pinv_damping": ctrl.pinv_damping,
            "posture_gain": ctrl.posture_gain} if tracking else {}),
    ))
    reference = built(("reference",), (top.reference,), lambda: _reference(top.reference))
    network = built(("network",), (top.network,), lambda: NetworkSpec(**dict(top.network))) if top.network is not None else None
    _check_delays(source, network, edges, controller)
    scenario = Scenario(
        name=name,
        file=file_path,
        robots=tuple(robots),
        leader=top.leader,
        edges=tuple(edges),
        controller=controller,
        reference=reference,
        simulation=built(("simulation",), (top.simulation,), lambda: SimulationSettings(**dict(top.simulation))),
        outputs=built(("outputs",), (top.outputs,), lambda: OutputSpec(**dict(top.outputs))),
        description=top.description,
        network=network,
        sensing=built(("sensing",), (top.sensing,), lambda: SensingSpec(**dict(top.sensing))) if top.sensing is not None else None,
        lines={format_path(p): line for p, line in source.lines.items() if p},
    )
    check_sizes(scenario)
    return scenario


def _reference(section) -> Any:
    written = dict(section)
    if written.get("pose") is not None:  # a constant goal's root pose
        written["pose"] = (written["pose"].xyz, written["pose"].rpy)
    return _REFERENCES[section.kind](**written)


_REFERENCES = {
    "constant": ConstantReferenceSpec,
    "sinusoid": SinusoidReferenceSpec,
    "waypoints": WaypointReferenceSpec,
    "circle": CircleReferenceSpec,
    "frame_waypoints": FrameWaypointsReferenceSpec,
}


def _robot(source: Source, k: int, robot: fmt.Robot, base_dir: Path, controller_type: str) -> RobotSpec:
    path: KeyPath = ("robots", k)
    for n, joint in enumerate(robot.joints or ()):
        if joint in robot.joints[:n]:
            first = format_path(path + ("joints", robot.joints.index(joint)))
            raise source.error(path + ("joints", n), f"{joint!r} is listed twice (first at {first})")
    if controller_type != "tracking":  # beta, epsilon: tracking only (a key of another law is no key here)
        for written in ("beta", "epsilon"):
            if getattr(robot.gains, written) is not None:
                raise source.error(path + ("gains", written), unknown(written, ["damping"], "key"))
    if robot.urdf is not None:
        reuse = section_reuse()

        def find() -> Path:
            return _urdf_file(source, path, robot.urdf, base_dir)
        urdf = find() if reuse is None else reuse.remembered(("urdf", base_dir, robot.urdf), find)
    else:
        try:
            urdf = example_robot_by_name(robot.example_robot_data)
        except FormationError as error:
            raise source.error(path + ("example-robot-data",), str(error)) from None
    error = robot.model_error
    return RobotSpec(
        robot.name, urdf, robot.base.xyz, robot.base.rpy, robot.initial.q, robot.initial.v,
        robot.gains.damping, robot.gains.beta, robot.gains.epsilon, robot.locked_joints or (), robot.posture,
        "urdf" if robot.urdf is not None else "example-robot-data", robot.joints,
        SensorSpec(**dict(robot.sensing)) if robot.sensing is not None else None,
        None if error is None else ModelErrorSpec(
            error.mass_scale, PayloadSpec(**dict(error.payload)) if error.payload is not None else None,
            error.viscous_friction, error.coulomb_friction,
        ),
        robot.root_joint,
        None if robot.initial.pose is None else (robot.initial.pose.xyz, robot.initial.pose.rpy),
        robot.initial.twist,
    )


def _urdf_file(source: Source, path: KeyPath, written: str, base_dir: Path) -> Path:
    """The URDF file ``written`` at ``path`` (relative to ``base_dir``), which must exist and be a file."""
    urdf = Path(written).expanduser()
    urdf = (base_dir / urdf).resolve() if not urdf.is_absolute() else urdf
    if urdf.is_dir():
        raise source.error(path + ("urdf",), f"{urdf} is a directory; expected a URDF file")
    if not urdf.exists():
        raise source.error(path + ("urdf",), f"URDF file not found: {urdf}")
    return urdf


def _edges(source: Source, items: list, names: list[str]) -> list[EdgeSpec]:
    if len(names) > 1 and not items:
        raise source.error(("edges",), f"expected at least one edge to join {len(names)} robots, got none")
    edges: list[EdgeSpec] = []
    pairs: dict[frozenset[str], int] = {}
    for k, edge in enumerate(items):
        path: KeyPath = ("edges", k)
        for side in ("i", "j"):
            if getattr(edge, side) not in names:
                raise source.error(path + (side,), unknown(getattr(edge, side), names, "robot"))
        if edge.i == edge.j:
            raise source.error(path + ("j",), f"an edge must join two different robots, got {edge.i!r} twice")
        pair = frozenset((edge.i, edge.j))
        if pair in pairs:
            raise source.error(path, f"robots {edge.i!r} and {edge.j!r} are already joined by edges[{pairs[pair]}]; one edge per pair")
        pairs[pair] = k
        link = LinkSpec(**dict(edge.network)) if edge.network is not None else None
        edges.append(EdgeSpec(edge.i, edge.j, ConstraintSpec(edge.constraint.kind, edge.constraint.parameters()), edge.gain, link))
    return edges


def _check_topology(source: Source, edges: list[EdgeSpec], names: list[str], leader: str, needs_tree: bool) -> None:
    parent = {name: name for name in names}

    def root(name: str) -> str:
        while parent[name] != name:
            parent[name] = parent[parent[name]]
            name = parent[name]
        return name

    for k, edge in enumerate(edges):
        a, b = root(edge.i), root(edge.j)
        if a == b and needs_tree:
            raise source.error(
                ("edges", k),
                f"edge {edge.i}-{edge.j} closes a cycle, but controller.type 'tracking' propagates the reference down a tree "
                f"({len(names)} robots need exactly {len(names) - 1} edges); remove an edge or use controller.type 'regulation'",
            )
        parent[a] = b
    for k, name in enumerate(names):
        if root(name) != root(leader):
            raise source.error(("robots", k), f"robot {name!r} is not connected to the leader {leader!r} by any chain of edges")


def _check_delays(source: Source, network: NetworkSpec | None, edges: list[EdgeSpec], controller: ControllerSpec) -> None:
    """``message_delay`` only where messages go, and at least 1 with delayed propagation."""
    places = [(("network", "message_delay"), network.message_delay if network else None)]
    places += [(("edges", k, "network", "message_delay"), e.network.message_delay) for k, e in enumerate(edges) if e.network]
    for where, delay in places:
        if delay is None:
            continue
        if controller.type != "tracking":
            raise source.error(
                where,
                "only controller.type 'tracking' sends reference messages (q̇_p, q̈_p); regulation has none to delay "
                "(state_delay delays the neighbour states)",
            )
        if controller.propagation == "delayed" and delay < 1:
            raise source.error(
                where,
                "controller.propagation 'delayed' uses a message from an earlier sample (message_delay >= 1, eq. 46 is 1), "
                f"got {delay}; for messages within the sample write controller.propagation: instant",
            )
