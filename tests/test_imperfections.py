"""The imperfect world: network delays and losses, sensor noise, model error.

What is checked:

* eq. 46 is the special case ``propagation: instant`` + ``message_delay: 1``
  (to 1e-12, both engines), and ideal settings written out are bit-identical to
  no settings at all;
* the per-robot reference path and the compiled loop agree to 1e-9 with each
  imperfection on its own and all together, on joint-space and task-space teams
  (frame positions, and a frame pose);
* the definitions: a delivered message or state is the one sent ``d`` samples
  earlier, or the last one received when lost (against a direct evaluation of
  the definition on the same draws); measurements are ``Q(q + n)`` with the
  recorded noise; a payload changes the plant's gravity torque by exactly
  ``−m Jᵀ g`` (finite differences of the payload's position); friction keeps
  Theorem 1's Lyapunov function non-increasing (it only dissipates);
* determinism per seed; the summary and the figures say what was perturbed.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from formation import (
    Edge,
    FormationGraph,
    FormationRegulation,
    JointSynchronization,
    SimulationSettings,
    initial_states,
    simulate,
)
from formation.compiled import CompiledFormation
from formation.imperfections import (
    Delivery,
    Imperfections,
    LinkSettings,
    ModelError,
    Network,
    Payload,
    SensorModel,
    Sensing,
    perturbation_label,
)
from formation.paper import planar_arms
from formation.robot import WORLD_GRAVITY
from formation.runner import run_scenario
from formation.scenario import load_scenario, parse_scenario
from formation.scenario.build import build
from formation.shipped import SCENARIOS_DIR

from conftest import require_native_backend

PAPER = SCENARIOS_DIR / "paper.yaml"
UR5_PANDAS = SCENARIOS_DIR / "ur5_pandas.yaml"
REGULATION = SCENARIOS_DIR / "regulation.yaml"
PANDA_XARM7 = SCENARIOS_DIR / "panda_xarm7_pose.yaml"  # one frame_pose edge


def _scenario(path: Path, duration: float, **sections):
    """A shipped scenario with its YAML sections replaced or added (``controller`` merged)."""
    document = yaml.safe_load(path.read_text())
    for key, value in sections.items():
        if key == "controller":
            document["controller"] = {**document["controller"], **value}
        elif key == "edges":
            for edge, extra in zip(document["edges"], value):
                edge.update(extra)
        else:
            document[key] = value
    document["simulation"]["duration"] = duration
    return parse_scenario(yaml.safe_dump(document), path)


def _max_difference(a, b) -> float:
    worst = 0.0
    for table_a, table_b in ((a.q, b.q), (a.v, b.v), (a.u, b.u), (a.residual, b.residual)):
        for key in table_a:
            worst = max(worst, float(np.max(np.abs(table_a[key] - table_b[key]))))
    return worst


def _identical(a, b) -> bool:
    tables = ((a.q, b.q), (a.v, b.v), (a.u, b.u), (a.residual, b.residual))
    return all(np.array_equal(ta[k], tb[k]) for ta, tb in tables for k in ta) and np.array_equal(a.time, b.time)


def _both(built, imperfections=None):
    """(reference, compiled) runs of a built scenario."""
    require_native_backend()
    world = built.imperfections if imperfections is None else imperfections
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # singularity warnings of the redundant Pandas
        reference = simulate(built.controller, built.settings, built.initial, imperfections=world)
        compiled = CompiledFormation(built.controller).run(built.settings, built.initial, imperfections=world)
    return reference, compiled


# -- eq. 46 as a special case; ideal settings change nothing --------------------------------


def test_eq46_is_instant_propagation_with_a_one_sample_message_delay():
    delayed = build(_scenario(PAPER, 0.5))
    instant = build(_scenario(PAPER, 0.5, controller={"propagation": "instant"}, network={"message_delay": 1}))
    assert type(delayed.controller).__name__ == "DelayedFormationTracking"
    assert type(instant.controller).__name__ == "FormationTracking"
    assert instant.imperfections.network.message_delays.tolist() == [1, 1, 1, 1]
    ref_delayed, fast_delayed = _both(delayed)
    ref_instant, fast_instant = _both(instant)
    assert _max_difference(ref_delayed, ref_instant) <= 1e-12
    assert _max_difference(fast_delayed, fast_instant) <= 1e-12
    # and it is not trivially so: instant propagation proper differs
    proper = build(_scenario(PAPER, 0.5, controller={"propagation": "instant"}))
    assert _max_difference(ref_delayed, simulate(proper.controller, proper.settings, proper.initial)) > 1e-6


IDEAL_SECTIONS = {
    "network": {"message_delay": 1, "state_delay": 0, "loss": 0.0, "seed": 7},
    "sensing": {"q_noise": 0.0, "v_noise": 0, "q_resolution": 0, "seed": 3},
}


@pytest.mark.parametrize("engine", ["reference", "fast"])
def test_ideal_settings_written_out_are_bit_identical(engine, tmp_path):
    if engine == "fast":
        require_native_backend()
    plain = _scenario(PAPER, 0.3)
    document = yaml.safe_load(PAPER.read_text())
    document.update(IDEAL_SECTIONS)
    for robot in document["robots"]:
        robot["model_error"] = {"mass_scale": 1.0, "viscous_friction": 0.0, "coulomb_friction": [0, 0]}
        robot["sensing"] = {"q_noise": 0.0}
    for edge in document["edges"]:
        edge["network"] = {"loss": 0.0}
    document["simulation"]["duration"] = 0.3
    ideal = parse_scenario(yaml.safe_dump(document), PAPER)
    assert build(ideal).imperfections is not None  # the keys were read ...
    a = run_scenario(plain, tmp_path / "plain", figures=False, engine=engine)
    b = run_scenario(ideal, tmp_path / "ideal", figures=False, engine=engine)
    assert _identical(a.result, b.result)  # ... and change nothing, bit for bit
    assert b.summary["perturbed"] is False and b.summary["imperfections"] == {}
    assert b.result.measured_q is None


# -- reference path == compiled path ---------------------------------------------------------


def _cases(built) -> dict[str, Imperfections]:
    graph = built.graph
    E, names = len(graph.edges), graph.robot_names
    tracking = built.controller.propagates_reference
    delay = 3 if tracking else 0
    sensing = Sensing(
        {name: SensorModel.make(graph.robots[name].n, q_noise=2e-4, v_noise=2e-3, q_resolution=1e-4) for name in names},
        seed=11,
    )
    last = names[-1]
    frames = [f for f in graph.robots[last].frame_names if graph.robots[last].model.frames[graph.robots[last].frame_id(f)].parentJoint > 0]
    errors = {
        last: ModelError(
            mass_scale=1.15,
            payload=Payload(frames[-1], 0.7, [0.01, 0.0, 0.03], [1e-3, 2e-3, 1e-3]),
            viscous_friction=0.2,
            coulomb_friction=0.05,
        )
    }
    mixed = Network(
        tuple(LinkSettings(delay + (e % 2) if tracking else 0, e % 3, 0.25 if e % 2 else 0.1) for e in range(E)), seed=5
    )
    return {
        "message_delay": Imperfections(Network.uniform(E, message_delay=delay)),
        "loss": Imperfections(Network.uniform(E, message_delay=max(delay, 0), loss=0.3, seed=4)),
        "state_delay": Imperfections(Network.uniform(E, state_delay=2)),
        "per_edge_network": Imperfections(mixed),
        "sensing": Imperfections(sensing=sensing),
        "model_error": Imperfections(model_errors=errors),
        "all": Imperfections(mixed, sensing, errors),
    }


@pytest.fixture(
    scope="module",
    params=[("paper", PAPER, 0.3), ("ur5_pandas", UR5_PANDAS, 0.06), ("regulation", REGULATION, 0.3),
            ("panda_xarm7_pose", PANDA_XARM7, 0.1)],
    ids=lambda p: p[0],
)
def team(request):
    _, path, duration = request.param
    return build(load_scenario(path).with_duration(duration))


@pytest.mark.parametrize("case", ["message_delay", "loss", "state_delay", "per_edge_network", "sensing", "model_error", "all"])
def test_reference_and_compiled_paths_agree(team, case):
    if case == "message_delay" and not team.controller.propagates_reference:
        pytest.skip("regulation sends no reference messages (its message_delay is refused)")
    world = _cases(team)[case]
    reference, compiled = _both(team, world)
    assert reference.status == compiled.status == "completed"
    assert _max_difference(reference, compiled) <= 1e-9
    # the imperfection did change the run (else the comparison proves little)
    ideal = CompiledFormation(team.controller).run(team.settings, team.initial)
    assert _max_difference(ideal, compiled) > 1e-9
    if world.sensing is not None:
        for name in team.graph.robot_names:
            np.testing.assert_allclose(compiled.measured_q[name], reference.measured_q[name], rtol=0, atol=1e-9)
            np.testing.assert_allclose(compiled.measured_v[name], reference.measured_v[name], rtol=0, atol=1e-9)
    assert compiled.perturbed == reference.perturbed != {}
    if team.controller.lyapunov(team.initial, 0.0) is not None:
        np.testing.assert_allclose(compiled.lyapunov, reference.lyapunov, rtol=1e-9, atol=1e-9)


def test_compiled_records_the_true_residuals_not_the_measured_ones(team):
    """The residual recorded is ``f(q_i, q_j)`` of the true states, whatever the laws saw."""
    world = _cases(team)["all"]
    _, compiled = _both(team, world)
    graph = team.graph
    for k in (0, len(compiled.time) // 2, len(compiled.time) - 1):
        for index, edge in enumerate(graph.edges):
            robot_i, robot_j = graph.edge_robots(index)
            expected = edge.constraint.residual(robot_i, compiled.q[edge.i][k], robot_j, compiled.q[edge.j][k])
            np.testing.assert_allclose(compiled.residual[edge.name][k], expected, rtol=0, atol=1e-12)


# -- the definitions, evaluated directly -------------------------------------------------------


def test_delivery_follows_its_definition():
    """Delivered = sent d samples earlier (the first before that), or the last received when lost."""
    graph = FormationGraph(planar_arms(3), [Edge("1", "2", JointSynchronization(), 1.0), Edge("2", "3", JointSynchronization(), 1.0)], "1")
    network = Network((LinkSettings(3, 2, 0.4), LinkSettings(0, 5, 0.6)), seed=9)
    samples = 60
    draws = network.draw(samples)
    assert not draws.message_lost[0].any() and not draws.state_lost[0].any()
    assert 0.2 < draws.state_lost[1:, 1].mean() < 0.9  # the draws follow the losses
    delivery = Delivery(graph, network, draws)
    # states and messages tagged by (robot, sample) so that what arrives says where it came from
    for k in range(samples):
        measured = {name: (name, k) for name in graph.robot_names}
        delivery.begin(k, measured)
        for e, edge in enumerate(graph.edges):
            for side, receiver, sender in ((0, edge.i, edge.j), (1, edge.j, edge.i)):
                got = delivery.neighbour_states(receiver)[e]
                last = max(j for j in range(k + 1) if j == 0 or not draws.state_lost[j, e, side])
                assert got == (sender, max(last - network.links[e].state_delay, 0)), (k, e, side)
        for name in graph.order:
            parent = graph.parent(name)
            if parent is not None:
                e = graph.parent_incidence(name).edge
                got = delivery.message(name, parent, e)
                last = max(j for j in range(k + 1) if j == 0 or not draws.message_lost[j, e])
                assert got == ("message", parent, max(last - network.links[e].message_delay, 0)), (k, name)
            delivery.sent(name, ("message", name, k))


def test_measurements_are_the_quantised_noisy_state():
    built = build(_scenario(PAPER, 0.2, sensing={"q_noise": 3e-4, "v_noise": 1e-3, "q_resolution": 2e-4, "seed": 4}))
    reference, compiled = _both(built)
    sensing = built.imperfections.sensing
    sizes = {name: robot.n for name, robot in built.graph.robots.items()}
    noise = sensing.draw(built.graph.robot_names, sizes, built.settings.samples + 1)
    for result in (reference, compiled):
        for name in built.graph.robot_names:
            expected_q = 2e-4 * np.round((result.q[name] + noise[name].q) / 2e-4)
            np.testing.assert_allclose(result.measured_q[name], expected_q, rtol=0, atol=1e-15)
            np.testing.assert_allclose(result.measured_v[name], result.v[name] + noise[name].v, rtol=0, atol=1e-15)
            steps = result.measured_q[name] / 2e-4
            assert np.max(np.abs(steps - np.round(steps))) < 1e-6  # on the encoder's grid
            assert np.std(result.measured_v[name] - result.v[name]) == pytest.approx(1e-3, rel=0.15)


def test_payload_adds_exactly_its_gravity_torque(rng):
    """G_plant(q) − G_model(q) = −m J_cᵀ g, J_c the Jacobian of the payload's centre (finite differences)."""
    built = build(load_scenario(UR5_PANDAS).with_duration(0.01))
    robot = built.graph.robots["panda_a"]
    com = np.array([0.02, -0.01, 0.05])
    error = ModelError(payload=Payload("panda_hand_tcp", 1.3, com, [2e-3, 1e-3, 3e-3]))
    plant = error.plant(robot)
    import pinocchio as pin

    assert pin.computeTotalMass(plant.model) == pytest.approx(pin.computeTotalMass(robot.model) + 1.3, abs=1e-12)

    def centre(q):
        return robot.frame_placement(q, "panda_hand_tcp").act(com)

    for _ in range(3):
        q = rng.uniform(-1.5, 1.5, robot.n)
        jacobian = np.empty((3, robot.n))
        for c in range(robot.n):
            dq = np.zeros(robot.n)
            dq[c] = 1e-6
            jacobian[:, c] = (centre(q + dq) - centre(q - dq)) / 2e-6
        expected = -1.3 * jacobian.T @ WORLD_GRAVITY
        np.testing.assert_allclose(plant.gravity_torque(q) - robot.gravity_torque(q), expected, rtol=0, atol=1e-7)
    # the kinematics are unchanged: task-space edges keep their meaning
    q = rng.uniform(-1, 1, robot.n)
    np.testing.assert_allclose(plant.frame_position(q, "panda_hand_tcp"), robot.frame_position(q, "panda_hand_tcp"), atol=0)


def test_mass_scale_scales_the_plants_inertia(rng):
    robot = planar_arms(1)[0]
    plant = ModelError(mass_scale=1.2).plant(robot)
    q = rng.uniform(-2, 2, robot.n)
    np.testing.assert_allclose(plant.mass_matrix(q), 1.2 * robot.mass_matrix(q) - 0.2 * np.diag(robot.model.armature), atol=1e-12)
    np.testing.assert_allclose(plant.gravity_torque(q), 1.2 * robot.gravity_torque(q), atol=1e-12)


def test_friction_keeps_theorem1_lyapunov_function_non_increasing():
    """Joint friction only dissipates: V of eq. 16 still never increases (up to the integration error)."""
    require_native_backend()
    graph = FormationGraph(
        planar_arms(4), [Edge(a, b, JointSynchronization(), 20.0) for a, b in (("1", "2"), ("2", "3"), ("3", "4"), ("4", "1"))], leader="1"
    )
    controller = FormationRegulation(graph, [0.6, -0.4], damping=3.0, leader_stiffness=20.0)
    initial = initial_states(graph, {"1": [0.3, 0.2], "2": [-0.5, 0.8], "3": [1.0, -0.3], "4": [-0.2, -0.9]}, {"2": [1.0, -0.5]})
    world = Imperfections(model_errors={name: ModelError(viscous_friction=0.5, coulomb_friction=[0.3, 0.1]) for name in graph.robot_names})
    runs = [
        CompiledFormation(controller).run(SimulationSettings(duration=6.0, control_period=1e-3, integration_step=h), initial, imperfections=world)
        for h in (1e-3, 0.5e-3)
    ]
    V = runs[0].lyapunov
    integration_error = float(np.max(np.abs(V - runs[1].lyapunov)))
    assert float(np.max(np.diff(V))) <= integration_error
    assert V[-1] < 1e-3 * V[0]
    # and friction did act: the same run without it is another trajectory
    ideal = CompiledFormation(controller).run(SimulationSettings(duration=6.0, control_period=1e-3), initial)
    assert np.max(np.abs(ideal.lyapunov - V)) > 1e-3 * V[0]


# -- seeds, summary, figures, shipped scenarios ------------------------------------------------


def test_a_seed_gives_the_same_run_and_another_seed_another():
    require_native_backend()
    base = _scenario(PAPER, 0.4, network={"message_delay": 2, "loss": 0.3, "seed": 1}, sensing={"q_noise": 1e-3, "seed": 1})
    again = _scenario(PAPER, 0.4, network={"message_delay": 2, "loss": 0.3, "seed": 1}, sensing={"q_noise": 1e-3, "seed": 1})
    other_network = _scenario(PAPER, 0.4, network={"message_delay": 2, "loss": 0.3, "seed": 2}, sensing={"q_noise": 1e-3, "seed": 1})
    other_sensing = _scenario(PAPER, 0.4, network={"message_delay": 2, "loss": 0.3, "seed": 1}, sensing={"q_noise": 1e-3, "seed": 2})
    runs = [CompiledFormation(b.controller).run(b.settings, b.initial, imperfections=b.imperfections) for b in map(build, (base, again, other_network, other_sensing))]
    assert _identical(runs[0], runs[1])
    assert _max_difference(runs[0], runs[2]) > 1e-9
    assert _max_difference(runs[0], runs[3]) > 1e-9
    reference = simulate(*(lambda b: (b.controller, b.settings, b.initial))(build(base)), imperfections=build(base).imperfections)
    assert _max_difference(runs[0], reference) <= 1e-9


def test_summary_and_figures_say_what_was_perturbed(tmp_path):
    scenario = load_scenario(SCENARIOS_DIR / "paper_lossy.yaml").with_duration(0.5)
    outcome = run_scenario(scenario, tmp_path / "run", figures=True)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["perturbed"] is True
    network = summary["imperfections"]["network"]
    assert (network["message_delay"], network["state_delay"], network["loss"], network["seed"]) == (5, 0, 0.2, 1)
    assert summary["imperfections"]["sensing"]["robots"]["3"]["q_resolution"] == [1e-4, 1e-4]
    label = perturbation_label(summary["imperfections"])
    assert "message delay 5" in label and "loss 0.2" in label and "sensing on 5 robot(s)" in label
    from formation.runner import _figure_title, format_summary

    assert _figure_title("paper_lossy", outcome.result) == "paper_lossy [perturbed: network, sensing]"
    assert f"perturbed  {label}" in format_summary(summary)
    # the result file keeps the measurements beside the true states
    from formation.results import SimulationResult

    saved = SimulationResult.load(tmp_path / "run" / "result.npz")
    assert saved.measured_q is not None and saved.perturbed == summary["imperfections"]
    np.testing.assert_array_equal(saved.measured_q["2"], outcome.result.measured_q["2"])


def test_unknown_payload_is_a_steady_offset_the_nominal_run_does_not_have(tmp_path):
    """ur5_pandas_payload: the formation still holds, but with the payload's steady error (outside the proofs)."""
    require_native_backend()
    payload = run_scenario(load_scenario(SCENARIOS_DIR / "ur5_pandas_payload.yaml").with_duration(4.0), tmp_path / "p", figures=False)
    nominal = run_scenario(load_scenario(UR5_PANDAS).with_duration(4.0), tmp_path / "n", figures=False)
    assert payload.result.completed and payload.summary["imperfections"]["model_error"]["panda_a"]["payload"]["mass"] == 1.0
    loaded = payload.summary["formation_errors"]["panda_a-ur5"]["final_window_max"]
    unloaded = nominal.summary["formation_errors"]["panda_a-ur5"]["final_window_max"]
    assert loaded > 3 * unloaded
    # panda_b carries nothing: it feels the payload only through the leader, which panda_a's virtual force pulls
    assert payload.summary["formation_errors"]["panda_b-ur5"]["final_window_max"] < loaded


def test_check_says_what_is_perturbed_and_that_the_precheck_does_not_see_it(capsys):
    from formation.cli import main

    assert main([str(SCENARIOS_DIR / "paper_lossy.yaml"), "--check"]) == 0
    out = capsys.readouterr().out
    assert "perturbed: network: message delay 5, state delay 0, loss 0.2; sensing on 5 robot(s)" in out
    assert "the stability pre-check above assumes exact messages, states and models" in out
    assert main([str(PAPER), "--check"]) == 0
    assert "perturbed" not in capsys.readouterr().out
