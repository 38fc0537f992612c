"""Build once, run many: a worker's runs of one team, sharing parsed URDFs and compiled models, equal a fresh
``formation-run`` of each point bit for bit, on both engines, with derived gains and imperfections seeded per point."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from formation.native import native_available
from formation.runner import simulate_scenario
from formation.study import parse_study
from formation.study.points import BaseScenario, resolve_point, study_points
from formation.study.task import metric_value
from formation.study.team import TeamCache

ROOT = Path(__file__).resolve().parents[1]
LOSSY = ROOT / "scenarios" / "paper_lossy.yaml"  # delay, loss and sensing noise, each seeded

# three points of one team: other starts, other seeds of the network's losses and of the encoders' noise, and
# the edge gains and the followers' damping left to the rule (derived at each point's own initial state)
STUDY = f"""
scenario: {LOSSY}
set:
  simulation.duration: 0.2
  outputs.figures: false
  edges[0].gain: auto
  edges[3].gain: auto
  robots[2].gains.damping: auto
combine: zip
vary:
  robots[1].initial.q: [[0.3, -0.2], [-1.0, 0.5], [0.8, 1.1]]
  robots[3].initial.v: [[0.0, 0.0], [0.5, -0.5], [-1.0, 0.2]]
  network.seed: [1, 7, 11]
  sensing.seed: [2, 8, 12]
metrics: [leader_error.final_window_max, formation_errors.*.final_window_max, formation_errors.1-2.final]
"""


def points(tmp_path: Path):
    file = tmp_path / "study.yaml"
    file.write_text(STUDY, encoding="utf-8")
    spec = parse_study(STUDY, file)
    base = BaseScenario(LOSSY)
    return spec, [resolve_point(spec, base, point) for point in study_points(spec, base)]


def scenario_file(document: dict, path: Path) -> Path:
    """The point's scenario as a file ``formation-run`` reads (URDF paths made absolute)."""
    document = json.loads(json.dumps(document))
    for robot in document["robots"]:
        if "urdf" in robot and not Path(robot["urdf"]).is_absolute():
            robot["urdf"] = str((LOSSY.parent / robot["urdf"]).resolve())
    path.write_text(yaml.safe_dump(document), encoding="utf-8")
    return path


def fresh_run(file: Path, out: Path, engine: str) -> tuple[dict, dict]:
    """``formation-run`` of ``file`` in a process of its own: its result.npz arrays and summary.json."""
    done = subprocess.run(
        [sys.executable, "-m", "formation.cli", str(file), "--out", str(out), "--engine", engine, "--no-viz",
         "--no-browser", "--no-figures", "-q"],
        capture_output=True, text=True, timeout=600,
    )
    assert done.returncode in (0, 1), done.stderr
    with np.load(out / "result.npz") as arrays:
        result = {name: arrays[name] for name in arrays.files if name != "meta"}
    return result, json.loads((out / "summary.json").read_text())


def arrays_of(result, path: Path) -> dict:
    result.save(path)
    with np.load(path) as arrays:
        return {name: arrays[name] for name in arrays.files if name != "meta"}


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_runs_sharing_a_team_equal_fresh_formation_runs_bit_for_bit(tmp_path, engine):
    if engine == "fast" and not native_available():
        pytest.skip("the compiled loop is not built")
    spec, resolved = points(tmp_path)
    assert len({item.key for item in resolved}) == 3
    teams = TeamCache()
    shared = []
    for k, item in enumerate(resolved):
        built, result, summary = simulate_scenario(item.scenario, engine=engine, teams=teams)
        shared.append((arrays_of(result, tmp_path / f"shared-{k}.npz"), summary, built))
    stats = teams.stats()
    assert stats["urdf_loads"] == 1 and stats["urdf_hits"] == 3 * 5 - 1  # one URDF, five arms, three points
    if engine == "fast":
        assert stats == stats | {"team_builds": 1, "team_hits": 2}
    for k, (item, (arrays, summary, built)) in enumerate(zip(resolved, shared)):
        assert built.gains.table["edges"]["1-2"]["derived"]  # the rule, at this point's own start
        expected, written = fresh_run(scenario_file(item.document, tmp_path / f"point-{k}.yaml"), tmp_path / f"run-{k}", engine)
        assert summary["settings"]["engine"] == written["settings"]["engine"] == engine
        assert summary["imperfections"] and summary["imperfections"] == written["imperfections"]
        assert sorted(arrays) == sorted(expected) and "u/5" in expected
        for name, array in expected.items():
            assert arrays[name].dtype == array.dtype and arrays[name].shape == array.shape, name
            assert arrays[name].tobytes() == array.tobytes(), f"point {k}: {name} differs"
        for metric in spec.metrics:
            assert metric_value(summary, metric) == metric_value(written, metric) or (
                np.isnan(metric_value(summary, metric)) and np.isnan(metric_value(written, metric)))
        assert summary["gains"] == written["gains"] and summary["stability_check"] == written["stability_check"]
    # the points differ: each run took its own numbers, not the first point's
    assert shared[0][0]["q/2"].tobytes() != shared[1][0]["q/2"].tobytes()


def test_a_team_of_other_models_is_built_anew(tmp_path):
    """A base rotated about x changes each model's gravity: the same graph, other compiled models."""
    if not native_available():
        pytest.skip("the compiled loop is not built")
    spec, resolved = points(tmp_path)
    teams = TeamCache()
    simulate_scenario(resolved[0].scenario, engine="fast", teams=teams)
    document = json.loads(json.dumps(resolved[1].document))
    for robot in document["robots"]:
        robot["base"]["rpy"] = [0.3, 0, 0]
    from formation.scenario import parse_scenario

    tilted = parse_scenario(yaml.safe_dump(document), LOSSY)
    _, result, _ = simulate_scenario(tilted, engine="fast", teams=teams)
    assert teams.stats()["team_builds"] == 2 and teams.stats()["team_hits"] == 0
    _, alone, _ = simulate_scenario(tilted, engine="fast")
    assert result.q["3"].tobytes() == alone.q["3"].tobytes()


@pytest.mark.parametrize("keep, metrics, checked", [
    ("none", ("leader_error.final_window_max", "formation_errors.*.final", "lyapunov.max_increase"), False),
    ("none", ("leader_error.final_window_max", "margins_along_run.time"), True),
    ("none", ("formation_errors.1-2.final", "stability_check.checked"), True),
    ("none", ("gains.outer_rate",), True),
    ("summary", ("leader_error.final_window_max",), True),
])
def test_the_checks_run_only_where_they_are_read(tmp_path, monkeypatch, keep, metrics, checked):
    # the margins along the run and the pre-check can each cost as much as a short run: a row that reads
    # neither pays for none, its run is reduced in the loop (run_reduced), and its metrics are the same
    from formation import compiled, runner
    from formation.scenario import resolve_gains
    from formation.study.task import RunTask, run_task

    calls = {"margins": 0, "precheck": 0, "reduced": 0}

    def counted(module, name, key):
        real = getattr(module, name)

        def call(*args, **kwargs):
            calls[key] += 1
            return real(*args, **kwargs)
        monkeypatch.setattr(module, name, call)
    counted(runner, "margins_along_run", "margins")
    counted(resolve_gains, "stability_margins", "precheck")
    counted(compiled.CompiledFormation, "run_reduced", "reduced")
    _, resolved = points(tmp_path)
    task = RunTask(resolved[0].key, resolved[0].scenario, metrics, "fast", keep, str(tmp_path / "runs"))
    row = run_task(task)
    assert row["status"] == "completed"
    assert calls == {"margins": int(checked), "precheck": int(checked), "reduced": int(not checked)}
    _, _, summary = simulate_scenario(resolved[0].scenario, engine="fast")
    for metric in metrics:
        np.testing.assert_equal(row[metric], metric_value(summary, metric))
    if keep == "summary":
        written = json.loads((tmp_path / "runs" / resolved[0].key / "summary.json").read_text())
        assert "margins_along_run" in written and written["margins_along_run"] == summary["margins_along_run"]


# points of one team that differ in their starts only, every gain written: the build is made once per worker
STARTS = f"""
scenario: {LOSSY}
set:
  simulation.duration: 0.2
  outputs.figures: false
combine: zip
vary:
  robots[1].initial.q: [[0.3, -0.2], [-1.0, 0.5], [0.8, 1.1]]
  robots[3].initial.v: [[0.0, 0.0], [0.5, -0.5], [-1.0, 0.2]]
metrics: [leader_error.final_window_max, formation_errors.*.final_window_max]
"""


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_starts_of_one_build_equal_fresh_formation_runs_bit_for_bit(tmp_path, engine):
    if engine == "fast" and not native_available():
        pytest.skip("the compiled loop is not built")
    file = tmp_path / "study.yaml"
    file.write_text(STARTS, encoding="utf-8")
    spec = parse_study(STARTS, file)
    base = BaseScenario(LOSSY)
    resolved = [resolve_point(spec, base, point) for point in study_points(spec, base)]
    teams = TeamCache()
    shared = []
    for k, item in enumerate(resolved):
        built, result, summary = simulate_scenario(item.scenario, engine=engine, teams=teams, margins=False, precheck=False)
        assert built.reads_initial == () and built.scenario is item.scenario
        shared.append((arrays_of(result, tmp_path / f"shared-{k}.npz"), summary))
    stats = teams.stats()
    assert stats["start_hits"] == 2 and stats["urdf_loads"] == 1 and stats["urdf_hits"] == 4  # built once
    if engine == "fast":
        assert stats["team_builds"] == 1 and stats["team_hits"] == 0  # and one compiled loop
    for k, (item, (arrays, summary)) in enumerate(zip(resolved, shared)):
        expected, written = fresh_run(scenario_file(item.document, tmp_path / f"point-{k}.yaml"), tmp_path / f"run-{k}", engine)
        assert summary["imperfections"] and summary["imperfections"] == written["imperfections"]
        assert sorted(arrays) == sorted(expected)
        for name, array in expected.items():
            assert arrays[name].tobytes() == array.tobytes(), f"point {k}: {name} differs"
        for metric in spec.metrics:
            np.testing.assert_equal(metric_value(summary, metric), metric_value(written, metric))
        assert summary["stability_check"]["checked"] is False and written["stability_check"]["checked"] is True
    assert shared[0][0]["q/2"].tobytes() != shared[1][0]["q/2"].tobytes()


def other_start(scenario):
    """``scenario`` with every robot's joints and root started elsewhere (the rest as it is)."""
    from dataclasses import replace

    def moved(spec):
        changes = {}
        if spec.q0:
            changes["q0"] = tuple(q + 0.05 for q in spec.q0)
        if spec.v0:
            changes["v0"] = tuple(v - 0.1 for v in spec.v0)
        if spec.pose is not None:
            changes["pose"] = (tuple(x + 0.05 for x in spec.pose[0]), spec.pose[1])
        return replace(spec, **changes)
    return replace(scenario, robots=tuple(moved(spec) for spec in scenario.robots))


@pytest.mark.parametrize("name", ["paper", "paper_instant", "regulation", "paper_lossy", "waypoints", "frame_offset",
                                  "z1_row", "kinova_pair", "z1_distances", "ur5_pandas"])
def test_a_build_for_another_start_is_a_fresh_build_of_it(name):
    """Where the build read the starts for nothing but the states, another start of it runs as a fresh build does;
    where it derived more from them (offsets, gains, reference, postures) it is refused."""
    from formation.scenario import build, load_scenario
    from formation.scenario.build import with_starts
    from formation.simulation import simulate

    scenario = load_scenario(ROOT / "scenarios" / f"{name}.yaml").with_duration(0.3)
    built = build(scenario, precheck=False)
    moved = other_start(scenario)
    if built.reads_initial:
        with pytest.raises(ValueError, match="derived its"):
            with_starts(built, moved)
        return
    simulate(built.controller, built.settings, built.initial, imperfections=built.imperfections)  # (a run before)
    again, fresh = with_starts(built, moved), build(moved, precheck=False)
    assert again.controller is built.controller and fresh.initial.keys() == again.initial.keys()
    for robot in fresh.initial:
        assert fresh.initial[robot].q.tobytes() == again.initial[robot].q.tobytes()
        assert fresh.initial[robot].v.tobytes() == again.initial[robot].v.tobytes()
    ours = simulate(again.controller, again.settings, again.initial, imperfections=again.imperfections)
    theirs = simulate(fresh.controller, fresh.settings, fresh.initial, imperfections=fresh.imperfections)
    assert ours.status == theirs.status
    for robot in theirs.robot_names:
        assert ours.q[robot].tobytes() == theirs.q[robot].tobytes() and ours.u[robot].tobytes() == theirs.u[robot].tobytes()


@pytest.mark.parametrize("name", ["paper", "free_flyers", "ur5_pandas"])
def test_same_but_starts_is_equality_without_the_starts(name):
    """same_but_starts(a, b) (asked of every point of a study) is without_starts(a) == without_starts(b): true for other
    starts, other line numbers; false for another gain, another robot's URDF, a robot fewer."""
    from formation.scenario import load_scenario
    from dataclasses import replace

    from formation.scenario.build import same_but_starts, without_starts

    scenario = load_scenario(ROOT / "scenarios" / f"{name}.yaml")
    first = scenario.robots[0]
    others = [
        other_start(scenario),
        replace(scenario, lines={}),
        replace(scenario, robots=(replace(first, damping=(7.5,)),) + scenario.robots[1:]),
        replace(scenario, robots=(replace(first, urdf=first.urdf.with_name("other.urdf")),) + scenario.robots[1:]),
        replace(scenario, robots=scenario.robots[:-1]),
        replace(scenario, simulation=replace(scenario.simulation, duration=scenario.simulation.duration + 1.0)),
    ]
    answers = [same_but_starts(scenario, other) for other in others]
    assert answers == [without_starts(scenario) == without_starts(other) for other in others]
    assert answers == [True, True, False, False, False, False]


def test_points_of_starts_run_side_by_side_give_each_points_own_row(tmp_path):
    """A batch of random starts (one of them diverging at once) runs in one group; every row is the row of the
    point run alone, bit for bit."""
    if not native_available():
        pytest.skip("the compiled loop is not built")
    from formation.study.task import run_batch, run_task, side_by_side_groups, task_for

    text = STARTS.replace("[[0.0, 0.0], [0.5, -0.5], [-1.0, 0.2]]", "[[0.0, 0.0], [2000.0, 0.0], [-1.0, 0.2]]")
    file = tmp_path / "study.yaml"
    file.write_text(text, encoding="utf-8")
    spec = parse_study(text, file)
    base = BaseScenario(LOSSY)
    tasks = tuple(task_for(spec, resolve_point(spec, base, point), tmp_path) for point in study_points(spec, base))
    assert [len(group) for group in side_by_side_groups(tasks)] == [3]
    together = run_batch(tasks)
    assert [row["status"] for row, _ in together] == ["completed", "diverged", "completed"]
    for (row, seconds), task in zip(together, tasks):
        assert seconds > 0
        single = run_task(task)  # alone on this worker, and a fresh build's whole run
        _, _, fresh = simulate_scenario(task.scenario, engine="fast")
        for key in ("key", "status", "converged", "reason", *spec.metrics):
            np.testing.assert_equal(row[key], single[key])
        for metric in spec.metrics:
            np.testing.assert_equal(row[metric], metric_value(fresh, metric))
        assert row["reason"] == fresh["stop_reason"]


def test_another_start_of_an_edited_urdf_is_built_anew(tmp_path):
    """A kept build serves another start only while its URDFs' content is the same: a file edited during a study is
    read again (its new masses reach the run), as a fresh ``formation-run`` would read it."""
    from dataclasses import replace

    from formation.scenario import load_scenario

    urdf = tmp_path / "arm.urdf"
    urdf.write_text((ROOT / "robots" / "planar_2dof.urdf").read_text(encoding="utf-8"), encoding="utf-8")
    scenario = load_scenario(ROOT / "scenarios" / "paper_instant.yaml").with_duration(0.1)
    scenario = replace(scenario, robots=tuple(replace(spec, urdf=urdf) for spec in scenario.robots))
    teams = TeamCache()
    first = teams.build(scenario, precheck=False)
    assert first.reads_initial == ()
    again = teams.build(other_start(scenario), precheck=False)
    assert teams.stats()["start_hits"] == 1 and again.controller is first.controller

    urdf.write_text(urdf.read_text(encoding="utf-8").replace('<mass value="1.2"/>', '<mass value="1.5"/>'),
                    encoding="utf-8")
    edited = teams.build(other_start(other_start(scenario)), precheck=False)
    assert teams.stats()["start_hits"] == 1 and edited.controller is not first.controller
    masses = {robot.name: [inertia.mass for inertia in robot.model.inertias] for robot in edited.controller.graph.robots.values()}
    assert all(1.5 in values and 1.2 not in values for values in masses.values()), masses
