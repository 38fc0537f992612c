"""Studies on a real LocalCluster of two worker processes: rows, failures, determinism, resume, batches, a killed worker, tuning."""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")
pd = pytest.importorskip("pandas")

from formation.runner import simulate_scenario
from formation.scenario import load_scenario
from formation.study import StudyReport, parse_study, run_study
from formation.study import engine as engine_module
from formation.study.engine import TASK_PREFIX
from formation.study.figures import fit_slope
from formation.study.points import BaseScenario, resolve_point, study_points
from formation.study.table import ROWS, read_table
from formation.study.task import metric_value

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.yaml"
METRICS = ("leader_error.final_window_max", "formation_errors.*.final_window_max")
#: columns that depend on the machine, not on the point
TIMING = ["wall_time", "worker"]


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None, silence_logs=50
    ) as cluster, distributed.Client(cluster, set_as_default=False) as made:
        made.wait_for_workers(2, timeout=120)
        yield made


def write(tmp_path: Path, text: str, name: str = "study.yaml") -> Path:
    path = tmp_path / name
    path.write_text(f"scenario: {PAPER}\n" + text, encoding="utf-8")
    return path


def spec_of(path: Path):
    return parse_study(path.read_text(encoding="utf-8"), path)


def test_grid_rows_diverged_runs_and_kept_summaries(tmp_path, client):
    # Δt = 50 ms breaks B·Δt < 2 λ_min(H) (docs/gains.md) by a factor of ten: that point diverges
    file = write(
        tmp_path,
        "keep: summary\nset: {simulation.duration: 0.6, simulation.integration_step: null, outputs.final_window: 0.2}\n"
        "vary:\n  simulation.control_period: [0.001, 0.002, 0.05]\n"
        f"metrics: [{METRICS[0]}, {METRICS[1]}, formation_errors.1-2.final, stop_time]\n",
    )
    report = StudyReport()
    table = run_study(spec_of(file), client, out=tmp_path / "out", report=report)
    assert list(table["simulation.control_period"]) == [0.001, 0.002, 0.05]
    assert list(table["status"]) == ["completed", "completed", "diverged"]
    diverged = table.iloc[2]
    assert diverged["reason"] and not diverged["converged"] and diverged["stop_time"] < 0.6
    assert report.ran == 3 and report.reused == 0
    # the table on disk is the one returned; one line per run in rows.jsonl
    pd.testing.assert_frame_equal(read_table(tmp_path / "out"), table)
    assert len((tmp_path / "out" / ROWS).read_text().splitlines()) == 3
    # keep: summary: each run's summary.json, whose values are the row's
    for _, row in table.iterrows():
        summary = json.loads((tmp_path / "out" / "runs" / row["key"] / "summary.json").read_text())
        assert summary["status"] == row["status"]
        if row["status"] == "completed":
            assert summary["formation_errors"]["1-2"]["final"] == row["formation_errors.1-2.final"]
            assert row[METRICS[1]] == max(e["final_window_max"] for e in summary["formation_errors"].values())
    record = json.loads((tmp_path / "out" / "study.json").read_text())
    assert record["seed"] == 0 and record["statuses"] == {"completed": 2, "diverged": 1}
    assert record["versions"]["distributed"] == distributed.__version__
    assert record["timings"]["run_time_sum"] > 0


def test_same_seed_same_table_and_the_numbers_of_a_bare_run(tmp_path, client):
    text = (
        "seed: 11\nset: {simulation.duration: 0.5, outputs.final_window: 0.2}\n"
        "random:\n  samples: 6\n  keys:\n    robots[1].initial.q: {uniform: [-0.5, 0.5]}\n    robots[3].initial.v: {normal: [0, 0.2]}\n"
        f"metrics: [{METRICS[0]}, {METRICS[1]}]\n"
    )
    file = write(tmp_path, text)
    first = run_study(spec_of(file), client, out=tmp_path / "a")
    second = run_study(spec_of(file), client, out=tmp_path / "b")
    pd.testing.assert_frame_equal(first.drop(columns=TIMING), second.drop(columns=TIMING))
    other = run_study(spec_of(write(tmp_path, text.replace("seed: 11", "seed: 12"), "other.yaml")), client, out=tmp_path / "c")
    assert not np.allclose(np.vstack(first["robots[1].initial.q"]), np.vstack(other["robots[1].initial.q"]))
    # a row holds what the same point gives when run by itself
    spec = spec_of(file)
    point = study_points(spec, BaseScenario(PAPER))[4]
    _, _, summary = simulate_scenario(resolve_point(spec, BaseScenario(PAPER), point).scenario)
    row = first.iloc[4]
    assert list(row["robots[1].initial.q"]) == point.values["robots[1].initial.q"]
    for metric in METRICS:
        assert row[metric] == metric_value(summary, metric)


def test_rerun_into_the_same_folder_runs_only_the_new_points(tmp_path, client):
    text = "seed: 3\nset: {simulation.duration: 0.3}\nrandom:\n  samples: 3\n  keys:\n    robots[2].initial.q: {uniform: [-0.3, 0.3]}\n"
    first = run_study(spec_of(write(tmp_path, text)), client, out=tmp_path / "out")
    report = StudyReport()
    more = run_study(spec_of(write(tmp_path, text.replace("samples: 3", "samples: 5"))), client, out=tmp_path / "out", report=report)
    assert (report.reused, report.ran) == (3, 2)
    # the first three rows are the first run's, untouched (same wall times)
    pd.testing.assert_frame_equal(more.iloc[:3], first)
    lines = (tmp_path / "out" / ROWS).read_text().splitlines()
    assert len(lines) == 5 and len({json.loads(line)["key"] for line in lines}) == 5


class BlockFirstRun(distributed.WorkerPlugin):
    """On every worker: the first run of the whole cluster writes its worker's pid to ``marker`` and never returns."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def setup(self, worker) -> None:
        import formation.study.task as task_module

        original = getattr(task_module, "_unblocked_run_task", task_module.run_task)
        task_module._unblocked_run_task = original
        marker = self.marker

        def run_task(task):
            try:  # the claim stays: exactly one run of the cluster blocks
                os.close(os.open(marker + ".claim", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                return original(task)
            with open(marker + ".partial", "w") as stream:
                stream.write(f"{os.getpid()} {task.key}")
            os.replace(marker + ".partial", marker)  # whole or absent
            threading.Event().wait()  # until this worker is killed

        task_module.run_task = run_task  # the task is pickled by reference: workers look it up here


def study_killing_a_blocked_worker(tmp_path, plugin, vary: str, *, before_kill=None, **options):
    """The study of ``vary`` on 2 local workers, ``plugin`` (given the marker's path) blocking one worker's run;
    that worker SIGKILLed once the plugin has written the marker (``pid`` and what it blocked).

    ``before_kill(fields)`` is called with the marker's fields after the pid, before the kill.
    Checks the study ended without an error and ``rows.jsonl`` holds the table's rows, one per key;
    returns ``(table, pid, fields)``.
    """
    marker = tmp_path / "started"
    spec = spec_of(write(tmp_path, "set: {simulation.duration: 0.3}\nvary:\n" + vary))
    outcome: dict = {}
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None, silence_logs=50
    ) as cluster, distributed.Client(cluster, set_as_default=False) as client:
        client.wait_for_workers(2, timeout=120)
        client.register_plugin(plugin(str(marker)))

        def study() -> None:
            try:
                outcome["table"] = run_study(spec, client, out=tmp_path / "out", **options)
            except BaseException as error:  # noqa: BLE001 - reported by the assertion below
                outcome["error"] = error

        thread = threading.Thread(target=study)
        thread.start()
        deadline = time.monotonic() + 120  # a safety net only: the plugin writes the marker when it blocks
        while not marker.exists() and time.monotonic() < deadline and thread.is_alive():
            time.sleep(0.02)
        assert marker.exists(), outcome
        pid, *fields = marker.read_text().split()
        if before_kill is not None:
            before_kill(fields)
        os.kill(int(pid), signal.SIGKILL)  # what it blocked never returns by itself
        thread.join(timeout=300)
        assert not thread.is_alive()
    assert "error" not in outcome, outcome.get("error")
    table = outcome["table"]
    lines = (tmp_path / "out" / ROWS).read_text().splitlines()
    assert sorted(json.loads(line)["key"] for line in lines) == sorted(table["key"])
    return table, pid, fields


def test_killed_worker_loses_no_row_and_doubles_none(tmp_path):
    table, pid, (key,) = study_killing_a_blocked_worker(
        tmp_path, BlockFirstRun, "  controller.epsilon: [4, 5, 6, 7, 8, 9, 10, 11]\n"
    )
    assert len(table) == 8 and set(table["status"]) == {"completed"}
    assert table["key"].is_unique and key in set(table["key"])
    assert table.set_index("key").loc[key, "worker"].split(":")[1] != pid  # it ran again elsewhere


@pytest.fixture
def batches(monkeypatch):
    """The batches each study of the test submits, as lists of point keys (spied on in the client)."""
    seen: list[list[str]] = []
    submit = engine_module.Engine.submit

    def spy(self, batch, worker=None):
        seen.append([task.key for task in batch])
        return submit(self, batch, worker)

    monkeypatch.setattr(engine_module.Engine, "submit", spy)
    return seen


def test_batched_runs_give_the_rows_of_one_run_per_task(tmp_path, client, batches):
    text = (
        "seed: 2\nset: {simulation.duration: 0.4, outputs.final_window: 0.2}\n"
        "vary:\n  controller.epsilon: [4, 8, 12]\n"
        "random:\n  samples: 6\n  keys:\n    robots[2].initial.q: {uniform: [-0.4, 0.4]}\n"
        f"metrics: [{METRICS[0]}, {METRICS[1]}]\n"
    )
    spec = spec_of(write(tmp_path, text))
    alone = run_study(spec, client, out=tmp_path / "alone", batch_seconds=0)
    assert [len(b) for b in batches] == [1] * 18
    batches.clear()
    together = run_study(spec, client, out=tmp_path / "together", batch_seconds=30)
    assert max(len(b) for b in batches) > 1 and len(batches) < 18
    assert sorted(key for b in batches for key in b) == sorted(together["key"])  # each point in one task
    pd.testing.assert_frame_equal(alone.drop(columns=TIMING), together.drop(columns=TIMING))
    assert list(together["index"]) == list(range(18)) and together["key"].is_unique
    lines = [json.loads(line) for line in (tmp_path / "together" / ROWS).read_text().splitlines()]
    assert sorted(row["key"] for row in lines) == sorted(together["key"])  # one line per point


class BlockMidBatch(distributed.WorkerPlugin):
    """On every worker: the first batch of several points runs its first point, writes its worker's pid and the
    batch's keys to ``marker``, and never returns (its finished point's row is on that worker only)."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def setup(self, worker) -> None:
        import formation.study.task as task_module

        original = getattr(task_module, "_unblocked_run_batch", task_module.run_batch)
        task_module._unblocked_run_batch = original
        marker = self.marker

        def run_batch(tasks):
            if len(tasks) < 2:
                return original(tasks)
            try:  # the claim stays: exactly one batch of the cluster blocks
                os.close(os.open(marker + ".claim", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                return original(tasks)
            original(tasks[:1])  # finished, never returned
            with open(marker + ".partial", "w") as stream:
                stream.write(" ".join([str(os.getpid())] + [task.key for task in tasks]))
            os.replace(marker + ".partial", marker)
            threading.Event().wait()  # until this worker is killed

        task_module.run_batch = run_batch  # the task is pickled by reference: workers look it up here


def test_worker_killed_in_the_middle_of_a_batch_loses_no_row_and_doubles_none(tmp_path):
    rows = tmp_path / "out" / ROWS

    def the_finished_points_row_is_not_home_yet(keys) -> None:
        assert len(keys) >= 2
        assert not {json.loads(line)["key"] for line in rows.read_text().splitlines()} & set(keys)

    # a budget no batch reaches: sizes set by the points left (12 points, 2 threads: 4 alone, then 2 and more)
    table, pid, keys = study_killing_a_blocked_worker(
        tmp_path, BlockMidBatch, "  controller.epsilon: {linspace: [4, 15, 12]}\n",
        before_kill=the_finished_points_row_is_not_home_yet, batch_seconds=60,
    )
    assert len(table) == 12 and set(table["status"]) == {"completed"} and table["key"].is_unique
    by_key = table.set_index("key")
    assert all(by_key.loc[key, "worker"].split(":")[1] != pid for key in keys)  # the whole batch ran again elsewhere


def test_worker_killed_holding_validated_points_loses_no_row(tmp_path):
    """Past CLIENT_POINTS points, the workers keep the points they validated; a worker killed mid-batch takes its
    chunks along, and Dask validates them again for the runs that need them: every row, each once."""
    from formation.study import run as run_module

    points = run_module.CLIENT_POINTS + 16
    table, pid, keys = study_killing_a_blocked_worker(
        tmp_path, BlockMidBatch, f"  controller.epsilon: {{linspace: [4, 15, {points}]}}\n", batch_seconds=60,
    )
    assert len(table) == points and set(table["status"]) == {"completed"} and table["key"].is_unique
    by_key = table.set_index("key")
    assert all(by_key.loc[key, "worker"].split(":")[1] != pid for key in keys)  # the whole batch ran again elsewhere


class FailPoint(distributed.WorkerPlugin):
    """On every worker: the run of point ``key`` raises out of its task (as a task that cannot be unpickled does)."""

    def __init__(self, key: str) -> None:
        self.key = key

    def setup(self, worker) -> None:
        import formation.study.task as task_module

        original = getattr(task_module, "_unfailing_run_task", task_module.run_task)
        task_module._unfailing_run_task = original
        key = self.key

        def run_task(task):
            if task.key == key:
                raise RuntimeError("this point takes its task down")
            return original(task)

        task_module.run_task = run_task


def test_a_batch_that_cannot_finish_is_run_again_point_by_point(tmp_path, batches):
    file = write(tmp_path, "set: {simulation.duration: 0.2}\nvary:\n  controller.epsilon: {linspace: [4, 15, 12]}\n")
    spec = spec_of(file)
    base = BaseScenario(PAPER)
    poison = resolve_point(spec, base, study_points(spec, base)[6]).key
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None, silence_logs=50
    ) as cluster, distributed.Client(cluster, set_as_default=False) as client:
        client.wait_for_workers(2, timeout=120)
        client.register_plugin(FailPoint(poison))
        report = StudyReport()
        table = run_study(spec, client, out=tmp_path / "out", batch_seconds=60, report=report)
    with_poison = [b for b in batches if poison in b]
    assert len(with_poison[0]) > 1 and with_poison[-1] == [poison]  # its batch, then itself alone
    mates = set(with_poison[0]) - {poison}
    assert all([key] in batches for key in mates)  # the others of its batch, each alone
    assert table.loc[6, "status"] == "missing" and (table.drop(index=6)["status"] == "completed").all()  # lost rows are not kept
    assert report.ran == 12
    lines = [json.loads(line) for line in (tmp_path / "out" / ROWS).read_text().splitlines()]
    assert sorted(row["key"] for row in lines) == sorted(table.drop(index=6)["key"])


def test_tune_runs_trials_on_the_client_writes_a_best_scenario_that_reproduces(tmp_path, client):
    file = write(
        tmp_path,
        "seed: 5\nset: {simulation.duration: 0.6, simulation.integration_step: null, outputs.final_window: 0.2}\n"
        "tune:\n  trials: 8\n  parallel: 2\n  minimize: formation_errors.*.final_window_max\n  params:\n"
        "    simulation.control_period: {low: 0.0005, high: 0.06, log: true}\n"
        "    edges[0].gain: {low: 5, high: 80, log: true}\n"
        "    edges[1].gain: {same_as: 'edges[0].gain'}\n",
    )
    report = StudyReport()
    table = run_study(spec_of(file), client, out=tmp_path / "out", report=report)
    assert list(table["trial"]) == sorted(table["trial"]) == list(range(8))
    first = table.iloc[0]  # the hand-set values of paper.yaml are trial 0
    assert (first["simulation.control_period"], first["edges[0].gain"]) == (0.001, 20.0)
    assert (table["feasible"] == (table["status"] == "completed")).all()
    feasible = table[table["feasible"]]
    best = feasible.loc[feasible["formation_errors.*.final_window_max"].idxmin()]
    assert report.best[0]["trial"] == best["trial"]
    # best.yaml runs as it is, with the best trial's values and its number
    scenario = load_scenario(tmp_path / "out" / "best.yaml")
    assert scenario.simulation.control_period == best["simulation.control_period"]
    assert scenario.edges[0].gain == scenario.edges[1].gain == best["edges[0].gain"]
    _, _, summary = simulate_scenario(scenario)
    assert metric_value(summary, "formation_errors.*.final_window_max") == best["formation_errors.*.final_window_max"]
    # a rerun into the folder adds its trials to the search and runs none again
    again = StudyReport()
    run_study(spec_of(file), client, out=tmp_path / "out", report=again)
    assert (again.reused, again.ran) == (8, 0)


def test_figure_fits_are_the_log_log_least_squares_slope(tmp_path, client):
    file = write(
        tmp_path,
        "set: {simulation.duration: 2, simulation.integration_step: null}\n"
        "vary:\n  simulation.control_period: {logspace: [-3.3, -2.7, 3]}\n"
        f"metrics: [{METRICS[1]}]\n"
        f"figures:\n  - {{x: simulation.control_period, y: '{METRICS[1]}', loglog: true, fit: true}}\n  - {{histogram: '{METRICS[1]}'}}\n",
    )
    report = StudyReport()
    table = run_study(spec_of(file), client, out=tmp_path / "out", report=report)
    x, y = table["simulation.control_period"].to_numpy(), table[METRICS[1]].to_numpy()
    slope = np.polyfit(np.log(x), np.log(y), 1)[0]
    assert report.fits[0]["slope"] == pytest.approx(slope, rel=1e-12) == fit_slope(x, y)[0]
    assert 0.5 <= slope <= 1.5  # Theorem 3: the formation errors of delayed propagation scale with Δt
    assert math.isnan(fit_slope([1.0], [1.0])[0])
    assert sorted(p.name for p in (tmp_path / "out").glob("*.png")) == [
        "formation_errors._.final_window_max_vs_simulation.control_period.png",
        "hist_formation_errors._.final_window_max.png",
    ]
    assert all(key.startswith(TASK_PREFIX) is False for key in table["key"])  # rows keyed by the scenario hash, not the task


def test_points_validated_on_the_workers_give_the_clients_table_and_errors(tmp_path, client, monkeypatch):
    """Past CLIENT_POINTS points, the points after the first are validated on the workers: the same rows, keys and messages."""
    from formation.study import StudyError
    from formation.study import run as run_module

    text = (
        "seed: 4\nset: {simulation.duration: 0.05, outputs.final_window: 0.02, outputs.figures: false}\n"
        "vary:\n  controller.epsilon: {linspace: [5, 15, 3]}\n"
        "random:\n  samples: 30\n  keys:\n    robots[2].initial.q: {uniform: [-0.5, 0.5]}\n"
        f"metrics: [{METRICS[0]}, {METRICS[1]}]\n"
    )
    file = write(tmp_path, text)
    assert len(study_points(spec_of(file), BaseScenario(PAPER))) == 90 > run_module.CLIENT_POINTS
    from formation.study.task import KeptTask

    submitted = []
    submit = run_module.Engine.submit
    monkeypatch.setattr(run_module.Engine, "submit", lambda self, batch, worker=None: submitted.extend(batch) or submit(self, batch, worker))
    on_workers = run_study(spec_of(file), client, out=tmp_path / "workers")
    # the workers keep what they validated: the scenarios of every point but the first never reach the client
    assert len(submitted) == 90 and sum(isinstance(task, KeptTask) for task in submitted) == 89
    assert sorted(task.key for task in submitted) == sorted(on_workers["key"])
    monkeypatch.setattr(run_module, "CLIENT_POINTS", 10**6)
    on_client = run_study(spec_of(file), client, out=tmp_path / "client")
    pd.testing.assert_frame_equal(on_workers.drop(columns=TIMING), on_client.drop(columns=TIMING))
    # a point past the first that is no scenario: the message the client gives, and nothing run or written
    bad = write(tmp_path, text.replace("{linspace: [5, 15, 3]}", "[5, 10, -1]"), "bad.yaml")
    with pytest.raises(StudyError) as by_client:
        run_study(spec_of(bad), client, out=tmp_path / "bad-client")
    monkeypatch.setattr(run_module, "CLIENT_POINTS", 8)
    with pytest.raises(StudyError) as by_workers:
        run_study(spec_of(bad), client, out=tmp_path / "bad-workers")
    assert str(by_workers.value) == str(by_client.value) and "point 60" in str(by_client.value)
    assert not (tmp_path / "bad-workers").exists()


def test_a_large_studys_figures_import_once_every_point_is_with_the_workers(tmp_path, client, monkeypatch):
    """The figures' imports and empty figures (a thread holding the interpreter for a fifth of a second) begin once
    every chunk of points is submitted to the workers, before their keys are awaited: begun earlier, they slowed
    the drawing of the points the workers were waiting for."""
    from formation.study import run as run_module

    text = (
        "seed: 5\nset: {simulation.duration: 0.05, outputs.final_window: 0.02, outputs.figures: false}\n"
        f"random:\n  samples: {run_module.CLIENT_POINTS + 40}\n  keys:\n    robots[2].initial.q: {{uniform: [-0.5, 0.5]}}\n"
        f"metrics: [{METRICS[0]}]\nfigures:\n  - {{histogram: {METRICS[0]}}}\n"
    )
    events: list[str] = []
    submit, gather = client.submit, client.gather

    def submitted(function, *args, **options):
        events.append(function.__name__)
        return submit(function, *args, **options)

    def gathered(*args, **options):
        events.append("gather")
        return gather(*args, **options)

    monkeypatch.setattr(client, "submit", submitted)
    monkeypatch.setattr(client, "gather", gathered)
    from formation.study.figures import FiguresAhead

    start = FiguresAhead.start

    def started(self):
        if self._thread is None:  # (a later call does nothing: only the one that begins the thread is an event)
            events.append("import")
        start(self)

    monkeypatch.setattr(FiguresAhead, "start", started)
    table = run_study(spec_of(write(tmp_path, text)), client, out=tmp_path / "out")
    assert len(table) == run_module.CLIENT_POINTS + 40 and (tmp_path / "out" / f"hist_{METRICS[0]}.png").exists()
    assert events.count("import") == 1 and events.count("resolve_points") >= 2
    at = events.index("import")
    assert "resolve_points" not in events[at:] and events[at + 1] == "gather"  # after the last chunk, before the keys


def test_the_local_clusters_workers_collect_less_often_and_the_client_is_left_alone():
    """formation's LocalCluster workers are its own processes: their collectors' thresholds are
    formation.collector's (full collections over the validated points they keep cost 40-60 ms each);
    its scheduler, nannies and workers check their event loops every 500 ms, not 20; the calling
    process's collector and Dask configuration stay as they were."""
    import gc

    import dask

    from formation.collector import THRESHOLDS
    from formation.study.engine import local_cluster

    before, tick = gc.get_threshold(), dask.config.get("distributed.admin.tick.interval")
    with local_cluster(1) as cluster, distributed.Client(cluster, set_as_default=False) as made:
        made.wait_for_workers(1, timeout=120)
        assert list(made.run(gc.get_threshold).values()) == [THRESHOLDS]
        servers = [cluster.scheduler, *cluster.workers.values()]  # (the nannies, in this process)
        assert [server.periodic_callbacks["tick"].callback_time for server in servers] == [500, 500]  # ms
        assert list(made.run(lambda dask_worker: dask_worker.periodic_callbacks["tick"].callback_time).values()) == [500]
    assert gc.get_threshold() == before != THRESHOLDS
    assert dask.config.get("distributed.admin.tick.interval") == tick != "500ms"
