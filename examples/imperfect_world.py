"""The paper's Section VI in an imperfect world: errors against message delay, loss and mass error.

Runs scenarios/paper.yaml (10 s at 1 ms, the compiled loop) with

* ``message_delay`` d ∈ {0, 1, 2, 5, 10, 20} samples (0 is instant propagation, 1 is eq. 46),
  and 50, 100, 200, 500 to find where it breaks,
* ``loss`` p ∈ {0, 0.1, 0.3, 0.5} at the paper's one-sample delay,
* ``state_delay`` ∈ {1, 5, 20} samples and sensor noise σ_q ∈ {1e-4, 1e-3} rad (σ_v = 10 σ_q rad/s),
* every arm's plant ``mass_scale`` ∈ {1, 1.05, 1.2} (the controllers keep the URDF), and arm 3's alone,
* and the shipped scenarios/paper_lossy.yaml,

and prints a Markdown table of the leader error and the worst formation error
over the final second (max |·|, rad), whether both stay below 1e-2 rad, and
the errors Theorem 3's ``c·Δt`` bound predicts when a delay of d samples is
read as a sampling period of d·Δt: ``c`` is fitted on d = 1
(``c = e(1)/Δt``); the prediction for d samples is ``c·d·Δt``, for loss p the
mean age of the message used, ``1/(1 − p)`` samples. The ratio measured /
predicted says where that reading stops describing what is seen. Under loss the
mean age is the wrong reading: a second row uses the oldest message any child
used in the final second (1 + the longest run of losses there).

    python examples/imperfect_world.py            # the table (about 10 s)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from formation.compiled import CompiledFormation
from formation.imperfections import Imperfections, ModelError, Network, SensorModel, Sensing
from formation.scenario import build, load_scenario
from formation.shipped import SCENARIOS_DIR


def errors(built, world) -> tuple[float, float, str]:
    result = CompiledFormation(built.controller).run(built.settings, built.initial, imperfections=world)
    if not result.completed:
        return float("inf"), float("inf"), result.status
    leader = result.max_leader_error(1.0)
    formation = result.max_formation_error(last_seconds=1.0)
    return leader, formation, result.status


def _longest_loss(network: Network, settings) -> int:
    """The longest run of lost reference messages on any edge in the final second (samples)."""
    lost = network.draw(settings.samples + 1).message_lost
    window = lost[-int(round(1.0 / settings.control_period)) - 1 :]
    longest = 0
    for column in window.T:
        run = 0
        for value in column:
            run = run + 1 if value else 0
            longest = max(longest, run)
    return longest


def main() -> int:
    delayed = build(load_scenario(SCENARIOS_DIR / "paper.yaml"))
    instant_scenario = load_scenario(SCENARIOS_DIR / "paper.yaml")
    from dataclasses import replace

    instant = build(replace(instant_scenario, controller=replace(instant_scenario.controller, propagation="instant")))
    dt = delayed.settings.control_period
    E = len(delayed.graph.edges)
    rows = []

    def row(label, built, world, predicted_samples=None):
        leader, formation, status = errors(built, world)
        rows.append((label, leader, formation, status, predicted_samples))

    row("message_delay 0 (instant, Theorem 2)", instant, None)
    for d in (1, 2, 5, 10, 20, 50, 100, 200, 500):
        world = None if d == 1 else Imperfections(Network.uniform(E, message_delay=d))
        row(f"message_delay {d}" + (" (eq. 46, Theorem 3)" if d == 1 else ""), delayed, world, d)
    for p in (0.1, 0.3, 0.5):
        network = Network.uniform(E, message_delay=1, loss=p, seed=1)
        row(f"loss {p:g} (message_delay 1), mean age", delayed, Imperfections(network), 1 / (1 - p))
        rows.append((f"loss {p:g}, oldest message used in the final 1 s", *rows[-1][1:4], 1 + _longest_loss(network, delayed.settings)))
    for d in (1, 5, 20):
        row(f"state_delay {d} (message_delay 1)", delayed, Imperfections(Network.uniform(E, message_delay=1, state_delay=d)))
    for sigma in (1e-4, 1e-3):
        sensors = {name: SensorModel.make(2, q_noise=sigma, v_noise=10 * sigma) for name in delayed.graph.robot_names}
        row(f"sensor noise σ_q = {sigma:g} rad, σ_v = {10 * sigma:g} rad/s", delayed, Imperfections(sensing=Sensing(sensors, seed=1)))
    for scale in (1.05, 1.2):
        world = Imperfections(model_errors={name: ModelError(mass_scale=scale) for name in delayed.graph.robot_names})
        row(f"mass error {100 * (scale - 1):.0f} % (every arm)", delayed, world)
    for scale in (1.05, 1.2):
        row(f"mass error {100 * (scale - 1):.0f} % (arm 3 only)", delayed, Imperfections(model_errors={"3": ModelError(mass_scale=scale)}))
    lossy = build(load_scenario(SCENARIOS_DIR / "paper_lossy.yaml"))
    row("paper_lossy.yaml (delay 5, loss 0.2, encoder noise)", lossy, lossy.imperfections, 5 / (1 - 0.2))

    reference = next(r for r in rows if r[4] == 1)
    c_leader, c_formation = reference[1] / dt, reference[2] / dt
    print(f"paper.yaml, 10 s at {dt * 1e3:g} ms, compiled loop; errors: max over the final 1 s, rad")
    print(f"Theorem 3's constant fitted at message_delay 1: c = {c_leader:.3g} rad/s (leader), {c_formation:.3g} rad/s (formation)\n")
    print("| setting | leader error | formation error | < 1e-2 | predicted c·d·Δt (leader, formation) | measured / predicted |")
    print("| --- | --- | --- | --- | --- | --- |")
    for label, leader, formation, status, samples in rows:
        ok = "yes" if max(leader, formation) < 1e-2 else ("diverged" if status == "diverged" else "no")
        if samples is None or not np.isfinite(leader):
            predicted = ratio = "—"
        else:
            pl, pf = c_leader * samples * dt, c_formation * samples * dt
            predicted = f"{pl:.2e}, {pf:.2e}"
            ratio = f"{leader / pl:.2f}, {formation / pf:.2f}"
        shown = (f"{leader:.2e}", f"{formation:.2e}") if np.isfinite(leader) else (status, status)
        print(f"| {label} | {shown[0]} | {shown[1]} | {ok} | {predicted} | {ratio} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
