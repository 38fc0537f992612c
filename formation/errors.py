"""Exceptions of the toolkit: one base class, one subclass per kind of mistake.

Every message names the offending item and, where there is a finite set of
valid choices, lists them, so that a user can fix the input without reading
the source.
"""

from __future__ import annotations

from collections.abc import Iterable


class FormationError(Exception):
    """Base class of every error raised by :mod:`formation` for bad input.

    Attributes:
        edge_index: for an error about one edge of a :class:`~formation.graph.FormationGraph`,
            that edge's index in the list it was given (``None`` otherwise), so that callers
            such as the scenario loader can point at the item (``edges[2]``) without reading
            the message.

    Examples:
        Every error of the toolkit for bad input is one, so one ``except`` catches them:

        >>> from formation import FormationError
        >>> from formation.paper import section6_graph
        >>> try:
        ...     section6_graph(edge_gain=-20.0)
        ... except FormationError as error:
        ...     print(type(error).__name__, "on edge", error.edge_index)
        GainError on edge 0
    """

    edge_index: int | None = None


class RobotModelError(FormationError):
    """A URDF cannot be loaded or describes a robot the toolkit cannot use."""


class LockedJointError(RobotModelError):
    """A joint to lock is unknown or cannot be locked."""


class ConfigurationError(FormationError):
    """A configuration that does not fit its robot: a root pose a planar root cannot take, a root
    rotation that is not a unit quaternion (or (cos θ, sin θ)), a root where none is."""


class UnknownFrameError(FormationError):
    """A frame name that the robot's model does not have."""


class UnknownRobotError(FormationError):
    """A robot name that is not part of the formation."""


class DuplicateEdgeError(FormationError):
    """Two edges join the same pair of robots (or an edge joins a robot to itself)."""


class DisconnectedGraphError(FormationError):
    """Some robots cannot be reached from the leader through the edges."""


class NotATreeError(FormationError):
    """A controller that needs a tree (reference propagation) was given a graph with a cycle."""


class ConstraintDimensionError(FormationError):
    """A constraint does not fit the robots it joins (joint counts, frame sizes, axes)."""


class GainError(FormationError):
    """A gain is not of the expected shape, or is not symmetric positive definite."""


class LeaderReferenceError(FormationError):
    """A leader reference is malformed (wrong length, non-increasing waypoint times, ...)."""


class SimulationSettingsError(FormationError):
    """Non-positive durations or periods, an unknown integrator, ..."""


class SimulationSizeError(FormationError):
    """A run's sizes cannot be held: samples, delays or record strides past the loop's integer types,
    or memory past the limit. Raised before anything is allocated; ``formation-run`` exits with 2."""


class SingularityWarning(UserWarning):
    """A follower's constraint Jacobian is near a singularity (torques rely on pinv damping)."""


def list_choices(choices: Iterable[object]) -> str:
    """Format valid choices for an error message: ``'a', 'b', 'c'``.

    Examples:
        >>> from formation.errors import list_choices
        >>> print(f"unknown integrator 'rk5'; valid: {list_choices(['rk4', 'euler'])}")
        unknown integrator 'rk5'; valid: 'rk4', 'euler'
    """
    return ", ".join(repr(c) for c in choices)


def one_line(error: BaseException, limit: int = 300) -> str:
    """An exception's message on one line, at most ``limit`` characters (some messages repeat whole arrays)."""
    text = " ".join(str(error).split()) or "(no message)"
    return text if len(text) <= limit else text[: limit - 3] + "..."


class FastPathUnsupportedError(FormationError):
    """The formation or controller is outside what the fast path computes exactly.

    Use :func:`formation.simulation.simulate` (the per-robot reference path) instead.
    """


class ImperfectionError(FormationError):
    """A network, sensing or model-error setting is out of range or names something unknown."""
