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

import difflib
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import list_choices
from ..scenario.source import _compose, _Source, read_document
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
        return _error(_Source(str(self.file) if self.file else "<string>", self.lines), path, detail)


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


def _error(source: _Source, path: tuple, detail: str) -> StudyError:
    return StudyError(source.file, study_path(path), detail, source.line(path))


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
    source = _Source(str(file_path) if file_path is not None else "<string>")
    try:
        document = _compose(text, source)
    except StudyError:
        raise
    except Exception as error:  # the scenario loader's ScenarioError, worded for a study
        if hasattr(error, "detail"):
            raise StudyError(source.file, error.path, error.detail.replace("scenario keys", "study keys"), error.line) from None
        raise
    check = _StudyChecker(source)
    top = check.mapping(document, (), TOP_KEYS, required=("scenario",))
    base_dir = file_path.resolve().parent if file_path is not None else Path.cwd()

    name = top.get("name")
    if name is None:
        stem = file_path.stem if file_path is not None else "study"
        name = re.sub(r"[^A-Za-z0-9_.]+", "_", stem) or "study"
    elif not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.\-]+", name):
        raise check.error(("name",), f"expected a name of letters, digits, '_', '.', '-', got {name!r}")
    description = top.get("description", "")
    if not isinstance(description, str):
        raise check.error(("description",), f"expected a string, got {_describe(description)}")
    scenario_file = _scenario_file(check, top["scenario"], base_dir)
    seed = top.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise check.error(("seed",), f"expected a non-negative integer, got {_describe(seed)}")
    keep = check.choice(top.get("keep", "none"), ("keep",), KEEP)
    engine = check.choice(top.get("engine", "auto"), ("engine",), ENGINES)
    combine = check.choice(top.get("combine", "product"), ("combine",), COMBINE)

    fixed = tuple(
        (key, check.key_path(key, ("set", key)), value)
        for key, value in check.mapping(top.get("set", {}), ("set",), None, what="a mapping of key path: value").items()
    )
    axes = _axes(check, top.get("vary", {}), combine)
    samples, random = _random(check, top.get("random"))
    tune = _tune(check, top.get("tune")) if "tune" in top else None
    if tune is not None:
        for section in ("vary", "random"):
            if section in top:
                raise check.error((section,), "a study with tune: searches its keys itself; expected no vary: or random: beside it")
    used: dict[str, tuple] = {}
    for key, origin in [(k, ("set", k)) for k, _, _ in fixed] + [(a.key, a.origin) for a in axes] + [
        (r.key, r.origin) for r in random
    ] + ([(p.key, p.origin) for p in tune.params] if tune else []):
        if key in used:
            raise check.error(origin, f"{key!r} is already set at {study_path(used[key])}; expected each key once")
        used[key] = origin

    metrics = _metrics(check, top.get("metrics", []), tune)
    spec = StudySpec(
        name=name,
        file=file_path,
        scenario_file=scenario_file,
        document=document,
        seed=seed,
        keep=keep,
        engine=engine,
        fixed=fixed,
        axes=axes,
        combine=combine,
        samples=samples,
        random=random,
        metrics=metrics,
        figures=(),
        tune=tune,
        description=description,
        lines=dict(source.lines),
    )
    figures = _figures(check, top.get("figures", []), spec)
    count = spec_point_count(spec)
    if count > MAX_POINTS:
        raise check.error(("vary",) if axes else ("random", "samples"), f"the study has {count} points; expected at most {MAX_POINTS}")
    from dataclasses import replace

    return replace(spec, figures=figures)


def spec_point_count(spec: StudySpec) -> int:
    """How many points the grid and the Monte Carlo make (tuning: its trials)."""
    if spec.tune is not None:
        return spec.tune.trials
    grid = 1
    if spec.axes:
        grid = len(spec.axes[0].values) if spec.combine == "zip" else math.prod(len(a.values) for a in spec.axes)
    return grid * max(spec.samples, 1)


def _scenario_file(check: "_StudyChecker", value: Any, base_dir: Path) -> Path:
    if not isinstance(value, str) or not value:
        raise check.error(("scenario",), f"expected the base scenario's file (relative to the study file) or a shipped name, got {_describe(value)}")
    candidate = Path(os.path.normpath(Path(value) if Path(value).is_absolute() else base_dir / value))
    if candidate.is_file():
        return candidate
    from ..shipped import shipped_scenarios

    shipped = shipped_scenarios()
    stem = value[:-5] if value.endswith(".yaml") else value
    if "/" not in value and stem in shipped:
        return shipped[stem]
    raise check.error(
        ("scenario",),
        f"no scenario file {str(candidate)!r}; expected a file relative to the study file or a shipped name "
        f"(valid: {list_choices(shipped)})",
    )


def _axes(check: "_StudyChecker", value: Any, combine: str) -> tuple[Axis, ...]:
    entries = check.mapping(value, ("vary",), None, what="a mapping of key path: values")
    axes = []
    for key, spec in entries.items():
        origin = ("vary", key)
        path = check.key_path(key, origin)
        items: tuple = ()
        if isinstance(spec, list):
            if not spec:
                raise check.error(origin, "expected at least one value, got an empty list")
            values = tuple(spec)
            items = tuple(origin + (k,) for k in range(len(spec)))
        elif isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in ("linspace", "logspace"):
            kind = next(iter(spec))
            values = check.spacing(spec[kind], origin + (kind,), kind)
        elif isinstance(spec, dict):
            raise check.error(origin, _unknown_word(next(iter(spec), ""), ("linspace", "logspace"), "spacing") if spec else
                              "expected a list of values, {linspace: [a, b, n]} or {logspace: [a, b, n]}, got an empty mapping")
        else:
            raise check.error(origin, f"expected a list of values, {{linspace: [a, b, n]}} or {{logspace: [a, b, n]}}, got {_describe(spec)}")
        axes.append(Axis(key, path, values, origin, items))
    if combine == "zip" and axes:
        first = axes[0]
        for axis in axes[1:]:
            if len(axis.values) != len(first.values):
                raise check.error(
                    axis.origin,
                    f"combine: zip needs as many values for every key; {first.key!r} has {len(first.values)}, this one {len(axis.values)}",
                )
    return tuple(axes)


def _random(check: "_StudyChecker", value: Any) -> tuple[int, tuple[RandomKey, ...]]:
    if value is None:
        return 0, ()
    entry = check.mapping(value, ("random",), ("samples", "keys"), required=("samples", "keys"))
    samples = entry["samples"]
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise check.error(("random", "samples"), f"expected a positive integer (samples per grid point), got {_describe(samples)}")
    keys = check.mapping(entry["keys"], ("random", "keys"), None, what="a mapping of key path: {uniform: [low, high]} or {normal: [mean, std]}")
    if not keys:
        raise check.error(("random", "keys"), "expected at least one key to draw")
    out = []
    for key, spec in keys.items():
        origin = ("random", "keys", key)
        path = check.key_path(key, origin)
        if not isinstance(spec, dict) or len(spec) != 1:
            raise check.error(origin, f"expected {{uniform: [low, high]}} or {{normal: [mean, std]}}, got {_describe(spec)}")
        kind = next(iter(spec))
        if kind not in DISTRIBUTIONS:
            raise check.error(origin + (kind,), _unknown_word(kind, DISTRIBUTIONS, "distribution"))
        pair = spec[kind]
        where = origin + (kind,)
        if not isinstance(pair, list) or len(pair) != 2:
            what = "[low, high]" if kind == "uniform" else "[mean, standard deviation]"
            raise check.error(where, f"expected {what} (numbers, or lists of one number per entry), got {_describe(pair)}")
        a, b = (check.numbers(p, where + (k,)) for k, p in enumerate(pair))
        if isinstance(a, tuple) and isinstance(b, tuple) and len(a) != len(b):
            raise check.error(where, f"expected two lists of the same length, got {len(a)} and {len(b)}")
        lows, highs = (a if isinstance(a, tuple) else (a,)), (b if isinstance(b, tuple) else (b,))
        for lo, hi in zip(lows * (len(highs) if len(lows) == 1 else 1), highs * (len(lows) if len(highs) == 1 else 1)):
            if kind == "uniform" and not lo < hi:
                raise check.error(where, f"expected low < high, got low {lo:g} and high {hi:g}")
            if kind == "normal" and not hi > 0:
                raise check.error(where + (1,), f"expected a positive standard deviation, got {hi:g}")
        out.append(RandomKey(key, path, kind, a, b, origin))
    return samples, tuple(out)


def _metrics(check: "_StudyChecker", value: Any, tune: TuneSpec | None) -> tuple[str, ...]:
    items = check.sequence(value, ("metrics",), "a list of dotted paths into summary.json")
    metrics: list[str] = []
    for k, item in enumerate(items):
        check.metric(item, ("metrics", k))
        if item in metrics or item in ALWAYS:
            continue
        metrics.append(item)
    for name in tune.minimize if tune is not None else ():
        if name not in metrics and name not in ALWAYS:
            metrics.append(name)
    return tuple(metrics)


def _figures(check: "_StudyChecker", value: Any, spec: StudySpec) -> tuple[FigureSpec, ...]:
    items = check.sequence(value, ("figures",), "a list of figures ({x: KEY, y: METRIC, ...} or {histogram: METRIC})")
    columns = set(spec.varied)
    numeric = set(spec.metrics) | {"wall_time"}
    out = []
    for k, item in enumerate(items):
        path = ("figures", k)
        entry = check.mapping(item, path, ("x", "y", "by", "loglog", "fit", "histogram"))
        if "histogram" in entry:
            for other in ("x", "y", "by", "fit", "loglog"):
                if other in entry:
                    raise check.error(path + (other,), "a histogram takes only histogram: METRIC")
            if entry["histogram"] not in numeric:
                raise check.error(path + ("histogram",), _unknown_word(str(entry["histogram"]), sorted(numeric), "metric"))
            out.append(FigureSpec(histogram=entry["histogram"]))
            continue
        for required in ("x", "y"):
            if required not in entry:
                raise check.error(path + (required,), "required key missing; expected a varied key (x) and a metric (y), or histogram: METRIC")
        if entry["x"] not in columns:
            raise check.error(path + ("x",), _unknown_word(str(entry["x"]), sorted(columns) or ["(no key is varied)"], "varied key"))
        if entry["y"] not in numeric:
            raise check.error(path + ("y",), _unknown_word(str(entry["y"]), sorted(numeric), "metric"))
        if "by" in entry and entry["by"] not in columns:
            raise check.error(path + ("by",), _unknown_word(str(entry["by"]), sorted(columns), "varied key"))
        flags = {}
        for flag in ("loglog", "fit"):
            flags[flag] = entry.get(flag, False)
            if not isinstance(flags[flag], bool):
                raise check.error(path + (flag,), f"expected true or false, got {_describe(flags[flag])}")
        out.append(FigureSpec(x=entry["x"], y=entry["y"], by=entry.get("by"), **flags))
    return tuple(out)


SAMPLERS = ("tpe", "random", "nsga2")
#: what makes a trial feasible: it completed (did not diverge or fail), or it also converged
REQUIRE = ("completed", "converged")


def _tune(check: "_StudyChecker", value: Any) -> TuneSpec:
    path = ("tune",)
    entry = check.mapping(value, path, ("params", "minimize", "trials", "parallel", "sampler", "require"), required=("params", "minimize", "trials"))
    require = check.choice(entry.get("require", "completed"), path + ("require",), REQUIRE)
    trials = entry["trials"]
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise check.error(path + ("trials",), f"expected a positive integer, got {_describe(trials)}")
    parallel = entry.get("parallel")
    if parallel is not None and (isinstance(parallel, bool) or not isinstance(parallel, int) or parallel < 1):
        raise check.error(path + ("parallel",), f"expected a positive integer (trials evaluated at once), got {_describe(parallel)}")
    sampler = check.choice(entry.get("sampler", "tpe"), path + ("sampler",), SAMPLERS)
    minimize = entry["minimize"]
    minimize = [minimize] if isinstance(minimize, str) else minimize
    items = check.sequence(minimize, path + ("minimize",), "a metric or a list of metrics (dotted paths into summary.json)")
    if not items:
        raise check.error(path + ("minimize",), "expected at least one metric to minimise")
    for k, item in enumerate(items):
        check.metric(item, path + ("minimize", k) if isinstance(entry["minimize"], list) else path + ("minimize",), numeric_only=True)
    params_entry = check.mapping(entry["params"], path + ("params",), None, what="a mapping of key path: {low: L, high: H}")
    if not params_entry:
        raise check.error(path + ("params",), "expected at least one key to search")
    params = []
    for key, spec in params_entry.items():
        origin = path + ("params", key)
        key_path = check.key_path(key, origin)
        entry_p = check.mapping(spec, origin, ("low", "high", "log", "scale", "same_as"))
        if "same_as" in entry_p:
            if len(entry_p) != 1:
                raise check.error(origin, "same_as takes no other key")
            params.append(TuneParam(key, key_path, same_as=entry_p["same_as"], origin=origin))
            continue
        for bound in ("low", "high"):
            if bound not in entry_p:
                raise check.error(origin + (bound,), "required key missing; expected a number")
        low = check.number(entry_p["low"], origin + ("low",))
        high = check.number(entry_p["high"], origin + ("high",))
        if not low < high:
            raise check.error(origin, f"expected low < high, got low {low:g} and high {high:g}")
        flags = {}
        for flag in ("log", "scale"):
            flags[flag] = entry_p.get(flag, False)
            if not isinstance(flags[flag], bool):
                raise check.error(origin + (flag,), f"expected true or false, got {_describe(flags[flag])}")
        if flags["log"] and low <= 0:
            raise check.error(origin + ("low",), f"log: true needs low > 0, got {low:g}")
        params.append(TuneParam(key, key_path, low, high, flags["log"], flags["scale"], origin=origin))
    searched = [p.key for p in params if p.same_as is None]
    for param in params:
        if param.same_as is not None and param.same_as not in searched:
            raise check.error(param.origin + ("same_as",), _unknown_word(str(param.same_as), searched, "searched key"))
    return TuneSpec(tuple(params), tuple(items), trials, parallel, sampler, require)


# -- checks ------------------------------------------------------------------------------


class _StudyChecker:
    """Validators raising :class:`StudyError` at a study key path."""

    def __init__(self, source: _Source) -> None:
        self.source = source

    def error(self, path: tuple, detail: str) -> StudyError:
        return _error(self.source, path, detail)

    def mapping(self, value: Any, path: tuple, keys: Sequence[str] | None, *, required: Sequence[str] = (), what: str = "a mapping") -> dict:
        if not isinstance(value, dict):
            raise self.error(path, f"expected {what} (key: value lines), got {_describe(value)}")
        for key in value if keys is not None else ():
            if key not in keys:
                raise self.error(path + (key,), _unknown_word(key, keys, "key"))
        for key in required:
            if key not in value:
                raise self.error(path + (key,), "required key missing")
        return value

    def sequence(self, value: Any, path: tuple, what: str) -> list:
        if not isinstance(value, list):
            raise self.error(path, f"expected {what}, got {_describe(value)}")
        return value

    def choice(self, value: Any, path: tuple, choices: Sequence[str]) -> str:
        if not isinstance(value, str) or value not in choices:
            raise self.error(path, _unknown_word(str(value), choices, "value"))
        return value

    def number(self, value: Any, path: tuple) -> float:
        if isinstance(value, str):
            from ..scenario.expressions import evaluate_expression

            try:
                value = evaluate_expression(value)
            except Exception:
                raise self.error(path, f"expected a number (or an expression such as 'pi/4'), got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.error(path, f"expected a finite number, got {_describe(value)}")
        return float(value)

    def numbers(self, value: Any, path: tuple) -> float | tuple[float, ...]:
        if isinstance(value, list):
            if not value:
                raise self.error(path, "expected a number or a non-empty list of numbers, got an empty list")
            return tuple(self.number(v, path + (k,)) for k, v in enumerate(value))
        return self.number(value, path)

    def spacing(self, value: Any, path: tuple, kind: str) -> tuple[float, ...]:
        """``linspace: [a, b, n]`` (n values from a to b) or ``logspace: [a, b, n]`` (10**a to 10**b)."""
        if not isinstance(value, list) or len(value) != 3:
            raise self.error(path, f"expected [start, stop, count], got {_describe(value)}")
        start, stop = self.number(value[0], path + (0,)), self.number(value[1], path + (1,))
        count = value[2]
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise self.error(path + (2,), f"expected a positive integer count, got {_describe(count)}")
        import numpy as np

        values = np.linspace(start, stop, count) if kind == "linspace" else np.logspace(start, stop, count)
        return tuple(float(v) for v in values)

    def key_path(self, key: Any, path: tuple) -> tuple:
        try:
            return parse_key_path(key)
        except KeyPathError as error:
            raise self.error(path, str(error)) from None

    def metric(self, value: Any, path: tuple, *, numeric_only: bool = False) -> None:
        """A dotted path to a leaf of :data:`SUMMARY_SHAPE` (edge names are checked once the scenario is read)."""
        if not isinstance(value, str) or not value:
            raise self.error(path, f"expected a dotted path into summary.json such as 'leader_error.final_window_max', got {_describe(value)}")
        shape: Any = SUMMARY_SHAPE
        parts = value.split(".")
        for depth, part in enumerate(parts):
            if not isinstance(shape, dict):
                raise self.error(path, f"{'.'.join(parts[:depth])!r} is a value, not a section; got {value!r}")
            if "<edge>" in shape:
                shape = shape["<edge>"]
                continue
            if part not in shape:
                prefix = ".".join(parts[:depth])
                valid = [f"{prefix}.{k}" if prefix else k for k in shape]
                raise self.error(path, _unknown_word(value, valid, "metric"))
            shape = shape[part]
        if isinstance(shape, dict):
            valid = [f"{value}.{k}" for k in shape]
            raise self.error(path, f"{value!r} is a section of summary.json; expected one of its values ({list_choices(valid)})")
        if numeric_only and parts[0] in ("status",):
            raise self.error(path, f"expected a numeric metric to minimise, got {value!r}")


def _describe(value: Any) -> str:
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"a boolean ({value})"
    if isinstance(value, (int, float)):
        return f"the number {value!r}"
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def _unknown_word(word: str, valid: Sequence[str], what: str) -> str:
    close = difflib.get_close_matches(word, list(valid), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown {what} {word!r}{hint} (valid: {list_choices(valid)})"
