"""formation.shipped: where the shipped URDFs and scenarios are, and how a scenario argument resolves.

The wheel layout itself (``formation/robots``, ``formation/scenarios`` inside an
installed package) is exercised end to end by tests/test_wheel.py; here the
functions are checked in the checkout and on fake package layouts.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import formation.robot
import formation.shipped as shipped
from formation.errors import FormationError
from formation.paper import PLANAR_2DOF_URDF
from formation.scenario import load_scenario
from formation.shipped import ROBOTS_DIR, SCENARIOS_DIR, ScenarioNotFound, resolve_scenario, shipped_scenarios

ROOT = Path(__file__).resolve().parent.parent


def test_the_folders_are_the_checkouts_and_defined_once():
    # this suite runs on a checkout (editable install): the repository's own folders
    assert ROBOTS_DIR == ROOT / "robots"
    assert SCENARIOS_DIR == ROOT / "scenarios"
    assert not hasattr(formation.robot, "ROBOTS_DIR")  # one definition, formation.shipped's (no import cycle)
    assert PLANAR_2DOF_URDF == ROBOTS_DIR / "planar_2dof.urdf"
    assert PLANAR_2DOF_URDF.is_file()


def test_shipped_scenarios_are_every_yaml_file_by_name():
    found = shipped_scenarios()
    expected = sorted(p.stem for p in (ROOT / "scenarios").glob("*.yaml"))
    assert list(found) == expected  # sorted by name
    assert "paper" in found
    for name, path in found.items():
        assert path.is_absolute() and path.is_file()
        assert path == SCENARIOS_DIR / f"{name}.yaml"


@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_every_shipped_scenarios_own_urdfs_are_shipped(name):
    # A scenario's relative URDF path must point into ROBOTS_DIR: that folder is what a
    # wheel carries beside formation/scenarios/, so anything else would break installed.
    scenario = load_scenario(shipped_scenarios()[name])
    for robot in scenario.robots:
        if robot.source == "urdf":
            assert robot.urdf.is_file()
            assert robot.urdf.resolve().is_relative_to(ROBOTS_DIR.resolve()), robot.urdf


@pytest.mark.parametrize("argument", ["paper", "paper.yaml"])
def test_a_shipped_name_resolves_from_any_directory(argument, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_scenario(argument) == SCENARIOS_DIR / "paper.yaml"


def test_an_existing_file_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper").write_text("mine\n")
    (tmp_path / "paper.yaml").write_text("mine too\n")
    assert resolve_scenario("paper") == Path("paper")
    assert resolve_scenario("paper.yaml") == Path("paper.yaml")
    assert resolve_scenario(Path("paper.yaml")) == Path("paper.yaml")
    mine = tmp_path / "elsewhere.yaml"
    mine.write_text("x\n")
    assert resolve_scenario(str(mine)) == mine  # an absolute path, as given


def test_a_relative_path_is_relative_to_the_current_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    assert resolve_scenario("scenarios/paper.yaml") == Path("scenarios/paper.yaml")
    # elsewhere the same path names no file; it is a path, not a name, so it is not looked up
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioNotFound, match=r"^scenarios/paper\.yaml: no such scenario file;"):
        resolve_scenario("scenarios/paper.yaml")


def test_an_unknown_name_lists_the_shipped_ones_and_says_a_path_works(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioNotFound) as caught:
        resolve_scenario("papr")
    error = caught.value
    assert isinstance(error, FormationError)  # formation-run reports it with exit status 2
    assert error.argument == "papr"
    assert error.choices == list(shipped_scenarios())
    message = str(error)
    assert message.startswith("papr: no such file, nor a shipped scenario; shipped scenarios: ")
    for name in shipped_scenarios():
        assert repr(name) in message
    assert "a path to a scenario file" in message


def test_a_directory_or_nothing_is_not_a_scenario(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    with pytest.raises(ScenarioNotFound, match=r"^runs: is a directory, not a scenario file;"):
        resolve_scenario("runs")
    with pytest.raises(ScenarioNotFound, match=r"^'': expected a scenario name or file, got an empty string;"):
        resolve_scenario("")


# -- the layout choice, on fake installs ------------------------------------------------------------


def _fake_package(root: Path, monkeypatch) -> Path:
    """``root/formation/``, made what ``importlib.resources.files("formation")`` returns."""
    package = root / "formation"
    package.mkdir(parents=True)
    monkeypatch.setattr(shipped, "files", lambda name: package if name == "formation" else None)
    return package


def test_a_wheel_layout_finds_the_folders_inside_the_package(tmp_path, monkeypatch):
    package = _fake_package(tmp_path / "site-packages", monkeypatch)
    (package / "robots").mkdir()
    (tmp_path / "site-packages" / "robots").mkdir()  # some other distribution's folder: not ours
    assert shipped._shipped_dir("robots") == package / "robots"


def test_a_checkout_layout_finds_the_folders_beside_the_package(tmp_path, monkeypatch):
    package = _fake_package(tmp_path / "checkout", monkeypatch)
    (tmp_path / "checkout" / "scenarios").mkdir()
    assert shipped._shipped_dir("scenarios") == tmp_path / "checkout" / "scenarios"


def test_with_neither_the_installed_location_is_named(tmp_path, monkeypatch):
    # the message of a missing file then points where a wheel would have put it
    package = _fake_package(tmp_path / "broken", monkeypatch)
    assert shipped._shipped_dir("robots") == package / "robots"
