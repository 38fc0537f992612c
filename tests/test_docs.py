"""The documentation site builds with warnings as errors, and its API reference holds every public name.

The build is the README's command (``python -m sphinx -W -b html docs OUT``) into
a temporary folder: the pages of ``docs/``, the notebooks of ``examples/``
executed into the gallery, and the reference from the docstrings.
"""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("sphinx")
pytest.importorskip("myst_nb")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "docs"))

import api_pages  # noqa: E402  (docs/api_pages.py: the reference's pages and what counts as public)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site") / "html"
    build = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(ROOT / "docs"), str(out)],
        capture_output=True, text=True, timeout=1800, cwd=ROOT,
    )
    # the notebooks' kernels log their own WARNING lines (ipykernel's TCP notice): not Sphinx's, not failures
    warnings = [line for line in build.stderr.splitlines()
                if ("WARNING" in line or "ERROR" in line) and "[IPKernelApp]" not in line]
    assert build.returncode == 0, "\n".join(warnings) or build.stderr[-4000:]
    return out


def _inventory(site: Path) -> set[str]:
    from sphinx.util.inventory import InventoryFile

    with open(site / "objects.inv", "rb") as stream:
        inventory = InventoryFile.load(stream, "", lambda base, uri: uri)
    return {name for entries in inventory.values() for name in entries}


def test_every_public_name_is_in_the_reference(site):
    import formation

    documented = _inventory(site)
    packages = api_pages.public_packages()
    assert packages, "no public subpackage found"
    missing = []
    for name in formation.__all__:
        places = [f"formation.{name}"] + [f"formation.{package}.{name}" for package in packages]
        if not any(place in documented for place in places):
            missing.append(f"formation.{name}")
    for package in packages:
        module = importlib.import_module(f"formation.{package}")
        missing += [f"formation.{package}.{n}" for n in api_pages.public_names(module) if f"formation.{package}.{n}" not in documented]
    for module_name in api_pages.MODULES:
        module = importlib.import_module(f"formation.{module_name}")
        for name in api_pages.public_names(module):
            if f"formation.{module_name}.{name}" not in documented and f"formation.{name}" not in documented:
                missing.append(f"formation.{module_name}.{name}")
    assert not missing, f"not in the API reference: {missing}"


def test_the_gallery_holds_the_notebooks_with_their_outputs(site):
    pages = {path.stem: path.read_text(encoding="utf-8") for path in (site / "examples").glob("*.html")}
    notebooks = {path.stem for path in (ROOT / "examples").glob("*.ipynb")}
    assert notebooks and notebooks <= set(pages)
    for name in notebooks:
        assert "<img" in pages[name], f"{name}: no figure in the built page"
    assert "<iframe srcdoc=" in pages["paper"], "the paper notebook's replay is not in its page"
    assert "completed, converged: True" in pages["paper"]


def test_the_pages_of_docs_are_in_the_site(site):
    for page in (ROOT / "docs").glob("*.md"):
        assert (site / f"{page.stem}.html").is_file(), page.name
