"""How large a number a scenario may write, by what it measures: each bound with its physical reason.

Why: a finite number can still be one no run can mean (``damping: 1e308``);
past its bound it only overflows the arithmetic that follows (the gains'
derivation, the pre-check, the first torques). Each value type of
:mod:`.format` names its ``dimension``; :func:`check_bounds` holds every
number of the validated file to that dimension's bound, at the number's own
key path. The bounds are far from what a real scenario writes (the shipped
ones stay under 10³ in every dimension) and never below a value that merely
makes a run unstable: those still run, warned by the pre-check, and diverge.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from .values import Model, SectionReuse, section_reuse

#: The heaviest joint or payload a bound allows for, kg·m² or kg: heavier than any robot's (a UR10 shoulder is 11 kg·m²).
MAX_INERTIA = 1e6
#: Positions, angles and lengths, rad or m: beyond any joint's range or workspace (1000 km, 160 000 turns).
MAX_POSITION = 1e6
#: Times, s: thirty years.
MAX_TIME = 1e9
#: PNG resolution: print quality (a figure of 10 in is then 12 000 pixels wide, within matplotlib's 2¹⁶).
MAX_DPI = 1200
#: RK4's stability limit ``k h < 2.785`` on the grid a circle reference is resolved on (formation/task_reference.py).
RK4_LIMIT, TASK_GRID = 2.785, 2e-3

#: dimension → (the bound, given the control period Δt, s; why, for the message)
BOUNDS: dict[str, Callable[[float], tuple[float, str]]] = {
    "gain": lambda dt: (
        4 * MAX_INERTIA / dt**2,
        f"4 I/Δt², I = {MAX_INERTIA:g} kg·m², Δt = {dt:g} s: past it a gain of any kind breaks its sampled-data bound "
        "on every joint up to that inertia, docs/gains.md",
    ),
    "frequency": lambda dt: (0.5 / dt, f"the Nyquist frequency 1/(2Δt) of Δt = {dt:g} s: a faster reference is aliased by the sampling"),
    "ik_rate": lambda dt: (RK4_LIMIT / TASK_GRID, f"RK4's stability limit k·h < {RK4_LIMIT} on the {TASK_GRID * 1e3:g} ms grid the circle is resolved on"),
    "joint": lambda dt: (MAX_POSITION, "rad, m or rad/s: beyond any joint's range or speed, 160 000 turns or 1000 km"),
    "length": lambda dt: (MAX_POSITION, "m: beyond any workspace, 1000 km"),
    "angle": lambda dt: (MAX_POSITION, "rad: 160 000 turns"),
    "mass": lambda dt: (MAX_INERTIA, "kg or kg·m²: heavier than any robot or payload"),
    "scale": lambda dt: (1e3, "a plant a thousand times heavier than its model"),
    "time": lambda dt: (MAX_TIME, "thirty years"),
    "dpi": lambda dt: (MAX_DPI, "print quality; matplotlib refuses images past 2¹⁶ pixels a side"),
}


def _first_number_past(value: Any, bound: float) -> tuple[tuple, float] | None:
    """The first number in a value (scalars, lists, matrices, tables) past ``bound`` in magnitude, with its key
    path within the value; words (``auto``) skipped. (A plain walk, no generators, the path made only for a
    number found: it runs over every number of each study point.)"""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return None
    if isinstance(value, (int, float)):
        return ((), float(value)) if abs(value) > bound else None
    if isinstance(value, tuple):
        table = bool(value) and all(isinstance(i, tuple) and i and isinstance(i[0], str) for i in value)
        for k, item in enumerate(value):  # a table: (joint, value) pairs
            found = _first_number_past(item[1] if table else item, bound)
            if found is not None:
                return ((item[0] if table else k, *found[0]), found[1])
    return None


@functools.lru_cache(maxsize=None)
def _fields(kind: type) -> tuple[tuple[str, str, str | None], ...]:
    """``(name, written key, dimension or None)`` of each field of a section's model (read once per model)."""
    out = []
    for name, info in kind.__pydantic_fields__.items():
        found = [m for m in info.metadata if hasattr(m, "dimension")]
        out.append((name, info.alias or name, found[0].dimension if found else None))
    return tuple(out)


def _first_past(model: Model, path: tuple, bound: Callable[[str], float], reuse: SectionReuse | None,
                dt: float) -> tuple[tuple, float, str] | None:
    """``(key path, number, dimension)`` of the first number in ``model`` and its nested sections past its
    dimension's ``bound(dimension)``, in the order of the fields; None if none is. A section kept by ``reuse``
    (a study's shared one) is checked once for each control period ``dt``."""
    shared = reuse is not None and reuse.kept(model)
    if shared and (id(model), dt) in reuse.within_bounds:
        return None
    for name, written, dimension in _fields(type(model)):
        item = getattr(model, name)
        found = None
        if isinstance(item, Model):
            found = _first_past(item, path + (written,), bound, reuse, dt)
        elif isinstance(item, list):
            for k, entry in enumerate(item):
                if isinstance(entry, Model):
                    found = _first_past(entry, path + (written, k), bound, reuse, dt)
                    if found is not None:
                        break
        elif dimension is not None:
            number = _first_number_past(item, bound(dimension))
            found = None if number is None else (path + (written, *number[0]), number[1], dimension)
        if found is not None:
            return found
    if shared:
        reuse.within_bounds.add((id(model), dt))
    return None


def check_bounds(top: Model, control_period: float, refuse: Callable[[tuple, str], Exception]) -> None:
    """Refuse the first number past its dimension's bound: ``refuse(path, detail)`` makes the error."""
    bounds: dict[str, float] = {}  # (each dimension's bound made once: a study point has hundreds of numbers)

    def bound(dimension: str) -> float:
        if dimension not in bounds:
            bounds[dimension] = BOUNDS[dimension](control_period)[0]
        return bounds[dimension]

    found = _first_past(top, (), bound, section_reuse(), control_period)
    if found is not None:
        path, number, dimension = found
        limit, why = BOUNDS[dimension](control_period)
        raise refuse(path, f"expected at most {limit:.4g} in magnitude ({why}), got {number:.4g}")
