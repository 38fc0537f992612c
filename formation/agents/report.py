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
from dataclasses import replace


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
