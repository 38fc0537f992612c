"""Scenario errors: one message naming the file, the key path and what was expected."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Union

from ..errors import FormationError, SimulationSizeError

#: Key paths are tuples of mapping keys (str) and list indices (int).
KeyPath = tuple[Union[str, int], ...]

#: A gain as written: a scalar, one value per axis, or a matrix (list of rows).
GainValue = Union[float, tuple[float, ...], tuple[tuple[float, ...], ...]]


def format_path(path: Sequence[str | int]) -> str:
    """``("edges", 3, "gain")`` → ``"edges[3].gain"``."""
    text = ""
    for part in path:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += f".{part}" if text else str(part)
    return text


class ScenarioError(FormationError):
    """A scenario file is unreadable, malformed or describes something the core rejects.

    Attributes:
        file: the scenario file (or ``"<string>"``).
        path: the key path of the offending item, e.g. ``"edges[3].gain"`` (may be empty).
        line: 1-based line of that item in the file, when known.
        detail: what was expected.
    """

    def __init__(self, file: str, path: str, detail: str, line: int | None = None) -> None:
        self.file = file
        self.path = path
        self.detail = detail
        self.line = line
        where = f"{file}: {path}: " if path else f"{file}: "
        suffix = f" (line {line})" if line is not None else ""
        super().__init__(f"{where}{detail}{suffix}")




class ScenarioSizeError(ScenarioError, SimulationSizeError):
    """A scenario whose run cannot be held (:mod:`.sizes`): the message names the key at fault, as any scenario error."""
