"""``tune:``: an Optuna search over scenario keys, its trials run as Dask tasks on the study's client.

::

    tune:
      trials: 40                 # trials in all (a rerun into the same folder continues up to this)
      parallel: 2                # trials in flight at once (default: the cluster's worker threads)
      sampler: tpe               # tpe (default) | nsga2 | random; seeded with the study's seed
      minimize: formation_errors.*.final_window_max      # or a list: multi-objective
      require: converged         # feasible = completed (default) or also converged
      params:
        edges[0].gain: {low: 50, high: 800, log: true}
        edges[1].gain: {same_as: edges[0].gain}          # one shared K_ij (what Theorem 2 needs)
        controller.lam: {low: 1, high: 20}
        robots[1].gains.damping: {low: 0.5, high: 2, scale: true}   # a factor on the base's vector

How it runs: trials are asked from Optuna (ask-and-tell), each one's point is
validated like a scenario, submitted to Dask as a task of its own (not
batched: a batch would be several trials asked before the ones before them
are told, which is ``parallel`` by another name), and told back as it
finishes; ``parallel`` of them are in flight at once. A run that diverged or
raised is *infeasible* (Optuna's constraint ``infeasible = 1``; with ``require: converged``
also a run that did not converge): the samplers rank it
behind every feasible trial and it is never the best. The base scenario's
own values are the first trial when they lie within the bounds (factor 1
for ``scale``), so the table compares the tuned gains with the hand-set ones.

Written: every trial is a row of ``results.parquet`` (``trial``, the searched
keys, the metrics, ``feasible``); ``best.yaml``, the best feasible trial's
scenario ready for ``formation-run`` (URDF paths rewritten relative to the
study folder); with several objectives also ``pareto/trial-<n>.yaml`` for
each trial of the Pareto front. A rerun into the same folder adds the trials
it finds there to the Optuna study and runs only the rest.

Trials in flight are asked before the running ones are told, so a parallel
search is reproducible in its first trials (seeded) but not, in general,
in their order of completion; the rows of the folder make it resumable.
"""

from __future__ import annotations

import copy
import math
import os
import time
from pathlib import Path
from typing import Any

import yaml

from .engine import Engine, client_for, collect
from .errors import StudyError
from .overrides import KeyPathError, get_at
from .points import BaseScenario, Point, resolve_point
from .progress import StudyProgress
from .spec import StudySpec
from .table import RowStore, finish_folder, make_table, open_store
from .task import task_for


def run_tune(spec: StudySpec, base: BaseScenario, client, *, out_dir: Path, scheduler, workers, progress, report, note, started):
    """Run the ``tune:`` section of ``spec`` (see the module docstring); returns the trials' table."""
    import optuna

    tune = spec.tune
    assert tune is not None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    check_corners(spec, base)
    store = open_store(out_dir)
    study = optuna.create_study(directions=["minimize"] * len(tune.minimize), sampler=_sampler(tune, spec.seed))
    distributions = _distributions(tune)
    trials: list[dict] = []  # (row dict with trial, params), in trial order
    previous = _previous_trials(spec, store)
    for row in previous[: tune.trials]:
        study.add_trial(
            optuna.trial.create_trial(
                values=_values(row, tune),
                params={k: row[k] for k in distributions},
                distributions=distributions,
                constraints={"infeasible": 0.0 if _feasible(row, tune) else 1.0},
            )
        )
        trials.append(row)
    if previous:
        note(f"{len(trials)} trials already in {out_dir}; running {max(tune.trials - len(trials), 0)} more")
    hand_set = _hand_set(tune, base) if not previous else None
    if hand_set is not None:
        study.enqueue_trial(hand_set)
    report.reused = len(trials)
    timings: dict[str, Any] = {}
    remaining = tune.trials - len(trials)
    try:
        if remaining > 0:
            t0 = time.perf_counter()
            with client_for(client, scheduler, workers) as active:
                report.started = True
                timings["cluster_start"] = time.perf_counter() - t0
                engine = Engine(active)
                parallel = tune.parallel or engine.threads()
                bar = StudyProgress(remaining, enabled=progress, running=engine.running)
                t1 = time.perf_counter()
                try:
                    _search(spec, base, study, engine, store, trials, remaining, parallel, bar, report, out_dir, task_for)
                finally:
                    bar.close()
                    timings["runs_wall"] = time.perf_counter() - t1
    except KeyboardInterrupt:
        report.interrupted = True
        raise
    finally:
        store.close()
        frame = make_table(
            [({"index": k, "trial": row["trial"], **{p: row.get(p) for p in distributions}, "feasible": _feasible(row, tune)}, row) for k, row in enumerate(sorted(trials, key=lambda r: r["trial"]))],
            list(distributions),
            spec.metrics,
            extra=["feasible"],
        )
        best = _write_best(spec, base, study, trials, out_dir, distributions, note) if trials else []
        report.best = best
        report.points = len(trials)
        finish_folder(spec, base, frame, out_dir, report, timings, started, note, extra={"tune": {"best": best, "hand_set_trial": 0 if hand_set is not None else None}})
    return frame


def _search(spec, base, study, engine, store, trials, remaining, parallel, bar, report, out_dir, make_task) -> None:
    in_flight: dict = {}  # future -> (trial, params, task)
    completed = engine.as_completed([])
    asked = 0

    def fill() -> None:
        nonlocal asked
        while asked < remaining and len(in_flight) < parallel:
            trial = study.ask()
            asked += 1
            params = {p.key: _suggest(trial, p) for p in spec.tune.params if p.same_as is None}
            resolved = resolve_point(spec, base, Point(trial.number, dict(params)), extra=_overrides(spec, base, params))
            cached = store.rows.get(resolved.key)
            if cached is not None:  # the same scenario was run before (in this folder)
                _tell(study, trial, spec, {**cached, "trial": trial.number, **params}, store, trials, bar, report, keep=False)
                continue
            task = make_task(spec, resolved, out_dir)
            future = engine.submit((task,))  # one trial per task: a batch would ask trials before it could tell the ones before
            in_flight[future] = (trial, params, task)
            completed.add(future)

    try:
        fill()
        for future in completed:
            trial, params, task = in_flight.pop(future)
            ((row, _),) = collect(future, (task,))
            _tell(study, trial, spec, {**row, "trial": trial.number, **params}, store, trials, bar, report)
            future.release()
            fill()
    except BaseException:
        engine.cancel(in_flight)
        raise


def _tell(study, trial, spec, row, store, trials, bar, report, keep: bool = True) -> None:
    trial.set_constraint("infeasible", 0.0 if _feasible(row, spec.tune) else 1.0)
    study.tell(trial, _values(row, spec.tune))
    if keep:
        store.add(row)
    trials.append(row)
    report.ran += 1
    bar.update(row)


def _feasible(row: dict, tune) -> bool:
    """A trial counts if its run completed (``require: completed``) or also converged (``require: converged``)."""
    if row.get("status") != "completed":
        return False
    return bool(row.get("converged")) if tune.require == "converged" else True


def _values(row: dict, tune) -> list[float]:
    """The objectives of a row; a non-finite or missing metric is +inf (the trial is infeasible anyway)."""
    out = []
    for metric in tune.minimize:
        value = row.get(metric)
        try:
            value = float(value)
        except (TypeError, ValueError):
            value = math.inf
        out.append(value if math.isfinite(value) else math.inf)
    return out


def _sampler(tune, seed: int):
    import optuna

    if tune.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if tune.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed, multivariate=True)


def _distributions(tune) -> dict:
    import optuna

    return {p.key: optuna.distributions.FloatDistribution(p.low, p.high, log=p.log) for p in tune.params if p.same_as is None}


def _suggest(trial, param) -> float:
    return trial.suggest_float(param.key, param.low, param.high, log=param.log)


def _base_value(base: BaseScenario, param):
    try:
        return get_at(base.document, param.path)
    except KeyPathError:
        return None


def _overrides(spec: StudySpec, base: BaseScenario, params: dict) -> tuple:
    """The ``(path, value)`` overrides of a trial: scaled keys multiply the base value, ``same_as`` copies."""
    out = []
    by_key = {p.key: p for p in spec.tune.params}
    for param in spec.tune.params:
        source = by_key[param.same_as] if param.same_as is not None else param
        value = params[source.key]
        if source.scale:
            base_value = _base_value(base, param)
            value = _scaled(base_value, value)
        out.append((param.path, value))
    return tuple(out)


def _scaled(base_value, factor: float):
    if isinstance(base_value, list):
        return [_scaled(v, factor) for v in base_value]
    if isinstance(base_value, bool) or not isinstance(base_value, (int, float)):
        return factor  # nothing numeric to scale (validated in check_corners)
    return float(base_value) * factor


def check_corners(spec: StudySpec, base: BaseScenario) -> None:
    """Every searched key at its low and at its high bound is a valid scenario (nothing runs otherwise)."""
    for param in spec.tune.params:
        if param.scale:
            value = _base_value(base, param)
            numbers = value if isinstance(value, list) else [value]
            if not numbers or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in numbers):
                raise spec.error(
                    param.origin + ("scale",),
                    f"scale: true multiplies the base scenario's value at {param.key}, which is {value!r}; expected a number or a list of numbers there",
                )
    searched = [p for p in spec.tune.params if p.same_as is None]
    for corner in ("low", "high"):
        params = {p.key: getattr(p, corner) for p in searched}
        point = Point(-1, dict(params), origins={p.key: p.origin + (corner,) for p in searched})
        try:
            resolve_point(spec, base, point, extra=_overrides(spec, base, params))
        except StudyError as error:
            label = f"every searched key at its {corner} bound"
            raise StudyError(error.file, error.path, error.detail.replace(point.label(), label), error.line) from None


def _hand_set(tune, base: BaseScenario) -> dict | None:
    """The base scenario's own values as a trial (factor 1 for ``scale``), if every one is within its bounds."""
    params = {}
    for param in tune.params:
        if param.same_as is not None:
            continue
        value = 1.0 if param.scale else _base_value(base, param)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not param.low <= value <= param.high:
            return None
        params[param.key] = float(value)
    return params


def _previous_trials(spec: StudySpec, store: RowStore) -> list[dict]:
    """Rows of this folder that are trials of this search (same searched keys, within the bounds), by trial number."""
    keys = [p for p in spec.tune.params if p.same_as is None]
    rows = []
    for row in store.rows.values():
        if "trial" not in row or not all(isinstance(row.get(p.key), (int, float)) and p.low <= row[p.key] <= p.high for p in keys):
            continue
        if any(m not in row for m in spec.tune.minimize):
            continue
        rows.append(row)
    rows.sort(key=lambda r: r["trial"])
    return rows


def _pareto(points: list[tuple[int, list[float]]]) -> list[int]:
    """Indices (into ``points``) of the non-dominated objective vectors (minimisation)."""
    front = []
    for k, (_, a) in enumerate(points):
        dominated = any(
            all(x <= y for x, y in zip(b, a)) and any(x < y for x, y in zip(b, a)) for j, (_, b) in enumerate(points) if j != k
        )
        if not dominated:
            front.append(k)
    return front


def _write_best(spec, base, study, trials, out_dir: Path, distributions, note) -> list[dict]:
    """``best.yaml`` (and ``pareto/trial-<n>.yaml`` for several objectives); the best trials as records."""
    feasible = [(row, _values(row, spec.tune)) for row in trials if _feasible(row, spec.tune)]
    feasible = [(row, values) for row, values in feasible if all(math.isfinite(v) for v in values)]
    if not feasible:
        note("no feasible trial: every run diverged or failed; no best.yaml written")
        return []
    if len(spec.tune.minimize) == 1:
        chosen = [min(feasible, key=lambda item: (item[1][0], item[0]["trial"]))]
    else:
        front = _pareto([(row["trial"], values) for row, values in feasible])
        chosen = sorted((feasible[k] for k in front), key=lambda item: (item[1][0], item[0]["trial"]))
    out = []
    for rank, (row, values) in enumerate(chosen):
        params = {k: float(row[k]) for k in distributions}
        path = out_dir / "best.yaml" if rank == 0 else out_dir / "pareto" / f"trial-{row['trial']}.yaml"
        write_scenario(spec, base, params, row, values, path)
        if rank == 0 and len(chosen) > 1:
            write_scenario(spec, base, params, row, values, out_dir / "pareto" / f"trial-{row['trial']}.yaml")
        out.append({"trial": int(row["trial"]), "values": dict(zip(spec.tune.minimize, values)), "params": params, "file": str(path)})
        note(f"best trial {row['trial']} written to {path}" if rank == 0 else f"Pareto trial {row['trial']} written to {path}")
    return out


def write_scenario(spec: StudySpec, base: BaseScenario, params: dict, row: dict, values: list[float], path: Path) -> Path:
    """The scenario of a trial as a YAML file ready for ``formation-run`` (relative URDF paths rewritten for ``path``'s folder)."""
    resolved = resolve_point(spec, base, Point(int(row["trial"]), dict(params)), extra=_overrides(spec, base, params))
    document = copy.deepcopy(resolved.document)  # (its unchanged parts are the base document's)
    document.pop("name", None)
    # x- keys held YAML anchors, already expanded into the entries that used them
    document = {"name": f"{base.scenario.name}_tuned", **{k: v for k, v in document.items() if not str(k).startswith("x-")}}
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = path.parent.resolve()
    base_dir = base.file.resolve().parent
    for robot in document.get("robots", []):
        urdf = robot.get("urdf") if isinstance(robot, dict) else None
        if isinstance(urdf, str) and not os.path.isabs(urdf):
            robot["urdf"] = os.path.relpath(base_dir / urdf, folder)
    header = [
        f"# Tuned by formation-study: study {spec.name!r} ({spec.file}), trial {row['trial']} of {spec.tune.trials},",
        f"# sampler {spec.tune.sampler}, seed {spec.seed}, from {base.file}.",
        "# Searched: " + ", ".join(f"{k} = {v:.6g}" for k, v in params.items()),
        "# Measured: " + ", ".join(f"{m} = {v:.6g}" for m, v in zip(spec.tune.minimize, values)),
        "# Everything else is the base scenario with the study's set: values, as run.",
    ]
    text = "\n".join(header) + "\n" + yaml.safe_dump(document, sort_keys=False, allow_unicode=True)
    partial = path.with_suffix(".yaml.partial")
    partial.write_text(text, encoding="utf-8")
    partial.replace(path)
    return path
