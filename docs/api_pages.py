"""The API reference's pages, written from the package itself at each build (``docs/conf.py``).

Every name of ``formation.__all__`` is documented on the page ``formation``
(or, when it comes from a public subpackage, listed there with a link to
that subpackage's page); every public subpackage (``formation/<name>/``)
gets a page of its ``__all__``; the modules of :data:`MODULES` a page each.
Written, not kept in git, so that a name added to an ``__all__`` is in the
reference with its docstring without anyone editing a page;
``tests/test_docs.py`` checks the built reference holds every public name.
Also copies ``examples/*.ipynb`` into the gallery folder (their links to
``../docs/<page>.md`` become ``../<page>.md``).
"""

from __future__ import annotations

import importlib
import pkgutil
import shutil
from pathlib import Path

import formation

ROOT = Path(__file__).resolve().parent.parent

#: Public modules of ``formation`` with a page of their own (the rest are reached through these).
MODULES = ("runner", "notebook", "paper", "auto_gains", "gains", "errors", "shipped")


def public_packages() -> list[str]:
    """``formation``'s public subpackages: ``["codegen", "control", ...]``."""
    return sorted(
        info.name for info in pkgutil.iter_modules(formation.__path__) if info.ispkg and not info.name.startswith("_")
    )


def public_names(module) -> list[str]:
    """A module's ``__all__``, else the public names it defines itself."""
    names = getattr(module, "__all__", None)
    if names is not None:
        return list(names)
    return sorted(
        name for name, value in vars(module).items()
        if not name.startswith("_") and getattr(value, "__module__", None) == module.__name__
    )


def _directive(qualified: str, value, defined_in: str | None = None) -> str:
    if isinstance(value, type):
        kind = "exception" if issubclass(value, BaseException) else "class"
    elif callable(value):
        kind = "function"
    else:
        return _data(qualified, defined_in or qualified.rpartition(".")[0])
    return f".. auto{kind}:: {qualified}\n"


def _data(qualified: str, module_name: str) -> str:
    """A constant, described by its ``#:`` comment where it is assigned (autodoc would show its type's docstring)."""
    module_path, _, name = qualified.rpartition(".")
    text = _doc_comment(name, module_name)
    body = f"   {text}" if text else f"   Defined in :mod:`{module_name}`."
    return f".. py:data:: {name}\n   :module: {module_path}\n\n{body}\n"


def _doc_comment(name: str, module_name: str) -> str:
    """The ``#:`` comment above ``name``'s assignment in ``module_name`` or the loaded modules below it."""
    import sys

    from sphinx.pycode import ModuleAnalyzer

    candidates = [module_name] + sorted(m for m in sys.modules if m.startswith(module_name + "."))
    for candidate in candidates:
        try:
            comment = ModuleAnalyzer.for_module(candidate).find_attr_docs().get(("", name))
        except Exception:  # noqa: BLE001 (a module without source: try the next)
            continue
        if comment:
            return " ".join(line.strip() for line in comment).strip()
    return ""


def _rst(lines: list[str]) -> str:
    """reStructuredText inside a MyST page (autodoc writes reST, which MyST does not parse)."""
    return "```{eval-rst}\n" + "\n".join(lines) + "\n```\n"


def _lazy_home(name: str) -> str:
    """The module ``formation/__init__.py`` takes a constant from on first use."""
    return getattr(formation, "_EXPORTS", {}).get(name, "")


def _top_page(packages: list[str]) -> str:
    here, elsewhere = [], []
    for name in formation.__all__:
        value = getattr(formation, name)
        home = getattr(value, "__module__", "") or ""
        package = home.split(".")[1] if home.startswith("formation.") else ""
        if package in packages and name in public_names(importlib.import_module(f"formation.{package}")):
            elsewhere.append(f"- `formation.{name}`: {{py:obj}}`formation.{package}.{name}`")
        else:
            here.append(_directive(f"formation.{name}", value, home or f"formation.{_lazy_home(name)}"))
    lines = [
        "# `formation`\n",
        "The names `import formation` gives (`formation.__all__`). Those of a subpackage are",
        "documented on its page and listed here with a link.\n",
        _rst([".. automodule:: formation", "   :no-members:"]),
    ]
    if elsewhere:
        lines += ["## From the subpackages\n", *elsewhere, "", "## Defined in the core\n"]
    lines.append(_rst(here))
    return "\n".join(lines)


def _module_page(module_name: str, exclude: list[str]) -> str:
    module = importlib.import_module(module_name)
    names = [name for name in public_names(module) if name not in exclude]
    entries = [_directive(f"{module_name}.{name}", getattr(module, name)) for name in names]
    return f"# `{module_name}`\n\n" + _rst([f".. automodule:: {module_name}", "   :no-members:", "", *entries])


def write(api_dir: Path, gallery_dir: Path) -> None:
    """Write the reference's pages into ``api_dir`` and the notebooks into ``gallery_dir``."""
    packages = public_packages()
    shutil.rmtree(api_dir, ignore_errors=True)
    api_dir.mkdir(parents=True)
    pages = {"formation": _top_page(packages)}
    top = set(formation.__all__)
    for package in packages:
        pages[f"formation.{package}"] = _module_page(f"formation.{package}", [])
    for module in MODULES:
        pages[f"formation.{module}"] = _module_page(f"formation.{module}", sorted(top))
    for name, text in pages.items():
        (api_dir / f"{name}.md").write_text(text, encoding="utf-8")
    index = ["# API reference\n", "Generated from the docstrings.\n", "```{toctree}\n:maxdepth: 1\n", *pages, "```\n"]
    (api_dir / "index.md").write_text("\n".join(index), encoding="utf-8")

    shutil.rmtree(gallery_dir, ignore_errors=True)
    gallery_dir.mkdir(parents=True)
    notebooks = sorted((ROOT / "examples").glob("*.ipynb"))
    for notebook in notebooks:
        text = notebook.read_text(encoding="utf-8").replace("](../docs/", "](../")
        (gallery_dir / notebook.name).write_text(text, encoding="utf-8")
    order = ["paper", "own_arms", "imperfect_world", "study"]
    names = sorted((n.stem for n in notebooks), key=lambda s: (order.index(s) if s in order else len(order), s))
    gallery = [
        "# Notebooks\n",
        "The notebooks of `examples/`, run when this site was built (their outputs are",
        "today's). Open them in Jupyter from a checkout: `pip install -e '.[docs]'`, then",
        "`jupyter lab examples/` (or any notebook front end on the installed kernel).\n",
        "```{toctree}\n:maxdepth: 1\n", *names, "```\n",
    ]
    (gallery_dir / "index.md").write_text("\n".join(gallery), encoding="utf-8")
