"""The shipped "bring your own arms" teams: no gain written anywhere, and every one converges.

``own_arms`` (xArm7 leading an SO-101 and a UR10 in task space),
``kinova_pair`` (continuous joints across ±π) and ``baxter_arms`` (two arms of
one URDF) derive all their gains from the models (docs/gains.md). Each must
pass the stability pre-check and converge below 1e-3 (m or rad) over the final
second at 1 ms, under the controller it ships with and under the two others
(the tracking law with instant propagation, and regulation to a constant goal,
the same team otherwise).
"""

from __future__ import annotations

import copy

import pytest
import yaml

from formation.runner import run_scenario
from formation.scenario import parse_scenario
from formation.shipped import shipped_scenarios

TEAMS = ("own_arms", "kinova_pair", "baxter_arms")
GAIN_KEYS = {"damping", "lam", "beta", "epsilon", "gain", "leader_stiffness", "posture_gain", "gains"}
TOLERANCE = 1e-3  # m or rad, over the final second


def _document(name: str) -> dict:
    return yaml.safe_load(shipped_scenarios()[name].read_text())


def _numbers_for_gains(node, path=()):
    """Every gain key of a scenario document that holds something other than 'auto'."""
    found = []
    if isinstance(node, dict):
        for key, value in node.items():
            if key in GAIN_KEYS and value != "auto":
                found.append(".".join(map(str, path + (key,))))
            found += _numbers_for_gains(value, path + (key,))
    elif isinstance(node, list):
        for k, item in enumerate(node):
            found += _numbers_for_gains(item, path + (k,))
    return found


def _variant(document: dict, controller: str) -> dict:
    """The same team under another controller: instant tracking, or regulation to a goal."""
    document = copy.deepcopy(document)
    document["name"] = f"{document['name']}_{controller}"
    if controller == "instant":
        document["controller"]["propagation"] = "instant"
    elif controller == "regulation":
        document["controller"] = {"type": "regulation"}
        leader = next(r for r in document["robots"] if r["name"] == document["leader"])
        # a goal 0.1 rad from the leader's start on every joint (expressions such as 'pi' kept as text)
        document["reference"] = {
            "kind": "constant",
            "position": [f"({q}) + 0.1" if isinstance(q, str) else q + 0.1 for q in leader["initial"]["q"]],
        }
    return document


@pytest.mark.parametrize("name", TEAMS)
def test_a_shipped_team_writes_no_gain(name):
    assert _numbers_for_gains(_document(name)) == []


@pytest.mark.parametrize("controller", ["shipped", "instant", "regulation"])
@pytest.mark.parametrize("name", TEAMS)
def test_a_shipped_team_converges_with_derived_gains(name, controller, tmp_path):
    document = _document(name)
    if controller != "shipped":
        document = _variant(document, controller)
    scenario = parse_scenario(yaml.safe_dump(document, sort_keys=False), shipped_scenarios()[name])
    outcome = run_scenario(scenario, tmp_path / "out", figures=False)
    summary = outcome.summary
    assert summary["stability_check"]["checked"] and summary["stability_check"]["violations"] == []
    assert summary["gains"]["derived"], "the gains were derived"
    assert outcome.status == "completed", summary["stop_reason"]
    leader = summary["leader_error"]["final_window_max"]
    edges = {edge: record["final_window_max"] for edge, record in summary["formation_errors"].items()}
    print(f"{name} ({controller}): leader {leader:.3g}, edges {edges}, engine {summary['settings'].get('backend')}")
    assert leader < TOLERANCE and max(edges.values()) < TOLERANCE, (leader, edges)
