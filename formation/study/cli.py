"""``formation-study``: run a study file on Dask and write its table.

    formation-study STUDY.yaml [--out DIR] [--scheduler ADDRESS] [--workers N] [--quiet] [--check]

Exit codes, as ``formation-run``'s:

====  ==========================================================================
code  meaning
====  ==========================================================================
0     every point has its row (diverged and failed runs are rows too)
1     the study started and failed (its folder cannot be written, say), with
      one line saying why
2     bad input: the study, one of its points or the base scenario is invalid
      (one message naming the file, the key path and what was expected;
      nothing runs), the scheduler cannot be reached, a bad option
130   interrupted by SIGINT (Ctrl-C): the finished rows are kept (rows.jsonl,
      results.parquet); running the same command again runs only the rest
143   the same for SIGTERM (``kill``, ``timeout``, SLURM, ``docker stop``)
129   the same for SIGHUP (the terminal was closed)
====  ==========================================================================

A signal that comes while the table is written waits until it is complete
(:mod:`formation.signals`). Never a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

from ..arguments import checked_number
from ..errors import FormationError, one_line
from ..signals import Interrupted, stop_on_signals

PROG = "formation-study"
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
#: SIGINT's; SIGTERM's and SIGHUP's are 143 and 129 (:attr:`formation.signals.Interrupted.exit_code`)
EXIT_INTERRUPTED = 130


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Run a study (sweep, Monte Carlo or gain tuning of a scenario) on Dask; see docs/studies.md. "
        "Each point runs on the study file's engine (engine: auto, fast or reference, as formation-run's "
        "--engine; default auto: the compiled loop where it computes the team, else the per-robot path).",
        epilog="exit codes: 0 done, 1 failed after it started, 2 bad input (nothing run), 130/143/129 interrupted "
        "by SIGINT/SIGTERM/SIGHUP (finished rows kept; rerun to resume). See docs/studies.md.",
    )
    parser.add_argument("study", nargs="?", help="the study file (YAML)")
    parser.add_argument("--out", metavar="DIR", help="the study folder (default runs/study-<name>); rerunning into it runs only the missing points")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://127.0.0.1:8786 (default: a local cluster)")
    parser.add_argument("--workers", metavar="N", type=_positive_int, help="worker processes of the local cluster (default one per core); with --scheduler, wait for N workers")
    parser.add_argument("--quiet", action="store_true", help="no progress, only the final report")
    parser.add_argument("--schema", action="store_true", help="print the JSON Schema of study files and exit (docs/studies.md)")
    parser.add_argument(
        "--check", action="store_true",
        help="only validate the study, its scenario and every point (and build the first); run and write nothing",
    )
    return parser


def _positive_int(text: str) -> int:
    return checked_number(text, int, lambda value: value >= 1, "a positive integer")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``formation-study``; returns the exit code.

    SIGINT, SIGTERM and SIGHUP stop the study and keep its finished rows (:func:`formation.signals.stop_on_signals`).
    """
    with stop_on_signals():
        return _main(argv)


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    stdout, stderr = sys.stdout, sys.stderr

    def fail(message: str, code: int = EXIT_BAD_INPUT) -> int:
        _say(f"{PROG}: error: {message}", stderr)
        return code

    if args.schema:
        import json

        from .spec import study_schema

        print(json.dumps(study_schema(), indent=2, ensure_ascii=False), file=stdout)
        return EXIT_OK
    if args.study is None:
        return fail("a study file is required (docs/studies.md)")

    try:
        from . import StudyReport, load_study, run_study
        from .run import check_study
    except ImportError as error:  # pragma: no cover - the extra is not installed
        return fail(f"{error}; install the study extra: pip install 'formation[study]'")
    report = StudyReport()
    try:
        spec = load_study(args.study)
        if args.check:
            print(f"{args.study}: {check_study(spec)}", file=stdout)
            return EXIT_OK
        table = run_study(
            spec,
            out=args.out,
            scheduler=args.scheduler,
            workers=args.workers,
            progress=not args.quiet,
            report=report,
            on_note=lambda message: print(f"{PROG}: {message}", file=stderr, flush=True),
        )
    except FormationError as error:
        return fail(str(error), EXIT_FAILED if report.started else EXIT_BAD_INPUT)
    except KeyboardInterrupt as interrupt:
        code = interrupt.exit_code if isinstance(interrupt, Interrupted) else EXIT_INTERRUPTED
        by = f" by {interrupt.name}" if isinstance(interrupt, Interrupted) and interrupt.name != "SIGINT" else ""
        if report.record and not report.record.get("interrupted"):  # it came while the finished study's table was written
            _say(f"{PROG}: interrupted{by} while the table was written; it was written in full to {report.out_dir}", stderr)
            return code
        done = report.record.get("points", 0) - report.record.get("statuses", {}).get("missing", 0) if report.record else 0
        _say(
            f"{PROG}: interrupted{by}; {done} rows kept in {report.out_dir} (run the same command again to run only the rest)",
            stderr,
        )
        return code
    except Exception as error:  # a defect, not the input's fault as far as we know: one line all the same
        return fail(f"unexpected {type(error).__name__}: {one_line(error)}", EXIT_FAILED if report.started else EXIT_BAD_INPUT)
    print(format_report(table, spec, report), file=stdout)
    return EXIT_OK


def _say(line: str, stream) -> None:
    """The line that ends a study; a stream that is gone (the terminal closed: SIGHUP) must not change the exit code."""
    try:
        print(line, file=stream, flush=True)
    except (OSError, ValueError):
        pass


def format_report(table, spec, report) -> str:
    """The short report printed at the end: counts, the converged share, metric quantiles, fitted slopes, best trials."""
    lines = [f"study      {spec.name}  ({spec.scenario_file})"]
    statuses = ", ".join(f"{count} {status}" for status, count in report.record.get("statuses", {}).items())
    lines.append(f"runs       {len(table)} points: {statuses}; {report.ran} run now, {report.reused} already in the folder")
    if len(table):
        share = table["converged"].mean()
        lines.append(f"converged  {int(table['converged'].sum())} of {len(table)} ({100 * share:.1f} %)")
    completed = table[table["status"] == "completed"]
    for metric in spec.metrics:
        try:
            values = completed[metric].astype(float)
        except (TypeError, ValueError):
            continue
        values = values[values.map(math.isfinite)]
        if len(values):
            q = values.quantile([0.0, 0.5, 0.9, 1.0]).tolist()
            lines.append(f"{metric}: min {q[0]:.3e}, median {q[1]:.3e}, 90 % {q[2]:.3e}, max {q[3]:.3e}")
    for fit in report.fits:
        group = f" ({fit['by']} = {fit['group']})" if fit["by"] else ""
        if math.isfinite(fit["slope"]):
            lines.append(f"slope      {fit['y']} vs {fit['x']}{group}: {fit['slope']:.3f} (log-log fit over {fit['points']} points)")
        else:
            lines.append(f"slope      {fit['y']} vs {fit['x']}{group}: not fitted ({fit['points']} completed runs with a positive value; 2 needed)")
    for best in report.best:
        values = ", ".join(f"{k} = {v:.4g}" for k, v in best["values"].items())
        params = ", ".join(f"{k} = {v:.4g}" for k, v in best["params"].items())
        lines.append(f"best       trial {best['trial']}: {values}; {params} -> {best['file']}")
    lines.append(f"output     {report.out_dir}")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
