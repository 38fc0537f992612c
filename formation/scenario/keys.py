"""The file formats as tables of keys, read from their pydantic models: what the docs' tables show.

Why a view: a table of the docs lists each section's keys with their unit,
meaning and default, nested sections flattened or on their own; the models
hold all of it (:class:`~.values.Doc` on each field), and :func:`section` /
:func:`variants` read it once into these plain records.
"""

from __future__ import annotations

import functools
import typing
from dataclasses import dataclass, field
from typing import Any

from .values import REQUIRED, Doc, Model, Tagged, Value


@dataclass(frozen=True)
class Mapping:
    """A nested section (``base:``, ``simulation:``, ...); ``shorthand``: a bare string names its tag."""

    section: "Section | Variants"
    shorthand: bool = False


@dataclass(frozen=True)
class ListOf:
    """A list of nested sections (``robots:``, ``edges:``)."""

    section: "Section"
    min_length: int = 0


@dataclass(frozen=True)
class Key:
    """One key of a section: its name as written, its type (a :class:`~.values.Value`, :class:`Mapping`
    or :class:`ListOf`) and its :class:`~.values.Doc`."""

    name: str
    type: Any
    doc: str
    unit: str = ""
    required: bool = False
    default: Any = None
    has_default: bool = False
    default_doc: str | None = None
    missing: str = "a value"
    only_for: tuple[str, ...] | None = None

    def applies_to(self, controller_type: str) -> bool:
        return self.only_for is None or controller_type in self.only_for


@dataclass(frozen=True)
class Section:
    """A section's keys, in documentation order (see :class:`~.values.Model` for the attributes)."""

    id: str
    what: str
    keys: tuple[Key, ...]
    extensions: bool = False
    exactly_one: tuple[tuple[str, ...], ...] = ()
    at_most_one: tuple[tuple[str, ...], ...] = ()
    documented: bool = True
    model: Any = field(default=None, compare=False, repr=False)

    def __getitem__(self, name: str) -> Key:
        return next(k for k in self.keys if k.name == name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.keys)

    @property
    def required(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.keys if k.required)


@dataclass(frozen=True)
class Variants:
    """A section whose ``tag`` selects one of ``variants`` (see :class:`~.values.Tagged`)."""

    id: str
    what: str
    tag: str
    variants: dict[str, Section]
    by_key: bool = False
    tags: tuple[str, ...] = ()  #: the tag's values in the order messages list them

    @property
    def keys(self) -> tuple[Key, ...]:
        """Every key of any variant, first occurrence first (the tag first)."""
        seen: dict[str, Key] = {}
        for part in self.variants.values():
            for k in part.keys:
                seen.setdefault(k.name, k)
        return tuple(seen.values())

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.keys)

    def users(self, name: str) -> tuple[str, ...]:
        """The tag values whose section has the key ``name``."""
        return tuple(tag for tag, part in self.variants.items() if name in part.names)


def _type(info: Any) -> Any:
    """The table's type of a field: a nested section, a list of them, or its :class:`~.values.Value`."""
    kind = info.annotation
    if isinstance(kind, type) and issubclass(kind, Model):
        return Mapping(section(kind))
    if typing.get_origin(kind) is list:
        (item,) = typing.get_args(kind)
        return ListOf(section(item), next((m.min_length for m in info.metadata if hasattr(m, "min_length")), 0))
    found = next((m for m in info.metadata if isinstance(m, Value)), None)
    if found is not None and isinstance(found.schema, Tagged):
        return Mapping(variants(found.schema), found.schema.shorthand)
    return found if found is not None else kind


@functools.cache
def section(model: type[Model]) -> Section:
    """The table of ``model``'s keys."""
    keys = []
    for written, info in model.key_fields().items():
        doc = info.json_schema_extra if isinstance(info.json_schema_extra, Doc) else Doc("")
        has_default = info.default is not REQUIRED and info.default is not None
        keys.append(Key(
            written, _type(info), doc.doc, doc.unit, info.is_required(), info.default if has_default else None, has_default,
            doc.default_doc, doc.missing, doc.only_for,
        ))
    return Section(model.where, model.what, tuple(keys), model.extensions, model.exactly_one, model.at_most_one, model.documented, model)


@functools.cache
def variants(tagged: Tagged) -> Variants:
    """The table of a tagged union's variants."""
    return Variants(tagged.where, tagged.what, tagged.tag, {tag: section(m) for tag, m in tagged.variants.items()}, tagged.by_key, tagged.tags)
