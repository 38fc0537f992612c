"""The scenario format as a JSON Schema (draft 2020-12), generated from :mod:`.format`.

Why generated: the validator reads the same table, so the schema an editor
checks against cannot drift from what ``formation-run`` accepts. The schema is
as strict as the validator where JSON Schema can say it (unknown keys are
rejected, required keys, types, signs, list lengths, the keys each
``controller.type`` / ``kind`` takes); what it cannot say (the value of an
expression such as ``-pi/4``, a square gain matrix, strictly increasing
waypoint times, robot names that exist, a tree for tracking) is said in the
descriptions and checked when the scenario is read.

``formation-run --schema > scenario.schema.json`` writes it; a YAML file that
starts with ``# yaml-language-server: $schema=./scenario.schema.json`` is then
checked and completed by editors that use the YAML language server. That server
implements draft-07, so the schema uses only keywords draft-07 reads the same
way (``$defs`` is reached by plain JSON pointers; no ``$ref`` has siblings;
``if``/``then``, ``const``, ``not``, numeric ``exclusiveMinimum``);
``tests/test_schema.py`` checks it gives the same verdicts under both drafts.
"""

from __future__ import annotations

import json
from typing import Any

from .format import (
    AUTO_WORD,
    AXES_VALUES,
    CONTROLLER,
    GAINS,
    NO_DEFAULT,
    SCENARIO,
    Axes,
    Boolean,
    Choice,
    Gain,
    Integer,
    Key,
    ListOf,
    Mapping,
    Name,
    NameList,
    Number,
    NumberTable,
    OrWord,
    Rows,
    ScalarOrVector,
    Section,
    Text,
    ValueType,
    Variants,
    Vector,
    yaml_literal,
)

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


def _number_ref(positive: bool = False, nonnegative: bool = False) -> dict[str, Any]:
    return {"$ref": "#/$defs/" + ("positive" if positive else "nonnegative" if nonnegative else "number")}


def _vector(kind: Vector | ScalarOrVector, length: int | None = None) -> dict[str, Any]:
    schema: dict[str, Any] = {"type": "array", "items": _number_ref(kind.positive, kind.nonnegative), "minItems": length or 1}
    if length is not None:
        schema["maxItems"] = length
    return schema


def _value(kind: ValueType) -> dict[str, Any]:
    """The schema of one value type (nested sections by ``$ref``)."""
    if isinstance(kind, Number):
        number = _number_ref(kind.positive, kind.nonnegative)
        if kind.below is not None:
            number = {"anyOf": [{"type": "number", "minimum": 0, "exclusiveMaximum": kind.below}, {"$ref": "#/$defs/expression"}]}
        return {"anyOf": [number, {"type": "null"}]} if kind.nullable else number
    if isinstance(kind, Integer):
        return {"type": "integer", "minimum": kind.minimum}
    if isinstance(kind, Boolean):
        return {"type": "boolean"}
    if isinstance(kind, Text):
        return {"type": "string"}
    if isinstance(kind, Name):
        return {"$ref": "#/$defs/name"}
    if isinstance(kind, Choice):
        return {"enum": list(kind.choices)}
    if isinstance(kind, Axes):
        return {"enum": list(AXES_VALUES)}
    if isinstance(kind, Vector):
        return _vector(kind, kind.length)
    if isinstance(kind, ScalarOrVector):
        return {"anyOf": [_number_ref(kind.positive, kind.nonnegative), _vector(kind)]}
    if isinstance(kind, Gain):
        entry = {"$ref": "#/$defs/positive"}
        if kind.auto_entries:
            entry = {"anyOf": [entry, {"const": AUTO_WORD, "description": "this joint's value derived"}]}
        return {
            "anyOf": [
                {"$ref": "#/$defs/positive"},
                {"type": "array", "items": entry, "minItems": 1},
                {
                    "type": "array",
                    "items": {"type": "array", "items": {"$ref": "#/$defs/number"}, "minItems": 1},
                    "minItems": 1,
                    "description": "a square matrix, one list per row (as many rows as columns), symmetric positive definite",
                },
            ]
        }
    if isinstance(kind, Rows):
        return {"type": "array", "items": {"type": "array", "items": {"$ref": "#/$defs/number"}, "minItems": 1}, "minItems": 1}
    if isinstance(kind, NumberTable):
        return {"type": "object", "additionalProperties": {"$ref": "#/$defs/number"}}
    if isinstance(kind, NameList):
        return {"type": "array", "items": {"type": "string"}, "minItems": 1, "uniqueItems": True}
    if isinstance(kind, OrWord):
        return {"anyOf": [_value(kind.base), {"const": kind.word, "description": kind.word_doc}]}
    if isinstance(kind, Mapping):
        ref = {"$ref": f"#/$defs/{_def_name(kind.section)}"}
        if kind.shorthand:
            assert isinstance(kind.section, Variants)
            return {"anyOf": [_value(kind.section.keys[0].type), ref]}
        return ref
    if isinstance(kind, ListOf):
        return {"type": "array", "items": {"$ref": f"#/$defs/{_def_name(kind.section)}"}, "minItems": kind.min_length}
    raise TypeError(f"no schema for {kind!r}")  # pragma: no cover


def _description(key: Key) -> str:
    text = key.doc.replace("**", "").replace("\\|", "|")
    if key.unit:
        text += f" [{key.unit}]"
    if key.only_for is not None:
        text += f" (controller.type {' or '.join(key.only_for)} only)"
    if key.default_doc is not None:
        text += f"; default: {key.default_doc.replace('`', '')}"
    elif key.default is not NO_DEFAULT:
        text += f"; default: {yaml_literal(key.default)}"
    return text


def _property(key: Key) -> dict[str, Any]:
    schema = _value(key.type)
    if "$ref" in schema:  # draft-07 readers ignore the siblings of a $ref: keep it alone in an allOf
        schema = {"allOf": [schema]}
    schema["description"] = _description(key)
    if key.default is not NO_DEFAULT and key.default is not None and not isinstance(key.type, Mapping):
        schema["default"] = key.default
    return schema


def _def_name(section: Section | Variants) -> str:
    """``"robots[k].base"`` → ``"robots_base"``: the ``$defs`` name of a section."""
    return section.id.replace("[k]", "").replace(".", "_").replace(" ", "_")


def _at_most_one(section: Section) -> list[dict[str, Any]]:
    """``not {required: [a, b]}`` for every pair of a group of which at most one key may be written."""
    return [
        {"not": {"required": [a, b]}} for group in section.at_most_one for n, a in enumerate(group) for b in group[n + 1 :]
    ]


def _section(section: Section) -> dict[str, Any]:
    schema: dict[str, Any] = {
        "type": "object",
        "description": section.what,
        "properties": {key.name: _property(key) for key in section.keys},
        "additionalProperties": False,
    }
    if section.required:
        schema["required"] = list(section.required)
    if section.extensions:
        schema["patternProperties"] = {"^x-": {"description": "ignored: a place for YAML anchors"}}
    rules = [{"oneOf": [{"required": [name]} for name in group]} for group in section.exactly_one] + _at_most_one(section)
    if rules:
        schema["allOf"] = rules
    return schema


def _banned(where: str) -> dict[str, Any]:
    """A key that is valid elsewhere but not here: ``not {}`` (like ``false``, but errors name the key)."""
    return {"not": {}, "description": f"not used with {where}"}


def _variants(variants: Variants) -> dict[str, Any]:
    """Every variant's keys are known; the tag's value makes the others' keys invalid."""
    union = variants.keys
    properties: dict[str, Any] = {}
    for key in union:
        forms = {json.dumps(_property(section[key.name]), sort_keys=True) for tag, section in variants.variants.items() if key.name in section.names}
        if len(forms) == 1:
            properties[key.name] = _property(key)
        else:  # the key means something else in each variant: described there
            properties[key.name] = {"description": f"see {variants.tag}: {', '.join(variants.users(key.name))}"}
    branches = []
    for tag, section in variants.variants.items():
        then: dict[str, Any] = {
            "properties": {
                **{key.name: _property(key) for key in section.keys if key.name != variants.tag},
                **{key.name: _banned(f"{variants.tag} {tag}") for key in union if key.name not in section.names},
            },
            "required": list(section.required),
        }
        if section.at_most_one:
            then["allOf"] = _at_most_one(section)
        branches.append({"if": {"properties": {variants.tag: {"const": tag}}, "required": [variants.tag]}, "then": then})
    return {
        "type": "object",
        "description": f"{variants.what}; its {variants.tag} ({', '.join(variants.variants)}) says which keys it takes",
        "properties": properties,
        "required": [variants.tag],
        "additionalProperties": False,
        "allOf": branches,
    }


def _sections() -> list[Section | Variants]:
    """Every nested section reachable from the top level, parents first."""
    found: list[Section | Variants] = []

    def visit(section: Section | Variants) -> None:
        if any(section is known for known in found):
            return
        found.append(section)
        sections = section.variants.values() if isinstance(section, Variants) else [section]
        for part in sections:
            for key in part.keys:
                if isinstance(key.type, (Mapping, ListOf)):
                    visit(key.type.section)

    visit(SCENARIO)
    return found[1:]


def _per_controller_type() -> list[dict[str, Any]]:
    """``robots[k].gains`` keys that only some ``controller.type`` takes (beta, epsilon: tracking)."""
    branches = []
    for tag in CONTROLLER.variants:
        banned = {key.name: _banned(f"controller.type {tag}") for key in GAINS.keys if not key.applies_to(tag)}
        if banned:
            gains = {"properties": {"gains": {"properties": banned}}}
            branches.append(
                {
                    "if": {"properties": {"controller": {"properties": {"type": {"const": tag}}, "required": ["type"]}}, "required": ["controller"]},
                    "then": {"properties": {"robots": {"items": gains}}},
                }
            )
    return branches


def scenario_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a scenario file, as a plain dict (a fresh copy each call)."""
    defs = dict(_DEFS)
    for section in _sections():
        defs[_def_name(section)] = _variants(section) if isinstance(section, Variants) else _section(section)
    top = _section(SCENARIO)
    schema: dict[str, Any] = {"$schema": DIALECT, "title": "formation scenario", **top}
    schema["description"] = (
        "A formation-run scenario file (docs/scenarios.md). Units are SI, angles in rad. Numbers may be "
        "arithmetic expressions in strings (pi/4); their values, and what crosses keys (robot names, a tree "
        "for tracking, gain and vector sizes per robot), are checked when formation-run reads the file."
    )
    schema["allOf"] = top.get("allOf", []) + _per_controller_type()
    schema["$defs"] = defs
    return json.loads(json.dumps(schema))  # a deep copy, JSON values only


def schema_json() -> str:
    """:func:`scenario_schema` as indented JSON text (no final newline: ``print`` adds it)."""
    return json.dumps(scenario_schema(), indent=2, ensure_ascii=False)
