"""What one agent has received: its neighbours' states, its parent's messages, everyone's status.

The agent's loop pumps the transport's queues into the inbox and asks for the
message of one sample (lockstep) or the newest one (real time). Every
message refreshes its sender's *last heard* time: a neighbour silent for longer
than the timeout is lost (docs/agents.md, "Faults").

:class:`Channel` is one incoming link of the agent's law (a neighbour's states
on one edge, or the parent's reference messages) with the network's rule of
the in-process world (:class:`formation.imperfections.Delivery`): the message
used at sample k is the one sent at ``max(k − d, 0)``, unless the draw says it
was lost, when the last one received is kept; at k = 0 nothing is lost.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .errors import AgentError
from .wire import Message, Wire


@dataclass
class Channel:
    """One incoming link of an agent's law.

    Attributes:
        kind: ``"state"`` (a neighbour's measured state) or ``"reference"`` (the parent's message).
        sender: the neighbour.
        edge: the edge's index in the graph.
        delay: samples between sending and use (the network's ``state_delay``/``message_delay``).
        lost: (S,) bool, the loss draws of this link (``None``: nothing is lost).
        current: the message in use (kept when one is lost).
    """

    kind: str
    sender: str
    edge: int
    delay: int = 0
    lost: np.ndarray | None = None
    current: Message | None = field(default=None, repr=False)

    @property
    def label(self) -> str:
        return f"{self.kind} {self.sender}"

    def source_sample(self, k: int) -> int | None:
        """The sample whose message is used at sample k; ``None``: it was lost, keep :attr:`current`."""
        if k == 0 or self.lost is None or not self.lost[k] or self.current is None:
            return max(k - self.delay, 0)
        return None


class Inbox:
    """Messages by sender and sample, statuses, and when each sender was last heard.

    Everything happens on the caller's thread: :meth:`pump` decodes what the transport
    holds into the inbox, :meth:`wait` blocks on the transport until what it waits for is there.

    Args:
        wire: decodes (and refuses another scenario's or version's messages).
        transport: where the payloads come from (``None``: only :meth:`receive` fills it).
        on_records: called as ``on_records(message)`` for a batch of records (the launcher).
        idle: called while waiting (an agent's heartbeat).
        now: the monotonic clock (s).
    """

    #: s a wait blocks at most before it calls ``check`` and ``idle`` again (a message ends it at once)
    LOOK = 5e-3

    def __init__(self, wire: Wire, transport=None, *, on_records: Callable[[Message], None] | None = None,
                 idle: Callable[[], None] = lambda: None, now: Callable[[], float] = time.monotonic) -> None:
        self.wire = wire
        self.transport = transport
        self.on_records = on_records
        self.idle = idle
        self.now = now
        self._messages: dict[tuple[str, str], dict[int, Message]] = {}
        self._newest: dict[tuple[str, str], Message] = {}
        self.status: dict[str, dict] = {}
        self.heard: dict[str, float] = {}
        self.counts: Counter = Counter()  #: messages received, by (kind, sender)
        self.error: AgentError | None = None  #: the first message refused (another scenario, another version)
        #: keep every sample's message (:meth:`get`, lockstep); False: the newest only (real time)
        self.keep_all = True

    def pump(self) -> None:
        """Take in every payload the transport holds."""
        if self.transport is not None:
            for payload in self.transport.receive():
                self.receive(payload)

    def receive(self, payload: bytes) -> None:
        try:
            message = self.wire.decode(payload)
        except AgentError as error:
            if self.error is None:
                self.error = error
            return
        self.put(message)

    def put(self, message: Message) -> None:
        key = (message.kind, message.sender)
        self.counts[key] += 1
        self.heard[message.sender] = self.now()
        if message.kind == "status":
            self.status[message.sender] = message.status
        elif message.kind == "records":
            if self.on_records is not None:
                self.on_records(message)
        else:
            if self.keep_all:
                self._messages.setdefault(key, {})[message.sample] = message
            newest = self._newest.get(key)
            if newest is None or message.sample > newest.sample:  # newest wins
                self._newest[key] = message

    def get(self, kind: str, sender: str, sample: int) -> Message | None:
        return self._messages.get((kind, sender), {}).get(sample)

    def newest(self, kind: str, sender: str) -> Message | None:
        return self._newest.get((kind, sender))

    def discard_before(self, kind: str, sender: str, sample: int) -> None:
        """Forget ``sender``'s messages of samples before ``sample`` (no longer needed)."""
        table = self._messages.get((kind, sender))
        if table:
            for old in [s for s in table if s < sample]:
                del table[old]

    def silence(self, sender: str, since: float) -> float:
        """Seconds since ``sender`` was last heard (since ``since`` if never)."""
        return self.now() - self.heard.get(sender, since)

    def wait(self, ready: Callable[[], object], check: Callable[[], None]):
        """Pump until ``ready()`` returns something not None, and return it.

        ``check()`` is called between looks and raises to abort the wait (a stop asked
        for, a neighbour lost); a refused message raises its error.
        """
        while True:
            self.pump()
            if self.error is not None:
                raise self.error
            value = ready()
            if value is not None:
                return value
            check()
            self.idle()
            if self.transport is not None:
                self.transport.wait(self.LOOK)  # until a message arrives
            else:
                time.sleep(self.LOOK)
