"""The built wheel carries what it ships: installed outside the checkout, the paper scenario and the README's example run.

The regression this guards against: a wheel without ``robots/`` and
``scenarios/`` installs fine, then ``formation.paper.section6_graph()`` fails
with "URDF file not found: .../site-packages/robots/planar_2dof.urdf".

How (about 20-40 s, offline): the checkout is copied to a temporary folder and
built there into a wheel with ``pip wheel --no-build-isolation`` (this venv's
setuptools, no index) and ``FORMATION_BUILD_NATIVE=0`` (no C++ compile; the
compiled loop has its own tests). A fresh ``venv --without-pip`` outside the
checkout gets the wheel without dependencies, and a ``.pth`` file that lists
this venv's dependency folders as plain paths. Plain path lines are added to
``sys.path`` without running the ``.pth`` files inside them, so this venv's
editable install of ``formation`` (its finder is started by a ``.pth`` file)
is not seen there: the tests assert that ``formation`` is imported from the
new venv. Every run's working directory is a temporary folder, never the
checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from test_readme import library_example

ROOT = Path(__file__).resolve().parent.parent

#: Top-level folders of a checkout that are not part of the source.
NOT_SOURCE = {".git", ".venv", "runs", "build", "dist", ".pytest_cache"}
#: A guard against a hung subprocess, not a measurement (s).
HANG = 600


def _ignore(folder: str, names: list[str]) -> set[str]:
    """What the source copy leaves out: caches, build products, the venv, run outputs."""
    top = Path(folder).resolve() == ROOT
    return {
        n
        for n in names
        if n == "__pycache__" or n.endswith((".egg-info", ".so", ".pyc")) or (top and n in NOT_SOURCE)
    }


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment of every subprocess: nothing that points back into the checkout."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "FORMATION_REQUIRE_NATIVE")}
    env.update(PYTHONNOUSERSITE="1", PIP_DISABLE_PIP_VERSION_CHECK="1", MPLBACKEND="Agg", **extra)
    return env


def _run(args: list, cwd: Path, **extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(a) for a in args], cwd=cwd, env=_clean_env(**extra), capture_output=True, text=True, timeout=HANG
    )


def _dependency_paths() -> list[str]:
    """This venv's folders on ``sys.path`` (site-packages, cmeel's prefix), not the standard library's."""
    prefix = Path(sys.prefix).resolve()
    paths = []
    for entry in sys.path:
        path = Path(entry).resolve() if entry else None
        if path is not None and path.is_dir() and path.is_relative_to(prefix) and str(path) not in paths:
            paths.append(str(path))
    return paths


class Installed:
    """The wheel and the fresh venv it is installed in."""

    def __init__(self, wheel: Path, venv: Path, work: Path) -> None:
        self.wheel = wheel
        self.venv = venv
        self.python = venv / "bin" / "python"
        self.work = work  # a working directory outside the checkout

    def run(self, *args, cwd: Path | None = None) -> subprocess.CompletedProcess:
        return _run([self.python, *args], cwd or self.work)

    def facts(self) -> dict:
        """Where the installed package and its shipped folders are, as the new venv sees them."""
        code = (
            "import json, formation, formation.shipped as s; print(json.dumps({'file': formation.__file__, "
            "'robots': str(s.ROBOTS_DIR), 'scenarios': {k: str(v) for k, v in s.shipped_scenarios().items()}}))"
        )
        done = self.run("-c", code)
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    import setuptools

    major = int(setuptools.__version__.split(".")[0])
    assert major >= 77, (
        f"setuptools {setuptools.__version__} cannot build this project without build isolation; "
        "install the test extra: pip install -e '.[test]' (it requires setuptools>=77)"
    )
    base = tmp_path_factory.mktemp("wheel")
    assert not base.resolve().is_relative_to(ROOT), "the temporary folder must be outside the checkout"
    source = base / "source"
    shutil.copytree(ROOT, source, ignore=_ignore, symlinks=True)

    dist = base / "dist"
    built = _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", dist, source],
        base,
        FORMATION_BUILD_NATIVE="0",
    )
    assert built.returncode == 0, built.stdout + built.stderr
    (wheel,) = dist.glob("formation-*.whl")

    venv = base / "venv"
    made = _run([sys.executable, "-m", "venv", "--without-pip", venv], base)
    assert made.returncode == 0, made.stderr
    done = _run(
        [sys.executable, "-m", "pip", "--python", venv / "bin" / "python", "install", "--no-deps", "--no-index", wheel],
        base,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    purelib = _run([venv / "bin" / "python", "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], base)
    site = Path(purelib.stdout.strip())
    (site / "_formation_test_dependencies.pth").write_text("".join(p + "\n" for p in _dependency_paths()))

    work = base / "work"
    work.mkdir()
    shutil.rmtree(source)  # nothing may fall back to the copy either
    return Installed(wheel, venv, work)


def _checkout_files(folder: str, patterns: tuple[str, ...]) -> set[str]:
    return {
        p.relative_to(ROOT / folder).as_posix()
        for pattern in patterns
        for p in (ROOT / folder).glob(pattern)
        if p.is_file() and "__pycache__" not in p.parts
    }


def test_the_wheel_carries_the_code_the_urdfs_and_the_scenarios(installed):
    names = set(zipfile.ZipFile(installed.wheel).namelist())
    # every module of the checkout (a subpackage missing from pyproject's `packages` shows here)
    for module in sorted(_checkout_files("formation", ("**/*.py",))):
        assert f"formation/{module}" in names, f"the wheel lacks formation/{module}: list its package in pyproject.toml"
    for data in sorted(_checkout_files("robots", ("**/*",))):
        assert f"formation/robots/{data}" in names, f"the wheel lacks robots/{data}: add its pattern to package-data"
    for scenario in sorted(_checkout_files("scenarios", ("*.yaml",))):
        assert f"formation/scenarios/{scenario}" in names
    # and nothing lands beside the package in site-packages (the bug: robots/ at the top)
    name, version = installed.wheel.name.split("-")[:2]
    assert {n.split("/")[0] for n in names} == {"formation", f"{name}-{version}.dist-info"}


def test_the_new_venv_imports_the_installed_wheel_not_the_checkout(installed):
    facts = installed.facts()
    site = installed.venv.resolve()
    package = Path(facts["file"]).resolve().parent
    assert package.is_relative_to(site), facts["file"]
    assert Path(facts["robots"]) == package / "robots"
    assert (package / "robots" / "planar_2dof.urdf").is_file()
    assert sorted(facts["scenarios"]) == sorted(Path(p).stem for p in _checkout_files("scenarios", ("*.yaml",)))
    assert Path(facts["scenarios"]["paper"]) == package / "scenarios" / "paper.yaml"


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_the_paper_scenario_runs_by_name_from_the_wheel(installed):
    out = installed.work / "by-name"
    code = (
        "import sys, formation.runner as r, formation.shipped as s; "
        "o = r.run_scenario(s.resolve_scenario('paper'), sys.argv[1], duration=1.0, figures=False); "
        "print(o.status)"
    )
    done = installed.run("-c", code, out)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-1] == "completed"
    summary = _summary(out)
    assert summary["status"] == "completed"


def test_formation_cli_runs_the_installed_paper_yaml(installed):
    paper = Path(installed.facts()["scenarios"]["paper"])
    out = installed.work / "cli"
    done = installed.run("-m", "formation.cli", paper, "--no-viz", "--no-figures", "--duration", "1", "--out", out)
    assert done.returncode == 0, done.stdout + done.stderr
    assert _summary(out)["status"] == "completed"
    # the console script is installed too and is the same entry point
    assert (installed.venv / "bin" / "formation-run").is_file()


def test_the_readmes_library_example_runs_from_the_wheel(installed):
    script = installed.work / "readme_example.py"
    script.write_text(library_example())
    done = installed.run(script)
    assert done.returncode == 0, done.stderr
    leader, formation = (float(x) for x in done.stdout.split())
    # the same bounds as tests/test_readme.py: the paper's run converges within 1e-2 rad
    assert 0.0 <= leader < 1e-2
    assert 0.0 <= formation < 1e-2
