"""A study's points: the grid (product or zip) times the seeded Monte Carlo samples, each resolved and validated.

A point is a set of ``key path → value`` assignments. :func:`study_points`
makes them in a fixed order (grid in row-major order of the ``vary:`` keys,
then the samples of each grid point); :func:`resolve_point` applies a point to
the base scenario's document and validates the result with the scenario
validator (:func:`formation.scenario.validate.scenario_from_document`, what
:func:`~formation.scenario.parse_scenario` does after reading YAML), so that a bad value gets
the message a bad scenario file gets, prefixed by the study key it came from
and the point.

Random draws: sample ``s`` of a study with seed ``seed`` draws its keys, in
the order written, from ``numpy.random.default_rng([seed, s])``. A sample's
values therefore depend on the seed and its own index only: raising
``samples`` keeps every earlier sample (and its hash, so a rerun into the same
folder runs only the new ones).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from dataclasses import fields as dataclass_fields
from pathlib import Path
from typing import Any

import numpy as np

from ..file_digest import content_digest
from ..scenario import Scenario, ScenarioError, parse_scenario
from ..scenario.spec import plain_values
from ..scenario.validate import scenario_from_document
from ..scenario.values import SectionReuse, reusing_sections
from ..scenario.source import parse_yaml, Source, read_document
from .errors import StudyError
from .overrides import KeyPathError, copied_along, get_at, set_at
from .spec import StudySpec, study_path


@dataclass(frozen=True)
class Point:
    """One run of a study.

    Attributes:
        index: its position in the study (0-based; the table's ``index``).
        values: ``{dotted key: value}`` of the varied keys (grid, random, tuned).
        sample: the Monte Carlo sample it belongs to (``None`` without ``random:``).
        origins: ``{dotted key: study key path}`` where each value was written, for errors.
    """

    index: int
    values: dict
    sample: int | None = None
    origins: dict | None = None

    def label(self) -> str:
        """``point 3 (simulation.control_period = 0.002, controller.propagation = 'delayed')``."""
        shown = ", ".join(f"{key} = {_short(value)}" for key, value in self.values.items())
        sample = f", sample {self.sample}" if self.sample is not None else ""
        return f"point {self.index}{sample} ({shown})" if shown else f"point {self.index}{sample}"


@dataclass(frozen=True)
class ResolvedPoint:
    """A point with its validated scenario and the key the table stores its row under."""

    point: Point
    scenario: Scenario
    document: dict  #: the scenario document with the point applied (what ``best.yaml`` is written from)
    key: str  #: :func:`scenario_hash` of ``scenario`` and the engine


class BaseScenario:
    """The study's base scenario: its document (plain values, merge keys applied) and its validation."""

    def __init__(self, file: Path) -> None:
        self.file = Path(file)
        text = read_document(self.file, "scenario file")
        self.scenario = parse_scenario(text, self.file)  # its own errors first, as formation-run reports them
        self.document = parse_yaml(text, Source(str(self.file)))
        self._with_fixed: dict[str, tuple[dict, SectionReuse] | None] = {}

    def __getstate__(self) -> dict:
        return self.__dict__ | {"_with_fixed": {}}  # (validated sections stay where they were made)

    def with_fixed(self, spec: StudySpec) -> tuple[dict, SectionReuse] | None:
        """The document with study ``spec``'s ``set:`` applied, which every point starts from, and its sections'
        reuse (:class:`~formation.scenario.values.SectionReuse`); None where ``set:`` cannot be applied (each
        point's resolution then says why)."""
        key = repr(spec.fixed)
        if key not in self._with_fixed:
            document = copied_along(self.document, [path for _, path, _ in spec.fixed])
            try:
                for _, path, value in spec.fixed:
                    set_at(document, path, _own_copy(value))
                self._with_fixed[key] = (document, SectionReuse(document))
            except KeyPathError:
                self._with_fixed[key] = None
            while len(self._with_fixed) > 4:  # (a process resolving several studies of one base)
                del self._with_fixed[next(iter(self._with_fixed))]
        return self._with_fixed[key]


def study_points(spec: StudySpec, base: BaseScenario) -> list[Point]:
    """Every point of a grid / Monte Carlo study, in table order (not for ``tune:`` studies)."""
    return list(iter_points(spec, base))


def count_points(spec: StudySpec) -> int:
    """How many points :func:`study_points` gives, without drawing them."""
    if spec.axes:
        cells = len(spec.axes[0].values) if spec.combine == "zip" else math.prod(len(a.values) for a in spec.axes)
    else:
        cells = 1
    return cells * (spec.samples if spec.random else 1)


def iter_points(spec: StudySpec, base: BaseScenario) -> Iterator[Point]:
    """:func:`study_points` one at a time, each drawn when it is asked for (a large study's first points are
    validated on the cluster while the client draws the others)."""
    if spec.axes:
        if spec.combine == "zip":
            combos = [tuple(zip([a.key for a in spec.axes], values, range(len(spec.axes)))) for values in zip(*(a.values for a in spec.axes))]
            grid = [{key: (value, spec.axes[k], n) for key, value, k in combo} for n, combo in enumerate(combos)]
        else:
            grid = []
            for indices in itertools.product(*(range(len(a.values)) for a in spec.axes)):
                grid.append({a.key: (a.values[i], a, i) for a, i in zip(spec.axes, indices)})
    else:
        grid = [{}]
    if spec.random:  # (the bounds and sizes read once, not at every sample)
        plan, drawn_origins = draw_plan(spec, base), {r.key: r.origin for r in spec.random}
    index = 0
    for cell in grid:
        values = {key: value for key, (value, _, _) in cell.items()}
        origins = {}
        for key, (_, axis, i) in cell.items():
            origins[key] = axis.items[i] if axis.items else axis.origin
        if not spec.random:
            yield Point(index, values, None, origins)
            index += 1
            continue
        for sample in range(spec.samples):
            drawn = draw_sample(spec, base, sample, plan)
            yield Point(index, {**values, **drawn}, sample, {**origins, **drawn_origins})
            index += 1


def draw_sample(spec: StudySpec, base: BaseScenario, sample: int, plan: tuple | None = None) -> dict:
    """The random keys of Monte Carlo sample ``sample``: ``{key: float or list}`` from ``default_rng([seed, sample])``.

    A key whose bounds are numbers draws one value per entry of the base
    scenario's value at that path (a list: ``robots[1].initial.q``), or one
    number; lists as bounds give the entry count themselves. ``plan``:
    :func:`draw_plan` of the study, if already made.
    """
    rng = np.random.default_rng([spec.seed, sample])
    out: dict[str, Any] = {}
    for key, uniform, offset, scale, shape in plan if plan is not None else draw_plan(spec, base):
        # numpy's own formulas (low + (high - low) u, mean + std z) from the same stream, so the same
        # bits as rng.uniform / rng.normal, without their argument checks at every sample (the spec
        # checked the bounds once: low < high, finite, std > 0)
        draw = offset + scale * (rng.random(shape) if uniform else rng.standard_normal(shape))
        out[key] = np.atleast_1d(draw).tolist() if shape is not None else float(draw)
    return out


def draw_plan(spec: StudySpec, base: BaseScenario) -> tuple[tuple[str, bool, np.ndarray, np.ndarray, int | None], ...]:
    """What each random key of ``spec`` draws at a sample: ``(key, uniform, offset, scale, shape)``, the draw
    ``offset + scale × u`` with ``u`` uniform on [0, 1) (``offset`` the low bound, ``scale`` high − low) or
    standard normal (the mean, the standard deviation), ``shape`` the numbers drawn (``None``: one number)."""
    plan = []
    for key in spec.random:
        size = _entries(key, base, spec)
        a = np.asarray(key.a, dtype=float)
        b = np.asarray(key.b, dtype=float)
        shape = max(a.size, b.size) if a.ndim or b.ndim else size
        uniform = key.distribution == "uniform"
        plan.append((key.key, uniform, a, b - a if uniform else b, shape))
    return tuple(plan)


def _entries(key, base: BaseScenario, spec: StudySpec) -> int | None:
    """How many numbers the base scenario holds at ``key.path`` (``None``: a number or nothing)."""
    try:
        value = get_at(base.document, key.path)
    except KeyPathError:
        value = None
    if isinstance(value, list):
        return len(value)
    if isinstance(key.a, tuple) or isinstance(key.b, tuple):
        return max(len(key.a) if isinstance(key.a, tuple) else 1, len(key.b) if isinstance(key.b, tuple) else 1)
    return None


def resolve_point(spec: StudySpec, base: BaseScenario, point: Point, extra: tuple = ()) -> ResolvedPoint:
    """The point's scenario: ``set:``, then the point's values, applied to the base document and validated.

    The document with ``set:`` applied is made once per base and study
    (:meth:`BaseScenario.with_fixed`); a point copies only the mappings on the
    way to its own values, and the sections it shares with that document are
    validated once (:class:`~formation.scenario.values.SectionReuse`).

    Args:
        extra: more ``(path, value)`` overrides applied last (the tuner's values).

    Raises:
        StudyError: at the study key the offending value came from (or the
            study's ``vary``/``set`` when the scenario's error is elsewhere),
            naming the point and quoting the scenario validator's message.
    """
    paths = {key: path for key, path, _ in spec.fixed}
    overrides = [(key, path, value) for key, path, value in spec.fixed]
    for key, value in point.values.items():
        path = _path_of(spec, key)
        paths[key] = path
        overrides.append((key, path, value))
    applied = overrides + [(None, path, value) for path, value in extra]
    start, reuse = base.with_fixed(spec) or (base.document, None)
    if reuse is not None:  # (set: is in the document the point starts from)
        applied = applied[len(spec.fixed):]
    document = copied_along(start, [path for _, path, _ in applied])  # (the rest shared with the base, read only)
    for key, path, value in applied:
        try:
            set_at(document, path, _own_copy(value))
        except KeyPathError as error:
            origin = (point.origins or {}).get(key) or (("set", key) if key is not None else None)
            raise _point_error(spec, point, origin, f"{point.label()} cannot be applied to {base.file}: {error}") from None
    try:  # the document as it is, no YAML text in between (a dump and a re-read cost half the validation)
        with reusing_sections(reuse):  # (the sections the point shares with the others validated once)
            scenario = scenario_from_document(document, base.file)
    except ScenarioError as error:
        origin = _origin(spec, point, paths, error.path)
        raise _point_error(
            spec, point, origin, f"{point.label()} is not a valid scenario: {base.file}: {error.path}: {error.detail}"
        ) from None
    return ResolvedPoint(point, scenario, document, scenario_hash(scenario, spec.engine, reuse))


_ATOMS = (float, int, str, bool, type(None))


def _own_copy(value: Any) -> Any:
    """A copy of a point's value for its document (``copy.deepcopy``, without its machinery for the values a
    study mostly sets: a number, or a list of numbers)."""
    if isinstance(value, _ATOMS):
        return value
    if type(value) is list and all(isinstance(v, _ATOMS) for v in value):
        return list(value)
    return copy.deepcopy(value)


def resolve_points(spec: StudySpec, base: BaseScenario, points: tuple[Point, ...]) -> list[ResolvedPoint | None]:
    """:func:`resolve_point` of each point (a Dask task: chunks of a large study are validated on its workers);
    ``None`` for a point that is not valid (the client validates it again for the message)."""
    out: list[ResolvedPoint | None] = []
    for point in points:
        try:
            out.append(resolve_point(spec, base, point))
        except StudyError:
            out.append(None)
    return out


def check_build(spec: StudySpec, item: ResolvedPoint) -> None:
    """Build ``item``'s scenario here (URDFs loaded, gains sized): what only the build finds, such as a
    gain with one entry per joint too many, is then a :class:`StudyError` naming the point before anything runs.

    One point is built (the first): building every point would cost as much as
    the runs' own builds; a point whose build fails on a worker is a row of
    status ``error`` with the same message.
    """
    from ..scenario import build

    try:
        build(item.scenario)
    except ScenarioError as error:
        paths = {key: _path_of(spec, key) for key in item.point.values}
        paths.update({key: path for key, path, _ in spec.fixed})
        origin = _origin(spec, item.point, paths, error.path)
        raise _point_error(
            spec, item.point, origin, f"{item.point.label()} is not a valid scenario: {item.scenario.file}: {error.path}: {error.detail}"
        ) from None


def _path_of(spec: StudySpec, key: str) -> tuple:
    for axis in spec.axes:
        if axis.key == key:
            return axis.path
    for random in spec.random:
        if random.key == key:
            return random.path
    if spec.tune is not None:
        for param in spec.tune.params:
            if param.key == key:
                return param.path
    from .overrides import parse_key_path

    return parse_key_path(key)


def _origin(spec: StudySpec, point: Point, paths: dict, scenario_path: str) -> tuple | None:
    """The study key whose value the scenario's error is about: the longest key path that prefixes it."""
    from ..scenario.errors import format_path

    best, best_length = None, -1
    for key, path in paths.items():
        text = format_path(path)
        if scenario_path == text or scenario_path.startswith(text + ".") or scenario_path.startswith(text + "["):
            if len(text) > best_length:
                best_length = len(text)
                best = (point.origins or {}).get(key) or ("set", key)
    return best


def _point_error(spec: StudySpec, point: Point, origin: tuple | None, detail: str) -> StudyError:
    if origin is None:
        origin = ("tune",) if spec.tune is not None else (("vary",) if spec.axes else (("random",) if spec.random else ("set",)))
    return spec.error(origin, detail)


def scenario_hash(scenario: Scenario, engine: str, reuse: SectionReuse | None = None) -> str:
    """The key of a point's row: SHA-256 (24 hex digits) of the resolved scenario and the engine.

    The SHA-256 of ``json.dumps({"scenario": data, "engine": engine}, sort_keys=True)``, ``data`` the
    scenario's plain values (:meth:`Scenario.to_dict`) without its file name, each URDF replaced by the
    digest of its content: the same point run from another checkout, or from a ``best.yaml`` written
    elsewhere, has the same key. That text is made section by section (the same characters): with
    ``reuse``, the points' shared sections (:func:`resolve_point`), a section every point shares is
    written once and each URDF's digest looked up once.
    """
    digest = _urdf_digest if reuse is None else (lambda urdf: reuse.remembered(("urdf digest", urdf), lambda: _urdf_digest(urdf)))
    text = reuse.text if reuse is not None else (lambda section, encode: encode(section))
    parts = []
    for name in _KEYED_FIELDS:
        value = getattr(scenario, name)
        if name == "robots":
            written = "[" + ", ".join(text(robot, lambda robot: _json(_robot_values(robot, digest))) for robot in value) + "]"
        else:
            written = text(value, lambda value: _json(plain_values(value)))
        parts.append(f"{json.dumps(name)}: {written}")
    body = f'{{"engine": {json.dumps(engine)}, "scenario": {{{", ".join(parts)}}}}}'
    return hashlib.sha256(body.encode("utf-8")).hexdigest()[:24]


#: The fields of :class:`Scenario` in a row key, in the order ``json.dumps(..., sort_keys=True)`` writes them.
_KEYED_FIELDS = tuple(sorted(f.name for f in dataclass_fields(Scenario) if f.name not in ("file", "lines")))


def _json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=repr, allow_nan=True)


def _robot_values(robot, digest) -> dict:
    """A robot's plain values with its URDF path replaced by the file's digest (kept where it cannot be read:
    a missing URDF is the build's error to report)."""
    values = plain_values(robot)
    urdf = values.get("urdf")
    if urdf:
        values["urdf"] = digest(urdf) or urdf
    return values


def _urdf_digest(urdf: str) -> str | None:
    """``sha256:<hex>`` of the file's content, or ``None`` if it cannot be read."""
    digest = content_digest(urdf)
    return None if digest is None else "sha256:" + digest


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    return repr(value)


__all__ = ["BaseScenario", "Point", "ResolvedPoint", "count_points", "draw_plan", "draw_sample", "iter_points", "resolve_point", "resolve_points", "scenario_hash", "study_path", "study_points"]
