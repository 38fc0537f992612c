"""``formation-agents`` (the launcher) and ``formation-agent`` (one agent, e.g. on another host).

    formation-agents SCENARIO [--clock lockstep|realtime] [--out DIR] [--duration S]
                     [--listen ENDPOINT] [--remote NAME,...] [--tls DIR --tls-host NAME] [--insecure]
                     [--timeout S] [--startup-timeout S] [--compare] [--quiet]
    formation-agents --make-certificates DIR --host NAME=ADDRESS[,ADDRESS...] ...
    formation-agent  SCENARIO --robot NAME [--listen ENDPOINT] [--connect ENDPOINT ...]
                     [--tls DIR --tls-host NAME] [--insecure] [--duration S]

Exit codes, as ``formation-run``'s:

====  ==========================================================================
code  meaning
====  ==========================================================================
0     the run completed
1     the run diverged, or an agent was lost (every record kept)
2     bad input or a failed start: unknown robot, another scenario, a port in
      use, an agent that never came up (one line; nothing left running)
130   interrupted by SIGINT (Ctrl-C); 143 by SIGTERM, 129 by SIGHUP: every
      agent stopped, every record kept
====  ==========================================================================
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import sys
from collections.abc import Sequence

from ..arguments import checked_number
from ..errors import FormationError
from ..signals import Interrupted, held, received_signal, stop_on_signals
from .errors import ScenarioMismatchError

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def _seconds(text: str) -> float:
    return checked_number(text, float, lambda value: value > 0, "seconds > 0")


def _priority(text: str) -> int:
    from .scheduling import valid_priority

    try:
        return valid_priority(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", metavar="S", help="override simulation.duration, in seconds (every agent alike)")
    parser.add_argument("--tls", metavar="DIR", help="TLS with mutual authentication: the folder of ca.pem, HOST.pem, HOST.key")
    parser.add_argument("--tls-host", metavar="NAME", help="this host's certificate in --tls (default: the host name)")
    parser.add_argument("--insecure", action="store_true", help="allow plain TCP off loopback (no authentication)")
    parser.add_argument(
        "--timeout", type=_seconds, default=None, metavar="S",
        help="an agent silent for S s is lost (default 1)",
    )
    parser.add_argument(
        "--startup-timeout", type=_seconds, default=None, metavar="S",
        help="every agent must be up and linked within S s (default 60)",
    )
    parser.add_argument("--prefix", default="formation", help="the key expressions' prefix (default: formation)")
    parser.add_argument(
        "--realtime-priority", type=_priority, metavar="N",
        help="run each agent under SCHED_FIFO at priority N (1-99; Linux, root or CAP_SYS_NICE): its samples "
        "preempt ordinary work on a busy machine",
    )
    parser.add_argument("--transport", choices=("zenoh", "zmq"), default="zenoh", help=argparse.SUPPRESS)


def _tls(args, prog: str):
    if args.tls is None:
        if args.tls_host:
            raise FormationError("--tls-host needs --tls DIR")
        return None
    from .certificates import HostCertificate

    return HostCertificate.in_folder(args.tls, args.tls_host or socket.gethostname())


# -- formation-agent -----------------------------------------------------------------------


def agent_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation-agent",
        description="Run one robot's agent of a scenario: its plant and its law, over Zenoh (docs/agents.md).",
        epilog="exit codes: 0 done, 1 stopped early (the launcher went silent), 2 bad input or a failed start, "
        "130/143/129 interrupted by SIGINT/SIGTERM/SIGHUP.",
    )
    parser.add_argument("scenario", help="the scenario file (YAML), or a shipped scenario's name")
    parser.add_argument("--robot", required=True, metavar="NAME", help="the robot this agent runs")
    parser.add_argument(
        "--listen", action="append", metavar="ENDPOINT",
        help="where to listen, e.g. tls/198.18.0.2:7450 (default tcp/127.0.0.1:0: a free port, loopback only)",
    )
    parser.add_argument(
        "--connect", action="append", default=[], metavar="ENDPOINT",
        help="an endpoint to connect to: the launcher's, and each neighbour's that does not connect here (repeat)",
    )
    parser.add_argument("--launched-by", type=int, metavar="PID", help=argparse.SUPPRESS)
    _common(parser)
    return parser


def agent_main(argv: Sequence[str] | None = None) -> int:
    """``formation-agent``; returns the exit code."""
    parser = agent_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    prog = "formation-agent"
    launched = args.launched_by is not None
    if launched:
        from .agent import die_with_parent

        die_with_parent()
        if os.getppid() != args.launched_by:  # the launcher died before the line above
            return EXIT_FAILED
    try:
        with stop_on_signals():  # SIGINT, SIGTERM, SIGHUP: the run stops, its records are sent (formation.signals)
            return _run_agent(args, prog, launched)
    except KeyboardInterrupt as interrupt:  # before the run, or while it ended: nothing more to keep
        return _exit_code(interrupt)


def _run_agent(args, prog: str, launched: bool) -> int:
    agent = None
    try:
        from ..scenario import build, load_scenario
        from ..shipped import resolve_scenario
        from .agent import END_TIMEOUT, STARTUP_TIMEOUT, TIMEOUT, Agent
        from .clock import make_clock
        from .transport import LOOPBACK_LISTEN, make_transport

        scenario = load_scenario(resolve_scenario(args.scenario))
        if args.duration is not None:
            scenario = scenario.with_duration(args.duration)
        built = build(scenario)
        transport = make_transport(args.transport, tls=_tls(args, prog), insecure=args.insecure)
        agent = Agent(built, args.robot, transport, prefix=args.prefix, timeout=args.timeout or TIMEOUT)
        if args.realtime_priority is not None:  # before the transport opens: its threads inherit the policy
            from .scheduling import use_realtime_priority

            use_realtime_priority(args.realtime_priority)
        listen = args.listen or [LOOPBACK_LISTEN]
        if launched:  # the launcher says whom to connect to once it knows their ports
            if not transport.connects_at_open:
                print("listening " + " ".join(agent.open(listen, [])), flush=True)
            print("built", flush=True)
            line = sys.stdin.readline().split()
            if line[:1] != ["open"]:
                return EXIT_FAILED
            if transport.connects_at_open:
                print("listening " + " ".join(agent.open(listen, line[1:])), flush=True)
            else:
                transport.connect(line[1:])
        else:
            endpoints = agent.open(listen, args.connect)
            print(f"{prog}: robot {args.robot!r} listening on {' '.join(endpoints)}", flush=True)
        agent.subscribe()
        agent.start_heartbeat()
        startup = args.startup_timeout or STARTUP_TIMEOUT
        agent.wait_until_linked(startup)
        clock_name, start_at = agent.wait_for_start(startup)
        outcome = agent.run(make_clock(clock_name, built.settings.control_period), start_at)
        agent.wait_for_end(END_TIMEOUT)
        if agent._signal is not None:
            return 128 + agent._signal
        if agent._launcher_lost:
            print(f"{prog}: robot {args.robot!r}: {outcome['reason']}", file=sys.stderr)
            return EXIT_FAILED
        return EXIT_OK
    except FormationError as error:
        print(f"{prog}: error: {error}", file=sys.stderr, flush=True)
        if agent is not None and isinstance(error, ScenarioMismatchError):
            agent.beat()  # one last status: the other side refuses it in turn, and says why
        return EXIT_BAD_INPUT
    finally:
        if agent is not None:
            with held():  # (a second signal must not leave the Zenoh peer half closed)
                agent.close()


def _exit_code(interrupt: KeyboardInterrupt) -> int:
    """128 + the stop signal's number (a plain ``KeyboardInterrupt``: SIGINT's, 130)."""
    return interrupt.exit_code if isinstance(interrupt, Interrupted) else 128 + signal.SIGINT


# -- formation-agents ------------------------------------------------------------------------


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation-agents",
        description="Run a scenario with one process per robot (an agent), over Zenoh, and write the files of "
        "formation-run (docs/agents.md).",
        epilog="exit codes: 0 completed, 1 diverged or an agent lost, 2 bad input or a failed start, "
        "130/143/129 interrupted by SIGINT/SIGTERM/SIGHUP (every record kept).",
    )
    parser.add_argument("scenario", nargs="?", help="the scenario file (YAML), or a shipped scenario's name")
    parser.add_argument(
        "--clock", choices=("lockstep", "realtime"), default="lockstep",
        help="lockstep: each sample waits for its messages (equals formation-run); realtime: every agent at the "
        "control period on its own clock, with the newest message it has",
    )
    parser.add_argument("--out", metavar="DIR", help="output directory; must not exist or be empty")
    parser.add_argument("--runs-dir", metavar="DIR", default="runs", help="parent of default output directories")
    parser.add_argument(
        "--listen", metavar="ENDPOINT",
        help="where the launcher listens (default tcp/127.0.0.1:0); off loopback its agents listen on that address too",
    )
    parser.add_argument(
        "--remote", metavar="NAME,...", default="",
        help="robots whose agents run elsewhere (formation-agent ... --connect <this launcher>), not here",
    )
    parser.add_argument(
        "--viz", action="store_true",
        help="stream the run to a meshcat page on 127.0.0.1 as the agents' records arrive (its URL is printed)",
    )
    parser.add_argument("--no-figures", action="store_true", help="do not write the figures")
    parser.add_argument("--figure-format", choices=("svg", "png"), help="override outputs.figure_format")
    parser.add_argument(
        "--compare", action="store_true",
        help="after a realtime run, run it in-process with the measured delays and print both errors beside "
        "Theorem 3's prediction",
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    parser.add_argument(
        "--make-certificates", metavar="DIR",
        help="make a test CA and one certificate per --host in DIR, and exit",
    )
    parser.add_argument(
        "--host", action="append", default=[], metavar="NAME=ADDR[,ADDR]",
        help="with --make-certificates: a host and its addresses (repeat)",
    )
    _common(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``formation-agents``; returns the exit code."""
    prog = "formation-agents"
    try:
        args = parser().parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)

    def fail(message: str, code: int = EXIT_BAD_INPUT) -> int:
        _print(f"{prog}: error: {message}", sys.stderr)
        return code

    def say(message: str) -> None:
        if not args.quiet:
            _print(message, sys.stdout)

    if args.make_certificates:
        return _make_certificates(args, fail, say)
    if args.scenario is None:
        return fail("a scenario is required (a YAML file or a shipped name)")
    started: list = []  # the output folder, once the agents are ready
    try:
        with stop_on_signals():  # SIGINT, SIGTERM, SIGHUP stop the run and keep every record (formation.signals)
            return _launch_and_report(args, prog, fail, say, started)
    except KeyboardInterrupt as interrupt:
        name = interrupt.name if isinstance(interrupt, Interrupted) else "SIGINT"
        if started:  # (a run stopped by a signal returns; this one came once it was written, or after)
            _print(f"{prog}: interrupted ({name}) after the run; its files are in {started[0]}", sys.stderr)
        else:
            _print(f"{prog}: interrupted ({name}) before the run started; nothing was run", sys.stderr)
        return _exit_code(interrupt)
    except FormationError as error:
        signum = received_signal()
        if signum is not None and not started:  # a start cut short by a signal
            _print(f"{prog}: interrupted ({signal.Signals(signum).name}) before the run started", sys.stderr)
            return 128 + signum
        return fail(str(error))


def _launch_and_report(args, prog: str, fail, say, started: list) -> int:
    from ..shipped import resolve_scenario
    from .agent import STARTUP_TIMEOUT, TIMEOUT
    from .launcher import LaunchOptions, launch
    from .output import format_summary

    path = resolve_scenario(args.scenario)
    options = LaunchOptions(
        clock=args.clock, transport=args.transport, listen=args.listen,
        remote=tuple(name for name in args.remote.split(",") if name),
        tls=_tls(args, prog), tls_folder=args.tls, tls_host=args.tls_host or (socket.gethostname() if args.tls else None),
        insecure=args.insecure, timeout=args.timeout or TIMEOUT,
        startup_timeout=args.startup_timeout or STARTUP_TIMEOUT, prefix=args.prefix,
        realtime_priority=args.realtime_priority,
    )

    def on_start(launcher) -> None:
        started.append(launcher.out_dir)
        say(
            f"{prog}: {len(launcher.names)} agents ready ({len(launcher.local)} here), {options.clock} clock, "
            f"{options.transport}; launcher on {' '.join(launcher.endpoints)}"
        )

    def on_progress(k: int, samples: int) -> None:
        say(f"{prog}: progress {100 * k // max(samples, 1)} % (sample {k} of {samples})")

    viewer = None
    try:
        if args.viz:
            from ..viz.live import LiveView

            viewer = LiveView(log=lambda line: say(f"{prog}: {line}"), on_url=lambda url: say(f"viewer: {url}"))
        outcome = launch(
            path, options, args.out, duration=args.duration, runs_dir=args.runs_dir,
            figures=False if args.no_figures else None, figure_format=args.figure_format,
            log=lambda line: _print(f"{prog}: {line}", sys.stderr), on_start=on_start,
            on_progress=on_progress, viewer=viewer,
        )
    finally:
        if viewer is not None:
            with held():
                viewer.finish(wait=False)
                viewer.close()
    summary = outcome.summary
    if not args.quiet:
        from .report import transport_table

        say(format_summary(summary, outcome.out_dir) + "\n\n" + transport_table(summary))
    if args.compare:
        from .report import comparison_table

        _print("\n" + comparison_table(path, outcome, duration=args.duration), sys.stdout)
    status = summary["status"]
    if status == "diverged":
        return fail(f"the run diverged: {summary['stop_reason']}; partial results in {outcome.out_dir}", EXIT_FAILED)
    if status == "agent_lost":
        return fail(f"{summary['stop_reason']}; every record kept in {outcome.out_dir}", EXIT_FAILED)
    if status == "interrupted":
        _print(f"{prog}: {summary['stop_reason']}; every record kept in {outcome.out_dir}", sys.stderr)
    return outcome.exit_code


def _print(text: str, stream) -> None:
    """Print, unless the reader went away (``formation-agents ... | head``): the run goes on and keeps its files."""
    try:
        print(text, file=stream, flush=True)
    except (BrokenPipeError, OSError, ValueError):
        try:
            stream.close()
        except (OSError, ValueError):
            pass


def _make_certificates(args, fail, say) -> int:
    from .certificates import make_test_ca

    if not args.host:
        return fail("--make-certificates needs at least one --host NAME=ADDRESS[,ADDRESS...]")
    hosts = {}
    for item in args.host:
        name, _, addresses = item.partition("=")
        if not name or not addresses:
            return fail(f"--host {item!r}: expected NAME=ADDRESS[,ADDRESS...]")
        hosts[name] = [a for a in addresses.split(",") if a]
    try:
        folder = make_test_ca(args.make_certificates, hosts)
    except FormationError as error:
        return fail(str(error))
    say(f"formation-agents: CA and certificates for {', '.join(hosts)} in {folder} (copy ca.pem and each host's "
        "NAME.pem, NAME.key to that host; keep ca.key where you sign)")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
