"""YAML read node by node, so that every value keeps its line number, within the limits of :mod:`.limits`.

Loading happens in three steps, each bounded before it does its work:

1. :func:`read_document` reads at most :data:`~.limits.MAX_FILE_BYTES` (+1) bytes.
2. :func:`parse_yaml` builds the YAML node graph (aliases stay shared, so this is
   linear in the file) while counting nesting, aliases and scalar lengths, and
   computes every node's *expanded* size and depth bottom-up: an alias always
   refers back to a complete node, so its size is known without expanding it.
   An alias bomb is refused here, at the first node whose expansion exceeds
   :data:`~.limits.MAX_VALUES`.
3. then it expands the graph into plain Python values and records a line per
   key path (``_Converter``); by then its work is known to be at most ``MAX_VALUES``.

Events come from libyaml when PyYAML has it (about four times faster than the
pure-Python parser, which matters for a file near the size limit); the
composer is PyYAML's own, extended, on either parser. A syntax error found by
libyaml in a small file is worded as PyYAML's parser words it, so that
messages do not depend on how PyYAML was built.
"""

from __future__ import annotations

import math
import os
import re
import stat
from pathlib import Path
from typing import Any, NoReturn

import yaml
from yaml.composer import Composer
from yaml.events import AliasEvent
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from .errors import KeyPath, ScenarioError, format_path
from .limits import (
    MAX_ALIASES,
    MAX_DEPTH,
    MAX_FILE_BYTES,
    MAX_NUMBER_LENGTH,
    MAX_STRING_LENGTH,
    MAX_VALUES,
    limit_name,
    quote,
)

try:  # libyaml's event parser; PyYAML without it falls back to its pure-Python one
    from yaml._yaml import CParser as _LibyamlParser
except ImportError:  # pragma: no cover - depends on how PyYAML was built
    _LibyamlParser = None

_INT = "tag:yaml.org,2002:int"
_FLOAT = "tag:yaml.org,2002:float"
_MERGE = "tag:yaml.org,2002:merge"
_VALUE = "tag:yaml.org,2002:value"
_INFINITY = re.compile(r"[-+]?\.(?:inf|Inf|INF)")

#: A syntax error that libyaml finds in a text of at most this many characters
#: is re-parsed by PyYAML's pure-Python parser for its wording (at most 0.06 s).
_PYTHON_WORDING_CHARACTERS = 16 * 1024

# -- YAML with line numbers ----------------------------------------------------------------


class Source:
    """The file name and the line of every key path, for error messages."""

    def __init__(self, file: str, lines: dict[KeyPath, int] | None = None) -> None:
        self.file = file
        self.lines: dict[KeyPath, int] = {} if lines is None else lines

    def line(self, path: KeyPath) -> int | None:
        """Line of ``path``, or of its nearest ancestor that has one."""
        path = tuple(path)
        while True:
            if path in self.lines:
                return self.lines[path]
            if not path:
                return None
            path = path[:-1]

    def error(self, path: KeyPath, detail: str) -> ScenarioError:
        return ScenarioError(self.file, format_path(path), detail, self.line(path))


def read_document(path: str | Path, what: str = "scenario file") -> str:
    """The text of ``path`` (UTF-8), refusing a file of more than :data:`~.limits.MAX_FILE_BYTES`.

    A regular file's size is checked before anything is read; anything else
    (a pipe, ``/dev/zero``) is read up to one byte past the limit.

    Raises:
        ScenarioError: the file is missing, unreadable, too large or not UTF-8;
            ``what`` names it in the message (``"scenario file"``, ``"study file"``).
    """
    path = Path(path)
    too_large = f"the {what} is larger than {MAX_FILE_BYTES} bytes; limit {MAX_FILE_BYTES} bytes ({limit_name('MAX_FILE_BYTES')})"
    try:
        with path.open("rb") as stream:
            info = os.fstat(stream.fileno())
            if stat.S_ISREG(info.st_mode) and info.st_size > MAX_FILE_BYTES:
                raise ScenarioError(str(path), "", f"{too_large}; this one has {info.st_size} bytes")
            data = stream.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ScenarioError(str(path), "", f"{what} not found") from None
    except OSError as error:
        raise ScenarioError(str(path), "", f"cannot read the {what}: {error}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(str(path), "", too_large)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ScenarioError(str(path), "", f"cannot read the {what}: {error}") from None


class _LimitedComposer(Composer):
    """PyYAML's composer, counting what the limits bound and measuring each node's expansion.

    After composing, ``flat[id(m)]`` holds mapping ``m``'s entries with YAML
    merge keys applied (``[(key, key_node, value_node), ...]`` in the order a
    dict built from them has), and ``measure(node)`` its expanded size and depth.
    """

    def _init_limits(self, source: Source) -> None:
        self.source = source
        self.aliases = 0
        self.depth = 0
        self.merge_copies = 0
        self.merge_list_next = False  # the next sequence is the value of a merge key (<<: [*a, *b])
        self.measures: dict[int, tuple[int, int]] = {}  # id(container) -> (values, levels)
        self.flat: dict[int, list[tuple[str, Node, Node]]] = {}
        # id(mapping) -> (the node at fault, or None for the mapping's own line; what is wrong)
        self.problems: dict[int, tuple[Node | None, str]] = {}

    def refuse(self, node_or_mark: Any, detail: str) -> NoReturn:
        mark = getattr(node_or_mark, "start_mark", node_or_mark)
        raise ScenarioError(self.source.file, "", detail, mark.line + 1 if mark is not None else None)

    def measure(self, node: Node) -> tuple[int, int]:
        """(values, levels) of ``node`` expanded; a container still being composed
        (a recursive alias, refused by :class:`_Converter`) counts as one value."""
        if isinstance(node, ScalarNode):
            return 1, 1
        return self.measures.get(id(node), (1, 1))

    def compose_node(self, parent: Node | None, index: Any) -> Node:
        if self.check_event(AliasEvent):
            self.aliases += 1
            if self.aliases > MAX_ALIASES:
                self.refuse(
                    self.peek_event().start_mark,
                    f"the document has more than {MAX_ALIASES} YAML aliases (*name); "
                    f"limit {MAX_ALIASES} ({limit_name('MAX_ALIASES')})",
                )
            return super().compose_node(parent, index)
        self.merge_list_next = isinstance(index, ScalarNode) and index.tag == _MERGE
        self.depth += 1
        if self.depth > MAX_DEPTH:
            self.refuse(self.peek_event().start_mark, _deeper_than())
        node = super().compose_node(parent, index)
        self.depth -= 1
        return node

    def compose_scalar_node(self, anchor: str | None) -> ScalarNode:
        node = super().compose_scalar_node(anchor)
        text = node.value
        if node.tag in (_INT, _FLOAT) and len(text) > MAX_NUMBER_LENGTH:
            self.refuse(
                node,
                f"a number of {len(text)} characters ({quote(text)}) is longer than the limit of "
                f"{MAX_NUMBER_LENGTH} ({limit_name('MAX_NUMBER_LENGTH')})",
            )
        if len(text) > MAX_STRING_LENGTH:
            self.refuse(
                node,
                f"a string of {len(text)} characters is longer than the limit of {MAX_STRING_LENGTH} "
                f"({limit_name('MAX_STRING_LENGTH')})",
            )
        return node

    def compose_sequence_node(self, anchor: str | None) -> SequenceNode:
        merge_list = self.merge_list_next  # its mappings are merged (bounded by merge_copies), not built
        node = super().compose_sequence_node(anchor)
        values, levels = 1, 0
        for item in node.value:
            item_values, item_levels = self.measure(item)
            values += item_values
            levels = max(levels, item_levels)
        self._record(node, values, levels + 1, check=not merge_list)
        return node

    def compose_mapping_node(self, anchor: str | None) -> MappingNode:
        node = super().compose_mapping_node(anchor)
        merged: dict[str, tuple[Node, Node]] = {}
        own: dict[str, tuple[Node, Node]] = {}
        for key_node, value_node in node.value:
            if key_node.tag == _MERGE:
                self._merge(node, value_node, merged)
                continue
            key = self._key(node, key_node)
            if key is None:
                continue
            if key in own and id(node) not in self.problems:
                first = own[key][0].start_mark.line + 1
                self.problems[id(node)] = (key_node, f"duplicate key {key!r} (first at line {first}); write it once")
            own.pop(key, None)  # the last of duplicates wins (and is refused by _convert)
            own[key] = (key_node, value_node)
        flat = [(k, kn, vn) for k, (kn, vn) in merged.items() if k not in own]
        flat += [(k, kn, vn) for k, (kn, vn) in own.items()]
        self.flat[id(node)] = flat
        values, levels = 1, 1
        for _, _, value_node in flat:
            item_values, item_levels = self.measure(value_node)
            values += 1 + item_values  # the key and its value
            levels = max(levels, item_levels)
        self._record(node, values, levels + 1)
        return node

    def _key(self, mapping: MappingNode, key_node: Node) -> str | None:
        """A key as ``str``, or ``None`` (recorded as the mapping's problem) if it is not a plain scalar."""
        if key_node.tag == _VALUE:
            return "="  # PyYAML's flatten_mapping reads the '=' value key as a string
        if not isinstance(key_node, ScalarNode):
            self.problems.setdefault(id(mapping), (key_node, "keys must be plain names"))
            return None
        try:
            return str(self.constructor.construct_object(key_node))
        except yaml.constructor.ConstructorError as error:
            self.problems.setdefault(id(mapping), (key_node, f"cannot read this key: {error.problem}"))
            return None

    def _merge(self, mapping: MappingNode, value_node: Node, merged: dict[str, tuple[Node, Node]]) -> None:
        """Apply ``<<: value_node`` to ``merged`` as PyYAML does: with a list of
        mappings, earlier ones win; with several ``<<`` keys, later ones win."""
        if isinstance(value_node, MappingNode):
            sources = [value_node]
        elif isinstance(value_node, SequenceNode):
            sources = list(reversed(value_node.value))
            for source in sources:
                if not isinstance(source, MappingNode):
                    self.problems.setdefault(
                        id(mapping), (None, f"cannot merge keys: expected a mapping for merging, but found {source.id}")
                    )
                    return
        else:
            self.problems.setdefault(
                id(mapping),
                (None, f"cannot merge keys: expected a mapping or list of mappings for merging, but found {value_node.id}"),
            )
            return
        for source in sources:
            entries = self.flat.get(id(source))
            if entries is None:
                self.problems.setdefault(
                    id(mapping), (None, "cannot merge keys: a YAML merge key refers to a mapping that contains it")
                )
                return
            self.merge_copies += len(entries)
            if self.merge_copies > MAX_VALUES:
                self.refuse(
                    mapping,
                    f"YAML merge keys (<<) copy more than {MAX_VALUES} entries; limit {MAX_VALUES} "
                    f"({limit_name('MAX_VALUES')})",
                )
            for key, key_node, item in entries:
                merged.pop(key, None)
                merged[key] = (key_node, item)

    def _record(self, node: Node, values: int, levels: int, *, check: bool = True) -> None:
        """Keep ``node``'s measure; refuse it (unless it is only a merge list) if it is over a limit.
        A merge list aliased elsewhere as a value is refused there, by the node that contains it."""
        self.measures[id(node)] = (values, levels)
        if not check:
            return
        if values > MAX_VALUES:
            self.refuse(
                node,
                f"the expanded document has more than {MAX_VALUES} values (YAML aliases multiply them); "
                f"limit {MAX_VALUES} ({limit_name('MAX_VALUES')})",
            )
        if levels > MAX_DEPTH:
            self.refuse(
                node,
                _deeper_than(" once its YAML aliases are expanded"),
            )


def _deeper_than(after: str = "") -> str:
    return f"the document nests deeper than {MAX_DEPTH} levels{after}; limit {MAX_DEPTH} ({limit_name('MAX_DEPTH')})"


def _start(loader: _LimitedComposer, source: Source) -> None:
    loader._init_limits(source)
    loader.constructor = yaml.constructor.SafeConstructor()  # per document: it caches by node


class _PythonLoader(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser, _LimitedComposer, yaml.resolver.Resolver):
    """Pure-Python events, the limited composer, PyYAML's safe tag resolution."""

    def __init__(self, text: str, source: Source) -> None:
        yaml.reader.Reader.__init__(self, text)
        yaml.scanner.Scanner.__init__(self)
        yaml.parser.Parser.__init__(self)
        _LimitedComposer.__init__(self)
        yaml.resolver.Resolver.__init__(self)
        _start(self, source)


if _LibyamlParser is not None:

    class _LibyamlLoader(_LimitedComposer, _LibyamlParser, yaml.resolver.Resolver):  # type: ignore[misc, valid-type]
        """libyaml's events, the limited composer (first in the MRO), PyYAML's safe tag resolution."""

        def __init__(self, text: str, source: Source) -> None:
            _LibyamlParser.__init__(self, text)
            _LimitedComposer.__init__(self)
            yaml.resolver.Resolver.__init__(self)
            _start(self, source)

    _Loader: type = _LibyamlLoader
else:  # pragma: no cover - depends on how PyYAML was built
    _Loader = _PythonLoader


def _python_wording(text: str, error: yaml.YAMLError) -> yaml.YAMLError:
    """PyYAML's pure-Python parser's report of the syntax error libyaml found in ``text``, if it finds one."""
    if _Loader is _PythonLoader or isinstance(error, yaml.composer.ComposerError):
        return error  # already PyYAML's words (the composer is PyYAML's on either parser)
    if len(text) > _PYTHON_WORDING_CHARACTERS:
        return error
    try:
        for _ in yaml.parse(text, Loader=yaml.SafeLoader):  # events only: no recursion, no expansion
            pass
    except yaml.YAMLError as python_error:
        return python_error
    return error


def parse_yaml(text: str, source: Source) -> Any:
    """YAML text → plain Python values, recording each value's line in ``source.lines``.

    Raises:
        ScenarioError: invalid YAML, or a limit of :mod:`.limits` exceeded.
    """
    if len(text) > MAX_FILE_BYTES or len(text.encode("utf-8", "surrogatepass")) > MAX_FILE_BYTES:
        raise ScenarioError(
            source.file,
            "",
            f"the document is larger than {MAX_FILE_BYTES} bytes; limit {MAX_FILE_BYTES} bytes "
            f"({limit_name('MAX_FILE_BYTES')})",
        )
    loader = _Loader(text, source)
    try:
        node = loader.get_single_node()
    except yaml.MarkedYAMLError as error:
        if "maximum nesting depth" in str(error.problem):  # libyaml's own limit (1000), read ahead of ours
            mark = error.problem_mark or error.context_mark
            loader.refuse(mark, _deeper_than())
        _yaml_error(source, _python_wording(text, error))
    except yaml.YAMLError as error:
        _yaml_error(source, _python_wording(text, error))
    finally:
        loader.dispose()
    if node is None:
        raise ScenarioError(source.file, "", "the file is empty; expected a mapping of scenario keys")
    return _Converter(source, loader).convert(node, ())


def _yaml_error(source: Source, error: yaml.YAMLError) -> NoReturn:
    if isinstance(error, yaml.MarkedYAMLError):
        mark = error.problem_mark or error.context_mark
        problem = error.problem or error.context or "invalid YAML"
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        raise ScenarioError(source.file, "", f"YAML syntax error: {problem}{where}") from None
    raise ScenarioError(source.file, "", f"YAML error: {error}") from None


class _Converter:
    """Expands a composed node graph into plain values (aliases copied, merge keys applied).

    Its work is bounded by the composer's measures: at most ``MAX_VALUES``
    values, at most ``MAX_DEPTH`` levels of recursion.
    """

    def __init__(self, source: Source, loader: _LimitedComposer) -> None:
        self.source = source
        self.flat = loader.flat
        self.problems = loader.problems
        self.constructor = loader.constructor
        self.active: set[int] = set()  # containers being converted: an alias to one is recursive

    def convert(self, node: Node, path: KeyPath) -> Any:
        source = self.source
        source.lines.setdefault(path, node.start_mark.line + 1)
        if isinstance(node, ScalarNode):
            return self._scalar(node, path)
        if id(node) in self.active:
            raise source.error(path, "a YAML alias refers to itself (recursive structure)")
        self.active.add(id(node))
        if isinstance(node, SequenceNode):
            value: Any = [self.convert(item, path + (k,)) for k, item in enumerate(node.value)]
        elif isinstance(node, MappingNode):
            value = self._mapping(node, path)
        else:  # pragma: no cover - yaml.compose makes only these three
            raise source.error(path, f"unsupported YAML node {type(node).__name__}")
        self.active.discard(id(node))
        return value

    def _scalar(self, node: ScalarNode, path: KeyPath) -> Any:
        try:
            value = self.constructor.construct_object(node)  # cached per node: aliases share it
        except yaml.constructor.ConstructorError as error:
            raise self.source.error(path, f"cannot read this value: {error.problem}") from None
        if node.tag == _FLOAT and isinstance(value, float) and math.isinf(value) and not _INFINITY.fullmatch(node.value):
            raise self.source.error(
                path, f"the number {quote(node.value)} is too large: it overflows to infinity (write .inf if you mean it)"
            )
        return value

    def _mapping(self, node: MappingNode, path: KeyPath) -> dict[str, Any]:
        problem = self.problems.get(id(node))
        if problem is not None:
            culprit, detail = problem
            if culprit is None:
                raise self.source.error(path, detail)
            line = culprit.start_mark.line + 1
            if detail.startswith("duplicate key"):
                key = str(self.constructor.construct_object(culprit))
                raise ScenarioError(self.source.file, format_path(path + (key,)), detail, line)
            raise ScenarioError(self.source.file, format_path(path), detail, line)
        out: dict[str, Any] = {}
        for key, key_node, value_node in self.flat[id(node)]:
            self.source.lines[path + (key,)] = key_node.start_mark.line + 1
            out[key] = self.convert(value_node, path + (key,))
        return out

