"""The agents' exceptions: every one is bad input or a failed start (``formation-agents`` exits 2)."""

from __future__ import annotations

from ..errors import FormationError


class AgentError(FormationError):
    """Base class of the agents' errors: one line that names the problem."""


class WireFormatError(AgentError):
    """A message that is not of this wire format or of another version of it."""


class ScenarioMismatchError(AgentError):
    """A message from an agent that runs another scenario (its hash differs)."""


class TransportError(AgentError):
    """The transport cannot listen or connect where it was told (a port in use, a bad endpoint)."""


class InsecureListenError(TransportError):
    """Listening off loopback without TLS with mutual authentication (and without ``--insecure``)."""


class StartupError(AgentError):
    """An agent, a neighbour or the launcher did not come up in time, or an agent failed while starting."""
