"""The command-line number types: each takes its range and refuses the rest with one message saying what was expected."""

from __future__ import annotations

import argparse
import math

import pytest

from formation.agents.cli import _seconds
from formation.arguments import checked_number
from formation.study.cli import _positive_int
from formation.viz import playback_speed


@pytest.mark.parametrize(("parse", "text", "value"), [
    (_seconds, "2.5", 2.5), (_seconds, "inf", math.inf),
    (_positive_int, "1", 1), (_positive_int, "12", 12),
    (playback_speed, "0.5", 0.5), (playback_speed, "max", math.inf), (playback_speed, " Fastest ", math.inf),
])
def test_a_value_in_range_is_taken(parse, text, value):
    assert parse(text) == value and type(parse(text)) is type(value)


@pytest.mark.parametrize(("parse", "text", "message"), [
    (_seconds, "0", "expected seconds > 0, got '0'"),
    (_seconds, "nan", "expected seconds > 0, got 'nan'"),
    (_seconds, "soon", "expected seconds > 0, got 'soon'"),
    (_positive_int, "0", "expected a positive integer, got '0'"),
    (_positive_int, "1.5", "expected a positive integer, got '1.5'"),
    (playback_speed, "-1", "expected a positive number or 'max', got '-1'"),
    (playback_speed, "fast", "expected a positive number or 'max', got 'fast'"),
])
def test_a_value_out_of_range_or_not_a_number_is_refused_saying_what_was_expected(parse, text, message):
    with pytest.raises(argparse.ArgumentTypeError) as error:
        parse(text)
    assert str(error.value) == message


def test_the_range_is_the_callers():
    assert checked_number("0", float, lambda value: value >= 0, "seconds >= 0") == 0.0
    with pytest.raises(argparse.ArgumentTypeError, match=r"^expected seconds >= 0, got '-0.1'$"):
        checked_number("-0.1", float, lambda value: value >= 0, "seconds >= 0")
