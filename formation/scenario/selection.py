"""``joints: [...]``: one robot per arm of a multi-arm URDF, every other joint locked.

Why: a URDF such as Baxter's holds two arms (and a head, and grippers) in one
tree. A formation robot is one arm; the selection names the joints it controls
and the rest are held fixed (Pinocchio's reduced model, as ``locked_joints``
does for a Panda's fingers), so that two entries may load the same URDF and
be two robots of one formation. A joint left out is locked at its
``locked_joints`` value, or 0.
"""

from __future__ import annotations

import difflib

import pinocchio as pin

from ..configuration_space import ROOT_JOINTS
from ..errors import list_choices
from .spec import RobotSpec, Scenario


def _joints_of(spec: RobotSpec) -> list[tuple[str, int]] | None:
    """(name, nv) of every joint of the URDF, in its order, but its own planar or floating root (which is always
    kept: the robot's root); ``None`` if it does not parse (reported when loaded)."""
    try:
        model = pin.buildModelFromUrdf(str(spec.urdf))
    except (RuntimeError, ValueError):
        return None
    return [(model.names[j], model.joints[j].nv) for j in range(1, model.njoints) if model.joints[j].shortname() not in ROOT_JOINTS]


def selection_locks(scenario: Scenario, index: int, spec: RobotSpec) -> dict[str, float]:
    """Every joint to lock for ``robots[index]`` (name → value, rad or m): its ``locked_joints`` plus the unselected ones.

    Raises:
        ScenarioError: at ``robots[index].joints[k]`` for a joint the URDF does
            not have (with the closest name), at ``robots[index].joints`` when
            the joints are not in the URDF's order or a joint left out cannot
            be locked (only 1-DOF joints can).
    """
    locked = dict(spec.locked_joints)
    if spec.joints is None:
        return locked
    joints = _joints_of(spec)
    if joints is None:
        return locked  # Robot.from_urdf reports the parse error at robots[index].<urdf source>
    names = [name for name, _ in joints]
    path = f"robots[{index}].joints"
    for k, joint in enumerate(spec.joints):
        if joint not in names:
            close = difflib.get_close_matches(joint, names, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise scenario.error(
                f"{path}[{k}]",
                f"robot {spec.name!r}: the URDF {spec.urdf.name} has no joint {joint!r}{hint} (joints: {list_choices(names)})",
            )
    ordered = [name for name in names if name in spec.joints]
    if list(spec.joints) != ordered:
        raise scenario.error(
            path,
            f"list the joints in the URDF's order, {list_choices(ordered)}: initial.q, posture and the per-joint "
            f"gains follow that order (got {list_choices(spec.joints)})",
        )
    for name, nv in joints:
        if name in spec.joints or name in locked:
            continue
        if nv != 1:  # a continuous joint (nq = 2, nv = 1) is one degree of freedom: it can be held
            raise scenario.error(
                path,
                f"robot {spec.name!r}: joint {name!r} is left out, but only 1-DOF joints can be locked "
                f"(it has {nv} degrees of freedom); add it to joints",
            )
        locked[name] = 0.0
    return locked
