"""Study files: the JSON Schema and the docs' tables come from the same models as the validator; grids are sized first.

A study's grids, samples and trials are counted before anything is made, so
a billion-point ``linspace`` is refused at once (the child's CPU time, as in
tests/test_bad_scenarios.py, never wall time), and its points are validated
by the scenario's own models (one validation, one wording).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
import yaml

pytest.importorskip("distributed")

from formation.scenario.doctables import render, update
from formation.study import StudyError, parse_study
from formation.study.spec import MAX_POINTS, documented, study_schema

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.yaml"
STUDIES = sorted((ROOT / "studies").glob("*.yaml"))


@pytest.fixture(scope="module")
def validators():
    schema = study_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    draft7 = dict(schema, **{"$schema": "http://json-schema.org/draft-07/schema#"})
    jsonschema.Draft7Validator.check_schema(draft7)
    return jsonschema.Draft202012Validator(schema), jsonschema.Draft7Validator(draft7)


@pytest.mark.parametrize("path", STUDIES, ids=lambda p: p.stem)
def test_every_shipped_study_validates_against_the_schema(path, validators):
    document = yaml.safe_load(path.read_text(encoding="utf-8"))
    for validator in validators:
        assert [e.message for e in validator.iter_errors(document)] == []


@pytest.mark.parametrize(
    "document, fragment",
    [
        ({"scenario": "paper", "varry": {}}, "varry"),
        ({"vary": {"controller.lam": [1]}}, "scenario"),
        ({"scenario": "paper", "keep": "some"}, "some"),
        ({"scenario": "paper", "seed": -1}, "-1"),
        ({"scenario": "paper", "vary": {"controller.lam": {"range": [1, 2, 3]}}}, "range"),
        ({"scenario": "paper", "random": {"samples": 0, "keys": {}}}, "0"),
        ({"scenario": "paper", "tune": {"trials": 3, "minimize": "x", "params": {}, "sampler": "cma"}}, "cma"),
    ],
)
def test_the_schema_refuses_what_the_validator_refuses(document, fragment, validators, tmp_path):
    for validator in validators:
        assert not validator.is_valid(document)
    written = dict(document, scenario=str(PAPER)) if "scenario" in document else document
    with pytest.raises(StudyError, match=fragment):
        parse_study(yaml.safe_dump(written), tmp_path / "s.yaml")


def test_docs_key_tables_match_the_study_models():
    text = (ROOT / "docs" / "studies.md").read_text(encoding="utf-8")
    tables = documented()
    assert update(text, tables) == text, "docs/studies.md drifted: run python -m formation.scenario.doctables docs/studies.md"
    for table in tables:
        assert f"<!-- begin keys: {table.id} -->\n{render(table)}<!-- end keys -->" in text


def test_formation_study_prints_its_schema():
    proc = subprocess.run([sys.executable, "-m", "formation.study.cli", "--schema"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == study_schema()


def _measured(study: Path, tmp: Path) -> tuple[int, str, float]:
    err = tmp / f"{study.stem}.err"
    with err.open("wb") as stderr:
        proc = subprocess.Popen([sys.executable, "-m", "formation.study.cli", str(study), "--out", str(tmp / "out"), "--quiet"],
                                stdout=subprocess.DEVNULL, stderr=stderr)
        _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, err.read_text(), usage.ru_utime + usage.ru_stime


SIZED = [
    ("linspace", "vary: {simulation.control_period: {linspace: [0.001, 0.002, 1000000000]}}\n",
     "vary['simulation.control_period'].linspace[2]", f"expected at most {MAX_POINTS} values"),
    ("logspace", "vary: {simulation.control_period: {logspace: [-3, -2, 100000000]}}\n",
     "vary['simulation.control_period'].logspace[2]", f"expected at most {MAX_POINTS} values"),
    ("samples", "random: {samples: 1000000000, keys: {controller.lam: {uniform: [1, 2]}}}\n", "random.samples", "at most"),
    ("trials", "tune: {trials: 1000000000, minimize: leader_error.final, params: {controller.lam: {low: 1, high: 2}}}\n",
     "tune.trials", "expected at most 100000 trials"),
    ("product", "vary: {controller.lam: {linspace: [1, 2, 1000]}, controller.beta: {linspace: [1, 2, 1000]}}\n",
     "vary", "the study has 1000000 points"),
    ("uniform-overflow", "random: {samples: 3, keys: {controller.lam: {uniform: [-1.0e+308, 1.0e+308]}}}\n",
     "random.keys['controller.lam'].uniform", "expected high - low to be a finite number"),
    ("logspace-exponent", "vary: {simulation.control_period: {logspace: [-3, 400, 3]}}\n",
     "vary['simulation.control_period'].logspace[1]", "10**400 is not a finite number"),
    ("set-duration", "set: {simulation.duration: 1.0e+308}\n", "set['simulation.duration']", "too many samples to count"),
]


@pytest.fixture(scope="module")
def baseline(tmp_path_factory) -> float:
    tmp = tmp_path_factory.mktemp("baseline")
    study = tmp / "trivial.yaml"
    study.write_text("scenario: [1\n")
    code, err, cpu = _measured(study, tmp)
    assert code == 2 and "YAML syntax error" in err
    return cpu


@pytest.mark.parametrize("case_id, body, key_path, fragment", SIZED, ids=[c[0] for c in SIZED])
def test_a_study_is_sized_before_anything_is_made(case_id, body, key_path, fragment, tmp_path, baseline):
    study = tmp_path / "big.yaml"
    study.write_text(f"scenario: {PAPER}\n{body}", encoding="utf-8")
    code, err, cpu = _measured(study, tmp_path)
    print(f"\n{case_id}: {cpu:.2f} s CPU (trivially invalid study: {baseline:.2f} s)")
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"formation-study: error: {study}: {key_path}: "), err
    assert fragment in err and "Traceback" not in err and "Warning" not in err
    assert cpu < baseline + 0.5


def test_the_point_count_limit_itself_passes(tmp_path):
    grid = "vary: {{controller.lam: {{linspace: [1, 2, 1000]}}, controller.beta: {{linspace: [1, 2, {n}]}}}}\n"
    spec = parse_study(f"scenario: {PAPER}\n" + grid.format(n=MAX_POINTS // 1000), tmp_path / "s.yaml")
    assert [len(a.values) for a in spec.axes] == [1000, MAX_POINTS // 1000]
    with pytest.raises(StudyError, match=f"the study has {MAX_POINTS + 1000} points; expected at most {MAX_POINTS}"):
        parse_study(f"scenario: {PAPER}\n" + grid.format(n=MAX_POINTS // 1000 + 1), tmp_path / "s.yaml")
