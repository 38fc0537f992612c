"""Run every benchmark and write ``benchmarks/results.md``: today's figures and the machine they came from.

    python -m benchmarks            # every benchmark, as each script runs by default (tens of minutes)
    python -m benchmarks --quick    # smaller sizes and fewer repeats (a few minutes): a smoke run
    python -m benchmarks --only bench_cli bench_formation --out /tmp/results.md

Each ``benchmarks/bench_*.py`` runs in its own process, one after the other,
from the repository's root; its output goes into the page unchanged, with its
command, exit status and wall time. The page opens with a description of the
machine taken here (CPU model, cores this process may use, memory, the load
average before and after each benchmark, Python, the versions of the
libraries that the figures depend on, the compiler): the figures mean
something only beside it. A benchmark whose requirement is missing (MuJoCo
for ``bench_mujoco.py``, valgrind for ``bench_instructions.py``) is listed as
skipped, with the reason. A script found here that this file does not know
runs with its defaults, in both modes; ``--quick`` skips ``bench_instructions.py``.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import importlib.util
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


@dataclass(frozen=True)
class Benchmark:
    """One script, its arguments in quick mode, and what it needs to run."""

    script: str
    quick: tuple[str, ...] = ()
    module: str | None = None  #: a Python module it needs (``pip install -e '.[bench]'``)
    program: str | None = None  #: a program it needs on the PATH
    not_quick: str | None = None  #: why quick mode skips it (it has no smaller run)

    def missing(self, quick: bool = False) -> str | None:
        if quick and self.not_quick:
            return self.not_quick
        if self.module and importlib.util.find_spec(self.module) is None:
            return f"needs the Python module {self.module} (pip install -e '.[bench]')"
        if self.program and shutil.which(self.program) is None:
            return f"needs {self.program} on the PATH"
        return None


#: The benchmarks in the order they run (the quick ones first), with their quick-mode arguments.
KNOWN = (
    Benchmark("bench_cli.py", ("--runs", "1", "--scenarios", "paper")),
    Benchmark("bench_formation.py", ("--sizes", "50", "--repeat", "1", "--repeat-trees", "1")),
    Benchmark("bench_codegen.py", ("--calls", "20000", "--repeat", "1")),
    Benchmark("bench_frame_pose.py", ("--reference-duration", "1", "--reference-repeat", "1", "--repeat", "1")),
    Benchmark("bench_threads.py", ("--sizes", "500", "--repeat", "1", "--window", "1")),
    Benchmark("bench_mujoco.py", ("--sizes", "5", "500", "--repeat", "1"), module="mujoco"),
    Benchmark("bench_study.py", ("--points", "6", "--duration", "2", "--samples", "60", "--rounds", "1", "--moving-points", "3")),
    Benchmark("bench_agents.py", ("--round-trips", "200", "--seconds", "1", "--periods", "10,4")),
    Benchmark(
        "bench_instructions.py", program="valgrind",
        not_quick="not in quick mode: with fewer samples than its defaults callgrind's report names no "
        "Kernel::run to count, and its defaults take minutes under valgrind",
    ),
)


def benchmarks() -> list[Benchmark]:
    """The known benchmarks that exist here, then any other ``bench_*.py`` (run with its defaults)."""
    present = {path.name for path in HERE.glob("bench_*.py")}
    known = [b for b in KNOWN if b.script in present]
    others = [Benchmark(name) for name in sorted(present - {b.script for b in KNOWN})]
    return known + others


def _first(path: str, prefix: str) -> str:
    try:
        for line in Path(path).read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith(prefix):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def _memory() -> str:
    fields = {}
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            key, _, value = line.partition(":")
            fields[key] = int(value.split()[0]) * 1024
    except (OSError, ValueError, IndexError):
        return "unknown"
    gib = 2**30
    return f"{fields.get('MemTotal', 0) / gib:.1f} GiB, {fields.get('MemAvailable', 0) / gib:.1f} GiB available"


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _compiler() -> str:
    for name in ("c++", "g++", "cc"):
        if shutil.which(name):
            out = subprocess.run([name, "--version"], capture_output=True, text=True).stdout
            return out.splitlines()[0] if out else name
    return "none found"


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f}"


def machine() -> list[tuple[str, str]]:
    """What the figures were measured on, as (item, value) rows."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    native = subprocess.run(
        [sys.executable, "-c", "from formation.native import native_available; print(native_available())"],
        capture_output=True, text=True, cwd=ROOT,
    ).stdout.strip() or "unknown"
    libraries = ", ".join(
        f"{name} {_version(name)}" for name in ("formation", "pin", "numpy", "casadi", "dask", "mujoco", "numba")
    )
    return [
        ("CPU", _first("/proc/cpuinfo", "model name")),
        ("cores", f"{os.cpu_count()} online, {usable} usable by this process"),
        ("memory", _memory()),
        ("system", f"{platform.system()} {platform.release()} ({platform.machine()})"),
        ("Python", f"{platform.python_implementation()} {platform.python_version()}"),
        ("libraries", libraries),
        ("compiler", _compiler()),
        ("compiled loop built", native),
    ]


def run(benchmark: Benchmark, quick: bool, timeout: float) -> dict:
    """Run one benchmark script and collect what the page shows of it."""
    command = [sys.executable, f"benchmarks/{benchmark.script}", *(benchmark.quick if quick else ())]
    entry = {"benchmark": benchmark, "command": " ".join(["python", *command[1:]]), "load_before": _load()}
    reason = benchmark.missing(quick)
    if reason is not None:
        entry.update(status="skipped", reason=reason, output="", seconds=0.0, load_after=entry["load_before"])
        return entry
    start = time.perf_counter()
    try:
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
        output, status = done.stdout + (("\n" + done.stderr) if done.returncode else ""), f"exit {done.returncode}"
    except subprocess.TimeoutExpired as expired:
        output = (expired.stdout or b"").decode(errors="replace") if isinstance(expired.stdout, bytes) else (expired.stdout or "")
        status = f"stopped after {timeout:g} s"
    entry.update(status=status, output=output.rstrip(), seconds=time.perf_counter() - start, load_after=_load())
    return entry


def _summary(path: Path) -> str:
    """The first line of a script's docstring: what it measures."""
    import ast

    try:
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
    except (OSError, SyntaxError):
        return ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def page(entries: list[dict], rows: list[tuple[str, str]], quick: bool, started: datetime.datetime) -> str:
    mode = "quick mode (`python -m benchmarks --quick`: smaller sizes, fewer repeats)" if quick else "`python -m benchmarks`"
    lines = [
        "# Benchmark results",
        "",
        f"Written by {mode} on {started:%Y-%m-%d} from {started:%H:%M} (local time). Run it again to",
        "replace this page; what each benchmark measures and how to read it is in",
        "`benchmarks/README.md`. Wall times move with the machine's load (below, before and after",
        "each benchmark); the ratios each script prints are measured within its own run.",
        "",
        "## The machine",
        "",
        "| | |",
        "| --- | --- |",
        *[f"| {key} | {value} |" for key, value in rows],
        "",
        "| benchmark | status | wall time | load before | load after |",
        "| --- | --- | --- | --- | --- |",
    ]
    for entry in entries:
        lines.append(
            f"| `{entry['benchmark'].script}` | {entry['status']} "
            f"| {entry['seconds']:.0f} s | {entry['load_before']} | {entry['load_after']} |"
        )
    for entry in entries:
        script = entry["benchmark"].script
        lines += ["", f"## {script}", "", _summary(HERE / script), "", f"    {entry['command']}", ""]
        if entry["status"] == "skipped":
            lines.append(f"Skipped: {entry['reason']}.")
            continue
        lines += ["```text", entry["output"] or "(no output)", "```"]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes and fewer repeats (a smoke run)")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="these benchmarks only (bench_cli or bench_cli.py)")
    parser.add_argument("--out", type=Path, default=HERE / "results.md", help="the page to write (default benchmarks/results.md)")
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds one benchmark may take (default 3600)")
    args = parser.parse_args(argv)
    chosen = benchmarks()
    if args.only:
        wanted = {name if name.endswith(".py") else f"{name}.py" for name in args.only}
        unknown = wanted - {b.script for b in chosen}
        if unknown:
            parser.error(f"unknown benchmark {sorted(unknown)}; valid: {[b.script[:-3] for b in chosen]}")
        chosen = [b for b in chosen if b.script in wanted]
    started = datetime.datetime.now()
    rows = machine()
    entries = []
    for benchmark in chosen:
        print(f"benchmarks: {benchmark.script} ...", file=sys.stderr, flush=True)
        entry = run(benchmark, args.quick, args.timeout)
        print(f"benchmarks: {benchmark.script}: {entry['status']} in {entry['seconds']:.0f} s", file=sys.stderr, flush=True)
        entries.append(entry)
    args.out.write_text(page(entries, rows, args.quick, started), encoding="utf-8")
    print(f"benchmarks: wrote {args.out}", file=sys.stderr)
    return 0 if all(e["status"] in ("exit 0", "skipped") for e in entries) else 1


if __name__ == "__main__":
    sys.exit(main())
