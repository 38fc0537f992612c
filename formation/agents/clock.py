"""When an agent's sample starts and which message it uses: lockstep or real time.

* :class:`Lockstep`: sample k starts when every message it needs has arrived:
  the neighbours' states and the parent's message of the samples the network
  rule names (:class:`~formation.agents.inbox.Channel`; instant propagation
  cascades down the tree within the sample). Nothing is dropped, so the run is
  the in-process one, whatever the machines' speeds.
* :class:`Realtime`: sample k starts at ``t0 + k Δt`` on the agent's own
  monotonic clock (``t0`` is the launcher's start time, converted once), and
  the law uses the newest message of each channel, whatever its age; the
  first sample waits for each first message (the seed, as eq. 46 seeds its
  buffer). A sample whose work ends after the next one's scheduled start is a
  deadline miss; a sample that would start after its own period is over is
  skipped, a miss too: its torque is the last one, held (the zero-order hold
  of a real controller that missed its deadline), and the plant is integrated
  over it all the same, so that every agent's sample k stays at ``t0 + k Δt``.

Both give each use of a message its age (samples and µs), recorded.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable

from .inbox import Channel, Inbox
from .wire import Message

CLOCKS = ("lockstep", "realtime")


class Clock(ABC):
    """An agent's schedule of samples.

    Attributes:
        name: ``"lockstep"`` or ``"realtime"``.
        reliable: whether messages must never be dropped (lockstep) or the newest wins (real time).
    """

    name: str
    reliable: bool

    def __init__(self, control_period: float) -> None:
        self.period = control_period
        self.origin = time.monotonic()  # lockstep: only for busy times

    def start(self, start_at_ns: int | None) -> None:
        """The run starts (``start_at_ns``: the launcher's start time, ns since the epoch)."""
        self.origin = time.monotonic()

    @abstractmethod
    def begin(self, k: int) -> tuple[float, bool]:
        """Wait for sample k's start: ``(lateness_us, skip)``, skip if its period is already over."""

    def finish(self, k: int, began: float) -> tuple[float, bool]:
        """``(busy_us, missed)`` of sample k, begun at monotonic ``began``."""
        now = time.monotonic()
        return (now - began) * 1e6, False

    @abstractmethod
    def take(self, channel: Channel, k: int, inbox: Inbox, check: Callable[[], None]) -> Message:
        """The message ``channel`` gives the law at sample k."""


class Lockstep(Clock):
    name = "lockstep"
    reliable = True

    def begin(self, k: int) -> tuple[float, bool]:
        return 0.0, False

    def take(self, channel: Channel, k: int, inbox: Inbox, check: Callable[[], None]) -> Message:
        sample = channel.source_sample(k)
        if sample is not None:
            channel.current = inbox.wait(lambda: inbox.get(channel.kind, channel.sender, sample), check)
            inbox.discard_before(channel.kind, channel.sender, sample)  # the rule never goes back
        return channel.current


class Realtime(Clock):
    name = "realtime"
    reliable = False

    def start(self, start_at_ns: int | None) -> None:
        now = time.monotonic()
        lead = 0.0 if start_at_ns is None else (start_at_ns - time.time_ns()) / 1e9
        self.origin = now + max(lead, 0.0)  # the wall clock once, then the monotonic one

    def scheduled(self, k: int) -> float:
        return self.origin + k * self.period

    def begin(self, k: int) -> tuple[float, bool]:
        target = self.scheduled(k)
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        now = time.monotonic()
        return max(now - target, 0.0) * 1e6, now > self.scheduled(k + 1)

    def finish(self, k: int, began: float) -> tuple[float, bool]:
        now = time.monotonic()
        return (now - began) * 1e6, now > self.scheduled(k + 1)

    def take(self, channel: Channel, k: int, inbox: Inbox, check: Callable[[], None]) -> Message:
        newest = inbox.newest(channel.kind, channel.sender)
        if newest is None:  # the seed: each channel's first message
            newest = inbox.wait(lambda: inbox.newest(channel.kind, channel.sender), check)
        if channel.current is None or newest.sample > channel.current.sample:
            channel.current = newest
            inbox.discard_before(channel.kind, channel.sender, newest.sample + 1)
        return channel.current


def make_clock(name: str, control_period: float) -> Clock:
    if name == "lockstep":
        return Lockstep(control_period)
    if name == "realtime":
        return Realtime(control_period)
    raise ValueError(f"unknown clock {name!r}; valid: {', '.join(repr(c) for c in CLOCKS)}")
