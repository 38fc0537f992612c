"""A run's sizes, checked before anything is allocated: what the compiled loop's integers hold, memory, work.

Why here: a number the validator accepts must be one that runs. The loop
(``formation/_native.cpp``) holds its strides and delays in a C++ ``int``
(substeps per sample, ``record_every``, message and state delays) and its
sample indices in a ``long``; a run allocates its records, its reference and
its imperfections' draws for every sample before the first one. So a scenario
is refused, one line at the key that makes it too big, when

* an integer is past its C++ type, or a delay is longer than the run;
* the memory it needs, estimated from its sizes (:func:`run_memory`), is over
  ``FORMATION_MAX_MEMORY`` (default 4 GiB);
* its robots' integration steps (robots × samples × substeps) are over
  ``FORMATION_MAX_STEPS`` (default 10⁸: minutes of the compiled loop, hours of
  the per-robot path; the paper's 10 s is 5·10⁴).

Both limits are the machine's, not the scenario's (the same file may run on a
larger one), so they are environment variables, read when a scenario is
checked. When the file is read, the robots' joint counts are not known yet and
the memory is bounded from below (one joint per robot unless ``initial.q``
says more, one residual row per edge); :func:`check_built` checks the exact
estimate once the models are loaded, before the reference is resolved.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass

from .errors import ScenarioSizeError

#: The compiled loop's C++ ``int`` (substeps, ``record_every``, delays) and ``long`` (sample indices).
INT_MAX = 2**31 - 1
LONG_MAX = 2**63 - 1
#: Bytes a run may need, unless ``FORMATION_MAX_MEMORY`` says otherwise.
MAX_MEMORY = 4 << 30
#: Robot integration steps (robots × samples × substeps) a run may take, unless ``FORMATION_MAX_STEPS`` says otherwise.
MAX_STEPS = 10**8
#: The grid of a task-space (circle) reference's resolution, s (formation/task_reference.py).
TASK_GRID = 2e-3

_UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


def _limit(variable: str, default: float, *, memory: bool = False) -> float:
    """The limit in ``variable`` (``16G``, ``512M``, bytes; or a count such as ``1e10``), else ``default``."""
    text = os.environ.get(variable, "").strip()
    if not text:
        return default
    match = re.fullmatch(r"([0-9.]+(?:[eE][+-]?[0-9]+)?)\s*([KMGT]?)i?B?" if memory else r"([0-9.]+(?:[eE][+-]?[0-9]+)?)()", text, re.I)
    try:
        value = float(match.group(1)) * _UNITS[match.group(2).upper()] if match else -1.0
    except ValueError:
        value = -1.0
    if not value > 0:
        unit = " (bytes, or with K, M, G, T: 16G)" if memory else ""
        raise ScenarioSizeError(variable, "", f"expected a positive number{unit}, got {text!r}")
    return value


def _bytes(count: float) -> str:
    for unit, size in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20)):
        if count >= size:
            return f"{count / size:.3g} {unit}"
    return f"{count / 1024:.3g} KiB"


@dataclass(frozen=True)
class RunSizes:
    """What a run holds, in numbers of values: joints per robot, the leader's, residual rows per edge."""

    joints: tuple[int, ...]
    leader_joints: int
    edge_rows: tuple[int, ...]


def run_memory(scenario, sizes: RunSizes) -> float:
    """Bytes the run allocates before its first sample (float64 and int64 throughout), an estimate from above.

    Per sample: its time and the leader's reference ``(q, q̇, q̈)``; the network's
    loss draws (three per edge) and the sensors' noise (two per joint, twice:
    drawn, then stacked). Per recorded sample (``record_every``): the states
    and torques (three per joint) and the residuals twice (the loop's records,
    and the copies the result makes when it is summarised and saved), V
    (regulation), the measured states (sensing), the result's time, reference
    and leader errors, and the configurations a third time. The delay lines (the longest delay + 1 samples of every
    state), and a circle's resolution grid (four values per leader joint every
    2 ms). Measured peaks of ``formation-run`` (``paper`` for 400 s,
    ``paper_lossy`` 400 s, ``ur5_pandas`` 200 s: their growth from a 1 s run) stay below this (tests/test_run_sizes.py).
    """
    sim = scenario.simulation
    samples = sim.duration / sim.control_period
    records = samples / sim.record_every + 1
    joints, leader = sum(sizes.joints), sizes.leader_joints
    network, sensing = _network(scenario), _sensing(scenario)
    per_sample = 1 + 3 * leader + (3 * len(sizes.edge_rows) if network else 0) + (4 * joints if sensing else 0)
    # the states, torques and residuals twice, and the configurations once more: the measured peaks of runs
    # with records of q (nq) and v (nv) per robot exceed the count without that copy
    per_record = 4 + 2 * (3 * joints + sum(sizes.edge_rows)) + joints + (2 * joints if sensing else 0) + 4 * leader
    delays = max(_delays(scenario), default=0)
    grid = 4 * leader * (sim.duration / TASK_GRID + 1) if scenario.reference.kind in ("circle", "frame_waypoints") else 0.0
    return 8.0 * ((samples + 1) * per_sample + records * per_record + 2 * (delays + 1) * 2 * joints + grid)


def _network(scenario) -> bool:
    return scenario.network is not None or any(e.network for e in scenario.edges)


def _sensing(scenario) -> bool:
    return scenario.sensing is not None or any(r.sensing for r in scenario.robots)


def _delays(scenario) -> list[int]:
    values = []
    for source in [scenario.network] + [e.network for e in scenario.edges]:
        for name in ("message_delay", "state_delay"):
            value = getattr(source, name, None) if source is not None else None
            if value is not None:
                values.append(value)
    return values


def _delay_places(scenario) -> list[tuple[str, int]]:
    places = []
    for where, source in [("network", scenario.network)] + [(f"edges[{k}].network", e.network) for k, e in enumerate(scenario.edges)]:
        for name in ("message_delay", "state_delay"):
            value = getattr(source, name, None) if source is not None else None
            if value is not None:
                places.append((f"{where}.{name}", value))
    return places


def _culprit(scenario, keys: Sequence[str], duration_key: str | None) -> str:
    """The key that pushes the run furthest past a typical one (10 s at 1 ms, one integration step per sample)."""
    sim = scenario.simulation
    factors = {
        "duration": sim.duration / 10.0,
        "control_period": 1e-3 / sim.control_period,
        "integration_step": sim.substeps if math.isfinite(sim.control_period / sim.step) else math.inf,
    }
    worst = max(keys, key=lambda k: factors[k])
    return duration_key if worst == "duration" and duration_key else f"simulation.{worst}"


def lower_bounds(scenario) -> RunSizes:
    """The least sizes the file allows before the models are loaded (joints: ``initial.q``'s length, else 1)."""
    joints = tuple(len(r.q0) if r.q0 else 1 for r in scenario.robots)
    return RunSizes(joints, joints[scenario.robot_index(scenario.leader)], (1,) * len(scenario.edges))


def check_sizes(scenario, sizes: RunSizes | None = None, *, duration_key: str | None = None) -> None:
    """Refuse a run whose integers, memory or work cannot be held (:class:`ScenarioSizeError` at the key at fault).

    ``sizes``: the robots' real sizes (from their models); without them, the
    least the file allows (:func:`lower_bounds`). ``duration_key``: where the
    duration came from, when not the file (``--duration``).
    """
    sim = scenario.simulation

    def refuse(path: str, detail: str) -> None:
        error = scenario.error(path, detail)
        raise ScenarioSizeError(error.file, error.path, error.detail, error.line)

    if sim.record_every > INT_MAX:
        refuse("simulation.record_every", f"expected at most {INT_MAX} (the compiled loop's int), got {sim.record_every}")
    samples, substeps = sim.duration / sim.control_period, sim.control_period / sim.step
    if not substeps <= INT_MAX:
        refuse("simulation.integration_step", f"{substeps:.4g} integration steps per control period; expected at most {INT_MAX} (the compiled loop's int)")
    if not samples <= LONG_MAX:
        count = f"{samples:.4g} samples" if math.isfinite(samples) else "too many samples to count"
        refuse(_culprit(scenario, ("duration", "control_period"), duration_key),
               f"a duration of {sim.duration:g} s at a control period of {sim.control_period:g} s is {count}, more than the compiled "
               f"loop's sample counter (a 64-bit integer) holds ({LONG_MAX})")
    run = int(round(samples))
    for where, delay in _delay_places(scenario):
        if delay > min(run, INT_MAX):
            why = f"the run has {run} samples" + (f" ({duration_key} {sim.duration:g} s)" if duration_key else "")
            refuse(where, f"a delay of {delay} samples is longer than the run; expected at most {min(run, INT_MAX)} ({why})")
    known = sizes is not None
    memory, limit = run_memory(scenario, sizes or lower_bounds(scenario)), _limit("FORMATION_MAX_MEMORY", MAX_MEMORY, memory=True)
    if memory > limit:
        refuse(_culprit(scenario, ("duration", "control_period"), duration_key),
               f"the run needs {'about' if known else 'at least'} {_bytes(memory)} of memory ({samples:.4g} samples of "
               f"{len(scenario.robots)} robots, every {sim.record_every} recorded), over the limit of {_bytes(limit)} "
               "(set FORMATION_MAX_MEMORY, e.g. 16G, to raise it; a larger simulation.record_every records fewer samples)")
    robots = len(scenario.robots)
    steps, limit = robots * samples * round(substeps), _limit("FORMATION_MAX_STEPS", MAX_STEPS)
    if steps > limit:
        refuse(_culprit(scenario, ("duration", "control_period", "integration_step"), duration_key),
               f"the run takes {steps:.4g} integration steps of its robots ({robots} robots × {samples:.4g} samples × "
               f"{round(substeps)} steps of {sim.step:g} s), over the limit of {limit:.4g} (set FORMATION_MAX_STEPS to raise it)")


def check_built(scenario, robots: dict, edges: Sequence) -> None:
    """:func:`check_sizes` with the loaded models' sizes (``robots`` by name; ``edges``: the graph's, with constraints)."""
    by_name = dict(robots)
    rows = tuple(e.constraint.dimension(by_name[e.i], by_name[e.j]) for e in edges)
    joints = tuple(by_name[r.name].n for r in scenario.robots)
    check_sizes(scenario, RunSizes(joints, by_name[scenario.leader].n, rows))
