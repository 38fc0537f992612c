"""Build of the optional compiled sample loop, ``formation._native``, and its benchmarks' probes,
``formation._probes`` (everything else is in pyproject.toml).

The extension is compiled header-only against Pinocchio's and Eigen's headers,
which come as build requirements (``libpinocchio``, ``cmeel-eigen``: pyproject.toml
[build-system]); it does not link libpinocchio, so it works with whichever
Pinocchio the package runs with. It is optional: without a C++ compiler the
install still succeeds, and formation runs on the per-robot path
(``formation.native.native_available()`` says which one you have).

Environment: ``FORMATION_REQUIRE_NATIVE=1`` makes a failed build an error (CI);
``FORMATION_BUILD_NATIVE=0`` skips the extension (a quick pure-Python wheel).
"""

from __future__ import annotations

import os
from importlib.metadata import PackageNotFoundError, distribution
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


def _cmeel_include(dist: str, sub: str = "") -> str:
    """The include folder a cmeel wheel (libpinocchio, cmeel-eigen, cmeel-boost) installed."""
    return str(distribution(dist).locate_file(os.path.join("cmeel.prefix", "include", sub)))


def _include_dirs() -> list[str]:
    import pybind11

    return [
        pybind11.get_include(),
        _cmeel_include("cmeel-eigen", "eigen3"),
        _cmeel_include("libpinocchio"),
        _cmeel_include("cmeel-boost"),
    ]


def _flag(name: str, default: bool) -> bool:
    """A boolean environment variable: 1/true/yes/on or 0/false/no/off (unset or empty: ``default``)."""
    value = os.environ.get(name, "").strip().lower()
    if not value:
        return default
    if value in ("1", "true", "yes", "on"):
        return True
    if value in ("0", "false", "no", "off"):
        return False
    raise SystemExit(f"setup.py: {name}={os.environ[name]!r}: expected 1/true/yes/on or 0/false/no/off")


# CI sets FORMATION_REQUIRE_NATIVE=1: a failed build is then an error
REQUIRED = os.environ.get("FORMATION_REQUIRE_NATIVE", "").strip().lower() in ("1", "true", "yes", "on")
# FORMATION_BUILD_NATIVE=0 leaves the extension out altogether: a pure-Python build in
# seconds, without the build requirements (tests/test_wheel.py builds its wheel so)
BUILD = _flag("FORMATION_BUILD_NATIVE", True)
if REQUIRED and not BUILD:
    raise SystemExit("setup.py: FORMATION_REQUIRE_NATIVE=1 and FORMATION_BUILD_NATIVE=0 contradict each other")


class NativeBuildExt(build_ext):
    """Find the headers in the build environment; without them, say so and build nothing."""

    def finalize_options(self) -> None:
        super().finalize_options()
        if self.parallel is None:  # the two extensions side by side (each is one long translation unit)
            self.parallel = 2

    def run(self) -> None:
        if not BUILD:
            # skipped here rather than left out of ext_modules, so that an sdist still carries the source
            self.warn("formation: not building the compiled fast path (FORMATION_BUILD_NATIVE=0)")
            self.extensions = []
            return
        try:
            include_dirs = _include_dirs()
        except (PackageNotFoundError, ImportError) as error:
            if REQUIRED:
                raise
            self.warn(f"formation: not building the compiled fast path (missing build requirement: {error})")
            self.extensions = []
            return
        for ext in self.extensions:
            ext.include_dirs = include_dirs + list(ext.include_dirs)
        super().run()

    def build_extension(self, ext) -> None:
        # OpenMP lets the compiled loop use several threads (bit-identical results); a compiler
        # without it (Apple clang) builds the single-threaded loop instead.
        flags = (list(ext.extra_compile_args), list(ext.extra_link_args or []))
        ext.extra_compile_args = flags[0] + ["-fopenmp"]
        ext.extra_link_args = flags[1] + ["-fopenmp"]
        try:
            super().build_extension(ext)
        except Exception as error:  # noqa: BLE001 - any compiler failure: retry without OpenMP
            self.warn(f"formation: building the compiled loop without OpenMP ({error})")
            ext.extra_compile_args, ext.extra_link_args = flags
            super().build_extension(ext)


#: The compiled loop's headers (formation/kernel/, one translation unit per extension).
HERE = Path(__file__).resolve().parent
KERNEL = sorted(str(path.relative_to(HERE)) for path in (HERE / "formation" / "kernel").rglob("*.h*"))
#: -g0: no debug info (Pinocchio's templates make it large and slow to write)
FLAGS = ["-std=c++17", "-O3", "-g0", "-DNDEBUG", "-fvisibility=hidden", "-Wno-deprecated-declarations"]


def _extension(name: str, source: str) -> Extension:
    # optional: a failed compile is reported and the install goes on (the per-robot path remains)
    return Extension(name, sources=[source], depends=KERNEL, language="c++", extra_compile_args=list(FLAGS),
                     optional=not REQUIRED)


if __name__ == "__main__":  # (benchmarks/sanitize.py imports this file for its include folders)
    setup(
        ext_modules=[
            _extension("formation._native", "formation/kernel/binding.cpp"),  # the loop
            _extension("formation._probes", "formation/kernel/probes.cpp"),  # the benchmarks' probes beside it
        ],
        cmdclass={"build_ext": NativeBuildExt},
    )
