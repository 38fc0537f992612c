"""A study's folder: ``rows.jsonl`` (each row as it arrives), ``results.parquet`` and ``study.json``.

``rows.jsonl`` is the record that nothing is lost by: one JSON line per
finished run, appended and flushed the moment its result reaches the client
(with the other runs of its batch), keyed by the point's scenario hash. A
rerun into the same folder reads it and runs only the points without a row;
Ctrl-C or a killed client leaves it complete up to the last batch that
returned (a line cut short by a kill is skipped).
``results.parquet`` is the table made from it for the current study, one row
per point, written at the end and on Ctrl-C (or SIGTERM, SIGHUP), and
``study.json`` with it (:func:`finish_folder`); each is written whole, and a
stop signal that comes while they are written waits until they are.
"""

from __future__ import annotations

import functools
import json
import math
import platform
import sys
import time
from collections.abc import Iterable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..atomic import atomic_path
from ..json_values import strict_json
from ..signals import held
from .errors import StudyError

ROWS = "rows.jsonl"
RESULTS = "results.parquet"
STUDY_JSON = "study.json"

#: Row statuses a rerun does not repeat (a lost run, whose worker died too often, is run again).
FINAL_STATUSES = ("completed", "diverged", "interrupted", "error")


class RowStore:
    """The rows of a study folder, by key; :meth:`add` appends one to ``rows.jsonl`` at once."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / ROWS
        self.rows: dict[str, dict] = {}
        if self.path.exists():
            with self.path.open("r", encoding="utf-8") as stream:
                for line in stream:
                    try:
                        row = json.loads(line)
                    except json.JSONDecodeError:
                        continue  # the last line of a killed client, cut short
                    if isinstance(row, dict) and "key" in row and row.get("status") in FINAL_STATUSES:
                        self.rows[row["key"]] = row
        self._stream = None

    def __contains__(self, key: str) -> bool:
        return key in self.rows

    def add(self, row: dict) -> bool:
        """Keep ``row`` and append it to ``rows.jsonl``, flushed: in the kernel's hands, it survives a kill
        of this process (not a power cut: an fsync per row cost more than the run's own overhead).

        Returns whether it was kept: a lost run is not (it stays missing, so that
        a rerun runs it), nor a second row of a key that has one (one line per point).
        """
        if row.get("status") not in FINAL_STATUSES or row["key"] in self.rows:
            return False
        self.rows[row["key"]] = row
        if self._stream is None:
            self._stream = self.path.open("a", encoding="utf-8")
        self._stream.write(json.dumps(_plain(row), allow_nan=True) + "\n")
        self._stream.flush()
        return True

    def close(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None


def open_store(out_dir: Path) -> RowStore:
    """The rows of the study folder ``out_dir`` (made if it does not exist).

    Raises:
        StudyError: ``out_dir`` is a file, or cannot be made or read.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise StudyError(str(out_dir), "", "the study folder exists and is not a directory; expected a folder (--out)")
    try:
        return RowStore(out_dir)
    except OSError as error:
        raise StudyError(str(out_dir), "", f"cannot use the study folder: {error}") from None


def make_table(entries: Iterable[tuple[dict, dict | None]], varied: Iterable[str], metrics: Iterable[str], extra: Iterable[str] = ()):
    """The results table: one row per ``(point columns, row or None)``; missing rows have status ``missing``.

    Columns: ``index``, ``sample`` or ``trial`` when present, the varied keys
    (by their dotted paths), ``extra``, the metrics, ``status``, ``converged``,
    ``wall_time``, ``reason``, ``key`` (the point's scenario hash), ``worker``.
    """
    import pandas as pd

    varied, metrics, extra = list(varied), list(metrics), list(extra)
    records = []
    for columns, row in entries:
        record = dict(columns)
        if row is None:
            record.update(status="missing", converged=False, wall_time=math.nan, reason="not run (interrupted)")
            record.update({m: math.nan for m in metrics})
        else:
            record.update({k: v for k, v in row.items() if k != "key"})
            record["key"] = row["key"]
        records.append(record)
    leading = [c for c in ("index", "sample", "trial") if any(c in r for r in records)]
    order = leading + varied + extra + metrics + ["status", "converged", "wall_time", "reason", "key", "worker"]
    frame = pd.DataFrame.from_records(records, columns=order) if records else pd.DataFrame(columns=order)
    for metric in metrics:
        if frame[metric].map(lambda v: isinstance(v, (bool, str))).any():
            continue
        frame[metric] = pd.to_numeric(frame[metric], errors="coerce")
    frame["converged"] = frame["converged"].astype(bool)
    frame["wall_time"] = pd.to_numeric(frame["wall_time"], errors="coerce")
    frame["reason"] = frame["reason"].fillna("").astype(str)
    return frame


def write_table(frame, folder: str | Path) -> Path:
    """``results.parquet`` (written whole, then renamed: never a half-written table)."""
    path = Path(folder) / RESULTS
    with atomic_path(path) as partial:
        frame.to_parquet(partial, index=False)
    return path


def read_table(folder: str | Path):
    """``results.parquet`` of a study folder as a DataFrame."""
    import pandas as pd

    return pd.read_parquet(Path(folder) / RESULTS)


@functools.lru_cache(maxsize=1)
def _versions() -> tuple[tuple[str, str], ...]:
    return tuple(_read_versions().items())


def versions() -> dict[str, str]:
    """The versions a study ran with: Python, the platform and each library that shapes its numbers.

    Read once per process (about 20 ms of package metadata: a study's fixed cost, paid again by every study of a process otherwise).
    """
    return dict(_versions())


def _read_versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in ("formation", "pin", "numpy", "dask", "distributed", "pandas", "pyarrow", "optuna"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    try:
        from ..native import native_available

        out["compiled_fast_path"] = "yes" if native_available() else "no (the per-robot path)"
    except ImportError:  # pragma: no cover
        pass
    return out


def write_study_json(folder: str | Path, record: dict) -> Path:
    """``study.json``: the study as read, its seed, versions, timings and counts (strict JSON)."""
    path = Path(folder) / STUDY_JSON
    with atomic_path(path) as partial:
        partial.write_text(json.dumps(_plain(record), indent=2, allow_nan=False, default=str) + "\n", encoding="utf-8")
    return path


def _plain(value: Any) -> Any:
    """JSON-able values; non-finite floats become ``null`` in study.json, NaN stays NaN in rows.jsonl."""
    if isinstance(value, float):
        return value
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


finite = strict_json  # non-finite floats → None (study.json), as in summary.json


def finish_folder(spec, base, frame, out_dir: Path, report, timings: dict, started: float, note, extra: dict | None = None,
                  figures_ahead=None) -> None:
    """``results.parquet``, the figures and ``study.json`` of study ``spec`` on ``base``
    (a :class:`formation.study.points.BaseScenario`), from the table ``frame``; ``report``
    (a :class:`formation.study.run.StudyReport`) gets the fits and the record. ``figures_ahead``:
    the :class:`~formation.study.figures.FiguresAhead` the figures are drawn in, if any.

    Also after a stop signal, with what was finished; one that comes meanwhile waits until the
    files are written (:func:`formation.signals.held`).
    """
    with held():
        _finish(spec, base, frame, out_dir, report, timings, started, note, extra, figures_ahead)


def _finish(spec, base, frame, out_dir: Path, report, timings: dict, started: float, note, extra: dict | None, figures_ahead) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    write_table(frame, out_dir)
    fits: list = []
    if spec.figures and len(frame):
        from .figures import draw_figures

        try:
            written, fits = draw_figures(frame, spec.figures, out_dir, figures_ahead.take() if figures_ahead is not None else None)
            for path in written:
                note(f"figure {path}")
        except (ImportError, OSError, ValueError, RuntimeError) as error:  # the table is what matters
            note(f"figures not drawn: {error}")
    report.fits = fits
    counts = frame["status"].value_counts().to_dict() if len(frame) else {}
    run_times = frame["wall_time"].dropna()
    record = {
        "study": spec.document,
        "name": spec.name,
        "study_file": str(spec.file) if spec.file else None,
        "scenario_file": str(base.file),
        "seed": spec.seed,
        "points": int(len(frame)),
        "statuses": {str(k): int(v) for k, v in counts.items()},
        "converged": int(frame["converged"].sum()) if len(frame) else 0,
        "converged_share": float(frame["converged"].mean()) if len(frame) else None,
        "reused_rows": report.reused,
        "ran": report.ran,
        "interrupted": report.interrupted,
        "fits": fits,
        "versions": versions(),
        "timings": {
            "started": datetime.fromtimestamp(started, timezone.utc).isoformat(),
            "finished": datetime.now(timezone.utc).isoformat(),
            "wall_time": time.time() - started,
            "cluster_start": timings.get("cluster_start"),
            "runs_wall": timings.get("runs_wall"),
            "run_time_sum": float(run_times.sum()) if len(run_times) else 0.0,
            "run_time_mean": float(run_times.mean()) if len(run_times) else None,
        },
    }
    if extra:
        record.update(extra)
    report.record = finite(record)
    write_study_json(out_dir, report.record)
