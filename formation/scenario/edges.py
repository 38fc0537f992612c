"""The constraint kinds an edge may have, each one model with everything a scenario does with it.

Why one place: a kind's keys (``edges[k].constraint``), how they become its
:class:`~formation.constraints.Constraint`, the offset ``offset: initial``
computes, the labels of its residual rows and what ``--check`` prints of that
offset all sit in its class below. A new kind is one class here, added to
:data:`KINDS`; the builder, the schema, the docs' tables and ``--check`` find
it by its ``kind``.

``offset: initial`` keeps the formation the robots start in: the offset is the
one that makes the residual zero at the initial states (to rounding), in each
kind's own convention (``formation/constraints.py``).
"""

from typing import Any, ClassVar, Literal

import numpy as np
import pinocchio as pin
from pydantic import model_validator

from ..constraints import CONSTRAINT_KINDS, Constraint
from . import values as v
from .values import Model, Refusal, Tagged, choice, key, or_word, scalar_or_vector, text, vector

#: ``offset: initial``: the formation to keep is the one the robots start in (computed when built).
INITIAL_WORD = "initial"
_INITIAL_DOC = "the offset at the robots' initial state"


def _numbers(values) -> str:
    """``[0.1, -1.80783738, 0]``: nine significant digits, enough to copy back into a scenario."""
    return "[" + ", ".join(f"{float(v):.9g}" for v in values) + "]"


class Kind(Model):
    """One constraint kind: its keys (fields) and what a scenario does with them."""

    kind: str
    #: The key that may say ``initial`` (computed when built, :meth:`initial_offset`).
    initial_key: ClassVar[str] = "offset"

    def parameters(self) -> dict[str, Any]:
        """The constructor's keyword arguments as written (``offset: initial`` included; unset keys left out)."""
        return {name: v for name, v in self if name != "kind" and v is not None}

    def constraint(self, parameters: dict[str, Any]) -> Constraint:
        return CONSTRAINT_KINDS[self.kind](**parameters)

    def initial_offset(self, constraint: Constraint, robot_i, q_i, robot_j, q_j) -> dict[str, list[float]]:
        """The parameters (``initial_key``'s) that make the residual zero at ``(q_i, q_j)`` (plain lists, for --check and summary.json)."""
        raise NotImplementedError

    def offset_text(self, offset: dict[str, list[float]]) -> str:
        """How ``--check`` shows the computed offset, with units."""
        return f"offset = {_numbers(offset['offset'])}"

    def row_labels(self, robot_i, robot_j) -> list[str]:
        """A label for each residual row (figures)."""
        raise NotImplementedError

    def misfit(self, robot_i, robot_j) -> tuple[str, str] | None:
        """``(key, what is wrong)`` when a parameter does not fit the robots (before the constraint's own check)."""
        return None


_FRAME_I = dict(missing="the name of a frame of robot i")
_FRAME_J = dict(missing="the name of a frame of robot j")


class JointSync(Kind):
    where: ClassVar[str] = "edges[k].constraint (joint_sync)"
    what: ClassVar[str] = "a joint_sync constraint"

    kind: Literal["joint_sync"] = key("the constraint's kind", missing="a kind")
    offset: or_word(scalar_or_vector("an offset in rad (number or one per joint)", dimension="joint"), INITIAL_WORD, _INITIAL_DOC) = key(
        "the desired `q_i − q_j`, scalar or per joint; `initial`: `q_i(0) − q_j(0)`, the robots' initial offset", "rad",
        default=0.0, missing="an offset")

    def initial_offset(self, constraint, robot_i, q_i, robot_j, q_j):
        return {"offset": (np.asarray(q_i, dtype=float) - np.asarray(q_j, dtype=float)).tolist()}

    def offset_text(self, offset):
        return f"offset = {_numbers(offset['offset'])} rad"

    def row_labels(self, robot_i, robot_j):
        return list(robot_i.joint_names)

    def misfit(self, robot_i, robot_j):
        n = robot_i.n
        if isinstance(self.offset, tuple) and n == robot_j.n and len(self.offset) != n:
            return "offset", f"expected a number or {n} entries (one per joint), got {len(self.offset)}"
        return None


class FrameOffset(Kind):
    where: ClassVar[str] = "edges[k].constraint (frame_offset)"
    what: ClassVar[str] = "a frame_offset constraint"

    kind: Literal["frame_offset"] = key("the constraint's kind", missing="a kind")
    frame_i: text("a frame name of robot i") = key("a frame of robot `i`'s URDF (link or joint name), e.g. `tool`", **_FRAME_I)
    frame_j: text("a frame name of robot j") = key("a frame of robot `j`'s URDF", **_FRAME_J)
    offset: or_word(vector("an offset p_i - p_j in m", dimension="length"), INITIAL_WORD, _INITIAL_DOC) = key(
        "`d = p_i − p_j`: `[x, y, z]`, or one value per constrained axis; `initial`: the frames' offset at the initial state",
        "m", default=None, default_doc="`[0, 0, 0]`", missing="an offset")
    axes: v.axes("constrained world axes such as 'xyz' or 'xz'") = key(
        "the constrained world axes, distinct letters of `xyz`, e.g. `xz`", default="xyz")

    @model_validator(mode="after")
    def _offset_length(self) -> "FrameOffset":
        if isinstance(self.offset, tuple) and len(self.offset) not in (3, len(self.axes)):
            raise Refusal(
                f"expected 3 entries (x, y, z) or one per constrained axis ({len(self.axes)}), got {len(self.offset)}", ("offset",)
            )
        return self

    def initial_offset(self, constraint, robot_i, q_i, robot_j, q_j):
        difference = robot_i.frame_position(q_i, constraint.frame_i) - robot_j.frame_position(q_j, constraint.frame_j)
        return {"offset": np.asarray(difference, dtype=float).tolist()}

    def offset_text(self, offset):
        return f"offset = {_numbers(offset['offset'])} m (world frame, p_i - p_j; axes {self.axes})"

    def row_labels(self, robot_i, robot_j):
        return list(self.axes)


class FramePose(Kind):
    where: ClassVar[str] = "edges[k].constraint (frame_pose)"
    what: ClassVar[str] = "a frame_pose constraint"
    at_most_one: ClassVar[tuple] = (("offset", "offset_xyz"), ("offset", "offset_rpy"))

    kind: Literal["frame_pose"] = key("the constraint's kind", missing="a kind")
    frame_i: text("a frame name of robot i") = key("a frame of robot `i`", **_FRAME_I)
    frame_j: text("a frame name of robot j") = key("a frame of robot `j`", **_FRAME_J)
    offset_xyz: vector("the desired position of frame_i in frame_j, m", length=3, dimension="length") = key(
        "desired position of frame_i in frame_j", "m", default=[0, 0, 0])
    offset_rpy: vector("the desired orientation of frame_i in frame_j, roll-pitch-yaw rad", length=3, dimension="angle") = key(
        "desired orientation of frame_i in frame_j (roll-pitch-yaw)", "rad", default=[0, 0, 0])
    offset: choice((INITIAL_WORD,), "the word 'initial' (a pose is written as offset_xyz and offset_rpy)") = key(
        "`initial`: the pose of frame_i in frame_j at the initial state, position and orientation (instead of "
        "`offset_xyz` and `offset_rpy`)", default=None, default_doc="none")

    def initial_offset(self, constraint, robot_i, q_i, robot_j, q_j):
        relative = robot_j.frame_placement(q_j, constraint.frame_j).inverse() * robot_i.frame_placement(q_i, constraint.frame_i)
        return {
            "offset_xyz": np.asarray(relative.translation, dtype=float).tolist(),
            "offset_rpy": np.asarray(pin.rpy.matrixToRpy(relative.rotation), dtype=float).tolist(),
        }

    def offset_text(self, offset):
        return f"offset_xyz = {_numbers(offset['offset_xyz'])} m, offset_rpy = {_numbers(offset['offset_rpy'])} rad (frame_i in frame_j)"

    def row_labels(self, robot_i, robot_j):
        return ["x (m)", "y (m)", "z (m)", "rx (rad)", "ry (rad)", "rz (rad)"]


class Distance(Kind):
    where: ClassVar[str] = "edges[k].constraint (distance)"
    what: ClassVar[str] = "a distance constraint"
    initial_key: ClassVar[str] = "distance"

    kind: Literal["distance"] = key("the constraint's kind", missing="a kind")
    frame_i: text("a frame name of robot i") = key("a frame of robot `i`", **_FRAME_I)
    frame_j: text("a frame name of robot j") = key("a frame of robot `j`", **_FRAME_J)
    distance: or_word(v.number("a distance in m", positive=True, dimension="length"), INITIAL_WORD, "the frames' distance at the robots' initial state") = key(
        "`d`, the desired distance `‖p_i − p_j‖` of the frames' origins; `initial`: their distance at the initial state",
        "m", missing="a distance")

    def constraint(self, parameters):
        # `distance: initial` builds it first without d, to check its frames: any d serves until then
        return CONSTRAINT_KINDS[self.kind](**{"distance": 1.0, **parameters})

    def initial_offset(self, constraint, robot_i, q_i, robot_j, q_j):
        difference = robot_i.frame_position(q_i, constraint.frame_i) - robot_j.frame_position(q_j, constraint.frame_j)
        return {"distance": float(np.linalg.norm(difference))}

    def offset_text(self, offset):
        return f"distance = {float(offset['distance']):.9g} m (|p_i - p_j|, world frame)"

    def row_labels(self, robot_i, robot_j):
        return ["|p_i − p_j| − d (m)"]


#: Every kind, in documentation order (messages list them sorted).
KINDS: dict[str, type[Kind]] = {
    "joint_sync": JointSync, "frame_offset": FrameOffset, "frame_pose": FramePose, "distance": Distance,
}

CONSTRAINT_UNION = Tagged(
    "edges[k].constraint",
    "a constraint",
    "kind",
    KINDS,
    "constraint kind",
    "a kind",
    "the constraint's kind",
    shorthand=True,
    sort_tags=True,
)
