"""Checks of a robot model before anything runs: the dynamics of eq. 1 must exist.

``H(q) q̈ + C(q, q̇) q̇ + G(q) = u`` needs ``H(q)`` symmetric positive definite: every law
and the plant invert it. A URDF can break that quietly (urdfdom and Pinocchio accept it):
a moving link with no ``<inertial>`` (no mass, no inertia), a zero or negative mass, an
inertia tensor that is not positive definite, or ``<axis xyz="0 0 0">`` (a joint that moves
nothing). Such a model ran until its state left the finite numbers; these checks refuse it
when it is loaded, naming the link and the joint.

* :func:`check_rigid_bodies`: each body (in Pinocchio's model, the links a joint moves, merged
  with those fixed to them) has a mass that is not negative and an inertia without a negative
  principal moment; each joint carries a positive mass and moves something (its axis is not
  zero). Called by :meth:`formation.robot.Robot.from_urdf`.
* :func:`check_joint_space_inertia`: ``H(q)`` is positive definite at a configuration, the
  initial state (``formation.scenario.build`` calls it at ``robots[k].initial.q``).
* :func:`loaded_quietly`: a URDF parsed with what urdfdom's C++ writes to the process's standard
  error captured (:func:`captured_native_stderr`): into the error message when the parse
  fails, instead of onto the terminal before it.

>>> import pinocchio as pin
>>> from formation.paper import PLANAR_2DOF_URDF
>>> check_rigid_bodies(pin.buildModelFromUrdf(str(PLANAR_2DOF_URDF)), "arm")
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from typing import TypeVar

import numpy as np
import pinocchio as pin

from .errors import RobotModelError

T = TypeVar("T")

__all__ = ["captured_native_stderr", "check_joint_space_inertia", "check_rigid_bodies", "loaded_quietly"]


def check_rigid_bodies(model: pin.Model, robot: str) -> None:
    """Every body of ``model`` has a physical inertia, every joint carries mass and has an axis.

    A body's mass must be finite and not negative, and its rotational inertia about its centre
    of mass positive semi-definite (a negative principal moment is no rigid body); each joint
    must carry a positive mass (its link, or the links beyond it: a massless "virtual" link
    between the joints of a multi-axis joint is common and harmless), and move something (a
    motion subspace that is not zero). What remains, ``H(q)`` singular in a configuration, is
    :func:`check_joint_space_inertia`'s.

    Args:
        model: the robot's model, as it will run (locked joints already merged: a locked
            link's inertia belongs to the body it is locked to).
        robot: the robot's name, for the message.

    Raises:
        RobotModelError: the first body or joint that fails, by link and joint.
    """
    for j in range(1, model.njoints):
        inertia = model.inertias[j]
        where = f"robot {robot!r}: link {_link_of(model, j)!r} (moved by joint {model.names[j]!r})"
        mass = float(inertia.mass)
        if not mass >= 0.0 or not np.isfinite(mass):
            raise RobotModelError(f"{where} has mass {mass:g} kg; a mass is finite and not negative (<mass> in the URDF)")
        rotational = np.asarray(inertia.inertia, dtype=float)
        smallest = float(np.linalg.eigvalsh(rotational).min()) if np.isfinite(rotational).all() else float("nan")
        if not smallest >= -1e-12 * max(1.0, float(np.abs(rotational).max())):
            raise RobotModelError(
                f"{where} has a rotational inertia with a negative principal moment ({smallest:g} kg·m² about its "
                "centre of mass): no rigid body has one (<inertia> ixx..izz in the URDF)"
            )
    carried = np.array([float(inertia.mass) for inertia in model.inertias])  # kg: each body, then with all beyond it
    for j in range(model.njoints - 1, 0, -1):
        carried[model.parents[j]] += carried[j]
    for j in range(1, model.njoints):
        if not carried[j] > 0.0:
            raise RobotModelError(
                f"robot {robot!r}: link {_link_of(model, j)!r} (moved by joint {model.names[j]!r}) and the links beyond "
                "it have no mass; every moving link needs a positive mass and inertia (its <inertial> in the URDF: "
                "a link without one has neither)"
            )
    data = model.createData()
    jacobian = np.asarray(pin.computeJointJacobians(model, data, pin.neutral(model))).reshape(6, model.nv)  # (one joint: 1-D)
    for j in range(1, model.njoints):
        joint = model.joints[j]
        columns = jacobian[:, joint.idx_v : joint.idx_v + joint.nv]
        if not np.all(np.isfinite(columns)) or np.any(np.linalg.norm(columns, axis=0) <= 1e-12):
            raise RobotModelError(
                f"robot {robot!r}: joint {model.names[j]!r} (of link {_link_of(model, j)!r}) moves nothing: its axis "
                "is zero (<axis xyz=\"0 0 0\"> in the URDF); give it a unit axis"
            )


def check_joint_space_inertia(robot, q: np.ndarray) -> None:
    """``H(q)`` of ``robot`` (a :class:`formation.robot.Robot`) is finite and positive definite.

    Raises:
        RobotModelError: it is not (a Cholesky factorisation fails); the message gives the
            smallest eigenvalue and the joint that moves most along its eigenvector (the
            motion that costs no kinetic energy), with that joint's link.
    """
    q = np.asarray(q, dtype=float)
    matrix = robot.mass_matrix(q)
    finite = np.isfinite(matrix.sum()) or np.all(np.isfinite(matrix))  # (the sum: one pass where H is fine)
    if finite:
        try:
            np.linalg.cholesky(matrix)
            return
        except np.linalg.LinAlgError:
            pass
    at = "q = (" + ", ".join(f"{x:.4g}" for x in q) + ")"
    if not finite:
        raise RobotModelError(f"robot {robot.name!r}: the joint-space inertia H(q) is not finite at {at}")
    values, vectors = np.linalg.eigh(matrix)
    dof = int(np.argmax(np.abs(vectors[:, 0])))
    model = robot.model
    joint = next(j for j in range(1, model.njoints) if model.joints[j].idx_v <= dof < model.joints[j].idx_v + model.joints[j].nv)
    raise RobotModelError(
        f"robot {robot.name!r}: the joint-space inertia H(q) is not positive definite at {at} "
        f"(smallest eigenvalue {float(values[0]):g} kg·m², mostly joint {model.names[joint]!r} of link "
        f"{_link_of(model, joint)!r}): a motion without kinetic energy, eq. 1 cannot be solved; check the "
        "link's <inertial> and the joint's <axis> in the URDF"
    )


def _link_of(model: pin.Model, joint: int) -> str:
    """The link a joint moves: the first body frame on it (the links fixed to it come after)."""
    for frame in model.frames:
        if frame.parentJoint == joint and frame.type == pin.FrameType.BODY:
            return frame.name
    return model.names[joint]


@contextlib.contextmanager
def captured_native_stderr() -> Iterator[list[str]]:
    """Within: file descriptor 2 goes to a temporary file; the list yielded gets its non-empty lines
    when the block ends.

    urdfdom logs to the process's standard error from C++ (up to seven lines for one broken
    URDF), below Python's ``sys.stderr``: only the descriptor itself can be redirected. Another
    thread's output to standard error during the block (the parse takes milliseconds) is
    captured with it. Where descriptor 2 cannot be duplicated, nothing is captured.
    """
    lines: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield lines
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            text = sink.read().decode("utf-8", errors="replace")
            lines.extend(line.strip() for line in text.splitlines() if line.strip())


def native_log_summary(lines: list[str]) -> str:
    """urdfdom's log lines as one clause: the messages without their ``Error:`` prefix and source lines."""
    messages = []
    for line in lines:
        if line.startswith("at line "):
            continue  # "at line 607 in /project/urdfdom/urdf_parser/src/joint.cpp": the parser's source
        for prefix in ("Error:", "Warning:"):
            if line.startswith(prefix):
                line = line[len(prefix):].strip()
        messages.append(line)
    return "; ".join(messages)


def loaded_quietly(robot: str, failure: str, load: Callable[[], T]) -> T:
    """``load()`` (a Pinocchio URDF parse) with urdfdom's log lines captured: in the error when it fails.

    Raises:
        RobotModelError: ``"robot '<robot>': <failure>: <Pinocchio's error> (urdfdom: <its lines>)"``.
    """
    error = None
    with captured_native_stderr() as log:
        try:
            loaded = load()
        except (RuntimeError, ValueError) as raised:
            error = raised
    if error is not None:
        logged = native_log_summary(log)
        raise RobotModelError(f"robot {robot!r}: {failure}: {error}" + (f" (urdfdom: {logged})" if logged else ""))
    return loaded

