"""``formation-run``: run a scenario file and write its results.

    formation-run SCENARIO [--out DIR] [--duration S] [--no-viz] [--speed F] [--no-browser]
                  [--wait-for-browser S] [--keep-open | --no-keep-open] [--quiet] ...

On a terminal (stdin and stdout are terminals, no ``--quiet``) the live view
is for a person: the page is opened in their browser where a graphical one
can run, the run waits up to ``--wait-for-browser`` s (default
:data:`INTERACTIVE_WAIT`) for the page to connect, streams at real time from
the first frame, and keeps the finished run playing until Ctrl-C. Anywhere
else (a pipe, CI, ``--quiet``) nothing waits: the URL is printed and the run
exits when it is done, unless those flags ask otherwise.

The work is one call of :func:`formation.runner.run_scenario`; this module only
parses arguments, draws progress, drives the live viewer
(:class:`formation.viz.live.LiveView`) and maps outcomes to exit codes:

====  ==========================================================================
code  meaning
====  ==========================================================================
0     the run completed (``summary.json`` says whether it converged)
1     the run diverged (non-finite state, or beyond ``simulation.state_limit``);
      everything computed up to then is written. Also a run that started and
      failed (its results could not be written, say), with one line saying why
2     bad input: invalid scenario, sizes a run cannot hold
      (:class:`~formation.errors.SimulationSizeError`), bad option, output
      directory not empty, another run's, or not writable (one message on
      stderr, nothing simulated)
3     with ``--strict`` only: the run completed but did not converge
130   interrupted by SIGINT (Ctrl-C); the partial results are written (nothing, and no
      output directory, when it came while the run waited for its page)
143   the same for SIGTERM (``kill``, ``timeout``, SLURM, ``docker stop``)
129   the same for SIGHUP (the terminal was closed)
141   the reader of stdout went away (``formation-run ... | head``); files are kept
====  ==========================================================================

A signal that comes while the output directory is written waits until it is
complete (:mod:`formation.signals`); the exit code is then the signal's, and
``summary.json`` says how the run itself ended. Whatever happens, the command
prints one line per error and never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import time
import warnings
from collections.abc import Sequence
from typing import TextIO

from . import __version__
from .arguments import checked_number
from .errors import FormationError, SimulationSizeError, one_line
from .signals import Interrupted, received_signal, stop_on_signals
from .viz import FIGURE_FORMATS, playback_speed
from .viz.server import DEFAULT_HOST  # (the server's own imports, tornado and asyncio, wait for its process)

EXIT_OK = 0
EXIT_DIVERGED = 1
#: a run that started and failed (also 1: it did not complete)
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_NOT_CONVERGED = 3
#: SIGINT's; SIGTERM's and SIGHUP's are 143 and 129 (:attr:`formation.signals.Interrupted.exit_code`)
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141

PROG = "formation-run"

#: ``--engine``'s choices: :data:`formation.runner.ENGINES` (not imported here: the parser stays light;
#: tests/test_cli_help.py holds them equal).
ENGINE_CHOICES = ("auto", "fast", "reference")

#: s a run on a terminal waits for its page before simulating (it starts as soon as the page connects).
INTERACTIVE_WAIT = 10.0


def _seconds(text: str) -> float:
    """A wait in seconds: a number >= 0, or ``inf``."""
    return checked_number(text, float, lambda value: value >= 0, "seconds >= 0 (or 'inf')")


class ProgressBar:
    """A simulate observer that shows the run's progress on ``stream``, drawn by tqdm.

    On a terminal it is tqdm's one-line bar (redrawn at most ``rate`` times a
    second, removed at the end); on a pipe or file (``--progress always``) it
    prints one plain line (tqdm's meter in ASCII) every ``interval`` seconds of
    wall time, so that logs stay readable.
    """

    def __init__(
        self,
        stream: TextIO,
        *,
        terminal: bool,
        rate: float = 10.0,
        interval: float = 1.0,
    ) -> None:
        self.stream = stream
        self.terminal = terminal
        self.period = 1.0 / rate if terminal else interval
        self.samples = 0
        self.duration = 0.0
        self.start_time = time.monotonic()
        self.last = -float("inf")
        self.drawn = False
        self._bar = None
        #: s of simulated time between calls that suffice (see formation.simulation.Observer)
        self.observe_every: float | None = None
        self._next_sample = 0

    def start(self, samples: int, duration: float) -> None:
        """Called once the run is built: ``samples`` control periods over ``duration`` s."""
        self.samples = max(1, samples)
        self.duration = duration
        self.observe_every = 20 * duration / self.samples  # it draws at most every 20th sample
        self.start_time = time.monotonic()
        # A log gets its first line after one interval (counted from the loop's first sample: see __call__).
        self.last = -float("inf") if self.terminal else self.start_time
        if self.terminal:
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.samples,
                unit=" samples",
                unit_scale=True,
                file=self.stream,
                mininterval=self.period,
                leave=False,
                dynamic_ncols=True,
                bar_format="{desc} {percentage:3.0f}%|{bar}| {elapsed}<{remaining}, {rate_fmt}",
            )

    def __call__(self, k: int, t: float, states, torques) -> None:
        if k == 0 and not self.terminal:
            self.last = time.monotonic()  # a log's first line after one interval of the loop itself, not of its set-up
        if not self.samples or k == 0 or (k < self._next_sample and k != self.samples):
            return
        self._next_sample = k + 20
        now = time.monotonic()
        if now - self.last < self.period and k != self.samples:
            return
        self.last = now
        self._draw(k, t, now - self.start_time)

    def _describe(self, t: float) -> str:
        return f"t = {t:.2f}/{self.duration:.2f} s"

    def _draw(self, k: int, t: float, elapsed: float) -> None:
        try:
            if self._bar is not None:
                self._bar.set_description_str(self._describe(t), refresh=False)
                self._bar.update(min(k, self.samples) - self._bar.n)
            else:
                from tqdm import tqdm

                meter = tqdm.format_meter(
                    min(k, self.samples), self.samples, elapsed, prefix=self._describe(t), ascii=True, ncols=100
                )
                self.stream.write("progress " + meter + "\n")
                self.stream.flush()
            self.drawn = True
        except (OSError, ValueError):  # a closed or broken stream must not stop the run
            pass

    def close(self) -> None:
        if self._bar is not None:
            try:
                self._bar.close()  # leave=False: the line is cleared
            except (OSError, ValueError):
                pass
            self._bar = None


def build_parser() -> argparse.ArgumentParser:
    # No meshcat import here: the viewer is loaded only when it is used.
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Run a formation-control scenario (YAML) and write result.npz, summary.json, figures and replay.html.",
        epilog=(
            "exit codes: 0 completed (converged or not, see summary.json), 1 diverged or failed after it "
            "started, 2 bad input (nothing run), 3 not converged (--strict only), 130/143/129 interrupted "
            "by SIGINT/SIGTERM/SIGHUP (partial results written). "
            "The scenario format is documented in docs/scenarios.md."
        ),
    )
    parser.add_argument(
        "scenario",
        nargs="?",
        help="the scenario file (YAML), or the name of a shipped scenario (e.g. 'paper'; --list shows them)",
    )
    parser.add_argument(
        "--out",
        metavar="DIR",
        help="output directory; must not exist or be empty (default: RUNS_DIR/<name>-<timestamp>)",
    )
    parser.add_argument(
        "--runs-dir", metavar="DIR", default="runs", help="parent of default output directories (default: runs)"
    )
    parser.add_argument("--duration", metavar="S", help="override simulation.duration, in seconds")
    viz = parser.add_argument_group(
        "browser view",
        "By default the run streams to a meshcat page served on 127.0.0.1 and prints its URL. On a "
        "terminal it also opens your browser (where a graphical one can run), waits for the page "
        f"(up to {INTERACTIVE_WAIT:g} s), streams at real time and keeps the finished run playing until "
        "Ctrl-C; on a pipe or with --quiet nothing waits. Every run also writes replay.html, which plays offline.",
    )
    viz.add_argument(
        "--no-viz",
        action="store_true",
        help="no live viewer (replay.html is still written); --quiet implies it unless --keep-open",
    )
    viz.add_argument(
        "--speed",
        type=playback_speed,
        default=1.0,
        metavar="F",
        help="playback speed of the live view, simulated s per s (default 1: real time; 'max': as fast as possible)",
    )
    viz.add_argument(
        "--no-browser", action="store_true", help="do not open a browser (the URL is still printed)"
    )
    viz.add_argument(
        "--wait-for-browser",
        type=_seconds,
        metavar="S",
        help=f"before simulating, wait up to S s for a page to connect (it starts as soon as one does; "
        f"'inf': until one does); default {INTERACTIVE_WAIT:g} on a terminal, 0 elsewhere",
    )
    viz.add_argument(
        "--keep-open",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="after the run, keep the viewer up with a replay of the run until Ctrl-C "
        "(default: on a terminal; --no-keep-open: exit when the run is done)",
    )
    viz.add_argument(
        "--viz-host",
        metavar="ADDR",
        default=DEFAULT_HOST,
        help=f"address the viewer listens on (default {DEFAULT_HOST}: loopback only)",
    )
    parser.add_argument("--no-figures", action="store_true", help="do not write the figures")
    parser.add_argument(
        "--figure-format",
        choices=FIGURE_FORMATS,
        help="override outputs.figure_format: svg (default) or png, both drawn by matplotlib in a second "
        "process while the run goes on",
    )
    parser.add_argument(
        "--engine",
        choices=ENGINE_CHOICES,
        default="auto",
        help="auto: the compiled loop when it was built and computes the team (the paper's three "
        "controllers; revolute, prismatic and continuous joints; every edge kind of the scenario format), "
        "else the per-robot path; fast: the compiled loop, or an error saying why not; "
        "reference: always the per-robot path (the readable specification). The same trajectories "
        "to 1e-9; summary.json says which ran",
    )
    parser.add_argument(
        "--progress",
        choices=("auto", "always", "never"),
        default="auto",
        help="progress on stderr: auto (when stdout and stderr are terminals), always, never",
    )
    parser.add_argument(
        "-q", "--quiet", action="store_true", help="print nothing but errors (no progress, no summary table)"
    )
    parser.add_argument(
        "--strict", action="store_true", help="exit with 3 when the run completes without converging"
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="only validate the scenario and build its robots and controller; print the gains "
        "(derived or given), the computed offsets and the stability pre-check; run nothing",
    )
    parser.add_argument(
        "--refuse-unstable",
        action="store_true",
        help="exit with 2 before simulating when the stability pre-check flags a gain beyond its "
        "sampled-data bound at the initial state (default: a warning, and the run goes ahead)",
    )
    parser.add_argument("--list", action="store_true", help="list the shipped scenarios and exit")
    parser.add_argument(
        "--schema", action="store_true", help="print the JSON Schema of scenario files and exit (docs/scenarios.md)"
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    return parser


#: The environment variables that set how many threads OpenBLAS (NumPy's BLAS) starts.
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def _quiet_blas(environ=None) -> bool:
    """Whether NumPy, not yet imported, will start no BLAS thread: one thread, unless the user chose a number.

    A run's linear algebra in Python is on matrices of a few dozen rows (gains,
    pre-checks), which OpenBLAS computes on one thread whatever it starts; the
    threads it starts at import would only keep the helper processes from being
    forked after NumPy (:func:`formation.viz.processes.helper_context`).
    """
    import os

    environ = os.environ if environ is None else environ
    if "numpy" in sys.modules:
        return False
    chosen = [environ[name] for name in BLAS_THREADS if environ.get(name, "").strip()]
    if not chosen:
        environ["OPENBLAS_NUM_THREADS"] = "1"
        return True
    return chosen[0].strip() == "1"


def _isatty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``formation-run``; returns the exit code.

    Called as the command (``argv`` None: the arguments are the process's), the collector runs
    less often (:mod:`formation.collector`; its forked helper processes inherit it), and the process ends when this returns: every
    object still tracked by the garbage collector is then frozen (``gc.freeze``), so that the
    interpreter's final collections do not trace what is freed anyway (80-90 ms of the paper's
    1 s command on two cores, measured alternating with and without). Called with ``argv``
    (tests, other Python code), the collector is left as it is.
    """
    if argv is None:
        from .collector import use_process_thresholds

        use_process_thresholds()
    try:
        with _one_line_warnings(sys.stderr), stop_on_signals():
            return _main(argv)
    except BrokenPipeError:
        # The reader of our output went away (`formation-run ... | head`): what the run wrote to its
        # output directory is kept; stop printing quietly, as Python's docs advise, with the status
        # a shell gives a process killed by SIGPIPE.
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    finally:
        if argv is None:
            import gc

            gc.freeze()


@contextlib.contextmanager
def _one_line_warnings(stream: TextIO):
    """Warnings as one line each, ``formation-run: warning: <message>`` (no source line after it).

    Python's default format names the file and line that warned and prints that
    line of source: noise for a user of the command, who needs the message only.
    """
    previous = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        text = " ".join(str(message).split())  # one line, whatever the message holds
        name = "" if category in (UserWarning, Warning) else f" ({category.__name__})"
        try:
            print(f"{PROG}: warning{name}: {text}", file=file or stream, flush=True)
        except (OSError, ValueError):
            pass

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = previous


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse: --help (0) or a usage error (2)
        return int(exit_.code or 0)
    if args.list:
        return _list_scenarios(sys.stdout)
    if args.schema:
        from .scenario.schema import schema_json

        print(schema_json(), file=sys.stdout)
        return EXIT_OK
    if args.scenario is None:
        parser.print_usage(sys.stderr)
        print(f"{PROG}: error: a scenario is required (a YAML file or a shipped name; --list shows them)", file=sys.stderr)
        return EXIT_BAD_INPUT

    stdout, stderr = sys.stdout, sys.stderr
    # SIGINT, SIGTERM and SIGHUP stop the run and keep its partial results (main(): formation.signals)
    progress = _Progress()

    def fail(message: str, code: int = EXIT_BAD_INPUT) -> int:
        _say(f"{PROG}: error: {message}", stderr)
        return code

    def note(message: str) -> None:
        if not args.quiet:
            print(f"{PROG}: note: {message}", file=stderr, flush=True)

    # A person at a terminal watches; a pipe, CI or --quiet never waits.
    interactive = not args.quiet and _isatty(sys.stdin) and _isatty(stdout)
    keep_open = interactive if args.keep_open is None else args.keep_open
    wait_for_browser = (
        args.wait_for_browser if args.wait_for_browser is not None else (INTERACTIVE_WAIT if interactive else 0.0)
    )
    open_page = interactive and not args.no_browser

    live = None
    # The helper processes start now and import matplotlib and meshcat while this one builds and simulates
    # (formation.viz.figure_worker, formation.viz.replay_worker); run_scenario stops the figures' if the
    # scenario draws none. They are forked (formation.viz.processes): after NumPy and Pinocchio are imported
    # here when BLAS starts no thread (_quiet_blas), so that they share those pages instead of importing
    # them again (a third of a second of CPU on two cores), else before.
    figure_worker = replay_worker = None
    after_imports = argv is None and _quiet_blas()
    if after_imports:
        import numpy  # noqa: F401 - imported to be shared by the helpers
    if not (args.check or args.no_figures):
        from .viz.figure_worker import FigureWorker

        figure_worker = FigureWorker.start_if_wanted()
    if after_imports:
        import pinocchio  # noqa: F401 - the replay's too (the figures' need none: they start sooner)
    if not args.check:
        from .viz.replay_worker import ReplayWorker

        replay_worker = ReplayWorker.start_if_wanted()
    from . import compiled

    # "compiling generated dynamics for <robot> (once)": a note, silent with --quiet; put back when this call
    # returns (main() may be called in a process that goes on, whose stderr this note may no longer reach)
    previous_notice, compiled.compile_notice = compiled.compile_notice, note
    try:
        from .runner import run_scenario
        from .scenario import build, load_scenario
        from .shipped import resolve_scenario

        scenario = load_scenario(resolve_scenario(args.scenario))
        if args.duration is not None:
            scenario = scenario.with_duration(args.duration)
        if args.check:
            built = build(scenario)
            if not args.quiet:
                print(
                    f"{args.scenario}: valid; {len(built.robots)} robots, {len(built.graph.edges)} edges, "
                    f"{type(built.controller).__name__}, {built.settings.samples} samples",
                    file=stdout,
                )
                from .scenario.check import check_lines

                for line in check_lines(built):
                    print(line, file=stdout)
            _refuse_unstable(built, args)
            return EXIT_OK

        show_progress = not args.quiet and (
            args.progress == "always"
            or (args.progress == "auto" and _isatty(stdout) and _isatty(stderr))
        )
        bar = ProgressBar(stderr, terminal=_isatty(stderr)) if show_progress else None

        if not args.no_viz and (not args.quiet or keep_open or args.wait_for_browser):
            from .viz.live import LiveView

            def on_url(url: str) -> None:
                print(f"viewer: {url}", file=stdout, flush=True)
                if open_page:
                    from .viz.browser import open_browser

                    if not open_browser(url):
                        note("viewer: no graphical browser here; open the URL above yourself")

            # Started by run_scenario once the scenario is built (bad input starts no server).
            live = LiveView(host=args.viz_host, speed=args.speed, log=note, on_url=on_url)

        def on_start(built, out_dir) -> None:
            progress.out_dir = out_dir
            if live is not None and live.stream is not None and wait_for_browser > 0:
                # Hold the run (not a race against the page load): it starts when the page connects.
                shown = "until a page connects" if math.isinf(wait_for_browser) else f"up to {wait_for_browser:g} s"
                try:  # (the note inside: a Ctrl-C right after it is still one "while waiting")
                    note(f"viewer: waiting {shown} for the page (--wait-for-browser 0: start at once)")
                    connected = live.wait_for_browser(wait_for_browser)
                except KeyboardInterrupt as interrupt:  # (run_scenario removes the folder it made: nothing was computed)
                    raise _InterruptedBeforeRun(_exit_code(interrupt)) from None
                if connected:
                    print("viewer: page connected; streaming at real time", file=stdout, flush=True)
                else:
                    note("viewer: no page connected; running anyway")
            if not args.quiet:
                print(
                    f"{PROG}: {scenario.name}: {built.settings.duration:g} s at "
                    f"{1e3 * built.settings.control_period:g} ms, {type(built.controller).__name__} -> {out_dir}",
                    file=stdout,
                    flush=True,
                )
            if bar is not None:
                bar.start(built.settings.samples, built.settings.duration)
            progress.started = True

        def on_built(built) -> None:
            # before the output directory, the viewer and the simulation: say what the pre-check found
            for violation in built.gains.violations if built.gains is not None else ():
                print(f"{PROG}: warning: stability pre-check: {violation.message}", file=stderr, flush=True)
            if built.gains is not None and built.gains.precheck != "done":
                print(f"{PROG}: warning: {built.gains.precheck}", file=stderr, flush=True)
            _refuse_unstable(built, args)

        try:
            outcome = run_scenario(
                scenario,
                args.out,
                figures=False if args.no_figures else None,
                figure_format=args.figure_format,
                observers=[bar] if bar is not None else [],
                runs_dir=args.runs_dir,
                on_start=on_start,
                viewer=live,
                replay=True,
                on_note=note,
                engine=args.engine,
                on_built=on_built,
                figure_worker=figure_worker,
                replay_worker=replay_worker,
            )
        finally:
            if bar is not None:
                bar.close()
        code = _report(outcome, args, stdout, fail)
        if live is not None and live.started:
            _after_run(live, outcome, args, stdout, note, keep_open=keep_open)
        return code
    except SimulationSizeError as error:  # (raised before anything is allocated, also once the run is set up)
        return fail(str(error))
    except FormationError as error:
        return fail(str(error), EXIT_FAILED if progress.started else EXIT_BAD_INPUT)
    except _InterruptedBeforeRun as interrupted:
        _say(f"{PROG}: interrupted while waiting for the page; nothing was simulated or written", stderr)
        return interrupted.exit_code
    except KeyboardInterrupt as interrupt:
        _say(f"{PROG}: {progress.interrupted(interrupt)}", stderr)
        return _exit_code(interrupt)
    except Exception as error:  # a defect, not the input's fault as far as we know: one line all the same
        return fail(
            f"unexpected {type(error).__name__}: {one_line(error)}",
            EXIT_FAILED if progress.started else EXIT_BAD_INPUT,
        )
    finally:
        compiled.compile_notice = previous_notice
        if live is not None:
            live.close()
        for helper in (figure_worker, replay_worker):
            if helper is not None:
                helper.close()


def _refuse_unstable(built, args) -> None:
    """``--refuse-unstable``: a FormationError (exit 2, nothing run or written) when the pre-check flagged margins."""
    violations = built.gains.violations if built.gains is not None else []
    if args.refuse_unstable and violations:
        from .scenario.resolve_gains import UnstableGainsError

        raise UnstableGainsError(
            f"the stability pre-check flagged {len(violations)} gain{'s' if len(violations) != 1 else ''} outside "
            "the sampled-data bounds at the initial state (see the warnings above, or --check); "
            "--refuse-unstable: nothing was run"
        )


def _precheck_pointer(summary: dict) -> str:
    """What a divergence message adds about the pre-check: the margins it flagged, or that it found none."""
    check = summary.get("stability_check") or {}
    flagged = len(check.get("violations") or [])
    if not check.get("checked", False):
        return " (the stability pre-check could not run: see summary.json stability_check)"
    if flagged:
        return (
            f" (the stability pre-check flagged {flagged} margin{'s' if flagged != 1 else ''} before the run: "
            "see above / summary.json stability_check)"
        )
    return " (the stability pre-check found no margin violated at the initial state: look at the motion away from it)"


class _InterruptedBeforeRun(Exception):
    """A stop signal while the run waited for its page: nothing had been simulated."""

    def __init__(self, exit_code: int) -> None:
        super().__init__(exit_code)
        self.exit_code = exit_code


class _Progress:
    """How far a run got, for the line that ends it: simulating (``started``), into which folder."""

    def __init__(self) -> None:
        self.started = False
        self.out_dir = None

    def interrupted(self, interrupt: KeyboardInterrupt) -> str:
        """The line for a stop signal that ``run_scenario`` raised (one that came after the run's loop)."""
        by = _signal_name(interrupt)
        if self.out_dir is not None and (self.out_dir / "summary.json").is_file():
            return f"interrupted by {by} while the results were written; they were written in full to {self.out_dir}"
        if self.started:
            return f"interrupted by {by}; nothing was written"
        return f"interrupted by {by} before the run; nothing was simulated or written"


def _say(line: str, stream: TextIO) -> None:
    """The line that ends a run; a stream that is gone (the terminal closed: SIGHUP) must not change the exit code."""
    try:
        print(line, file=stream, flush=True)
    except (OSError, ValueError):
        pass


def _signal_name(interrupt: KeyboardInterrupt) -> str:
    return interrupt.name if isinstance(interrupt, Interrupted) else "SIGINT"


def _exit_code(interrupt: KeyboardInterrupt) -> int:
    """128 + the signal's number (a plain KeyboardInterrupt: SIGINT's, 130)."""
    return interrupt.exit_code if isinstance(interrupt, Interrupted) else EXIT_INTERRUPTED


def _list_scenarios(stdout: TextIO) -> int:
    """``--list``: each shipped scenario's name, its file and the first line of its header comment."""
    from .shipped import shipped_scenarios

    scenarios = shipped_scenarios()
    width = max((len(name) for name in scenarios), default=0)
    for name, path in scenarios.items():
        print(f"{name:<{width}}  {_headline(path)}", file=stdout)
    print(f"\n{len(scenarios)} shipped scenarios; run one with `{PROG} NAME`, copy one from {next(iter(scenarios.values())).parent if scenarios else '?'}", file=stdout)
    return EXIT_OK


def _headline(path) -> str:
    """The first comment line of a scenario file, without its ``#``."""
    try:
        with open(path, encoding="utf-8") as handle:
            for line in handle:
                text = line.strip()
                if text.startswith("#") and text.strip("# ") and not text.startswith("# yaml-language-server"):
                    return text.lstrip("# ").strip()
                if text and not text.startswith("#"):
                    break
    except OSError:
        pass
    return ""


def _report(outcome, args, stdout: TextIO, fail) -> int:
    """Print the summary table; the exit code of the run."""
    from .runner import format_summary

    summary = outcome.summary
    if not args.quiet:
        print(format_summary(summary, outcome.out_dir), file=stdout, flush=True)
    lost = (summary.get("margins_along_run") or {}).get("first_lost")
    if lost is not None:  # (the pre-check's bounds, evaluated along the motion: formation/run_margins.py)
        print(f"{PROG}: warning: {lost['message']}", file=sys.stderr, flush=True)
    if outcome.status == "diverged":
        return fail(
            f"the run diverged: {summary['stop_reason']}; partial results in {outcome.out_dir}{_precheck_pointer(summary)}",
            EXIT_DIVERGED,
        )
    if outcome.status == "interrupted":
        signum = received_signal()
        by = signal.Signals(signum).name if signum is not None else "SIGINT"
        _say(f"{PROG}: interrupted by {by} at t = {summary['stop_time']:.3f} s; partial results in {outcome.out_dir}", sys.stderr)
        return 128 + signum if signum is not None else EXIT_INTERRUPTED
    if args.strict and not outcome.converged:
        return fail("the run completed but did not converge (--strict)", EXIT_NOT_CONVERGED)
    return EXIT_OK


def _after_run(live, outcome, args, stdout: TextIO, note, *, keep_open: bool) -> None:
    """Finish the stream (playing it out if a browser watches); with ``keep_open``, replay until Ctrl-C."""
    try:
        stats = live.finish(wait=None if outcome.status != "interrupted" else False)
        late = 0 if stats is None else stats.dropped + (stats.skipped if math.isfinite(args.speed) else 0)
        if late:
            note(
                f"viewer: {stats.sent} frames shown, {late} dropped "
                "(the viewer could not keep up; the simulation was not slowed)"
            )
        if keep_open and outcome.status != "interrupted":
            frames = live.show_replay(outcome.result)
            print(
                f"viewer: {live.url} replays the finished run ({frames} frames, looping); Ctrl-C to stop",
                file=stdout,
                flush=True,
            )
            live.serve_forever()
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    sys.exit(main())
