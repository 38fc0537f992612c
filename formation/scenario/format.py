"""The scenario format, key by key, as pydantic models: the one definition behind the validator, the JSON Schema and the docs.

Each section of a scenario file is a :class:`~.values.Model`; each key a field
with its value type (:mod:`.values`), its default and its :class:`~.values.Doc`
(the description, unit and words of its messages). The validator
(:mod:`.validate`) is these models plus the checks across keys; the JSON Schema
(:mod:`.schema`, ``formation-run --schema``) is pydantic's, from the same
models; the key tables of ``docs/scenarios.md`` (:mod:`.doctables`) are read
from them, and a test fails when the docs drift. Adding a key is one field in
one model below (plus the code that uses its value); adding a constraint kind
is one model in :mod:`.edges`.
"""

from typing import ClassVar, Literal

from pydantic import model_validator

from ..simulation import INTEGRATORS
from ..viz import FIGURE_FORMATS  # outputs.figure_format: the formats the figures are drawn in (viz/__init__ imports nothing)
from .edges import CONSTRAINT_UNION, INITIAL_WORD  # noqa: F401 (the format's words: auto, initial)
from .keys import ListOf, Mapping, Section, Variants, section, variants  # noqa: F401 (the tables' types)
from . import values as v
from .values import (
    AUTO,
    BOOLEAN,
    Model,
    Refusal,
    Tagged,
    auto,
    choice,
    integer,
    key,
    list_of,
    name_list,
    number,
    number_table,
    rows,
    scalar_or_vector,
    text,
    vector,
    yaml_literal,  # noqa: F401 (the format's literal, as the docs write defaults)
)

CONTROLLER_TYPES = ("regulation", "tracking")
PROPAGATIONS = ("instant", "delayed")
REFERENCE_KINDS = ("constant", "sinusoid", "waypoints", "circle", "frame_waypoints")
#: ``robots[k].root_joint``: Pinocchio's root joint added under the URDF's first link (formation/robot.py).
ROOT_JOINTS = ("planar", "free_flyer")
#: ``damping: auto`` (or the key left out): the gain is derived from the models (formation/auto_gains.py, docs/gains.md).
AUTO_WORD = AUTO

# -- robots ----------------------------------------------------------------------------------


class Base(Model):
    where: ClassVar[str] = "robots[k].base"
    what: ClassVar[str] = "a base placement"
    documented: ClassVar[bool] = False

    xyz: vector("a position [x, y, z] in m", length=3, dimension="length") = key(
        "base position in the world frame, `[x, y, z]`", "m", default=[0, 0, 0])
    rpy: vector("angles [roll, pitch, yaw] in rad", length=3, dimension="angle") = key(
        "base orientation, roll-pitch-yaw (URDF convention)", "rad", default=[0, 0, 0])


class RootPose(Model):
    where: ClassVar[str] = "robots[k].initial.pose"
    what: ClassVar[str] = "a root pose"
    documented: ClassVar[bool] = False

    xyz: vector("a position [x, y, z] in m", length=3, dimension="length") = key(
        "the root's position in the base frame, `[x, y, z]`; a planar root takes z = 0", "m", default=[0, 0, 0])
    rpy: vector("angles [roll, pitch, yaw] in rad", length=3, dimension="angle") = key(
        "the root's orientation in the base frame, roll-pitch-yaw (URDF convention); a planar root takes roll = pitch = 0",
        "rad", default=[0, 0, 0])


_TWIST_DOC = (
    "the root's velocity, in the root's own (body) frame, Pinocchio's local convention: planar `[v_x, v_y, ω_z]`, "
    "free flyer `[v_x, v_y, v_z, ω_x, ω_y, ω_z]`"
)


class Initial(Model):
    where: ClassVar[str] = "robots[k].initial"
    what: ClassVar[str] = "an initial state"
    documented: ClassVar[bool] = False

    q: vector("joint positions in rad", dimension="joint") = key(
        "initial joint positions, one per joint of the URDF (a root's pose is `pose`)", "rad", default=None, default_doc="zeros")
    v: vector("joint velocities in rad/s", dimension="joint") = key(
        "initial joint velocities q̇, one per joint of the URDF (a root's is `twist`)", "rad/s", default=None, default_doc="zeros")
    pose: RootPose = key(
        "where a robot with `root_joint` starts, in the frame `base` gives (which it moves in): `xyz` (m), `rpy` (rad)",
        default=None, default_doc="the base frame's origin")
    twist: vector("a root velocity: 3 numbers (planar) or 6 (free flyer), m/s and rad/s", dimension="joint") = key(
        _TWIST_DOC, "m/s, rad/s", default=None, default_doc="zeros")


class Gains(Model):
    where: ClassVar[str] = "robots[k].gains"
    what: ClassVar[str] = "per-robot gains"
    documented: ClassVar[bool] = False

    damping: auto(v.gain("damping B_i (N·m·s/rad)", auto_entries=True)) = key(
        "*gain*: this robot's `B_i`, overrides `controller.damping`; per joint, `auto` entries derived: `[17, auto, 8.5]`",
        "N·m·s/rad", default=None, default_doc="the controller's")
    beta: auto(number("beta_i", positive=True, dimension="gain")) = key(
        "this robot's `β_i`", default=None, default_doc="the controller's", only_for=("tracking",))
    epsilon: auto(number("epsilon_i (1/s)", positive=True, dimension="gain")) = key(
        "this robot's `ε_i`; not on the leader, which has no parent", "1/s", default=None, default_doc="the controller's",
        only_for=("tracking",))


# -- the imperfect world: network, sensing, model error (formation/imperfections/) --------------

_MESSAGE_DELAY_DOC = (
    "samples between a parent sending its reference message `(q̇_lp, q̈_lp)` and its child using it; "
    "`propagation: delayed` is 1 (eq. 46) and then needs ≥ 1, `instant` is 0; tracking only"
)
_STATE_DELAY_DOC = "samples between a robot measuring its state and its neighbour using it in the edge's constraint terms"
_LOSS_DOC = (
    "probability that one message (reference or state) on a link is lost; the receiver keeps the last one it "
    "received; drawn with `network.seed`"
)
_DELAY = integer("message_delay (samples)", 0)
_STATE_DELAY = integer("state_delay (samples)", 0)
_LOSS = number("a loss probability in [0, 1)", nonnegative=True, below=1.0)
_OVERRIDE = "`network`'s"


class Link(Model):
    where: ClassVar[str] = "edges[k].network"
    what: ClassVar[str] = "an edge's network settings"
    documented: ClassVar[bool] = False

    message_delay: _DELAY = key(_MESSAGE_DELAY_DOC, "samples", default=None, default_doc=_OVERRIDE)
    state_delay: _STATE_DELAY = key(_STATE_DELAY_DOC, "samples", default=None, default_doc=_OVERRIDE)
    loss: _LOSS = key(_LOSS_DOC, "probability", default=None, default_doc=_OVERRIDE)


class Network(Model):
    where: ClassVar[str] = "network"
    what: ClassVar[str] = "network settings"

    message_delay: _DELAY = key(_MESSAGE_DELAY_DOC, "samples", default=None, default_doc="the propagation's: 1 (delayed), 0 (instant)")
    state_delay: _STATE_DELAY = key(_STATE_DELAY_DOC, "samples", default=0)
    loss: _LOSS = key(_LOSS_DOC, "probability", default=0.0)
    seed: integer("a seed", 0) = key("seeds the loss draws (`numpy.random.default_rng`)", default=0)


_Q_NOISE = scalar_or_vector("a standard deviation in rad (number or one per joint)", nonnegative=True, dimension="joint")
_V_NOISE = scalar_or_vector("a standard deviation in rad/s (number or one per joint)", nonnegative=True, dimension="joint")
_RESOLUTION = scalar_or_vector("an encoder resolution in rad (number or one per joint)", nonnegative=True, dimension="joint")
_Q_NOISE_DOC = "standard deviation `σ_q` of the Gaussian noise on each measured joint position"
_V_NOISE_DOC = "standard deviation `σ_v` of the Gaussian noise on each measured joint velocity"
_RESOLUTION_DOC = "encoder step `δ`: the measured position is `δ·round((q + noise)/δ)`; 0: no quantisation"


class Sensor(Model):
    where: ClassVar[str] = "robots[k].sensing"
    what: ClassVar[str] = "a robot's sensing settings"
    documented: ClassVar[bool] = False

    q_noise: _Q_NOISE = key(_Q_NOISE_DOC, "rad", default=None, default_doc="`sensing`'s")
    v_noise: _V_NOISE = key(_V_NOISE_DOC, "rad/s", default=None, default_doc="`sensing`'s")
    q_resolution: _RESOLUTION = key(_RESOLUTION_DOC, "rad", default=None, default_doc="`sensing`'s")


class Sensing(Model):
    where: ClassVar[str] = "sensing"
    what: ClassVar[str] = "sensing settings"

    q_noise: _Q_NOISE = key(_Q_NOISE_DOC, "rad", default=0.0)
    v_noise: _V_NOISE = key(_V_NOISE_DOC, "rad/s", default=0.0)
    q_resolution: _RESOLUTION = key(_RESOLUTION_DOC, "rad", default=0.0)
    seed: integer("a seed", 0) = key("seeds the noise (`numpy.random.default_rng`)", default=0)


class Payload(Model):
    where: ClassVar[str] = "robots[k].model_error.payload"
    what: ClassVar[str] = "a payload"
    documented: ClassVar[bool] = False

    frame: text("a frame name of the robot") = key("the frame it is attached to (link or joint name)", missing="the name of a frame of the robot")
    mass: number("a mass in kg", positive=True, dimension="mass") = key("its mass", "kg", missing="a mass in kg")
    com: vector("a position [x, y, z] in m", length=3, dimension="length") = key("its centre of mass in the frame", "m", default=[0, 0, 0])
    inertia: vector("principal moments [ixx, iyy, izz] in kg·m²", length=3, nonnegative=True, dimension="mass") = key(
        "its rotational inertia about its centre of mass, in the frame's axes (diagonal)", "kg·m²", default=[0, 0, 0])


class ModelError(Model):
    where: ClassVar[str] = "robots[k].model_error"
    what: ClassVar[str] = "a model error"

    mass_scale: number("a mass scale", positive=True, dimension="scale") = key(
        "the plant's masses and rotational inertias are the model's times this (centres of mass unchanged)", default=1.0)
    payload: Payload = key("an unknown payload on the plant: `frame`, `mass` (kg), `com` (m), `inertia` (kg·m²)", default=None, default_doc="none")
    viscous_friction: scalar_or_vector("a viscous friction in N·m·s/rad (number or one per joint)", nonnegative=True, dimension="gain") = key(
        "`F_v` of the plant's joint friction `F_v q̇ + F_c sign(q̇)`", "N·m·s/rad", default=0.0)
    coulomb_friction: scalar_or_vector("a Coulomb friction in N·m (number or one per joint)", nonnegative=True, dimension="gain") = key(
        "`F_c` of the plant's joint friction", "N·m", default=0.0)


class Robot(Model):
    where: ClassVar[str] = "robots[k]"
    what: ClassVar[str] = "a robot"
    exactly_one: ClassVar[tuple] = (("urdf", "example-robot-data"),)

    name: v.name("a robot name") = key("unique name in the formation", missing="a name")
    urdf: text("a URDF file path") = key(
        "URDF file, **relative to the scenario file** (or absolute); a fixed base unless `root_joint`; revolute, prismatic and continuous joints "
        "(a continuous joint is one angle in rad); a planar or floating first joint is the robot's root (see `root_joint`)",
        default=None)
    example_robot_data: text("a robot name") = key(
        "a robot of the `example-robot-data` package by name: the arms `ur3`, `ur5`, `ur10`, `panda`, `z1`, `xarm7`, "
        "`so100`, `so101`, `double_pendulum`, or any of its URDF file names without `.urdf` (`ur5_gripper`, ...); an unknown "
        "name lists them all. Its `package://` meshes resolve automatically", default=None, alias="example-robot-data")
    root_joint: choice(ROOT_JOINTS, "root joint") = key(
        "a joint that moves the whole robot in its `base` frame: `planar` (the floor's x-y plane: x, y, heading; a holonomic "
        "base) or `free_flyer` (a pose in space), Pinocchio's root joint under the URDF's first link; fully actuated "
        "(a force and torque on the root). A URDF whose own first joint is `planar` or `floating` has it without this key",
        default=None, default_doc="a fixed base (or the URDF's own)")
    base: Base = key("base placement in the world frame; with `root_joint`, the frame the root moves in", default={})
    initial: Initial = key("initial state", default={})
    gains: Gains = key("per-robot overrides of the controller's gains", default={})
    joints: name_list("a list of joint names", "a joint name") = key(
        "the joints this robot controls, in the URDF's order (which `initial.q`, `posture` and per-joint gains follow); every "
        "other joint is locked at its `locked_joints` value or 0. One arm of a multi-arm URDF: two entries may load the "
        "same URDF (Baxter's `left_s0` ... `left_w2` and `right_s0` ... `right_w2`)", default=None, default_doc="all joints")
    locked_joints: number_table("joint names with the values (rad or m) they are locked at", "a joint value in rad or m", dimension="joint") = key(
        "joints the formation does not move, `{joint: value}` (e.g. a Panda's fingers); the robot keeps the other joints "
        "(Pinocchio's reduced model). With `joints`, the value of a joint left out of it", "rad (m)", default=None, default_doc="none")
    posture: vector("joint positions in rad", dimension="joint") = key(
        "the posture of the null-space task of a redundant follower (see `controller.posture_gain`)", "rad", default=None,
        default_doc="`initial.q`")
    sensing: Sensor = key("this robot's `q_noise`, `v_noise`, `q_resolution` (override `sensing`)", default=None, default_doc="`sensing`")
    model_error: ModelError = key(
        "how the simulated plant differs from the model its controller uses: `mass_scale`, `payload` (`frame`, `mass`, "
        "`com`, `inertia`), `viscous_friction`, `coulomb_friction`", default=None, default_doc="none")

    @model_validator(mode="after")
    def _one_source(self) -> "Robot":
        if (self.urdf is None) == (self.example_robot_data is None):
            raise Refusal(
                "expected exactly one of 'urdf' (a file path) or 'example-robot-data' (a robot name such as 'ur5'), got "
                + ("both" if self.urdf is not None else "neither")
            )
        for joint, _ in self.locked_joints or ():
            if self.joints is not None and joint in self.joints:
                raise Refusal(
                    f"joint {joint!r} is also selected in joints[{self.joints.index(joint)}]: a joint is either controlled "
                    "(joints) or locked (locked_joints), not both", ("locked_joints", joint))
        return self


# -- edges ------------------------------------------------------------------------------------


class Edge(Model):
    where: ClassVar[str] = "edges[k]"
    what: ClassVar[str] = "an edge"

    i: v.name("a robot name") = key("the constraint's first robot (`q_i`)", missing="the name of the edge's first robot")
    j: v.name("a robot name") = key("its second robot (`q_j`)", missing="the name of the edge's second robot")
    constraint: CONSTRAINT_UNION.type() = key("a mapping with `kind` and its parameters, or just the kind as a string", default="joint_sync")
    gain: auto(v.gain("the edge gain K_ij")) = key(
        "*gain* `K_ij`, one value per residual row", "N·m/rad (joint_sync), N/m (frame_offset)", default=AUTO)
    network: Link = key("this edge's `message_delay`, `state_delay`, `loss` (override `network`)", default=None, default_doc="`network`")


# -- the controller -----------------------------------------------------------------------------

_TYPE_DOC = "`regulation` (Section III, eqs. 11, 13) or `tracking` (Sections IV-V, eqs. 28-35)"
_DAMPING = auto(v.gain("damping B_i (N·m·s/rad)", auto_entries=True))
_DAMPING_DOC = "*gain* `B_i` of every robot (see `robots[k].gains`)"


class Regulation(Model):
    where: ClassVar[str] = "controller (regulation)"
    what: ClassVar[str] = "a controller"

    type: Literal["regulation"] = key(_TYPE_DOC, missing="'regulation' or 'tracking'")
    damping: _DAMPING = key(_DAMPING_DOC, "N·m·s/rad", default=AUTO)
    leader_stiffness: auto(v.gain("leader stiffness A_L (N·m/rad)")) = key("*gain* `A_L` pulling the leader to its goal", "N·m/rad", default=AUTO)


class Tracking(Model):
    where: ClassVar[str] = "controller (tracking)"
    what: ClassVar[str] = "a controller"

    type: Literal["tracking"] = key(_TYPE_DOC, missing="'regulation' or 'tracking'")
    propagation: choice(PROPAGATIONS, "propagation") = key(
        "`delayed` (eq. 46: each child uses its parent's message from one sample earlier — truly distributed) or `instant` "
        "(within the sample, parents first)", default="delayed")
    damping: _DAMPING = key(_DAMPING_DOC, "N·m·s/rad", default=AUTO)
    lam: auto(v.gain("lambda_L (1/s)")) = key("*gain* `λ_L` of eq. 28 (scalar or per joint of the leader)", "1/s", default=AUTO)
    beta: auto(number("beta_i", positive=True, dimension="gain")) = key(
        "positive scalar `β_i` of eqs. 29, 33", "rad/s per unit of `J_iᵀΔf_i`", default=AUTO)
    epsilon: auto(number("epsilon_i (1/s)", positive=True, dimension="gain")) = key("positive scalar `ε_i` of eq. 32/46", "1/s", default=AUTO)
    pinv_damping: number("pinv_damping mu", nonnegative=True, dimension="length") = key(
        "`μ ≥ 0` of the damped pseudo-inverse `J_il⁺ = J_ilᵀ(J_il J_ilᵀ + μ²I)⁻¹`; 0 is the exact inverse (needs `J_il` of "
        "full row rank). A `SingularityWarning` is printed once per robot when the smallest singular value of `J_il` drops "
        "below 0.01", "unit of `J` (m for frame_offset, 1 for joint_sync)", default=0.0)
    posture_gain: auto(number("posture_gain k_n (1/s)", nonnegative=True, dimension="gain")) = key(
        "`k_n ≥ 0` of a damped posture task in the null space of `J_il` for followers with more joints than constraint rows: "
        "`q̇_ir += (I − J_il⁺J_il)(−k_n (q_i − posture))`. An addition to the paper: without it redundant followers drift in "
        "their null space. 0 turns it off (the default: the paper has no such task); `auto`: half the outer rate of "
        "docs/gains.md", "1/s", default=0.0)


CONTROLLER_UNION = Tagged(
    "controller", "a controller", "type", {"regulation": Regulation, "tracking": Tracking}, "controller type",
    "'regulation' or 'tracking'", _TYPE_DOC, by_key=True,
    other_key=lambda written, other, tag: f"only used by controller.type {other!r}, not {tag!r}",
)

# -- the leader's reference ---------------------------------------------------------------------

_KIND_DOC = "the reference's kind"


class Constant(Model):
    where: ClassVar[str] = "reference (constant)"
    what: ClassVar[str] = "a constant reference"

    kind: Literal["constant"] = key(_KIND_DOC, missing="a kind")
    position: scalar_or_vector("a goal in rad", dimension="joint") = key(
        "the goal `q_Ld`, scalar or per joint (of the URDF's joints: a root's goal is `pose`)", "rad",
        default=None, default_doc="required, but for a leader that is a root alone (a mobile base, a free flyer)")
    pose: RootPose = key(
        "a leader with a root: the root's goal pose in its base frame, `xyz` (m), `rpy` (rad)", default=None,
        default_doc="the base frame's origin")


class Sinusoid(Model):
    where: ClassVar[str] = "reference (sinusoid)"
    what: ClassVar[str] = "a sinusoid reference"

    kind: Literal["sinusoid"] = key(_KIND_DOC, missing="a kind")
    offset: scalar_or_vector("an offset in rad", dimension="joint") = key(
        "`q_Ld = offset + amplitude · sin(2π·frequency·t + phase)`, scalar or per joint", "rad", missing="an offset")
    amplitude: scalar_or_vector("an amplitude in rad", dimension="joint") = key(
        "scalar or per joint", "rad", missing="the amplitude (rad): a number or one per joint")
    frequency: scalar_or_vector("a frequency in Hz", nonnegative=True, dimension="frequency") = key(
        "≥ 0, scalar or per joint (the paper's `sin(πt)` is 0.5)", "Hz", missing="the frequency (Hz): a number or one per joint")
    phase: scalar_or_vector("a phase in rad", dimension="angle") = key("scalar or per joint", "rad", default=0.0)


class Waypoints(Model):
    where: ClassVar[str] = "reference (waypoints)"
    what: ClassVar[str] = "a waypoints reference"

    kind: Literal["waypoints"] = key(_KIND_DOC, missing="a kind")
    times: vector("waypoint times in s", nonnegative=True, dimension="time") = key(
        "strictly increasing, ≥ 0", "s", missing="a list of waypoint times (s)")
    positions: rows("a list of joint positions, one per time", "joint positions in rad", dimension="joint") = key(
        "one list of joint positions per time; minimum-jerk quintic segments in between (at rest at each waypoint), held "
        "before the first and after the last", "rad", missing="a list of waypoint positions (rad), one list per time")

    @model_validator(mode="after")
    def _times_and_rows(self) -> "Waypoints":
        times, positions = self.times, self.positions
        for k in range(1, len(times)):
            if times[k] <= times[k - 1]:
                raise Refusal(f"waypoint times must increase strictly: {times[k]:g} s after {times[k - 1]:g} s", ("times", k))
        if len(positions) != len(times):
            raise Refusal(f"expected one position list per time ({len(times)}), got {len(positions)}", ("positions",))
        for k, row in enumerate(positions):
            if len(row) != len(positions[0]):
                raise Refusal(f"expected {len(positions[0])} entries like positions[0], got {len(row)}", ("positions", k))
        return self


class Circle(Model):
    where: ClassVar[str] = "reference (circle)"
    what: ClassVar[str] = "a circle reference"

    kind: Literal["circle"] = key(_KIND_DOC, missing="a kind")
    frame: text("a frame of the leader") = key("a frame of the leader that draws the circle")
    center: vector("the circle's center [x, y, z] in m (world)", length=3, dimension="length") = key("the circle's center, world frame", "m")
    radius: number("a radius in m", positive=True, dimension="length") = key("> 0", "m")
    frequency: number("a frequency in Hz", nonnegative=True, dimension="frequency") = key("turns per second, ≥ 0", "Hz", missing="the frequency (Hz)")
    normal: vector("the circle plane's normal", length=3, dimension="length") = key(
        "the circle plane's normal (world); the circle starts at `center + radius·u`, `u` the world axis least aligned with "
        "the normal, made orthogonal", default=[0, 0, 1])
    phase: number("a phase in rad", dimension="angle") = key("starting angle", "rad", default=0.0)
    ik_gain: number("ik_gain in 1/s", positive=True, dimension="ik_rate") = key(
        "how fast the resolved motion converges onto the circle from the leader's `initial.q`", "1/s", default=10.0)


class FrameWaypoints(Model):
    where: ClassVar[str] = "reference (frame_waypoints)"
    what: ClassVar[str] = "a frame waypoints reference"

    kind: Literal["frame_waypoints"] = key(_KIND_DOC, missing="a kind")
    frame: text("a frame of the leader") = key(
        "a frame of the leader that goes through the waypoints (a base's `base_link`, a tool)", missing="the name of a frame of the leader")
    times: vector("waypoint times in s", nonnegative=True, dimension="time") = key(
        "strictly increasing, ≥ 0; the frame starts where the leader's initial state puts it", "s",
        missing="a list of waypoint times (s)")
    positions: rows("a list of positions [x, y, z] in m, one per time", "a position [x, y, z] in m", dimension="length") = key(
        "the frame's position at each time, world frame; minimum-jerk in between (at rest at each waypoint), held after the last",
        "m", missing="a list of positions [x, y, z] (m), one per time")
    orientations: rows("a list of angles [roll, pitch, yaw] in rad, one per time", "angles [roll, pitch, yaw] in rad", dimension="angle") = key(
        "the frame's orientation at each time, roll-pitch-yaw (world frame); turned about one axis per segment", "rad",
        default=None, default_doc="positions only")
    axes: v.axes("the followed axes") = key(
        "the world axes of the position that are followed (`xy` for a base on the floor)", default="xyz")
    ik_gain: number("ik_gain in 1/s", positive=True, dimension="ik_rate") = key(
        "how fast the resolved motion converges onto the path from the leader's initial state", "1/s", default=10.0)

    @model_validator(mode="after")
    def _rows(self) -> "FrameWaypoints":
        times = self.times
        for k in range(1, len(times)):
            if times[k] <= times[k - 1]:
                raise Refusal(f"waypoint times must increase strictly: {times[k]:g} s after {times[k - 1]:g} s", ("times", k))
        for name in ("positions", "orientations"):
            table = getattr(self, name)
            if table is None:
                continue
            if len(table) != len(times):
                raise Refusal(f"expected one entry per time ({len(times)}), got {len(table)}", (name,))
            for k, row in enumerate(table):
                if len(row) != 3:
                    raise Refusal(f"expected 3 numbers ({'x, y, z in m' if name == 'positions' else 'roll, pitch, yaw in rad'}), got {len(row)}", (name, k))
        return self


REFERENCE_UNION = Tagged(
    "reference", "a leader reference", "kind",
    {"constant": Constant, "sinusoid": Sinusoid, "waypoints": Waypoints, "circle": Circle, "frame_waypoints": FrameWaypoints},
    "reference kind", "a kind", _KIND_DOC,
)

# -- the run ------------------------------------------------------------------------------------


class Simulation(Model):
    where: ClassVar[str] = "simulation"
    what: ClassVar[str] = "simulation settings"

    duration: number("a duration in s", positive=True) = key(
        "length of the run, ≥ `control_period` (`--duration` overrides)", "s", missing="a duration in seconds")
    control_period: number("a control period in s", positive=True) = key(
        "`Δt`, the controllers' sampling period (torques held in between)", "s", missing="the control period in seconds")
    integration_step: number("an integration step in s", positive=True, nullable=True) = key(
        "plant integration step `h`; must divide `control_period` a whole number of times", "s", default=None,
        default_doc="`control_period`")
    integrator: choice(INTEGRATORS, "integrator") = key(" or ".join(f"`{n}`" for n in INTEGRATORS), default="rk4")
    saturate_torques: BOOLEAN = key("clip every torque to the URDF's effort limits", default=False)
    state_limit: number("a state limit in rad and rad/s (or null for none)", positive=True, nullable=True) = key(
        "the run stops as *diverged* when any \\|q\\| or \\|q̇\\| exceeds this; `null`: only non-finite states stop it",
        "rad, rad/s", default=1e3)
    record_every: integer("record_every", 1) = key("keep every k-th control sample in the result", "samples", default=1)

    @model_validator(mode="after")
    def _sampling(self) -> "Simulation":
        period, step = self.control_period, self.integration_step
        if self.duration < period:
            raise Refusal(f"must be at least the control period ({period:g} s), got {self.duration:g}", ("duration",))
        if step is not None:
            ratio = period / step
            if step > period * (1 + 1e-12) or abs(ratio - round(ratio)) > 1e-9 * ratio:
                raise Refusal(f"must divide the control period ({period:g} s) a whole number of times, got {step:g} s", ("integration_step",))
        return self


class Outputs(Model):
    where: ClassVar[str] = "outputs"
    what: ClassVar[str] = "output settings"

    convergence_tolerance: number("a tolerance (rad, or the constraint's unit)", positive=True) = key(
        "a run *converged* when it completed and the leader error and every formation error stayed below this over the final "
        "window", "rad (leader), constraint unit (edges)", default=1e-2)
    final_window: number("a window in s", positive=True) = key(
        "the window at the end of the run used for the errors in the summary", "s", default=1.0)
    figures: BOOLEAN = key("write the figures (`--no-figures` overrides)", default=True)
    figure_format: choice(FIGURE_FORMATS, "figure format") = key(
        "`svg`: vector figures drawn by formation itself in milliseconds; `png`: drawn by matplotlib, about a second more "
        "(`--figure-format` overrides)", default="svg")
    dpi: integer("dpi", 10, dimension="dpi") = key("resolution of PNG figures (≥ 10)", "dots per inch", default=120)


class ScenarioFile(Model):
    where: ClassVar[str] = "top level"
    what: ClassVar[str] = "a mapping of scenario keys"
    extensions: ClassVar[bool] = True

    name: v.name("a scenario name") = key(
        "the run's name (output directory, summary)", default=None, default_doc="the file name, non-name characters replaced by `_`",
        missing="a name")
    description: text() = key("one line of text, copied into `summary.json`", default="")
    robots: list_of(Robot, "a list of robots", 1) = key("list of robots, see below", missing="a list of robots (name, urdf, ...)")
    leader: v.name("the leader's name") = key("name of the leader robot `L`", missing="the name of the leader robot")
    edges: list_of(Edge, "a list of edges") = key(
        "list of constraint edges, see below (may be empty for a single robot)", missing="a list of edges (i, j, constraint, gain)")
    controller: CONTROLLER_UNION.type() = key("the control law and its gains", missing="a mapping with type, damping and the type's gains")
    reference: REFERENCE_UNION.type() = key(
        "the leader's desired trajectory `q_Ld(t)`", missing="a mapping with the leader reference's kind and parameters")
    simulation: Simulation = key("duration, sampling, integrator, limits", missing="a mapping with duration and control_period")
    outputs: Outputs = key("convergence criterion and figures", default={}, default_doc="see below")
    network: Network = key("communication delays and losses between the robots (docs/imperfections.md)", default=None, default_doc="ideal")
    sensing: Sensing = key("noise and quantisation of every robot's joint sensors", default=None, default_doc="exact")


# -- the format as tables of keys (the docs' tables, the schema's tests) -------------------------

BASE, INITIAL, GAINS, ROOT_POSE = section(Base), section(Initial), section(Gains), section(RootPose)
NETWORK, EDGE_NETWORK, SENSING, ROBOT_SENSING = section(Network), section(Link), section(Sensing), section(Sensor)
PAYLOAD, MODEL_ERROR, ROBOT, EDGE = section(Payload), section(ModelError), section(Robot), section(Edge)
SIMULATION, OUTPUTS, SCENARIO = section(Simulation), section(Outputs), section(ScenarioFile)
CONSTRAINT, CONTROLLER, REFERENCE = variants(CONSTRAINT_UNION), variants(CONTROLLER_UNION), variants(REFERENCE_UNION)

#: Every section with a table of its own in ``docs/scenarios.md``, in the docs' order.
DOCUMENTED = (SCENARIO, ROBOT, EDGE, CONSTRAINT, CONTROLLER, REFERENCE, SIMULATION, OUTPUTS, NETWORK, SENSING, MODEL_ERROR)

