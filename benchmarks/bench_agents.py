"""The agents' transport: Zenoh against ZeroMQ, measured in one run.

    python benchmarks/bench_agents.py [--round-trips 2000] [--seconds 2] [--periods 50,20,10,4,2,1,0.5]
                                      [--realtime-priority N]
    pip install -e '.[bench]'   # pyzmq, for the comparison

Prints, for each transport (``zenoh``, the product, and ``zmq``, PUB/SUB with
the same keys and the same agents), in alternation so that a change of the
machine's load falls on both:

* message latency on loopback: one-way (half the round trip of a 64-byte state
  message echoed by a second process, through the agents' own
  :class:`~formation.agents.transport.Transport`), median and 99th percentile, µs;
* the shortest control period that real-time agents sustain with under 1 % deadline
  misses (every agent), from ``--periods`` (ms, tried from the longest down until
  one fails), for the paper's 5 arms (delayed propagation) and for a tree of 20
  planar arms (the paper's arm and gains, a binary tree, 19 joint-synchronisation
  edges; past 4 ms every gain scaled down so that the loop stays stable); each
  try runs ``--seconds`` of simulated time with ``formation-agents`` (a try
  counts if it ran at least a second: misses held long enough diverge);
* CPU per agent at that period (the median agent's CPU time over its run's wall time), and
  that CPU per sample in µs (what five agents on two cores must keep well under 400 µs);
* with ``--realtime-priority N``, every agent under SCHED_FIFO at priority N
  (``formation-agents --realtime-priority``; it needs root or CAP_SYS_NICE): the
  periods the transports sustain when other work keeps the machine busy;

and the ratios zenoh / zmq. /proc/loadavg is printed before and after: on a
loaded machine the periods are the machine's, not the transports'.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.yaml"
ARM = ROOT / "robots" / "planar_2dof.urdf"
TRANSPORTS = ("zenoh", "zmq")


def loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return "n/a"


# -- latency -----------------------------------------------------------------------------------------


def echo(transport_name: str) -> None:
    """The second process of the round trip: echo every ``bench/ping`` on ``bench/pong``."""
    from formation.agents.transport import make_transport

    transport = make_transport(transport_name)
    endpoints = transport.open(["tcp/127.0.0.1:0"], [])
    print(endpoints[0], flush=True)
    peer = sys.stdin.readline().strip()
    if not transport.connects_at_open:
        transport.connect([peer])
    transport.subscribe("bench/ping")
    pong = transport.publisher("bench/pong")
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        for payload in transport.receive():
            if payload == b"stop":
                transport.close()
                return
            pong(payload)
        transport.wait(0.05)  # (returns when a message arrives)


def latency(transport_name: str, round_trips: int) -> tuple[float, float]:
    """One-way latency (median, p99), µs, from ``round_trips`` echoed 64-byte messages."""
    from formation.agents.transport import make_transport

    child = subprocess.Popen(
        [sys.executable, __file__, "--echo", transport_name], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    transport = make_transport(transport_name)
    try:
        peer = child.stdout.readline().strip()
        if transport.connects_at_open:
            mine = transport.open([], [peer])
        else:
            mine = transport.open(["tcp/127.0.0.1:0"], [peer])
        child.stdin.write((mine[0] if mine else "") + "\n")
        child.stdin.flush()
        transport.subscribe("bench/pong")
        ping = transport.publisher("bench/ping")
        trips = []
        warm = round_trips // 5
        for k in range(round_trips + warm):
            payload = k.to_bytes(8, "little") + bytes(56)
            start = time.perf_counter_ns()
            ping(payload)
            deadline = time.monotonic() + 2.0
            answered = False
            while not answered and time.monotonic() < deadline:
                for back in transport.receive():
                    answered = answered or back == payload
                if not answered:
                    transport.wait(0.05)  # (returns when a message arrives)
            if answered and k >= warm:
                trips.append((time.perf_counter_ns() - start) / 2e3)
        ping(b"stop")
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
        transport.close()
    return float(np.median(trips)), float(np.percentile(trips, 99))


# -- sustained periods ---------------------------------------------------------------------------


#: the paper's gains hold its sampled-data loop stable up to about this period (s); past it they are scaled down
STABLE_PERIOD = 0.004


def scenario_text(robots: int, period: float) -> str:
    """The paper's arms and gains, ``robots`` of them in a binary tree, at ``period`` s.

    Past :data:`STABLE_PERIOD` every gain is scaled by ``STABLE_PERIOD / period``, so that the
    loop stays stable at every period tried (this benchmark measures time, not tracking).
    """
    text = PAPER.read_text().replace("../robots/planar_2dof.urdf", str(ARM))
    text = text.replace("control_period: 0.001   # s (1 ms)", f"control_period: {period!r}")
    text = text.replace("integration_step: 0.001 # s", f"integration_step: {period!r}")
    scale = min(1.0, STABLE_PERIOD / period)
    if scale < 1.0:
        for key, value in (("damping", 4), ("lam", 20), ("beta", 5), ("epsilon", 10)):
            text = re.sub(rf"(\n  {key}: +){value}\b", rf"\g<1>{value * scale!r}", text, count=1)
        text = text.replace("gain: 20}", f"gain: {20 * scale!r}}}")
    if robots == 5:
        return text
    head, _, rest = text.partition("robots:\n")
    _, _, tail = rest.partition("controller:\n")
    lines = [f'  - {{<<: *arm, name: "{k}", base: {{xyz: [0, {0.5 * (k - 1)}, 0]}}}}' for k in range(1, robots + 1)]
    edges = [f'  - {{i: "{(k - 2) // 2 + 1}", j: "{k}", constraint: joint_sync, gain: 20}}' for k in range(2, robots + 1)]
    return head + "robots:\n" + "\n".join(lines) + '\n\nleader: "1"\n\nedges:\n' + "\n".join(edges) + "\n\ncontroller:\n" + tail


def realtime_run(folder: Path, transport_name: str, robots: int, period: float, seconds: float,
                 priority: int | None = None) -> dict:
    """One real-time run; its agents' figures (misses, CPU) from summary.json."""
    scenario = folder / f"tree{robots}-{period * 1e3:g}ms.yaml"
    scenario.write_text(scenario_text(robots, period))
    out = folder / f"run-{transport_name}-{robots}-{period * 1e3:g}"
    shutil.rmtree(out, ignore_errors=True)
    command = [
        sys.executable, "-m", "formation.agents.cli", str(scenario), "--clock", "realtime", "--duration", repr(seconds),
        "--out", str(out), "--no-figures", "--quiet", "--transport", transport_name, "--startup-timeout", "300",
    ] + ([] if priority is None else ["--realtime-priority", str(priority)])
    done = subprocess.run(command, capture_output=True, text=True, timeout=1800)
    if not (out / "summary.json").is_file():
        return {"ok": False, "error": done.stderr.strip().splitlines()[-1:] or ["no summary"]}
    summary = json.loads((out / "summary.json").read_text())
    agents = summary["agents"]["robots"]
    worst = max(a["miss_fraction"] for a in agents.values())
    cpu = statistics.median(a["cpu_fraction"] or 0.0 for a in agents.values())
    shutil.rmtree(out, ignore_errors=True)
    ran = summary["stop_time"] >= min(1.0, seconds)  # a run the law itself lets diverge says nothing past that
    return {"ok": ran and worst < 0.01, "worst_miss": worst, "cpu": cpu, "status": summary["status"],
            "stop_time": summary["stop_time"]}


def shortest_period(folder: Path, transport_name: str, robots: int, periods_ms, seconds: float,
                    priority: int | None = None) -> tuple:
    """``(period_ms, cpu, tries)``: the shortest of ``periods_ms`` sustained (tried longest first), or None."""
    best, tries = None, []
    for period_ms in sorted(periods_ms, reverse=True):
        run = realtime_run(folder, transport_name, robots, period_ms / 1e3, seconds, priority)
        tries.append((period_ms, run))
        if not run["ok"]:
            break
        best = (period_ms, run["cpu"])
    return best, tries


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--round-trips", type=int, default=2000)
    parser.add_argument("--seconds", type=float, default=2.0, help="simulated seconds of each real-time try")
    parser.add_argument(
        "--periods", default="50,20,10,4,2,1,0.5",
        help="control periods to try, ms (past 4 ms the paper's gains are scaled down to keep the loop stable)",
    )
    parser.add_argument(
        "--realtime-priority", type=int, metavar="N",
        help="run every agent under SCHED_FIFO at priority N (formation-agents --realtime-priority)",
    )
    parser.add_argument("--echo", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo:
        echo(args.echo)
        return 0
    periods = [float(p) for p in args.periods.split(",") if p]
    print(f"loadavg before: {loadavg()}")
    rows: dict[str, dict] = {name: {} for name in TRANSPORTS}
    for name in TRANSPORTS:  # latency, in alternation
        rows[name]["latency"] = latency(name, args.round_trips)
        print(f"{name:6} latency one-way: median {rows[name]['latency'][0]:.0f} µs, p99 {rows[name]['latency'][1]:.0f} µs", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-agents-") as tmp:
        for robots in (5, 20):
            for name in TRANSPORTS:
                best, tries = shortest_period(Path(tmp), name, robots, periods, args.seconds, args.realtime_priority)
                rows[name][robots] = best
                seen = ", ".join(
                    f"{p:g} ms: " + (
                        f"worst {100 * r['worst_miss']:.1f} % missed, CPU {1e6 * r['cpu'] * p / 1e3:.0f} µs a sample, "
                        f"{r['status']} at {r['stop_time']:g} s"
                        if "worst_miss" in r else r["error"][0]
                    )
                    for p, r in tries
                )
                print(f"{name:6} {robots:2} agents: {seen}", flush=True)
    print(f"loadavg after:  {loadavg()}\n")
    print(f"{'':28}{'zenoh':>12}{'zmq':>12}{'zenoh/zmq':>11}")

    def line(label, values, unit, digits=0):
        a, b = values
        ratio = f"{a / b:.2f}" if a and b else "-"
        shown = [f"{v:.{digits}f} {unit}" if v is not None else "none" for v in values]
        print(f"{label:28}{shown[0]:>12}{shown[1]:>12}{ratio:>11}")

    line("latency, median", [rows[n]["latency"][0] for n in TRANSPORTS], "µs")
    line("latency, p99", [rows[n]["latency"][1] for n in TRANSPORTS], "µs")
    for robots in (5, 20):
        best = [rows[n][robots] for n in TRANSPORTS]
        line(f"shortest period, {robots} agents", [b[0] if b else None for b in best], "ms", 1)
        line(f"CPU per agent there, {robots}", [100 * b[1] if b else None for b in best], "%", 0)
        line(f"  µs per agent-sample, {robots}", [1e3 * b[1] * b[0] if b else None for b in best], "µs", 0)
    policy = "ordinary scheduling" if args.realtime_priority is None else f"SCHED_FIFO {args.realtime_priority}"
    print(f"\n(< 1 % deadline misses on every agent over {args.seconds:g} s; periods tried: {args.periods} ms; {policy})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
