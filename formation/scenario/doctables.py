"""The key tables of ``docs/scenarios.md`` and ``docs/studies.md``, rendered from the formats' models.

Why: the docs' tables are the format's reference for people, so they come from
the same table as the validator and the JSON Schema. In the Markdown each table
sits between ``<!-- begin keys: <section id> -->`` and ``<!-- end keys -->``;
:func:`update` rewrites only those blocks (the prose around them is the
docs' own), and ``tests/test_schema.py`` fails when a block differs from
what :func:`render` gives. After changing :mod:`.format`::

    python -m formation.scenario.doctables docs/scenarios.md          # rewrite the blocks
    python -m formation.scenario.doctables docs/scenarios.md --check  # exit 1 if they drifted
    python -m formation.scenario.doctables docs/studies.md            # the study format's (formation/study/spec.py)
"""

from __future__ import annotations

import re
import sys
from collections.abc import Sequence
from pathlib import Path

from .keys import Key, Mapping, Section, Variants
from .values import yaml_literal

_BLOCK = re.compile(r"(<!-- begin keys: (?P<id>[^>]*?) -->\n)(?P<body>.*?)(<!-- end keys -->)", re.DOTALL)


def _default(key: Key, section: Section | None = None) -> str:
    if key.required:
        return "required"
    for group in section.exactly_one if section is not None else ():
        if key.name in group:
            return "required: exactly one of " + ", ".join(f"`{name}`" for name in group)
    if key.default_doc is not None:
        return key.default_doc
    if not key.has_default:
        return ""
    return f"`{yaml_literal(key.default)}`"


def _meaning(key: Key) -> str:
    if key.only_for is not None:
        return f"{key.doc} ({' or '.join(key.only_for)} only)"
    return key.doc


def _rows(section: Section, prefix: str = "") -> list[tuple[str, Key, Section]]:
    """(dotted name, key, its section); nested sections without a table of their own are flattened."""
    rows: list[tuple[str, Key, Section]] = []
    for key in section.keys:
        kind = key.type
        if isinstance(kind, Mapping) and isinstance(kind.section, Section) and not kind.section.documented:
            rows += _rows(kind.section, f"{prefix}{key.name}.")
        else:
            rows.append((prefix + key.name, key, section))
    return rows


def _table(header: Sequence[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _section_table(section: Section) -> str:
    rows = _rows(section)
    with_units = any(key.unit for _, key, _ in rows)
    body = []
    for name, key, owner in rows:
        body.append([f"`{name}`"] + ([key.unit] if with_units else []) + [_meaning(key), _default(key, owner)])
    if section.extensions:
        body.append(["`x-...`"] + ([""] if with_units else []) + ["ignored (a place for YAML anchors)", ""])
    return _table(["key"] + (["unit"] if with_units else []) + ["meaning", "default"], body)


def _by_key_table(variants: Variants) -> str:
    """One row per key, with the variants that take it (``controller``)."""
    body = []
    for key in variants.keys:
        users = variants.users(key.name)
        where = "all" if len(users) == len(variants.variants) else ", ".join(users)
        body.append([f"`{key.name}`", where, key.unit, _meaning(key), _default(key)])
    return _table(["key", variants.tag + " is", "unit", "meaning", "default"], body)


def _by_variant_table(variants: Variants) -> str:
    """The keys of each variant, variant by variant (``reference``, ``constraint``)."""
    body = []
    for tag, section in variants.variants.items():
        first = True
        for name, key, owner in _rows(section):
            if name == variants.tag:
                continue
            body.append([f"`{tag}`" if first else "", f"`{name}`", key.unit, _meaning(key), _default(key, owner)])
            first = False
    return _table([f"`{variants.tag}`", "key", "unit", "meaning", "default"], body)


def render(section: Section | Variants) -> str:
    """The Markdown table of one documented section."""
    if isinstance(section, Variants):
        return _by_key_table(section) if section.by_key else _by_variant_table(section)
    return _section_table(section)


def update(text: str, documented: Sequence[Section | Variants] | None = None) -> str:
    """``text`` (the docs' Markdown) with every key-table block of ``documented`` re-rendered (default: the scenario's).

    Raises:
        ValueError: a block names an unknown section, or a documented section has no block.
    """
    if documented is None:
        from .format import DOCUMENTED as documented
    sections = {section.id: section for section in documented}
    seen = set()

    def replace(match: re.Match) -> str:
        name = match.group("id")
        if name not in sections:
            raise ValueError(f"key-table block for an unknown section {name!r} (known: {', '.join(sections)})")
        seen.add(name)
        return match.group(1) + render(sections[name]) + match.group(4)

    result = _BLOCK.sub(replace, text)
    missing = [name for name in sections if name not in seen]
    if missing:
        raise ValueError(f"no key-table block for {', '.join(missing)}; add '<!-- begin keys: NAME -->' ... '<!-- end keys -->'")
    return result


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    check = "--check" in args
    files = [a for a in args if a != "--check"]
    if len(files) != 1:
        print("usage: python -m formation.scenario.doctables DOCS.md [--check]", file=sys.stderr)
        return 2
    path = Path(files[0])
    text = path.read_text(encoding="utf-8")
    documented = None
    if "<!-- begin keys: study -->" in text:  # docs/studies.md: the study format's tables
        from ..study.spec import documented as study_tables

        documented = study_tables()
    try:
        new = update(text, documented)
    except ValueError as error:
        print(f"{path}: {error}", file=sys.stderr)
        return 2
    if check:
        if new != text:
            print(f"{path}: the key tables differ from the format's models; run without --check to rewrite them", file=sys.stderr)
            return 1
        return 0
    if new != text:
        path.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
