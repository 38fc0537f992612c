"""The notebooks of ``examples/`` run in a Jupyter kernel, and what they compute holds.

Each notebook is executed top to bottom by nbclient in a fresh kernel whose
working folder is a temporary one (as the docs build runs them); then one more
cell, added here and not in the file, prints what the notebook computed as
JSON, and the test checks it against the theorems the notebook illustrates.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

#: What each notebook computed, printed as JSON by a cell run after its own.
REPORTS = {
    "paper.ipynb": """
import json
import numpy as np
saved = np.load(outcome.paths["result"])
print(json.dumps({
    "converged": outcome.converged,
    "slopes": slopes,
    "errors": errors.to_dict(orient="list"),
    "dt": errors.index.tolist(),
    "frame_is_npz": all(np.array_equal(frame[name].to_numpy().reshape(saved[name].shape), saved[name])
                        for name in saved.files if name not in ("time", "meta")),
    "time_is_npz": bool(np.array_equal(frame.index.to_numpy(), saved["time"])),
}))
""",
    "own_arms.ipynb": """
import json
print(json.dumps({
    "converged": outcome.converged,
    "violations": len(outcome.summary["stability_check"]["violations"]),
    "damping_derived": [all(entry["damping"]["derived"]) for entry in gains["robots"].values()],
    "edges_derived": [entry["derived"] for entry in gains["edges"].values()],
    "scalar_violations": len(scalar.summary["stability_check"]["violations"]),
    "scalar_error": scalar.result.max_formation_error(last_seconds=0.5),
    "derived_error": derived.result.max_formation_error(last_seconds=0.5),
    "unsaturated": unsaturated.status,
}))
""",
    "imperfect_world.ipynb": """
import json
print(json.dumps({
    "delays": delay.index.tolist(),
    "ratios": delay[[c for c in delay if "measured" in c]].to_numpy().tolist(),
    "errors": delay[["leader error (rad)", "formation error (rad)"]].to_numpy().tolist(),
    "statuses": table["status"].tolist(),
    "lossy_converged": lossy.converged,
}))
""",
    "study.ipynb": """
import json
print(json.dumps({
    "statuses": table["status"].tolist(),
    "slopes": {" ".join(key): value for key, value in slopes.items()},
    "instant_formation": table.loc[table["controller.propagation"] == "instant",
                                   "formation_errors.*.final_window_max"].tolist(),
    "starts": len(starts),
    "starts_converged": int(starts["converged"].sum()),
}))
""",
}


def execute(name: str, tmp_path: Path) -> dict:
    """Run ``examples/<name>`` in a fresh kernel (working folder ``tmp_path``), then its report cell."""
    notebook = nbformat.read(EXAMPLES / name, as_version=4)
    notebook.cells.append(nbformat.v4.new_code_cell(REPORTS[name]))
    client = nbclient.NotebookClient(
        notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    printed = "".join(output.get("text", "") for output in notebook.cells[-1].outputs if output.output_type == "stream")
    return json.loads(printed.strip().splitlines()[-1])


def test_every_notebook_is_checked_and_committed_without_outputs():
    found = sorted(path.name for path in EXAMPLES.glob("*.ipynb"))
    assert found == sorted(REPORTS), "a notebook without a check here, or a check without its notebook"
    for name in found:
        notebook = nbformat.read(EXAMPLES / name, as_version=4)
        nbformat.validate(notebook)
        for cell in notebook.cells:
            if cell.cell_type == "code":  # outputs come from running them (CI, the docs build), never stale
                assert not cell.outputs and cell.execution_count is None, (name, cell.source[:60])


def test_paper_notebook_errors_follow_theorem3(tmp_path):
    report = execute("paper.ipynb", tmp_path)
    assert report["converged"]
    assert report["frame_is_npz"] and report["time_is_npz"]  # to_frame() holds result.npz's numbers
    for name, slope in report["slopes"].items():
        assert 0.9 <= slope <= 1.1, (name, slope)  # errors ∝ Δt (Theorem 3)
    for name, values in report["errors"].items():
        ratios = [error / dt for error, dt in zip(values, report["dt"])]
        assert max(ratios) < 1.2 * min(ratios), (name, ratios)  # one constant c bounds every period
        assert values[report["dt"].index(1e-3)] < 1e-2  # at 1 ms: the bound tests/test_readme.py holds the paper to


def test_own_arms_notebook_derives_every_gain_and_converges(tmp_path):
    report = execute("own_arms.ipynb", tmp_path)
    assert report["converged"] and report["violations"] == 0
    assert all(report["damping_derived"]) and len(report["damping_derived"]) == 3
    assert all(report["edges_derived"]) and len(report["edges_derived"]) == 2
    assert report["scalar_violations"] >= 1  # one scalar damping breaks some joint's ZOH bound
    assert report["unsaturated"] == "diverged"
    assert report["scalar_error"] > 100 * report["derived_error"]


def test_imperfect_world_notebook_delays_follow_c_d_dt(tmp_path):
    report = execute("imperfect_world.ipynb", tmp_path)
    assert set(report["statuses"]) == {"completed"}
    for d, ratios, errors in zip(report["delays"], report["ratios"], report["errors"]):
        if d <= 10:  # Theorem 3's c·Δt read with d·Δt describes these delays
            assert all(0.8 <= ratio <= 1.2 for ratio in ratios), (d, ratios)
            assert max(errors) < 1e-2, (d, errors)
    assert report["lossy_converged"]


def test_study_notebook_fits_theorem3_and_converges_from_random_starts(tmp_path):
    report = execute("study.ipynb", tmp_path)
    assert report["statuses"] == ["completed"] * 18
    assert 0.9 <= report["slopes"]["delayed formation_errors.*.final_window_max"] <= 1.1
    assert 0.9 <= report["slopes"]["delayed leader_error.final_window_max"] <= 1.1
    assert report["instant_formation"] == [0.0] * 9  # identical arms that start in formation stay in it
    assert report["starts"] == 40 and report["starts_converged"] == 40


def test_study_client_listens_on_loopback_only_and_closes_with_its_client():
    psutil = pytest.importorskip("psutil")
    pytest.importorskip("distributed")
    import os

    from formation import notebook

    def listening() -> set:
        return {(c.laddr.ip, c.laddr.port) for c in psutil.Process(os.getpid()).net_connections() if c.status == "LISTEN"}

    before = listening()
    with notebook.study_client(threads=1) as client:
        assert client.submit(sum, [20, 22]).result() == 42
        opened = listening() - before
        assert opened, "the scheduler's and the worker's HTTP servers were expected"
        assert {ip for ip, _ in opened} == {"127.0.0.1"}, opened
    assert listening() - before == set()
