"""Study errors: the scenario's message form, ``<file>: <key path>: <what was expected> (line N)``."""

from __future__ import annotations

from ..scenario.errors import ScenarioError


class StudyError(ScenarioError):
    """A study file is unreadable, malformed, or one of its points is not a valid scenario.

    A subclass of :class:`~formation.scenario.ScenarioError`: the same
    attributes (``file``, ``path``, ``detail``, ``line``) and the same message,
    so that ``formation-study`` reports it as ``formation-run`` reports a bad
    scenario (exit 2, one line, no traceback).
    """
