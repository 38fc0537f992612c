"""The JSON Schema and the docs' key tables come from the same table as the validator, and agree with it.

Every shipped scenario validates against the schema; documents with an unknown
key, a wrong type or a missing required key are rejected by both the schema and
the validator (at the same key path); the key tables in ``docs/scenarios.md``
are exactly what :mod:`formation.scenario.doctables` renders from the table.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
import yaml

from formation.constraints import CONSTRAINT_KINDS
from formation.scenario import CONTROLLER_TYPES, REFERENCE_KINDS, OutputSpec, ScenarioError, parse_scenario
from formation.scenario import format as fmt
from formation.scenario.doctables import render, update
from formation.scenario.schema import EXPRESSION_PATTERN, scenario_schema, schema_json
from formation.simulation import SimulationSettings

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((ROOT / "scenarios").glob("*.yaml"))
DOCS = ROOT / "docs" / "scenarios.md"
ARM = str(ROOT / "robots" / "planar_2dof.urdf")

#: A small valid tracking scenario (two arms, one edge).
BASE = {
    "name": "base",
    "robots": [
        {"name": "1", "urdf": ARM, "initial": {"q": [0, 0]}},
        {"name": "2", "urdf": ARM, "base": {"xyz": [0, 0.5, 0]}, "gains": {"beta": 2}},
    ],
    "leader": "1",
    "edges": [{"i": "1", "j": "2", "constraint": {"kind": "joint_sync", "offset": "pi/8"}, "gain": 20}],
    "controller": {"type": "tracking", "damping": 4, "lam": 20, "beta": 5, "epsilon": 10},
    "reference": {"kind": "sinusoid", "offset": "pi/4", "amplitude": [0.5, "pi/3"], "frequency": 0.5},
    "simulation": {"duration": 0.01, "control_period": "1e-3", "state_limit": None},
    "outputs": {"dpi": 100},
}


@pytest.fixture(scope="module")
def validator():
    schema = scenario_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


@pytest.fixture(scope="module")
def draft7():
    """The same schema read as draft-07, the draft YAML language servers implement."""
    schema = scenario_schema()
    schema["$schema"] = "http://json-schema.org/draft-07/schema#"
    jsonschema.Draft7Validator.check_schema(schema)
    return jsonschema.Draft7Validator(schema)


def _validator_error(doc: dict) -> ScenarioError | None:
    try:
        parse_scenario(yaml.safe_dump(doc, sort_keys=False), ROOT / "scenarios" / "x.yaml")
    except ScenarioError as error:
        return error
    return None


def _paths(error: jsonschema.ValidationError) -> set[str]:
    """Every key path the schema error (or any error under it) points at, in the validator's notation."""
    from formation.scenario import format_path

    found = set()
    stack = [error]
    while stack:
        e = stack.pop()
        stack.extend(e.context)
        path = list(e.absolute_path)
        found.add(format_path(path))
        if e.validator == "required":
            missing = e.message.split("'")[1]
            found.add(format_path([*path, missing]))
        if e.validator == "additionalProperties":
            for key in e.instance:
                found.add(format_path([*path, key]))
    return found


# -- shipped scenarios ---------------------------------------------------------------------


def test_schema_is_valid_draft_2020_12(validator):
    schema = scenario_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["description"].startswith("A formation-run scenario file")
    assert schema["additionalProperties"] is False and schema["patternProperties"] == {"^x-": {"description": "ignored: a place for YAML anchors"}}


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.name for p in SCENARIOS])
def test_every_shipped_scenario_validates_against_the_schema(path, validator, draft7):
    document = yaml.safe_load(path.read_text(encoding="utf-8"))
    errors = [f"{list(e.absolute_path)}: {e.message}" for e in validator.iter_errors(document)]
    assert errors == []
    assert draft7.is_valid(document)
    assert _validator_error(document) is None  # and the validator agrees (relative URDFs resolve from scenarios/)


def test_at_least_the_known_scenarios_are_checked():
    assert {p.name for p in SCENARIOS} >= {"paper.yaml", "regulation.yaml", "ur5_pandas.yaml", "z1_row.yaml", "frame_offset.yaml"}


def test_base_document_is_valid_for_both(validator, draft7):
    assert validator.is_valid(BASE) and draft7.is_valid(BASE)
    assert _validator_error(BASE) is None


@pytest.mark.parametrize(
    "constraint",
    [
        {"kind": "joint_sync", "offset": "initial"},
        {"kind": "frame_offset", "frame_i": "tool", "frame_j": "tool", "axes": "xz", "offset": "initial"},
        {"kind": "frame_pose", "frame_i": "tool", "frame_j": "tool", "offset": "initial"},
    ],
    ids=lambda c: c["kind"],
)
def test_offset_initial_and_joints_are_valid_for_both(constraint, validator, draft7):
    doc = copy.deepcopy(BASE)
    doc["edges"][0]["constraint"] = constraint
    doc["robots"][1]["joints"] = ["shoulder", "elbow"]
    assert validator.is_valid(doc) and draft7.is_valid(doc)
    assert _validator_error(doc) is None


# -- invalid documents: rejected by both, at the same key path ----------------------------


def _edit(path, value=None, *, delete=False, rename=None):
    def apply(doc):
        target = doc
        for key in path[:-1]:
            target = target[key]
        if delete:
            del target[path[-1]]
        elif rename is not None:
            target[rename] = target.pop(path[-1])
        else:
            target[path[-1]] = value

    return apply


INVALID = [
    # unknown keys
    ("unknown-top-key", _edit(("robots",), rename="robtos"), "robtos", "did you mean 'robots'"),
    ("unknown-controller-key", _edit(("controller", "damping"), rename="dampng"), "controller.dampng", "did you mean 'damping'"),
    ("unknown-simulation-key", _edit(("simulation", "control_perod"), 0.001), "simulation.control_perod", "did you mean 'control_period'"),
    ("unknown-robot-key", _edit(("robots", 1, "intial"), {"q": [0, 0]}), "robots[1].intial", "did you mean 'initial'"),
    ("unknown-base-key", _edit(("robots", 1, "base", "xy"), [0, 0]), "robots[1].base.xy", "did you mean 'xyz'"),
    ("unknown-outputs-key", _edit(("outputs", "dpii"), 100), "outputs.dpii", "did you mean 'dpi'"),
    ("key-of-another-kind", _edit(("edges", 0, "constraint", "axes"), "xz"), "edges[0].constraint.axes", "unknown key 'axes'"),
    ("key-of-another-controller", _edit(("controller", "leader_stiffness"), 20), "controller.leader_stiffness", "only used by controller.type 'regulation'"),
    ("gain-beta-under-regulation", lambda d: d.update(controller={"type": "regulation", "damping": 4, "leader_stiffness": 20}), "robots[1].gains.beta", "unknown key 'beta'"),
    # wrong types
    ("gain-not-a-number", _edit(("edges", 0, "gain"), "strong"), "edges[0].gain", "or 'auto' (derived from the robots' models"),
    ("negative-gain", _edit(("edges", 0, "gain"), -20), "edges[0].gain", "> 0"),
    ("saturate-not-bool", _edit(("simulation", "saturate_torques"), "maybe"), "simulation.saturate_torques", "expected true or false"),
    ("robots-not-a-list", _edit(("robots",), {"name": "1"}), "robots", "expected a list of robots"),
    ("xyz-length", _edit(("robots", 1, "base", "xyz"), [0, 0]), "robots[1].base.xyz", "with 3 entries"),
    ("integrator-unknown", _edit(("simulation", "integrator"), "euler"), "simulation.integrator", "valid: 'rk4', 'semi_implicit_euler'"),
    ("figure-format-unknown", _edit(("outputs", "figure_format"), "jpeg"), "outputs.figure_format", "unknown figure format 'jpeg' (valid: 'svg', 'png')"),
    ("record-every-fraction", _edit(("simulation", "record_every"), 1.5), "simulation.record_every", "a whole number"),
    ("axes-repeated", _edit(("edges", 0, "constraint"), {"kind": "frame_offset", "frame_i": "tool", "frame_j": "tool", "axes": "xx"}), "edges[0].constraint.axes", "distinct letters"),
    ("bad-robot-name", _edit(("robots", 1, "name"), "arm 2"), "robots[1].name", "letters, digits"),
    ("both-urdf-and-erd", _edit(("robots", 1, "example-robot-data"), "ur5"), "robots[1]", "exactly one of 'urdf'"),
    ("joints-empty", _edit(("robots", 1, "joints"), []), "robots[1].joints", "at least 1 entries"),
    ("joints-not-names", _edit(("robots", 1, "joints"), [1, 2]), "robots[1].joints[0]", "expected a joint name"),
    ("offset-word-misspelt", _edit(("edges", 0, "constraint", "offset"), "inital"), "edges[0].constraint.offset", "did you mean 'initial'"),
    ("frame-pose-offset-and-xyz", _edit(("edges", 0, "constraint"), {"kind": "frame_pose", "frame_i": "tool", "frame_j": "tool", "offset": "initial", "offset_xyz": [0, 0, 0]}), "edges[0].constraint", "at most one of"),
    # missing required keys
    ("missing-duration", _edit(("simulation", "duration"), delete=True), "simulation.duration", "required key missing"),
    ("missing-leader", _edit(("leader",), delete=True), "leader", "required key missing"),
    ("gain-auto-misspelt", _edit(("edges", 0, "gain"), "atuo"), "edges[0].gain", "did you mean 'auto'"),
    ("lam-auto-misspelt", _edit(("controller", "lam"), "automatic"), "controller.lam", "did you mean 'auto'"),
    ("damping-joint-auto-misspelt", _edit(("robots", 1, "gains"), {"damping": [4, "aut"]}), "robots[1].gains.damping[1]", "did you mean 'auto'"),
    ("missing-frame", _edit(("edges", 0, "constraint"), {"kind": "frame_offset", "frame_i": "tool"}), "edges[0].constraint.frame_j", "required key missing"),
    ("missing-robot-source", _edit(("robots", 1, "urdf"), delete=True), "robots[1]", "exactly one of 'urdf'"),
]


@pytest.mark.parametrize("case_id, edit, key_path, fragment", INVALID, ids=[c[0] for c in INVALID])
def test_invalid_documents_are_rejected_by_both(case_id, edit, key_path, fragment, validator, draft7):
    doc = copy.deepcopy(BASE)
    edit(doc)
    error = _validator_error(doc)
    assert error is not None and error.path == key_path and fragment in error.detail, error
    schema_errors = list(validator.iter_errors(doc))
    assert schema_errors, "the schema accepts what the validator rejects"
    assert not draft7.is_valid(doc)
    reported = set().union(*(_paths(e) for e in schema_errors))
    # the schema points at the same key (or, for "exactly one of", the same mapping)
    assert key_path in reported, (key_path, reported, [e.message for e in schema_errors])


# -- numbers as expressions ----------------------------------------------------------------


@pytest.mark.parametrize("text", ["pi/4", "-pi/3", "30*deg", "2*pi*0.5", "sqrt(2)/2", "1e-3", "tau - e", "cos(pi) ** 2"])
def test_expressions_the_validator_reads_match_the_schema_pattern(text):
    import re

    from formation.scenario import evaluate_expression

    evaluate_expression(text)
    assert re.match(EXPRESSION_PATTERN, text)


@pytest.mark.parametrize("text", ["strong", "pi/4; import os", "x", "__import__", "1 if 1 else 2", ""])
def test_strings_that_are_no_expression_are_rejected_by_the_pattern(text):
    import re

    assert not re.match(EXPRESSION_PATTERN, text)


def test_an_expression_value_is_checked_by_the_validator_only(validator):
    """The schema cannot evaluate "-pi": it says so in its description, and the validator rejects it."""
    doc = copy.deepcopy(BASE)
    doc["edges"][0]["gain"] = "-pi"
    assert validator.is_valid(doc)
    assert "checked then, not by this schema" in scenario_schema()["$defs"]["expression"]["description"]
    error = _validator_error(doc)
    assert error is not None and error.path == "edges[0].gain" and "> 0" in error.detail


# -- one definition ------------------------------------------------------------------------


def test_docs_key_tables_match_the_definitions():
    text = DOCS.read_text(encoding="utf-8")
    assert update(text) == text, "docs/scenarios.md drifted: run python -m formation.scenario.doctables docs/scenarios.md"
    for section in fmt.DOCUMENTED:
        assert f"<!-- begin keys: {section.id} -->\n{render(section)}<!-- end keys -->" in text


def _flattened(key) -> bool:
    """Whether the docs flatten ``key``'s section into its parent's table (``base.xyz``)."""
    return isinstance(key.type, fmt.Mapping) and isinstance(key.type.section, fmt.Section) and not key.type.section.documented


def test_every_key_is_in_the_docs_and_the_schema():
    text = DOCS.read_text(encoding="utf-8")
    schema = scenario_schema()
    defs = schema["$defs"]
    for section in fmt.DOCUMENTED:
        table = render(section)
        parts = section.variants.values() if isinstance(section, fmt.Variants) else [section]
        for part in parts:
            for key in part.keys:
                if _flattened(key):
                    for inner in key.type.section.keys:  # (a section within it: flattened too, initial.pose.xyz)
                        for name in ([f"{inner.name}.{deeper.name}" for deeper in inner.type.section.keys] if _flattened(inner) else [inner.name]):
                            assert f"`{key.name}.{name}`" in table
                elif key.name != getattr(section, "tag", None) or section.by_key:
                    assert f"`{key.name}`" in table, (section.id, key.name)
    assert set(schema["properties"]) == set(fmt.SCENARIO.names)
    assert set(defs["simulation"]["properties"]) == set(fmt.SIMULATION.names)
    assert set(defs["controller"]["properties"]) == set(fmt.CONTROLLER.names)
    assert "formation-run --schema > scenario.schema.json" in text
    assert "# yaml-language-server: $schema=./scenario.schema.json" in text


def test_the_choices_are_the_cores():
    assert set(fmt.CONSTRAINT.variants) == set(CONSTRAINT_KINDS)
    assert tuple(fmt.CONTROLLER.variants) == CONTROLLER_TYPES
    assert tuple(fmt.REFERENCE.variants) == REFERENCE_KINDS


def test_defaults_are_the_ones_the_validator_applies():
    """Omitted keys get the table's defaults, which are also the dataclasses' own."""
    minimal = copy.deepcopy(BASE)
    minimal.pop("outputs")
    minimal["simulation"] = {"duration": 0.01, "control_period": 0.001}
    scenario = parse_scenario(yaml.safe_dump(minimal), ROOT / "scenarios" / "x.yaml")
    assert scenario.outputs == OutputSpec()
    for key in fmt.OUTPUTS.keys:
        assert getattr(scenario.outputs, key.name) == key.default
    defaults = SimulationSettings(duration=0.01, control_period=0.001)
    for key in fmt.SIMULATION.keys:
        if not key.required:
            assert getattr(scenario.simulation, key.name) == key.default == getattr(defaults, key.name)
    assert scenario.controller.propagation == fmt.CONTROLLER.variants["tracking"]["propagation"].default
    assert scenario.edges[0].constraint.kind == fmt.EDGE["constraint"].default


def test_schema_json_is_the_schema_and_the_cli_prints_it():
    assert json.loads(schema_json()) == scenario_schema()
    proc = subprocess.run([sys.executable, "-m", "formation.cli", "--schema"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == scenario_schema()
