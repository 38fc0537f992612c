"""Gains that hold along the whole motion: a damping shaped by H(q) at every sample, a pseudo-inverse
damped near a singularity, the margins re-evaluated along a run, and teams with no gain written.

The laws: ``B_i(q) = B_i + γ_i H_i(q)`` (``inertia_damping``) against the constant ``B = γ H(q₀)``
at ``q₀`` (the same torque), Theorem 1's V never rising beyond the integration error with it, the
two engines equal to 1e-9 on it; ``singularity_robust_damping``'s rate of ``J⁺`` against central
differences across the threshold; ``first_margin_lost`` against a sample-by-sample search; the
Panda → xArm7 full-pose team (``tests/data/panda_xarm7_instant_auto.yaml``) and two other
heterogeneous teams converging with no gain written (docs/gains.md, section 5).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import require_native_backend
from formation.auto_gains import derive_gains, stability_margins
from formation.control import FormationRegulation, FormationTracking, RobotState, local_view
from formation.example_robots import example_robot_by_name
from formation.graph import Edge, FormationGraph
from formation.constraints import FramePositionOffset, JointSynchronization
from formation.linalg import damped_pseudo_inverse, damped_pseudo_inverse_rate, singularity_robust_damping
from formation.paper import PLANAR_2DOF_URDF
from formation.reference import ConstantReference, SinusoidReference
from formation.robot import Robot, placement
from formation.run_margins import first_margin_lost, margins_along_run
from formation.scenario import build, load_scenario
from formation.simulation import SimulationSettings, initial_states, simulate
from test_fast_path import assert_same

DATA = Path(__file__).resolve().parent / "data"
PANDA_XARM7 = DATA / "panda_xarm7_instant_auto.yaml"
OTHER_TEAMS = [DATA / "ur5_panda_position_auto.yaml", DATA / "kinova_xarm_pose_auto.yaml"]
DT = 1e-3


def planar_team(count=3, offset=0.5):
    robots = [Robot.from_urdf(str(k + 1), PLANAR_2DOF_URDF, placement(xyz=(0.0, offset * k, 0.0))) for k in range(count)]
    edges = [Edge(str(k), str(k + 1), FramePositionOffset("tool", "tool", (0.0, -offset, 0.0)), 20.0) for k in range(1, count)]
    return FormationGraph(robots, edges, leader="1")


def random_states(graph, rng):
    return {name: RobotState(rng.uniform(0.3, 1.2, robot.n), rng.normal(size=robot.n)) for name, robot in graph.robots.items()}


# -- the law: B(q) = B + γ H(q) --------------------------------------------------------------------


@pytest.mark.parametrize("law", ["regulation", "tracking"])
def test_inertia_damping_is_the_constant_damping_gamma_h_at_that_state(law, rng):
    """At a state q₀ the torque with ``inertia_damping = γ`` equals the one with ``B = γ H(q₀)``."""
    graph = planar_team()
    states = random_states(graph, rng)
    gamma = 37.0
    frozen = {name: gamma * robot.mass_matrix(states[name].q) for name, robot in graph.robots.items()}
    if law == "regulation":
        shaped = FormationRegulation(graph, [0.5, 0.5], damping=None, leader_stiffness=30.0, inertia_damping=gamma)
        constant = FormationRegulation(graph, [0.5, 0.5], damping=frozen, leader_stiffness=30.0)
    else:
        common = dict(lam=10.0, beta=2.0, epsilon=5.0, pinv_damping=1e-2)
        shaped = FormationTracking(graph, SinusoidReference.paper(), damping=None, inertia_damping=gamma, **common)
        constant = FormationTracking(graph, SinusoidReference.paper(), damping=frozen, **common)
    checked = 0
    message = None
    for name in graph.order if law == "tracking" else graph.robot_names:
        parent = graph.parent(name) if law == "tracking" else None
        reference = shaped.reference.sample(0.3) if name == graph.leader else None
        outputs = []
        for controller in (shaped, constant):
            view = local_view(graph, name, states, 0.3, parent=parent, message=message, reference=reference)
            outputs.append(controller.control(view))
        np.testing.assert_allclose(outputs[0].torque, outputs[1].torque, rtol=1e-12, atol=1e-9)
        message = outputs[0].message
        checked += 1
    assert checked == 3


def test_inertia_damping_refuses_bad_values():
    graph = planar_team(2)
    with pytest.raises(Exception, match="inertia_damping of robot '1'"):
        FormationRegulation(graph, [0.5, 0.5], damping=None, leader_stiffness=30.0, inertia_damping={"1": -1.0, "2": 1.0})
    with pytest.raises(Exception, match="neither a damping nor an inertia_damping"):
        FormationRegulation(graph, [0.5, 0.5], damping={"1": 3.0}, leader_stiffness=30.0, inertia_damping={"1": 5.0})


def test_regulation_with_inertia_damping_keeps_v_non_increasing():
    """Theorem 1 with ``B(q) = γ H(q)`` on a cycle: V never rises by more than its integration error
    (measured as in test_theorems: the same run with half the RK4 step), and it converges."""
    robots = [Robot.from_urdf(str(k + 1), PLANAR_2DOF_URDF, placement(xyz=(0.0, 0.5 * k, 0.0))) for k in range(3)]
    edges = [Edge(a, b, JointSynchronization(), 20.0) for a, b in (("1", "2"), ("2", "3"), ("3", "1"))]
    graph = FormationGraph(robots, edges, leader="1")
    controller = FormationRegulation(graph, [0.6, -0.4], damping={"2": 3.0}, leader_stiffness=20.0,
                                     inertia_damping={"1": 25.0, "3": 40.0})
    start = initial_states(graph, {"1": [0.3, 0.2], "2": [-0.5, 0.8], "3": [1.0, -0.3]}, {"2": [1.0, -0.5]})
    runs = [simulate(controller, SimulationSettings(duration=6.0, control_period=1e-3, integration_step=h), start)
            for h in (None, 0.5e-3)]
    v = runs[0].lyapunov
    integration_error = float(np.max(np.abs(v - runs[1].lyapunov)))
    assert float(np.max(np.diff(v))) <= integration_error
    assert v[0] > 10.0 and v[-1] < 1e-4 * v[0]  # (56.7 J -> 9.4e-4 J)


def test_engines_equal_with_inertia_damping_under_regulation_and_tracking(rng):
    require_native_backend()
    from formation.fast import simulate_fast

    graph = planar_team()
    start = initial_states(graph, {name: rng.uniform(0.3, 1.2, 2) for name in graph.robot_names})
    settings = SimulationSettings(duration=0.4, control_period=1e-3)
    shaped = {"1": 20.0, "3": 30.0}  # robot 2 keeps a constant damping
    regulation = FormationRegulation(graph, [0.6, 0.4], damping={"2": 3.0}, leader_stiffness=30.0, inertia_damping=shaped)
    tracking = FormationTracking(graph, SinusoidReference.paper(), damping={"2": 3.0}, inertia_damping=shaped, lam=10.0,
                                 beta=2.0, epsilon=5.0, pinv_damping=1e-3, posture_gain=0.0)
    for controller in (regulation, tracking):
        assert_same(simulate(controller, settings, start), simulate_fast(controller, settings, start), tol=1e-9)


# -- the pseudo-inverse damped near a singularity --------------------------------------------------


def singular_path(t):
    """A wide 2 × 3 J(t) whose smallest singular value is |t|: it crosses a singularity at t = 0."""
    base = np.array([[1.0, 0.2, -0.3], [0.0, 0.0, 0.0]])
    direction = np.array([[0.1, -0.2, 0.05], [0.3, 1.0, 0.2]])
    return base + t * direction, direction


@pytest.mark.parametrize("t", [-0.02, -0.004, 0.0, 0.003, 0.0099, 0.03])
def test_singularity_robust_rate_is_the_derivative_of_the_pseudo_inverse(t):
    """``d/dt J⁺`` with μ(σ_min(t)) against central differences, below, at and above ε = 0.01."""
    eps, extra, mu0 = 1e-2, 1e-2, 1e-3

    def pinv_at(tau):
        jacobian, rate = singular_path(tau)
        mu, _ = singularity_robust_damping(jacobian, rate, mu0, eps, extra)
        return damped_pseudo_inverse(jacobian, mu)

    jacobian, rate = singular_path(t)
    mu, mu2_rate = singularity_robust_damping(jacobian, rate, mu0, eps, extra)
    analytic = damped_pseudo_inverse_rate(jacobian, rate, mu, mu2_rate)
    h = 1e-7
    numeric = (pinv_at(t + h) - pinv_at(t - h)) / (2 * h)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-5, atol=1e-5 * np.abs(numeric).max())
    sigma = np.linalg.svd(jacobian, compute_uv=False)[-1]
    if sigma >= eps:
        assert mu == mu0 and mu2_rate == 0.0  # nothing changes far from the singularity
    else:
        assert mu**2 == pytest.approx(mu0**2 + extra**2 * (1 - sigma**2 / eps**2) ** 2, rel=1e-9)
    assert np.linalg.norm(damped_pseudo_inverse(jacobian, mu), 2) <= 1.0 / (2.0 * np.sqrt(mu0**2 + 0.0)) + 1e-9


def test_singularity_robust_damping_is_continuous_at_the_threshold():
    eps, extra = 1e-2, 1e-2
    jacobian = np.diag([1.0, eps * (1 - 1e-9)])
    mu, _ = singularity_robust_damping(jacobian, np.zeros((2, 2)), 0.0, eps, extra)
    assert mu < 1e-8
    mu, _ = singularity_robust_damping(np.diag([1.0, 0.0]), np.zeros((2, 2)), 0.0, eps, extra)
    assert mu == pytest.approx(extra)


def test_engines_equal_through_a_singularity(rng):
    """Two planar arms: the follower's frame-position edge is driven through its stretched singularity."""
    require_native_backend()
    from formation.fast import simulate_fast

    robots = [Robot.from_urdf("1", PLANAR_2DOF_URDF), Robot.from_urdf("2", PLANAR_2DOF_URDF, placement(xyz=(0.0, 0.5, 0.0)))]
    graph = FormationGraph(robots, [Edge("2", "1", FramePositionOffset("tool", "tool", (0.0, 0.5, 0.0), axes="xy"), 20.0)], leader="1")
    reference = SinusoidReference(offset=[0.3, 0.4], amplitude=[0.2, 0.45], frequency=[0.5, 0.5])
    controller = FormationTracking(graph, reference, damping=2.0, lam=10.0, beta=1.0, epsilon=5.0, pinv_damping=0.0,
                                   singularity_damping=1e-2)
    start = initial_states(graph, {"1": [0.3, 0.4], "2": [0.3, 0.4]})
    settings = SimulationSettings(duration=1.5, control_period=1e-3)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference_run = simulate(controller, settings, start)
        fast_run = simulate_fast(controller, settings, start)
    sigma = [np.linalg.svd(robots[1].frame_jacobian(q, "tool")[:2], compute_uv=False)[-1] for q in reference_run.q["2"]]
    assert min(sigma) < 1e-2  # the run does go below the threshold
    assert_same(reference_run, fast_run, tol=1e-9)


# -- the margins along a run -----------------------------------------------------------------------


def test_first_margin_lost_is_the_first_failing_sample():
    """A constant damping that passes at q(0) but not further along: the first failing sample, by search."""
    robot = Robot.from_urdf("a", PLANAR_2DOF_URDF)
    graph = FormationGraph([robot], [], leader="a")
    start, end = np.array([0.0, 2.2]), np.array([0.0, 0.0])  # the arm stretches: its free inertia falls
    times = np.arange(0.0, 1.0 + 1e-12, 1e-3)
    positions = {"a": start + times[:, None] * (end - start)}
    inverse = np.linalg.inv(robot.mass_matrix(start))
    damping = np.diag([0.5, 1.9 / (DT * inverse[1, 1])])  # the elbow at 0.95 of its bound at t = 0
    controller = FormationRegulation(graph, ConstantReference([0.0, 0.0]), damping=damping, leader_stiffness=1.0)

    def margin(q):
        return np.max(np.real(np.linalg.eigvals(np.linalg.solve(robot.mass_matrix(q), damping)))) * DT

    expected = next(k for k, q in enumerate(positions["a"]) if margin(q) >= 2.0)
    assert expected > 0
    lost = first_margin_lost(graph, controller, times, positions, DT, stride=1)
    assert lost.sample == expected and lost.subject == "robot 'a'" and lost.value >= 2.0
    record = margins_along_run(graph, controller, times, positions, DT)  # coarse, then refined
    assert record["first_lost"]["sample"] == expected
    shaped = FormationRegulation(graph, ConstantReference([0.0, 0.0]), damping=None, leader_stiffness=1.0,
                                 inertia_damping=0.95 * 2.0 / DT)
    assert first_margin_lost(graph, shaped, times, positions, DT) is None  # λ(H⁻¹γH) = γ everywhere


def test_an_edge_of_constant_jacobians_is_checked_as_sample_by_sample(monkeypatch):
    """A joint synchronisation's Jacobians are taken once and used at every sample: the same first lost edge
    margin (and sample) as evaluating them at each sample, along a motion where the edge's margin is lost."""
    a, b = Robot.from_urdf("a", PLANAR_2DOF_URDF), Robot.from_urdf("b", PLANAR_2DOF_URDF)
    times = np.arange(0.0, 1.0 + 1e-12, 1e-3)
    start, end = np.array([0.0, 2.2]), np.array([0.0, 0.0])
    positions = {name: start + times[:, None] * (end - start) for name in ("a", "b")}
    rate = 100.0  # B(q) = γ H(q): M_e = (2/γ) H(q)⁻¹ follows the inertia, which falls as the arms stretch
    gain = 1.8 * rate / (2.0 * DT * np.max(np.linalg.eigvalsh(np.linalg.inv(a.mass_matrix(start)))))  # 0.9 of the bound
    graph = FormationGraph([a, b], [Edge("b", "a", JointSynchronization(), gain)], leader="a")
    controller = FormationRegulation(graph, ConstantReference([0.0, 0.0]), damping=None, leader_stiffness=1.0,
                                     inertia_damping=rate)
    once = first_margin_lost(graph, controller, times, positions, DT, stride=1)
    monkeypatch.setattr(JointSynchronization, "has_constant_jacobians", lambda self, robot_i, robot_j: False)
    each = first_margin_lost(graph, controller, times, positions, DT, stride=1)
    assert once is not None and once.subject == "edge 'b-a'" and once.sample > 0
    assert (once.sample, once.subject, once.value) == (each.sample, each.subject, each.value)


# -- teams with no gain written --------------------------------------------------------------------


def final_errors(summary):
    return summary["leader_error"]["final_window_max"], max(e["final_window_max"] for e in summary["formation_errors"].values())


def run_cli(path, tmp_path, *extra):
    out = tmp_path / Path(path).stem
    done = subprocess.run([sys.executable, "-m", "formation.cli", str(path), "--no-viz", "--no-figures", "--out", str(out), *extra],
                          capture_output=True, text=True)
    return done, json.loads((out / "summary.json").read_text())


def test_panda_xarm7_with_no_gain_written_converges_and_keeps_its_margins(tmp_path):
    """The full-pose team with every gain derived (the default constant damping): the run converges, its margins hold."""
    require_native_backend()
    built = build(load_scenario(PANDA_XARM7))
    assert built.gains.violations == []
    done, summary = run_cli(PANDA_XARM7, tmp_path)
    assert done.returncode == 0, done.stderr
    leader, formation = final_errors(summary)
    assert summary["status"] == "completed" and summary["converged"]
    assert leader < 1e-4 and formation < 1e-4  # rad, and m / rad
    assert summary["margins_along_run"]["first_lost"] is None
    assert "margin lost" not in done.stderr


def test_panda_xarm7_engines_equal_with_the_derived_gains():
    require_native_backend()
    from formation.fast import simulate_fast

    built = build(load_scenario(PANDA_XARM7).with_duration(0.3))
    reference = simulate(built.controller, built.settings, built.initial)
    fast = simulate_fast(built.controller, built.settings, built.initial)
    assert_same(reference, fast, tol=1e-9)


@pytest.mark.parametrize("path", OTHER_TEAMS, ids=lambda p: p.stem)
def test_other_heterogeneous_teams_with_no_gain_written_converge(path, tmp_path):
    require_native_backend()
    done, summary = run_cli(path, tmp_path)
    assert done.returncode == 0, done.stderr
    leader, formation = final_errors(summary)
    assert summary["converged"] and leader < 1e-3 and formation < 1e-3
    assert summary["margins_along_run"]["first_lost"] is None


def test_the_constant_rule_is_still_there_and_differs_only_in_the_damping():
    """``damping_shape="constant"``: the per-joint rule at t = 0 (docs/gains.md), no inertia damping."""
    built = build(load_scenario(PANDA_XARM7))
    states = {name: state.q for name, state in built.initial.items()}
    shaped = derive_gains(built.graph, DT, controller="tracking", initial_states=states)
    constant = derive_gains(built.graph, DT, controller="tracking", initial_states=states, damping_shape="constant")
    assert all(rate == 0.0 for rate in constant.inertia_damping.values())
    for name in built.graph.robot_names:
        np.testing.assert_array_equal(shaped.damping[name], constant.damping[name])  # the rule's constant values, kept
    assert shaped.lam == constant.lam and dict(shaped.beta) == dict(constant.beta)
    assert stability_margins(built.graph, shaped, DT, states) == []
