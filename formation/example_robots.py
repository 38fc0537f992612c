"""Where the ``example-robot-data`` package keeps its URDFs, and short names for them.

Its 6.x wheel ships files only, under
``<site-packages>/cmeel.prefix/share/example-robot-data/robots/<name>_description/``;
``package://example-robot-data/...`` mesh URIs resolve with
``package_dirs=[<site-packages>/cmeel.prefix/share]``.
"""

from __future__ import annotations

import site
import sys
from collections import Counter
from functools import lru_cache
from pathlib import Path

from .errors import RobotModelError, list_choices

_SHARE = Path("cmeel.prefix") / "share" / "example-robot-data"


@lru_cache(maxsize=1)
def example_robot_data_dir() -> Path:
    """``<site-packages>/cmeel.prefix/share/example-robot-data``.

    Raises:
        RobotModelError: the package is not installed.
    """
    import importlib.metadata  # here: 30 ms that a team of the project's own URDFs does not need

    candidates: list[Path] = []
    try:
        candidates.append(Path(importlib.metadata.distribution("example-robot-data").locate_file(_SHARE)))
    except importlib.metadata.PackageNotFoundError:
        pass
    roots = [Path(p) for p in sys.path if p] + [Path(p) for p in site.getsitepackages()]
    candidates += [root / _SHARE for root in roots]
    for candidate in candidates:
        if (candidate / "robots").is_dir():
            return candidate
    raise RobotModelError(
        "example-robot-data is not installed (no cmeel.prefix/share/example-robot-data); "
        "pip install example-robot-data"
    )


def example_robot_urdf(relative: str) -> Path:
    """A URDF of example-robot-data, e.g. ``"ur_description/urdf/ur5_robot.urdf"``."""
    path = example_robot_data_dir() / "robots" / relative
    if not path.is_file():
        raise RobotModelError(f"example-robot-data has no file robots/{relative}")
    return path


def example_robot_package_dirs() -> list[Path]:
    """``package_dirs`` that resolve ``package://example-robot-data/...`` mesh URIs."""
    return [example_robot_data_dir().parent]


#: Short names of example-robot-data's fixed-base arms (scenario key ``example-robot-data``).
#: Every other URDF of the package, wherever it keeps it (``urdf/`` or ``robots/``),
#: is available under its file name without ``.urdf`` (``ur5_gripper``, ``kinova``,
#: ``tiago``, ...).
ARM_ALIASES = {
    "ur3": "ur_description/urdf/ur3_robot.urdf",
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "ur10": "ur_description/urdf/ur10_robot.urdf",
    "panda": "panda_description/urdf/panda.urdf",
    "z1": "z1_description/urdf/z1.urdf",
    "xarm7": "xarm_description/urdf/xarm7.urdf",
    "so100": "so_arm_description/urdf/so100.urdf",
    "so101": "so_arm_description/urdf/so101.urdf",
    "double_pendulum": "double_pendulum_description/urdf/double_pendulum.urdf",
}


@lru_cache(maxsize=1)
def example_robot_names() -> dict[str, str]:
    """Every name :func:`example_robot_by_name` accepts, mapped to its path under ``robots/``."""
    robots = example_robot_data_dir() / "robots"
    # Packages keep their URDFs under <pkg>/urdf/ or <pkg>/robots/ (kinova, tiago, talos, ...):
    # every one is named by its file's stem. A stem that two packages share (anymal) names the
    # one under urdf/, and each is also named "<pkg>/<stem>".
    paths = sorted(robots.glob("*/**/*.urdf"), key=lambda p: (p.parent.name != "urdf", str(p)))
    names: dict[str, str] = {}
    for path in paths:
        names.setdefault(path.stem, str(path.relative_to(robots)))
    names.update({alias: rel for alias, rel in ARM_ALIASES.items() if (robots / rel).is_file()})
    # A file whose stem names another file (two packages' anymal.urdf; ur3.urdf beside the
    # alias ur3 -> ur3_robot.urdf) is named "<package>/<stem>" too.
    stems = Counter(p.stem for p in paths)
    for path in paths:
        relative = str(path.relative_to(robots))
        if names[path.stem] != relative or stems[path.stem] > 1:
            names[f"{path.relative_to(robots).parts[0]}/{path.stem}"] = relative
    return dict(sorted(names.items()))


def example_robot_by_name(name: str) -> Path:
    """The URDF of an example-robot-data robot by short name (``"ur5"``, ``"panda"``, ...).

    Raises:
        RobotModelError: unknown name (the message lists the valid ones).
    """
    if name in ARM_ALIASES and (example_robot_data_dir() / "robots" / ARM_ALIASES[name]).is_file():
        return example_robot_urdf(ARM_ALIASES[name])  # what the names give an alias, without listing the package
    names = example_robot_names()
    if name not in names:
        import difflib

        close = difflib.get_close_matches(name, names, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise RobotModelError(
            f"example-robot-data has no robot {name!r}{hint}; arms: {list_choices(ARM_ALIASES)}; "
            f"all names: {list_choices(names)}"
        )
    return example_robot_urdf(names[name])
