"""Where the ``example-robot-data`` package keeps its URDFs.

Its 6.x wheel ships files only, under
``<site-packages>/cmeel.prefix/share/example-robot-data/robots/<name>_description/``;
``package://example-robot-data/...`` mesh URIs resolve with
``package_dirs=[<site-packages>/cmeel.prefix/share]``.
"""

from __future__ import annotations

import importlib.metadata
import site
import sys
from functools import lru_cache
from pathlib import Path

from .errors import RobotModelError

_SHARE = Path("cmeel.prefix") / "share" / "example-robot-data"


@lru_cache(maxsize=1)
def example_robot_data_dir() -> Path:
    """``<site-packages>/cmeel.prefix/share/example-robot-data``.

    Raises:
        RobotModelError: the package is not installed.
    """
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
