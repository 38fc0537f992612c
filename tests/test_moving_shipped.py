"""The shipped teams of robots that move, run as a user runs them: by name, no gain written, on the reference path.

``fleet_v`` (seven holonomic bases in a V) and ``free_flyers`` (three free flyers,
full-pose edges) use instant propagation: by Theorem 2 every error converges to
zero once the leader's waypoints come to rest, at the rates the derived gains
set (the leader's ``λ``, each follower's ``ε``), so the final second's errors are
held to that decay from the errors at the last waypoint. ``mobile_manipulator``
(TIAGo on a planar root with a UR5 and a Panda) uses delayed propagation: by
Theorem 3 its steady errors are ``c·Δt``, so the same team with the same gains at
half the period has half the errors (log-log slope ≈ 1). (Theorem 1 on a cycle
of free flyers and holonomic bases is tests/test_moving_theorems.py's.) Each team
runs alike on both engines, to 1e-9 on every recorded array, over its whole run
or, for the fleet, its first 5 s (the reference path's pace sets how long).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml

from conftest import require_native_backend
from formation.runner import run_scenario
from formation.scenario import build, load_scenario, parse_scenario
from formation.shipped import shipped_scenarios
from formation.simulation import simulate
from test_fast_path import assert_same
from test_shipped_teams import _numbers_for_gains

MOVING_TEAMS = ("fleet_v", "free_flyers", "mobile_manipulator")


def _document(name: str) -> dict:
    return yaml.safe_load(shipped_scenarios()[name].read_text())


def _run(document: dict, name: str, out):
    scenario = parse_scenario(yaml.safe_dump(document, sort_keys=False), shipped_scenarios()[name])
    # the compiled loop (roots run there too; tests/test_compiled_roots.py holds it to the reference path)
    return run_scenario(scenario, out, figures=False, replay=False, engine="fast")


@pytest.mark.parametrize("name", MOVING_TEAMS)
def test_a_moving_team_writes_no_gain_and_passes_the_precheck(name):
    assert _numbers_for_gains(_document(name)) == []
    built = build(parse_scenario(shipped_scenarios()[name].read_text(), shipped_scenarios()[name]))
    assert any(robot.root is not None for robot in built.robots)
    assert built.gains.table["derived"] and built.gains.precheck == "done" and built.gains.violations == []


#: Seconds of each team held equal on both engines (None: the whole shipped run), each about 20 s of test on
#: the reference path: fleet_v past its second waypoint (4 s) and into the turn (2500 samples of seven bases),
#: free_flyers' 11 s and mobile_manipulator's 10 s whole. ``python benchmarks/engine_gaps.py DIR`` prints the
#: gaps over every whole shipped run (DIR from ``benchmarks/bit_identity.py run``).
BOTH_ENGINES_SECONDS = {"fleet_v": 5.0, "free_flyers": None, "mobile_manipulator": None}


@pytest.mark.parametrize("name", MOVING_TEAMS)
def test_a_moving_team_runs_alike_on_both_engines(name):
    require_native_backend()
    from formation.fast import simulate_fast

    scenario = load_scenario(shipped_scenarios()[name])
    if BOTH_ENGINES_SECONDS[name] is not None:
        scenario = scenario.with_duration(BOTH_ENGINES_SECONDS[name])
    built = build(scenario)
    reference = simulate(built.controller, built.settings, built.initial)
    assert reference.completed
    assert_same(reference, simulate_fast(built.controller, built.settings, built.initial), tol=1e-9)


def _decay_bound(error_at_rest: float, rate: float, seconds: float, depth: int) -> float:
    """Theorem 2's exponential convergence after the reference is at rest: a chain of ``depth`` first-order
    decays at ``rate`` (1/s), each driven by the one before, from ``error_at_rest``, after ``seconds``:
    ``e · e^{−σt} Σ_{k<d} (σt)^k / k!``."""
    x = rate * seconds
    return error_at_rest * math.exp(-x) * sum(x**k / math.factorial(k) for k in range(depth))


def _depth(graph) -> int:
    depth = {graph.leader: 0}
    for name in graph.order:
        parent = graph.parent(name)
        if parent is not None:
            depth[name] = depth[parent] + 1
    return max(depth.values())


@pytest.mark.parametrize("name", ["fleet_v", "free_flyers"])
def test_an_instant_moving_team_converges_at_its_derived_rates(name, tmp_path):
    outcome = _run(_document(name), name, tmp_path / "out")
    summary, result = outcome.summary, outcome.result
    assert outcome.status == "completed", summary["stop_reason"]
    assert summary["settings"]["engine"] == "fast"
    assert result.max_formation_error() > 0.1  # it starts out of formation
    gains = summary["gains"]
    rate = min([gains["lam"]["value"]] + [r["epsilon"]["value"] for r in gains["robots"].values() if "epsilon" in r])
    rest = float(_document(name)["reference"]["times"][-1])  # the last waypoint: the reference at rest from here
    window = summary["final_window"]
    at_rest = int(np.searchsorted(result.time, rest))
    built = build(parse_scenario(shipped_scenarios()[name].read_text(), shipped_scenarios()[name]))
    depth = _depth(built.graph) + 1  # the leader's own decay, then each level of the tree
    seconds = float(result.time[-1]) - window - rest
    leader_rest = float(np.max(np.abs(result.leader_error[at_rest])))
    formation_rest = max(float(np.max(np.abs(r[at_rest]))) for r in result.residual.values())
    floor = 1e-9  # the integration's and the reference resolution's own error, m or rad (RK4 at 2 ms)
    assert summary["leader_error"]["final_window_max"] <= _decay_bound(leader_rest, rate, seconds, 1) + floor
    for edge, errors in summary["formation_errors"].items():
        assert errors["final_window_max"] <= _decay_bound(formation_rest, rate, seconds, depth) + floor, edge
    assert summary["converged"]


def _with_gains(document: dict, table: dict) -> dict:
    """``document`` with every gain of ``table`` (a summary's) written in: the same controller at another period."""
    document = copy.deepcopy(document)
    controller = document["controller"]
    controller["lam"] = table["lam"]["value"]
    controller["posture_gain"] = table["posture_gain"]["value"]
    for robot in document["robots"]:
        entry = table["robots"][robot["name"]]
        robot["gains"] = {"damping": entry["damping"]["value"], "beta": entry["beta"]["value"]}
        if "epsilon" in entry:
            robot["gains"]["epsilon"] = entry["epsilon"]["value"]
    for edge in document["edges"]:
        edge["gain"] = table["edges"][f"{edge['i']}-{edge['j']}"]["value"]
    return document


def test_the_mobile_manipulator_converges_and_its_errors_are_proportional_to_the_period(tmp_path):
    name = "mobile_manipulator"
    shipped = _run(_document(name), name, tmp_path / "shipped")
    assert shipped.status == "completed" and shipped.summary["converged"]
    period = shipped.summary["settings"]["simulation"]["control_period"]
    fixed = _with_gains(_document(name), shipped.summary["gains"])
    errors = {}
    for factor in (1.0, 0.5):  # the same gains at the shipped period and at half of it (a stable change)
        document = copy.deepcopy(fixed)
        document["simulation"].update(duration=6.0, control_period=factor * period)
        document["name"] = f"{name}_{factor:g}"
        outcome = _run(document, name, tmp_path / f"run_{factor:g}")
        assert outcome.status == "completed"
        summary = outcome.summary
        assert summary["gains"]["derived"] == []
        errors[factor] = (summary["leader_error"]["final_window_max"],
                          max(e["final_window_max"] for e in summary["formation_errors"].values()))
    for which in (0, 1):
        slope = math.log(errors[1.0][which] / errors[0.5][which]) / math.log(2.0)
        assert 0.5 <= slope <= 1.5, (which, errors)
