"""YAML read node by node, so that every value keeps its line number."""

from __future__ import annotations

from typing import Any

import yaml

from .errors import KeyPath, ScenarioError, format_path

# -- YAML with line numbers ----------------------------------------------------------------


class _Source:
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


_CONSTRUCTOR = yaml.constructor.SafeConstructor()


def _compose(text: str, source: _Source) -> Any:
    """YAML text → plain Python values, recording each value's line in ``source.lines``."""
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        problem = error.problem or error.context or "invalid YAML"
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        raise ScenarioError(source.file, "", f"YAML syntax error: {problem}{where}") from None
    except yaml.YAMLError as error:
        raise ScenarioError(source.file, "", f"YAML error: {error}") from None
    if node is None:
        raise ScenarioError(source.file, "", "the file is empty; expected a mapping of scenario keys")
    return _convert(node, (), source, set())


def _forget_lines(source: _Source, path: KeyPath) -> None:
    """Drop the recorded lines below ``path`` (a merged value being overridden)."""
    for known in [p for p in source.lines if len(p) > len(path) and p[: len(path)] == path]:
        del source.lines[known]


def _convert(node: yaml.Node, path: KeyPath, source: _Source, active: set[int]) -> Any:
    source.lines.setdefault(path, node.start_mark.line + 1)
    if id(node) in active:
        raise source.error(path, "a YAML alias refers to itself (recursive structure)")
    if isinstance(node, yaml.ScalarNode):
        try:
            return _CONSTRUCTOR.construct_object(node, deep=True)
        except yaml.constructor.ConstructorError as error:
            raise source.error(path, f"cannot read this value: {error.problem}") from None
    active = active | {id(node)}
    if isinstance(node, yaml.SequenceNode):
        return [_convert(item, path + (k,), source, active) for k, item in enumerate(node.value)]
    if isinstance(node, yaml.MappingNode):
        # YAML merge keys (<<: *anchor): PyYAML's flatten_mapping puts the merged
        # entries first and the mapping's own after them; own keys override merged
        # ones, and only own keys can be duplicates. The count of own keys is kept on
        # the node because an aliased node is visited (and flattened) more than once.
        own = getattr(node, "_formation_own_keys", None)
        if own is None:
            own = sum(1 for key_node, _ in node.value if key_node.tag != "tag:yaml.org,2002:merge")
            try:
                _CONSTRUCTOR.flatten_mapping(node)
            except yaml.constructor.ConstructorError as error:
                raise source.error(path, f"cannot merge keys: {error.problem}") from None
            node._formation_own_keys = own  # type: ignore[attr-defined]
        first_own = len(node.value) - own
        out: dict[str, Any] = {}
        first_line: dict[str, int] = {}
        for index, (key_node, value_node) in enumerate(node.value):
            if not isinstance(key_node, yaml.ScalarNode):
                raise source.error(path, f"keys must be plain names (line {key_node.start_mark.line + 1})")
            key = str(_CONSTRUCTOR.construct_object(key_node))
            line = key_node.start_mark.line + 1
            if key in out and (index < first_own or first_line[key] < 0):
                out.pop(key)  # a merged key: later merged entries and own keys override it
            if key in out:
                raise ScenarioError(
                    source.file,
                    format_path(path + (key,)),
                    f"duplicate key {key!r} (first at line {first_line[key]}); write it once",
                    line,
                )
            first_line[key] = line if index >= first_own else -1  # -1: merged, may be overridden
            source.lines[path + (key,)] = line
            _forget_lines(source, path + (key,))
            out[key] = _convert(value_node, path + (key,), source, active)
        return out
    raise source.error(path, f"unsupported YAML node {type(node).__name__}")  # pragma: no cover


