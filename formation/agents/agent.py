"""One robot's agent: its plant, its law, its local view wired to a transport.

An :class:`Agent` runs, for its robot only, the sample loop of
:func:`formation.simulation.simulate`: measure (the sensors), publish the
measured state, take its neighbours' states and its parent's message (the
:mod:`~formation.agents.clock` decides which), fill its *local view*
(:class:`~formation.agents.view.ViewWiring`, the view of
:func:`formation.control.base.local_view` built once), call the law's ``control(view)``,
publish its reference message to its children, saturate, record, integrate
its own plant. The law functions and the robot are the in-process ones; the
robots are coupled only through their messages.

It subscribes to its neighbours' state and status keys and, under tracking,
to its parent's reference key, and to the launcher's status: nothing else
reaches it (:attr:`Agent.subscribed`). Every ``heartbeat`` s it publishes its
status (phase, sample, who it has heard): the heartbeat, sent from its loop.
The transport's threads only queue what arrives (:mod:`.transport`); the
agent's one thread decodes it, and waits on the transport, not in sleeps.

Faults (docs/agents.md): a neighbour silent for ``timeout`` s (no heartbeat,
no message), or whose newest state is older than that in real time, is
*lost*. The agent drops its edge; a follower whose parent is lost holds:
``u = G(q) − B q̇`` (gravity compensated, damped to rest) and sends its
children a reference at rest (``q̇_p = q̈_p = 0``), which they go on tracking.
Everyone else goes on to the end of the run, which then ends with exit 1.
"""

from __future__ import annotations

import ctypes
import gc
import os
import signal
import socket
import time
from collections.abc import Callable, Sequence

import numpy as np

from ..control.base import ReferenceMessage, RobotState
from ..errors import UnknownRobotError, list_choices
from ..signals import held
from .clock import Clock
from .core import bounded_joints, divergence, integrate_plant, plant_of, saturate, sensor_noise, torque_is_finite
from .errors import StartupError
from .inbox import Channel, Inbox
from .records import RecordLayout
from .scheduling import current_policy
from .transport import Transport
from .view import ViewWiring
from .wire import Wire, launcher_key, robot_key, scenario_hash

DEFAULT_PREFIX = "formation"
HEARTBEAT = 0.05  #: s between two status messages
TIMEOUT = 1.0  #: s of silence after which a neighbour is lost
FLUSH = 0.1  #: s between two batches of records (bulk: the launcher takes them in at its own pace)
STARTUP_TIMEOUT = 60.0  #: s for every agent to come up and link
END_TIMEOUT = 10.0  #: s for the agents to send their last records and exit once the run ends


def effective_world(built):
    """The run's imperfections that change it (``None`` in the paper's ideal world)."""
    return built.imperfections.effective(built.controller) if built.imperfections is not None else None


def incoming_channels(built, name: str) -> list[Channel]:
    """Robot ``name``'s incoming channels: each neighbour's states (incidence order), then its parent's messages.

    Delays and losses are the scenario's ``network:`` (as the in-process world draws them);
    without one, states are used at once and a parent's message after the controller's own
    ``message_delay`` (0 instant, 1 delayed propagation).
    """
    graph, controller = built.graph, built.controller
    world = effective_world(built)
    network = world.network if world is not None else None
    draws = network.draw(built.settings.samples + 1) if network is not None else None
    channels = []
    for inc in graph.incident(name):
        link = network.links[inc.edge] if network is not None else None
        channels.append(
            Channel(
                "state", inc.other, inc.edge,
                delay=link.state_delay if link is not None else 0,
                lost=draws.state_lost[:, inc.edge, inc.side] if link is not None and link.loss > 0 else None,
            )
        )
    if controller.propagates_reference and name != graph.leader:
        inc = graph.parent_incidence(name)
        link = network.links[inc.edge] if network is not None else None
        channels.append(
            Channel(
                "reference", graph.parent(name), inc.edge,
                delay=link.message_delay if link is not None else controller.message_delay,
                lost=draws.message_lost[:, inc.edge] if link is not None and link.loss > 0 else None,
            )
        )
    return channels


def die_with_parent() -> None:
    """Die (SIGTERM) when the parent process does (Linux), so that a killed launcher leaves no agent running."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def record_layout(built, name: str) -> RecordLayout:
    """Robot ``name``'s record columns: its sizes (from its initial state) and its incoming channels."""
    initial = built.initial[name]
    return RecordLayout(len(initial.q), len(initial.v), tuple(c.label for c in incoming_channels(built, name)))


class _Stop(Exception):
    """The launcher (or a signal) asked this agent to stop."""


class _Lost(Exception):
    def __init__(self, neighbour: str, silence: float) -> None:
        super().__init__(neighbour)
        self.neighbour, self.silence = neighbour, silence


class Agent:
    """One robot of a built scenario, run by itself over a transport.

    Args:
        built: the scenario, built (every agent builds the whole team: it needs its
            neighbours' models for their Jacobians, and the hash of the whole scenario).
        name: the robot.
        transport: opened by :meth:`open`.
        prefix: the keys' prefix.
        timeout: s of silence after which a neighbour (or the launcher) is lost.
        heartbeat: s between status messages.

    Raises:
        UnknownRobotError: ``name`` is not a robot of the scenario (the message lists them).
    """

    def __init__(
        self, built, name: str, transport: Transport, *, prefix: str = DEFAULT_PREFIX,
        timeout: float = TIMEOUT, heartbeat: float = HEARTBEAT,
    ) -> None:
        graph = built.graph
        if name not in graph.robots:
            raise UnknownRobotError(f"unknown robot {name!r}; robots: {list_choices(graph.robot_names)}")
        self.built, self.name, self.transport = built, name, transport
        self.prefix, self.timeout, self.heartbeat = prefix, float(timeout), float(heartbeat)
        self.graph, self.controller, self.settings = graph, built.controller, built.settings
        self.robot = graph.robots[name]
        self.wire = Wire(scenario_hash(built.scenario), graph.robot_names)
        self.index = self.wire.sender_index(name)
        self.inbox = Inbox(self.wire, transport, idle=self.maybe_beat)
        self.neighbours = graph.neighbours(name)
        tracking = self.controller.propagates_reference
        self.parent = graph.parent(name) if tracking else None
        self.children = graph.children(name) if tracking else ()
        self.channels = incoming_channels(built, name)
        self.wiring = ViewWiring(built, name, self.channels)
        self.layout = record_layout(built, name)
        self.lost: dict[str, dict] = {}
        self.endpoints: list[str] = []
        self._values: dict = {"phase": "starting", "host": socket.gethostname(), "pid": os.getpid()}
        self._sample = -1
        self._signal: int | None = None
        self._publish_status: Callable[[bytes], None] | None = None
        self._last_beat = -float("inf")

    # -- links -------------------------------------------------------------------------

    def open(self, listen: Sequence[str], connect: Sequence[str]) -> list[str]:
        """Open the transport (listen, connect); the endpoints it listens on."""
        self.endpoints = self.transport.open(listen, connect)
        self.update(endpoints=self.endpoints)
        return self.endpoints

    def subscribe(self) -> None:
        """Subscribe to the neighbours' states and statuses, the parent's messages and the launcher's status."""
        for neighbour in self.neighbours:
            self.transport.subscribe(robot_key(self.prefix, neighbour, "state"))
            self.transport.subscribe(robot_key(self.prefix, neighbour, "status"))
        if self.parent is not None:
            self.transport.subscribe(robot_key(self.prefix, self.parent, "reference"))
        self.transport.subscribe(launcher_key(self.prefix))

    @property
    def subscribed(self) -> tuple[str, ...]:
        return self.transport.subscriptions

    def start_heartbeat(self) -> None:
        """Publish this agent's status now, then every ``heartbeat`` s (:meth:`maybe_beat`, called by its loop)."""
        self._publish_status = self.transport.publisher(robot_key(self.prefix, self.name, "status"), reliable=False)
        self.beat()

    def maybe_beat(self) -> None:
        """The heartbeat, if one is due: the loop calls it every sample and while it waits (no thread of its own)."""
        if time.monotonic() - self._last_beat >= self.heartbeat:
            self.beat()

    def beat(self) -> None:
        if self._publish_status is None:
            return
        self._last_beat = time.monotonic()
        values = dict(self._values, sample=self._sample, heard=sorted(n for n in self.inbox.heard if n != "launcher"))
        self._publish_status(self.wire.status(self.index, self._sample, values))

    def update(self, now: bool = True, **values) -> None:
        """Change this agent's status (sent with the next heartbeat, and at once if ``now``)."""
        self._values.update(values)
        if now:
            self.beat()

    # -- start ---------------------------------------------------------------------------

    def wait_until_linked(self, timeout: float) -> None:
        """Until every neighbour is heard and hears this agent, and the launcher is heard.

        Raises:
            StartupError: not within ``timeout`` s (the message names who is missing).
        """
        deadline = time.monotonic() + timeout

        def linked():
            missing = self._unlinked()
            return True if not missing else None

        def check() -> None:
            if time.monotonic() > deadline:
                missing = self._unlinked()
                raise StartupError(
                    f"robot {self.name!r}: no link with {list_choices(missing)} within {timeout:g} s "
                    "(is each one started, and does one of each pair --connect to the other's --listen?)"
                )

        self.inbox.wait(linked, check)
        # What the start made (the scenario, the models, the imports) lives to the end: frozen,
        # the collector never looks at it again during the run (a full collection of it takes
        # milliseconds, a deadline's worth). Done before the run's start time is known.
        gc.collect()
        gc.freeze()
        self.update(phase="ready")

    def _unlinked(self) -> list[str]:
        status = self.inbox.status
        missing = [n for n in self.neighbours if self.name not in (status.get(n) or {}).get("heard", ())]
        if "launcher" not in self.inbox.heard:
            missing.append("launcher")
        return missing

    def wait_for_start(self, timeout: float) -> tuple[str, int | None]:
        """Until the launcher says the run starts: ``(clock, start_at_ns)``.

        Raises:
            StartupError: not within ``timeout`` s, or the launcher ended the run first.
        """
        deadline = time.monotonic() + timeout

        def started():
            status = self.inbox.status.get("launcher") or {}
            return status if status.get("phase") in ("running", "end") else None

        def check() -> None:
            if time.monotonic() > deadline:
                raise StartupError(f"robot {self.name!r}: the launcher did not start the run within {timeout:g} s")

        status = self.inbox.wait(started, check)
        if status["phase"] == "end":
            raise StartupError(f"robot {self.name!r}: the launcher ended the run before it started")
        return status["clock"], status.get("start_at_ns")

    # -- the run ------------------------------------------------------------------------

    def run(self, clock: Clock, start_at_ns: int | None = None) -> dict:
        """The sample loop; its outcome (also this agent's final status).

        A stop signal (:func:`formation.signals.stop_on_signals`, a ``KeyboardInterrupt``) ends
        it where it comes; the records so far are sent, with signals held meanwhile.
        """
        built, graph, settings = self.built, self.graph, self.settings
        name, robot, wire, index, channels = self.name, self.robot, self.wire, self.index, self.channels
        reliable = clock.reliable
        realtime = clock.name == "realtime"
        self.inbox.keep_all = reliable  # lockstep asks for given samples; real time for the newest only
        publish_state = self.transport.publisher(robot_key(self.prefix, name, "state"), reliable=reliable)
        publish_reference = (
            self.transport.publisher(robot_key(self.prefix, name, "reference"), reliable=reliable) if self.children else None
        )
        publish_records = self.transport.publisher(robot_key(self.prefix, name, "records"), reliable=True)
        world = effective_world(built)
        sensing = world.sensing if world is not None else None
        noise = sensor_noise(world, graph, settings.samples, name)
        plant, friction = plant_of(world, name, robot)
        limit, bounded = robot.effort_limit, bounded_joints(robot)
        saturating = settings.saturate_torques
        samples, dt, every = settings.samples, settings.control_period, settings.record_every
        rows = np.full((samples // every + 1, self.layout.width), np.nan)
        busy_column, missed_column = self._timing(1), self._timing(2)
        no_ages = [np.nan] * (2 * len(channels))
        recorded = flushed = 0
        last_flush = time.monotonic()
        state = built.initial[name]
        status, reason, stop_sample = "completed", "", None
        stopped_by = None
        pump, maybe_beat = self.inbox.pump, self.maybe_beat

        def flush(force: bool = False) -> None:
            nonlocal flushed, last_flush
            if recorded > flushed and (force or time.monotonic() - last_flush >= FLUSH):
                with held():  # a batch sent is a batch counted
                    publish_records(wire.records(index, flushed * every, rows[flushed:recorded]))
                    flushed, last_flush = recorded, time.monotonic()
                self.update(now=False, recorded=recorded)

        self.update(phase="running", clock=clock.name, scheduling=current_policy())
        cpu_start, wall_start = time.process_time(), time.monotonic()
        self._started = wall_start
        clock.start(start_at_ns)
        torque = None
        try:
            for k in range(samples + 1):
                self._sample = k
                pump()
                maybe_beat()
                try:
                    self._check_stop(k)
                except _Stop:
                    stopped_by = self._stop_reason()
                    break
                lateness, skip = clock.begin(k)
                skip = skip and torque is not None
                pump()
                began = time.monotonic()
                t = k * dt
                measured = state if noise is None else RobotState(*sensing.measure(name, state.q, state.v, noise, k))
                if skip:  # its period is over: the torque stays the last one (zero-order hold), the plant goes on
                    ages = no_ages
                else:
                    publish_state(wire.state(index, k, measured.q, measured.v))
                    if realtime:
                        self._notice_silent(k)
                    try:
                        used = self._take(clock, k)
                    except _Stop:
                        stopped_by = self._stop_reason()
                        break
                    torque, message = self._law(t, measured, used)
                    if publish_reference is not None:
                        publish_reference(
                            wire.reference(index, k, message.propagated_velocity, message.propagated_acceleration)
                        )
                    if saturating:
                        torque = saturate(torque, limit)
                    if not torque_is_finite(torque):
                        status, reason, stop_sample = "diverged", f"non-finite torque of robot {name!r} at t = {t:.6g} s", k
                        break
                    ages = self._ages(k, used)
                row = None
                if k % every == 0:
                    row = recorded
                    rows[row] = self.layout.row(state, torque, measured, (lateness, np.nan, float(skip), float(skip)), ages)
                    recorded += 1
                if k < samples:
                    state = integrate_plant(plant, state, torque, settings, friction)
                busy, missed = clock.finish(k, began)
                if row is not None:
                    rows[row, busy_column], rows[row, missed_column] = busy, float(missed or skip)
                if k == samples:
                    break
                problem = divergence(name, state, settings.state_limit, bounded)
                if problem:
                    status, reason, stop_sample = "diverged", f"{problem} at t = {t + dt:.6g} s", k + 1
                    break
                flush()
        except KeyboardInterrupt as interrupt:  # a stop signal: the records so far are kept
            self._signal = getattr(interrupt, "signum", signal.SIGINT)
            stopped_by = self._stop_reason()
        with held():  # the last records and the outcome go out whole
            flush(force=True)
            if stopped_by is not None:
                status, reason = stopped_by
            misses = int(np.nansum(rows[:recorded, missed_column]))
            outcome = {
                "phase": "done", "status": status, "reason": reason, "stop_sample": stop_sample,
                "recorded": recorded, "cpu_s": time.process_time() - cpu_start, "wall_s": time.monotonic() - wall_start,
                "deadline_misses": misses, "lost": self.lost,
            }
            self.update(**outcome)
        return outcome

    def _law(self, t: float, measured: RobotState, used: list) -> tuple[np.ndarray, ReferenceMessage | None]:
        """The law's torque and message from the local view (or, with the parent lost, the hold)."""
        wiring = self.wiring
        if wiring.holding:  # gravity compensated, damped to rest; the children are sent a reference at rest
            rest = np.zeros_like(measured.v)
            damping = self.controller.damping_torque(self.name, measured.q, measured.v)  # B_i + γ_i H_i(q)
            return self.robot.gravity_torque(measured.q) - damping, ReferenceMessage(rest, rest)
        output = self.controller.control(wiring.view(t, measured, used))
        return output.torque, output.message

    def _ages(self, k: int, used: list) -> list[float]:
        """Each channel's message age at sample k: samples and µs since it was sent."""
        now_ns = time.time_ns()
        ages = []
        for got in used:
            ages += [k - got.sample, (now_ns - got.sent_ns) / 1e3] if got is not None else [np.nan, np.nan]
        return ages

    def _timing(self, k: int) -> int:
        return 2 * self.layout.nq + 3 * self.layout.nv + k

    def _take(self, clock: Clock, k: int) -> list:
        """The message each channel gives at sample k, in channel order (a lost neighbour's: ``None``)."""
        used = []
        for channel in self.channels:
            got = None
            if channel.sender not in self.lost:
                try:
                    got = clock.take(channel, k, self.inbox, self._waiting_check(k, channel.sender))
                except _Lost as lost:
                    self._mark_lost(lost.neighbour, k, lost.silence)
            used.append(got)
        return used

    def _waiting_check(self, k: int, sender: str):
        since = time.monotonic()

        def check() -> None:
            self._check_stop(k)
            silence = self.inbox.silence(sender, since)
            if silence > self.timeout:
                raise _Lost(sender, silence)

        return check

    def _notice_silent(self, k: int) -> None:
        """Real time: a neighbour silent, or whose newest state is older than ``timeout``, is lost."""
        limit = self.timeout / self.settings.control_period  # samples (the senders' clocks may differ from ours)
        for neighbour in self.neighbours:
            if neighbour in self.lost:
                continue
            silence = self.inbox.silence(neighbour, self._started)
            newest = self.inbox.newest("state", neighbour)
            if silence > self.timeout or (newest is not None and k - newest.sample > limit):
                self._mark_lost(neighbour, k, silence)

    def _mark_lost(self, neighbour: str, k: int, silence: float) -> None:
        self.lost[neighbour] = {"sample": k, "silence_s": float(silence)}
        self.wiring.drop(self.lost)
        self.update(lost=self.lost)

    _launcher_lost = False
    _started = 0.0

    @property
    def launcher_timeout(self) -> float:
        """s of silence after which the launcher is gone (longer than a neighbour's: it gathers every record)."""
        return max(5.0 * self.timeout, 5.0)

    def _check_stop(self, k: int) -> None:
        if self.inbox.silence("launcher", self._started) > self.launcher_timeout:
            self._launcher_lost = True
            raise _Stop()
        launcher = self.inbox.status.get("launcher") or {}
        stop = launcher.get("stop_sample")
        if stop is not None and (stop < 0 or k >= stop):
            raise _Stop()
        if launcher.get("phase") == "end":
            raise _Stop()

    def _stop_reason(self) -> tuple[str, str]:
        if self._signal is not None:
            return "interrupted", f"interrupted ({signal.Signals(self._signal).name})"
        if self._launcher_lost:
            return "interrupted", f"the launcher went silent for more than {self.launcher_timeout:g} s"
        launcher = self.inbox.status.get("launcher") or {}
        return launcher.get("stop_status", "interrupted"), launcher.get("stop_reason", "stopped by the launcher")

    # -- end -----------------------------------------------------------------------------

    def wait_for_end(self, timeout: float) -> None:
        """Keep the heartbeat until the launcher ends the run (or goes silent, or ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        since = time.monotonic()

        def ended():
            status = self.inbox.status.get("launcher") or {}
            return True if status.get("phase") == "end" else None

        def check() -> None:
            silent = self.inbox.silence("launcher", since) > self.launcher_timeout
            if time.monotonic() > deadline or silent:
                raise _Stop()

        try:
            self.inbox.wait(ended, check)
        except _Stop:
            pass
        except KeyboardInterrupt as interrupt:  # a stop signal while the launcher gathers: the records are out
            self._signal = getattr(interrupt, "signum", signal.SIGINT)

    def close(self) -> None:
        self._publish_status = None
        self.transport.close()
