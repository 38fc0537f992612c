"""Hand-written validation of a scenario document into :class:`Scenario` (key paths in every error)."""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..constraints import CONSTRAINT_KINDS
from ..errors import FormationError, list_choices
from ..example_robots import example_robot_by_name
from ..simulation import INTEGRATORS, SimulationSettings
from .errors import GainValue, KeyPath, ScenarioError, format_path
from .expressions import evaluate_expression
from .source import _compose, _Source
from .spec import (
    CONTROLLER_TYPES,
    PROPAGATIONS,
    REFERENCE_KINDS,
    CircleReferenceSpec,
    ConstantReferenceSpec,
    ConstraintSpec,
    ControllerSpec,
    EdgeSpec,
    OutputSpec,
    ReferenceSpec,
    RobotSpec,
    Scenario,
    SinusoidReferenceSpec,
    WaypointReferenceSpec,
)

# -- validation ----------------------------------------------------------------------------


_NAME_PATTERN = re.compile(r"^[A-Za-z0-9_.]+$")


class _Checker:
    """Hand-written validators that raise :class:`ScenarioError` at a key path."""

    def __init__(self, source: _Source) -> None:
        self.source = source

    def error(self, path: KeyPath, detail: str) -> ScenarioError:
        return self.source.error(path, detail)

    # structure

    def mapping(
        self,
        value: Any,
        path: KeyPath,
        *,
        required: Sequence[str] = (),
        optional: Sequence[str] | None = (),
        what: str = "a mapping",
        extensions: bool = False,
    ) -> dict[str, Any]:
        """A mapping with the given keys; ``optional=None`` accepts any other key (names the user chooses)."""
        if not isinstance(value, dict):
            raise self.error(path, f"expected {what} (key: value lines), got {_describe(value)}")
        valid = list(required) + list(optional or ())
        for key in value if optional is not None else ():
            if extensions and key.startswith("x-"):
                continue  # extension keys: free space for YAML anchors
            if key not in valid:
                raise self.error(path + (key,), _unknown(key, valid, "key"))
        for key in required:
            if key not in value:
                raise self.error(path + (key,), f"required key missing; expected {_EXPECTED.get(key, 'a value')}")
        return value

    def sequence(self, value: Any, path: KeyPath, *, what: str, min_length: int = 0) -> list:
        if not isinstance(value, list):
            raise self.error(path, f"expected {what}, got {_describe(value)}")
        if len(value) < min_length:
            raise self.error(path, f"expected at least {min_length} entries ({what}), got {len(value)}")
        return value

    def choice(self, value: Any, path: KeyPath, choices: Sequence[str], what: str) -> str:
        if not isinstance(value, str):
            raise self.error(path, f"expected {what}, one of {list_choices(choices)}; got {_describe(value)}")
        if value not in choices:
            raise self.error(path, _unknown(value, choices, what))
        return value

    def boolean(self, value: Any, path: KeyPath) -> bool:
        if not isinstance(value, bool):
            raise self.error(path, f"expected true or false, got {_describe(value)}")
        return value

    def text(self, value: Any, path: KeyPath, what: str = "a string") -> str:
        if not isinstance(value, str):
            raise self.error(path, f"expected {what}, got {_describe(value)}")
        return value

    def name(self, value: Any, path: KeyPath, what: str = "a name") -> str:
        if isinstance(value, bool) or not isinstance(value, (str, int)):
            raise self.error(path, f"expected {what} (a string), got {_describe(value)}")
        name = str(value)
        if not _NAME_PATTERN.match(name):
            raise self.error(
                path,
                f"expected {what} made of letters, digits, '_' and '.' (edges are named 'i-j'), got {name!r}",
            )
        return name

    # numbers

    def number(
        self,
        value: Any,
        path: KeyPath,
        *,
        positive: bool = False,
        nonnegative: bool = False,
        what: str = "a number",
    ) -> float:
        if isinstance(value, bool) or value is None:
            raise self.error(path, f"expected {what}, got {_describe(value)}")
        if isinstance(value, (int, float)):
            number = float(value)
            if not math.isfinite(number):
                raise self.error(path, f"expected {what}, got {value!r} (not finite)")
        elif isinstance(value, str):
            try:
                number = evaluate_expression(value)
            except ValueError as error:
                raise self.error(path, f"expected {what}: {error}") from None
        else:
            raise self.error(path, f"expected {what}, got {_describe(value)}")
        if positive and not number > 0:
            raise self.error(path, f"expected {what}; it must be > 0, got {_show(value, number)}")
        if nonnegative and not number >= 0:
            raise self.error(path, f"expected {what}; it must be >= 0, got {_show(value, number)}")
        return number

    def integer(self, value: Any, path: KeyPath, *, minimum: int, what: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(path, f"expected {what} (a whole number), got {_describe(value)}")
        if value < minimum:
            raise self.error(path, f"expected {what} >= {minimum}, got {value}")
        return value

    def vector(
        self,
        value: Any,
        path: KeyPath,
        *,
        length: int | None = None,
        positive: bool = False,
        nonnegative: bool = False,
        what: str = "a list of numbers",
    ) -> tuple[float, ...]:
        items = self.sequence(value, path, what=what, min_length=1)
        if length is not None and len(items) != length:
            raise self.error(path, f"expected {what} with {length} entries, got {len(items)}")
        return tuple(
            self.number(item, path + (k,), positive=positive, nonnegative=nonnegative) for k, item in enumerate(items)
        )

    def scalar_or_vector(
        self, value: Any, path: KeyPath, *, positive: bool = False, nonnegative: bool = False, what: str
    ) -> float | tuple[float, ...]:
        if isinstance(value, list):
            return self.vector(value, path, positive=positive, nonnegative=nonnegative, what=what)
        return self.number(value, path, positive=positive, nonnegative=nonnegative, what=what)

    def gain(self, value: Any, path: KeyPath, what: str) -> GainValue:
        """A positive scalar, a list of positive values (diagonal), or a square matrix (list of rows)."""
        expected = f"{what} (a positive number, a list of positive numbers or a square matrix)"
        if isinstance(value, list) and value and all(isinstance(row, list) for row in value):
            size = len(value)
            rows = []
            for k, row in enumerate(value):
                if len(row) != size:
                    raise self.error(path + (k,), f"expected a square matrix ({what}): row {k} has {len(row)} entries, expected {size}")
                rows.append(tuple(self.number(x, path + (k, m)) for m, x in enumerate(row)))
            return tuple(rows)
        if isinstance(value, list):
            return self.vector(value, path, positive=True, what=expected)
        return self.number(value, path, positive=True, what=expected)


_EXPECTED = {
    "robots": "a list of robots (name, urdf, ...)",
    "leader": "the name of the leader robot",
    "edges": "a list of edges (i, j, constraint, gain)",
    "controller": "a mapping with type, damping and the type's gains",
    "reference": "a mapping with the leader reference's kind and parameters",
    "simulation": "a mapping with duration and control_period",
    "name": "a name",
    "urdf": "a URDF file path, relative to the scenario file",
    "i": "the name of the edge's first robot",
    "j": "the name of the edge's second robot",
    "gain": "the edge gain K_ij (N·m/rad or N/m): a positive number, per-row list or matrix",
    "kind": "a kind",
    "type": "'regulation' or 'tracking'",
    "damping": "B_i (N·m·s/rad): a positive number, per-joint list or matrix",
    "leader_stiffness": "A_L (N·m/rad): a positive number, per-joint list or matrix",
    "lam": "lambda_L (1/s): a positive number or per-joint list",
    "beta": "beta_i: a positive number",
    "epsilon": "epsilon_i (1/s): a positive number",
    "duration": "a duration in seconds",
    "control_period": "the control period in seconds",
    "position": "the goal q_Ld (rad): a number or one per joint",
    "offset": "an offset",
    "amplitude": "the amplitude (rad): a number or one per joint",
    "frequency": "the frequency (Hz): a number or one per joint",
    "times": "a list of waypoint times (s)",
    "positions": "a list of waypoint positions (rad), one list per time",
    "frame_i": "the name of a frame of robot i",
    "frame_j": "the name of a frame of robot j",
}


def _describe(value: Any) -> str:
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, str):
        return f"the string {value!r}"
    return f"{value!r} ({type(value).__name__})"


def _show(value: Any, number: float) -> str:
    return f"{value!r} (= {number:g})" if isinstance(value, str) else f"{number:g}"


def _unknown(word: str, valid: Sequence[str], what: str) -> str:
    close = difflib.get_close_matches(word, list(valid), n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown {what} {word!r}{hint} (valid: {list_choices(valid)})"


# The keys of each section, in documentation order.
_TOP_KEYS = ("name", "description", "robots", "leader", "edges", "controller", "reference", "simulation", "outputs")
_ROBOT_KEYS = ("name", "urdf", "example-robot-data", "base", "initial", "gains", "locked_joints", "posture")
_EDGE_KEYS = ("i", "j", "constraint", "gain")
_CONTROLLER_KEYS = {
    "regulation": ("type", "damping", "leader_stiffness"),
    "tracking": ("type", "propagation", "damping", "lam", "beta", "epsilon", "pinv_damping", "posture_gain"),
}
_ALL_CONTROLLER_KEYS = ("type", "propagation", "damping", "leader_stiffness", "lam", "beta", "epsilon", "pinv_damping", "posture_gain")
_SIMULATION_KEYS = (
    "duration",
    "control_period",
    "integration_step",
    "integrator",
    "saturate_torques",
    "state_limit",
    "record_every",
)
_OUTPUT_KEYS = ("convergence_tolerance", "final_window", "figures", "dpi")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Raises:
        ScenarioError: the file cannot be read, is not valid YAML, or any key
            is unknown, missing or of the wrong type or range.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(str(path), "", "scenario file not found") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ScenarioError(str(path), "", f"cannot read the scenario file: {error}") from None
    return parse_scenario(text, path)


def parse_scenario(text: str, file: str | Path | None = None) -> Scenario:
    """Validate scenario YAML ``text``; relative URDF paths are relative to ``file``'s folder.

    Raises:
        ScenarioError: as :func:`load_scenario`.
    """
    file_path = Path(file) if file is not None else None
    source = _Source(str(file_path) if file_path is not None else "<string>")
    document = _compose(text, source)
    check = _Checker(source)
    top = check.mapping(
        document,
        (),
        required=("robots", "leader", "edges", "controller", "reference", "simulation"),
        optional=("name", "description", "outputs"),
        what="a mapping of scenario keys",
        extensions=True,
    )
    base_dir = file_path.resolve().parent if file_path is not None else Path.cwd()

    if "name" in top:
        name = check.name(top["name"], ("name",), "a scenario name")
    else:
        stem = file_path.stem if file_path is not None else "scenario"
        name = re.sub(r"[^A-Za-z0-9_.]+", "_", stem) or "scenario"
    description = check.text(top["description"], ("description",)) if "description" in top else ""

    controller_type = _controller_type(check, top["controller"])
    robots = _robots(check, top["robots"], base_dir, controller_type)
    names = [r.name for r in robots]
    leader = check.name(top["leader"], ("leader",), "the leader's name")
    if leader not in names:
        raise check.error(("leader",), _unknown(leader, names, "robot"))
    leader_index = names.index(leader)
    if robots[leader_index].epsilon is not None:
        raise check.error(
            ("robots", leader_index, "gains", "epsilon"),
            "the leader has no parent, so epsilon (eq. 32/46) does not apply to it",
        )
    edges = _edges(check, top["edges"], names)
    _check_topology(check, edges, names, leader, needs_tree=controller_type == "tracking")
    controller = _controller(check, top["controller"], controller_type)
    reference = _reference(check, top["reference"])
    simulation = _simulation(check, top["simulation"])
    outputs = _outputs(check, top.get("outputs", {}))
    return Scenario(
        name=name,
        file=file_path,
        robots=tuple(robots),
        leader=leader,
        edges=tuple(edges),
        controller=controller,
        reference=reference,
        simulation=simulation,
        outputs=outputs,
        description=description,
        lines={format_path(p): line for p, line in source.lines.items() if p},
    )


def _robots(check: _Checker, value: Any, base_dir: Path, controller_type: str) -> list[RobotSpec]:
    items = check.sequence(value, ("robots",), what="a list of robots", min_length=1)
    robots: list[RobotSpec] = []
    seen: dict[str, int] = {}
    for k, item in enumerate(items):
        path: KeyPath = ("robots", k)
        entry = check.mapping(item, path, required=("name",), optional=_ROBOT_KEYS[1:], what="a robot")
        name = check.name(entry["name"], path + ("name",), "a robot name")
        if name in seen:
            raise check.error(path + ("name",), f"robot name {name!r} is already used by robots[{seen[name]}]")
        seen[name] = k
        sources = [key for key in ("urdf", "example-robot-data") if key in entry]
        if len(sources) != 1:
            raise check.error(
                path,
                "expected exactly one of 'urdf' (a file path) or 'example-robot-data' (a robot name such "
                f"as 'ur5'), got {'both' if sources else 'neither'}",
            )
        if "urdf" in entry:
            urdf_text = check.text(entry["urdf"], path + ("urdf",), "a URDF file path")
            urdf = Path(urdf_text).expanduser()
            urdf = (base_dir / urdf).resolve() if not urdf.is_absolute() else urdf
            if not urdf.is_file():
                raise check.error(path + ("urdf",), f"URDF file not found: {urdf}")
        else:
            robot_name = check.text(entry["example-robot-data"], path + ("example-robot-data",), "a robot name")
            try:
                urdf = example_robot_by_name(robot_name)
            except FormationError as error:
                raise check.error(path + ("example-robot-data",), str(error)) from None
        locked: tuple[tuple[str, float], ...] = ()
        if "locked_joints" in entry:
            table = check.mapping(entry["locked_joints"], path + ("locked_joints",), optional=None, what="joint names with the values (rad or m) they are locked at")
            locked = tuple(
                (str(joint), check.number(value, path + ("locked_joints", str(joint)), what="a joint value in rad or m"))
                for joint, value in table.items()
            )
        posture = None
        if "posture" in entry:
            posture = check.vector(entry["posture"], path + ("posture",), what="joint positions in rad")
        xyz: tuple[float, ...] = (0.0, 0.0, 0.0)
        rpy: tuple[float, ...] = (0.0, 0.0, 0.0)
        if "base" in entry:
            base = check.mapping(entry["base"], path + ("base",), optional=("xyz", "rpy"), what="a base placement")
            if "xyz" in base:
                xyz = check.vector(base["xyz"], path + ("base", "xyz"), length=3, what="a position [x, y, z] in m")
            if "rpy" in base:
                rpy = check.vector(base["rpy"], path + ("base", "rpy"), length=3, what="angles [roll, pitch, yaw] in rad")
        q0 = v0 = None
        if "initial" in entry:
            initial = check.mapping(entry["initial"], path + ("initial",), optional=("q", "v"), what="an initial state")
            if "q" in initial:
                q0 = check.vector(initial["q"], path + ("initial", "q"), what="joint positions in rad")
            if "v" in initial:
                v0 = check.vector(initial["v"], path + ("initial", "v"), what="joint velocities in rad/s")
        damping = beta = epsilon = None
        if "gains" in entry:
            allowed = ("damping",) if controller_type == "regulation" else ("damping", "beta", "epsilon")
            gains = check.mapping(entry["gains"], path + ("gains",), optional=allowed, what="per-robot gains")
            if "damping" in gains:
                damping = check.gain(gains["damping"], path + ("gains", "damping"), "damping B_i (N·m·s/rad)")
            if "beta" in gains:
                beta = check.number(gains["beta"], path + ("gains", "beta"), positive=True, what="beta_i")
            if "epsilon" in gains:
                epsilon = check.number(gains["epsilon"], path + ("gains", "epsilon"), positive=True, what="epsilon_i (1/s)")
        robots.append(RobotSpec(name, urdf, tuple(xyz), tuple(rpy), q0, v0, damping, beta, epsilon, locked, posture, sources[0]))  # type: ignore[arg-type]
    return robots


def _edges(check: _Checker, value: Any, names: list[str]) -> list[EdgeSpec]:
    items = check.sequence(value, ("edges",), what="a list of edges")
    if len(names) > 1 and not items:
        raise check.error(("edges",), f"expected at least one edge to join {len(names)} robots, got none")
    edges: list[EdgeSpec] = []
    pairs: dict[frozenset[str], int] = {}
    for k, item in enumerate(items):
        path: KeyPath = ("edges", k)
        entry = check.mapping(item, path, required=("i", "j", "gain"), optional=("constraint",), what="an edge")
        ends = []
        for side in ("i", "j"):
            robot = check.name(entry[side], path + (side,), "a robot name")
            if robot not in names:
                raise check.error(path + (side,), _unknown(robot, names, "robot"))
            ends.append(robot)
        i, j = ends
        if i == j:
            raise check.error(path + ("j",), f"an edge must join two different robots, got {i!r} twice")
        pair = frozenset(ends)
        if pair in pairs:
            raise check.error(path, f"robots {i!r} and {j!r} are already joined by edges[{pairs[pair]}]; one edge per pair")
        pairs[pair] = k
        constraint = _constraint(check, entry.get("constraint", "joint_sync"), path + ("constraint",))
        gain = check.gain(entry["gain"], path + ("gain",), "the edge gain K_ij")
        edges.append(EdgeSpec(i, j, constraint, gain))
    return edges


def _constraint(check: _Checker, value: Any, path: KeyPath) -> ConstraintSpec:
    kinds = sorted(CONSTRAINT_KINDS)
    if isinstance(value, str):  # shorthand: constraint: joint_sync
        value = {"kind": value}
    entry = check.mapping(
        value, path, required=("kind",), optional=("offset", "frame_i", "frame_j", "axes", "offset_xyz", "offset_rpy"), what="a constraint"
    )
    kind = check.choice(entry["kind"], path + ("kind",), kinds, "constraint kind")
    if kind == "joint_sync":
        entry = check.mapping(entry, path, required=("kind",), optional=("offset",), what="a joint_sync constraint")
        offset = check.scalar_or_vector(entry.get("offset", 0.0), path + ("offset",), what="an offset in rad (number or one per joint)")
        return ConstraintSpec(kind, {"offset": offset})
    if kind == "frame_offset":
        entry = check.mapping(
            entry, path, required=("kind", "frame_i", "frame_j"), optional=("offset", "axes"), what="a frame_offset constraint"
        )
        parameters: dict[str, Any] = {
            "frame_i": check.text(entry["frame_i"], path + ("frame_i",), "a frame name of robot i"),
            "frame_j": check.text(entry["frame_j"], path + ("frame_j",), "a frame name of robot j"),
        }
        axes = check.text(entry.get("axes", "xyz"), path + ("axes",), "constrained world axes such as 'xyz' or 'xz'")
        if not axes or any(a not in "xyz" for a in axes) or len(set(axes)) != len(axes):
            raise check.error(path + ("axes",), f"expected distinct letters among 'x', 'y', 'z' (e.g. 'xz'), got {axes!r}")
        parameters["axes"] = axes
        if "offset" in entry:
            offset = check.vector(entry["offset"], path + ("offset",), what="an offset p_i - p_j in m")
            if len(offset) not in (3, len(axes)):
                raise check.error(
                    path + ("offset",),
                    f"expected 3 entries (x, y, z) or one per constrained axis ({len(axes)}), got {len(offset)}",
                )
            parameters["offset"] = offset
        return ConstraintSpec(kind, parameters)
    if kind == "frame_pose":
        entry = check.mapping(
            entry, path, required=("kind", "frame_i", "frame_j"), optional=("offset_xyz", "offset_rpy"), what="a frame_pose constraint"
        )
        return ConstraintSpec(
            kind,
            {
                "frame_i": check.text(entry["frame_i"], path + ("frame_i",), "a frame name of robot i"),
                "frame_j": check.text(entry["frame_j"], path + ("frame_j",), "a frame name of robot j"),
                "offset_xyz": check.vector(entry.get("offset_xyz", [0, 0, 0]), path + ("offset_xyz",), length=3, what="the desired position of frame_i in frame_j, m"),
                "offset_rpy": check.vector(entry.get("offset_rpy", [0, 0, 0]), path + ("offset_rpy",), length=3, what="the desired orientation of frame_i in frame_j, roll-pitch-yaw rad"),
            },
        )
    # A kind the core added later: pass its parameters through, the core validates them.
    return ConstraintSpec(kind, {k: v for k, v in entry.items() if k != "kind"})  # pragma: no cover


def _check_topology(check: _Checker, edges: list[EdgeSpec], names: list[str], leader: str, needs_tree: bool) -> None:
    parent = {name: name for name in names}

    def root(name: str) -> str:
        while parent[name] != name:
            parent[name] = parent[parent[name]]
            name = parent[name]
        return name

    for k, edge in enumerate(edges):
        a, b = root(edge.i), root(edge.j)
        if a == b and needs_tree:
            raise check.error(
                ("edges", k),
                f"edge {edge.i}-{edge.j} closes a cycle, but controller.type 'tracking' propagates the "
                f"reference down a tree ({len(names)} robots need exactly {len(names) - 1} edges); "
                "remove an edge or use controller.type 'regulation'",
            )
        parent[a] = b
    for k, name in enumerate(names):
        if root(name) != root(leader):
            raise check.error(
                ("robots", k),
                f"robot {name!r} is not connected to the leader {leader!r} by any chain of edges",
            )


def _controller_type(check: _Checker, value: Any) -> str:
    entry = check.mapping(value, ("controller",), required=("type",), optional=_ALL_CONTROLLER_KEYS[1:], what="a controller")
    return check.choice(entry["type"], ("controller", "type"), CONTROLLER_TYPES, "controller type")


def _controller(check: _Checker, value: Any, kind: str) -> ControllerSpec:
    path: KeyPath = ("controller",)
    valid = _CONTROLLER_KEYS[kind]
    for key in value:
        if key not in valid and key in _ALL_CONTROLLER_KEYS:
            other = next(t for t in CONTROLLER_TYPES if key in _CONTROLLER_KEYS[t])
            raise check.error(path + (key,), f"only used by controller.type {other!r}, not {kind!r}")
    required = ("type", "damping", "leader_stiffness") if kind == "regulation" else ("type", "damping", "lam", "beta", "epsilon")
    entry = check.mapping(value, path, required=required, optional=[k for k in valid if k not in required], what="a controller")
    damping = check.gain(entry["damping"], path + ("damping",), "damping B_i (N·m·s/rad)")
    if kind == "regulation":
        stiffness = check.gain(entry["leader_stiffness"], path + ("leader_stiffness",), "leader stiffness A_L (N·m/rad)")
        return ControllerSpec(kind, None, damping, leader_stiffness=stiffness)
    propagation = check.choice(entry.get("propagation", "delayed"), path + ("propagation",), PROPAGATIONS, "propagation")
    return ControllerSpec(
        kind,
        propagation,
        damping,
        lam=check.gain(entry["lam"], path + ("lam",), "lambda_L (1/s)"),
        beta=check.number(entry["beta"], path + ("beta",), positive=True, what="beta_i"),
        epsilon=check.number(entry["epsilon"], path + ("epsilon",), positive=True, what="epsilon_i (1/s)"),
        pinv_damping=check.number(entry.get("pinv_damping", 0.0), path + ("pinv_damping",), nonnegative=True, what="pinv_damping mu"),
        posture_gain=check.number(entry.get("posture_gain", 0.0), path + ("posture_gain",), nonnegative=True, what="posture_gain k_n (1/s)"),
    )


def _reference(check: _Checker, value: Any) -> ReferenceSpec:
    path: KeyPath = ("reference",)
    entry = check.mapping(
        value,
        path,
        required=("kind",),
        optional=("position", "offset", "amplitude", "frequency", "phase", "times", "positions", "frame", "center", "radius", "normal", "ik_gain"),
        what="a leader reference",
    )
    kind = check.choice(entry["kind"], path + ("kind",), REFERENCE_KINDS, "reference kind")
    if kind == "constant":
        entry = check.mapping(entry, path, required=("kind", "position"), what="a constant reference")
        return ConstantReferenceSpec(check.scalar_or_vector(entry["position"], path + ("position",), what="a goal in rad"))
    if kind == "sinusoid":
        entry = check.mapping(
            entry, path, required=("kind", "offset", "amplitude", "frequency"), optional=("phase",), what="a sinusoid reference"
        )
        return SinusoidReferenceSpec(
            offset=check.scalar_or_vector(entry["offset"], path + ("offset",), what="an offset in rad"),
            amplitude=check.scalar_or_vector(entry["amplitude"], path + ("amplitude",), what="an amplitude in rad"),
            frequency=check.scalar_or_vector(entry["frequency"], path + ("frequency",), nonnegative=True, what="a frequency in Hz"),
            phase=check.scalar_or_vector(entry.get("phase", 0.0), path + ("phase",), what="a phase in rad"),
        )
    if kind == "circle":
        entry = check.mapping(
            entry, path, required=("kind", "frame", "center", "radius", "frequency"), optional=("normal", "phase", "ik_gain"), what="a circle reference"
        )
        return CircleReferenceSpec(
            frame=check.text(entry["frame"], path + ("frame",), "a frame of the leader"),
            center=check.vector(entry["center"], path + ("center",), length=3, what="the circle's center [x, y, z] in m (world)"),
            radius=check.number(entry["radius"], path + ("radius",), positive=True, what="a radius in m"),
            frequency=check.number(entry["frequency"], path + ("frequency",), nonnegative=True, what="a frequency in Hz"),
            normal=check.vector(entry.get("normal", [0, 0, 1]), path + ("normal",), length=3, what="the circle plane's normal"),
            phase=check.number(entry.get("phase", 0.0), path + ("phase",), what="a phase in rad"),
            ik_gain=check.number(entry.get("ik_gain", 10.0), path + ("ik_gain",), positive=True, what="ik_gain in 1/s"),
        )
    entry = check.mapping(entry, path, required=("kind", "times", "positions"), what="a waypoints reference")
    times = check.vector(entry["times"], path + ("times",), nonnegative=True, what="waypoint times in s")
    for k in range(1, len(times)):
        if times[k] <= times[k - 1]:
            raise check.error(path + ("times", k), f"waypoint times must increase strictly: {times[k]:g} s after {times[k - 1]:g} s")
    rows = check.sequence(entry["positions"], path + ("positions",), what="a list of joint positions, one per time")
    if len(rows) != len(times):
        raise check.error(path + ("positions",), f"expected one position list per time ({len(times)}), got {len(rows)}")
    positions = tuple(check.vector(row, path + ("positions", k), what="joint positions in rad") for k, row in enumerate(rows))
    for k, row in enumerate(positions):
        if len(row) != len(positions[0]):
            raise check.error(path + ("positions", k), f"expected {len(positions[0])} entries like positions[0], got {len(row)}")
    return WaypointReferenceSpec(times, positions)


def _simulation(check: _Checker, value: Any) -> SimulationSettings:
    path: KeyPath = ("simulation",)
    entry = check.mapping(value, path, required=("duration", "control_period"), optional=_SIMULATION_KEYS[2:], what="simulation settings")
    duration = check.number(entry["duration"], path + ("duration",), positive=True, what="a duration in s")
    period = check.number(entry["control_period"], path + ("control_period",), positive=True, what="a control period in s")
    if duration < period:
        raise check.error(path + ("duration",), f"must be at least the control period ({period:g} s), got {duration:g}")
    step = None
    if entry.get("integration_step") is not None:
        step = check.number(entry["integration_step"], path + ("integration_step",), positive=True, what="an integration step in s")
        ratio = period / step
        if step > period * (1 + 1e-12) or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise check.error(
                path + ("integration_step",),
                f"must divide the control period ({period:g} s) a whole number of times, got {step:g} s",
            )
    integrator = check.choice(entry.get("integrator", "rk4"), path + ("integrator",), INTEGRATORS, "integrator")
    saturate = check.boolean(entry.get("saturate_torques", False), path + ("saturate_torques",))
    limit: float | None = 1e3
    if "state_limit" in entry:
        limit = None if entry["state_limit"] is None else check.number(
            entry["state_limit"], path + ("state_limit",), positive=True, what="a state limit in rad and rad/s (or null for none)"
        )
    record_every = check.integer(entry.get("record_every", 1), path + ("record_every",), minimum=1, what="record_every")
    return SimulationSettings(
        duration=duration,
        control_period=period,
        integration_step=step,
        integrator=integrator,
        saturate_torques=saturate,
        state_limit=limit,
        record_every=record_every,
    )


def _outputs(check: _Checker, value: Any) -> OutputSpec:
    path: KeyPath = ("outputs",)
    entry = check.mapping(value, path, optional=_OUTPUT_KEYS, what="output settings")
    default = OutputSpec()
    return OutputSpec(
        convergence_tolerance=check.number(
            entry.get("convergence_tolerance", default.convergence_tolerance),
            path + ("convergence_tolerance",),
            positive=True,
            what="a tolerance (rad, or the constraint's unit)",
        ),
        final_window=check.number(entry.get("final_window", default.final_window), path + ("final_window",), positive=True, what="a window in s"),
        figures=check.boolean(entry.get("figures", default.figures), path + ("figures",)),
        dpi=check.integer(entry.get("dpi", default.dpi), path + ("dpi",), minimum=10, what="dpi"),
    )


