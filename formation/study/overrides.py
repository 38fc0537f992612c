"""Dotted key paths into a scenario document, and the document with values set at them.

A key path is written as in the scenario's error messages: mapping keys
joined by dots, list indices in brackets, e.g. ``simulation.control_period``,
``robots[2].initial.q``, ``edges[0].gain``, ``controller.epsilon``.

Setting a value creates missing mappings on the way (``robots[1].gains.epsilon``
on a robot that has no ``gains:`` yet) but never list entries: an index past
the end of a list is an error, since a point must not invent a robot or an
edge. Whether the key exists in the scenario format at all is for the
scenario validator to say (:func:`formation.study.points.resolve_point`), with
its list of valid keys.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping, Sequence
from typing import Any

from ..scenario.errors import KeyPath, format_path

#: One step of a key path: ``name``, ``name[3]``, ``name[3][0]``.
_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_\-]*)((?:\[\d+\])*)")
_INDEX = re.compile(r"\[(\d+)\]")


class KeyPathError(ValueError):
    """A key path that cannot be read, or that does not fit the document (``str(error)`` says why)."""


def parse_key_path(text: str) -> KeyPath:
    """``"robots[2].initial.q"`` → ``("robots", 2, "initial", "q")``.

    Raises:
        KeyPathError: not of the form ``name(.name|[index])*`` (names of letters,
            digits, ``_`` and ``-``; indices non-negative integers).
    """
    if not isinstance(text, str) or not text:
        raise KeyPathError(f"expected a key path such as 'simulation.control_period' or 'robots[2].initial.q', got {text!r}")
    path: list[str | int] = []
    for step in text.split("."):
        match = _STEP.fullmatch(step)
        if match is None:
            raise KeyPathError(
                f"expected a key path such as 'simulation.control_period' or 'robots[2].initial.q', "
                f"got {text!r} (cannot read {step!r})"
            )
        path.append(match.group(1))
        path.extend(int(index) for index in _INDEX.findall(match.group(2)))
    return tuple(path)


def get_at(document: Any, path: KeyPath) -> Any:
    """The value at ``path`` in ``document``.

    Raises:
        KeyPathError: a key or index on the way is missing.
    """
    value = document
    for depth, part in enumerate(path):
        where = format_path(path[: depth + 1])
        if isinstance(part, int):
            if not isinstance(value, list) or part >= len(value):
                raise KeyPathError(f"{where}: no such entry ({_count(value, path[:depth])})")
            value = value[part]
        else:
            if not isinstance(value, Mapping) or part not in value:
                raise KeyPathError(f"{where}: no such key in the scenario")
            value = value[part]
    return value


def set_at(document: dict, path: KeyPath, value: Any) -> None:
    """Set ``document`` at ``path`` to ``value`` in place (mappings on the way are created).

    Raises:
        KeyPathError: an index past the end of a list, an index into a
            non-list or a key into a non-mapping.
    """
    target: Any = document
    for depth, part in enumerate(path):
        last = depth == len(path) - 1
        if isinstance(part, int):
            if not isinstance(target, list):
                raise KeyPathError(f"{format_path(path[: depth + 1])}: {format_path(path[:depth])} is not a list")
            if part >= len(target):
                raise KeyPathError(f"{format_path(path[: depth + 1])}: no such entry ({_count(target, path[:depth])}); a point cannot add entries")
            if last:
                target[part] = value
            else:
                if target[part] is None:
                    target[part] = {}
                target = target[part]
        else:
            if not isinstance(target, dict):
                raise KeyPathError(f"{format_path(path[: depth + 1])}: {format_path(path[:depth]) or 'the scenario'} is not a mapping")
            if last:
                target[part] = value
            else:
                if target.get(part) is None:
                    target[part] = {}
                target = target[part]


def copied_along(document: Mapping, paths: Sequence[KeyPath]) -> dict:
    """A copy of ``document`` in which :func:`set_at` may set each of ``paths``: the mappings and lists on the
    way copied (once each), everything else shared with ``document`` (not copied: a study's point changes a
    few values of a document of hundreds; the shared parts must then be read only).

    >>> base = {"robots": [{"name": "1", "initial": {"q": [0.0]}}, {"name": "2"}], "leader": "1"}
    >>> point = copied_along(base, [("robots", 0, "initial", "q")])
    >>> set_at(point, ("robots", 0, "initial", "q"), [1.0])
    >>> base["robots"][0]["initial"]["q"], point["robots"][0]["initial"]["q"], point["robots"][1] is base["robots"][1]
    ([0.0], [1.0], True)
    """
    out = dict(document)
    copied = {id(out)}
    for path in paths:
        target: Any = out
        for part in path[:-1]:
            if isinstance(target, dict) and isinstance(target.get(part), (dict, list)):
                child = target[part]
            elif isinstance(target, list) and isinstance(part, int) and 0 <= part < len(target) and isinstance(target[part], (dict, list)):
                child = target[part]
            else:
                break  # (set_at creates the rest, or says why it cannot)
            if id(child) not in copied:
                child = dict(child) if isinstance(child, dict) else list(child)
                target[part] = child
                copied.add(id(child))
            target = child
    return out


def with_overrides(document: Mapping, overrides: Sequence[tuple[KeyPath, Any]]) -> dict:
    """A deep copy of ``document`` with each ``(path, value)`` set, in order (later ones win)."""
    out = copy.deepcopy(dict(document))
    for path, value in overrides:
        set_at(out, path, copy.deepcopy(value))
    return out


def _count(value: Any, path: KeyPath) -> str:
    name = format_path(path) or "the scenario"
    if isinstance(value, list):
        return f"{name} has {len(value)} entr{'y' if len(value) == 1 else 'ies'}, indices 0 to {len(value) - 1}"
    return f"{name} is not a list"
