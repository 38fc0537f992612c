"""Study files without a cluster: key paths, the grid, the seeded draws, point validation, bad studies (exit 2)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from formation.runner import simulate_scenario
from formation.scenario import load_scenario
from formation.study import StudyError, parse_study
from formation.study.cli import main
from formation.study.overrides import KeyPathError, parse_key_path, set_at, with_overrides
from formation.study.points import BaseScenario, draw_sample, resolve_point, scenario_hash, study_points
from formation.study.spec import SUMMARY_SHAPE
from formation.study.task import metric_value

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.yaml"


def study(tmp_path: Path, body: str, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_text(f"scenario: {PAPER}\n{body}", encoding="utf-8")
    return path


# -- key paths -----------------------------------------------------------------------------


def test_key_paths_parse_like_the_scenario_errors_print_them():
    assert parse_key_path("simulation.control_period") == ("simulation", "control_period")
    assert parse_key_path("robots[2].initial.q") == ("robots", 2, "initial", "q")
    assert parse_key_path("edges[0].gain") == ("edges", 0, "gain")
    assert parse_key_path("a[1][2].b") == ("a", 1, 2, "b")
    for bad in ("", "robots[x].q", "a..b", "robots[-1]", ".a", 3):
        with pytest.raises(KeyPathError):
            parse_key_path(bad)


def test_overrides_copy_the_document_create_mappings_and_never_add_list_entries():
    document = {"robots": [{"name": "a"}, {"name": "b", "initial": {"q": [0, 0]}}], "simulation": {"duration": 1}}
    out = with_overrides(document, [(("robots", 1, "initial", "q"), [1, 2]), (("robots", 0, "gains", "epsilon"), 3.0)])
    assert out["robots"][1]["initial"]["q"] == [1, 2] and out["robots"][0]["gains"] == {"epsilon": 3.0}
    assert document["robots"][1]["initial"]["q"] == [0, 0] and "gains" not in document["robots"][0]  # untouched
    with pytest.raises(KeyPathError, match=r"robots\[5\]: no such entry \(robots has 2 entries"):
        set_at(out, ("robots", 5, "name"), "c")
    with pytest.raises(KeyPathError, match="is not a list"):
        set_at(out, ("simulation", 0), 1)


# -- points ----------------------------------------------------------------------------------


def test_grid_is_the_product_in_row_major_order_or_the_zip(tmp_path):
    base = BaseScenario(PAPER)
    file = study(tmp_path, "vary:\n  simulation.control_period: {logspace: [-3, -2, 3]}\n  controller.propagation: [delayed, instant]\nset: {simulation.integration_step: null}\n")
    spec = parse_study(file.read_text(), file)
    points = study_points(spec, base)
    periods = np.logspace(-3, -2, 3)
    expected = list(itertools.product(periods, ["delayed", "instant"]))
    assert [(p.values["simulation.control_period"], p.values["controller.propagation"]) for p in points] == expected
    resolved = [resolve_point(spec, base, p) for p in points]
    assert [r.scenario.simulation.control_period for r in resolved] == [e[0] for e in expected]
    assert [r.scenario.controller.propagation for r in resolved] == [e[1] for e in expected]
    assert all(r.scenario.simulation.integration_step is None for r in resolved)  # set: applies to every point
    assert len({r.key for r in resolved}) == 6

    zipped = parse_study(
        f"scenario: {PAPER}\ncombine: zip\nset: {{simulation.integration_step: null}}\nvary:\n  simulation.control_period: {{linspace: [0.001, 0.002, 2]}}\n  controller.epsilon: [5, 7]\n",
        tmp_path / "z.yaml",
    )
    values = [tuple(p.values.values()) for p in study_points(zipped, base)]
    assert values == [(0.001, 5), (0.002, 7)]


def test_monte_carlo_draws_are_numpys_seeded_generator_per_sample(tmp_path):
    text = (
        f"scenario: {PAPER}\nseed: 7\nrandom:\n  samples: 5\n  keys:\n"
        "    robots[1].initial.q: {uniform: [-1, 1]}\n    robots[2].initial.q: {normal: [[0, 0.5], [0.1, 0.2]]}\n"
        "    controller.epsilon: {uniform: [3, 9]}\n    robots[3].initial.q: {normal: [0.2, 0.7]}\n"
        "    robots[4].initial.q: {uniform: [[-2, 0], [0.5, 3]]}\n"
    )
    spec = parse_study(text, tmp_path / "mc.yaml")
    base = BaseScenario(PAPER)
    points = study_points(spec, base)
    assert [p.sample for p in points] == list(range(5))
    for p in points + study_points(parse_study(text.replace("samples: 5", "samples: 300"), tmp_path / "mc.yaml"), base):
        rng = np.random.default_rng([7, p.sample])  # the same bits as numpy's own uniform and normal
        first = rng.uniform(-1, 1, size=2)  # one value per joint of the base's initial q
        second = rng.normal([0, 0.5], [0.1, 0.2], size=2)
        assert p.values["robots[1].initial.q"] == list(first)
        assert p.values["robots[2].initial.q"] == list(second)
        assert p.values["controller.epsilon"] == float(rng.uniform(3, 9))  # a number: one draw
        assert p.values["robots[3].initial.q"] == list(rng.normal(0.2, 0.7, size=2))
        assert p.values["robots[4].initial.q"] == list(rng.uniform([-2, 0], [0.5, 3], size=2))
    # more samples keep the earlier ones (a rerun runs only the new ones)
    more = parse_study(text.replace("samples: 5", "samples: 8"), tmp_path / "mc.yaml")
    assert [p.values for p in study_points(more, base)[:5]] == [p.values for p in points]
    # another seed, other draws
    other = parse_study(text.replace("seed: 7", "seed: 8"), tmp_path / "mc.yaml")
    assert draw_sample(other, base, 0) != draw_sample(spec, base, 0)
    # the drawn value is the scenario's initial state
    resolved = resolve_point(spec, base, points[3])
    assert resolved.scenario.robots[1].q0 == tuple(points[3].values["robots[1].initial.q"])


def test_row_key_is_the_resolved_scenario_not_how_it_was_written(tmp_path):
    base = BaseScenario(PAPER)
    a = parse_study(f"scenario: {PAPER}\nvary: {{controller.epsilon: [10, 11]}}\n", tmp_path / "a.yaml")
    b = parse_study(f"scenario: {PAPER}\nvary: {{controller.epsilon: [11.0, '5+5']}}\n", tmp_path / "b.yaml")
    keys_a = [resolve_point(a, base, p).key for p in study_points(a, base)]
    keys_b = [resolve_point(b, base, p).key for p in study_points(b, base)]
    assert keys_a == keys_b[::-1]  # '5+5' is 10 and 11.0 is 11: the same scenarios
    assert keys_a[0] == scenario_hash(load_scenario(PAPER), "auto")  # epsilon 10 is the base itself
    assert scenario_hash(load_scenario(PAPER), "reference") != keys_a[0]


def test_row_key_names_each_urdf_by_its_content_not_its_folder(tmp_path):
    urdf = (ROOT / "robots" / "planar_2dof.urdf").read_text()
    (tmp_path / "same.urdf").write_text(urdf)
    (tmp_path / "heavier.urdf").write_text(urdf.replace('<mass value="', '<mass value="1', 1))
    keys = {}
    for name in ("same", "heavier"):
        moved = tmp_path / f"{name}.yaml"
        moved.write_text(PAPER.read_text().replace("../robots/planar_2dof.urdf", str(tmp_path / f"{name}.urdf")))
        keys[name] = scenario_hash(load_scenario(moved), "compiled")
    assert keys["same"] == scenario_hash(load_scenario(PAPER), "compiled")  # another folder, the same robots
    assert keys["heavier"] != keys["same"]


def test_summary_shape_names_what_summarize_writes():
    _, _, summary = simulate_scenario(load_scenario(ROOT / "scenarios" / "regulation.yaml").with_duration(0.05))

    def leaves(shape, prefix=""):
        for key, value in shape.items():
            yield from leaves(value, f"{prefix}{key}.") if isinstance(value, dict) else [f"{prefix}{key}"]

    edge = next(iter(summary["formation_errors"]))
    for leaf in leaves(SUMMARY_SHAPE):
        path = leaf.replace("<edge>", edge)
        value = metric_value(summary, path)
        assert not (isinstance(value, float) and math.isnan(value)) or path.startswith("lyapunov"), path
    # '*' is the largest over the edges
    largest = max(e["final_window_max"] for e in summary["formation_errors"].values())
    assert metric_value(summary, "formation_errors.*.final_window_max") == largest


# -- bad studies: exit 2, file, key path, what was expected ---------------------------------

BAD = [
    ("scenario: [1]\n", None, "scenario: expected the base scenario's file"),
    ("scenario: nowhere.yaml\n", None, "scenario: no scenario file"),
    ("vary: {simulation.control_period: [0.001, -0.002]}\n", "vary['simulation.control_period'][1]",
     "point 1 (simulation.control_period = -0.002) is not a valid scenario: " + str(PAPER) + ": simulation.control_period: expected a control period"),
    ("vary:\n  simulation.control_periodd: [0.001]\n", "vary['simulation.control_periodd'][0]", "unknown key 'control_periodd'; did you mean 'control_period'?"),
    ("vary:\n  robots[7].initial.q: [[0, 0]]\n", "vary['robots[7].initial.q'][0]", "robots[7]: no such entry (robots has 5 entries"),
    ("vary:\n  robots[1].gains.damping: [[1, 2, 3]]\n", "vary['robots[1].gains.damping'][0]", "a per-axis gain needs 2 entries, got 3"),
    ("vary:\n  robots[1].gains.damping: [1, 1.0e+300]\n", "vary['robots[1].gains.damping'][1]",
     "point 1 (robots[1].gains.damping = 1e+300) is not a valid scenario: " + str(PAPER) + ": robots[1].gains.damping: expected at most"),
    ("vary: {simulation.control_period: {linspace: [1, 2]}}\n", "vary['simulation.control_period'].linspace", "expected [start, stop, count]"),
    ("vary: {simulation.control_period: {logspace: [-3, -2, 0]}}\n", "vary['simulation.control_period'].logspace[2]", "expected a positive integer count"),
    ("vary: {simulation.control_period: {range: [1, 2, 3]}}\n", "vary['simulation.control_period']", "unknown spacing 'range'"),
    ("combine: zip\nvary: {controller.lam: [1, 2], controller.beta: [1]}\n", "vary['controller.beta']", "combine: zip needs as many values"),
    ("random: {samples: 3, keys: {controller.lam: {gauss: [0, 1]}}}\n", "random.keys['controller.lam'].gauss", "unknown distribution 'gauss'"),
    ("random: {samples: 3, keys: {controller.lam: {uniform: [2, 1]}}}\n", "random.keys['controller.lam'].uniform", "expected low < high"),
    ("random: {samples: 0, keys: {controller.lam: {uniform: [1, 2]}}}\n", "random.samples", "expected a positive integer"),
    ("metrics: [leader_error.final_window_mux]\n", "metrics[0]", "unknown metric 'leader_error.final_window_mux'; did you mean 'leader_error.final_window_max'?"),
    ("metrics: [formation_errors.1-9.final]\n", "metrics[0]", "no edge '1-9'"),
    ("metrics: [leader_error]\n", "metrics[0]", "is a section of summary.json"),
    ("keep: some\n", "keep", "unknown value 'some' (valid: 'none', 'summary', 'all')"),
    ("seed: -1\n", "seed", "expected a non-negative integer"),
    ("vary: {controller.lam: [1, 2]}\nfigures: [{x: controller.beta, y: status}]\n", "figures[0].x", "unknown varied key 'controller.beta'"),
    ("varry: {controller.lam: [1]}\n", "varry", "unknown key 'varry'; did you mean 'vary'?"),
    (f"scenario: {PAPER}\nset: {{controller.lam: 2}}\nvary: {{controller.lam: [1, 2]}}\n", "vary['controller.lam']", "is already set at set['controller.lam']"),
    ("tune: {trials: 3, minimize: status, params: {controller.lam: {low: 1, high: 2}}}\n", "tune.minimize", "expected a numeric metric"),
    ("tune: {trials: 3, minimize: leader_error.final, params: {controller.lam: {low: 3, high: 2}}}\n", "tune.params['controller.lam']", "expected low < high"),
    ("tune: {trials: 3, minimize: leader_error.final, params: {edges[0].gain: {low: -3, high: 2}}}\n", None, "YAML syntax error"),
    ("tune:\n  trials: 3\n  minimize: leader_error.final\n  params:\n    edges[0].gain: {low: -3, high: 2}\n", "tune.params['edges[0].gain'].low",
     "every searched key at its low bound is not a valid scenario"),
    ("vary: {controller.lam: [1]}\ntune: {trials: 3, minimize: leader_error.final, params: {controller.beta: {low: 1, high: 2}}}\n", "vary", "expected no vary: or random: beside it"),
]


@pytest.mark.parametrize("body, path, expected", BAD, ids=[f"bad{k}" for k in range(len(BAD))])
def test_bad_study_exits_2_naming_file_and_key_path(tmp_path, capsys, body, path, expected):
    file = tmp_path / "bad.yaml"
    text = body if body.startswith("scenario:") else f"scenario: {PAPER}\nset: {{simulation.duration: 0.01}}\n{body}"
    file.write_text(text, encoding="utf-8")
    out = tmp_path / "out"
    assert main([str(file), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"formation-study: error: {file}: "), err
    if path is not None:
        assert f"{file}: {path}: " in err, err
    assert expected in err, err
    assert "Traceback" not in err and len(err.splitlines()) == 1
    assert not (out / "rows.jsonl").exists()  # nothing ran


def test_bad_study_error_carries_the_line_of_the_key(tmp_path):
    file = study(tmp_path, "set: {simulation.duration: 0.01}\nvary:\n  controller.lam:\n    - 1\n    - -2\n")
    from formation.study import load_study, run_study

    with pytest.raises(StudyError) as caught:
        run_study(load_study(file), out=tmp_path / "o")
    assert caught.value.path == "vary['controller.lam'][1]" and caught.value.line == 6  # the line of '- -2'
    assert "point 1 (controller.lam = -2)" in caught.value.detail


def test_bad_base_scenario_is_the_scenarios_own_error(tmp_path, capsys):
    scenario = tmp_path / "broken.yaml"
    scenario.write_text(PAPER.read_text().replace("lam: 20", "lam: -20").replace("../robots/", f"{ROOT}/robots/"), encoding="utf-8")
    file = tmp_path / "s.yaml"
    file.write_text(f"scenario: broken.yaml\n", encoding="utf-8")
    assert main([str(file), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{scenario}: controller.lam: " in err


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parent.parent / "studies").glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_study_is_valid_point_by_point(path):
    """Each shipped study parses and every one of its points validates as a scenario (nothing is run)."""
    spec = parse_study(path.read_text(encoding="utf-8"), path)
    base = BaseScenario(spec.scenario_file)
    points = list(study_points(spec, base))
    assert points
    keys = {resolve_point(spec, base, point).key for point in points}
    assert len(keys) == len(points)  # distinct points, distinct rows


def _grid_studies() -> list[Path]:
    return [p for p in sorted((ROOT / "studies").glob("*.yaml")) if parse_study(p.read_text(encoding="utf-8"), p).tune is None]


@pytest.mark.parametrize("path", _grid_studies(), ids=lambda p: p.stem)
def test_a_point_validated_as_a_document_is_the_scenario_its_yaml_reads_as(path):
    """resolve_point validates the point's document as it is: written to YAML and read back, it is the same
    scenario with the same row key; and validating a document leaves it as it was."""
    import copy

    import yaml

    from formation.scenario import parse_scenario
    from formation.scenario.validate import scenario_from_document

    spec = parse_study(path.read_text(encoding="utf-8"), path)
    base = BaseScenario(spec.scenario_file)
    for point in list(study_points(spec, base))[:12]:
        item = resolve_point(spec, base, point)
        read = parse_scenario(yaml.safe_dump(item.document, sort_keys=False), base.file)
        assert read == item.scenario and scenario_hash(read, spec.engine) == item.key
        document = copy.deepcopy(item.document)
        assert scenario_from_document(document, base.file) == item.scenario and document == item.document


@pytest.mark.parametrize("path", _grid_studies(), ids=lambda p: p.stem)
def test_points_validate_the_sections_they_share_once_and_are_the_scenarios_validated_alone(path):
    """A study's points start from one document with set: applied, whose sections (the same objects in every
    point) are validated once (SectionReuse): each point is the scenario its document validates to alone, with the
    same row key, and the kept sections are the document's own, not one per point."""
    import copy

    from formation.scenario.validate import scenario_from_document

    spec = parse_study(path.read_text(encoding="utf-8"), path)
    base = BaseScenario(spec.scenario_file)
    points = list(study_points(spec, base))[:40]
    for point in points:
        item = resolve_point(spec, base, point)
        alone = scenario_from_document(copy.deepcopy(item.document), base.file)  # (no sections shared)
        assert alone == item.scenario and scenario_hash(alone, spec.engine) == item.key
    start, reuse = base.with_fixed(spec)
    mappings = sum(1 for _ in _mappings(start))
    assert 0 < len(reuse._models) <= mappings


def _mappings(value):
    if isinstance(value, dict):
        yield value
        for item in value.values():
            yield from _mappings(item)
    elif isinstance(value, list):
        for item in value:
            yield from _mappings(item)


@pytest.mark.parametrize("name", sorted(p.stem for p in (ROOT / "scenarios").glob("*.yaml")))
def test_the_row_key_hashes_the_scenarios_plain_values_as_before(name):
    """Scenario.to_dict (walked once, for the row keys) is what dataclasses.asdict and a walk to plain values gave:
    the keys of earlier study folders stay."""
    from collections.abc import Mapping
    from dataclasses import asdict

    def plain(value):
        if isinstance(value, Path):
            return str(value)
        if isinstance(value, Mapping):
            return {str(k): plain(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return value

    scenario = load_scenario(ROOT / "scenarios" / f"{name}.yaml")
    before = asdict(scenario)
    before.pop("lines")
    assert scenario.to_dict() == plain(before)
    assert repr(scenario.to_dict()) == repr(plain(before))  # (the same types and key order: the same JSON)


def _key_as_defined(scenario, engine: str) -> str:
    """The row key as scenario_hash defines it: the SHA-256 of one json.dumps of the whole plain scenario."""
    import hashlib
    import json

    from formation.study.points import _urdf_digest

    data = scenario.to_dict()
    data.pop("file", None)
    for robot in data["robots"]:
        robot["urdf"] = _urdf_digest(robot["urdf"]) or robot["urdf"]
    text = json.dumps({"scenario": data, "engine": engine}, sort_keys=True, default=repr, allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:24]


@pytest.mark.parametrize("path", sorted((ROOT / "scenarios").glob("*.yaml")) + _grid_studies(), ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_the_row_key_written_section_by_section_is_the_json_of_the_whole_scenario(path):
    """scenario_hash writes its text section by section, a section the points share once (SectionReuse.text): the
    same characters as one json.dumps of the whole scenario, so the keys of earlier study folders stay; and a
    study's points share the very sections they do not vary (built once), not copies."""
    if path.parent.name == "scenarios":
        scenario = load_scenario(path)
        for engine in ("auto", "reference"):
            assert scenario_hash(scenario, engine) == _key_as_defined(scenario, engine)
        return
    spec = parse_study(path.read_text(encoding="utf-8"), path)
    base = BaseScenario(spec.scenario_file)
    items = [resolve_point(spec, base, point) for point in list(study_points(spec, base))[:30]]
    for item in items:
        assert item.key == _key_as_defined(item.scenario, spec.engine)
    first, last = items[0].scenario, items[-1].scenario
    varied = {path[0] for path in (_path for key, _path, _ in spec.fixed)} | {a.path[0] for a in spec.axes} | {r.path[0] for r in spec.random}
    for name in ("simulation", "outputs", "reference", "controller", "edges"):
        if name not in varied and getattr(first, name) is not None:
            assert getattr(first, name) is getattr(last, name), name  # shared, not a copy per point
    assert all(a is b for a, b in zip(first.robots, last.robots) if a == b)


@pytest.mark.parametrize("body", [
    "vary: {controller.lam: [1, 2, 3], controller.beta: [1, 2]}\n",
    "combine: zip\nvary: {controller.lam: [1, 2, 3], controller.beta: [1, 2, 3]}\n",
    "vary: {controller.lam: [1, 2]}\nrandom: {samples: 4, keys: {controller.beta: {uniform: [1, 2]}}}\n",
    "random:\n  samples: 5\n  keys:\n    robots[1].initial.q: {uniform: [-1, 1]}\n",
    "set: {controller.lam: 3}\n",
])
def test_points_drawn_one_at_a_time_are_the_study_points_and_counted_before(tmp_path, body):
    """iter_points gives study_points' points one at a time (a large study's chunks go to the workers as they are
    drawn), and count_points says how many without drawing them."""
    from formation.study.points import count_points, iter_points

    spec = parse_study(study(tmp_path, body).read_text(encoding="utf-8"), tmp_path / "s.yaml")
    base = BaseScenario(spec.scenario_file)
    points = study_points(spec, base)
    assert list(iter_points(spec, base)) == points and count_points(spec) == len(points)
    assert [p.index for p in points] == list(range(len(points)))
