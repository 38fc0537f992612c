"""Command-line argument types: ``type=`` functions for argparse whose one error says what was expected.

>>> positive_seconds = lambda text: checked_number(text, float, lambda value: value > 0, "seconds > 0")
>>> positive_seconds("2.5")
2.5
>>> positive_seconds("-1")
Traceback (most recent call last):
    ...
argparse.ArgumentTypeError: expected seconds > 0, got '-1'
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TypeVar

Number = TypeVar("Number", int, float)


def checked_number(text: str, parse: Callable[[str], Number], accept: Callable[[Number], bool], expected: str) -> Number:
    """``parse(text)`` if it parses and ``accept`` takes it, else ``ArgumentTypeError("expected {expected}, got {text!r}")``.

    Args:
        text: the argument as typed.
        parse: ``float`` or ``int``.
        accept: the range, e.g. ``lambda value: value > 0`` (a NaN fails every comparison, so it is refused).
        expected: what the message says was expected, e.g. ``"seconds > 0"``.
    """
    try:
        value = parse(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
    if not accept(value):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return value
