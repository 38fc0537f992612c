"""The README: its two set-up commands first, the test one what CI runs, and its Python example runs as written."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def library_example() -> str:
    """The Python block under the README's "The library in a few lines" (tests/test_wheel.py runs it too)."""
    section = README.read_text().partition("## The library in a few lines")[2]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert blocks, "the README has no Python example under 'The library in a few lines'"
    return blocks[0]


def test_readme_python_example_runs(capsys):
    namespace: dict = {}
    exec(compile(library_example(), str(README), "exec"), namespace)  # noqa: S102 (our own README)
    result = namespace["result"]
    assert result.completed
    assert result.max_leader_error(last_seconds=5.0) < 1e-2
    assert result.max_formation_error(last_seconds=5.0) < 1e-2
    leader, formation = (float(x) for x in capsys.readouterr().out.split())
    assert leader == result.max_leader_error(last_seconds=5.0)


def set_up_commands() -> list[str]:
    """The README's opening: its title line, then its two set-up commands (bash blocks) before any prose."""
    text = README.read_text()
    title, _, rest = text.partition("\n")
    assert title.startswith("# "), "the README opens with its title line"
    blocks = list(re.finditer(r"```bash\n(.*?)```\n*", rest, flags=re.S))
    assert len(blocks) >= 2
    assert rest[: blocks[0].start()].strip() == "", "the set-up commands come right after the title"
    assert blocks[0].end() == blocks[1].start(), "the two commands come one after the other"
    return [block.group(1).strip() for block in blocks[:2]]


def test_readme_opens_with_the_run_and_the_test_commands():
    run, test = set_up_commands()
    assert "\n" not in run and "\n" not in test, "one command each"
    assert run.split(" && ")[-1].endswith("formation-run scenarios/paper.yaml")
    assert test.split(" && ")[-1] == ".venv/bin/python -m pytest -q"


def test_ci_runs_the_readme_test_command():
    """Each step of the README's test command is a line of .ci/run, in the same order (CI may add steps)."""
    _, test = set_up_commands()
    lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    at = -1
    for step in test.split(" && "):
        assert step in lines[at + 1:], f".ci/run lacks the README's step {step!r} (after line {at + 1})"
        at = lines.index(step, at + 1)


def test_readme_is_short():
    assert len(README.read_text().splitlines()) <= 150
