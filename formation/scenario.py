"""Scenario files: YAML → validated :class:`Scenario` → built robots, graph, controller, settings.

The flow has two steps so that every mistake is reported before anything runs:

1. :func:`load_scenario` (or :func:`parse_scenario` for text) reads the YAML
   with ``yaml.SafeLoader`` *node by node* (``yaml.compose``), so that every
   value keeps its line number, and validates it by hand into plain frozen
   dataclasses. No robot model is loaded yet.
2. :func:`build` loads the URDFs and makes the core objects (:class:`Robot`,
   :class:`FormationGraph`, the controller, the leader reference, the initial
   states and :class:`SimulationSettings`). Errors the core raises here (a
   URDF that does not parse, a gain of the wrong size, an unknown frame, ...)
   are mapped back to the key path of the item that caused them.

Every error is a :class:`ScenarioError` whose message reads
``<file>: <key path>: <what was expected> (line N)``, e.g.
``paper.yaml: edges[3].gain: expected a positive number, got -1 (line 41)``.

Numbers may be written as simple expressions in strings or plain scalars:
``pi/4``, ``-pi/3``, ``30*deg``, ``2*pi*0.5``, ``sqrt(2)/2``, ``1e-3``
(the names are ``pi``, ``tau``, ``e``, ``deg`` = π/180; the functions
``sqrt``, ``sin``, ``cos``; the operators ``+ - * / **`` and parentheses).
The format is documented key by key in ``docs/scenarios.md``.
"""

from __future__ import annotations

import ast
import difflib
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Union

import yaml

from .errors import FormationError, LockedJointError, list_choices
from .constraints import CONSTRAINT_KINDS
from .example_robots import example_robot_by_name
from .simulation import INTEGRATORS, SimulationSettings
from .task_reference import CirclePath, TaskSpaceReference

__all__ = [
    "BuiltScenario",
    "CircleReferenceSpec",
    "ConstantReferenceSpec",
    "ConstraintSpec",
    "ControllerSpec",
    "EdgeSpec",
    "OutputSpec",
    "RobotSpec",
    "Scenario",
    "ScenarioError",
    "SinusoidReferenceSpec",
    "WaypointReferenceSpec",
    "build",
    "evaluate_expression",
    "load_scenario",
    "parse_scenario",
]

#: Key paths are tuples of mapping keys (str) and list indices (int).
KeyPath = tuple[Union[str, int], ...]

#: A gain as written: a scalar, one value per axis, or a matrix (list of rows).
GainValue = Union[float, tuple[float, ...], tuple[tuple[float, ...], ...]]

CONTROLLER_TYPES = ("regulation", "tracking")
PROPAGATIONS = ("instant", "delayed")
REFERENCE_KINDS = ("constant", "sinusoid", "waypoints", "circle")

def _constraint_units() -> dict[str, str]:
    """Unit of each constraint kind's residual, for summaries and figure labels."""
    return {kind: cls.unit for kind, cls in CONSTRAINT_KINDS.items()}


_NAME_PATTERN = re.compile(r"^[A-Za-z0-9_.]+$")


def format_path(path: Sequence[str | int]) -> str:
    """``("edges", 3, "gain")`` → ``"edges[3].gain"``."""
    text = ""
    for part in path:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += f".{part}" if text else str(part)
    return text


class ScenarioError(FormationError):
    """A scenario file is unreadable, malformed or describes something the core rejects.

    Attributes:
        file: the scenario file (or ``"<string>"``).
        path: the key path of the offending item, e.g. ``"edges[3].gain"`` (may be empty).
        line: 1-based line of that item in the file, when known.
        detail: what was expected.
    """

    def __init__(self, file: str, path: str, detail: str, line: int | None = None) -> None:
        self.file = file
        self.path = path
        self.detail = detail
        self.line = line
        where = f"{file}: {path}: " if path else f"{file}: "
        suffix = f" (line {line})" if line is not None else ""
        super().__init__(f"{where}{detail}{suffix}")


# -- numbers as expressions ----------------------------------------------------------------

_CONSTANTS = {"pi": math.pi, "tau": math.tau, "e": math.e, "deg": math.pi / 180.0}
_FUNCTIONS: dict[str, Callable[[float], float]] = {"sqrt": math.sqrt, "sin": math.sin, "cos": math.cos}
_BINARY = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}


def evaluate_expression(text: str) -> float:
    """Evaluate a small arithmetic expression such as ``"pi/4"`` or ``"30*deg"``.

    Raises:
        ValueError: anything but numbers, ``pi tau e deg``, ``sqrt sin cos``,
            ``+ - * / **`` and parentheses, or a result that is not a finite number.
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError:
        raise ValueError(f"{text!r} is not a number or an arithmetic expression") from None

    def value(node: ast.AST) -> float:
        if isinstance(node, ast.Constant) and type(node.value) in (int, float):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id in _CONSTANTS:
            return _CONSTANTS[node.id]
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
            operand = value(node.operand)
            return -operand if isinstance(node.op, ast.USub) else operand
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            left, right = value(node.left), value(node.right)
            if isinstance(node.op, ast.Pow) and (abs(right) > 64 or abs(left) > 1e6):
                raise ValueError(f"{text!r}: power out of range")
            return _BINARY[type(node.op)](left, right)
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in _FUNCTIONS
            and len(node.args) == 1
            and not node.keywords
        ):
            return _FUNCTIONS[node.func.id](value(node.args[0]))
        if isinstance(node, ast.Name):
            raise ValueError(
                f"unknown name {node.id!r} in {text!r}; known names: {list_choices(_CONSTANTS)}, "
                f"functions: {list_choices(_FUNCTIONS)}"
            )
        raise ValueError(f"{text!r} is not a number or an arithmetic expression")

    try:
        result = value(tree.body)
    except (ZeroDivisionError, OverflowError, TypeError) as error:
        raise ValueError(f"{text!r} cannot be evaluated: {error}") from None
    if isinstance(result, complex) or not math.isfinite(result):
        raise ValueError(f"{text!r} does not evaluate to a finite real number")
    return result


# -- YAML with line numbers ----------------------------------------------------------------


class _Source:
    """The file name and the line of every key path, for error messages."""

    def __init__(self, file: str, lines: dict[KeyPath, int] | None = None) -> None:
        self.file = file
        self.lines: dict[KeyPath, int] = {} if lines is None else lines

    def line(self, path: KeyPath) -> int | None:
        """Line of ``path``, or of its nearest ancestor that has one."""
        path = tuple(path)
        while True:
            if path in self.lines:
                return self.lines[path]
            if not path:
                return None
            path = path[:-1]

    def error(self, path: KeyPath, detail: str) -> ScenarioError:
        return ScenarioError(self.file, format_path(path), detail, self.line(path))


_CONSTRUCTOR = yaml.constructor.SafeConstructor()


def _compose(text: str, source: _Source) -> Any:
    """YAML text → plain Python values, recording each value's line in ``source.lines``."""
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        problem = error.problem or error.context or "invalid YAML"
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        raise ScenarioError(source.file, "", f"YAML syntax error: {problem}{where}") from None
    except yaml.YAMLError as error:
        raise ScenarioError(source.file, "", f"YAML error: {error}") from None
    if node is None:
        raise ScenarioError(source.file, "", "the file is empty; expected a mapping of scenario keys")
    return _convert(node, (), source, set())


def _forget_lines(source: _Source, path: KeyPath) -> None:
    """Drop the recorded lines below ``path`` (a merged value being overridden)."""
    for known in [p for p in source.lines if len(p) > len(path) and p[: len(path)] == path]:
        del source.lines[known]


def _convert(node: yaml.Node, path: KeyPath, source: _Source, active: set[int]) -> Any:
    source.lines.setdefault(path, node.start_mark.line + 1)
    if id(node) in active:
        raise source.error(path, "a YAML alias refers to itself (recursive structure)")
    if isinstance(node, yaml.ScalarNode):
        try:
            return _CONSTRUCTOR.construct_object(node, deep=True)
        except yaml.constructor.ConstructorError as error:
            raise source.error(path, f"cannot read this value: {error.problem}") from None
    active = active | {id(node)}
    if isinstance(node, yaml.SequenceNode):
        return [_convert(item, path + (k,), source, active) for k, item in enumerate(node.value)]
    if isinstance(node, yaml.MappingNode):
        # YAML merge keys (<<: *anchor): PyYAML's flatten_mapping puts the merged
        # entries first and the mapping's own after them; own keys override merged
        # ones, and only own keys can be duplicates. The count of own keys is kept on
        # the node because an aliased node is visited (and flattened) more than once.
        own = getattr(node, "_formation_own_keys", None)
        if own is None:
            own = sum(1 for key_node, _ in node.value if key_node.tag != "tag:yaml.org,2002:merge")
            try:
                _CONSTRUCTOR.flatten_mapping(node)
            except yaml.constructor.ConstructorError as error:
                raise source.error(path, f"cannot merge keys: {error.problem}") from None
            node._formation_own_keys = own  # type: ignore[attr-defined]
        first_own = len(node.value) - own
        out: dict[str, Any] = {}
        first_line: dict[str, int] = {}
        for index, (key_node, value_node) in enumerate(node.value):
            if not isinstance(key_node, yaml.ScalarNode):
                raise source.error(path, f"keys must be plain names (line {key_node.start_mark.line + 1})")
            key = str(_CONSTRUCTOR.construct_object(key_node))
            line = key_node.start_mark.line + 1
            if key in out and (index < first_own or first_line[key] < 0):
                out.pop(key)  # a merged key: later merged entries and own keys override it
            if key in out:
                raise ScenarioError(
                    source.file,
                    format_path(path + (key,)),
                    f"duplicate key {key!r} (first at line {first_line[key]}); write it once",
                    line,
                )
            first_line[key] = line if index >= first_own else -1  # -1: merged, may be overridden
            source.lines[path + (key,)] = line
            _forget_lines(source, path + (key,))
            out[key] = _convert(value_node, path + (key,), source, active)
        return out
    raise source.error(path, f"unsupported YAML node {type(node).__name__}")  # pragma: no cover


# -- the validated scenario ----------------------------------------------------------------


@dataclass(frozen=True)
class RobotSpec:
    """One robot of ``robots:``.

    Attributes:
        name: its name in the formation.
        urdf: the URDF file (absolute; written relative to the scenario file, or
            resolved from an ``example-robot-data`` name).
        xyz: base position in the world, m.
        rpy: base orientation, roll-pitch-yaw, rad.
        q0, v0: initial joint positions (rad) and velocities (rad/s); ``None`` = zeros.
        damping, beta, epsilon: per-robot overrides of the controller's gains.
        locked_joints: (joint, value) pairs the formation does not move.
        posture: the null-space posture of a redundant follower, rad; ``None``
            = its initial q (used only when the controller's ``posture_gain`` is set).
    """

    name: str
    urdf: Path
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q0: tuple[float, ...] | None = None
    v0: tuple[float, ...] | None = None
    damping: GainValue | None = None
    beta: float | None = None
    epsilon: float | None = None
    locked_joints: tuple[tuple[str, float], ...] = ()
    posture: tuple[float, ...] | None = None
    source: str = "urdf"  #: the key the URDF came from: "urdf" or "example-robot-data"


@dataclass(frozen=True)
class ConstraintSpec:
    """An edge's constraint: its kind (a key of ``CONSTRAINT_KINDS``) and its parameters."""

    kind: str
    parameters: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class EdgeSpec:
    """One edge of ``edges:``: robots ``i`` and ``j``, the constraint ``f(q_i, q_j)`` and ``K_ij``."""

    i: str
    j: str
    constraint: ConstraintSpec
    gain: GainValue


@dataclass(frozen=True)
class ControllerSpec:
    """``controller:``. Gains not used by ``type`` are ``None``.

    Attributes:
        type: ``"regulation"`` (eqs. 11, 13) or ``"tracking"`` (eqs. 28-35).
        propagation: ``"instant"`` or ``"delayed"`` (eq. 46); tracking only.
        damping: B_i, N·m·s/rad.
        leader_stiffness: A_L, N·m/rad (regulation).
        lam: λ_L, 1/s (tracking).
        beta: β_i (tracking).
        epsilon: ε_i, 1/s (tracking).
        pinv_damping: μ of the damped pseudo-inverse J_il⁺ (tracking).
        posture_gain: k_n, 1/s, of the null-space posture task of redundant
            followers (tracking; an addition to the paper; 0 = off).
    """

    type: str
    propagation: str | None
    damping: GainValue
    leader_stiffness: GainValue | None = None
    lam: GainValue | None = None
    beta: float | None = None
    epsilon: float | None = None
    pinv_damping: float | None = None
    posture_gain: float = 0.0


@dataclass(frozen=True)
class ConstantReferenceSpec:
    """A constant leader goal ``q_Ld`` (rad): a scalar for every joint or one per joint."""

    position: float | tuple[float, ...]
    kind: str = "constant"


@dataclass(frozen=True)
class SinusoidReferenceSpec:
    """``q_Ld = offset + amplitude sin(2π frequency t + phase)``; each a scalar or per joint."""

    offset: float | tuple[float, ...]
    amplitude: float | tuple[float, ...]
    frequency: float | tuple[float, ...]
    phase: float | tuple[float, ...] = 0.0
    kind: str = "sinusoid"


@dataclass(frozen=True)
class WaypointReferenceSpec:
    """Minimum-jerk segments through ``positions[k]`` (rad) reached at ``times[k]`` (s)."""

    times: tuple[float, ...]
    positions: tuple[tuple[float, ...], ...]
    kind: str = "waypoints"


@dataclass(frozen=True)
class CircleReferenceSpec:
    """The leader's ``frame`` draws a circle (world frame), resolved to joints by the leader."""

    frame: str
    center: tuple[float, float, float]
    radius: float
    frequency: float
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    phase: float = 0.0
    ik_gain: float = 10.0
    kind: str = "circle"


ReferenceSpec = Union[ConstantReferenceSpec, SinusoidReferenceSpec, WaypointReferenceSpec, CircleReferenceSpec]


@dataclass(frozen=True)
class OutputSpec:
    """``outputs:``.

    Attributes:
        convergence_tolerance: a run has converged when it completed and the
            leader error (rad) and every formation error (the constraint's
            unit) stayed below this over the final window.
        final_window: s, the window at the end of the run the errors are measured on.
        figures: write the PNG figures.
        dpi: resolution of the figures.
    """

    convergence_tolerance: float = 1e-2
    final_window: float = 1.0
    figures: bool = True
    dpi: int = 120


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file. Plain values only: nothing is loaded or built yet."""

    name: str
    file: Path | None
    robots: tuple[RobotSpec, ...]
    leader: str
    edges: tuple[EdgeSpec, ...]
    controller: ControllerSpec
    reference: ReferenceSpec
    simulation: SimulationSettings  #: validated here first, so errors carry key paths
    outputs: OutputSpec = OutputSpec()
    description: str = ""
    #: The line of each key path (``"edges[3].gain"`` → 41), for errors found later.
    lines: Mapping[str, int] = field(default_factory=dict, compare=False, repr=False)

    def robot(self, name: str) -> RobotSpec:
        return next(r for r in self.robots if r.name == name)

    def robot_index(self, name: str) -> int:
        return next(k for k, r in enumerate(self.robots) if r.name == name)

    def error(self, path: str, detail: str) -> ScenarioError:
        """A :class:`ScenarioError` at ``path`` (e.g. ``"edges[3].gain"``), with its line if known."""
        probe = path
        line = None
        while probe:
            if probe in self.lines:
                line = self.lines[probe]
                break
            cut = max(probe.rfind("."), probe.rfind("["))
            probe = probe[:cut] if cut > 0 else ""
        return ScenarioError(str(self.file) if self.file else "<string>", path, detail, line)

    def with_duration(self, duration: Any, *, key: str = "--duration") -> "Scenario":
        """A copy with another ``simulation.duration`` (validated like the file's)."""
        source = _Source(str(self.file) if self.file else "<string>")
        seconds = _Checker(source).number(duration, (key,), positive=True, what="a duration in seconds")
        if seconds < self.simulation.control_period:
            raise ScenarioError(
                source.file,
                key,
                f"must be at least the control period ({self.simulation.control_period:g} s), got {seconds:g}",
            )
        return replace(self, simulation=replace(self.simulation, duration=seconds))

    def to_dict(self) -> dict:
        """Plain JSON-able values (paths as strings), e.g. for ``summary.json``."""

        def plain(value):
            if isinstance(value, Path):
                return str(value)
            if isinstance(value, Mapping):
                return {str(k): plain(v) for k, v in value.items()}
            if isinstance(value, (list, tuple)):
                return [plain(v) for v in value]
            return value

        data = asdict(self)
        data.pop("lines")
        return plain(data)


# -- validation ----------------------------------------------------------------------------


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

    def edge_units(self) -> dict[str, str]:
        """The residual's unit of every edge ``"i-j"``."""
        return {
            f"{e.i}-{e.j}": _constraint_units().get(e.constraint.kind, "")
            for e in self.scenario.edges
        }

    def edge_row_labels(self) -> dict[str, list[str]]:
        """A label for each residual row of every edge: joint names, or world axes for frame offsets."""
        labels = {}
        for k, edge in enumerate(self.graph.edges):
            spec = self.scenario.edges[k]
            if spec.constraint.kind == "joint_sync":
                labels[edge.name] = list(self.graph.robots[edge.i].joint_names)
            elif spec.constraint.kind == "frame_offset":
                labels[edge.name] = list(spec.constraint.parameters.get("axes", "xyz"))
            elif spec.constraint.kind == "frame_pose":
                labels[edge.name] = ["x (m)", "y (m)", "z (m)", "rx (rad)", "ry (rad)", "rz (rad)"]
        return labels


_EDGE_INDEX = re.compile(r"\bedge (\d+) \(")


def build(scenario: Scenario) -> BuiltScenario:
    """Load the robots and build the graph, controller, reference, initial states and settings.

    Raises:
        ScenarioError: anything the core rejects, at the key path of the item
            that caused it (e.g. ``robots[2].urdf`` for a URDF that does not
            parse, ``edges[1].gain`` for a gain of the wrong size).
    """
    import numpy as np

    from .control import DelayedFormationTracking, FormationRegulation, FormationTracking
    from .control.base import RobotState
    from .gains import gain_matrix
    from .graph import Edge, FormationGraph
    from .reference import ConstantReference, SinusoidReference, WaypointReference
    from .robot import Robot, placement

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
    for k, spec in enumerate(scenario.robots):
        try:
            robot = Robot.from_urdf(
                spec.name, spec.urdf, placement(spec.xyz, spec.rpy), locked_joints=dict(spec.locked_joints)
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
    by_name = {r.name: r for r in robots}

    # edges
    kinds = CONSTRAINT_KINDS
    edges = []
    for k, spec in enumerate(scenario.edges):
        where = f"edges[{k}].constraint"
        robot_i, robot_j = by_name[spec.i], by_name[spec.j]
        constraint = guarded(where, lambda spec=spec: kinds[spec.constraint.kind](**spec.constraint.parameters))
        for frame_key, robot in (("frame_i", robot_i), ("frame_j", robot_j)):
            frame = spec.constraint.parameters.get(frame_key)
            if frame is not None:
                guarded(f"{where}.{frame_key}", lambda robot=robot, frame=frame: robot.frame_id(frame))
        if spec.constraint.kind == "joint_sync":
            offset = spec.constraint.parameters.get("offset")
            if isinstance(offset, tuple) and robot_i.n == robot_j.n and len(offset) != robot_i.n:
                raise scenario.error(
                    f"{where}.offset", f"expected a number or {robot_i.n} entries (one per joint), got {len(offset)}"
                )
        guarded(where, lambda c=constraint, a=robot_i, b=robot_j: c.check(a, b))
        m = constraint.dimension(robot_i, robot_j)
        guarded(f"edges[{k}].gain", lambda spec=spec, m=m: gain_matrix(spec.gain, m, f"edge {spec.i}-{spec.j} gain K_ij (size {m})"))
        edges.append(Edge(spec.i, spec.j, constraint, spec.gain))

    def graph_error_path(error: FormationError) -> str:
        match = _EDGE_INDEX.search(str(error))
        return f"edges[{match.group(1)}]" if match else "edges"

    try:
        graph = FormationGraph(robots, edges, scenario.leader)
    except FormationError as error:
        raise scenario.error(graph_error_path(error), str(error)) from None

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

    # controller gains, per robot, checked here so that errors name the right key
    ctrl = scenario.controller
    damping = {}
    for k, spec in enumerate(scenario.robots):
        value, path = (ctrl.damping, "controller.damping") if spec.damping is None else (spec.damping, f"robots[{k}].gains.damping")
        damping[spec.name] = guarded(path, lambda value=value, spec=spec: gain_matrix(value, by_name[spec.name].n, f"damping B of robot {spec.name!r}"))
    if ctrl.type == "regulation":
        guarded("controller.leader_stiffness", lambda: gain_matrix(ctrl.leader_stiffness, n_leader, "leader stiffness A_L"))
        controller = guarded(
            "controller",
            lambda: FormationRegulation(graph, reference, damping=damping, leader_stiffness=ctrl.leader_stiffness),
        )
    else:
        guarded("controller.lam", lambda: gain_matrix(ctrl.lam, n_leader, "lambda_L"))
        beta = {s.name: ctrl.beta if s.beta is None else s.beta for s in scenario.robots}
        epsilon = {s.name: ctrl.epsilon if s.epsilon is None else s.epsilon for s in scenario.robots}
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
                lam=ctrl.lam,
                beta=beta,
                epsilon=epsilon,
                pinv_damping=ctrl.pinv_damping or 0.0,
                posture_gain=ctrl.posture_gain,
                postures=postures,
            ),
        )

    settings = scenario.simulation
    return BuiltScenario(scenario, robots, graph, controller, reference, initial, settings)
