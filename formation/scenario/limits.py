"""How big a scenario (or study) file may be, so that a hostile or broken file fails fast.

A YAML file of ten lines can expand to 10⁹ values through nested aliases
("billion laughs"), nest deep enough to exhaust the interpreter's stack, or
hold a number of a million digits. The loader (:mod:`formation.scenario.source`)
and the expression evaluator (:mod:`formation.scenario.expressions`) check
these limits *before* doing the work they bound, and a file that breaks one is
rejected with a :class:`~formation.scenario.errors.ScenarioError` naming the
limit (exit status 2 from ``formation-run``), in well under a second and a few
megabytes above the interpreter's own footprint.

Every limit is far above what a real scenario needs: the shipped scenarios are
2-4 kB with 165-235 values, 6 levels of nesting, at most 5 aliases, strings
under 100 characters and expressions such as ``pi/4`` under 10 characters. The limits are
documented in ``docs/scenarios.md`` (section *Limits*); change them here only.
"""

from __future__ import annotations

#: Bytes a scenario file may hold (1 MiB, 300 times the largest shipped one).
#: Checked from the file's size before reading it, and by reading at most one
#: byte more, so that ``/dev/zero`` or a pipe cannot fill the memory either.
MAX_FILE_BYTES = 1 << 20

#: Levels of nesting (mappings, lists and the scalars in them), counted after
#: alias expansion. Real scenarios use up to 7 (the number at
#: ``robots[0].model_error.payload.com[0]`` is on the 7th; at ``edges[0].gain[0][0]`` on the 6th). Checked while composing, before the parser recurses further, so that deep nesting
#: never reaches Python's recursion limit.
MAX_DEPTH = 64

#: Values (mapping keys, list items and scalars, containers included) of the
#: document with every alias expanded, i.e. what loading it would build. A
#: scenario of 100 robots with 1000 waypoints of 7 joints stays under 12 000;
#: at this limit loading costs about 0.3 s of CPU and 30 MB.
#: Each node's expanded size is computed bottom-up while composing (aliases
#: point back to complete nodes), so an alias bomb is rejected at the first
#: node that exceeds the limit, before anything is expanded. The same budget
#: bounds the entries that YAML merge keys (``<<: *anchor``) copy.
MAX_VALUES = 50_000

#: Alias references (``*name``) in one file. A 100-robot team whose entries
#: each merge two anchors uses 200.
MAX_ALIASES = 1_000

#: Characters of one string (a name, a path, a description, a key).
MAX_STRING_LENGTH = 10_000

#: Characters of one YAML number (an int or float scalar). Python's parsing
#: of long digit strings is quadratic and refuses more than 4300 digits, and a
#: float has 17 significant digits: 100 characters holds any honest number.
MAX_NUMBER_LENGTH = 100

#: Characters of one arithmetic expression such as ``2*pi*0.5``. Python's
#: parser recurses once per operator, so a long ``1+1+...`` exhausts the stack.
MAX_EXPRESSION_LENGTH = 200

#: Largest ``|exponent|`` of ``**`` in an expression (``10**10**10`` is refused).
MAX_POWER_EXPONENT = 64.0

#: Largest ``|base|`` of ``**`` in an expression.
MAX_POWER_BASE = 1e6

#: Error messages quote at most this many characters of an offending value.
QUOTE_LENGTH = 60


def limit_name(name: str) -> str:
    """``"MAX_DEPTH"`` → ``"formation.scenario.limits.MAX_DEPTH"``, for messages that name a limit."""
    return f"{__name__}.{name}"


def quote(text: str) -> str:
    """``repr(text)``, shortened to :data:`QUOTE_LENGTH` characters for an error message."""
    if len(text) <= QUOTE_LENGTH:
        return repr(text)
    return f"{text[:QUOTE_LENGTH]!r}... ({len(text)} characters)"
