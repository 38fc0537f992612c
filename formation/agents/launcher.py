"""The launcher: one process per robot, started, linked, run and gathered into one output folder.

:func:`launch` is everything ``formation-agents`` does but parsing arguments
and printing. In order:

1. build the scenario (bad input stops here: nothing started) and prepare the output folder;
2. open the launcher's own Zenoh peer (listening on a free port of 127.0.0.1, or on ``listen``);
3. start one agent process per local robot (``python -m formation.agents``), each in a
   process group of its own that dies with the launcher (``PR_SET_PDEATHSIG``);
4. link them: every agent listens on a free port and connects to the launcher and to
   its neighbours that opened before it (robots in scenario order; remote agents,
   started by hand with ``formation-agent``, first), so that each pair of neighbours
   shares exactly one link; an agent is *ready* when it hears each neighbour and each
   neighbour hears it;
5. start the run (``clock``) and watch it: heartbeats, stops asked for (a divergence),
   agents lost (a process that dies, an agent that falls silent), signals;
6. end it, gather every record (a lost agent's up to its last batch) and write the
   files of ``formation-run`` (:mod:`.output`), with the transport's figures.

Nothing is left running: every agent is ended (``end``), then its process group killed.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import list_choices
from ..signals import SignalHold, held
from .agent import DEFAULT_PREFIX, END_TIMEOUT, HEARTBEAT, STARTUP_TIMEOUT, TIMEOUT, effective_world, record_layout
from .certificates import HostCertificate
from .clock import CLOCKS
from .core import run_settings
from .errors import AgentError, StartupError
from .inbox import Inbox
from .output import claim_output_dir, scene_of, write_output
from .records import Gatherer, transport_figures
from .transport import LOOPBACK_LISTEN, check_endpoints, make_transport, parse_endpoint
from .wire import Wire, launcher_key, robot_key, scenario_hash

START_LEAD = 0.25  #: s between the start message and a real-time run's first sample


@dataclass
class LaunchOptions:
    """How :func:`launch` runs a scenario.

    Attributes:
        clock: ``"lockstep"`` or ``"realtime"``.
        transport: ``"zenoh"`` (``"zmq"``: the benchmark's comparison, loopback only).
        listen: where the launcher listens (``None``: a free port of 127.0.0.1); off loopback,
            its local agents listen on the same address, and remote agents connect to it.
        remote: robots whose agents are started elsewhere (``formation-agent``), not here.
        tls: this host's certificates (TLS with mutual authentication on every link).
        insecure: allow plain TCP off loopback.
        timeout: s of silence after which an agent is lost.
        startup_timeout: s for every agent to come up, link and be ready.
        prefix: the keys' prefix.
        tls_folder, tls_host: where ``tls`` came from (passed on to the local agents).
        realtime_priority: run the local agents under SCHED_FIFO at this priority
            (:mod:`.scheduling`); ``None``: the ordinary policy.
    """

    clock: str = "lockstep"
    transport: str = "zenoh"
    listen: str | None = None
    remote: tuple[str, ...] = ()
    tls: HostCertificate | None = None
    tls_folder: str | None = None
    tls_host: str | None = None
    insecure: bool = False
    timeout: float = TIMEOUT
    startup_timeout: float = STARTUP_TIMEOUT
    prefix: str = DEFAULT_PREFIX
    realtime_priority: int | None = None


@dataclass
class LaunchOutcome:
    """What :func:`launch` produced: the result, the summary, the files and the exit code."""

    result: object
    summary: dict
    out_dir: Path
    paths: dict = field(default_factory=dict)
    exit_code: int = 0


class _LocalAgent:
    """One agent process started here, with the lines it printed."""

    def __init__(self, name: str, process: subprocess.Popen) -> None:
        self.name, self.process = name, process
        self.built = False
        self.endpoints: list[str] | None = None
        self.opened = False
        self.errors: list[str] = []
        self.exit_seen = False
        threading.Thread(target=self._read_stdout, daemon=True).start()
        threading.Thread(target=self._read_stderr, daemon=True).start()

    def _read_stdout(self) -> None:
        for line in self.process.stdout:
            words = line.split()
            if words[:1] == ["built"]:
                self.built = True
            elif words[:1] == ["listening"]:
                self.endpoints = words[1:]

    def _read_stderr(self) -> None:
        for line in self.process.stderr:
            line = line.rstrip()
            if line:
                self.errors.append(line)

    def send(self, line: str) -> None:
        try:
            self.process.stdin.write(line + "\n")
            self.process.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            pass

    def error_line(self) -> str:
        """Its last error line, without the program's prefix."""
        for line in reversed(self.errors):
            if "error:" in line:
                return line.split("error:", 1)[1].strip()
        return self.errors[-1] if self.errors else ""


class Launcher:
    """See :func:`launch`."""

    def __init__(self, built, options: LaunchOptions, *, log: Callable[[str], None] = lambda m: None,
                 scenario_file: Path, duration: str | None = None) -> None:
        if options.clock not in CLOCKS:
            raise AgentError(f"unknown clock {options.clock!r}; valid: {list_choices(CLOCKS)}")
        unknown = [name for name in options.remote if name not in built.graph.robots]
        if unknown:
            raise AgentError(f"--remote names unknown robots {list_choices(unknown)}; robots: {list_choices(built.graph.robot_names)}")
        self.built, self.options, self.log = built, options, log
        self.scenario_file, self.duration = scenario_file, duration
        graph = built.graph
        self.names = graph.robot_names
        self.wire = Wire(scenario_hash(built.scenario), self.names)
        self.layouts = {name: record_layout(built, name) for name in self.names}
        self.gatherer = Gatherer(built, self.layouts)
        self.local: dict[str, _LocalAgent] = {}
        self.lost: dict[str, dict] = {}
        self.values: dict = {"phase": "waiting"}
        self.signum: int | None = None  #: the stop signal that ended the run (SIGINT for a plain Ctrl-C)
        self.out_dir: Path | None = None  #: the run's output folder, once claimed
        check_endpoints([options.listen or LOOPBACK_LISTEN, self._agent_listen()], [], options.tls, options.insecure)
        self.transport = make_transport(options.transport, tls=options.tls, insecure=options.insecure)
        self.inbox = Inbox(
            self.wire, self.transport, idle=self.maybe_beat,
            on_records=lambda message: self.gatherer.put(message.sender, message.sample, message.table),
        )
        self.endpoints: list[str] = []
        self._publish = None
        self._last_beat = -float("inf")
        self._next_tick = 0.0
        self.cpu_s: float | None = None  #: the launcher's CPU time while the agents ran (s)

    # -- messages ------------------------------------------------------------------------

    def _beat(self) -> None:
        if self._publish is not None:
            self._last_beat = time.monotonic()
            self._publish(self.wire.status(0xFFFF, -1, dict(self.values)))

    def maybe_beat(self) -> None:
        """The launcher's heartbeat (its status), if one is due; its loops call it."""
        if time.monotonic() - self._last_beat >= HEARTBEAT:
            self._beat()

    def tick(self, seconds: float = 0.02, *, paced: bool = False) -> None:
        """Take in what arrived, beat if due, and wait for a message up to ``seconds`` (the launcher's loops).

        ``paced``: wait the whole ``seconds`` since the last paced tick instead, and take in
        everything that came meanwhile at once (while the agents run: nothing the launcher
        does is urgent, and waking for each of their messages would take CPU from them).
        Stop signals are held while it takes messages in (a batch of records is never half
        taken): one comes out of the wait or at the end of a take.
        """
        with held():
            self.inbox.pump()
            self.maybe_beat()
        if paced:
            now = time.monotonic()
            self._next_tick = max(self._next_tick + seconds, now) if self._next_tick else now + seconds
            time.sleep(self._next_tick - now)
        else:
            self.transport.wait(seconds)
        with held():
            self.inbox.pump()

    def set(self, **values) -> None:
        self.values.update(values)
        self._beat()

    # -- processes -----------------------------------------------------------------------

    def _spawn(self, name: str) -> _LocalAgent:
        options = self.options
        command = [
            sys.executable, "-m", "formation.agents", str(self.scenario_file), "--robot", name,
            "--launched-by", str(os.getpid()), "--transport", options.transport,
            "--timeout", repr(options.timeout), "--startup-timeout", repr(options.startup_timeout),
            "--prefix", options.prefix, "--listen", self._agent_listen(),
        ]
        if self.duration is not None:
            command += ["--duration", str(self.duration)]
        if options.tls_folder is not None:
            command += ["--tls", options.tls_folder, "--tls-host", options.tls_host or ""]
        if options.insecure:
            command.append("--insecure")
        if options.realtime_priority is not None:
            command += ["--realtime-priority", str(options.realtime_priority)]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env=env, process_group=0,  # its own group: a Ctrl-C at the terminal reaches the launcher only
        )
        return _LocalAgent(name, process)

    def _agent_listen(self) -> str:
        """Where the local agents listen: a free port on the launcher's address (loopback by default)."""
        if self.options.listen is None:
            return LOOPBACK_LISTEN
        protocol, host, _ = parse_endpoint(self.options.listen)
        host = f"[{host}]" if ":" in host else host
        return f"{protocol}/{host}:0"

    def _kill_all(self) -> None:
        for agent in self.local.values():
            if agent.process.poll() is None:
                try:
                    os.killpg(agent.process.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
        for agent in self.local.values():
            try:
                agent.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
            for stream in (agent.process.stdin, agent.process.stdout, agent.process.stderr):
                try:
                    stream.close()
                except (OSError, ValueError):
                    pass

    def interrupt(self, signum: int) -> None:
        """Stop the run at once (every agent before its next sample), its records kept."""
        if self.signum is None:
            self.signum = signum

    # -- the run -------------------------------------------------------------------------

    def open(self) -> None:
        """Open the launcher's peer and subscribe to every agent's status and records."""
        listen = self.options.listen or LOOPBACK_LISTEN
        self.endpoints = self.transport.open([listen], [])
        for name in self.names:
            for kind in ("status", "records"):
                self.transport.subscribe(robot_key(self.options.prefix, name, kind))
        self._publish = self.transport.publisher(launcher_key(self.options.prefix), reliable=True)
        self._beat()

    def start_agents(self) -> None:
        """Start the local agents, link everyone, until every agent is ready.

        Raises:
            StartupError: an agent failed or was not ready within ``startup_timeout`` (one line).
        """
        options, graph = self.options, self.built.graph
        for name in self.names:
            if name not in options.remote:
                self.local[name] = self._spawn(name)
        deadline = time.monotonic() + options.startup_timeout
        order = {name: k for k, name in enumerate(self.names)}
        launcher_endpoint = self.endpoints[0]
        while True:
            if self.inbox.error is not None:
                raise StartupError(str(self.inbox.error))
            for agent in self.local.values():
                if agent.process.poll() is not None:
                    detail = agent.error_line() or f"exited with status {agent.process.returncode}"
                    raise StartupError(f"robot {agent.name!r}: {detail}")
            statuses = self.inbox.status
            if self.transport.connects_at_open:
                for name, agent in self.local.items():
                    if agent.opened or not agent.built:
                        continue
                    earlier = [n for n in graph.neighbours(name) if n in self.local and order[n] < order[name]]
                    remote = [n for n in graph.neighbours(name) if n in options.remote]
                    peers = [self.local[n].endpoints for n in earlier] + [(statuses.get(n) or {}).get("endpoints") for n in remote]
                    if all(peers):
                        agent.send("open " + " ".join([launcher_endpoint] + [p[0] for p in peers]))
                        agent.opened = True
            elif all(agent.endpoints for agent in self.local.values()) and not all(a.opened for a in self.local.values()):
                self.transport.connect([a.endpoints[0] for a in self.local.values()])
                for name, agent in self.local.items():
                    agent.send("open " + " ".join([launcher_endpoint] + [self.local[n].endpoints[0] for n in graph.neighbours(name)]))
                    agent.opened = True
            ready = [name for name in self.names if (statuses.get(name) or {}).get("phase") == "ready"]
            if len(ready) == len(self.names):
                return
            if time.monotonic() > deadline:
                raise StartupError(f"{self._not_ready(ready)} within {options.startup_timeout:g} s (--startup-timeout)")
            self.tick()

    def _not_ready(self, ready: list[str]) -> str:
        """Who kept the run from starting: remote agents never heard, local ones not built, or agents not linked."""
        missing = [name for name in self.names if name not in ready]
        remote = [name for name in missing if name in self.options.remote and name not in self.inbox.heard]
        unbuilt = [name for name in missing if name in self.local and not self.local[name].built]
        for names, what in ((remote, "never came up"), (unbuilt, "did not start")):
            if names:
                return f"robot{'s' if len(names) > 1 else ''} {list_choices(names)} {what}"
        return f"robot{'s' if len(missing) > 1 else ''} {list_choices(missing)} did not link with their neighbours"

    def watch(self, on_progress: Callable[[int, int], None] | None = None, observers: Sequence = (),
              hold: SignalHold | None = None) -> tuple[str, str, int | None]:
        """Start the run and watch it to its end: ``(status, reason, stop_sample)``.

        ``on_progress(k, samples)`` is called each time the slowest agent passes another tenth of the run;
        ``observers`` (``observer(k, t, states, torques)``, a live view) with each sample every agent has sent.
        A stop signal (``KeyboardInterrupt``) stops every agent (:meth:`interrupt`) and the watch goes on
        until each is done; ``hold`` is started once they all are (signals then wait for the files).
        """
        fed = 0
        options = self.options
        samples, tenth = self.built.settings.samples, 0
        start_at = time.time_ns() + int(START_LEAD * 1e9) if options.clock == "realtime" else None
        self.set(phase="running", clock=options.clock, start_at_ns=start_at)
        stop_sample, status, reason = None, "completed", ""
        since = time.monotonic()
        cpu_start = time.process_time()
        while True:
            try:
                statuses = self.inbox.status
                if self.signum is not None and self.values.get("stop_sample") is None:
                    name = signal.Signals(self.signum).name
                    status, reason = "interrupted", f"interrupted by the user ({name})"
                    self.set(stop_sample=-1, stop_status=status, stop_reason=reason)
                for name in self.names:
                    values = statuses.get(name) or {}
                    if values.get("stop_sample") is not None and values.get("status") == "diverged":
                        candidate = (values["stop_sample"], self.names.index(name))
                        if stop_sample is None or candidate < stop_sample:
                            stop_sample = candidate
                            status, reason = "diverged", values["reason"]
                            self.set(stop_sample=candidate[0], stop_status="diverged", stop_reason=reason)
                    if name in self.lost or values.get("phase") == "done":
                        continue
                    agent = self.local.get(name)
                    if agent is not None:  # a local agent is lost when its process ends (a loaded machine may hold it up)
                        lost = agent.process.poll() is not None
                    else:  # a remote one when it falls silent
                        lost = self.inbox.silence(name, since) > options.timeout
                    if lost:
                        self._lose(name, agent)
                done = [n for n in self.names if n in self.lost or (statuses.get(n) or {}).get("phase") == "done"]
                if len(done) == len(self.names):
                    if hold is not None:
                        hold.start()
                    self.cpu_s = time.process_time() - cpu_start
                    break
                if observers:
                    ready = self.gatherer.complete_rows()
                    for r in range(fed, ready):
                        t, states, torques, _ = self.gatherer.sample(r)
                        for observer in observers:
                            observer(r * self.gatherer.every, t, states, torques)
                    fed = max(fed, ready)
                running = [(statuses.get(n) or {}).get("sample", -1) for n in self.names if n not in done]
                slowest = min(running, default=samples)
                if on_progress is not None and slowest * 10 >= (tenth + 1) * samples and tenth < 9:
                    tenth = min(slowest * 10 // samples, 9)
                    on_progress(slowest, samples)
                self.tick(paced=True)
            except KeyboardInterrupt as interrupt:  # a stop signal (formation.signals), or a library caller's Ctrl-C
                self.interrupt(getattr(interrupt, "signum", signal.SIGINT))
        if self.lost and status == "completed":
            names = list_choices(self.lost)
            status = "agent_lost"
            if len(self.lost) == 1:
                (info,) = self.lost.values()
                reason = f"agent {names} lost ({info['how']} after sample {info['last_sample']})"
            else:
                reason = f"agents {names} lost (" + "; ".join(
                    f"{name}: {info['how']} after sample {info['last_sample']}" for name, info in self.lost.items()
                ) + ")"
        return status, reason, None if stop_sample is None else stop_sample[0]

    def _lose(self, name: str, agent: _LocalAgent | None) -> None:
        values = self.inbox.status.get(name) or {}
        if agent is not None and agent.process.returncode is not None and agent.process.returncode < 0:
            how = f"killed by {signal.Signals(-agent.process.returncode).name}"
        elif agent is not None and agent.process.returncode is not None:
            how = f"exited with status {agent.process.returncode}" + (f" ({agent.error_line()})" if agent.error_line() else "")
        else:
            how = f"silent for more than {self.options.timeout:g} s"
        self.lost[name] = {"how": how, "last_sample": values.get("sample", -1), "noticed_by": {}}
        self.log(f"robot {name!r} lost: {how} (last sample {values.get('sample', -1)})")

    def finish(self, timeout: float = END_TIMEOUT) -> None:
        """Wait for every done agent's last records, end the run, and leave nothing running."""
        try:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                statuses = self.inbox.status
                waiting = [
                    n for n in self.names
                    if n not in self.lost and self.gatherer.received[n] < ((statuses.get(n) or {}).get("recorded") or 0)
                ]
                if not waiting:
                    break
                self.tick()
            self.set(phase="end")
            end = time.monotonic() + timeout
            while time.monotonic() < end and any(agent.process.poll() is None for agent in self.local.values()):
                self.tick()
        finally:
            self.close()

    def close(self) -> None:
        self._publish = None
        self._kill_all()
        self.transport.close()

    def noticed(self) -> dict:
        """Who noticed each lost agent, at which sample, after how long a silence (from the agents' statuses)."""
        out = {}
        for name in self.lost:
            out[name] = dict(self.lost[name])
            out[name]["noticed_by"] = {
                other: (self.inbox.status.get(other) or {}).get("lost", {}).get(name)
                for other in self.built.graph.neighbours(name)
                if (self.inbox.status.get(other) or {}).get("lost", {}).get(name)
            }
        return out


def launch(scenario_path: str | Path, options: LaunchOptions, out_dir=None, *, duration=None, runs_dir="runs",
           figures: bool | None = None, figure_format: str | None = None, log: Callable[[str], None] = lambda m: None,
           on_start: Callable | None = None, on_progress: Callable[[int, int], None] | None = None,
           viewer=None) -> LaunchOutcome:
    """Run a scenario with one agent per robot and write its output folder.

    Args:
        scenario_path: the scenario file.
        options: clock, transport, endpoints, security, timeouts.
        out_dir: the output folder (must not exist or be empty); ``None``: under ``runs_dir``.
        duration: overrides ``simulation.duration`` (s), in every agent.
        figures, figure_format: override ``outputs.figures`` and ``outputs.figure_format``.
        log: called with each line worth telling (an agent lost, ...).
        on_start: called as ``on_start(launcher)`` once every agent is ready, just before the run starts.
        on_progress: called as ``on_progress(k, samples)`` each tenth of the run (the slowest agent's sample).
        viewer: a :class:`formation.viz.live.LiveView`: the run is streamed to it as the agents' records
            arrive (the caller finishes and closes it).

    Returns:
        The outcome; ``exit_code`` is ``formation-run``'s: 0 completed, 1 diverged or an
        agent lost, 130/143/129 interrupted by SIGINT/SIGTERM/SIGHUP (every record kept).

    Raises:
        FormationError: bad input or a failed start (nothing left running, nothing written
            but an empty output folder removed).
    """
    from ..scenario import build, load_scenario

    scenario = load_scenario(scenario_path)
    if duration is not None:
        scenario = scenario.with_duration(duration)
    built = build(scenario)
    launcher = Launcher(built, options, log=log, scenario_file=Path(scenario_path), duration=duration)
    folder = claim_output_dir(out_dir, scenario, runs_dir)
    target = folder.path
    observers = []
    if viewer is not None:
        scene = scene_of(built, log)
        stream = None if scene is None else viewer.attach(scene, {name: state.q for name, state in built.initial.items()})
        if stream is not None:
            observers.append(stream)
    wall_start = time.perf_counter()
    launcher.out_dir = target
    hold = SignalHold()  # from the run's end until its folder is written (formation.signals)
    try:
        launcher.open()
        launcher.start_agents()
        if on_start is not None:
            on_start(launcher)
        status, reason, stop_sample = launcher.watch(on_progress, observers, hold)
    except BaseException:  # a failed start, or a signal before the run: nothing is left running, nothing written
        hold.release(deliver=False)
        launcher.close()
        folder.abandon()  # (and the folder, if this run made it and it is empty)
        raise
    try:
        outcome = _gather_and_write(launcher, folder, status, reason, stop_sample, wall_start, figures, figure_format, log)
    except BaseException:
        hold.release(deliver=False)
        raise
    hold.release()  # a stop signal that came while the run was gathered and written: now
    return outcome


def _gather_and_write(launcher, folder, status: str, reason: str, stop_sample, wall_start: float, figures,
                      figure_format, log) -> LaunchOutcome:
    """Every record gathered, the output folder written: the outcome of :func:`launch`."""
    built, options, target = launcher.built, launcher.options, folder.path
    launcher.finish()
    wall_time = time.perf_counter() - wall_start
    statuses = dict(launcher.inbox.status)
    every = built.settings.record_every
    capacity = built.settings.samples // every + 1
    if stop_sample is not None:
        rows = min((stop_sample + every - 1) // every, capacity)
    else:
        rows = min(max(launcher.gatherer.last_row.values()) + 1, capacity)
    world = effective_world(built)
    settings = run_settings(
        built.settings, built.controller, "reference", world=world, execution="agents", clock=options.clock,
        transport=options.transport,
    )
    result = launcher.gatherer.result(rows, status, reason, settings)
    figures_ = transport_figures(launcher.gatherer, rows, statuses, built.settings.control_period)
    extra = {
        "execution": "agents",
        "agents": {
            "clock": options.clock,
            "transport": _transport_version(options.transport),
            "launcher": {"host": socket.gethostname(), "endpoints": launcher.endpoints, "cpu_s": launcher.cpu_s},
            "remote": list(options.remote),
            "tls": options.tls is not None,
            "timeout_s": options.timeout,
            "realtime_priority": options.realtime_priority,
            **figures_,
            "lost": launcher.noticed(),
        },
    }
    draw = built.scenario.outputs.figures if figures is None else figures
    fmt = built.scenario.outputs.figure_format if figure_format is None else figure_format
    files = {"agents": launcher.gatherer.save(target / "agents.npz", rows)}
    summary, paths = write_output(
        built, result, folder, wall_time=wall_time, extra=extra, files=files, figures=draw, figure_format=fmt, note=log
    )
    if launcher.signum is not None:
        code = 128 + launcher.signum
    elif status in ("diverged", "agent_lost"):
        code = 1
    else:
        code = 0
    return LaunchOutcome(result, summary, target, paths, code)


def _transport_version(name: str) -> str:
    try:
        from importlib.metadata import version

        return f"{name} {version('eclipse-zenoh' if name == 'zenoh' else 'pyzmq')}"
    except Exception:  # noqa: BLE001
        return name
