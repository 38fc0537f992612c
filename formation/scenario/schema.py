"""The scenario format as a JSON Schema (draft 2020-12): pydantic's, from the models of :mod:`.format`.

Why from the models: the validator is the same models, so the schema an editor
checks against cannot drift from what ``formation-run`` accepts. It is as
strict as the validator where JSON Schema can say it (unknown keys, required
keys, types, signs, list lengths, the keys each ``controller.type`` / ``kind``
takes); what it cannot say (the value of an expression such as ``-pi/4``, a
square gain matrix, strictly increasing waypoint times, robot names that
exist, a tree for tracking, the run's sizes) is said in the descriptions and
checked when the scenario is read.

``formation-run --schema > scenario.schema.json`` writes it; a YAML file that
starts with ``# yaml-language-server: $schema=./scenario.schema.json`` is then
checked and completed by editors that use the YAML language server. That server
implements draft-07, so what pydantic writes is reshaped into keywords draft-07
reads the same way (no ``$ref`` has siblings; the variants of a tagged section
are ``if``/``then`` branches); ``tests/test_schema.py`` checks both drafts agree.
"""

from __future__ import annotations

import json
from typing import Any

from .keys import ListOf, Mapping, Section, Variants, section
from .values import Model, def_name

DIALECT = "https://json-schema.org/draft/2020-12/schema"

#: The expression syntax of :func:`evaluate_expression`: numbers, ``pi tau e deg``,
#: ``sqrt sin cos``, ``+ - * / **``, parentheses and spaces (the characters, not the grammar).
EXPRESSION_PATTERN = r"^(?:[0-9.eE+*/() \t-]|pi|tau|deg|sqrt|sin|cos)+$"

_DEFS: dict[str, Any] = {
    "expression": {
        "type": "string",
        "pattern": EXPRESSION_PATTERN,
        "description": (
            "an arithmetic expression such as pi/4, -pi/3, 30*deg, 2*pi*0.5, sqrt(2)/2 or 1e-3 (names pi, tau, e, "
            "deg = pi/180; functions sqrt, sin, cos; + - * / ** and parentheses), evaluated when the scenario is "
            "read; its sign and range are checked then, not by this schema"
        ),
    },
    "number": {"anyOf": [{"type": "number"}, {"$ref": "#/$defs/expression"}], "description": "a number or an arithmetic expression"},
    "positive": {
        "anyOf": [{"type": "number", "exclusiveMinimum": 0}, {"$ref": "#/$defs/expression"}],
        "description": "a number > 0 or an arithmetic expression (whose value must be > 0)",
    },
    "nonnegative": {
        "anyOf": [{"type": "number", "minimum": 0}, {"$ref": "#/$defs/expression"}],
        "description": "a number >= 0 or an arithmetic expression (whose value must be >= 0)",
    },
    "name": {
        "anyOf": [{"type": "string", "pattern": "^[A-Za-z0-9_.]+$"}, {"type": "integer", "minimum": 0}],
        "description": "a name of letters, digits, '_' and '.'; a whole number is read as its string",
    },
}


def _banned(where: str) -> dict[str, Any]:
    """A key that is valid elsewhere but not here: ``not {}`` (like ``false``, but errors name the key)."""
    return {"not": {}, "description": f"not used with {where}"}


def _groups(model: type[Model]) -> list[dict[str, Any]]:
    """``exactly_one`` as ``oneOf`` of ``required``; ``at_most_one`` as ``not required [a, b]`` per pair."""
    rules: list[dict[str, Any]] = [{"oneOf": [{"required": [n]} for n in group]} for group in model.exactly_one]
    rules += [{"not": {"required": [a, b]}} for group in model.at_most_one for n, a in enumerate(group) for b in group[n + 1:]]
    return rules


def _object(model: type[Model]) -> dict[str, Any]:
    """One section's object schema, as pydantic writes it plus its key groups and ``x-`` keys."""
    schema = model.model_json_schema(ref_template="#/$defs/{model}")
    schema.pop("$defs", None)
    schema["description"] = model.what
    if model.extensions:
        schema["patternProperties"] = {"^x-": {"description": "ignored: a place for YAML anchors"}}
    if _groups(model):
        schema["allOf"] = _groups(model)
    return schema


def _variants(table: Variants) -> dict[str, Any]:
    """Every variant's keys are known; the tag's value makes the others' keys invalid."""
    objects = {tag: _object(part.model) for tag, part in table.variants.items()}
    tag_property = {"enum": list(table.tags)}
    properties: dict[str, Any] = {}
    for name in table.names:
        forms = {json.dumps(o["properties"][name], sort_keys=True) for o in objects.values() if name in o["properties"]}
        if name == table.tag:
            properties[name] = tag_property | {"description": table.keys[0].doc}
        elif len(forms) == 1:
            properties[name] = json.loads(forms.pop())
        else:  # the key means something else in each variant: described there
            properties[name] = {"description": f"see {table.tag}: {', '.join(table.users(name))}"}
    branches = []
    for tag, part in table.variants.items():
        then: dict[str, Any] = {
            "properties": {
                **{k: v for k, v in objects[tag]["properties"].items() if k != table.tag},
                **{name: _banned(f"{table.tag} {tag}") for name in table.names if name not in part.names},
            },
            "required": list(part.required),
        }
        if part.model.at_most_one:
            then["allOf"] = _groups(part.model)
        branches.append({"if": {"properties": {table.tag: {"const": tag}}, "required": [table.tag]}, "then": then})
    return {
        "type": "object",
        "description": f"{table.what}; its {table.tag} ({', '.join(table.variants)}) says which keys it takes",
        "properties": properties,
        "required": [table.tag],
        "additionalProperties": False,
        "allOf": branches,
    }


def _reachable(top: Section) -> list[Section | Variants]:
    """Every nested section reachable from the top level, parents first."""
    found: list[Section | Variants] = []

    def visit(part: Section | Variants) -> None:
        if any(part is known for known in found):
            return
        found.append(part)
        for inner in part.variants.values() if isinstance(part, Variants) else [part]:
            for key in inner.keys:
                if isinstance(key.type, (Mapping, ListOf)):
                    visit(key.type.section)

    visit(top)
    return found[1:]


def _draft7(node: Any, names: dict[str, str]) -> Any:
    """Pydantic's output made draft-07-safe: a ``$ref`` alone (siblings into an ``allOf``), our def names, no titles."""
    if isinstance(node, list):
        return [_draft7(item, names) for item in node]
    if not isinstance(node, dict):
        return node
    out = {k: _draft7(v, names) for k, v in node.items() if k != "title" or not isinstance(v, str)}
    if "$def" in out:
        out["$ref"] = f"#/$defs/{out.pop('$def')}"
    if "$ref" in out:
        ref = out["$ref"].rsplit("/", 1)
        out["$ref"] = f"{ref[0]}/{names.get(ref[1], ref[1])}"
        if len(out) > 1:
            siblings = {k: v for k, v in out.items() if k != "$ref"}
            out = {"allOf": [{"$ref": out["$ref"]}], **siblings}
    return out


def format_schema(top: type[Model], title: str, description: str, extra_rules: list | None = None) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of the file format whose top level is ``top``, as a plain dict."""
    table = section(top)
    parts = _reachable(table)
    defs = dict(_DEFS)
    names: dict[str, str] = {}
    for part in parts:
        if isinstance(part, Variants):
            defs[def_name(part.id)] = _variants(part)
        else:
            names[part.model.__name__] = def_name(part.id)
            defs[def_name(part.id)] = _object(part.model)
    schema: dict[str, Any] = {"$schema": DIALECT, **_object(top)}
    schema["description"] = description
    schema["allOf"] = schema.get("allOf", []) + list(extra_rules or [])
    if not schema["allOf"]:
        del schema["allOf"]
    schema["$defs"] = defs
    return {"title": title, **json.loads(json.dumps(_draft7(schema, names)))}  # a deep copy, JSON values only


def _per_controller_type() -> list[dict[str, Any]]:
    """``robots[k].gains`` keys that only some ``controller.type`` takes (beta, epsilon: tracking)."""
    from .format import CONTROLLER, GAINS

    branches = []
    for tag in CONTROLLER.variants:
        banned = {key.name: _banned(f"controller.type {tag}") for key in GAINS.keys if not key.applies_to(tag)}
        if banned:
            branches.append({
                "if": {"properties": {"controller": {"properties": {"type": {"const": tag}}, "required": ["type"]}}, "required": ["controller"]},
                "then": {"properties": {"robots": {"items": {"properties": {"gains": {"properties": banned}}}}}},
            })
    return branches


def scenario_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a scenario file, as a plain dict (a fresh copy each call)."""
    from .format import ScenarioFile

    return format_schema(
        ScenarioFile,
        "formation scenario",
        "A formation-run scenario file (docs/scenarios.md). Units are SI, angles in rad. Numbers may be arithmetic "
        "expressions in strings (pi/4); their values, and what crosses keys (robot names, a tree for tracking, gain and "
        "vector sizes per robot, the run's sizes), are checked when formation-run reads the file.",
        _per_controller_type(),
    )


def schema_json() -> str:
    """:func:`scenario_schema` as indented JSON text (no final newline: ``print`` adds it)."""
    return json.dumps(scenario_schema(), indent=2, ensure_ascii=False)
