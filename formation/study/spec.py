"""The study file: YAML read with line numbers, validated into :class:`StudySpec` (key paths in every error).

A study names a base scenario and what to vary in it, by dotted key path
(:mod:`.overrides`)::

    name: theorem3
    scenario: ../scenarios/paper.yaml     # relative to this file, or a shipped name ("paper")
    seed: 3                               # the one seed of every random draw (and of the tuner)
    keep: none                            # per-run folders: none | summary | all
    engine: auto                          # auto | fast | reference (formation-run's --engine)
    set:                                  # the same value for every point
      simulation.duration: 6
    vary:                                 # a grid: a list, {linspace: [a, b, n]} or {logspace: [a, b, n]}
      simulation.control_period: {logspace: [-3.602, -2.398, 7]}
      controller.propagation: [delayed, instant]
    combine: product                      # product (default) or zip
    random:                               # Monte Carlo: samples per grid point
      samples: 200
      keys:
        robots[1].initial.q: {uniform: [-1, 1]}    # low, high (numbers, or lists per entry)
        robots[2].initial.q: {normal: [0, 0.3]}    # mean, standard deviation
    metrics:                              # dotted paths into summary.json; '*' = the largest over edges
      - leader_error.final_window_max
      - formation_errors.*.final_window_max
    figures:
      - {x: simulation.control_period, y: leader_error.final_window_max, by: controller.propagation, loglog: true, fit: true}
      - {histogram: formation_errors.*.final_window_max}
    tune: ...                             # see formation.study.tune

Every error is a :class:`~.errors.StudyError` reading
``<study file>: <key path>: <what was expected> (line N)``. Keys of
``vary``/``random``/``set`` contain dots, so they are shown quoted in brackets:
``vary['simulation.control_period'][2]``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import model_validator

from ..errors import list_choices
from ..scenario.schema import format_schema
from ..scenario.source import parse_yaml, Source, read_document
from ..scenario.validate import validated
from ..scenario.values import (
    BOOLEAN,
    Model,
    Refusal,
    _at,
    choice,
    describe,
    integer,
    key,
    list_of,
    read_list,
    read_number,
    text,
    unknown,
    value,
)
from .errors import StudyError
from .overrides import KeyPathError, parse_key_path

KEEP = ("none", "summary", "all")
ENGINES = ("auto", "fast", "reference")
COMBINE = ("product", "zip")
DISTRIBUTIONS = ("uniform", "normal")
TOP_KEYS = (
    "name", "description", "scenario", "seed", "keep", "engine", "set", "vary", "combine",
    "random", "metrics", "figures", "tune",
)
SAMPLERS = ("tpe", "random", "nsga2")
#: what makes a trial feasible: it completed (did not diverge or fail), or it also converged
REQUIRE = ("completed", "converged")
#: Largest number of points a study may have (each is validated before anything runs).
MAX_POINTS = 100_000

#: What ``metrics:`` may name: the numeric and boolean leaves of ``summary.json``
#: (:func:`formation.runner.summarize`); ``formation_errors.<edge>`` also takes
#: ``*``, the largest over the edges. tests/test_study_spec.py checks this
#: shape against a real summary so that it cannot drift from summarize().
SUMMARY_SHAPE: dict[str, Any] = {
    "status": None,
    "stop_time": None,
    "samples": None,
    "wall_time": None,
    "converged": None,
    "leader_error": {"final_window_max": None, "final": None, "velocity_final_window_max": None},
    "formation_errors": {"<edge>": {"final_window_max": None, "final": None}},
    "lyapunov": {"initial": None, "final": None, "max_increase": None},
}
#: Columns every table has, whatever the metrics.
ALWAYS = ("status", "converged", "wall_time")


# -- the validated study -----------------------------------------------------------------


@dataclass(frozen=True)
class Axis:
    """One varied key of the grid.

    Attributes:
        key: the dotted key path as written (the table's column name).
        path: the parsed key path into the scenario document.
        values: the grid's values for it, in order.
        origin: the study key path of the entry (``("vary", key)``), for errors.
        items: the study key path of each value when written as a list (else ``origin``).
    """

    key: str
    path: tuple
    values: tuple
    origin: tuple
    items: tuple = ()


@dataclass(frozen=True)
class RandomKey:
    """One key drawn at random for each Monte Carlo sample: ``uniform(low, high)`` or ``normal(mean, std)``."""

    key: str
    path: tuple
    distribution: str
    a: Any  #: low or mean: a number or a tuple (one per entry)
    b: Any  #: high or standard deviation
    origin: tuple


@dataclass(frozen=True)
class FigureSpec:
    """One figure drawn from the table: ``y`` against ``x`` (one line per value of ``by``), or a histogram of ``histogram``."""

    x: str | None = None
    y: str | None = None
    by: str | None = None
    loglog: bool = False
    fit: bool = False
    histogram: str | None = None


@dataclass(frozen=True)
class TuneParam:
    """One searched key: ``suggest_float(low, high, log)``; with ``scale`` the value multiplies the base value."""

    key: str
    path: tuple
    low: float | None = None
    high: float | None = None
    log: bool = False
    scale: bool = False
    same_as: str | None = None  #: takes the value of another searched key (one shared K_ij, Theorem 2)
    origin: tuple = ()


@dataclass(frozen=True)
class TuneSpec:
    """The ``tune:`` section (see :mod:`.tune`)."""

    params: tuple[TuneParam, ...]
    minimize: tuple[str, ...]
    trials: int
    parallel: int | None
    sampler: str
    require: str = "completed"  #: what a feasible trial is: "completed" (did not diverge) or "converged"


@dataclass(frozen=True)
class StudySpec:
    """A validated study file. Points are made by :func:`formation.study.points.study_points`."""

    name: str
    file: Path | None
    scenario_file: Path
    document: dict  #: the study as read (plain values), for study.json
    seed: int
    keep: str
    engine: str
    fixed: tuple  #: ``((key, path, value), ...)`` from ``set:``
    axes: tuple[Axis, ...]
    combine: str
    samples: int  #: Monte Carlo samples per grid point; 0 = no random keys
    random: tuple[RandomKey, ...]
    metrics: tuple[str, ...]
    figures: tuple[FigureSpec, ...]
    tune: TuneSpec | None
    description: str = ""
    lines: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def varied(self) -> tuple[str, ...]:
        """The varied keys, in table order: grid keys, then random keys, then tuned keys."""
        keys = [a.key for a in self.axes] + [r.key for r in self.random]
        if self.tune is not None:
            keys += [p.key for p in self.tune.params]
        return tuple(keys)

    def error(self, path: tuple, detail: str) -> StudyError:
        """A :class:`StudyError` at study key path ``path``, with its line."""
        return _error(Source(str(self.file) if self.file else "<string>", self.lines), path, detail)


def study_path(path: Sequence) -> str:
    """A study key path for messages: keys with dots quoted, ``vary['simulation.control_period'][2]``."""
    text = ""
    for part in path:
        if isinstance(part, int):
            text += f"[{part}]"
        elif re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", part):
            text += f".{part}" if text else part
        else:
            text += f"[{part!r}]"
    return text


def _error(source: Source, path: tuple, detail: str) -> StudyError:
    return StudyError(source.file, study_path(path), detail, source.line(path))


# -- the study file, key by key ----------------------------------------------------------

_ANY = {}  # a value of the scenario: checked by the scenario's own validation, point by point
_VARY_SCHEMA = {"anyOf": [
    {"type": "array", "minItems": 1},
    {"type": "object", "properties": {"linspace": {"type": "array", "minItems": 3, "maxItems": 3}}, "required": ["linspace"], "additionalProperties": False},
    {"type": "object", "properties": {"logspace": {"type": "array", "minItems": 3, "maxItems": 3}}, "required": ["logspace"], "additionalProperties": False},
]}
_DRAW_SCHEMA = {"type": "object", "minProperties": 1, "maxProperties": 1, "properties": {
    "uniform": {"type": "array", "minItems": 2, "maxItems": 2}, "normal": {"type": "array", "minItems": 2, "maxItems": 2}},
    "additionalProperties": False}


def _by_key_path(item: Any, what: str, schema: dict) -> Any:
    """A mapping of dotted key paths into the scenario (``simulation.control_period``) to values checked by ``item``."""

    def check(raw: Any) -> tuple:
        if not isinstance(raw, dict):
            raise Refusal(f"expected {what} (key: value lines), got {describe(raw)}")
        out = []
        for written, entry in raw.items():
            try:
                path = parse_key_path(written)
            except KeyPathError as error:
                raise Refusal(str(error), (written,)) from None
            out.append((written, path, _at(written, lambda entry=entry: item(entry))))
        return tuple(out)

    return value(check, {"type": "object", "additionalProperties": schema}, what)


def _spacing(raw: Any, kind: str) -> tuple[float, ...]:
    """``linspace: [a, b, n]`` (n values from a to b) or ``logspace: [a, b, n]`` (10**a to 10**b), sized first."""
    if not isinstance(raw, list) or len(raw) != 3:
        raise Refusal(f"expected [start, stop, count], got {describe(raw)}")
    start, stop = (_at(k, lambda x=raw[k]: read_number(x)) for k in (0, 1))
    count = _at(2, lambda: _count(raw[2], "a positive integer count", "values"))
    if kind == "logspace":
        for k, exponent in enumerate((start, stop)):
            if not abs(exponent) < 308:
                raise Refusal(f"10**{exponent:g} is not a finite number; expected an exponent within ±308", (k,))
    return tuple(float(v) for v in (np.linspace if kind == "linspace" else np.logspace)(start, stop, count))


def _count(raw: Any, what: str, things: str) -> int:
    """A positive count of at most :data:`MAX_POINTS` (checked before anything that many is made)."""
    if isinstance(raw, bool) or not isinstance(raw, int) or raw < 1:
        raise Refusal(f"expected {what}, got {describe(raw)}")
    if raw > MAX_POINTS:
        raise Refusal(f"expected at most {MAX_POINTS} {things} (a study has at most {MAX_POINTS} points), got {raw}")
    return raw


def _grid(raw: Any) -> tuple[tuple, bool]:
    """One ``vary:`` entry: its values, and whether they were written as a list (each with its own key path)."""
    expected = "expected a list of values, {linspace: [a, b, n]} or {logspace: [a, b, n]}"
    if isinstance(raw, list):
        if not raw:
            raise Refusal("expected at least one value, got an empty list")
        return tuple(raw), True
    if isinstance(raw, dict) and len(raw) == 1 and next(iter(raw)) in ("linspace", "logspace"):
        kind = next(iter(raw))
        return _at(kind, lambda: _spacing(raw[kind], kind)), False
    if isinstance(raw, dict):
        raise Refusal(unknown(next(iter(raw)), ("linspace", "logspace"), "spacing") if raw else f"{expected}, got an empty mapping")
    raise Refusal(f"{expected}, got {describe(raw)}")


def _numbers(raw: Any) -> float | tuple[float, ...]:
    if isinstance(raw, list):
        if not raw:
            raise Refusal("expected a number or a non-empty list of numbers, got an empty list")
        return tuple(_at(k, lambda x=x: read_number(x)) for k, x in enumerate(raw))
    return read_number(raw)


def _draw(raw: Any) -> tuple[str, Any, Any]:
    """One ``random.keys`` entry: ``{uniform: [low, high]}`` or ``{normal: [mean, std]}``, numbers or lists per entry."""
    if not isinstance(raw, dict) or len(raw) != 1:
        raise Refusal(f"expected {{uniform: [low, high]}} or {{normal: [mean, std]}}, got {describe(raw)}")
    kind = next(iter(raw))
    if kind not in DISTRIBUTIONS:
        raise Refusal(unknown(kind, DISTRIBUTIONS, "distribution"), (kind,))
    return (kind, *_at(kind, lambda: _pair(raw[kind], kind)))


def _pair(pair: Any, kind: str) -> tuple[Any, Any]:
    if not isinstance(pair, list) or len(pair) != 2:
        what = "[low, high]" if kind == "uniform" else "[mean, standard deviation]"
        raise Refusal(f"expected {what} (numbers, or lists of one number per entry), got {describe(pair)}")
    a, b = (_at(k, lambda p=p: _numbers(p)) for k, p in enumerate(pair))
    if isinstance(a, tuple) and isinstance(b, tuple) and len(a) != len(b):
        raise Refusal(f"expected two lists of the same length, got {len(a)} and {len(b)}")
    lows, highs = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    for lo, hi in zip(np.atleast_1d(lows).tolist(), np.atleast_1d(highs).tolist()):  # Python floats: no overflow warning
        if kind == "uniform" and not lo < hi:
            raise Refusal(f"expected low < high, got low {lo:g} and high {hi:g}")
        if kind == "uniform" and not math.isfinite(hi - lo):
            raise Refusal(f"expected high - low to be a finite number (a draw is low + (high - low)·u), got low {lo:g} and high {hi:g}")
        if kind == "normal" and not hi > 0:
            raise Refusal(f"expected a positive standard deviation, got {hi:g}", (1,))
    return a, b


def _name(raw: Any) -> str:
    if not isinstance(raw, str) or not re.fullmatch(r"[A-Za-z0-9_.\-]+", raw):
        raise Refusal(f"expected a name of letters, digits, '_', '.', '-', got {raw!r}")
    return raw


def _minimize(raw: Any) -> tuple[tuple[str, tuple], ...]:
    """A metric or a list of them: ``((metric, its key path below tune.minimize), ...)``."""
    if isinstance(raw, str):
        return ((raw, ()),)
    items = read_list(raw, "a metric or a list of metrics (dotted paths into summary.json)")
    if not items:
        raise Refusal("expected at least one metric to minimise")
    return tuple((item, (k,)) for k, item in enumerate(items))


class Random(Model):
    where: ClassVar[str] = "random"
    what: ClassVar[str] = "a mapping"
    documented: ClassVar[bool] = False

    samples: value(lambda raw: _count(raw, "a positive integer (samples per grid point)", "samples"), {"type": "integer", "minimum": 1, "maximum": 100_000}) = key(
        "Monte Carlo samples per grid point", missing="a positive integer (samples per grid point)")
    keys: _by_key_path(_draw, "a mapping of key path: {uniform: [low, high]} or {normal: [mean, std]}", _DRAW_SCHEMA) = key(
        "`key path: {uniform: [low, high]}` or `{normal: [mean, std]}`; numbers apply to every entry of the base's list at "
        "that path, lists give one bound per entry", missing="a mapping of key path: distribution")

    @model_validator(mode="after")
    def _some(self) -> "Random":
        if not self.keys:
            raise Refusal("expected at least one key to draw", ("keys",))
        return self


class Param(Model):
    where: ClassVar[str] = "tune.params"
    what: ClassVar[str] = "a mapping"

    low: value(read_number, {"type": "number"}) = key("the search's low bound", default=None)
    high: value(read_number, {"type": "number"}) = key("its high bound", default=None)
    log: BOOLEAN = key("search on a log scale (needs low > 0)", default=False)
    scale: BOOLEAN = key("the value multiplies the base scenario's value at that path", default=False)
    same_as: text() = key("take the value of another searched key (one shared K_ij, Theorem 2)", default=None)

    @model_validator(mode="after")
    def _bounds(self) -> "Param":
        if self.same_as is not None:
            if len(self.model_fields_set) != 1:
                raise Refusal("same_as takes no other key")
            return self
        for bound in ("low", "high"):
            if getattr(self, bound) is None:
                raise Refusal("required key missing; expected a number", (bound,))
        if not self.low < self.high:
            raise Refusal(f"expected low < high, got low {self.low:g} and high {self.high:g}")
        if self.log and self.low <= 0:
            raise Refusal(f"log: true needs low > 0, got {self.low:g}", ("low",))
        return self


class Tune(Model):
    where: ClassVar[str] = "tune"
    what: ClassVar[str] = "a mapping"

    params: _by_key_path(Param.model_validate, "a mapping of key path: {low: L, high: H}", {"type": "object"}) = key(
        "`key path: {low: L, high: H}` (`log: true`, `scale: true`: a factor on the base's value) or `{same_as: KEY}`",
        missing="a mapping of key path: {low: L, high: H}")
    minimize: value(_minimize, {"anyOf": [{"type": "string"}, {"type": "array", "items": {"type": "string"}, "minItems": 1}]}) = key(
        "a metric, or a list of them (multi-objective: a Pareto front)", missing="a metric or a list of metrics")
    trials: value(lambda raw: _count(raw, "a positive integer", "trials"), {"type": "integer", "minimum": 1, "maximum": 100_000}) = key(
        "trials in all; a rerun into the same folder continues up to this", missing="a positive integer")
    parallel: integer("a positive integer (trials evaluated at once)", 1) = key(
        "trials in flight", default=None, default_doc="the cluster's worker threads")
    sampler: choice(SAMPLERS, "value") = key("Optuna's sampler: `tpe`, `nsga2` or `random`, seeded with the study's seed", default="tpe")
    require: choice(REQUIRE, "value") = key("what a feasible trial is: it `completed`, or also `converged`", default="completed")

    @model_validator(mode="after")
    def _some(self) -> "Tune":
        if not self.params:
            raise Refusal("expected at least one key to search", ("params",))
        return self


class Figure(Model):
    where: ClassVar[str] = "figures[k]"
    what: ClassVar[str] = "a mapping"

    x: text() = key("a varied key", default=None)
    y: text() = key("a metric, drawn against x", default=None)
    by: text() = key("a varied key: one line per value", default=None)
    loglog: BOOLEAN = key("log-log axes", default=False)
    fit: BOOLEAN = key("the log-log least-squares slope in the legend and in study.json", default=False)
    histogram: text() = key("a metric: its histogram (no other key)", default=None)


class StudyFile(Model):
    where: ClassVar[str] = "study"
    what: ClassVar[str] = "a mapping of study keys"

    name: value(_name, {"type": "string", "pattern": r"^[A-Za-z0-9_.\-]+$"}) = key("the study's name", default=None, default_doc="the file's stem")
    description: text() = key("a line about the study", default="")
    scenario: text("the base scenario's file (relative to the study file) or a shipped name") = key(
        "the base scenario: a file relative to the study file, or a shipped name (`paper`)",
        missing="the base scenario's file (relative to the study file) or a shipped name")
    seed: integer("a non-negative integer", 0) = key("the one seed of every random draw and of the tuner (integer ≥ 0)", default=0)
    keep: choice(KEEP, "value") = key(
        "per-run folders under `runs/<key>/`: `none`, `summary` (its `summary.json`) or `all` (formation-run's whole folder)", default="none")
    engine: choice(ENGINES, "value") = key("`auto` (the compiled fast path when the formation qualifies), `fast` or `reference`", default="auto")
    set: _by_key_path(lambda raw: raw, "a mapping of key path: value", _ANY) = key(
        "`key path: value` applied to every point (a shorter duration, `outputs.figures: false`)", default={}, default_doc="none")
    vary: _by_key_path(_grid, "a mapping of key path: values", _VARY_SCHEMA) = key(
        "the grid: `key path: [v1, v2, ...]`, `{linspace: [a, b, n]}` or `{logspace: [a, b, n]}` (10^a to 10^b)", default={}, default_doc="none")
    combine: choice(COMBINE, "value") = key("`product` (every combination, row-major in the order written) or `zip` (the i-th values together)", default="product")
    random: Random = key("Monte Carlo: `samples` per grid point, `keys` drawn for each", default=None, default_doc="none")
    metrics: value(lambda raw: tuple(read_list(raw, "a list of dotted paths into summary.json")), {"type": "array", "items": {"type": "string"}}) = key(
        "dotted paths into `summary.json` (`leader_error.final_window_max`, `formation_errors.1-2.final`; `*` is the largest "
        "over the edges); `status`, `converged`, `wall_time` are always there", default=[], default_doc="none")
    figures: list_of(Figure, "a list of figures ({x: KEY, y: METRIC, ...} or {histogram: METRIC})") = key(
        "`{x: KEY, y: METRIC, by: KEY, loglog: true, fit: true}` or `{histogram: METRIC}`", default=[], default_doc="none")
    tune: Tune = key("an Optuna search instead of a grid (below)", default=None, default_doc="none")


# -- reading -----------------------------------------------------------------------------


def load_study(path: str | Path) -> StudySpec:
    """Read and validate a study file (``scenario:`` relative to its folder).

    Raises:
        StudyError: the file cannot be read, is not valid YAML, or a key is
            unknown, missing or of the wrong type; the base scenario's own
            errors are reported as :class:`~formation.scenario.ScenarioError`.
    """
    path = Path(path)
    return parse_study(read_document(path, "study file"), path)


def parse_study(text: str, file: str | Path | None = None) -> StudySpec:
    """Validate study YAML ``text``; a relative ``scenario:`` is relative to ``file``'s folder."""
    file_path = Path(file) if file is not None else None
    source = Source(str(file_path) if file_path is not None else "<string>")
    try:
        document = parse_yaml(text, source)
    except StudyError:
        raise
    except Exception as error:  # the scenario loader's ScenarioError, worded for a study
        if hasattr(error, "detail"):
            raise StudyError(source.file, error.path, error.detail.replace("scenario keys", "study keys"), error.line) from None
        raise

    def refuse(path: tuple, detail: str) -> StudyError:
        return _error(source, path, detail)

    top = validated(StudyFile, document, refuse)
    base_dir = file_path.resolve().parent if file_path is not None else Path.cwd()
    name = top.name
    if name is None:
        name = re.sub(r"[^A-Za-z0-9_.]+", "_", file_path.stem if file_path is not None else "study") or "study"
    axes = tuple(
        Axis(written, path, values, ("vary", written), tuple(("vary", written, k) for k in range(len(values))) if listed else ())
        for written, path, (values, listed) in top.vary
    )
    if top.combine == "zip":
        for axis in axes[1:]:
            if len(axis.values) != len(axes[0].values):
                raise refuse(axis.origin, f"combine: zip needs as many values for every key; {axes[0].key!r} has {len(axes[0].values)}, this one {len(axis.values)}")
    random = tuple(RandomKey(w, path, kind, a, b, ("random", "keys", w)) for w, path, (kind, a, b) in (top.random.keys if top.random else ()))
    tune = _tune(refuse, top.tune) if top.tune is not None else None
    if tune is not None:
        for written in ("vary", "random"):
            if written in document:
                raise refuse((written,), "a study with tune: searches its keys itself; expected no vary: or random: beside it")
    used: dict[str, tuple] = {}
    origins = [(k, ("set", k)) for k, _, _ in top.set] + [(a.key, a.origin) for a in axes] + [(r.key, r.origin) for r in random]
    for written, origin in origins + [(p.key, p.origin) for p in (tune.params if tune else ())]:
        if written in used:
            raise refuse(origin, f"{written!r} is already set at {study_path(used[written])}; expected each key once")
        used[written] = origin
    spec = StudySpec(
        name=name,
        file=file_path,
        scenario_file=_scenario_file(refuse, top.scenario, base_dir),
        document=document,
        seed=top.seed,
        keep=top.keep,
        engine=top.engine,
        fixed=top.set,
        axes=axes,
        combine=top.combine,
        samples=top.random.samples if top.random else 0,
        random=random,
        metrics=_metrics(refuse, top.metrics, tune),
        figures=(),
        tune=tune,
        description=top.description,
        lines=dict(source.lines),
    )
    count = spec_point_count(spec)
    if count > MAX_POINTS:
        raise refuse(("vary",) if axes else ("random", "samples"), f"the study has {count} points; expected at most {MAX_POINTS}")
    return replace(spec, figures=_figures(refuse, top.figures, spec))


def spec_point_count(spec: StudySpec) -> int:
    """How many points the grid and the Monte Carlo make (tuning: its trials), counted without making them."""
    if spec.tune is not None:
        return spec.tune.trials
    grid = 1
    if spec.axes:
        grid = len(spec.axes[0].values) if spec.combine == "zip" else math.prod(len(a.values) for a in spec.axes)
    return grid * max(spec.samples, 1)


def _scenario_file(refuse, written: str, base_dir: Path) -> Path:
    if not written:
        raise refuse(("scenario",), f"expected the base scenario's file (relative to the study file) or a shipped name, got {describe(written)}")
    candidate = Path(os.path.normpath(Path(written) if Path(written).is_absolute() else base_dir / written))
    if candidate.exists() and not candidate.is_dir():  # a file, or a pipe or device: read as docs/scenarios.md says
        return candidate
    from ..shipped import shipped_scenarios

    shipped = shipped_scenarios()
    stem = written[:-5] if written.endswith(".yaml") else written
    if "/" not in written and stem in shipped:
        return shipped[stem]
    what = "a folder, not a scenario file" if candidate.is_dir() else "no scenario file"
    raise refuse(
        ("scenario",),
        f"{what} {str(candidate)!r}; expected a file relative to the study file or a shipped name (valid: {list_choices(shipped)})",
    )


def _metrics(refuse, items: tuple, tune: TuneSpec | None) -> tuple[str, ...]:
    metrics: list[str] = []
    for k, item in enumerate(items):
        _metric(refuse, item, ("metrics", k))
        if item not in metrics and item not in ALWAYS:
            metrics.append(item)
    for metric in tune.minimize if tune is not None else ():
        if metric not in metrics and metric not in ALWAYS:
            metrics.append(metric)
    return tuple(metrics)


def _metric(refuse, written: Any, path: tuple, *, numeric_only: bool = False) -> None:
    """A dotted path to a leaf of :data:`SUMMARY_SHAPE` (edge names are checked once the scenario is read)."""
    if not isinstance(written, str) or not written:
        raise refuse(path, f"expected a dotted path into summary.json such as 'leader_error.final_window_max', got {describe(written)}")
    shape: Any = SUMMARY_SHAPE
    parts = written.split(".")
    for depth, part in enumerate(parts):
        if not isinstance(shape, dict):
            raise refuse(path, f"{'.'.join(parts[:depth])!r} is a value, not a section; got {written!r}")
        if "<edge>" in shape:
            shape = shape["<edge>"]
            continue
        if part not in shape:
            prefix = ".".join(parts[:depth])
            raise refuse(path, unknown(written, [f"{prefix}.{k}" if prefix else k for k in shape], "metric"))
        shape = shape[part]
    if isinstance(shape, dict):
        raise refuse(path, f"{written!r} is a section of summary.json; expected one of its values ({list_choices(f'{written}.{k}' for k in shape)})")
    if numeric_only and parts[0] in ("status",):
        raise refuse(path, f"expected a numeric metric to minimise, got {written!r}")


def _figures(refuse, items: list, spec: StudySpec) -> tuple[FigureSpec, ...]:
    columns = set(spec.varied)
    numeric = set(spec.metrics) | {"wall_time"}
    out = []
    for k, figure in enumerate(items):
        path = ("figures", k)
        if figure.histogram is not None:
            for other in ("x", "y", "by", "fit", "loglog"):
                if other in figure.model_fields_set:
                    raise refuse(path + (other,), "a histogram takes only histogram: METRIC")
            if figure.histogram not in numeric:
                raise refuse(path + ("histogram",), unknown(figure.histogram, sorted(numeric), "metric"))
            out.append(FigureSpec(histogram=figure.histogram))
            continue
        for required in ("x", "y"):
            if getattr(figure, required) is None:
                raise refuse(path + (required,), "required key missing; expected a varied key (x) and a metric (y), or histogram: METRIC")
        if figure.x not in columns:
            raise refuse(path + ("x",), unknown(figure.x, sorted(columns) or ["(no key is varied)"], "varied key"))
        if figure.y not in numeric:
            raise refuse(path + ("y",), unknown(figure.y, sorted(numeric), "metric"))
        if figure.by is not None and figure.by not in columns:
            raise refuse(path + ("by",), unknown(figure.by, sorted(columns), "varied key"))
        out.append(FigureSpec(x=figure.x, y=figure.y, by=figure.by, loglog=figure.loglog, fit=figure.fit))
    return tuple(out)


def _tune(refuse, tune: Tune) -> TuneSpec:
    for metric, at in tune.minimize:
        _metric(refuse, metric, ("tune", "minimize", *at), numeric_only=True)
    params = tuple(
        TuneParam(written, path, p.low, p.high, p.log, p.scale, p.same_as, ("tune", "params", written))
        for written, path, p in tune.params
    )
    searched = [p.key for p in params if p.same_as is None]
    for param in params:
        if param.same_as is not None and param.same_as not in searched:
            raise refuse(param.origin + ("same_as",), unknown(param.same_as, searched, "searched key"))
    return TuneSpec(params, tuple(m for m, _ in tune.minimize), tune.trials, tune.parallel, tune.sampler, tune.require)


def documented() -> tuple:
    """The study format's tables in ``docs/studies.md``: the top level and ``tune``."""
    from ..scenario.keys import section

    return (section(StudyFile), section(Tune))


def study_schema() -> dict:
    """The JSON Schema (draft 2020-12) of a study file (``formation-study --schema``)."""
    return format_schema(
        StudyFile,
        "formation study",
        "A formation-study file (docs/studies.md): a base scenario and what to vary in it, by dotted key path. The "
        "values are checked point by point by the scenario's own validation.",
    )
