"""What ``formation-run --check`` prints about a built scenario beyond "valid".

Why: what the toolkit computed rather than read (the joints a selection
locks, the offsets of ``offset: initial``) is invisible in the file; ``--check``
shows it before anything runs, so that a user can see the formation that will
be kept, or copy the numbers into the file. Lines only: the caller prints them.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..errors import list_choices
from .build import BuiltScenario


def _numbers(values: Sequence[float]) -> str:
    """``[0.1, -1.80783738, 0]``: nine significant digits, enough to copy back into a scenario."""
    return "[" + ", ".join(f"{float(v):.9g}" for v in values) + "]"


def selection_lines(built: BuiltScenario) -> list[str]:
    """One line per robot with ``joints:`` or ``locked_joints``: what it controls and what is held, at which value."""
    lines = []
    for spec, robot in zip(built.scenario.robots, built.robots):
        locked = built.locked_joints.get(spec.name) or {}
        if spec.joints is None and not locked:
            continue
        held = ", ".join(f"{name} = {value:g}" for name, value in locked.items())
        total = robot.n + len(locked)
        lines.append(f"robot {spec.name}: joints {list_choices(robot.joint_names)} ({robot.n} of {total}); {len(locked)} locked: {held}")
    return lines


def offset_lines(built: BuiltScenario) -> list[str]:
    """The offsets ``offset: initial`` computed, one line per edge, with units (rad or m; m and rad for a pose)."""
    if not built.initial_offsets:
        return []
    kinds = {f"{e.i}-{e.j}": e.constraint for e in built.scenario.edges}
    width = max(len(name) for name in built.initial_offsets)
    lines = ["offset: initial (the formation the robots start in):"]
    for name, offset in built.initial_offsets.items():
        spec = kinds[name]
        if spec.kind == "joint_sync":
            text = f"offset = {_numbers(offset['offset'])} rad"
        elif spec.kind == "frame_offset":
            text = f"offset = {_numbers(offset['offset'])} m (world frame, p_i - p_j; axes {spec.parameters.get('axes', 'xyz')})"
        else:
            text = f"offset_xyz = {_numbers(offset['offset_xyz'])} m, offset_rpy = {_numbers(offset['offset_rpy'])} rad (frame_i in frame_j)"
        lines.append(f"  edge {name:<{width}}  {spec.kind:<12}  {text}")
    return lines


def check_lines(built: BuiltScenario) -> list[str]:
    """Every line ``--check`` prints after its "valid" line."""
    return selection_lines(built) + offset_lines(built)
