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
- :data:`SHIPPED_ARMS`, :func:`shipped_arm`: every distinct arm the shipped
  scenarios use, loaded as a run loads it (the generated-dynamics tests and
  benchmark go through them).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from .errors import FormationError, list_choices

__all__ = ["ROBOTS_DIR", "SCENARIOS_DIR", "SHIPPED_ARMS", "ScenarioNotFound", "resolve_scenario", "shipped_arm", "shipped_scenarios"]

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
    absolute, returned as given); otherwise a bare name such as ``paper`` or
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


#: ``(scenario, robot)`` of every distinct arm of the shipped scenarios (model, locked joints and
#: ``joints:`` selection; the other robots of the scenarios are copies of these, placed elsewhere).
SHIPPED_ARMS: tuple[tuple[str, str], ...] = (
    ("paper", "1"),
    ("ur5_pandas", "ur5"),
    ("ur5_pandas", "panda_a"),
    ("z1_row", "left"),
    ("kinova_pair", "leader"),
    ("baxter_arms", "left"),
    ("baxter_arms", "right"),
    ("own_arms", "xarm"),
    ("own_arms", "so"),
    ("own_arms", "ur10"),
)


def shipped_arm(scenario_name: str, robot_name: str):
    """Robot ``robot_name`` of shipped scenario ``scenario_name`` as ``formation.scenario.build`` loads it
    (locked joints, ``joints:`` selection, base placement and so gravity), and the frames its scenario's
    edges name on it (none for joint-space edges): ``(Robot, [frame name, ...])``.

    Raises:
        KeyError: no such scenario, or no such robot in it.
    """
    from .robot import Robot, placement  # formation.robot imports this module: not at import time
    from .scenario import load_scenario
    from .scenario.selection import selection_locks

    scenario = load_scenario(shipped_scenarios()[scenario_name])
    found = [(k, spec) for k, spec in enumerate(scenario.robots) if spec.name == robot_name]
    if not found:
        raise KeyError(f"no robot {robot_name!r} in the shipped scenario {scenario_name!r}")
    k, spec = found[0]
    robot = Robot.from_urdf(spec.name, spec.urdf, placement(spec.xyz, spec.rpy), locked_joints=selection_locks(scenario, k, spec))
    frames = [
        edge.constraint.parameters[key]
        for edge in scenario.edges
        for side, key in ((edge.i, "frame_i"), (edge.j, "frame_j"))
        if side == robot_name and edge.constraint.parameters.get(key)
    ]
    return robot, frames
