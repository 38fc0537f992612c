"""Sphinx configuration of formation's documentation site.

Build it with ``python -m sphinx -W -b html docs docs/_build/html`` (the README's command;
``tests/test_docs.py`` runs the same build with warnings as errors). The pages are
today's ``docs/*.md`` (MyST), the notebooks of ``examples/`` executed into a gallery
(myst-nb), and an API reference written from the package's ``__all__`` lists
(``docs/api_pages.py``) and rendered from the docstrings (autodoc + napoleon).
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import api_pages  # noqa: E402  (beside this file)

project = "formation"
author = "the formation authors"
copyright = "the formation authors, BSD-3-Clause"

extensions = [
    "myst_nb",  # MyST Markdown pages and executed notebooks (it brings myst-parser)
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",  # Google- and NumPy-style docstrings
    "sphinx.ext.mathjax",
]

exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "README.md"]
html_theme = "furo"
html_title = "formation"
html_static_path = ["_static"]

# MyST: anchors for the pages' own "#section" links, $...$ maths, definition lists
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath", "deflist"]

# The notebooks run at every build (they take seconds), in a temporary folder, and a failing
# cell fails the build.
nb_execution_mode = "force"
nb_execution_in_temp = True
nb_execution_raise_on_error = True
nb_execution_timeout = 600
nb_merge_streams = True

# autodoc: members in source order, __all__ respected; Google "Attributes:" as :ivar: (no
# duplicate attribute objects beside a dataclass's fields); type hints in the description.
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}  # (each documented class: its members)
napoleon_google_docstring = True
napoleon_numpy_docstring = True
napoleon_use_ivar = True


def _literal_bars(app, what, name, obj, options, lines) -> None:
    """``|x|`` in a docstring is an absolute value or a norm, never a reST substitution: escape the bars.

    Inline literals (````...````) and lines that are tables or line blocks keep theirs.
    """
    for k, line in enumerate(lines):
        if "|" not in line or line.lstrip().startswith(("|", "+")):
            continue
        parts = line.split("``")
        lines[k] = "``".join(part if i % 2 else part.replace("|", "\\|") for i, part in enumerate(parts))


def setup(app):
    app.connect("builder-inited", lambda app: api_pages.write(HERE / "api", HERE / "examples"))
    app.connect("autodoc-process-docstring", _literal_bars)
