"""Scenario gains left out or ``auto`` (derived by formation.auto_gains), explicit numbers winning, and the pre-check.

What is checked: a gain left out is the rule's value at the initial state
(the damping loop's rate ``λ_max(H⁻¹B)`` is ω_B exactly, one shared edge gain);
numbers in the file win per robot and per joint; every shipped scenario writes
all its gains (nothing is derived, so they run as before); ``formation-run``
warns about each violated margin on stderr, one line naming the robot and
joint, the gain, the bound and a value that passes (and that value does pass);
``--refuse-unstable`` exits 2 with nothing written; a diverged run's message
points back to the pre-check; ``summary.json`` records the gains and the check;
the compiled loop runs derived gains exactly as the reference path does.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import require_native_backend
from formation.auto_gains import derive_gains
from formation.cli import main
from formation.fast import simulate_fast
from formation.shipped import ROBOTS_DIR
from formation.scenario import build, load_scenario, parse_scenario
from formation.simulation import simulate
from test_fast_path import assert_same

ROOT = Path(__file__).resolve().parent.parent
ARM = str(ROBOTS_DIR / "planar_2dof.urdf")

#: Three planar arms in a chain with no gain written at all.
AUTO = {
    "name": "auto_gains",
    "robots": [
        {"name": "1", "urdf": ARM, "initial": {"q": [0.3, 1.2]}},
        {"name": "2", "urdf": ARM, "base": {"xyz": [0, 0.5, 0]}, "initial": {"q": [0.1, 1.0]}},
        {"name": "3", "urdf": ARM, "base": {"xyz": [0, 1.0, 0]}, "initial": {"q": [0.4, 1.6]}},
    ],
    "leader": "1",
    "edges": [{"i": "1", "j": "2"}, {"i": "2", "j": "3", "gain": "auto"}],
    "controller": {"type": "tracking"},
    "reference": {"kind": "sinusoid", "offset": [0.3, 1.2], "amplitude": 0.3, "frequency": 0.5},
    "simulation": {"duration": 0.4, "control_period": 1e-3},
}


def write(doc: dict, tmp_path: Path) -> Path:
    path = tmp_path / f"{doc['name']}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def built(doc: dict, tmp_path: Path):
    path = write(doc, tmp_path)
    return build(parse_scenario(path.read_text(), path))


def unstable(tmp_path: Path, **simulation) -> Path:
    """The leader's damping far beyond its elbow's zero-order-hold bound at Δt = 1 ms (the rest given or derived)."""
    doc = copy.deepcopy(AUTO)
    doc["name"] = "unstable"
    doc["controller"] = {"type": "tracking", "damping": 100, "lam": 20, "beta": 5, "epsilon": 10}
    doc["robots"][1]["gains"] = {"damping": "auto"}
    doc["robots"][2]["gains"] = {"damping": "auto"}
    doc["simulation"] = {"duration": 2, "control_period": 1e-3, **simulation}
    return write(doc, tmp_path)


# -- derived and given ----------------------------------------------------------------------------


def test_left_out_gains_are_the_rules_values(tmp_path):
    b = built(AUTO, tmp_path)
    states = {name: state.q for name, state in b.initial.items()}
    rule = derive_gains(b.graph, 1e-3, controller="delayed", initial_states=states)
    controller = b.controller
    for name, robot in b.graph.robots.items():
        # derived damping is constant by default (damping_shape="inertia" makes it ω_B H(q): test_gains_along_motion.py)
        np.testing.assert_array_equal(np.diag(controller.damping[name]), rule.damping[name])
        assert controller.inertia_damping[name] == rule.inertia_damping[name] == 0.0
        acting = controller.damping[name]
        # the rule's definition: the damping loop's fastest rate at the initial state is ω_B = 2π/(20 Δt)
        rate = np.max(np.real(np.linalg.eigvals(np.linalg.solve(robot.mass_matrix(states[name]), acting))))
        assert rate == pytest.approx(2 * np.pi / (20 * 1e-3), rel=1e-12)
        assert controller.beta[name] == rule.beta[name]
    np.testing.assert_allclose(controller.lam, 2 * np.pi / (20 * 1e-3) / 10 * np.eye(2), rtol=1e-15, atol=0)  # λ = ω_o
    assert controller.epsilon["2"] == rule.epsilon["2"] and controller.epsilon["3"] == rule.epsilon["3"]
    gains = [float(np.asarray(e.gain)[0, 0]) for e in b.graph.edges]
    for edge, k in zip(b.graph.edges, gains):
        np.testing.assert_array_equal(edge.gain, k * np.eye(2))  # K_e = k I
    assert gains[0] == gains[1] == pytest.approx(min(float(rule.edge_gains[e.name]) for e in b.graph.edges), rel=0)  # one shared K
    table = b.gains.table
    assert table["robots"]["2"]["damping"]["derived"] == [True, True]
    assert table["edges"]["1-2"]["derived"] and table["lam"]["derived"]
    assert "controller.lam" in table["derived"] and "edges[0].gain" in table["derived"] and "edges[1].gain" in table["derived"]
    assert b.gains.violations == []


def test_explicit_numbers_win_per_robot_and_per_joint(tmp_path):
    doc = copy.deepcopy(AUTO)
    doc["controller"].update(lam=20, damping=3)
    doc["robots"][1]["gains"] = {"damping": [4, "auto"], "beta": 7}
    doc["edges"][0]["gain"] = 25
    b = built(doc, tmp_path)
    damping = b.controller.damping
    np.testing.assert_array_equal(damping["1"], 3 * np.eye(2))  # the controller's number
    assert damping["2"][0, 0] == 4.0  # robot 2's own number for its shoulder ...
    states = {name: state.q for name, state in b.initial.items()}
    rule = derive_gains(b.graph, 1e-3, controller="delayed", initial_states=states, damping={"2": [4, "auto"]})
    assert damping["2"][1, 1] == rule.damping["2"][1] and damping["2"][1, 1] != 4.0  # ... and its elbow derived
    np.testing.assert_array_equal(b.controller.lam, 20 * np.eye(2))
    assert b.controller.beta["2"] == 7
    np.testing.assert_array_equal(b.graph.edges[0].gain, 25 * np.eye(2))
    table = b.gains.table
    assert table["robots"]["2"]["damping"]["derived"] == [False, True]
    assert table["robots"]["1"]["damping"] == {"value": [3.0, 3.0], "derived": [False, False], "rule": "given"}
    assert table["robots"]["2"]["beta"] == {"value": 7.0, "derived": False, "rule": "given"}
    assert not table["edges"]["1-2"]["derived"] and table["edges"]["2-3"]["derived"]


#: Shipped teams that write no gain at all (tests/test_shipped_teams.py checks them).
AUTO_TEAMS = {"own_arms", "kinova_pair", "baxter_arms"}
#: Shipped teams that derive every gain too but show one controller only (tracking: the
#: compiled-loop tests run them, tests/pose_teams.py; regulation on distance edges:
#: tests/test_distance_edges.py).
DERIVED_TEAMS = {"panda_xarm7_pose", "z1_distances"}
#: Shipped teams of robots that move, no gain written (tests/test_moving_shipped.py runs them).
MOVING_TEAMS = {"fleet_v", "free_flyers", "mobile_manipulator"}


@pytest.mark.parametrize(
    "path",
    sorted(p for p in (ROOT / "scenarios").glob("*.yaml") if p.stem not in AUTO_TEAMS | DERIVED_TEAMS | MOVING_TEAMS),
    ids=lambda p: p.stem,
)
def test_shipped_scenarios_write_every_gain_and_pass_the_precheck(path):
    b = build(load_scenario(path))
    assert b.gains.table["derived"] == []  # nothing derived: they build the controllers they always built
    assert b.gains.precheck == "done" and b.gains.violations == []


@pytest.mark.parametrize("name", sorted(DERIVED_TEAMS | MOVING_TEAMS))
def test_shipped_teams_with_derived_gains_derive_them_all_and_pass_the_precheck(name):
    b = build(load_scenario(ROOT / "scenarios" / f"{name}.yaml"))
    table = b.gains.table
    assert table["derived"] and all(entry["derived"] for entry in table["edges"].values())
    assert b.gains.precheck == "done" and b.gains.violations == []


def test_check_marks_each_gain_derived_or_given(tmp_path, capsys):
    doc = copy.deepcopy(AUTO)
    doc["robots"][1]["gains"] = {"damping": [4, "auto"]}
    assert main([str(write(doc, tmp_path)), "--check"]) == 0
    out = capsys.readouterr().out
    assert "  controller  λ = 31.4159 1/s (derived)" in out
    assert "    joint shoulder  B = 4 N·m·s/rad (given)" in out
    lines = out.splitlines()
    robot_2 = lines.index(next(line for line in lines if line.startswith("  robot 2:")))
    assert lines[robot_2 + 1] == "    joint shoulder  B = 4 N·m·s/rad (given)" and lines[robot_2 + 2].endswith("(derived)")
    assert sum(1 for line in lines if line.startswith("  edge ") and line.endswith("(derived)")) == 2
    assert "stability pre-check: every sampled-data margin holds at the initial state" in out


# -- the pre-check ---------------------------------------------------------------------------------


def test_violated_margin_is_one_warning_line_and_the_offered_value_passes(tmp_path, capsys):
    path = unstable(tmp_path)
    out_dir = tmp_path / "out"
    code = main([str(path), "--out", str(out_dir), "--no-viz", "--no-figures"])
    captured = capsys.readouterr()
    assert code == 1, captured  # it was warned about, and it diverges
    warnings = [line for line in captured.err.splitlines() if line.startswith("formation-run: warning: stability pre-check:")]
    assert len(warnings) == 1, captured.err
    assert warnings[0].startswith("formation-run: warning: stability pre-check: robot '1' joint 'elbow': damping B = 100 N·m·s/rad exceeds its bound ")
    error = [line for line in captured.err.splitlines() if line.startswith("formation-run: error: the run diverged")]
    assert error and error[0].endswith("(the stability pre-check flagged 1 margin before the run: see above / summary.json stability_check)")
    summary = json.loads((out_dir / "summary.json").read_text())
    (violation,) = summary["stability_check"]["violations"]
    assert violation["subject"] == "robot '1' joint 'elbow'" and violation["value"] == 100.0
    assert violation["passing_value"] < violation["bound"] < violation["value"]
    assert f"{violation['bound']:.4g} N·m·s/rad" in warnings[0] and f"{violation['passing_value']:.4g} N·m·s/rad passes" in warnings[0]
    assert summary["gains"]["robots"]["1"]["damping"] == {"value": [100.0, 100.0], "derived": [False, False], "rule": "given"}
    # the value offered passes: written for that joint, the pre-check is silent
    doc = yaml.safe_load(path.read_text())
    doc["robots"][0]["gains"] = {"damping": [100, violation["passing_value"]]}
    doc["name"] = "fixed"
    assert built(doc, tmp_path).gains.violations == []


def test_refuse_unstable_exits_2_before_anything_is_written(tmp_path, capsys):
    out_dir = tmp_path / "out"
    code = main([str(unstable(tmp_path)), "--out", str(out_dir), "--no-viz", "--refuse-unstable"])
    captured = capsys.readouterr()
    assert code == 2, captured
    assert "Traceback" not in captured.err
    assert "formation-run: error: the stability pre-check flagged 1 gain outside the sampled-data bounds" in captured.err
    assert "--refuse-unstable: nothing was run" in captured.err
    assert not out_dir.exists()
    assert main([str(unstable(tmp_path)), "--check", "--refuse-unstable"]) == 2
    assert main([str(unstable(tmp_path)), "--check"]) == 0  # a warning by default


def test_a_divergence_the_precheck_did_not_flag_says_so(tmp_path, capsys):
    doc = copy.deepcopy(AUTO)
    doc["simulation"]["state_limit"] = 1.3  # the leader's elbow passes 1.3 rad soon: stopped as diverged
    out_dir = tmp_path / "out"
    assert main([str(write(doc, tmp_path)), "--out", str(out_dir), "--no-viz", "--no-figures", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "stability pre-check:" not in err.split("error:")[0]  # no warning before
    assert err.rstrip().endswith("(the stability pre-check found no margin violated at the initial state: look at the motion away from it)")
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["stability_check"] == {"checked": True, "note": None, "violations": []}
    assert summary["gains"]["derived"]


# -- the compiled loop ------------------------------------------------------------------------------


def test_compiled_equals_reference_with_derived_gains(tmp_path):
    require_native_backend()
    b = built(AUTO, tmp_path)
    reference = simulate(b.controller, b.settings, b.initial)
    assert reference.completed
    assert_same(reference, simulate_fast(b.controller, b.settings, b.initial), tol=1e-9)


def _massless_link_scenario(tmp_path, controller: dict) -> Path:
    """Two planar arms whose forearm has no mass or inertia: H is singular at every state."""
    import re

    text = (ROOT / "robots" / "planar_2dof.urdf").read_text()
    start = text.index('<link name="link2"')
    end = text.index("</link>", start)
    link = re.sub(r'<mass value="[^"]*"\s*/>', '<mass value="0"/>', text[start:end])
    link = re.sub(r'i(xx|yy|zz)="[^"]*"', lambda m: f'i{m.group(1)}="0"', link)
    (tmp_path / "massless.urdf").write_text(text[:start] + link + text[end:])
    doc = {
        "name": "massless",
        "robots": [{"name": "1", "urdf": "massless.urdf"}, {"name": "2", "urdf": "massless.urdf", "base": {"xyz": [0, 0.5, 0]}}],
        "leader": "1",
        "edges": [{"i": "1", "j": "2", "constraint": "joint_sync", **({"gain": 20} if controller.get("damping") else {})}],
        "controller": controller,
        "reference": {"kind": "sinusoid", "offset": 0, "amplitude": 0.3, "frequency": 0.5},
        "simulation": {"duration": 0.01, "control_period": 1e-3},
    }
    path = tmp_path / "massless.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_a_singular_inertia_is_a_clear_message_not_a_traceback(tmp_path, capsys):
    # The model itself is refused when it is loaded (formation.model_checks), at the robot's
    # URDF and naming the link, whether the gains are written or left to auto: nothing runs.
    for controller in ({"type": "tracking", "damping": 4, "lam": 20, "beta": 5, "epsilon": 10}, {"type": "tracking"}):
        path = _massless_link_scenario(tmp_path, controller)
        assert main([str(path), "--check"]) == 2
        err = capsys.readouterr().err
        assert "robots[0].urdf: robot '1': link 'link2' (moved by joint 'elbow') and the links beyond it have no mass" in err
        assert len(err.splitlines()) == 1
        assert "Traceback" not in err
