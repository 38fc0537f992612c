"""``offset: initial``: the formation to keep is the one the robots start in.

Why: a user who places the robots by hand (or starts them from measured
states) knows the formation by its picture, not by numbers; computing the
constraint's offset from the initial states makes the residual zero at t = 0
(to rounding) and keeps exactly that shape. Each kind follows its own
constraint's convention (``formation/constraints.py``):

* ``joint_sync``: ``c = q_i(0) − q_j(0)`` (rad, or m on prismatic rows), shape (n,);
* ``frame_offset``: ``d = p_i(q_i(0)) − p_j(q_j(0))``, world frame, m, all three
  axes (the constraint keeps the rows of its ``axes``);
* ``frame_pose``: ``T_d = T_j⁻¹ T_i`` at the initial state, the pose of frame_i in
  frame_j, as ``offset_xyz`` (m) and ``offset_rpy`` (rad, URDF roll-pitch-yaw).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..constraints import Constraint, FramePoseOffset, FramePositionOffset, JointSynchronization


def initial_offset(constraint: Constraint, robot_i, q_i: np.ndarray, robot_j, q_j: np.ndarray) -> dict[str, list[float]]:
    """The offset parameters of ``constraint``'s kind that make its residual zero at ``(q_i, q_j)``.

    Returns plain lists (JSON-able, for ``--check`` and ``summary.json``): the
    keyword arguments of the constraint's constructor that replace ``offset: initial``.
    """
    if isinstance(constraint, JointSynchronization):
        return {"offset": (np.asarray(q_i, dtype=float) - np.asarray(q_j, dtype=float)).tolist()}
    if isinstance(constraint, FramePositionOffset):
        difference = robot_i.frame_position(q_i, constraint.frame_i) - robot_j.frame_position(q_j, constraint.frame_j)
        return {"offset": np.asarray(difference, dtype=float).tolist()}
    if isinstance(constraint, FramePoseOffset):
        relative = robot_j.frame_placement(q_j, constraint.frame_j).inverse() * robot_i.frame_placement(q_i, constraint.frame_i)
        return {
            "offset_xyz": np.asarray(relative.translation, dtype=float).tolist(),
            "offset_rpy": np.asarray(pin.rpy.matrixToRpy(relative.rotation), dtype=float).tolist(),
        }
    raise TypeError(f"offset: initial has no rule for {type(constraint).__name__}")  # pragma: no cover: every kind above
