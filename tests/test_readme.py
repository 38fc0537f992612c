"""The README's Python example runs as written."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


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
