"""The compiled loop under AddressSanitizer and UndefinedBehaviorSanitizer: its error paths and a run of each law.

``python benchmarks/sanitize.py`` (a few minutes, most of it the build):

1. builds ``formation/kernel/binding.cpp`` with ``-fsanitize=address,undefined``
   (``-O1``, line tables, the setup's include folders and OpenMP) into a
   temporary folder, never over the installed ``formation._native``;
2. runs two children of this Python with the sanitizers' runtime preloaded and
   that build in place of ``formation._native``:

   * **paths**: sizes past the loop's integers and the reproducers that crashed
     it (a message or state delay of 10¹² samples on the paper's scenario, a
     record stride of 2³¹, a duration of 10³⁰⁸ s), options of every group with
     wrong sizes, a recording block past any memory; then a short run of each
     shipped controller (regulation, instant and delayed tracking), frame
     position and frame pose edges, a lossy network with sensors, model error,
     on one thread and on two;
   * **allocation**: the paper's run with every allocation over 8 MiB refused
     (``max_allocation_size_mb``): the loop's own allocations fail, and the
     failure must be a ``SimulationSizeError``, not a crash;

3. prints what each child printed and the sanitizers' reports. The exit status
   is 1 if a child failed or a sanitizer reported anything.

``--keep DIR`` builds into DIR (reused when it holds a build) instead of a
temporary folder.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from setup import _include_dirs  # noqa: E402  (the build's own include folders)

#: The child's preamble: the sanitized build as formation._native, whatever is installed.
PREAMBLE = r'''
import importlib.machinery, importlib.util, sys
class _Sanitized:
    def find_spec(self, name, path=None, target=None):
        if name != "formation._native":
            return None
        loader = importlib.machinery.ExtensionFileLoader(name, SANITIZED)
        return importlib.util.spec_from_file_location(name, SANITIZED, loader=loader)
sys.meta_path.insert(0, _Sanitized())
import formation._native
assert formation._native.__file__ == SANITIZED, formation._native.__file__
'''

#: The error paths and a run of each law (its output: one line per case).
PATHS = r'''
import dataclasses

import numpy as np
from formation import native
from formation.errors import FormationError
from formation.fast import FastFormation
from formation.imperfections import Imperfections, Network
from formation.scenario import build, load_scenario
from formation.shipped import resolve_scenario


def run(name, duration, threads=1, world=None, **settings):
    """A shipped scenario on the compiled loop for ``duration`` s (its imperfections, or ``world(built)``)."""
    built = build(load_scenario(resolve_scenario(name)))
    chosen = dataclasses.replace(built.settings, duration=duration, **settings)
    imperfections = built.imperfections if world is None else world(built)
    return FastFormation(built.controller, num_threads=threads).run(chosen, built.initial, (), imperfections)


def delayed(field):
    """A network delaying every edge's messages (or states) by 10¹² samples."""
    return lambda built: Imperfections(network=Network.uniform(len(built.controller.graph.edges), **{field: 10**12}))


def case(label, call):
    try:
        value = call()
    except FormationError as error:
        print(f"{label}: {type(error).__name__}: {error}", flush=True)
    except (ValueError, TypeError, MemoryError, RuntimeError) as error:
        print(f"{label}: {type(error).__name__}: {str(error).splitlines()[0]}", flush=True)
    else:
        print(f"{label}: {value}", flush=True)


# -- the reproducers and sizes past the loop's integers ------------------------------------------
for field in ("message_delay", "state_delay"):
    case(f"paper, {field} 10^12", lambda: run("paper", 0.5, world=delayed(field)).status)
case("paper, record_every 2^31", lambda: run("paper", 0.5, record_every=2**31).time.shape)
case("paper, duration 1e308", lambda: run("paper", 1e308).status)
case("paper, duration 1e12", lambda: run("paper", 1e12).status)
case("paper, 2^31 substeps", lambda: run("paper", 1.0, control_period=1.0, integration_step=2.0**-31).status)
# -- options of every group with wrong sizes ---------------------------------------------------------
dynamics = native.dynamics_from_model(build(load_scenario(resolve_scenario("paper"))).controller.graph.robots["1"].model)
good = dict(
    robots=dict(models=[dynamics, dynamics], base_rotation=np.tile(np.eye(3), (2, 1, 1)), base_translation=np.zeros((2, 3)),
                continuous=np.zeros(4, dtype=np.int64), damping=np.zeros(8), effort_limit=np.ones(4)),
    edges=dict(kinds=["joint_sync"], i=np.array([0]), j=np.array([1]), rows=np.array([2]), frame_i=np.array([-1]),
               frame_j=np.array([-1]), gains=np.zeros(4), parameters=np.zeros(2), parameter_counts=np.array([2]),
               wrap=np.zeros(2, dtype=np.int64)),
    law=dict(tracking=False, leader_stiffness=np.eye(2)), plant=dict(), world=dict())


def team(**changes):
    groups = {group: dict(fields) for group, fields in good.items()}
    for key, value in changes.items():
        group, field = key.split("__")
        groups[group][field] = value
    return native.kernel(native.options("TeamOptions", **{
        g: native.options(f"{g.capitalize()}Options", **f) for g, f in groups.items()}))


for label, changes in {
    "robots.damping short": dict(robots__damping=np.zeros(3)),
    "robots.base_rotation short": dict(robots__base_rotation=np.zeros(5)),
    "edges.rows 2^40": dict(edges__rows=np.array([2**40])),
    "edges.parameter_counts huge": dict(edges__parameter_counts=np.array([2**40])),
    "edges.i out of range": dict(edges__i=np.array([7])),
    "edges.kinds unknown": dict(edges__kinds=["spring"]),
    "edges.frame_i bad": dict(edges__kinds=["frame_position"], edges__parameters=np.array([0.0, 0.0, 0.0, 0.0]),
                              edges__parameter_counts=np.array([4])),
    "law.parent past the robot": dict(law__tracking=True, law__lam=np.eye(2), law__beta=np.zeros(2),
                                      law__epsilon=np.zeros(2), law__parent=np.array([5]), law__parent_edge=np.array([0]),
                                      law__postures=np.zeros(4)),
    "world.message_delay negative": dict(world__message_delay=np.array([-1]), world__state_delay=np.array([0])),
    "plant.substeps 0": dict(plant__substeps=0),
}.items():
    case(label, lambda: team(**changes) and "built")
kernel = team()
arrays = dict(X=np.zeros(8), U=np.zeros(4), R=np.zeros(2), ref_p=np.zeros((3, 2)), ref_v=np.zeros((3, 2)),
              ref_a=np.zeros((3, 2)), rec_k=np.zeros(3, dtype=np.int64), rec_X=np.zeros((3, 8)), rec_U=np.zeros((3, 4)),
              rec_R=np.zeros((3, 2)), rec_V=np.zeros(3), record_every=1)
for label, changes in {
    "run: X float32": dict(X=np.zeros(8, dtype=np.float32)),
    "run: rec_X short": dict(rec_X=np.zeros(5)),
    "run: references ragged": dict(ref_v=np.zeros(5)),
    "run: message_lost short": dict(message_lost=np.zeros(2, dtype=np.int64)),
    "run: 0 threads": dict(threads=0),
    "run: full recording": dict(rec_k=np.zeros(1, dtype=np.int64), rec_X=np.zeros(8), rec_U=np.zeros(4), rec_R=np.zeros(2),
                                rec_V=np.zeros(1)),
}.items():
    def started(changes=changes):
        kernel.start(native.options("RunOptions", **{**arrays, **changes}))
        return kernel.run(0, 3, False)
    case(label, started)
case("run: bad range", lambda: kernel.run(0, 99, False))
case("record block of 2^63 bytes", lambda: native._native.RecordBlock(bytes=2**63, threads=1))
case("record block of 2^64 - 1 bytes", lambda: native._native.RecordBlock(bytes=2**64 - 1, threads=1))
# -- a run of each law, each edge kind, the imperfect world, on one thread and on two ----------------------
for name, duration in (("regulation", 0.3), ("paper_instant", 0.3), ("paper", 0.3), ("frame_offset", 0.2),
                       ("panda_xarm7_pose", 0.1), ("paper_lossy", 0.3), ("ur5_pandas_payload", 0.1), ("kinova_pair", 0.1)):
    for threads in (1, 2):
        case(f"{name} on {threads} thread(s)", lambda: (lambda r: f"{r.status}, {r.time.size} samples, "
                                                        f"q finite {all(np.isfinite(q).all() for q in r.q.values())}")(
            run(name, duration, threads=threads)))
print("paths: done", flush=True)
'''

#: The paper's run with every allocation over 8 MiB refused: the ring of a message delay past a
#: 100 s run holds the run's 100 001 messages (16 MB), and its allocation fails in the loop's start.
ALLOCATION = r'''
import dataclasses
from formation.errors import SimulationSizeError
from formation.fast import FastFormation
from formation.imperfections import Imperfections, Network
from formation.scenario import build, load_scenario
from formation.shipped import resolve_scenario

built = build(load_scenario(resolve_scenario("paper")))
settings = dataclasses.replace(built.settings, duration=100.0, record_every=1000)
world = Imperfections(network=Network.uniform(len(built.controller.graph.edges), message_delay=10**12))
try:
    FastFormation(built.controller).run(settings, built.initial, (), world)
except SimulationSizeError as error:
    print(f"allocation: SimulationSizeError: {error}", flush=True)
else:
    print("allocation: the run went through (nothing was refused)", flush=True)
print("allocation: done", flush=True)
'''


def runtime(name: str) -> str:
    """The path of a sanitizer's runtime library (gcc -print-file-name)."""
    return subprocess.run(["g++", f"-print-file-name={name}"], check=True, capture_output=True, text=True).stdout.strip()


def build(folder: Path) -> Path:
    """The sanitized formation._native in ``folder`` (built there unless already)."""
    import sysconfig

    target = folder / f"_native{sysconfig.get_config_var('EXT_SUFFIX')}"
    if target.exists():
        print(f"sanitize: reusing {target}", flush=True)
        return target
    command = [
        "g++", "-std=c++17", "-O1", "-g1", "-fno-omit-frame-pointer", "-fsanitize=address,undefined",
        "-fno-sanitize-recover=undefined", "-fPIC", "-shared", "-fopenmp", "-fvisibility=hidden",
        "-Wno-deprecated-declarations", *(f"-I{path}" for path in _include_dirs()),
        f"-I{sysconfig.get_paths()['include']}", str(ROOT / "formation" / "kernel" / "binding.cpp"), "-o", str(target),
    ]
    print("sanitize: building", " ".join(command[:8]), "...", flush=True)
    start = time.monotonic()
    subprocess.run(command, check=True)
    print(f"sanitize: built in {time.monotonic() - start:.0f} s", flush=True)
    return target


def child(script: str, sanitized: Path, log: Path, extra_asan: str = "") -> tuple[int, str, str, str]:
    """Run ``script`` with the sanitizers preloaded; (exit status, its output, the sanitizers' error
    reports, their warnings)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env.update(
        LD_PRELOAD=f"{runtime('libasan.so')} {runtime('libubsan.so')}",
        # leaks: CPython and its modules keep memory to the end on purpose; allocator_may_return_null: an
        # allocation past any memory returns NULL, as the C library's does, instead of ending the process
        ASAN_OPTIONS=f"detect_leaks=0:abort_on_error=0:exitcode=99:allocator_may_return_null=1:log_path={log}{extra_asan}",
        UBSAN_OPTIONS=f"print_stacktrace=1:halt_on_error=1:exitcode=98:log_path={log}",
        PYTHONPATH=str(ROOT), FORMATION_REQUIRE_NATIVE="1", MPLBACKEND="Agg",
    )
    for old in log.parent.glob(log.name + "*"):  # (a kept folder's logs of an earlier run)
        old.unlink()
    program = f"SANITIZED = {str(sanitized)!r}\n" + PREAMBLE + textwrap.dedent(script)
    done = subprocess.run([sys.executable, "-c", program], env=env, capture_output=True, text=True, cwd=log.parent)
    logs = "".join(path.read_text() for path in sorted(log.parent.glob(log.name + "*")))
    # (an allocation past any memory that returned NULL, as asked, is a warning line, not an error)
    errors = any(mark in logs for mark in ("ERROR: AddressSanitizer", "runtime error:", "ERROR: LeakSanitizer"))
    return done.returncode, done.stdout + done.stderr, logs if errors else "", logs if not errors else ""


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", type=Path, help="build into (and reuse) this folder")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="formation-sanitize-") as temporary:
        folder = args.keep or Path(temporary)
        folder.mkdir(parents=True, exist_ok=True)
        sanitized = build(folder)
        failed = False
        for label, script, extra in (("paths", PATHS, ""),
                                     ("allocation", ALLOCATION, ":max_allocation_size_mb=8")):
            start = time.monotonic()
            status, output, reports, warnings = child(script, sanitized, folder / f"{label}.log", extra)
            print(f"== {label}: exit {status} in {time.monotonic() - start:.0f} s", flush=True)
            print(output.rstrip())
            if warnings:
                print(f"== {label}: sanitizer warnings (no error):\n{warnings.rstrip()}")
            print(f"== {label}: sanitizer reports: {'none' if not reports else ''}")
            if reports:
                print(reports.rstrip())
            failed |= status != 0 or bool(reports) or f"{label}: done" not in output
        print("sanitize: " + ("FAILED" if failed else "clean: no sanitizer report, every case ended as printed"))
        return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
