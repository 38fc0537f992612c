"""Where the files the package ships live: the project's URDFs and its scenarios.

Why one module: the URDFs (``robots/``) and the scenarios (``scenarios/``) sit at
the repository's root, beside the ``formation`` package, because users and the
docs refer to them there. A wheel cannot put folders beside the package, so
``pyproject.toml`` maps them into it as package data: an installed wheel has
them at ``formation/robots/`` and ``formation/scenarios/``. In both layouts the
two folders are siblings, so a scenario's relative URDF path
(``../robots/planar_2dof.urdf``) resolves in a checkout, an editable install
and a wheel alike. Everything that needs these folders asks this module.

- :data:`ROBOTS_DIR`, :data:`SCENARIOS_DIR`: the two folders (absolute paths).
- :func:`shipped_scenarios`: the shipped scenarios by name (``"paper"`` → its file).
- :func:`resolve_scenario`: what ``formation-run ARG`` runs: an existing file
  path, else a shipped scenario's name (with or without ``.yaml``).

This module imports nothing of the toolkit but its errors: the robot and scenario
layers may ask it where things are without a cycle.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from .errors import FormationError, list_choices

__all__ = ["ROBOTS_DIR", "SCENARIOS_DIR", "ScenarioNotFound", "resolve_scenario", "shipped_scenarios"]

#: The suffix of a scenario file.
SCENARIO_SUFFIX = ".yaml"


class ScenarioNotFound(FormationError):
    """A scenario argument is neither an existing file nor the name of a shipped scenario.

    Attributes:
        argument: what was asked for, as given.
        choices: the shipped scenarios' names, sorted.
    """

    def __init__(self, argument: str, choices: list[str], reason: str) -> None:
        self.argument = argument
        self.choices = choices
        names = list_choices(choices) if choices else "none"
        super().__init__(
            f"{argument or repr(argument)}: {reason}; shipped scenarios: {names} "
            f"(a path to a scenario file, YAML, is also accepted)"
        )


def _shipped_dir(name: str) -> Path:
    """The shipped folder ``name``: inside the installed package (a wheel), else beside it (a checkout).

    ``importlib.resources.files`` gives the package's folder wherever it was
    installed; a wheel carries ``formation/<name>/``, while a checkout or an
    editable install (which imports ``formation/`` from the checkout) has the
    repository's ``<name>/`` next to it.
    """
    package = Path(str(files("formation")))
    inside, beside = package / name, package.parent / name
    return inside if inside.is_dir() or not beside.is_dir() else beside


#: The project's own URDFs (``robots/`` of the repository; ``formation/robots/`` in a wheel).
ROBOTS_DIR: Path = _shipped_dir("robots")

#: The shipped scenarios (``scenarios/`` of the repository; ``formation/scenarios/`` in a wheel).
SCENARIOS_DIR: Path = _shipped_dir("scenarios")


def shipped_scenarios() -> dict[str, Path]:
    """The shipped scenarios, sorted by name: ``{"paper": <SCENARIOS_DIR>/paper.yaml, ...}``.

    A name is the file's name without ``.yaml``; the paths are absolute.
    """
    if not SCENARIOS_DIR.is_dir():
        return {}
    found = (p for p in SCENARIOS_DIR.iterdir() if p.suffix == SCENARIO_SUFFIX and p.is_file())
    return {p.stem: p for p in sorted(found, key=lambda p: p.stem)}


def resolve_scenario(argument: str | Path) -> Path:
    """The scenario file that ``argument`` names.

    An existing file wins (a path, relative to the current directory or
    absolute, returned as given: a regular file, or a pipe or device such as
    ``/dev/stdin`` or a shell's ``<(...)``, which the loader reads like one);
    otherwise a bare name such as ``paper`` or
    ``paper.yaml`` is looked up among :func:`shipped_scenarios`, so that
    ``formation-run paper`` works from any directory.

    Raises:
        ScenarioNotFound: neither; the message lists the shipped names and says
            that a file path is also accepted.
    """
    text = str(argument)
    if not text:
        raise ScenarioNotFound(text, list(shipped_scenarios()), "expected a scenario name or file, got an empty string")
    path = Path(text)
    if path.exists() and not path.is_dir():  # a file, or a pipe or device (/dev/stdin): read as docs/scenarios.md says
        return path
    shipped = shipped_scenarios()
    bare = path.name == text  # a name without a folder part
    if bare:
        name = text[: -len(SCENARIO_SUFFIX)] if text.endswith(SCENARIO_SUFFIX) else text
        if name in shipped:
            return shipped[name]
    if path.is_dir():
        reason = "is a directory, not a scenario file"
    elif bare:
        reason = "no such file, nor a shipped scenario"
    else:
        reason = "no such scenario file"
    raise ScenarioNotFound(text, list(shipped), reason)
