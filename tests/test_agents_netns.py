"""Agents on two hosts: two network namespaces of the test's own, a veth pair between them, TLS.

Host *alpha* (namespace A, 198.18.N.1) runs the launcher and robots 1-3; host
*beta* (namespace B, 198.18.N.2) runs robots 4 and 5 with ``formation-agent``.
Every link is TLS with mutual authentication. The addresses exist inside the two
namespaces only (198.18.0.0/15 is the benchmarking range): nothing is ever sent
to the machine's real interfaces. The namespaces are removed at the end; the
test skips, saying why, where namespaces cannot be made (not root, no iproute2).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from formation.agents.certificates import make_test_ca
from formation.results import SimulationResult
from test_agents import PATIENCE, Lines, largest_difference, reference_run


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


class Hosts:
    """Two namespaces joined by a veth pair, addresses inside them only."""

    def __init__(self) -> None:
        tag = os.getpid() % 100_000
        self.a, self.b = f"fa{tag}a", f"fa{tag}b"
        subnet = tag % 250 + 1
        self.alpha, self.beta = f"198.18.{subnet}.1", f"198.18.{subnet}.2"
        self.made: list[str] = []

    def make(self) -> str | None:
        """``None``, or why namespaces cannot be made here."""
        if shutil.which("ip") is None:
            return "iproute2 (the ip command) is not installed"
        if os.geteuid() != 0:
            return "network namespaces need root"
        for ns in (self.a, self.b):
            made = _ip("netns", "add", ns)
            if made.returncode != 0:
                return f"ip netns add failed: {made.stderr.strip()}"
            self.made.append(ns)
        steps = [
            ("link", "add", f"{self.a}v", "netns", self.a, "type", "veth", "peer", "name", f"{self.b}v", "netns", self.b),
            ("-n", self.a, "addr", "add", f"{self.alpha}/30", "dev", f"{self.a}v"),
            ("-n", self.b, "addr", "add", f"{self.beta}/30", "dev", f"{self.b}v"),
        ]
        for ns in (self.a, self.b):
            steps += [("-n", ns, "link", "set", "lo", "up"), ("-n", ns, "link", "set", f"{ns}v", "up")]
        for step in steps:
            done = _ip(*step)
            if done.returncode != 0:
                return f"ip {' '.join(step)} failed: {done.stderr.strip()}"
        return None

    def run(self, ns: str, command: list[str]) -> Lines:
        return Lines(["ip", "netns", "exec", ns, *command])

    def pids(self, ns: str) -> list[str]:
        return _ip("netns", "pids", ns).stdout.split()

    def remove(self) -> None:
        for ns in self.made:
            for pid in self.pids(ns):
                subprocess.run(["kill", "-9", pid], capture_output=True)
            _ip("netns", "del", ns)  # the veth pair goes with them


@pytest.fixture(scope="module")
def hosts():
    made = Hosts()
    try:
        reason = made.make()
        if reason is not None:
            pytest.skip(f"two network namespaces cannot be made here: {reason}")
        yield made
        assert made.pids(made.a) == [] and made.pids(made.b) == [], "a process was left running in a namespace"
    finally:
        made.remove()
        assert not any(ns in _ip("netns", "list").stdout for ns in made.made)


@pytest.fixture(scope="module")
def certificates(hosts, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("tls")
    make_test_ca(folder / "formation", {"alpha": [hosts.alpha], "beta": [hosts.beta]})
    make_test_ca(folder / "rogue", {"mallory": [hosts.beta]})  # a CA of its own: certificates the agents do not trust
    return folder


PYTHON = [sys.executable]
LAUNCHER = PYTHON + ["-m", "formation.agents.cli"]
AGENT = PYTHON + ["-m", "formation.agents"]

#: A process on beta without the formation's certificate: it tries every fixed endpoint with its own CA's
#: certificate, then with none, and publishes well-formed messages of the right scenario for every robot.
ROGUE = textwrap.dedent(
    """
    import json, sys, time
    from pathlib import Path
    import zenoh
    from formation.agents.wire import Wire, robot_key, launcher_key, scenario_hash
    from formation.scenario import load_scenario
    from formation.shipped import resolve_scenario
    endpoints, folder, stop = json.loads(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
    scenario = load_scenario(resolve_scenario("paper"))
    names = [r.name for r in scenario.robots]
    wire = Wire(scenario_hash(scenario), names)
    peers_open = []
    for tls in (
        {"root_ca_certificate": str(folder / "formation" / "ca.pem"), "enable_mtls": True,
         "connect_certificate": str(folder / "rogue" / "mallory.pem"),
         "connect_private_key": str(folder / "rogue" / "mallory.key")},
        {"root_ca_certificate": str(folder / "formation" / "ca.pem")},
    ):
        config = zenoh.Config()
        for key, value in {"mode": "peer", "scouting/multicast/enabled": False, "scouting/gossip/enabled": False,
                           "connect/endpoints": endpoints, "transport/link/tls": tls}.items():
            config.insert_json5(key, json.dumps(value))
        try:
            peers_open.append(zenoh.open(config))
        except zenoh.ZError as error:
            print(f"rogue refused at once: {error}", flush=True)
    plain = zenoh.Config()
    for key, value in {"mode": "peer", "scouting/multicast/enabled": False, "scouting/gossip/enabled": False,
                       "connect/endpoints": [e.replace("tls/", "tcp/") for e in endpoints]}.items():
        plain.insert_json5(key, json.dumps(value))
    peers_open.append(zenoh.open(plain))
    print("rogue trying", flush=True)
    peers, sent = 0, 0
    for k in range(200000):
        if stop.exists():
            break
        for peer in peers_open:
            peers = max(peers, len(list(peer.info.peers_zid())))
            for index, name in enumerate(names):
                peer.put(robot_key("formation", name, "state"), wire.state(index, k % 50, [9.0, 9.0], [9.0, 9.0]))
                peer.put(robot_key("formation", name, "reference"), wire.reference(index, k % 50, [9.0, 9.0], [9.0, 9.0]))
                peer.put(robot_key("formation", name, "status"), wire.status(index, k, {"phase": "done", "stop_sample": 0, "status": "diverged"}))
            peer.put(launcher_key("formation"), wire.status(0xFFFF, -1, {"phase": "end"}))
            sent += 1
        time.sleep(0.001)
    print(f"rogue peers {peers} sent {sent}", flush=True)
    for peer in peers_open:
        peer.close()
    """
)


def _start(hosts, certificates, tmp_path, clock: str, duration: str):
    """The launcher on alpha, robots 4 and 5 on beta; returns the three processes."""
    tls = ["--tls", str(certificates / "formation")]
    out = tmp_path / f"run-{clock}"
    launcher = hosts.run(hosts.a, LAUNCHER + [
        "paper", "--clock", clock, "--duration", duration, "--out", str(out), "--no-figures",
        "--listen", f"tls/{hosts.alpha}:7447", "--remote", "4,5", *tls, "--tls-host", "alpha",
    ])
    remote = [
        hosts.run(hosts.b, AGENT + [
            "paper", "--robot", name, "--duration", duration, "--listen", f"tls/{hosts.beta}:{port}",
            "--connect", f"tls/{hosts.alpha}:7447", *tls, "--tls-host", "beta",
        ])
        for name, port in (("4", 7451), ("5", 7452))
    ]
    return out, launcher, remote


def test_two_hosts_over_tls_lockstep_equals_in_process_and_no_stranger_gets_in(hosts, certificates, tmp_path):
    stop = tmp_path / "stop-rogue"
    script = tmp_path / "rogue.py"
    script.write_text(ROGUE)
    endpoints = [f"tls/{hosts.alpha}:7447", f"tls/{hosts.beta}:7451", f"tls/{hosts.beta}:7452"]
    rogue = hosts.run(hosts.b, PYTHON + [str(script), json.dumps(endpoints), str(certificates), str(stop)])
    rogue.wait_for("rogue trying")  # it tries before the agents start, and until the run is over
    out, launcher, remote = _start(hosts, certificates, tmp_path, "lockstep", "0.05")
    assert launcher.finish() == 0, launcher.err
    for agent in remote:
        assert agent.finish() == 0, agent.err
    stop.write_text("done")
    assert rogue.finish() == 0, rogue.err
    peers = rogue.wait_for("rogue peers")
    assert peers.startswith("rogue peers 0 "), peers  # no link: neither its own CA's certificate, nor none, nor TCP
    assert int(peers.split()[-1]) > 0  # it did send, all the while
    # nothing it sent reached any law (or the records): the run is the in-process one
    result = SimulationResult.load(out / "result.npz")
    assert largest_difference(result, reference_run("paper", "0.05")) <= 1e-12
    summary = json.loads((out / "summary.json").read_text())
    robots = summary["agents"]["robots"]
    assert summary["agents"]["tls"] is True
    for name in ("4", "5"):
        assert all(e.startswith(f"tls/{hosts.beta}:") for e in robots[name]["endpoints"]), robots[name]
    for name in ("1", "2", "3"):
        assert all(e.startswith(f"tls/{hosts.alpha}:") for e in robots[name]["endpoints"]), robots[name]


def test_two_hosts_over_tls_realtime_records_message_ages(hosts, certificates, tmp_path):
    out, launcher, remote = _start(hosts, certificates, tmp_path, "realtime", "0.3")
    assert launcher.finish() in (0, 1), launcher.err  # a loaded machine may miss deadlines: what is recorded counts
    for agent in remote:
        agent.finish()
    summary = json.loads((out / "summary.json").read_text())
    messages = summary["agents"]["messages"]
    with np.load(out / "agents.npz") as records:
        meta = json.loads(str(records["meta"]))
        for name in ("4", "5"):  # across the veth pair: robot 2 on alpha is their parent
            ages = records[f"ages/{name}"]
            timing = records[f"timing/{name}"]
            ran = np.isfinite(timing[:, 0]) & (timing[:, 3] == 0)
            assert ran.sum() >= 1
            assert np.isfinite(ages[ran]).all()
            assert meta["channels"][name] == ["state 2", "reference 2"]
        for key in ("state 2->4", "reference 2->4", "state 4->2", "state 2->5", "reference 2->5", "state 5->2"):
            stats = messages[key]["us"]
            if stats["count"]:
                assert 0 < stats["median"] <= stats["p99"] <= stats["max"], key


def test_without_tls_agents_refuse_to_listen_on_the_veth_address(hosts, tmp_path):
    never = tmp_path / "never"
    for command in (
        AGENT + ["paper", "--robot", "4", "--listen", f"tcp/{hosts.beta}:7460"],
        LAUNCHER + ["paper", "--listen", f"tcp/{hosts.alpha}:7461", "--out", str(never)],
    ):
        ns = hosts.b if command[2] == "formation.agents" else hosts.a
        run = hosts.run(ns, command)
        assert run.finish(PATIENCE) == 2
        errors = [line for line in run.err if "error:" in line]
        assert len(errors) == 1 and "off loopback an agent needs TLS with mutual authentication" in errors[0], run.err
        assert not any("Traceback" in line for line in run.err)
    assert not never.exists()
