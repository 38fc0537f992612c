"""formation-agents: one process per robot over Zenoh on loopback.

Lockstep runs equal the in-process reference path to 1e-12 (every controller, a
heterogeneous team, task-space edges, network delays and losses); an agent hears
its neighbours only; real-time runs record every message's age and every
deadline miss; a killed agent, a signal, bad input: what is kept, what is said,
and that nothing is left running. Every wait is on an event (a line printed, a
message received, a process ended), never a sleep.
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest

from formation.agents.wire import STATE, Wire, launcher_key, robot_key, scenario_hash
from formation.control.base import ReferenceMessage
from formation.agents.errors import ScenarioMismatchError, WireFormatError
from formation.results import SimulationResult
from formation.scenario import build, load_scenario
from formation.shipped import resolve_scenario
from formation.simulation import simulate

LAUNCHER = [sys.executable, "-m", "formation.agents.cli"]
AGENT = [sys.executable, "-m", "formation.agents"]
#: s any one step of a test may take on a loaded two-core machine before it fails (never a pass condition)
PATIENCE = 300


# -- helpers (also used by test_agents_netns.py) ----------------------------------------------------


def agents_of(pid: int) -> list[psutil.Process]:
    """The agent processes a launcher started (they carry ``--launched-by <pid>``)."""
    found = []
    for process in psutil.process_iter(["cmdline"]):
        cmdline = process.info["cmdline"] or []
        if "--launched-by" in cmdline and cmdline[cmdline.index("--launched-by") + 1 : cmdline.index("--launched-by") + 2] == [str(pid)]:
            found.append(process)
    return found


def assert_nothing_left(pid: int) -> None:
    """No agent of launcher ``pid`` is alive (zombies reaped by now count as gone)."""
    alive = [p for p in agents_of(pid) if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    assert not alive, f"agents left running: {[p.info['cmdline'] for p in alive]}"


class Lines:
    """A process's stdout and stderr read line by line as they come (``wait_for`` blocks on a line)."""

    def __init__(self, command, **kwargs) -> None:
        self.process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1, **kwargs
        )
        self.selector = selectors.DefaultSelector()
        self.selector.register(self.process.stdout, selectors.EVENT_READ, "out")
        self.selector.register(self.process.stderr, selectors.EVENT_READ, "err")
        self.out: list[str] = []
        self.err: list[str] = []

    def _read(self, timeout: float) -> bool:
        events = self.selector.select(timeout)
        for key, _ in events:
            line = key.fileobj.readline()
            if not line:
                self.selector.unregister(key.fileobj)
                continue
            (self.out if key.data == "out" else self.err).append(line.rstrip("\n"))
        return bool(events)

    def wait_for(self, text: str, timeout: float = PATIENCE) -> str:
        """The first line (stdout or stderr) containing ``text``; fails if the process ends first."""
        deadline = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < deadline:
            lines = self.out + self.err
            for line in lines[seen:]:
                if text in line:
                    return line
            seen = len(lines)
            if not self.selector.get_map():
                break
            self._read(0.5)
        raise AssertionError(f"no line with {text!r}; stdout {self.out}, stderr {self.err}")

    def finish(self, timeout: float = PATIENCE) -> int:
        deadline = time.monotonic() + timeout
        while self.selector.get_map() and time.monotonic() < deadline:
            self._read(0.5)
        return self.process.wait(timeout=max(deadline - time.monotonic(), 1))


def reference_run(name: str, duration: str) -> SimulationResult:
    scenario = load_scenario(resolve_scenario(name)).with_duration(duration)
    built = build(scenario)
    return simulate(built.controller, built.settings, built.initial, imperfections=built.imperfections)


def largest_difference(result: SimulationResult, reference: SimulationResult) -> float:
    """max |a − b| over q, v, u, residuals and the leader's errors."""
    assert result.robot_names == reference.robot_names and len(result.time) == len(reference.time)
    gaps = [np.max(np.abs(result.time - reference.time))]
    for table in ("q", "v", "u", "residual"):
        for key, array in getattr(reference, table).items():
            gaps.append(np.max(np.abs(getattr(result, table)[key] - array)))
    gaps.append(np.max(np.abs(result.leader_error - reference.leader_error)))
    return float(max(gaps))


# -- the wire format --------------------------------------------------------------------------------


def test_wire_round_trip_refuses_other_scenarios_and_versions():
    scenario = load_scenario(resolve_scenario("paper"))
    wire = Wire(scenario_hash(scenario), ("1", "2"))
    q, v = np.array([0.1, -0.2, 0.3]), np.array([1.0, 2.0])  # nq != nv: the format is general
    message = wire.decode(wire.state(1, 42, q, v, sent_ns=7))
    assert (message.kind, message.sender, message.sample, message.sent_ns) == ("state", "2", 42, 7)
    assert message.q.tolist() == q.tolist() and message.v.tolist() == v.tolist()
    reference = wire.decode(wire.reference(0, 3, [1.0, 2.0], [3.0, 4.0]))
    assert (reference.q.tolist(), reference.v.tolist()) == ([1.0, 2.0], [3.0, 4.0])
    table = np.arange(12.0).reshape(3, 4)
    assert np.array_equal(wire.decode(wire.records(0, 10, table)).table, table)
    assert wire.decode(wire.status(0xFFFF, -1, {"phase": "running"})).status == {"phase": "running"}

    other = load_scenario(resolve_scenario("paper")).with_duration(5)  # another duration: another run
    assert scenario_hash(other) != scenario_hash(scenario)
    with pytest.raises(ScenarioMismatchError, match="robot '2' runs another scenario"):
        Wire(scenario_hash(other), ("1", "2")).decode(wire.state(1, 0, q, v))
    bumped = bytearray(wire.state(0, 0, q, v))
    bumped[2] = 9
    with pytest.raises(WireFormatError, match="version 9; this agent speaks version 1"):
        wire.decode(bytes(bumped))
    with pytest.raises(WireFormatError, match="shorter than the 32-byte header"):
        wire.decode(b"FM")
    assert bytes(bumped)[3] == STATE


def test_keys_per_robot_and_kind_escape_names():
    assert robot_key("formation", "arm/1*", "state") == "formation/robot/arm%2F1%2A/state"
    assert launcher_key("lab") == "lab/launcher/status"


def test_scenario_hash_ignores_where_the_files_are(tmp_path):
    source = resolve_scenario("paper")
    text = source.read_text().replace("../robots/planar_2dof.urdf", str(source.parent.parent / "robots" / "planar_2dof.urdf"))
    copy = tmp_path / "elsewhere.yaml"
    copy.write_text(text)
    assert scenario_hash(load_scenario(copy)) == scenario_hash(load_scenario(source))
    # a copy of the URDF elsewhere is the same robot; a URDF that differs is another
    urdf = (source.parent.parent / "robots" / "planar_2dof.urdf").read_text()
    (tmp_path / "same.urdf").write_text(urdf)
    (tmp_path / "heavier.urdf").write_text(urdf.replace('<mass value="', '<mass value="1', 1))
    for name, same in (("same", True), ("heavier", False)):
        moved = tmp_path / f"{name}.yaml"
        moved.write_text(source.read_text().replace("../robots/planar_2dof.urdf", str(tmp_path / f"{name}.urdf")))
        assert (scenario_hash(load_scenario(moved)) == scenario_hash(load_scenario(source))) is same, name


# -- an agent hears its neighbours only --------------------------------------------------------------


def test_an_agent_receives_nothing_from_a_non_neighbour():
    """Robot 4 of the paper (parent 2) subscribes to 2's keys and the launcher's; every robot publishes to it."""
    from formation.agents.agent import Agent
    from formation.agents.transport import ZenohTransport

    built = build(load_scenario(resolve_scenario("paper")))
    agent = Agent(built, "4", ZenohTransport())
    try:
        endpoint = agent.open(["tcp/127.0.0.1:0"], [])
        agent.subscribe()
        assert set(agent.subscribed) == {
            "formation/robot/2/state", "formation/robot/2/status", "formation/robot/2/reference",
            "formation/launcher/status",
        }
        others = ZenohTransport()
        others.open([], endpoint)
        try:
            wire = agent.wire
            publishers = {
                (name, kind): others.publisher(robot_key("formation", name, kind))
                for name in built.graph.robot_names for kind in ("state", "reference", "status")
            }
            sentinel = 10**6
            # until robot 4 has heard "2" (the link and its subscriptions are up), then every robot, every kind
            agent.inbox.wait(
                lambda: agent.inbox.get("state", "2", -1) or publishers["2", "state"](wire.state(1, -1, [0, 0], [0, 0])),
                lambda: None,
            )
            for name in built.graph.robot_names:
                index = wire.sender_index(name)
                publishers[name, "state"](wire.state(index, 0, [0.0, 0.0], [0.0, 0.0]))
                publishers[name, "reference"](wire.reference(index, 0, [0.0, 0.0], [0.0, 0.0]))
                publishers[name, "status"](wire.status(index, 0, {"phase": "ready"}))
            publishers["2", "state"](wire.state(1, sentinel, [0.0, 0.0], [0.0, 0.0]))  # sent last, on one link
            agent.inbox.wait(lambda: agent.inbox.get("state", "2", sentinel), lambda: None)
            senders = {sender for (_, sender) in agent.inbox.counts}
            assert senders == {"2"}, f"robot 4 heard {sorted(senders)}"
            assert agent.inbox.counts["reference", "2"] == 1 and agent.inbox.counts["status", "2"] == 1
        finally:
            others.close()
    finally:
        agent.close()


# -- the local view, built once -------------------------------------------------------------------


@pytest.mark.filterwarnings("ignore::formation.errors.SingularityWarning")  # (random states)
@pytest.mark.parametrize("name", ["paper", "paper_instant", "regulation", "ur5_pandas", "frame_offset"])
def test_the_view_built_once_is_local_view_s_torque_for_torque(name):
    """ViewWiring's view, refilled sample after sample, gives the law local_view's torque and message bit for bit."""
    from formation.agents.agent import incoming_channels
    from formation.agents.view import ViewWiring
    from formation.control.base import RobotState, local_view

    built = build(load_scenario(resolve_scenario(name)))
    graph, controller = built.graph, built.controller
    wire = Wire(scenario_hash(built.scenario), graph.robot_names)
    rng = np.random.default_rng(7)
    for robot_name in graph.robot_names:
        channels = incoming_channels(built, robot_name)
        wiring = ViewWiring(built, robot_name, channels)
        parent = wiring.parent
        for sample in range(3):  # the same buffers, refilled
            t = 0.01 * sample
            states = {
                n: RobotState(r.integrate(r.neutral(), rng.normal(scale=0.3, size=r.n)), rng.normal(size=r.n))
                for n, r in graph.robots.items()
            }
            used, message = [], None
            for channel in channels:  # as the wire delivers them: read-only views of a payload
                index = wire.sender_index(channel.sender)
                if channel.kind == "state":
                    sent = states[channel.sender]
                    used.append(wire.decode(wire.state(index, sample, sent.q, sent.v)))
                else:
                    n = graph.robots[channel.sender].n
                    got = wire.decode(wire.reference(index, sample, rng.normal(size=n), rng.normal(size=n)))
                    used.append(got)
                    message = ReferenceMessage(got.q.copy(), got.v.copy())
            reference = controller.reference.sample(t) if robot_name == graph.leader else None
            expected = controller.control(
                local_view(graph, robot_name, states, t, parent=parent, message=message, reference=reference)
            )
            got = controller.control(wiring.view(t, states[robot_name], used))
            assert np.array_equal(got.torque, expected.torque), (name, robot_name)
            if expected.message is not None:
                assert np.array_equal(got.message.propagated_velocity, expected.message.propagated_velocity)
                assert np.array_equal(got.message.propagated_acceleration, expected.message.propagated_acceleration)
        lost = graph.neighbours(robot_name)[-1]
        wiring.drop({lost: {}})
        assert [link.neighbour for link in wiring.links] == [n for n in graph.neighbours(robot_name) if n != lost]
        assert wiring.holding == (lost == parent is not None)


# -- lockstep equals the in-process run -----------------------------------------------------------


LOCKSTEP = [
    ("paper", "0.05"),  # delayed propagation (eq. 46), five planar arms
    ("paper_instant", "0.05"),  # instant propagation: the messages cascade down the tree within a sample
    ("regulation", "0.05"),  # eqs. 11, 13 on a graph with cycles
    ("ur5_pandas", "0.03"),  # a heterogeneous team: a UR5 and two Pandas
    ("frame_offset", "0.05"),  # task-space edges
    ("paper_lossy", "0.05"),  # network: 5-sample delays, 20 % loss; sensor noise and quantisation
]


@pytest.mark.parametrize("name, duration", LOCKSTEP, ids=[name for name, _ in LOCKSTEP])
def test_lockstep_equals_the_in_process_reference_path(name, duration, tmp_path):
    out = tmp_path / "run"
    run = Lines(LAUNCHER + [name, "--duration", duration, "--out", str(out), "--no-figures", "-q"])
    code = run.finish()
    assert code == 0, run.err
    result = SimulationResult.load(out / "result.npz")
    assert largest_difference(result, reference_run(name, duration)) <= 1e-12
    summary = json.loads((out / "summary.json").read_text())
    assert summary["execution"] == "agents" and summary["agents"]["clock"] == "lockstep"
    assert result.settings["execution"] == "agents"
    assert (out / "replay.html").is_file()
    assert_nothing_left(run.process.pid)


# -- real time ------------------------------------------------------------------------------------


def test_realtime_records_every_age_and_every_deadline_miss(tmp_path):
    out = tmp_path / "run"
    run = Lines(LAUNCHER + ["paper", "--clock", "realtime", "--duration", "0.3", "--out", str(out), "--no-figures"])
    code = run.finish()
    assert code in (0, 1), run.err  # a loaded machine may miss deadlines enough to diverge: what is recorded counts
    summary = json.loads((out / "summary.json").read_text())
    agents = summary["agents"]
    assert agents["clock"] == "realtime" and agents["control_period_us"] == pytest.approx(1000.0)
    graph = build(load_scenario(resolve_scenario("paper"))).graph
    with np.load(out / "agents.npz") as records:
        meta = json.loads(str(records["meta"]))
        assert meta["timing"] == ["lateness_us", "busy_us", "missed", "skipped"]
        for name in graph.robot_names:
            timing, ages = records[f"timing/{name}"], records[f"ages/{name}"]
            recorded = np.isfinite(timing[:, 0])
            timing, ages = timing[recorded], ages[recorded]
            assert len(timing) >= 1
            skipped = timing[:, 3] == 1
            assert not skipped[0]  # the first sample always runs (it waits for every first message)
            # every message the law used has its age, in samples and in µs; a skipped sample used none
            assert np.isfinite(ages[~skipped]).all() and np.isnan(ages[skipped]).all(), name
            assert (timing[skipped, 2] == 1).all()  # a skipped sample is a deadline miss
            robot = agents["robots"][name]
            assert robot["deadline_misses"] == int(timing[:, 2].sum())
            assert robot["skipped"] == int(skipped.sum())
            assert robot["samples"] == len(timing) and robot["cpu_s"] > 0
            for c, channel in enumerate(meta["channels"][name]):
                kind, sender = channel.split(" ")
                stats = agents["messages"][f"{kind} {sender}->{name}"]
                used = ages[1:][~skipped[1:], c]  # the summary's ages: the samples after the first
                assert stats["samples"]["count"] == stats["us"]["count"] == len(used)
                if len(used):
                    assert stats["samples"]["median"] == pytest.approx(np.median(used[:, 0]))
                    assert stats["us"]["max"] == pytest.approx(used[:, 1].max())
    expected = {f"state {e.j}->{e.i}" for e in graph.edges} | {f"state {e.i}->{e.j}" for e in graph.edges}
    assert set(agents["messages"]) == expected | {"reference 1->2", "reference 1->3", "reference 2->4", "reference 2->5"}
    assert "period 1000 µs" in "\n".join(run.out)  # the transport's table is printed
    assert_nothing_left(run.process.pid)


def _may_use_sched_fifo() -> bool:
    probe = [sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"]
    return hasattr(os, "sched_setscheduler") and subprocess.run(probe, capture_output=True).returncode == 0


def test_realtime_agents_run_under_sched_fifo_when_asked(tmp_path):
    if not _may_use_sched_fifo():
        pytest.skip("this process may not use SCHED_FIFO (needs root or CAP_SYS_NICE)")
    out = tmp_path / "run"
    run = Lines(LAUNCHER + ["paper", "--clock", "realtime", "--duration", "0.2", "--out", str(out), "--no-figures",
                            "--realtime-priority", "1"])
    run.wait_for("agents ready")
    assert os.sched_getscheduler(run.process.pid) == os.SCHED_OTHER  # the launcher itself stays ordinary
    code = run.finish()
    assert code in (0, 1), run.err
    agents = json.loads((out / "summary.json").read_text())["agents"]
    assert agents["realtime_priority"] == 1
    assert {info["scheduling"] for info in agents["robots"].values()} == {"SCHED_FIFO 1"}
    assert_nothing_left(run.process.pid)


# -- faults: a killed agent, signals --------------------------------------------------------------


def kill_mid_run(out, robot: str, duration: str, timeout: str) -> Lines:
    """A lockstep run of the paper, robot ``robot``'s agent SIGKILLed once a tenth of it is done."""
    run = Lines(LAUNCHER + ["paper", "--duration", duration, "--out", str(out), "--no-figures", "--timeout", timeout])
    run.wait_for("formation-agents: progress ")  # the first tenth of the run passed (its percent is the sample it was seen at)
    victim = next(p for p in agents_of(run.process.pid) if p.info["cmdline"][p.info["cmdline"].index("--robot") + 1] == robot)
    victim.send_signal(signal.SIGKILL)
    return run


def test_a_killed_agent_is_noticed_its_records_kept_and_the_run_ends_with_1(tmp_path):
    out = tmp_path / "run"
    run = kill_mid_run(out, "4", "1", "1")
    code = run.finish()
    assert code == 1, run.err
    assert any("robot '4' lost: killed by SIGKILL" in line for line in run.err), run.err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "agent_lost"
    lost = summary["agents"]["lost"]["4"]
    assert lost["how"] == "killed by SIGKILL"
    noticed = lost["noticed_by"]["2"]  # its only neighbour, its parent
    assert noticed["silence_s"] > 1.0  # the stated timeout
    result = SimulationResult.load(out / "result.npz")
    samples = len(result.time)
    assert samples == 1001  # the others went on to the end
    recorded = np.isfinite(result.q["4"][:, 0])
    last = int(np.flatnonzero(recorded)[-1])
    assert recorded[: last + 1].all() and not recorded[last + 1 :].any()  # the dead one's records up to its last batch
    assert 0 < last < samples - 1
    for name in ("1", "2", "3", "5"):
        assert np.isfinite(result.q[name]).all(), name
    # the policy: 2 drops its edge to 4 and goes on; 4 has no children
    assert noticed["sample"] > last
    assert_nothing_left(run.process.pid)


def test_followers_of_a_killed_parent_hold_and_damp_to_rest(tmp_path):
    """Robot 2 (children 4 and 5) killed: from the sample they notice, u = G(q) − B q̇ exactly, and they come to rest."""
    out = tmp_path / "run"
    run = kill_mid_run(out, "2", "1.5", "0.5")
    assert run.finish() == 1, run.err
    summary = json.loads((out / "summary.json").read_text())
    lost = summary["agents"]["lost"]["2"]
    assert set(lost["noticed_by"]) == {"1", "4", "5"}  # every neighbour noticed
    result = SimulationResult.load(out / "result.npz")
    built = build(load_scenario(resolve_scenario("paper")))
    damping = built.controller.damping
    for child in ("4", "5"):
        start = lost["noticed_by"][child]["sample"]
        robot = built.graph.robots[child]
        q, v, u = result.q[child][start:], result.v[child][start:], result.u[child][start:]
        assert len(q) > 100
        held = np.array([robot.gravity_torque(qk) - damping[child] @ vk for qk, vk in zip(q, v)])
        assert np.max(np.abs(u - held)) <= 1e-12  # the documented hold, and nothing else
        energy = np.array([0.5 * vk @ robot.mass_matrix(qk) @ vk for qk, vk in zip(q, v)])
        assert energy[-1] <= 1e-3 * max(energy[0], 1e-12) + 1e-12  # damped to rest (dE/dt = −q̇ᵀBq̇)
        assert np.all(np.diff(energy) <= 1e-9)
    assert_nothing_left(run.process.pid)


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_a_signal_stops_every_agent_and_keeps_every_record(signum, code, tmp_path):
    if signal.getsignal(signum) is signal.SIG_IGN:  # (inherited by the launcher and its agents, as nohup means)
        pytest.skip(f"{signal.Signals(signum).name} is ignored here (nohup): it stays ignored")
    out = tmp_path / "run"
    run = Lines(LAUNCHER + ["paper", "--duration", "5", "--out", str(out), "--no-figures"])
    run.wait_for("formation-agents: progress ")  # the first tenth of the run passed (its percent is the sample it was seen at)
    pids = [p.pid for p in agents_of(run.process.pid)]
    assert len(pids) == 5
    run.process.send_signal(signum)
    assert run.finish() == code, run.err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    result = SimulationResult.load(out / "result.npz")
    assert len(result.time) > 500  # past 10 % of 5001 samples
    for name in result.robot_names:
        rows = np.isfinite(result.q[name][:, 0])
        stopped = int(rows.sum())
        assert rows[:stopped].all(), name  # every agent's records, to where it stopped
        assert stopped >= len(rows) - 4, name  # in lockstep an agent is at most a sample ahead of each neighbour
    assert_nothing_left(run.process.pid)
    assert not any(psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE for pid in pids)


# -- bad input: one line, exit 2, nothing left running --------------------------------------------


def _one_line_no_traceback(lines: list[str]) -> str:
    errors = [line for line in lines if "error:" in line]
    assert len(errors) == 1, lines
    assert not any("Traceback" in line for line in lines), lines
    return errors[0]


def test_unknown_robot():
    run = Lines(AGENT + ["paper", "--robot", "9"])
    assert run.finish() == 2
    assert _one_line_no_traceback(run.err) == "formation-agent: error: unknown robot '9'; robots: '1', '2', '3', '4', '5'"


def test_unknown_remote_robot_in_the_launcher(tmp_path):
    run = Lines(LAUNCHER + ["paper", "--remote", "7", "--out", str(tmp_path / "run")])
    assert run.finish() == 2
    assert "--remote names unknown robots '7'" in _one_line_no_traceback(run.err)
    assert not (tmp_path / "run").exists()


def test_agents_of_different_scenarios_refuse_each_other(tmp_path):
    source = resolve_scenario("paper")
    changed = tmp_path / "paper.yaml"
    changed.write_text(
        source.read_text()
        .replace("../robots/planar_2dof.urdf", str(source.parent.parent / "robots" / "planar_2dof.urdf"))
        .replace("damping: 4 ", "damping: 5 ")
    )
    first = Lines(AGENT + [str(source), "--robot", "1"])
    endpoint = first.wait_for("listening on").rsplit(" ", 1)[1]
    second = Lines(AGENT + [str(changed), "--robot", "2", "--connect", endpoint])
    assert second.finish() == 2
    assert first.finish() == 2
    for run, other in ((first, "'2'"), (second, "'1'")):
        line = _one_line_no_traceback(run.err)
        assert f"robot {other} runs another scenario" in line and "same scenario file" in line, line


def test_a_port_in_use(tmp_path):
    out = tmp_path / "run"
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        run = Lines(AGENT + ["paper", "--robot", "1", "--listen", f"tcp/127.0.0.1:{port}"])
        assert run.finish() == 2
        line = _one_line_no_traceback(run.err)
        assert f"cannot listen on tcp/127.0.0.1:{port}: the address is already in use" in line
        launcher = Lines(LAUNCHER + ["paper", "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out)])
        assert launcher.finish() == 2
        assert "already in use" in _one_line_no_traceback(launcher.err)
        assert not out.exists()


def test_an_agent_that_never_comes_up(tmp_path):
    run = Lines(LAUNCHER + ["paper", "--remote", "5", "--startup-timeout", "3", "--out", str(tmp_path / "run")])
    assert run.finish() == 2
    line = _one_line_no_traceback(run.err)
    assert line == "formation-agents: error: robot '5' never came up within 3 s (--startup-timeout)"
    assert not (tmp_path / "run").exists()  # nothing written
    assert_nothing_left(run.process.pid)


def test_a_realtime_priority_out_of_range():
    run = Lines(AGENT + ["paper", "--robot", "1", "--realtime-priority", "0"])
    assert run.finish() == 2
    assert "expected an integer priority 1-99, got '0'" in "\n".join(run.err)


def test_listening_off_loopback_needs_tls():
    run = Lines(AGENT + ["paper", "--robot", "1", "--listen", "tcp/0.0.0.0:0"])
    assert run.finish() == 2
    line = _one_line_no_traceback(run.err)
    assert "refusing to listen on tcp/0.0.0.0:0: off loopback an agent needs TLS with mutual authentication" in line
