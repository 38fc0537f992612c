"""The building blocks of the file formats on pydantic: the values a key may hold, and sections of keys.

Why these and not pydantic's own types: every message a user reads keeps the
words it had (``expected a duration in s; it must be > 0, got -1``), numbers
may be expressions (``pi/4``), and each value says in JSON Schema what it
accepts. So each kind of value is one small :class:`Value`: a check that
returns the value or raises :class:`Refusal`, and its schema. Pydantic does
the rest: sections and their keys (:class:`Model`), defaults, lists, nested
sections, the JSON Schema. A :class:`Refusal` carries the key path below the
value it is about (``at``: a list index, a matrix entry), so that every
message names the exact key.
"""

from __future__ import annotations

import contextlib
import contextvars
import difflib
import functools
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import core_schema

from ..errors import list_choices
from .expressions import evaluate_expression


class Refusal(ValueError):
    """A value or a section refused: ``detail`` says what was expected; ``at`` is the key path below it."""

    def __init__(self, detail: str, at: Sequence[str | int] = ()) -> None:
        super().__init__(detail)
        self.detail = detail
        self.at = tuple(at)


def describe(value: Any) -> str:
    """How a message shows what it got: ``the string 'x'``, ``a list of 3``, ``true (a boolean)``."""
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, str):
        return f"the string {value!r}"
    return f"{value!r} ({type(value).__name__})"


def unknown(word: Any, valid: Sequence[str], what: str) -> str:
    """``unknown key 'dampng'; did you mean 'damping'? (valid: ...)``."""
    close = difflib.get_close_matches(str(word), list(valid), n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown {what} {str(word)!r}{hint} (valid: {list_choices(valid)})"


# -- values ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Value:
    """One kind of value: ``check(raw) -> value`` (raises :class:`Refusal`) and its JSON Schema.

    ``what`` is the phrase messages use for it; ``dimension`` names the
    physical bound of :mod:`.bounds` its numbers are held to (``None``: none).
    """

    check: Callable[[Any], Any]
    schema: Any  #: a dict, or a callable that makes it (a :class:`Tagged`: its variants' schema)
    what: str = ""
    dimension: str | None = None

    def __get_pydantic_core_schema__(self, source: Any, handler: Any) -> core_schema.CoreSchema:
        return core_schema.no_info_plain_validator_function(self.check)

    def __get_pydantic_json_schema__(self, schema: Any, handler: Any) -> dict:
        return self.schema() if callable(self.schema) else dict(self.schema)


def value(check: Callable[[Any], Any], schema: dict, what: str = "", dimension: str | None = None) -> Any:
    """A type for a model field: ``Annotated[Any, Value(...)]``."""
    return Annotated[Any, Value(check, schema, what, dimension)]


def value_of(kind: Any) -> Value:
    """The :class:`Value` inside a type made by :func:`value`."""
    return next(m for m in kind.__metadata__ if isinstance(m, Value))


def _ref(name: str) -> dict:
    """A reference to a shared definition of :mod:`.schema` (``$def``: pydantic resolves every ``$ref`` it sees)."""
    return {"$def": name}


def _number_schema(positive: bool = False, nonnegative: bool = False) -> dict:
    return _ref("positive" if positive else "nonnegative" if nonnegative else "number")


def _show(raw: Any, number: float) -> str:
    return f"{raw!r} (= {number:g})" if isinstance(raw, str) else f"{number:g}"


def read_number(raw: Any, what: str = "a number", *, positive: bool = False, nonnegative: bool = False) -> float:
    """A YAML number or an expression (``pi/4``), finite, with the sign asked for."""
    if isinstance(raw, bool) or raw is None:
        raise Refusal(f"expected {what}, got {describe(raw)}")
    if isinstance(raw, (int, float)):
        number = float(raw)
        if not math.isfinite(number):
            raise Refusal(f"expected {what}, got {raw!r} (not finite)")
    elif isinstance(raw, str):
        try:
            number = evaluate_expression(raw)
        except ValueError as error:
            raise Refusal(f"expected {what}: {error}") from None
    else:
        raise Refusal(f"expected {what}, got {describe(raw)}")
    if positive and not number > 0:
        raise Refusal(f"expected {what}; it must be > 0, got {_show(raw, number)}")
    if nonnegative and not number >= 0:
        raise Refusal(f"expected {what}; it must be >= 0, got {_show(raw, number)}")
    return number


def number(what: str = "a number", *, positive=False, nonnegative=False, below=None, nullable=False, dimension=None) -> Any:
    """A real number (or an expression); ``below``: it must be < this; ``nullable``: ``null`` is accepted."""

    def check(raw: Any) -> float | None:
        if nullable and raw is None:
            return None
        result = read_number(raw, what, positive=positive, nonnegative=nonnegative)
        if below is not None and not result < below:
            raise Refusal(f"expected {what}; it must be < {below:g}, got {_show(raw, result)}")
        return result

    schema = _number_schema(positive, nonnegative)
    if below is not None:
        schema = {"anyOf": [{"type": "number", "minimum": 0, "exclusiveMaximum": below}, _ref("expression")]}
    return value(check, {"anyOf": [schema, {"type": "null"}]} if nullable else schema, what, dimension)


def integer(what: str, minimum: int, *, dimension: str | None = None) -> Any:
    """A whole number ``>= minimum`` (no expressions)."""

    def check(raw: Any) -> int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise Refusal(f"expected {what} (a whole number), got {describe(raw)}")
        if raw < minimum:
            raise Refusal(f"expected {what} >= {minimum}, got {raw}")
        return raw

    return value(check, {"type": "integer", "minimum": minimum}, what, dimension)


def _boolean(raw: Any) -> bool:
    if not isinstance(raw, bool):
        raise Refusal(f"expected true or false, got {describe(raw)}")
    return raw


BOOLEAN = value(_boolean, {"type": "boolean"}, "true or false")


def read_text(raw: Any, what: str = "a string") -> str:
    if not isinstance(raw, str):
        raise Refusal(f"expected {what}, got {describe(raw)}")
    return raw


def text(what: str = "a string") -> Any:
    return value(lambda raw: read_text(raw, what), {"type": "string"}, what)


_NAME = re.compile(r"^[A-Za-z0-9_.]+$")


def name(what: str = "a name") -> Any:
    """Letters, digits, ``_`` and ``.``; a whole number is read as its string (``name: 1``)."""

    def check(raw: Any) -> str:
        if isinstance(raw, bool) or not isinstance(raw, (str, int)):
            raise Refusal(f"expected {what} (a string), got {describe(raw)}")
        if not _NAME.match(str(raw)):
            raise Refusal(f"expected {what} made of letters, digits, '_' and '.' (edges are named 'i-j'), got {str(raw)!r}")
        return str(raw)

    return value(check, _ref("name"), what)


def read_choice(raw: Any, choices: Sequence[str], what: str) -> str:
    if not isinstance(raw, str):
        raise Refusal(f"expected {what}, one of {list_choices(choices)}; got {describe(raw)}")
    if raw not in choices:
        raise Refusal(unknown(raw, choices, what))
    return raw


def choice(choices: Sequence[str], what: str) -> Any:
    """One string of ``choices``."""
    return value(lambda raw: read_choice(raw, choices, what), {"enum": list(choices)}, what)


def axes(what: str) -> Any:
    """Distinct letters among ``x``, ``y``, ``z``."""
    from itertools import permutations

    def check(raw: Any) -> str:
        letters = read_text(raw, what)
        if not letters or any(a not in "xyz" for a in letters) or len(set(letters)) != len(letters):
            raise Refusal(f"expected distinct letters among 'x', 'y', 'z' (e.g. 'xz'), got {letters!r}")
        return letters

    return value(check, {"enum": ["".join(p) for n in (1, 2, 3) for p in permutations("xyz", n)]}, what)


def read_list(raw: Any, what: str, min_length: int = 0) -> list:
    if not isinstance(raw, list):
        raise Refusal(f"expected {what}, got {describe(raw)}")
    if len(raw) < min_length:
        raise Refusal(f"expected at least {min_length} entries ({what}), got {len(raw)}")
    return raw


def first_refusal(error: ValidationError) -> Refusal:
    """The first of pydantic's errors as one :class:`Refusal`, its key path in full."""
    first = error.errors()[0]
    found = (first.get("ctx") or {}).get("error")
    if not isinstance(found, Refusal):  # pragma: no cover - every value and section refuses with a Refusal
        found = Refusal(first["msg"])
    return Refusal(found.detail, (*first["loc"], *found.at))


def _at(k: int | str, check: Callable[[], Any]) -> Any:
    """``check()``, its refusal moved one key down (list entry ``k``)."""
    try:
        return check()
    except Refusal as refusal:
        raise Refusal(refusal.detail, (k, *refusal.at)) from None
    except ValidationError as error:  # a section inside a value (tune.params' entries)
        refusal = first_refusal(error)
        raise Refusal(refusal.detail, (k, *refusal.at)) from None


def read_vector(raw: Any, what: str = "a list of numbers", *, length=None, positive=False, nonnegative=False) -> tuple:
    items = read_list(raw, what, 1)
    if length is not None and len(items) != length:
        raise Refusal(f"expected {what} with {length} entries, got {len(items)}")
    return tuple(_at(k, lambda x=x: read_number(x, positive=positive, nonnegative=nonnegative)) for k, x in enumerate(items))


def _vector_schema(positive: bool, nonnegative: bool, length: int | None = None) -> dict:
    schema = {"type": "array", "items": _number_schema(positive, nonnegative), "minItems": length or 1}
    return schema | ({"maxItems": length} if length is not None else {})


def vector(what: str = "a list of numbers", *, length=None, positive=False, nonnegative=False, dimension=None) -> Any:
    """A non-empty list of numbers (``length`` of them when given), as a tuple."""
    check = lambda raw: read_vector(raw, what, length=length, positive=positive, nonnegative=nonnegative)  # noqa: E731
    return value(check, _vector_schema(positive, nonnegative, length), what, dimension)


def scalar_or_vector(what: str, *, positive=False, nonnegative=False, dimension=None) -> Any:
    """A number for every joint, or a list with one per joint."""

    def check(raw: Any) -> float | tuple:
        if isinstance(raw, list):
            return read_vector(raw, what, positive=positive, nonnegative=nonnegative)
        return read_number(raw, what, positive=positive, nonnegative=nonnegative)

    schema = {"anyOf": [_number_schema(positive, nonnegative), _vector_schema(positive, nonnegative)]}
    return value(check, schema, what, dimension)


def rows(what: str, row_what: str, *, dimension=None) -> Any:
    """A list of lists of numbers (waypoint positions: one list per time)."""
    check = lambda raw: tuple(_at(k, lambda r=r: read_vector(r, row_what)) for k, r in enumerate(read_list(raw, what)))  # noqa: E731
    schema = {"type": "array", "items": {"type": "array", "items": _ref("number"), "minItems": 1}, "minItems": 1}
    return value(check, schema, what, dimension)


def number_table(what: str, item_what: str, *, dimension=None) -> Any:
    """A mapping of names the user chooses (joint names) to numbers, as ``((name, value), ...)``."""

    def check(raw: Any) -> tuple:
        if not isinstance(raw, dict):
            raise Refusal(f"expected {what} (key: value lines), got {describe(raw)}")
        return tuple((str(k), _at(str(k), lambda v=v: read_number(v, item_what))) for k, v in raw.items())

    return value(check, {"type": "object", "additionalProperties": _ref("number")}, what, dimension)


def name_list(what: str, item_what: str) -> Any:
    """A non-empty list of distinct names (joint names, checked against the URDF when built)."""

    def check(raw: Any) -> tuple:
        return tuple(_at(k, lambda item=item: read_text(item, item_what)) for k, item in enumerate(read_list(raw, what, 1)))

    return value(check, {"type": "array", "items": {"type": "string"}, "minItems": 1, "uniqueItems": True}, what)


AUTO = "auto"
_AUTO_DOC = "derived from the robots' models at their initial state and the control period"


def gain(what: str, *, auto_entries: bool = False) -> Any:
    """A positive scalar (``k I``), a list of positive values (diagonal) or a square matrix (list of rows).

    ``auto_entries``: an entry of the list form may be ``auto`` (that joint's value derived).
    """
    expected = f"{what} (a positive number, a list of positive numbers or a square matrix)"
    entry = f"a positive number or {AUTO!r} (this joint's {what} derived)"

    def per_joint(item: Any) -> float | str:
        if item == AUTO:
            return AUTO
        try:
            return read_number(item, entry, positive=True)
        except Refusal:
            if isinstance(item, str) and item.strip().isidentifier():
                raise Refusal(f"expected {entry}, got the string {item!r}{_hint(item, AUTO)}") from None
            raise

    def check(raw: Any) -> Any:
        if isinstance(raw, list) and raw and all(isinstance(row, list) for row in raw):
            for k, row in enumerate(raw):
                if len(row) != len(raw):
                    raise Refusal(f"expected a square matrix ({what}): row {k} has {len(row)} entries, expected {len(raw)}", (k,))
            return tuple(tuple(_at(k, lambda: _at(m, lambda x=x: read_number(x))) for m, x in enumerate(row)) for k, row in enumerate(raw))
        if isinstance(raw, list) and auto_entries:
            return tuple(_at(k, lambda x=x: per_joint(x)) for k, x in enumerate(read_list(raw, expected, 1)))
        if isinstance(raw, list):
            return read_vector(raw, expected, positive=True)
        return read_number(raw, expected, positive=True)

    item = _ref("positive")
    if auto_entries:
        item = {"anyOf": [item, {"const": AUTO, "description": "this joint's value derived"}]}
    matrix = {
        "type": "array",
        "items": {"type": "array", "items": _ref("number"), "minItems": 1},
        "minItems": 1,
        "description": "a square matrix, one list per row (as many rows as columns), symmetric positive definite",
    }
    schema = {"anyOf": [_ref("positive"), {"type": "array", "items": item, "minItems": 1}, matrix]}
    return value(check, schema, what, "gain")


def _hint(word: str, valid: str) -> str:
    close = difflib.get_close_matches(word.strip(), [valid], n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def or_word(base: Any, word: str, word_doc: str) -> Any:
    """``base``, or ``word`` in its place (``damping: auto``, ``offset: initial``): computed when built."""
    inner = value_of(base)

    def check(raw: Any) -> Any:
        if raw == word:
            return word
        try:
            return inner.check(raw)
        except Refusal:
            if not (isinstance(raw, str) and raw.strip().isidentifier()):
                raise
            raise Refusal(f"expected {inner.what} or {word!r} ({word_doc}), got the string {raw!r}{_hint(raw, word)}") from None

    return value(check, {"anyOf": [inner.schema, {"const": word, "description": word_doc}]}, inner.what, inner.dimension)


def auto(base: Any) -> Any:
    """``base`` or ``auto``: derived from the models (formation/auto_gains.py, docs/gains.md)."""
    return or_word(base, AUTO, _AUTO_DOC)


# -- sections --------------------------------------------------------------------------------


def def_name(where: str) -> str:
    """``"robots[k].base"`` → ``"robots_base"``: the JSON Schema ``$defs`` name of a section."""
    return where.replace("[k]", "").replace(".", "_").replace(" ", "_").replace("(", "").replace(")", "")


@dataclass(frozen=True)
class Doc:
    """What the docs and the schema say of a key (beside its type and default).

    ``missing`` completes "required key missing; expected ..."; ``default_doc``
    shows a default that is not a plain value ("the controller's");
    ``only_for``: the ``controller.type`` values the key applies to.
    """

    doc: str
    unit: str = ""
    default_doc: str | None = None
    missing: str = "a value"
    only_for: tuple[str, ...] | None = None

    def __call__(self, schema: dict) -> None:  # pydantic's json_schema_extra: the schema's description
        if isinstance(schema.get("default"), dict):  # a section's default: its own keys' defaults
            schema.pop("default")
        text = self.doc.replace("**", "").replace("\\|", "|")
        text += f" [{self.unit}]" if self.unit else ""
        text += f" (controller.type {' or '.join(self.only_for)} only)" if self.only_for else ""
        if schema.get("default", 0) is None:
            schema.pop("default")
        if self.default_doc is not None:
            text += f"; default: {self.default_doc.replace('`', '')}"
        elif "default" in schema:
            text += f"; default: {yaml_literal(schema['default'])}"
        schema.pop("title", None)
        schema["description"] = text


#: ``key()``'s default of a required key.
REQUIRED: Any = ...


def key(doc: str, unit: str = "", *, default: Any = REQUIRED, alias: str | None = None, **more: Any) -> Any:
    """A model field: its :class:`Doc`, its default (validated like a written value, unless ``None``)."""
    return Field(default, alias=alias, validate_default=default is not None and default is not REQUIRED, json_schema_extra=Doc(doc, unit, **more))


def yaml_literal(raw: Any) -> str:
    """A default as YAML would write it (``true``, ``null``, ``[0, 0, 1]``), for the docs and the schema."""
    if isinstance(raw, bool):
        return "true" if raw else "false"
    if raw is None:
        return "null"
    if isinstance(raw, float):
        return f"{raw:g}"
    if isinstance(raw, str):
        return raw if raw else '""'
    if isinstance(raw, (list, tuple)):
        return "[" + ", ".join(yaml_literal(v) for v in raw) + "]"
    return str(raw)


class SectionReuse:
    """The sections of one document, each validated once: what a study's points share (:func:`reusing_sections`).

    A study's point is its base document with a few values set, the mappings
    on their way copied and everything else the base's own objects
    (:func:`formation.study.overrides.copied_along`). A section's validation
    reads nothing but its own mapping, so a mapping of the base, the same
    object and never modified, validates to the same model every time: the
    first validation's model is kept and given again. Only the document's own
    mappings are kept (by identity, not by equality), so the memory is the
    document's, whatever the number of points. The bounds check
    (:func:`formation.scenario.bounds.check_bounds`) keeps the sections it has
    found within bounds here too; the scenario's sections built from kept
    models only are built once (:meth:`built`), and their text in the row keys
    written once (:meth:`text`).

    Args:
        document: the shared document (plain values); it must not be modified while this is in use.
    """

    def __init__(self, document: Any) -> None:
        self._mappings: dict[int, dict] = {}
        stack = [document]
        while stack:
            item = stack.pop()
            if isinstance(item, dict):
                self._mappings[id(item)] = item
                stack.extend(item.values())
            elif isinstance(item, list):
                stack.extend(item)
        self._models: dict[tuple[type, int], Any] = {}
        self._kept: dict[int, Any] = {}
        self._remembered: dict[Any, Any] = {}
        self._built: dict[int, Any] = {}  # id -> a scenario section built from kept models only
        self.within_bounds: set[tuple[int, float]] = set()  #: (id of a kept model, Δt) checked by check_bounds

    def validated(self, model: type, raw: Any, validate: Callable[[Any], Any]) -> Any:
        """``validate(raw)``, or the model it gave before for the same mapping of the document."""
        if self._mappings.get(id(raw)) is not raw:
            return validate(raw)
        key = (model, id(raw))
        known = self._models.get(key)
        if known is None:
            known = self._models[key] = validate(raw)
            self._kept[id(known)] = known
        return known

    def remembered(self, key: Any, compute: Callable[[], Any]) -> Any:
        """``compute()``, once per ``key`` while this lives (what the document's validation reads besides its values:
        the URDF paths resolved and found, once per study chunk rather than once per robot of each point)."""
        if key not in self._remembered:
            self._remembered[key] = compute()
        return self._remembered[key]

    def kept(self, section: Any) -> bool:
        """Whether ``section`` (a validated model) is one kept here, whose identity is then stable while this lives."""
        return self._kept.get(id(section)) is section

    def built(self, key: tuple, models: tuple, build: Callable[[], Any]) -> Any:
        """``build()`` of a scenario's section (a frozen spec) that reads only ``models`` and ``key``: once per
        ``key`` where every one of ``models`` is kept here (the same object then for every point), else anew."""
        if not all(self.kept(model) for model in models):
            return build()
        made = self.remembered(("built", *key, *map(id, models)), build)
        self._built[id(made)] = made
        return made

    def shared(self, section: Any) -> bool:
        """Whether ``section`` was :meth:`built` here: the same object in every point that has it."""
        return self._built.get(id(section)) is section

    def text(self, section: Any, encode: Callable[[Any], str]) -> str:
        """``encode(section)``, once per :meth:`shared` section (a point's row key is the JSON of its sections)."""
        if not self.shared(section):
            return encode(section)
        return self.remembered(("text", id(section)), lambda: encode(section))


_REUSE: contextvars.ContextVar[SectionReuse | None] = contextvars.ContextVar("formation_section_reuse", default=None)


@contextlib.contextmanager
def reusing_sections(reuse: SectionReuse | None):
    """Within this, sections validate through ``reuse`` (:class:`SectionReuse`; ``None``: each validated anew)."""
    token = _REUSE.set(reuse)
    try:
        yield reuse
    finally:
        _REUSE.reset(token)


def section_reuse() -> SectionReuse | None:
    """The :class:`SectionReuse` in use here, if any."""
    return _REUSE.get()


@functools.cache
def _key_fields(model: type) -> dict[str, Any]:
    """A section model's ``{key as written: FieldInfo}``, made once per model (a study validates the same
    models at every point)."""
    return {field.alias or name: field for name, field in model.__pydantic_fields__.items()}


@functools.cache
def _required_keys(model: type) -> tuple[tuple[str, Any], ...]:
    """``(key as written, FieldInfo)`` of each key a section model requires, made once per model."""
    return tuple((written, field) for written, field in _key_fields(model).items() if field.is_required())


class Model(BaseModel):
    """A section: a mapping with a fixed set of keys, each a field; any other key is refused.

    Class attributes (read by the docs' tables and the messages): ``where``, its
    place as the docs name it (``"robots[k]"``); ``what``, the messages' word for
    it; ``documented``, whether it has a table of its own (else its keys are
    listed in the parent's as ``parent.key``); ``extensions``, keys starting with
    ``x-`` are accepted and ignored (a place for YAML anchors); ``exactly_one`` /
    ``at_most_one``: groups of keys of which exactly one / at most one is written.
    """

    # defer_build: a model's validator is made when it first validates (a run validates each model once; a
    # process that only imports the package, as every study worker does, makes none)
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=False, defer_build=True)

    where: ClassVar[str] = ""
    what: ClassVar[str] = "a mapping"
    documented: ClassVar[bool] = True
    extensions: ClassVar[bool] = False
    exactly_one: ClassVar[tuple[tuple[str, ...], ...]] = ()
    at_most_one: ClassVar[tuple[tuple[str, ...], ...]] = ()

    @classmethod
    def key_fields(cls) -> dict[str, Any]:
        """``{key as written: FieldInfo}``, in order (made once per model: read only)."""
        return _key_fields(cls)

    @model_validator(mode="before")
    @classmethod
    def _structure(cls, raw: Any) -> Any:
        """Before the keys' values: a mapping, no unknown key, every required key, the groups."""
        entries = cls.key_fields()
        if not isinstance(raw, dict):
            raise Refusal(f"expected {cls.what} (key: value lines), got {describe(raw)}")
        for written in raw:
            if written not in entries and not (cls.extensions and str(written).startswith("x-")):
                raise Refusal(cls.unknown_key(str(written)), (written,))
        for written, field in _required_keys(cls):
            if written not in raw:
                raise Refusal(f"required key missing; expected {field.json_schema_extra.missing}", (written,))
        for group in cls.at_most_one:
            if sum(k in raw for k in group) > 1:
                raise Refusal(f"expected at most one of {list_choices(group)}, got both")
        return {k: v for k, v in raw.items() if k in entries}

    # (defined after _structure: pydantic runs it first, on the mapping as written, whose identity it keys)
    @model_validator(mode="wrap")
    @classmethod
    def _reused(cls, raw: Any, handler: Callable[[Any], Any]) -> Any:
        """The section's model, once per mapping of a shared document (:class:`SectionReuse`)."""
        reuse = _REUSE.get()
        return handler(raw) if reuse is None else reuse.validated(cls, raw, handler)

    @classmethod
    def unknown_key(cls, written: str) -> str:
        """The valid keys listed required first, then the others."""
        entries = cls.key_fields()
        return unknown(written, sorted(entries, key=lambda k: not entries[k].is_required()), "key")


def list_of(model: type, what: str, min_length: int = 0) -> Any:
    """A list of sections (``robots:``, ``edges:``)."""
    return Annotated[list[model], BeforeValidator(lambda raw: read_list(raw, what, min_length)), Field(min_length=min_length)]


class Tagged:
    """A section whose ``tag`` key (``kind``, ``type``) says which model it is (``{tag value: model}``).

    Every variant's keys are known: a key of another variant is refused with
    :meth:`other_key`'s words; ``shorthand``: a bare string is short for
    ``{tag: string}`` (``constraint: joint_sync``). ``by_key``: the docs list the
    keys once, with the variants that take each (else variant by variant).
    """

    def __init__(self, where: str, what: str, tag: str, variants: dict[str, type], tag_what: str, tag_missing: str,
                 tag_doc: str, *, shorthand=False, by_key=False, sort_tags=False,
                 other_key: Callable[[str, str, str], str] | None = None) -> None:
        self.where, self.what, self.tag, self.variants = where, what, tag, variants
        self.tag_what, self.tag_missing, self.tag_doc = tag_what, tag_missing, tag_doc
        self.shorthand, self.by_key, self.other_key = shorthand, by_key, other_key
        self.tags = tuple(sorted(variants) if sort_tags else variants)  #: in the order messages list them

    def names(self) -> list[str]:
        """Every key of any variant, first occurrence first (the tag first)."""
        return list(dict.fromkeys(k for model in self.variants.values() for k in model.key_fields()))

    def check(self, raw: Any) -> Any:
        if self.shorthand and isinstance(raw, str):
            raw = {self.tag: raw}
        if not isinstance(raw, dict):
            raise Refusal(f"expected {self.what} (key: value lines), got {describe(raw)}")
        names = self.names()
        for written in raw:
            if written not in names:
                raise Refusal(unknown(written, names, "key"), (written,))
        if self.tag not in raw:
            raise Refusal(f"required key missing; expected {self.tag_missing}", (self.tag,))
        tag = _at(self.tag, lambda: read_choice(raw[self.tag], self.tags, self.tag_what))
        model = self.variants[tag]
        for written in raw:
            if written not in model.key_fields() and self.other_key is not None:
                other = next(t for t, m in self.variants.items() if written in m.key_fields())
                raise Refusal(self.other_key(written, other, tag), (written,))
        return model.model_validate(raw)

    def type(self) -> Any:
        """The field type: any variant, told apart by the tag."""
        return value(self.check, self, self.what)

    def __call__(self) -> dict:
        """Its JSON Schema where it is used: a reference to its definition (:mod:`.schema` writes that)."""
        ref = _ref(def_name(self.where))
        return {"anyOf": [{"enum": list(self.tags)}, ref]} if self.shorthand else ref

    def __hash__(self) -> int:
        return id(self)
