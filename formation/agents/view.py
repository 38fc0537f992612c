"""One robot's local view, built once and refilled at every sample.

:func:`formation.control.base.local_view` builds a view from scratch: its
links, their gains, their neighbours' states. An agent's view changes from one
sample to the next only in its own state, its neighbours' states, its parent's
message and the time, so :class:`ViewWiring` makes its links once, each with a
neighbour state of its own whose arrays the messages used are copied into, and
at every sample makes the :class:`~formation.control.base.LocalView` around
them: the same view, link for link and value for value, as ``local_view``
makes from the same states (``tests/test_agents.py`` checks the torques equal).
A lost neighbour's link is dropped (:meth:`ViewWiring.drop`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..control.base import LocalView, NeighbourLink, ReferenceMessage, RobotState
from .inbox import Channel
from .wire import Message


class ViewWiring:
    """Robot ``name``'s links and buffers, for the incoming ``channels`` (:func:`~formation.agents.agent.incoming_channels`).

    Args:
        built: the scenario, built.
        name: the robot.
        channels: its incoming channels: its neighbours' states in the graph's incidence
            order, then (tracking) its parent's messages.

    Attributes:
        parent: the parent's name (tracking, a follower), else ``None``.
        holding: True once the parent is lost (:meth:`drop`): the law is not called then.
    """

    def __init__(self, built, name: str, channels: Sequence[Channel]) -> None:
        graph, controller = built.graph, built.controller
        self.name = name
        self.robot = graph.robots[name]
        self.reference = controller.reference if name == graph.leader else None
        self.parent = graph.parent(name) if controller.propagates_reference and name != graph.leader else None
        incidences = {inc.edge: inc for inc in graph.incident(name)}
        self._states: list[tuple[int, NeighbourLink]] = []  # (channel index, its link)
        self._message: tuple[int, ReferenceMessage] | None = None
        for c, channel in enumerate(channels):
            if channel.kind == "state":
                inc = incidences[channel.edge]
                other = graph.robots[inc.other]
                link = NeighbourLink(
                    neighbour=inc.other, robot=other, state=RobotState(np.zeros(other.nq), np.zeros(other.n)),
                    constraint=graph.edges[inc.edge].constraint, gain=graph.edge_gain(inc.edge), side=inc.side,
                )
                self._states.append((c, link))
            else:  # the parent's q̇_p, q̈_p: of its size
                n = graph.robots[channel.sender].n
                self._message = (c, ReferenceMessage(np.zeros(n), np.zeros(n)))
        self.holding = False
        self.drop(())

    def drop(self, lost) -> None:
        """Drop the links of the ``lost`` neighbours (the parent among them: :attr:`holding`)."""
        self._used = [(c, link) for c, link in self._states if link.neighbour not in lost]
        self.links = tuple(link for _, link in self._used)
        self.holding = self.parent is not None and self.parent in lost
        self.parent_link = None if self.holding else next((link for link in self.links if link.neighbour == self.parent), None)

    def view(self, t: float, measured: RobotState, used: Sequence[Message | None]) -> LocalView:
        """The view at time ``t`` (s): ``measured``, its own state; ``used[c]``, the message channel ``c`` gives."""
        for c, link in self._used:
            got = used[c]
            np.copyto(link.state.q, got.q)
            np.copyto(link.state.v, got.v)
        message = None
        if self._message is not None and not self.holding:
            c, message = self._message
            got = used[c]
            np.copyto(message.propagated_velocity, got.q)
            np.copyto(message.propagated_acceleration, got.v)
        return LocalView(
            time=t, name=self.name, robot=self.robot, state=measured, links=self.links, parent=self.parent_link,
            message=message, reference=self.reference.sample(t) if self.reference is not None else None,
        )
