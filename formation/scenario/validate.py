"""Validation of a scenario document into :class:`Scenario` (key paths in every error).

The sections, their keys, each key's type, default and the words of its
messages come from :mod:`.format` (the same table the JSON Schema and the docs'
key tables are made from); what stays here is what a table cannot say: how
sections become :mod:`.spec` dataclasses and the checks across keys (robot
names, edges joining known robots, a tree for tracking, waypoint times, ...).
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import FormationError, list_choices
from ..example_robots import example_robot_by_name
from ..simulation import SimulationSettings
from .errors import GainValue, KeyPath, ScenarioError, format_path
from .expressions import evaluate_expression
from .source import _compose, _Source, read_document
from .format import (
    AUTO_WORD,
    BASE,
    CONSTRAINT,
    CONTROLLER,
    EDGE,
    EDGE_NETWORK,
    GAINS,
    INITIAL,
    MODEL_ERROR,
    NETWORK,
    NO_DEFAULT,
    OUTPUTS,
    PAYLOAD,
    REFERENCE,
    ROBOT,
    ROBOT_SENSING,
    SCENARIO,
    SENSING,
    SIMULATION,
    Axes,
    Boolean,
    Choice,
    Gain,
    Integer,
    Key,
    ListOf,
    Name,
    NameList,
    Number,
    NumberTable,
    OrWord,
    Rows,
    ScalarOrVector,
    Section,
    Text,
    ValueType,
    Variants,
    Vector,
)
from .spec import (
    CircleReferenceSpec,
    ConstantReferenceSpec,
    ConstraintSpec,
    ControllerSpec,
    EdgeSpec,
    LinkSpec,
    ModelErrorSpec,
    NetworkSpec,
    OutputSpec,
    PayloadSpec,
    ReferenceSpec,
    RobotSpec,
    Scenario,
    SensingSpec,
    SensorSpec,
    SinusoidReferenceSpec,
    WaypointReferenceSpec,
)

# -- validation ----------------------------------------------------------------------------


_NAME_PATTERN = re.compile(r"^[A-Za-z0-9_.]+$")


class _Checker:
    """Validators that raise :class:`ScenarioError` at a key path; sections and key types come from :mod:`.format`."""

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
        missing: dict[str, str] | None = None,
    ) -> dict[str, Any]:
        """A mapping with the given keys; ``optional=None`` accepts any other key (names the user chooses).

        ``missing`` completes "required key missing; expected ..." per required key.
        """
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
                expected = (missing or {}).get(key, "a value")
                raise self.error(path + (key,), f"required key missing; expected {expected}")
        return value

    def section(self, value: Any, path: KeyPath, section: Section | Variants, keys: Sequence[Key] | None = None) -> dict[str, Any]:
        """A mapping with the keys of ``section`` (or only ``keys`` of it): no other key, every required one.

        For :class:`Variants`, the keys of every variant and only the tag required:
        the variant's own section is checked once the tag is known.
        """
        keys = tuple(section.keys if keys is None else keys)
        if isinstance(section, Variants):
            required = [section.tag]
            missing = {section.tag: keys[0].missing}
        else:
            required = [key.name for key in keys if key.required]
            missing = {key.name: key.missing for key in keys if key.required}
        optional = [key.name for key in keys if key.name not in required]
        extensions = isinstance(section, Section) and section.extensions
        entry = self.mapping(value, path, required=required, optional=optional, what=section.what, extensions=extensions, missing=missing)
        for group in section.at_most_one if isinstance(section, Section) else ():
            written = [name for name in group if name in entry]
            if len(written) > 1:
                raise self.error(path, f"expected at most one of {list_choices(group)}, got both")
        return entry

    def variant(self, value: Any, path: KeyPath, variants: Variants) -> tuple[str, dict[str, Any]]:
        """The tag of a :class:`Variants` mapping, after checking its keys against all variants'."""
        entry = self.section(value, path, variants)
        tag_key = variants.keys[0]
        return self.typed(entry[variants.tag], path + (variants.tag,), tag_key.type), entry

    def value(self, entry: dict[str, Any], path: KeyPath, key: Key) -> Any:
        """``entry[key.name]`` checked against the key's type; its default when omitted (``None`` if it has none)."""
        if key.name in entry:
            raw = entry[key.name]
        elif key.default is NO_DEFAULT:
            return None
        else:
            raw = key.default
        return self.typed(raw, path + (key.name,), key.type)

    def fields(self, entry: dict[str, Any], path: KeyPath, section: Section, skip: Sequence[str] = ()) -> dict[str, Any]:
        """Every key of ``section`` but ``skip``, checked in table order: ``{name: value}``."""
        return {key.name: self.value(entry, path, key) for key in section.keys if key.name not in skip}

    def typed(self, value: Any, path: KeyPath, kind: ValueType) -> Any:
        """``value`` checked against a value type of :mod:`.format` (not nested sections)."""
        if isinstance(kind, Number):
            if kind.nullable and value is None:
                return None
            number = self.number(value, path, positive=kind.positive, nonnegative=kind.nonnegative, what=kind.what)
            if kind.below is not None and not number < kind.below:
                raise self.error(path, f"expected {kind.what}; it must be < {kind.below:g}, got {_show(value, number)}")
            return number
        if isinstance(kind, Integer):
            return self.integer(value, path, minimum=kind.minimum, what=kind.what)
        if isinstance(kind, Boolean):
            return self.boolean(value, path)
        if isinstance(kind, Text):
            return self.text(value, path, kind.what)
        if isinstance(kind, Name):
            return self.name(value, path, kind.what)
        if isinstance(kind, Choice):
            return self.choice(value, path, kind.choices, kind.what)
        if isinstance(kind, Axes):
            axes = self.text(value, path, kind.what)
            if not axes or any(a not in "xyz" for a in axes) or len(set(axes)) != len(axes):
                raise self.error(path, f"expected distinct letters among 'x', 'y', 'z' (e.g. 'xz'), got {axes!r}")
            return axes
        if isinstance(kind, Vector):
            return self.vector(value, path, length=kind.length, positive=kind.positive, nonnegative=kind.nonnegative, what=kind.what)
        if isinstance(kind, ScalarOrVector):
            return self.scalar_or_vector(value, path, positive=kind.positive, nonnegative=kind.nonnegative, what=kind.what)
        if isinstance(kind, Gain):
            return self.gain(value, path, kind.what, auto_entries=kind.auto_entries)
        if isinstance(kind, Rows):
            rows = self.sequence(value, path, what=kind.what)
            return tuple(self.vector(row, path + (k,), what=kind.row_what) for k, row in enumerate(rows))
        if isinstance(kind, NameList):
            items = self.sequence(value, path, what=kind.what, min_length=1)
            names: list[str] = []
            for k, item in enumerate(items):
                name = self.text(item, path + (k,), kind.item_what)
                if name in names:
                    raise self.error(path + (k,), f"{name!r} is listed twice (first at {format_path(path + (names.index(name),))})")
                names.append(name)
            return tuple(names)
        if isinstance(kind, OrWord):
            if value == kind.word:
                return kind.word
            try:
                return self.typed(value, path, kind.base)
            except ScenarioError:
                if not (isinstance(value, str) and value.strip().isidentifier()):
                    raise
                close = difflib.get_close_matches(value.strip(), [kind.word], n=1, cutoff=0.6)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise self.error(
                    path, f"expected {kind.base.what} or {kind.word!r} ({kind.word_doc}), got the string {value!r}{hint}"
                ) from None
        if isinstance(kind, NumberTable):
            table = self.mapping(value, path, optional=None, what=kind.what)
            return tuple((str(name), self.number(item, path + (str(name),), what=kind.item_what)) for name, item in table.items())
        raise TypeError(f"{format_path(path)}: a nested section is read by its own function, not by typed()")  # pragma: no cover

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

    def gain(self, value: Any, path: KeyPath, what: str, *, auto_entries: bool = False) -> GainValue:
        """A positive scalar, a list of positive values (diagonal), or a square matrix (list of rows).

        ``auto_entries``: an entry of the list form may be ``auto`` (kept as the string: derived when built).
        """
        expected = f"{what} (a positive number, a list of positive numbers or a square matrix)"
        if isinstance(value, list) and value and all(isinstance(row, list) for row in value):
            size = len(value)
            rows = []
            for k, row in enumerate(value):
                if len(row) != size:
                    raise self.error(path + (k,), f"expected a square matrix ({what}): row {k} has {len(row)} entries, expected {size}")
                rows.append(tuple(self.number(x, path + (k, m)) for m, x in enumerate(row)))
            return tuple(rows)
        if isinstance(value, list) and auto_entries:  # per joint: a positive number or auto (that joint derived)
            items = self.sequence(value, path, what=expected, min_length=1)
            entry = f"a positive number or {AUTO_WORD!r} (this joint's {what} derived)"
            out = []
            for k, item in enumerate(items):
                if item == AUTO_WORD:
                    out.append(AUTO_WORD)
                    continue
                try:
                    out.append(self.number(item, path + (k,), positive=True, what=entry))
                except ScenarioError:
                    if isinstance(item, str) and item.strip().isidentifier():
                        close = difflib.get_close_matches(item.strip(), [AUTO_WORD], n=1, cutoff=0.6)
                        hint = f"; did you mean {close[0]!r}?" if close else ""
                        raise self.error(path + (k,), f"expected {entry}, got the string {item!r}{hint}") from None
                    raise
            return tuple(out)
        if isinstance(value, list):
            return self.vector(value, path, positive=True, what=expected)
        return self.number(value, path, positive=True, what=expected)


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
    source = _Source(str(file_path) if file_path is not None else "<string>")
    return scenario_from_document(_compose(text, source), file_path, source)


def scenario_from_document(document: Any, file: str | Path | None = None, source: _Source | None = None) -> Scenario:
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
        source = _Source(str(file_path) if file_path is not None else "<string>")
    check = _Checker(source)
    top = check.section(document, (), SCENARIO)
    base_dir = file_path.resolve().parent if file_path is not None else Path.cwd()

    if "name" in top:
        name = check.value(top, (), SCENARIO["name"])
    else:
        stem = file_path.stem if file_path is not None else "scenario"
        name = re.sub(r"[^A-Za-z0-9_.]+", "_", stem) or "scenario"
    description = check.value(top, (), SCENARIO["description"])

    controller_type = _controller_type(check, top["controller"])
    robots = _robots(check, top["robots"], base_dir, controller_type)
    names = [r.name for r in robots]
    leader = check.value(top, (), SCENARIO["leader"])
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
    outputs = _outputs(check, top.get("outputs", SCENARIO["outputs"].default))
    network = _network(check, top, edges, controller)
    sensing = None
    if "sensing" in top:
        entry = check.section(top["sensing"], ("sensing",), SENSING)
        sensing = SensingSpec(**check.fields(entry, ("sensing",), SENSING))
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
        network=network,
        sensing=sensing,
        lines={format_path(p): line for p, line in source.lines.items() if p},
    )


def _items(check: _Checker, value: Any, path: KeyPath, key: Key) -> list:
    """The entries of a list-of-sections key (``robots``, ``edges``)."""
    kind = key.type
    assert isinstance(kind, ListOf)
    return check.sequence(value, path, what=kind.what, min_length=kind.min_length)


def _robots(check: _Checker, value: Any, base_dir: Path, controller_type: str) -> list[RobotSpec]:
    items = _items(check, value, ("robots",), SCENARIO["robots"])
    robots: list[RobotSpec] = []
    seen: dict[str, int] = {}
    for k, item in enumerate(items):
        path: KeyPath = ("robots", k)
        entry = check.section(item, path, ROBOT)
        name = check.value(entry, path, ROBOT["name"])
        if name in seen:
            raise check.error(path + ("name",), f"robot name {name!r} is already used by robots[{seen[name]}]")
        seen[name] = k
        (source_keys,) = ROBOT.exactly_one
        sources = [key for key in source_keys if key in entry]
        if len(sources) != 1:
            raise check.error(
                path,
                "expected exactly one of 'urdf' (a file path) or 'example-robot-data' (a robot name such "
                f"as 'ur5'), got {'both' if sources else 'neither'}",
            )
        if "urdf" in entry:
            urdf = Path(check.value(entry, path, ROBOT["urdf"])).expanduser()
            urdf = (base_dir / urdf).resolve() if not urdf.is_absolute() else urdf
            if urdf.is_dir():
                raise check.error(path + ("urdf",), f"{urdf} is a directory; expected a URDF file")
            if not urdf.exists():
                raise check.error(path + ("urdf",), f"URDF file not found: {urdf}")
        else:
            robot_name = check.value(entry, path, ROBOT["example-robot-data"])
            try:
                urdf = example_robot_by_name(robot_name)
            except FormationError as error:
                raise check.error(path + ("example-robot-data",), str(error)) from None
        locked = check.value(entry, path, ROBOT["locked_joints"]) or ()
        joints = check.value(entry, path, ROBOT["joints"])
        for joint, _ in locked:
            if joints is not None and joint in joints:
                raise check.error(
                    path + ("locked_joints", joint),
                    f"joint {joint!r} is also selected in joints[{joints.index(joint)}]: a joint is either "
                    "controlled (joints) or locked (locked_joints), not both",
                )
        posture = check.value(entry, path, ROBOT["posture"])
        sensor = None
        if "sensing" in entry:
            where = path + ("sensing",)
            sensor = SensorSpec(**check.fields(check.section(entry["sensing"], where, ROBOT_SENSING), where, ROBOT_SENSING))
        model_error = None
        if "model_error" in entry:
            model_error = _model_error(check, entry["model_error"], path + ("model_error",))
        base = check.fields(check.section(entry.get("base", {}), path + ("base",), BASE), path + ("base",), BASE)
        initial = check.fields(check.section(entry.get("initial", {}), path + ("initial",), INITIAL), path + ("initial",), INITIAL)
        keys = [key for key in GAINS.keys if key.applies_to(controller_type)]
        gains_entry = check.section(entry.get("gains", {}), path + ("gains",), GAINS, keys)
        gains = {key.name: check.value(gains_entry, path + ("gains",), key) for key in keys}
        robots.append(
            RobotSpec(
                name,
                urdf,
                base["xyz"],
                base["rpy"],
                initial["q"],
                initial["v"],
                gains.get("damping"),
                gains.get("beta"),
                gains.get("epsilon"),
                locked,
                posture,
                sources[0],
                joints,
                sensor,
                model_error,
            )
        )
    return robots


def _model_error(check: _Checker, value: Any, path: KeyPath) -> ModelErrorSpec:
    entry = check.section(value, path, MODEL_ERROR)
    values = check.fields(entry, path, MODEL_ERROR, skip=("payload",))
    payload = None
    if "payload" in entry:
        where = path + ("payload",)
        payload = PayloadSpec(**check.fields(check.section(entry["payload"], where, PAYLOAD), where, PAYLOAD))
    return ModelErrorSpec(payload=payload, **values)


def _network(check: _Checker, top: dict, edges: list[EdgeSpec], controller: ControllerSpec) -> NetworkSpec | None:
    """``network:`` (and the edges' overrides, already read): ``message_delay`` only where messages go."""
    network = None
    if "network" in top:
        entry = check.section(top["network"], ("network",), NETWORK)
        network = NetworkSpec(**check.fields(entry, ("network",), NETWORK))
    places = [(("network", "message_delay"), network.message_delay if network else None)]
    places += [(("edges", k, "network", "message_delay"), edge.network.message_delay) for k, edge in enumerate(edges) if edge.network]
    for where, delay in places:
        if delay is None:
            continue
        if controller.type != "tracking":
            raise check.error(
                where,
                "only controller.type 'tracking' sends reference messages (q̇_p, q̈_p); regulation has none to "
                "delay (state_delay delays the neighbour states)",
            )
        if controller.propagation == "delayed" and delay < 1:
            raise check.error(
                where,
                "controller.propagation 'delayed' uses a message from an earlier sample (message_delay >= 1, "
                f"eq. 46 is 1), got {delay}; for messages within the sample write controller.propagation: instant",
            )
    return network


def _edges(check: _Checker, value: Any, names: list[str]) -> list[EdgeSpec]:
    items = _items(check, value, ("edges",), SCENARIO["edges"])
    if len(names) > 1 and not items:
        raise check.error(("edges",), f"expected at least one edge to join {len(names)} robots, got none")
    edges: list[EdgeSpec] = []
    pairs: dict[frozenset[str], int] = {}
    for k, item in enumerate(items):
        path: KeyPath = ("edges", k)
        entry = check.section(item, path, EDGE)
        ends = []
        for side in ("i", "j"):
            robot = check.value(entry, path, EDGE[side])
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
        constraint = _constraint(check, entry.get("constraint", EDGE["constraint"].default), path + ("constraint",))
        gain = check.value(entry, path, EDGE["gain"])
        link = None
        if "network" in entry:
            where = path + ("network",)
            link = LinkSpec(**check.fields(check.section(entry["network"], where, EDGE_NETWORK), where, EDGE_NETWORK))
        edges.append(EdgeSpec(i, j, constraint, gain, link))
    return edges


def _constraint(check: _Checker, value: Any, path: KeyPath) -> ConstraintSpec:
    if isinstance(value, str):  # shorthand: constraint: joint_sync
        value = {CONSTRAINT.tag: value}
    kind, entry = check.variant(value, path, CONSTRAINT)
    section = CONSTRAINT.variants[kind]
    entry = check.section(entry, path, section)
    parameters = {k: v for k, v in check.fields(entry, path, section, skip=(CONSTRAINT.tag,)).items() if v is not None}
    if kind == "frame_offset" and isinstance(parameters.get("offset"), tuple):
        offset, axes = parameters["offset"], parameters["axes"]
        if len(offset) not in (3, len(axes)):
            raise check.error(
                path + ("offset",),
                f"expected 3 entries (x, y, z) or one per constrained axis ({len(axes)}), got {len(offset)}",
            )
    return ConstraintSpec(kind, parameters)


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
    kind, _ = check.variant(value, ("controller",), CONTROLLER)
    return kind


def _controller(check: _Checker, value: Any, kind: str) -> ControllerSpec:
    path: KeyPath = ("controller",)
    section = CONTROLLER.variants[kind]
    for key in value:
        if key not in section.names and key in CONTROLLER.names:
            other = CONTROLLER.users(key)[0]
            raise check.error(path + (key,), f"only used by controller.type {other!r}, not {kind!r}")
    entry = check.section(value, path, section)
    values = check.fields(entry, path, section, skip=(CONTROLLER.tag,))
    values.setdefault("propagation", None)
    return ControllerSpec(kind, **values)


def _reference(check: _Checker, value: Any) -> ReferenceSpec:
    path: KeyPath = ("reference",)
    kind, entry = check.variant(value, path, REFERENCE)
    section = REFERENCE.variants[kind]
    entry = check.section(entry, path, section)
    values = check.fields(entry, path, section, skip=(REFERENCE.tag,))
    if kind == "waypoints":
        times, positions = values["times"], values["positions"]
        for k in range(1, len(times)):
            if times[k] <= times[k - 1]:
                raise check.error(path + ("times", k), f"waypoint times must increase strictly: {times[k]:g} s after {times[k - 1]:g} s")
        if len(positions) != len(times):
            raise check.error(path + ("positions",), f"expected one position list per time ({len(times)}), got {len(positions)}")
        for k, row in enumerate(positions):
            if len(row) != len(positions[0]):
                raise check.error(path + ("positions", k), f"expected {len(positions[0])} entries like positions[0], got {len(row)}")
    return _REFERENCE_SPECS[kind](**values)


_REFERENCE_SPECS = {
    "constant": ConstantReferenceSpec,
    "sinusoid": SinusoidReferenceSpec,
    "waypoints": WaypointReferenceSpec,
    "circle": CircleReferenceSpec,
}


def _simulation(check: _Checker, value: Any) -> SimulationSettings:
    path: KeyPath = ("simulation",)
    entry = check.section(value, path, SIMULATION)
    values = check.fields(entry, path, SIMULATION)
    duration, period, step = values["duration"], values["control_period"], values["integration_step"]
    if duration < period:
        raise check.error(path + ("duration",), f"must be at least the control period ({period:g} s), got {duration:g}")
    if step is not None:
        ratio = period / step
        if step > period * (1 + 1e-12) or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise check.error(
                path + ("integration_step",),
                f"must divide the control period ({period:g} s) a whole number of times, got {step:g} s",
            )
    return SimulationSettings(**values)


def _outputs(check: _Checker, value: Any) -> OutputSpec:
    path: KeyPath = ("outputs",)
    entry = check.section(value, path, OUTPUTS)
    return OutputSpec(**check.fields(entry, path, OUTPUTS))
