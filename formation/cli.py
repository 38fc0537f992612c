"""``formation-run``: run a scenario file and write its results.

    formation-run SCENARIO [--out DIR] [--duration S] [--no-viz] [--speed F] [--keep-open] [--quiet] ...

The work is one call of :func:`formation.runner.run_scenario`; this module only
parses arguments, draws progress, drives the live viewer
(:class:`formation.viz.live.LiveView`) and maps outcomes to exit codes:

====  ==========================================================================
code  meaning
====  ==========================================================================
0     the run completed (``summary.json`` says whether it converged)
1     the run diverged (non-finite state, or beyond ``simulation.state_limit``);
      everything computed up to then is written
2     bad input: invalid scenario, bad option, output directory not empty
      (one message on stderr, nothing simulated)
3     with ``--strict`` only: the run completed but did not converge
130   interrupted (SIGINT / Ctrl-C); the partial results are written
====  ==========================================================================
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import TextIO

from . import __version__
from .errors import FormationError
from .viz import playback_speed

EXIT_OK = 0
EXIT_DIVERGED = 1
EXIT_BAD_INPUT = 2
EXIT_NOT_CONVERGED = 3
EXIT_INTERRUPTED = 130

PROG = "formation-run"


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
        # A log gets its first line after one interval.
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
    from .viz.server import DEFAULT_HOST

    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Run a formation-control scenario (YAML) and write result.npz, summary.json and figures.",
        epilog=(
            "exit codes: 0 completed (converged or not, see summary.json), 1 diverged, "
            "2 bad input, 3 not converged (--strict only), 130 interrupted. "
            "The scenario format is documented in docs/scenarios.md."
        ),
    )
    parser.add_argument("scenario", help="the scenario file (YAML)")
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
        "By default the run streams to a meshcat page served on 127.0.0.1 (its URL is printed; "
        "nothing waits for a browser). Every run also writes replay.html, which plays offline.",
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
        "--keep-open",
        action="store_true",
        help="after the run, keep the viewer up with a replay of the run until Ctrl-C",
    )
    viz.add_argument(
        "--viz-host",
        metavar="ADDR",
        default=DEFAULT_HOST,
        help=f"address the viewer listens on (default {DEFAULT_HOST}: this machine only)",
    )
    parser.add_argument("--no-figures", action="store_true", help="do not write the PNG figures")
    parser.add_argument(
        "--engine",
        choices=("auto", "fast", "reference"),
        default="auto",
        help="auto: the fast path when the team qualifies (joint synchronisation edges; compiled "
        "when formation._native was built, else batched NumPy for identical robots), else the "
        "per-robot path; reference: always the per-robot path",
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
        help="only validate the scenario and build its robots and controller; run nothing",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    return parser


def _isatty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``formation-run``; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse: --help (0) or a usage error (2)
        return int(exit_.code or 0)

    stdout, stderr = sys.stdout, sys.stderr
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C (or kill -INT) must stop the run and keep its partial results even when
        # started from a shell that ignores SIGINT in background jobs.
        signal.signal(signal.SIGINT, signal.default_int_handler)

    def fail(message: str, code: int = EXIT_BAD_INPUT) -> int:
        print(f"{PROG}: error: {message}", file=stderr)
        return code

    def note(message: str) -> None:
        if not args.quiet:
            print(f"{PROG}: note: {message}", file=stderr, flush=True)

    live = None
    try:
        from .runner import run_scenario
        from .scenario import build, load_scenario

        scenario = load_scenario(args.scenario)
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
            return EXIT_OK

        show_progress = not args.quiet and (
            args.progress == "always"
            or (args.progress == "auto" and _isatty(stdout) and _isatty(stderr))
        )
        bar = ProgressBar(stderr, terminal=_isatty(stderr)) if show_progress else None

        if not args.no_viz and (not args.quiet or args.keep_open):
            from .viz.live import LiveView

            # Started by run_scenario once the scenario is built (bad input starts no server).
            live = LiveView(
                host=args.viz_host,
                speed=args.speed,
                log=note,
                on_url=lambda url: print(f"viewer: {url}", file=stdout, flush=True),
            )

        def on_start(built, out_dir) -> None:
            if not args.quiet:
                print(
                    f"{PROG}: {scenario.name}: {built.settings.duration:g} s at "
                    f"{1e3 * built.settings.control_period:g} ms, {type(built.controller).__name__} -> {out_dir}",
                    file=stdout,
                    flush=True,
                )
            if bar is not None:
                bar.start(built.settings.samples, built.settings.duration)

        try:
            outcome = run_scenario(
                scenario,
                args.out,
                figures=False if args.no_figures else None,
                observers=[bar] if bar is not None else [],
                runs_dir=args.runs_dir,
                on_start=on_start,
                viewer=live,
                replay=True,
                on_note=note,
                engine=args.engine,
            )
        finally:
            if bar is not None:
                bar.close()
        code = _report(outcome, args, stdout, fail)
        if live is not None and live.started:
            _after_run(live, outcome, args, stdout, note)
        return code
    except FormationError as error:
        return fail(str(error))
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=stderr)
        return EXIT_INTERRUPTED
    finally:
        if live is not None:
            live.close()


def _report(outcome, args, stdout: TextIO, fail) -> int:
    """Print the summary table; the exit code of the run."""
    from .runner import format_summary

    summary = outcome.summary
    if not args.quiet:
        print(format_summary(summary, outcome.out_dir), file=stdout, flush=True)
    if outcome.status == "diverged":
        return fail(f"the run diverged: {summary['stop_reason']}; partial results in {outcome.out_dir}", EXIT_DIVERGED)
    if outcome.status == "interrupted":
        print(
            f"{PROG}: interrupted at t = {summary['stop_time']:.3f} s; partial results in {outcome.out_dir}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    if args.strict and not outcome.converged:
        return fail("the run completed but did not converge (--strict)", EXIT_NOT_CONVERGED)
    return EXIT_OK


def _after_run(live, outcome, args, stdout: TextIO, note) -> None:
    """Finish the stream (playing it out if a browser watches); with --keep-open, replay until Ctrl-C."""
    try:
        stats = live.finish(wait=None if outcome.status != "interrupted" else False)
        late = 0 if stats is None else stats.dropped + (stats.skipped if math.isfinite(args.speed) else 0)
        if late:
            note(
                f"viewer: {stats.sent} frames shown, {late} dropped "
                "(the viewer could not keep up; the simulation was not slowed)"
            )
        if args.keep_open and outcome.status != "interrupted":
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
