"""The scenario format, key by key: the one definition behind the validator, the JSON Schema and the docs.

Why a table: the validator (:mod:`.validate`) takes every section's required and
optional keys, each key's value type, its default and the words of its error
messages from here; :mod:`.schema` turns the same table into a JSON Schema
(draft 2020-12) for editors; :mod:`.doctables` renders the key tables of
``docs/scenarios.md`` from it, and a test fails when the docs drift. Adding a
key is one :class:`Key` in one section below (plus the code that uses its value).

The value types (:class:`Number`, :class:`Vector`, :class:`Gain`, ...) are plain
descriptions; each carries ``what``, the phrase the validator's messages use
("expected a duration in s, got ..."), so that the messages stay word for word.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import permutations
from typing import Any, Union

from ..simulation import INTEGRATORS
from ..viz import FIGURE_FORMATS
from .spec import CONTROLLER_TYPES, PROPAGATIONS, REFERENCE_KINDS


class _Required:
    """The marker of a key without a default."""

    def __repr__(self) -> str:
        return "REQUIRED"


#: ``Key.default`` of a key without a default (required, or simply absent when omitted).
NO_DEFAULT: Any = _Required()

# -- value types ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Number:
    """A real number: a YAML number or an arithmetic expression in a string (``pi/4``)."""

    what: str = "a number"
    positive: bool = False
    nonnegative: bool = False
    nullable: bool = False  #: ``null`` is accepted (and means "none")
    below: float | None = None  #: the value must be < this (a probability < 1)


@dataclass(frozen=True)
class Integer:
    """A whole number ``>= minimum`` (no expressions)."""

    what: str
    minimum: int


@dataclass(frozen=True)
class Boolean:
    """``true`` or ``false``."""


@dataclass(frozen=True)
class Text:
    """A string (a file path, a frame name)."""

    what: str = "a string"


@dataclass(frozen=True)
class Name:
    """A name of letters, digits, ``_`` and ``.``; a whole number is read as its string."""

    what: str = "a name"


@dataclass(frozen=True)
class Choice:
    """One string out of ``choices``."""

    choices: tuple[str, ...]
    what: str


@dataclass(frozen=True)
class Axes:
    """Distinct letters among ``x``, ``y``, ``z``: the constrained world axes."""

    what: str


@dataclass(frozen=True)
class Vector:
    """A non-empty list of numbers (``length`` entries when given)."""

    what: str = "a list of numbers"
    length: int | None = None
    positive: bool = False
    nonnegative: bool = False


@dataclass(frozen=True)
class ScalarOrVector:
    """A number for every joint, or a list with one per joint."""

    what: str
    positive: bool = False
    nonnegative: bool = False


@dataclass(frozen=True)
class Gain:
    """A positive scalar (``k I``), a list of positive values (diagonal) or a square matrix (list of rows)."""

    what: str
    auto_entries: bool = False  #: entries of the list form may be ``auto`` (that joint's value derived, the others given)


@dataclass(frozen=True)
class Rows:
    """A list of lists of numbers (waypoint positions: one list per time)."""

    what: str
    row_what: str


@dataclass(frozen=True)
class NumberTable:
    """A mapping of names the user chooses (joint names) to numbers."""

    what: str
    item_what: str


@dataclass(frozen=True)
class NameList:
    """A non-empty list of distinct names chosen from a model (joint names): checked against the URDF when built."""

    what: str
    item_what: str


@dataclass(frozen=True)
class OrWord:
    """``base``, or one fixed word in its place (``offset: initial``, ``damping: auto``).

    Why a wrapper: the word means "computed when the scenario is built" (from
    the initial states, from the models), which the table cannot say with a
    default alone: the word may be written explicitly, and the docs and the
    schema show it as one of the key's forms.
    """

    base: "ValueType"
    word: str
    word_doc: str  #: what the word means, for the validator's messages ("the offset at the initial state")


@dataclass(frozen=True)
class Mapping:
    """A nested section (``base:``, ``simulation:``, ...)."""

    section: "Section | Variants"
    shorthand: bool = False  #: a bare string is short for ``{<tag>: string}`` (``constraint: joint_sync``)


@dataclass(frozen=True)
class ListOf:
    """A list of nested sections (``robots:``, ``edges:``)."""

    section: "Section"
    what: str
    min_length: int = 0


ValueType = Union[
    Number, Integer, Boolean, Text, Name, Choice, Axes, Vector, ScalarOrVector, Gain, Rows, NumberTable, NameList, OrWord, Mapping, ListOf
]

# -- keys and sections ---------------------------------------------------------------------


@dataclass(frozen=True)
class Key:
    """One key of a section.

    Attributes:
        name: the key as written in YAML.
        type: what its value may be.
        doc: one line for the docs' table and the schema's description (Markdown).
        unit: SI unit(s) of the value, "" for none.
        required: whether the key must be written.
        default: the value used when the key is omitted, validated like a written one
            (:data:`NO_DEFAULT`: none; the key is then simply absent).
        default_doc: how the docs show the default when it is not a plain value
            (e.g. "the controller's"); ``None`` = the default itself.
        missing: completes "required key missing; expected ..." for a required key.
        only_for: the ``controller.type`` values the key applies to (``None``: all).
    """

    name: str
    type: ValueType
    doc: str
    unit: str = ""
    required: bool = False
    default: Any = NO_DEFAULT
    default_doc: str | None = None
    missing: str = "a value"
    only_for: tuple[str, ...] | None = None

    def applies_to(self, controller_type: str) -> bool:
        return self.only_for is None or controller_type in self.only_for


@dataclass(frozen=True)
class Section:
    """A mapping with a fixed set of keys; any other key is an error.

    Attributes:
        id: where it sits, as in the docs (``"robots[k]"``, ``"simulation"``).
        what: the validator's word for it ("simulation settings").
        keys: its keys, in documentation order.
        extensions: keys starting with ``x-`` are accepted and ignored (anchors).
        exactly_one: groups of keys of which exactly one must be written.
        at_most_one: groups of keys of which at most one may be written.
        documented: the section has its own table in the docs (else its keys are
            listed in the parent's table as ``parent.key``).
    """

    id: str
    what: str
    keys: tuple[Key, ...]
    extensions: bool = False
    exactly_one: tuple[tuple[str, ...], ...] = ()
    at_most_one: tuple[tuple[str, ...], ...] = ()
    documented: bool = True

    def __getitem__(self, name: str) -> Key:
        for key in self.keys:
            if key.name == name:
                return key
        raise KeyError(f"{self.id} has no key {name!r}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(key.name for key in self.keys)

    @property
    def required(self) -> tuple[str, ...]:
        return tuple(key.name for key in self.keys if key.required)

    @property
    def optional(self) -> tuple[str, ...]:
        return tuple(key.name for key in self.keys if not key.required)


@dataclass(frozen=True)
class Variants:
    """A mapping whose ``tag`` key (``kind``, ``type``) selects which section it is.

    Attributes:
        id, what: as :class:`Section`.
        tag: the selecting key; every variant's section has it, required.
        variants: the sections, by tag value, in documentation order.
        by_key: the docs list the keys once with the variants that use them (else variant by variant).
    """

    id: str
    what: str
    tag: str
    variants: dict[str, Section] = field(default_factory=dict)
    by_key: bool = False

    @property
    def keys(self) -> tuple[Key, ...]:
        """Every key of any variant, first occurrence first (the tag first)."""
        seen: dict[str, Key] = {}
        for section in self.variants.values():
            for key in section.keys:
                seen.setdefault(key.name, key)
        return tuple(seen.values())

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(key.name for key in self.keys)

    def users(self, name: str) -> tuple[str, ...]:
        """The tag values whose section has the key ``name``."""
        return tuple(tag for tag, section in self.variants.items() if name in section.names)


def yaml_literal(value: Any) -> str:
    """A default as YAML would write it (``true``, ``null``, ``[0, 0, 1]``), for the docs and the schema."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str):
        return value if value else '""'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(yaml_literal(v) for v in value) + "]"
    return str(value)


# -- the format ----------------------------------------------------------------------------

#: ``damping: auto`` (or the key left out): the gain is derived from the models (formation/auto_gains.py, docs/gains.md).
AUTO_WORD = "auto"
_AUTO_DOC = "derived from the robots' models at their initial state and the control period"


def _auto(base: "ValueType") -> OrWord:
    return OrWord(base, AUTO_WORD, _AUTO_DOC)

BASE = Section(
    "robots[k].base",
    "a base placement",
    (
        Key("xyz", Vector("a position [x, y, z] in m", length=3), "base position in the world frame, `[x, y, z]`", "m", default=[0, 0, 0]),
        Key("rpy", Vector("angles [roll, pitch, yaw] in rad", length=3), "base orientation, roll-pitch-yaw (URDF convention)", "rad", default=[0, 0, 0]),
    ),
    documented=False,
)

INITIAL = Section(
    "robots[k].initial",
    "an initial state",
    (
        Key("q", Vector("joint positions in rad"), "initial joint positions, one per joint", "rad", default_doc="zeros"),
        Key("v", Vector("joint velocities in rad/s"), "initial joint velocities q̇, one per joint", "rad/s", default_doc="zeros"),
    ),
    documented=False,
)

GAINS = Section(
    "robots[k].gains",
    "per-robot gains",
    (
        Key(
            "damping",
            _auto(Gain("damping B_i (N·m·s/rad)", auto_entries=True)),
            "*gain*: this robot's `B_i`, overrides `controller.damping`; per joint, `auto` entries derived: `[17, auto, 8.5]`",
            "N·m·s/rad",
            default_doc="the controller's",
        ),
        Key("beta", _auto(Number("beta_i", positive=True)), "this robot's `β_i`", default_doc="the controller's", only_for=("tracking",)),
        Key(
            "epsilon",
            _auto(Number("epsilon_i (1/s)", positive=True)),
            "this robot's `ε_i`; not on the leader, which has no parent",
            "1/s",
            default_doc="the controller's",
            only_for=("tracking",),
        ),
    ),
    documented=False,
)

# -- the imperfect world: network, sensing, model error (formation/imperfections/) ------------

_MESSAGE_DELAY_DOC = (
    "samples between a parent sending its reference message `(q̇_lp, q̈_lp)` and its child using it; "
    "`propagation: delayed` is 1 (eq. 46) and then needs ≥ 1, `instant` is 0; tracking only"
)
_STATE_DELAY_DOC = "samples between a robot measuring its state and its neighbour using it in the edge's constraint terms"
_LOSS_DOC = (
    "probability that one message (reference or state) on a link is lost; the receiver keeps the last one it "
    "received; drawn with `network.seed`"
)


def _link_keys(defaults: bool) -> tuple[Key, ...]:
    """The keys of one link: the global ``network`` (with defaults) or an edge's override (the global's)."""
    global_doc = None if defaults else "`network`'s"
    return (
        Key(
            "message_delay",
            Integer("message_delay (samples)", 0),
            _MESSAGE_DELAY_DOC,
            "samples",
            default_doc="the propagation's: 1 (delayed), 0 (instant)" if defaults else global_doc,
        ),
        Key("state_delay", Integer("state_delay (samples)", 0), _STATE_DELAY_DOC, "samples",
            **({"default": 0} if defaults else {"default_doc": global_doc})),
        Key("loss", Number("a loss probability in [0, 1)", nonnegative=True, below=1.0), _LOSS_DOC, "probability",
            **({"default": 0.0} if defaults else {"default_doc": global_doc})),
    )


NETWORK = Section(
    "network",
    "network settings",
    _link_keys(True) + (Key("seed", Integer("a seed", 0), "seeds the loss draws (`numpy.random.default_rng`)", default=0),),
)

EDGE_NETWORK = Section("edges[k].network", "an edge's network settings", _link_keys(False), documented=False)

_SENSOR_KEYS = (
    Key("q_noise", ScalarOrVector("a standard deviation in rad (number or one per joint)", nonnegative=True),
        "standard deviation `σ_q` of the Gaussian noise on each measured joint position", "rad"),
    Key("v_noise", ScalarOrVector("a standard deviation in rad/s (number or one per joint)", nonnegative=True),
        "standard deviation `σ_v` of the Gaussian noise on each measured joint velocity", "rad/s"),
    Key("q_resolution", ScalarOrVector("an encoder resolution in rad (number or one per joint)", nonnegative=True),
        "encoder step `δ`: the measured position is `δ·round((q + noise)/δ)`; 0: no quantisation", "rad"),
)

SENSING = Section(
    "sensing",
    "sensing settings",
    tuple(Key(k.name, k.type, k.doc, k.unit, default=0.0) for k in _SENSOR_KEYS)
    + (Key("seed", Integer("a seed", 0), "seeds the noise (`numpy.random.default_rng`)", default=0),),
)

ROBOT_SENSING = Section(
    "robots[k].sensing",
    "a robot's sensing settings",
    tuple(Key(k.name, k.type, k.doc, k.unit, default_doc="`sensing`'s") for k in _SENSOR_KEYS),
    documented=False,
)

PAYLOAD = Section(
    "robots[k].model_error.payload",
    "a payload",
    (
        Key("frame", Text("a frame name of the robot"), "the frame it is attached to (link or joint name)", required=True, missing="the name of a frame of the robot"),
        Key("mass", Number("a mass in kg", positive=True), "its mass", "kg", required=True, missing="a mass in kg"),
        Key("com", Vector("a position [x, y, z] in m", length=3), "its centre of mass in the frame", "m", default=[0, 0, 0]),
        Key("inertia", Vector("principal moments [ixx, iyy, izz] in kg·m²", length=3, nonnegative=True),
            "its rotational inertia about its centre of mass, in the frame's axes (diagonal)", "kg·m²", default=[0, 0, 0]),
    ),
    documented=False,
)

MODEL_ERROR = Section(
    "robots[k].model_error",
    "a model error",
    (
        Key("mass_scale", Number("a mass scale", positive=True),
            "the plant's masses and rotational inertias are the model's times this (centres of mass unchanged)", default=1.0),
        Key("payload", Mapping(PAYLOAD), "an unknown payload on the plant: `frame`, `mass` (kg), `com` (m), `inertia` (kg·m²)", default_doc="none"),
        Key("viscous_friction", ScalarOrVector("a viscous friction in N·m·s/rad (number or one per joint)", nonnegative=True),
            "`F_v` of the plant's joint friction `F_v q̇ + F_c sign(q̇)`", "N·m·s/rad", default=0.0),
        Key("coulomb_friction", ScalarOrVector("a Coulomb friction in N·m (number or one per joint)", nonnegative=True),
            "`F_c` of the plant's joint friction", "N·m", default=0.0),
    ),
)

ROBOT = Section(
    "robots[k]",
    "a robot",
    (
        Key("name", Name("a robot name"), "unique name in the formation", required=True, missing="a name"),
        Key(
            "urdf",
            Text("a URDF file path"),
            "URDF file, **relative to the scenario file** (or absolute); fixed base; revolute, prismatic and continuous joints (a continuous joint is one angle in rad); spherical and floating joints are refused",
        ),
        Key(
            "example-robot-data",
            Text("a robot name"),
            "a robot of the `example-robot-data` package by name: the arms `ur3`, `ur5`, `ur10`, `panda`, `z1`, "
            "`xarm7`, `so100`, `so101`, `double_pendulum`, or any of its URDF file names without `.urdf` "
            "(`ur5_gripper`, ...); an unknown name lists them all. Its `package://` meshes resolve automatically",
        ),
        Key("base", Mapping(BASE), "base placement in the world frame"),
        Key("initial", Mapping(INITIAL), "initial state"),
        Key("gains", Mapping(GAINS), "per-robot overrides of the controller's gains"),
        Key(
            "joints",
            NameList("a list of joint names", "a joint name"),
            "the joints this robot controls, in the URDF's order (which `initial.q`, `posture` and per-joint gains "
            "follow); every other joint is locked at its `locked_joints` value or 0. One arm of a multi-arm URDF: "
            "two entries may load the same URDF (Baxter's `left_s0` ... `left_w2` and `right_s0` ... `right_w2`)",
            default_doc="all joints",
        ),
        Key(
            "locked_joints",
            NumberTable("joint names with the values (rad or m) they are locked at", "a joint value in rad or m"),
            "joints the formation does not move, `{joint: value}` (e.g. a Panda's fingers); the robot keeps the "
            "other joints (Pinocchio's reduced model). With `joints`, the value of a joint left out of it",
            "rad (m)",
            default_doc="none",
        ),
        Key(
            "posture",
            Vector("joint positions in rad"),
            "the posture of the null-space task of a redundant follower (see `controller.posture_gain`)",
            "rad",
            default_doc="`initial.q`",
        ),
        Key("sensing", Mapping(ROBOT_SENSING), "this robot's `q_noise`, `v_noise`, `q_resolution` (override `sensing`)", default_doc="`sensing`"),
        Key(
            "model_error",
            Mapping(MODEL_ERROR),
            "how the simulated plant differs from the model its controller uses: `mass_scale`, `payload` "
            "(`frame`, `mass`, `com`, `inertia`), `viscous_friction`, `coulomb_friction`",
            default_doc="none",
        ),
    ),
    exactly_one=(("urdf", "example-robot-data"),),
)

_FRAME_I = Key("frame_i", Text("a frame name of robot i"), "a frame of robot `i`'s URDF (link or joint name), e.g. `tool`", required=True, missing="the name of a frame of robot i")
_FRAME_J = Key("frame_j", Text("a frame name of robot j"), "a frame of robot `j`'s URDF", required=True, missing="the name of a frame of robot j")


def _tag(name: str, choices: tuple[str, ...], what: str, doc: str, missing: str) -> Key:
    return Key(name, Choice(choices, what), doc, required=True, missing=missing)


#: ``offset: initial``: the formation to keep is the one the robots start in (computed when built).
INITIAL_WORD = "initial"
_INITIAL_DOC = "the offset at the robots' initial state"

_CONSTRAINT_KINDS = ("joint_sync", "frame_offset", "frame_pose")  # documentation order; messages list them sorted
_CONSTRAINT_KIND = _tag("kind", tuple(sorted(_CONSTRAINT_KINDS)), "constraint kind", "the constraint's kind", "a kind")

CONSTRAINT = Variants(
    "edges[k].constraint",
    "a constraint",
    "kind",
    {
        "joint_sync": Section(
            "edges[k].constraint (joint_sync)",
            "a joint_sync constraint",
            (
                _CONSTRAINT_KIND,
                Key(
                    "offset",
                    OrWord(ScalarOrVector("an offset in rad (number or one per joint)"), INITIAL_WORD, _INITIAL_DOC),
                    "the desired `q_i − q_j`, scalar or per joint; `initial`: `q_i(0) − q_j(0)`, the robots' initial offset",
                    "rad",
                    default=0.0,
                    missing="an offset",
                ),
            ),
        ),
        "frame_offset": Section(
            "edges[k].constraint (frame_offset)",
            "a frame_offset constraint",
            (
                _CONSTRAINT_KIND,
                _FRAME_I,
                _FRAME_J,
                Key(
                    "offset",
                    OrWord(Vector("an offset p_i - p_j in m"), INITIAL_WORD, _INITIAL_DOC),
                    "`d = p_i − p_j`: `[x, y, z]`, or one value per constrained axis; `initial`: the frames' offset at "
                    "the initial state",
                    "m",
                    default_doc="`[0, 0, 0]`",
                    missing="an offset",
                ),
                Key("axes", Axes("constrained world axes such as 'xyz' or 'xz'"), "the constrained world axes, distinct letters of `xyz`, e.g. `xz`", default="xyz"),
            ),
        ),
        "frame_pose": Section(
            "edges[k].constraint (frame_pose)",
            "a frame_pose constraint",
            (
                _CONSTRAINT_KIND,
                Key("frame_i", _FRAME_I.type, "a frame of robot `i`", required=True, missing=_FRAME_I.missing),
                Key("frame_j", _FRAME_J.type, "a frame of robot `j`", required=True, missing=_FRAME_J.missing),
                Key("offset_xyz", Vector("the desired position of frame_i in frame_j, m", length=3), "desired position of frame_i in frame_j", "m", default=[0, 0, 0]),
                Key("offset_rpy", Vector("the desired orientation of frame_i in frame_j, roll-pitch-yaw rad", length=3), "desired orientation of frame_i in frame_j (roll-pitch-yaw)", "rad", default=[0, 0, 0]),
                Key(
                    "offset",
                    Choice((INITIAL_WORD,), "the word 'initial' (a pose is written as offset_xyz and offset_rpy)"),
                    "`initial`: the pose of frame_i in frame_j at the initial state, position and orientation "
                    "(instead of `offset_xyz` and `offset_rpy`)",
                    default_doc="none",
                ),
            ),
            at_most_one=(("offset", "offset_xyz"), ("offset", "offset_rpy")),
        ),
    },
)

EDGE = Section(
    "edges[k]",
    "an edge",
    (
        Key("i", Name("a robot name"), "the constraint's first robot (`q_i`)", required=True, missing="the name of the edge's first robot"),
        Key("j", Name("a robot name"), "its second robot (`q_j`)", required=True, missing="the name of the edge's second robot"),
        Key("constraint", Mapping(CONSTRAINT, shorthand=True), "a mapping with `kind` and its parameters, or just the kind as a string", default="joint_sync"),
        Key(
            "gain",
            _auto(Gain("the edge gain K_ij")),
            "*gain* `K_ij`, one value per residual row",
            "N·m/rad (joint_sync), N/m (frame_offset)",
            default=AUTO_WORD,
        ),
        Key("network", Mapping(EDGE_NETWORK), "this edge's `message_delay`, `state_delay`, `loss` (override `network`)", default_doc="`network`"),
    ),
)

_CONTROLLER_TYPE = _tag(
    "type",
    CONTROLLER_TYPES,
    "controller type",
    "`regulation` (Section III, eqs. 11, 13) or `tracking` (Sections IV-V, eqs. 28-35)",
    "'regulation' or 'tracking'",
)
_DAMPING = Key(
    "damping",
    _auto(Gain("damping B_i (N·m·s/rad)", auto_entries=True)),
    "*gain* `B_i` of every robot (see `robots[k].gains`)",
    "N·m·s/rad",
    default=AUTO_WORD,
)

CONTROLLER = Variants(
    "controller",
    "a controller",
    "type",
    {
        "regulation": Section(
            "controller (regulation)",
            "a controller",
            (
                _CONTROLLER_TYPE,
                _DAMPING,
                Key(
                    "leader_stiffness",
                    _auto(Gain("leader stiffness A_L (N·m/rad)")),
                    "*gain* `A_L` pulling the leader to its goal",
                    "N·m/rad",
                    default=AUTO_WORD,
                ),
            ),
        ),
        "tracking": Section(
            "controller (tracking)",
            "a controller",
            (
                _CONTROLLER_TYPE,
                Key(
                    "propagation",
                    Choice(PROPAGATIONS, "propagation"),
                    "`delayed` (eq. 46: each child uses its parent's message from one sample earlier — truly "
                    "distributed) or `instant` (within the sample, parents first)",
                    default="delayed",
                ),
                _DAMPING,
                Key("lam", _auto(Gain("lambda_L (1/s)")), "*gain* `λ_L` of eq. 28 (scalar or per joint of the leader)", "1/s", default=AUTO_WORD),
                Key("beta", _auto(Number("beta_i", positive=True)), "positive scalar `β_i` of eqs. 29, 33", "rad/s per unit of `J_iᵀΔf_i`", default=AUTO_WORD),
                Key("epsilon", _auto(Number("epsilon_i (1/s)", positive=True)), "positive scalar `ε_i` of eq. 32/46", "1/s", default=AUTO_WORD),
                Key(
                    "pinv_damping",
                    Number("pinv_damping mu", nonnegative=True),
                    "`μ ≥ 0` of the damped pseudo-inverse `J_il⁺ = J_ilᵀ(J_il J_ilᵀ + μ²I)⁻¹`; 0 is the exact inverse "
                    "(needs `J_il` of full row rank). A `SingularityWarning` is printed once per robot when the "
                    "smallest singular value of `J_il` drops below 0.01",
                    "unit of `J` (m for frame_offset, 1 for joint_sync)",
                    default=0.0,
                ),
                Key(
                    "posture_gain",
                    _auto(Number("posture_gain k_n (1/s)", nonnegative=True)),
                    "`k_n ≥ 0` of a damped posture task in the null space of `J_il` for followers with more joints "
                    "than constraint rows: `q̇_ir += (I − J_il⁺J_il)(−k_n (q_i − posture))`. An addition to the "
                    "paper: without it redundant followers drift in their null space. 0 turns it off (the "
                    "default: the paper has no such task); `auto`: half the outer rate of docs/gains.md",
                    "1/s",
                    default=0.0,
                ),
            ),
        ),
    },
    by_key=True,
)

_REFERENCE_KIND = _tag("kind", REFERENCE_KINDS, "reference kind", "the reference's kind", "a kind")

REFERENCE = Variants(
    "reference",
    "a leader reference",
    "kind",
    {
        "constant": Section(
            "reference (constant)",
            "a constant reference",
            (
                _REFERENCE_KIND,
                Key("position", ScalarOrVector("a goal in rad"), "the goal `q_Ld`, scalar or per joint", "rad", required=True, missing="the goal q_Ld (rad): a number or one per joint"),
            ),
        ),
        "sinusoid": Section(
            "reference (sinusoid)",
            "a sinusoid reference",
            (
                _REFERENCE_KIND,
                Key("offset", ScalarOrVector("an offset in rad"), "`q_Ld = offset + amplitude · sin(2π·frequency·t + phase)`, scalar or per joint", "rad", required=True, missing="an offset"),
                Key("amplitude", ScalarOrVector("an amplitude in rad"), "scalar or per joint", "rad", required=True, missing="the amplitude (rad): a number or one per joint"),
                Key(
                    "frequency",
                    ScalarOrVector("a frequency in Hz", nonnegative=True),
                    "≥ 0, scalar or per joint (the paper's `sin(πt)` is 0.5)",
                    "Hz",
                    required=True,
                    missing="the frequency (Hz): a number or one per joint",
                ),
                Key("phase", ScalarOrVector("a phase in rad"), "scalar or per joint", "rad", default=0.0),
            ),
        ),
        "waypoints": Section(
            "reference (waypoints)",
            "a waypoints reference",
            (
                _REFERENCE_KIND,
                Key("times", Vector("waypoint times in s", nonnegative=True), "strictly increasing, ≥ 0", "s", required=True, missing="a list of waypoint times (s)"),
                Key(
                    "positions",
                    Rows("a list of joint positions, one per time", "joint positions in rad"),
                    "one list of joint positions per time; minimum-jerk quintic segments in between (at rest at each "
                    "waypoint), held before the first and after the last",
                    "rad",
                    required=True,
                    missing="a list of waypoint positions (rad), one list per time",
                ),
            ),
        ),
        "circle": Section(
            "reference (circle)",
            "a circle reference",
            (
                _REFERENCE_KIND,
                Key("frame", Text("a frame of the leader"), "a frame of the leader that draws the circle", required=True),
                Key("center", Vector("the circle's center [x, y, z] in m (world)", length=3), "the circle's center, world frame", "m", required=True),
                Key("radius", Number("a radius in m", positive=True), "> 0", "m", required=True),
                Key("frequency", Number("a frequency in Hz", nonnegative=True), "turns per second, ≥ 0", "Hz", required=True, missing="the frequency (Hz)"),
                Key(
                    "normal",
                    Vector("the circle plane's normal", length=3),
                    "the circle plane's normal (world); the circle starts at `center + radius·u`, `u` the world axis "
                    "least aligned with the normal, made orthogonal",
                    default=[0, 0, 1],
                ),
                Key("phase", Number("a phase in rad"), "starting angle", "rad", default=0.0),
                Key("ik_gain", Number("ik_gain in 1/s", positive=True), "how fast the resolved motion converges onto the circle from the leader's `initial.q`", "1/s", default=10.0),
            ),
        ),
    },
)

SIMULATION = Section(
    "simulation",
    "simulation settings",
    (
        Key("duration", Number("a duration in s", positive=True), "length of the run, ≥ `control_period` (`--duration` overrides)", "s", required=True, missing="a duration in seconds"),
        Key("control_period", Number("a control period in s", positive=True), "`Δt`, the controllers' sampling period (torques held in between)", "s", required=True, missing="the control period in seconds"),
        Key(
            "integration_step",
            Number("an integration step in s", positive=True, nullable=True),
            "plant integration step `h`; must divide `control_period` a whole number of times",
            "s",
            default=None,
            default_doc="`control_period`",
        ),
        Key("integrator", Choice(INTEGRATORS, "integrator"), " or ".join(f"`{name}`" for name in INTEGRATORS), default="rk4"),
        Key("saturate_torques", Boolean(), "clip every torque to the URDF's effort limits", default=False),
        Key(
            "state_limit",
            Number("a state limit in rad and rad/s (or null for none)", positive=True, nullable=True),
            "the run stops as *diverged* when any \\|q\\| or \\|q̇\\| exceeds this; `null`: only non-finite states stop it",
            "rad, rad/s",
            default=1e3,
        ),
        Key("record_every", Integer("record_every", 1), "keep every k-th control sample in the result", "samples", default=1),
    ),
)

OUTPUTS = Section(
    "outputs",
    "output settings",
    (
        Key(
            "convergence_tolerance",
            Number("a tolerance (rad, or the constraint's unit)", positive=True),
            "a run *converged* when it completed and the leader error and every formation error stayed below this over the final window",
            "rad (leader), constraint unit (edges)",
            default=1e-2,
        ),
        Key("final_window", Number("a window in s", positive=True), "the window at the end of the run used for the errors in the summary", "s", default=1.0),
        Key("figures", Boolean(), "write the figures (`--no-figures` overrides)", default=True),
        Key(
            "figure_format",
            Choice(FIGURE_FORMATS, "figure format"),
            "`svg`: vector figures drawn by formation itself in milliseconds; `png`: drawn by matplotlib, "
            "about a second more (`--figure-format` overrides)",
            default="svg",
        ),
        Key("dpi", Integer("dpi", 10), "resolution of PNG figures (≥ 10)", "dots per inch", default=120),
    ),
)

SCENARIO = Section(
    "top level",
    "a mapping of scenario keys",
    (
        Key("name", Name("a scenario name"), "the run's name (output directory, summary)", default_doc="the file name, non-name characters replaced by `_`", missing="a name"),
        Key("description", Text(), "one line of text, copied into `summary.json`", default=""),
        Key("robots", ListOf(ROBOT, "a list of robots", min_length=1), "list of robots, see below", required=True, missing="a list of robots (name, urdf, ...)"),
        Key("leader", Name("the leader's name"), "name of the leader robot `L`", required=True, missing="the name of the leader robot"),
        Key("edges", ListOf(EDGE, "a list of edges"), "list of constraint edges, see below (may be empty for a single robot)", required=True, missing="a list of edges (i, j, constraint, gain)"),
        Key("controller", Mapping(CONTROLLER), "the control law and its gains", required=True, missing="a mapping with type, damping and the type's gains"),
        Key("reference", Mapping(REFERENCE), "the leader's desired trajectory `q_Ld(t)`", required=True, missing="a mapping with the leader reference's kind and parameters"),
        Key("simulation", Mapping(SIMULATION), "duration, sampling, integrator, limits", required=True, missing="a mapping with duration and control_period"),
        Key("outputs", Mapping(OUTPUTS), "convergence criterion and figures", default={}, default_doc="see below"),
        Key("network", Mapping(NETWORK), "communication delays and losses between the robots (docs/imperfections.md)", default_doc="ideal"),
        Key("sensing", Mapping(SENSING), "noise and quantisation of every robot's joint sensors", default_doc="exact"),
    ),
    extensions=True,
)

#: Every section with a table of its own in ``docs/scenarios.md``, in the docs' order.
DOCUMENTED: tuple[Section | Variants, ...] = (
    SCENARIO, ROBOT, EDGE, CONSTRAINT, CONTROLLER, REFERENCE, SIMULATION, OUTPUTS, NETWORK, SENSING, MODEL_ERROR
)

#: The values :class:`Axes` accepts, for the schema's enumeration.
AXES_VALUES = tuple("".join(p) for n in (1, 2, 3) for p in permutations("xyz", n))
