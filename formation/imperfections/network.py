"""The communication network between the robots: delayed and lost messages, per edge.

Each edge ``e`` of the formation is a link that carries two kinds of message,
once per control sample ``k``:

* **reference messages** ``(q̇_lp, q̈_lp)`` from the parent to the child (tracking
  only): the child uses the message its parent sent ``message_delay`` samples
  earlier, ``m_delivered(k) = m_sent(k − d_m)``;
* **state messages**: each end sends its measured state ``(q, q̇)`` to the other,
  which uses it in its constraint terms (residual, Jacobians, rates)
  ``state_delay`` samples later, ``x_delivered(k) = x_measured(k − d_s)``.

A message is lost with probability ``loss`` (an independent draw for each
message, seeded by :attr:`Network.seed`); the receiver then keeps the last one
it received. Before any message is old enough (``k < d``) and at the first
sample, the receiver uses the first message sent (the buffer's seed, as eq. 46
does for one sample); the first sample's messages are never lost.

So eq. 46 (delayed propagation) is ``message_delay = 1``, instant propagation is
``message_delay = 0``, and the ideal network of the paper's Theorems 1-3 is
``state_delay = 0``, ``loss = 0``. Everything else is outside the proofs
(docs/imperfections.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import ImperfectionError


@dataclass(frozen=True)
class LinkSettings:
    """One edge's network.

    Attributes:
        message_delay: samples (≥ 0) between a parent sending its reference
            message and its child using it.
        state_delay: samples (≥ 0) between a robot measuring its state and its
            neighbour on this edge using it.
        loss: probability in [0, 1) that one message on this link is lost.
    """

    message_delay: int = 0
    state_delay: int = 0
    loss: float = 0.0

    def __post_init__(self) -> None:
        for name in ("message_delay", "state_delay"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ImperfectionError(f"{name} must be a whole number of samples >= 0, got {value!r}")
        if not (isinstance(self.loss, (int, float)) and 0.0 <= self.loss < 1.0):
            raise ImperfectionError(f"loss must be a probability in [0, 1), got {self.loss!r}")


@dataclass(frozen=True)
class NetworkDraws:
    """Which messages are lost, drawn once for a whole run of ``S`` samples and ``E`` edges.

    Attributes:
        message_lost: (S, E) bool: the reference message arriving at sample k on edge e is lost.
        state_lost: (S, E, 2) bool: the state message arriving at sample k at edge e's
            end ``side`` (0: robot i receives j's state, 1: robot j receives i's) is lost.
    """

    message_lost: np.ndarray
    state_lost: np.ndarray


@dataclass(frozen=True)
class Network:
    """The network of a formation: one :class:`LinkSettings` per edge (graph edge order) and a seed.

    Attributes:
        links: per edge.
        seed: seeds the loss draws (``numpy.random.default_rng(seed)``).
    """

    links: tuple[LinkSettings, ...]
    seed: int = 0

    @classmethod
    def uniform(
        cls, edges: int, *, message_delay: int = 0, state_delay: int = 0, loss: float = 0.0, seed: int = 0
    ) -> "Network":
        """The same link on every one of ``edges`` edges."""
        return cls((LinkSettings(message_delay, state_delay, loss),) * edges, seed)

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ImperfectionError(f"network seed must be a whole number >= 0, got {self.seed!r}")

    @property
    def message_delays(self) -> np.ndarray:
        """(E,) samples."""
        return np.array([link.message_delay for link in self.links], dtype=np.int64)

    @property
    def state_delays(self) -> np.ndarray:
        """(E,) samples."""
        return np.array([link.state_delay for link in self.links], dtype=np.int64)

    @property
    def losses(self) -> np.ndarray:
        """(E,) probabilities."""
        return np.array([link.loss for link in self.links], dtype=float)

    @property
    def networked_states(self) -> bool:
        """Whether some robot uses a neighbour state other than the current measured one."""
        return bool(np.any(self.state_delays > 0) or np.any(self.losses > 0))

    def ideal_for(self, message_delay: int) -> bool:
        """True if this network changes nothing for a controller whose own message delay is ``message_delay``."""
        return bool(np.all(self.message_delays == message_delay) and not self.networked_states)

    def draw(self, samples: int) -> NetworkDraws:
        """The loss draws of a run of ``samples`` samples (k = 0 .. samples − 1); none at k = 0.

        Both tables are always drawn, in this order, whatever the losses, so a seed
        gives the same draws for every setting of the other keys.
        """
        rng = np.random.default_rng(self.seed)
        E = len(self.links)
        loss = self.losses
        message_lost = rng.random((samples, E)) < loss[None, :]
        state_lost = rng.random((samples, E, 2)) < loss[None, :, None]
        message_lost[:1] = False
        state_lost[:1] = False
        return NetworkDraws(message_lost, state_lost)

    def describe(self, edge_names: Sequence[str], message_delay: int) -> dict:
        """What this network changes, for ``summary.json`` (edges listed where they differ from the first)."""
        first = self.links[0] if self.links else LinkSettings(message_delay)
        out = {
            "message_delay": first.message_delay,
            "state_delay": first.state_delay,
            "loss": first.loss,
            "seed": self.seed,
            "unit": "samples (delays), probability (loss)",
        }
        per_edge = {
            name: {"message_delay": link.message_delay, "state_delay": link.state_delay, "loss": link.loss}
            for name, link in zip(edge_names, self.links)
            if link != first
        }
        if per_edge:
            out["edges"] = per_edge
        return out


class Delivery:
    """What each robot has received, sample by sample (the per-robot reference path's network).

    Call :meth:`begin` with every robot's measured state at sample k, then
    :meth:`neighbour_states` for a robot's view, :meth:`sent` with each robot's
    message once computed (parents first) and :meth:`message` for a child's.

    Args:
        graph: the formation (edges in order, ``edge.i``, ``edge.j``).
        network: one link per edge.
        draws: :meth:`Network.draw` of the run.
    """

    def __init__(self, graph, network: Network, draws: NetworkDraws) -> None:
        if len(network.links) != len(graph.edges):
            raise ImperfectionError(
                f"the network has {len(network.links)} links for {len(graph.edges)} edges; one per edge"
            )
        self.graph = graph
        self.network = network
        self.draws = draws
        self._message_delay = network.message_delays
        self._state_delay = network.state_delays
        self._states: dict[int, Mapping] = {}  # sample -> measured states by name
        self._messages: dict[int, dict] = {}  # sample -> sent messages by name
        self._received_state: dict[tuple[int, int], object] = {}
        self._received_message: dict[int, object] = {}  # by edge (parent -> child)
        self._keep_states = int(self._state_delay.max(initial=0))
        self._keep_messages = int(self._message_delay.max(initial=0))
        self.k = -1

    def begin(self, k: int, measured: Mapping) -> None:
        """Sample k starts: every robot's measured state; the state messages of sample k are delivered."""
        self.k = k
        self._states[k] = measured
        self._states.pop(k - self._keep_states - 1, None)
        self._messages.pop(k - self._keep_messages - 1, None)
        self._messages[k] = {}
        for e, edge in enumerate(self.graph.edges):
            for side, sender in ((0, edge.j), (1, edge.i)):
                if k == 0 or not self.draws.state_lost[k, e, side]:
                    self._received_state[(e, side)] = self._states[max(k - int(self._state_delay[e]), 0)][sender]

    def neighbour_states(self, name: str) -> dict[int, object]:
        """Robot ``name``'s received neighbour state on each of its edges, by edge index."""
        return {inc.edge: self._received_state[(inc.edge, inc.side)] for inc in self.graph.incident(name)}

    def sent(self, name: str, message) -> None:
        """Robot ``name``'s message of the current sample."""
        self._messages[self.k][name] = message

    def message(self, child: str, parent: str, edge: int):
        """The reference message ``child`` uses at the current sample (its parent's, delayed, or the last received)."""
        k = self.k
        if k == 0 or not self.draws.message_lost[k, edge]:
            self._received_message[edge] = self._messages[max(k - int(self._message_delay[edge]), 0)][parent]
        return self._received_message[edge]
