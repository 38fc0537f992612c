"""Seeded mutants of the shipped scenarios and studies, for tests/test_fuzz.py.

Each mutant is one change to one shipped file, at one key path: a value replaced by an
extreme (0, -1, ±1e308, 1e-308, huge integers, NaN and infinite numbers or expressions,
wrong types, a long string), a key deleted, renamed or duplicated, a list emptied, cut to
one item or doubled. Relative paths (URDFs, a study's scenario) are made absolute first, so
that the mutant can live in any folder. The same seed gives the same mutants.
"""

from __future__ import annotations

import copy
import math
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
STUDIES = ROOT / "studies"

#: What a value may be replaced by (a wrong type, an extreme, a number that is not one).
EXTREMES: tuple[Any, ...] = (
    0, -1, 1e308, -1e308, 1e-308, -1e-308, 2**31, 2**63, -(2**63), 10**30,
    math.nan, math.inf, -math.inf, "nan", "NaN", "inf", "-inf", "1/0", "sqrt(-1)", "pi*1e308", "1e308*10",
    True, False, None, "", "abc", [], {}, [1e308, -1e308], {"a": 1}, "x" * 5000,
)


@dataclass(frozen=True)
class Mutant:
    """One mutated file: ``text`` to write as ``name``, from ``source`` changed at ``path`` by ``change``."""

    name: str
    source: str
    path: str
    change: str
    text: str

    @property
    def describes(self) -> str:
        return f"{self.source}: {self.path}: {self.change}"


def scenario_mutants(seed: int, count: int) -> list[Mutant]:
    """``count`` mutants of the shipped scenarios, drawn with ``seed``."""
    sources = sorted(SCENARIOS.glob("*.yaml"))
    return _mutants(random.Random(seed), sources, count, "scenario", _absolute_scenario)


def study_mutants(seed: int, count: int) -> list[Mutant]:
    """``count`` mutants of the shipped studies, drawn with ``seed``."""
    sources = sorted(STUDIES.glob("*.yaml"))
    return _mutants(random.Random(seed + 1), sources, count, "study", _absolute_study)


def _mutants(rng: random.Random, sources: list[Path], count: int, kind: str, absolute) -> list[Mutant]:
    documents = {path: absolute(yaml.safe_load(path.read_text(encoding="utf-8")), path.parent) for path in sources}
    out = []
    for k in range(count):
        source = sources[k % len(sources)]  # every file in turn, the change drawn
        document = copy.deepcopy(documents[source])
        path, change, text = _mutate(rng, document)
        out.append(Mutant(f"{kind}-{k:03d}-{source.stem}.yaml", source.name, path, change, text))
    return out


def _absolute_scenario(document: dict, folder: Path) -> dict:
    for robot in document.get("robots", []):
        if isinstance(robot, dict) and isinstance(robot.get("urdf"), str):
            robot["urdf"] = str((folder / robot["urdf"]).resolve())
    return {key: value for key, value in document.items() if not key.startswith("x-")}  # (anchors, resolved by the load)


def _absolute_study(document: dict, folder: Path) -> dict:
    if isinstance(document.get("scenario"), str):
        document["scenario"] = str((folder / document["scenario"]).resolve())
    return document


def _nodes(value: Any, path: tuple = ()) -> list[tuple]:
    """Every key path in ``value`` (the root excluded)."""
    found = []
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, child in items:
        found.append(path + (key,))
        found.extend(_nodes(child, path + (key,)))
    return found


def _dotted(path: tuple) -> str:
    text = ""
    for key in path:
        text += f"[{key}]" if isinstance(key, int) else (f".{key}" if text else str(key))
    return text


def _mutate(rng: random.Random, document: dict) -> tuple[str, str, str]:
    """One change to ``document``: ``(key path, what changed, the YAML text)``."""
    nodes = _nodes(document)
    depth = rng.choice(sorted({len(node) for node in nodes}))  # each depth as likely: not mostly joint vectors' entries
    path = rng.choice([node for node in nodes if len(node) == depth])
    parent = document
    for key in path[:-1]:
        parent = parent[key]
    key = path[-1]
    value = parent[key]
    operators = ["value"] * 6 + ["delete"] * 2 + ["rename"]
    if isinstance(value, list):
        operators += ["empty", "one", "double"] * 2
    if isinstance(parent, dict) and len(path) == 1:
        operators += ["duplicate"] * 2
    operator = rng.choice(operators)
    if operator == "value":
        replacement = rng.choice(EXTREMES)
        parent[key] = replacement
        change = f"value {_short(replacement)}"
    elif operator == "delete":
        if isinstance(parent, list):
            parent.pop(key)
        else:
            del parent[key]
        change = "deleted"
    elif operator == "rename" and isinstance(parent, dict):
        renamed = f"{key}_x" if rng.random() < 0.5 else str(key)[:-1] or "x"
        parent[renamed] = parent.pop(key)
        change = f"renamed to {renamed!r}"
    elif operator == "rename":  # a list item: swapped with its neighbour
        other = (key + 1) % len(parent)
        parent[key], parent[other] = parent[other], parent[key]
        change = f"swapped with item {other}"
    elif operator == "empty":
        parent[key] = []
        change = "emptied"
    elif operator == "one":
        parent[key] = value[:1]
        change = "cut to its first item"
    elif operator == "double":
        parent[key] = value + copy.deepcopy(value)
        change = "items repeated"
    else:  # duplicate: the same top-level key written twice, the second with an extreme value
        text = yaml.safe_dump(document, sort_keys=False, allow_unicode=True)
        extra = yaml.safe_dump({key: rng.choice(EXTREMES)}, sort_keys=False).strip()
        return _dotted(path), f"written twice ({extra[:40]})", text + extra + "\n"
    return _dotted(path), change, yaml.safe_dump(document, sort_keys=False, allow_unicode=True)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"
