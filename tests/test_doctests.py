"""The ``>>>`` examples of the public docstrings run as written (the API reference shows them).

The modules are listed: each one's examples are checked here once written, and a
module joins the list when its public names have theirs. They run in a temporary
folder, where the examples that run scenarios write their ``runs/``.
"""

from __future__ import annotations

import doctest
import importlib
import inspect

import pytest

#: The core a control researcher reads: every public function and class of these has an example.
CORE = [
    "formation.configuration_space",
    "formation.constraints",
    "formation.control.base",
    "formation.control.delayed",
    "formation.control.regulation",
    "formation.control.tracking",
    "formation.graph",
    "formation.reference",
    "formation.results",
    "formation.robot",
]

MODULES = sorted({"formation.errors", "formation.file_digest", "formation.gains", "formation.notebook", "formation.paper", "formation.se2", *CORE})


@pytest.mark.parametrize("name", CORE)
def test_every_public_function_of_the_core_has_an_example(name):
    module = importlib.import_module(name)
    public = [
        value for key, value in vars(module).items()
        if not key.startswith("_") and (inspect.isfunction(value) or inspect.isclass(value)) and value.__module__ == name
    ]
    assert public, name
    missing = [value.__name__ for value in public if ">>>" not in (value.__doc__ or "")]
    assert not missing, f"{name}: no >>> example in the docstrings of {missing}"


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the examples' runs write runs/<name>-<timestamp>/ here, as formation-run would
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    tests = [test for test in finder.find(module, name) if test.examples]
    assert tests, f"{name} has no >>> example"
    for test in tests:
        runner.run(test)
    outcome = runner.summarize(verbose=False)
    assert outcome.failed == 0, f"{outcome.failed} of {outcome.attempted} examples of {name} failed (see above)"
