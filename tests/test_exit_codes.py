"""What ``formation-run`` and ``formation-study`` exit with, and what their help says.

0, 1 (a run that diverged, or started and failed), 2 (anything refused before the run, and a
``SimulationSizeError`` whenever it comes), 3 (``--strict``), 130/143/129 (stop signals): never
another code, never a traceback, one line.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

import formation.runner as runner
from formation.cli import ENGINE_CHOICES, build_parser, main
from formation.errors import FormationError, SimulationSizeError

ROOT = Path(__file__).resolve().parent.parent
PAPER = str(ROOT / "scenarios" / "paper.yaml")


def _raises(error: BaseException):
    def fail(*args, **kwargs):
        raise error

    return fail


@pytest.mark.parametrize(
    "where,error,code",
    [
        ("_simulate", SimulationSizeError("simulation.duration: 1e+12 samples cannot be held"), 2),  # raised as the run is set up
        ("build", SimulationSizeError("simulation.duration: too many samples"), 2),
        ("build", ValueError("a defect before the run\n" + "[0. 1. 2.]\n" * 600), 2),
        ("_simulate", FormationError("the run could not go on"), 1),
        ("_simulate", RuntimeError("std::bad_alloc"), 1),
        ("_simulate", MemoryError("Unable to allocate 2.98 GiB"), 1),
    ],
)
def test_each_failure_is_one_line_and_its_code(tmp_path, monkeypatch, capfd, where, error, code):
    monkeypatch.setattr(runner, where, _raises(error))
    out = tmp_path / "out"
    assert main([PAPER, "--duration", "0.05", "--no-viz", "--quiet", "--out", str(out)]) == code
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and err.startswith("formation-run: error: ") and "Traceback" not in err
    assert len(err) < 400  # (a message that repeats arrays is cut, on one line)
    if not isinstance(error, FormationError):
        assert f"unexpected {type(error).__name__}: " in err
    assert not out.exists()  # nothing was computed: no folder left behind


def test_a_traceback_never_reaches_the_terminal_of_a_real_process(tmp_path):
    # The process's own stderr, not an in-process capture: a defect in a built scenario's run.
    script = (
        "import sys, formation.runner as r\n"
        "def boom(*a): raise OverflowError('cannot convert float infinity to integer')\n"
        "r._simulate = boom\n"
        "from formation.cli import main\n"
        f"sys.exit(main([{PAPER!r}, '--no-viz', '--quiet', '--out', {str(tmp_path / 'out')!r}]))\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr == "formation-run: error: unexpected OverflowError: cannot convert float infinity to integer\n"


def test_the_help_names_the_engines_that_exist():
    from formation.study.cli import build_parser as study_parser
    from formation.study.spec import ENGINES as STUDY_ENGINES

    assert tuple(runner.ENGINES) == ENGINE_CHOICES == tuple(STUDY_ENGINES)
    engine = next(action for action in build_parser()._actions if "--engine" in action.option_strings)
    assert tuple(engine.choices) == runner.ENGINES
    named = re.findall(r"(?:^|; )(\w+): ", engine.help)  # each choice explained as "name: ..."
    assert tuple(named) == runner.ENGINES, engine.help
    assert "NumPy" not in engine.help and "batched" not in engine.help  # the retired backend
    study_help = study_parser().format_help()
    assert all(name in study_help for name in runner.ENGINES)
    assert "engine: auto, fast or reference" in " ".join(study_help.split())


def test_the_help_lists_every_exit_code():
    from formation.study.cli import build_parser as study_parser

    for text in (build_parser().format_help(), study_parser().format_help()):
        text = " ".join(text.split())
        for code in ("0 ", "1 ", "2 ", "130/143/129"):
            assert code in text
        assert "SIGINT/SIGTERM/SIGHUP" in text
