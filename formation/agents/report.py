"""What ``formation-agents`` prints after a run: the transport's table, and the comparison ``--compare`` asks for.

:func:`comparison_table` answers the question of docs/agents.md, *does the
simulated world predict the real one?*: it runs the scenario in-process with
``network:`` delays equal to the real-time run's measured median ages (in
samples, per edge), and beside both errors puts Theorem 3's prediction,
errors ∝ the delay: the in-process error at one sample's delay (eq. 46),
scaled by the measured delay.
"""

from __future__ import annotations

import math


def _number(value, unit: str = "", digits: int = 0) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}{unit}"


def transport_table(summary: dict) -> str:
    """Per directed edge, the messages' ages (median, p99, max; samples and µs); per agent, misses and CPU."""
    agents = summary.get("agents") or {}
    rows = [f"transport  {agents.get('transport', '?')}, {agents.get('clock', '?')} clock, "
            f"period {agents.get('control_period_us', 0):g} µs"]
    messages = agents.get("messages") or {}
    if messages:
        width = max(len(name) for name in messages)
        rows.append(f"{'message':{width}}  {'age, samples':>22}  {'age, µs':>28}")
        rows.append(f"{'':{width}}  {'median':>6} {'p99':>7} {'max':>7}  {'median':>8} {'p99':>9} {'max':>9}")
        for name, stats in messages.items():
            s, u = stats["samples"], stats["us"]
            rows.append(
                f"{name:{width}}  {_number(s['median'], digits=1):>6} {_number(s['p99'], digits=1):>7} "
                f"{_number(s['max'], digits=0):>7}  {_number(u['median'], digits=0):>8} {_number(u['p99'], digits=0):>9} "
                f"{_number(u['max'], digits=0):>9}"
            )
    robots = agents.get("robots") or {}
    if robots:
        rows.append("")
        width = max(len(name) for name in robots)
        rows.append(f"{'agent':{width}}  {'samples':>8}  {'deadline misses':>16}  {'busy µs p99':>11}  {'CPU':>6}  host")
        for name, info in robots.items():
            cpu = info.get("cpu_fraction")
            misses = f"{info['deadline_misses']} ({100 * info['miss_fraction']:.2f} %)"
            rows.append(
                f"{name:{width}}  {info['samples']:>8}  {misses:>16}  {_number(info['busy_us']['p99']):>11}  "
                f"{_number(None if cpu is None else 100 * cpu, ' %'):>6}  {info.get('host') or '?'}"
            )
    for name, info in (agents.get("lost") or {}).items():
        noticed = ", ".join(
            f"{other} at sample {seen['sample']} after {seen['silence_s']:.2f} s" for other, seen in info["noticed_by"].items()
        )
        rows.append(f"lost       {name}: {info['how']}, last sample {info['last_sample']}; noticed by {noticed or 'nobody'}")
    return "\n".join(rows)


def measured_network(built, summary: dict):
    """A :class:`~formation.imperfections.Network` whose delays are the run's median message ages, in samples.

    Per edge: ``state_delay`` the rounded median age of the state messages both ways,
    ``message_delay`` (tracking) that of the parent's reference messages; no loss.
    """
    import numpy as np

    from ..imperfections import LinkSettings, Network

    graph, controller = built.graph, built.controller
    messages = summary["agents"]["messages"]

    def median(key: str) -> float | None:
        stats = messages.get(key, {}).get("samples", {})
        return stats.get("median")

    links = []
    for edge in graph.edges:
        states = [m for m in (median(f"state {edge.i}->{edge.j}"), median(f"state {edge.j}->{edge.i}")) if m is not None]
        state_delay = int(round(float(np.median(states)))) if states else 0
        message_delay = 0
        if controller.propagates_reference:
            parent, child = (edge.i, edge.j) if graph.parent(edge.j) == edge.i else (edge.j, edge.i)
            measured = median(f"reference {parent}->{child}")
            message_delay = int(round(measured)) if measured is not None else controller.message_delay
        links.append(LinkSettings(message_delay=max(message_delay, 0), state_delay=max(state_delay, 0)))
    return Network(tuple(links))


def comparison_table(scenario_path, outcome, *, duration=None) -> str:
    """The real-time run's errors, an in-process run with its measured delays, and Theorem 3's ``c·τ``."""
    from dataclasses import replace as replace_field

    from ..imperfections import Imperfections
    from ..scenario import build, load_scenario
    from .agent import effective_world
    from .output import simulate_built

    summary = outcome.summary
    if summary["agents"]["clock"] != "realtime":
        return "compare: nothing to compare: a lockstep run is the in-process run (tests/test_agents.py)"
    scenario = load_scenario(scenario_path)
    if duration is not None:
        scenario = scenario.with_duration(duration)
    built = build(scenario)
    world = effective_world(built)
    network = measured_network(built, summary)
    perturbed = Imperfections(
        network=network, sensing=world.sensing if world else None, model_errors=world.model_errors if world else {}
    )
    window = scenario.outputs.final_window
    dt = built.settings.control_period
    measured = simulate_built(replace_field(built, imperfections=perturbed))
    nominal = simulate_built(built)  # the scenario's own world: eq. 46's one-sample delay for the paper
    real = outcome.result
    delayed = built.controller.propagates_reference and built.controller.message_delay == 1 and world is None
    rows = [
        f"does the simulated world predict the real one? max |error| over the final {window:g} s",
        f"{'':12}  {'real time':>11}  {'in-process, measured delays':>28}  {'Theorem 3, c·τ':>15}",
    ]
    for label, key in [(f"leader {real.leader}", None)] + [(f"edge {e}", e) for e in real.edge_names]:
        if key is None:
            values = [r.max_leader_error(window) for r in (real, measured)]
            predicted = None
        else:
            values = [r.max_formation_error(key, window) for r in (real, measured)]
            predicted = None
            if delayed:
                k = real.edge_names.index(key)
                edge = built.graph.edges[k]
                child = edge.j if built.graph.parent(edge.j) == edge.i else edge.i
                parent = built.graph.parent(child)
                age = summary["agents"]["messages"].get(f"reference {parent}->{child}", {}).get("us", {}).get("median")
                if age is not None:  # c from the in-process run at one sample's delay, Δt; τ the measured age
                    predicted = nominal.max_formation_error(key, window) * (age * 1e-6) / dt
        rows.append(
            f"{label:12}  {values[0]:>11.3e}  {values[1]:>28.3e}  "
            f"{'-' if predicted is None else f'{predicted:.3e}':>15}"
        )
    delays = ", ".join(
        f"{edge.name}: state {link.state_delay}, message {link.message_delay}"
        for edge, link in zip(built.graph.edges, network.links)
    )
    rows.append(f"in-process network (samples of {dt * 1e3:g} ms, the measured median ages): {delays}")
    if delayed:
        rows.append("Theorem 3: c from the in-process run at one sample's delay (eq. 46), c·τ with τ the measured median age")
    return "\n".join(rows)
