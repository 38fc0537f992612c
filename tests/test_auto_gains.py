"""Gains derived from the models (formation/auto_gains.py) and the sampled-data pre-check.

* the 1-DOF bounds against the exact discrete map of the zero-order hold, and
  against the simulator on both sides of each bound;
* the derived gains on every arm of ARM_ALIASES, joint and task-space teams,
  under all three controllers: they pass the pre-check and converge;
* the pre-check flags a damping 10x over its bound (robot, joint, bound and a
  passing value), and that damping really diverges; the issue's team
  (xArm7 leader, SO-101 with its gripper locked, UR10) with one scalar damping
  of 1 is flagged and diverges, with the derived gains it converges.
"""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest
from conftest import require_native_backend

from formation import (
    ConstantReference,
    DelayedFormationTracking,
    Edge,
    FormationGraph,
    FormationRegulation,
    FormationTracking,
    FramePositionOffset,
    JointSynchronization,
    Robot,
    SimulationSettings,
    SinusoidReference,
    initial_states,
    placement,
    simulate,
)
from formation.auto_gains import (
    GainRule,
    derive_gains,
    derived_damping,
    stability_margins,
    zoh_damping_limit,
    zoh_stiffness_limit,
)
from formation.errors import GainError
from formation.example_robots import ARM_ALIASES, example_robot_by_name
from formation.fast import simulate_fast
from formation.paper import section6_graph

DT = 1e-3
CONTROLLERS = {"regulation": FormationRegulation, "tracking": FormationTracking, "delayed": DelayedFormationTracking}


# -- the 1-DOF bounds -------------------------------------------------------------------


def _slider(mass: float) -> Robot:
    """One horizontal prismatic joint carrying ``mass`` kg: ``m ẍ = u``, no gravity, no Coriolis."""
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "slide")
    model.appendBodyToJoint(joint, pin.Inertia(mass, np.zeros(3), 1e-3 * np.eye(3)), pin.SE3.Identity())
    return Robot("m", model)


def _zoh_map(a: float, c: float) -> np.ndarray:
    """The exact one-period map of ``(x, Δt v)`` under ``m ẍ = −b v_k − k x_k`` held: a = bΔt/m, c = kΔt²/m."""
    return np.array([[1.0 - c / 2.0, 1.0 - a / 2.0], [-c, 1.0 - a]])


def _follows_map(result, zoh_map: np.ndarray) -> float:
    """Check the simulated samples obey the exact map; return the state's growth over the run."""
    states = np.stack([result.q["m"][:, 0], DT * result.v["m"][:, 0]], axis=1)
    predicted = states[:-1] @ zoh_map.T
    scale = np.abs(states).max(axis=1)[:-1, None]
    assert np.all(np.abs(states[1:] - predicted) <= 1e-9 * scale)
    return float(np.linalg.norm(states[-1]) / np.linalg.norm(states[0]))


def _run_slider(controller, samples=1000):
    settings = SimulationSettings(duration=samples * DT, control_period=DT, state_limit=None)
    return simulate(controller, settings, initial_states(controller.graph, {"m": [1e-3]}, {"m": [0.1]}))


@pytest.mark.parametrize("side", [0.97, 1.03])
def test_damping_bound_is_the_exact_zoh_limit_of_one_joint(side):
    """Regulation, b at 0.97 and 1.03 of 2m/Δt: the simulator grows by exactly the exact map's pole."""
    mass = 0.5
    b = side * zoh_damping_limit(mass, DT)
    assert zoh_damping_limit(mass, DT) == pytest.approx(2.0 * mass / DT, rel=1e-15)
    k = 1e-2 * b / DT  # a weak spring (A_L > 0 is required), far inside c < 2a
    robot = _slider(mass)
    graph = FormationGraph([robot], [], "m")
    controller = FormationRegulation(graph, [0.0], damping=b, leader_stiffness=k)
    zoh_map = _zoh_map(b * DT / mass, k * DT**2 / mass)
    assert (max(abs(np.linalg.eigvals(zoh_map))) < 1.0) == (side < 1.0)
    growth = _follows_map(_run_slider(controller), zoh_map)
    assert (growth < 1e-2) if side < 1.0 else (growth > 1e2)


@pytest.mark.parametrize("side", [0.97, 1.03])
def test_stiffness_bound_is_mass_free_and_exact(side):
    """Jury on the held double integrator: a < 2 and c < 2a, i.e. k Δt < 2 b whatever the mass."""
    for mass in (0.05, 5.0):
        b = 0.5 * mass / DT  # a = 0.5
        k = side * zoh_stiffness_limit(b, DT)
        robot = _slider(mass)
        controller = FormationRegulation(FormationGraph([robot], [], "m"), [0.0], damping=b, leader_stiffness=k)
        zoh_map = _zoh_map(b * DT / mass, k * DT**2 / mass)
        assert (max(abs(np.linalg.eigvals(zoh_map))) < 1.0) == (side < 1.0)
        growth = _follows_map(_run_slider(controller), zoh_map)
        assert (growth < 1e-2) if side < 1.0 else (growth > 1e2)


@pytest.mark.parametrize("side", [0.97, 1.03])
def test_tracking_damping_bound_includes_lambda(side):
    """Tracking adds H q̈_r = −m λ ė to the damping: the bound is (2 − λΔt) m/Δt, exact."""
    mass, lam = 0.2, 150.0
    b = side * zoh_damping_limit(mass, DT, outer_rate=lam)
    assert zoh_damping_limit(mass, DT, lam) == pytest.approx((2.0 - lam * DT) * mass / DT)
    robot = _slider(mass)
    graph = FormationGraph([robot], [], "m")
    controller = FormationTracking(graph, ConstantReference([0.0]), damping=b, lam=lam, beta=1.0, epsilon=1.0)
    a, c = (lam + b / mass) * DT, b * lam * DT**2 / mass  # damping m λ + b, stiffness b λ
    zoh_map = _zoh_map(a, c)
    assert (max(abs(np.linalg.eigvals(zoh_map))) < 1.0) == (side < 1.0)
    growth = _follows_map(_run_slider(controller), zoh_map)
    assert (growth < 1e-2) if side < 1.0 else (growth > 1e2)
    # the pre-check draws the line at the same place
    gains = derive_gains(graph, DT, controller="tracking").with_gains(damping={"m": [b]}, lam=lam)
    flagged = stability_margins(graph, gains)
    assert bool(flagged) == (side > 1.0)


def test_derived_damping_puts_the_damping_loop_at_the_inner_rate():
    rule = GainRule()
    for alias in ("so101", "ur10", "panda"):
        robot = Robot.from_urdf(alias, example_robot_by_name(alias))
        inertia = robot.mass_matrix(np.full(robot.n, 0.3))
        b = derived_damping(inertia, rule.inner_rate(DT))
        rate = max(np.linalg.eigvals(np.linalg.solve(inertia, np.diag(b))).real)
        assert rate == pytest.approx(2 * np.pi / (20 * DT), rel=1e-9)
        # b_j ∝ 1/(H⁻¹)_jj: the same fraction of every joint's own bound
        fraction = b / (2.0 / (DT * np.diag(np.linalg.inv(inertia))))
        np.testing.assert_allclose(fraction, fraction[0], rtol=1e-12)
        assert fraction[0] <= rule.inner_rate(DT) * DT / 2.0 + 1e-15


# -- teams ------------------------------------------------------------------------------


def _start(robot: Robot) -> np.ndarray:
    """A configuration inside the joint limits, away from the stretched singularity of q = 0."""
    lo, hi = robot.position_limits
    lo, hi = np.where(np.isfinite(lo), lo, -10.0), np.where(np.isfinite(hi), hi, 10.0)
    q = 0.4 * np.array([(-1.0) ** k for k in range(robot.n)])
    return np.clip(q, lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))


def _team(alias: str, task: bool):
    """Three copies of an arm 0.6 m apart: joint synchronisation, or end-frame position offsets."""
    path = example_robot_by_name(alias)
    robots = [Robot.from_urdf(name, path, placement((0.0, 0.6 * k, 0.0))) for k, name in enumerate("abc")]
    q0 = _start(robots[0])
    if task:
        frame = robots[0].model.frames[len(robots[0].model.frames) - 1].name
        rows = robots[0].frame_jacobian(q0, frame)[:3]
        axes = "".join(a for a, row in zip("xyz", rows) if np.linalg.norm(row) > 1e-6)[: robots[0].n]
        keep = ["xyz".index(a) for a in axes]
        p = {r.name: r.frame_position(q0, frame) for r in robots}
        edges = [Edge(c, "a", FramePositionOffset(frame, frame, (p[c] - p["a"])[keep], axes=axes)) for c in "bc"]
    else:
        edges = [Edge("a", c, JointSynchronization()) for c in "bc"]
    return FormationGraph(robots, edges, "a"), q0, {"a": q0, "b": q0 + 0.1, "c": q0 - 0.1}


def _controller(kind: str, graph, gains, q0, start):
    kwargs = gains.controller_kwargs()
    if kind == "regulation":
        return FormationRegulation(graph, q0 + 0.1, **kwargs)
    kwargs["postures"] = {name: start[name] for name in graph.robot_names if name != graph.leader}
    reference = SinusoidReference(offset=q0, amplitude=np.full(q0.size, 0.1), frequency=0.25, size=q0.size)
    return CONTROLLERS[kind](graph, reference, **kwargs)


def _simulate(controller, start, duration, backend="auto"):
    settings = SimulationSettings(duration=duration, control_period=DT)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SingularityWarning: a wrist may pass near one on the way
        return simulate_fast(controller, settings, initial_states(controller.graph, start), backend=backend)


@pytest.mark.parametrize("task", [False, True], ids=["joint_sync", "frame_offset"])
@pytest.mark.parametrize("alias", sorted(ARM_ALIASES))
def test_derived_gains_converge_on_every_arm_under_every_controller(alias, task):
    if task:
        require_native_backend()  # the fast path is the compiled loop
    graph, q0, start = _team(alias, task)
    for kind in CONTROLLERS:
        gains = derive_gains(graph, DT, controller=kind, initial_states=start)
        assert stability_margins(graph, gains, initial_states=start) == []
        result = _simulate(_controller(kind, gains.graph(graph), gains, q0, start), start, 4.0)
        assert result.completed, (kind, result.stop_reason)
        assert result.max_formation_error() > 5e-3  # starts 5x the tolerance out of formation (rad or m)
        # measured at 1 ms: at most 5.9e-5 (UR5 frame offsets, tracking); docs/gains.md has the table
        assert result.max_formation_error(last_seconds=1.0) < 1e-3, kind
        assert result.max_leader_error(last_seconds=1.0) < 1e-3, kind


def test_paper_arms_get_gains_of_the_papers_order():
    """The Section VI arm at q = 0: derived (B, λ, K) next to the paper's hand-set (4, 20, 20)."""
    graph = section6_graph()
    gains = derive_gains(graph, DT, controller="delayed")
    inertia = graph.robots["1"].mass_matrix(np.zeros(2))
    np.testing.assert_allclose(gains.damping["1"], derived_damping(inertia, 2 * np.pi / (20 * DT)), rtol=1e-12)
    assert gains.lam == pytest.approx(2 * np.pi / (200 * DT))
    assert len({float(k) for k in gains.edge_gains.values()}) == 1  # one shared K (Theorem 2)
    assert 10.0 < float(gains.edge_gains["1-2"]) < 100.0  # measured 32.0 N·m/rad
    assert stability_margins(graph, gains) == []


# -- the pre-check ----------------------------------------------------------------------


def test_precheck_flags_a_damping_ten_times_its_bound_and_that_damping_diverges():
    graph, q0, start = _team("so101", task=False)
    inertia = graph.robots["b"].mass_matrix(start["b"])
    for kind in CONTROLLERS:
        gains = derive_gains(graph, DT, controller=kind, initial_states=start)
        outer = gains.beta["b"] + gains.epsilon["b"] if kind != "regulation" else 0.0
        bound = (2.0 - outer * DT) / (DT * np.linalg.inv(inertia)[4, 4])  # joint 4: wrist_roll
        damping = np.array(gains.damping["b"], dtype=float)
        damping[4] = 10.0 * bound
        flagged = stability_margins(graph, gains.with_gains(damping={"b": damping}), initial_states=start)
        assert len(flagged) == 1, [str(v) for v in flagged]
        violation = flagged[0]
        assert violation.subject == "robot 'b' joint 'wrist_roll'"
        assert violation.bound == pytest.approx(bound, rel=1e-12)
        assert violation.value == pytest.approx(10.0 * bound)
        assert violation.passing_value == pytest.approx(gains.damping["b"][4]) and violation.passing_value < bound
        assert "'b'" in violation.message and "'wrist_roll'" in violation.message
        assert f"{bound:.4g}" in violation.message and f"{violation.passing_value:.4g}" in violation.message
        assert "\n" not in violation.message

    # The flagged damping diverges within a few samples (the wrist's pole is near 1 − 20 = −19) ...
    gains = derive_gains(graph, DT, controller="tracking", initial_states=start)
    bad = gains.with_gains(damping={"b": damping})
    result = _simulate(_controller("tracking", gains.graph(graph), bad, q0, start), start, 1.0)
    assert result.status == "diverged" and result.time[-1] < 0.05
    # ... and the passing value put back converges.
    result = _simulate(_controller("tracking", gains.graph(graph), gains, q0, start), start, 1.0)
    assert result.completed and result.max_formation_error(last_seconds=0.2) < 1e-3


def test_precheck_flags_an_edge_gain_over_its_stiffness_bound():
    graph, _, start = _team("ur5", task=True)
    gains = derive_gains(graph, DT, controller="regulation", initial_states=start, edge_gain_form="per_edge")
    too_stiff = 10.0 * float(gains.edge_gains["b-a"]) / (gains.outer_rate * DT / 2.0)  # 10x the bound
    flagged = stability_margins(graph, gains.with_gains(edge_gains={"b-a": too_stiff}), initial_states=start)
    assert [v.subject for v in flagged] == ["edge 'b-a'"]
    assert flagged[0].unit == "N/m" and flagged[0].value / flagged[0].bound == pytest.approx(10.0, rel=1e-9)
    assert flagged[0].passing_value == pytest.approx(float(gains.edge_gains["b-a"]), rel=1e-9)


def _issue_team():
    """The issue's team: an xArm7 leads an SO-101 (gripper locked) and a UR10 holding end-effector offsets."""
    xarm = Robot.from_urdf("xarm", example_robot_by_name("xarm7"), placement((0.0, 0.0, 0.0)))
    so = Robot.from_urdf("so", example_robot_by_name("so101"), placement((0.45, 0.0, 0.0)), locked_joints={"gripper": 0.0})
    ur = Robot.from_urdf("ur", example_robot_by_name("ur10"), placement((-0.3, 0.9, 0.0)))
    q0 = {
        "xarm": np.array([0.0, 0.3, 0.0, 0.8, 0.0, 0.5, 0.0]),
        "so": np.array([0.3, -0.5, 0.6, 0.5, 0.0]),
        "ur": np.array([-0.5, -1.4, 1.6, -1.8, -1.57, 0.0]),
    }
    frames = {"xarm": "link_eef", "so": "gripper_frame_link", "ur": "tool0"}
    p = {r.name: r.frame_position(q0[r.name], frames[r.name]) for r in (xarm, so, ur)}
    edges = [
        Edge(name, "xarm", FramePositionOffset(frames[name], "link_eef", p[name] - p["xarm"])) for name in ("so", "ur")
    ]
    start = {"xarm": q0["xarm"], "so": q0["so"] + 0.05, "ur": q0["ur"] - 0.05}
    return FormationGraph([xarm, so, ur], edges, "xarm"), q0["xarm"], start


def test_the_issues_team_one_scalar_damping_is_flagged_and_diverges_derived_gains_converge():
    require_native_backend()
    graph, q0, start = _issue_team()
    gains = derive_gains(graph, DT, controller="delayed", initial_states=start)
    assert stability_margins(graph, gains, initial_states=start) == []
    naive = gains.with_gains(damping={name: 1.0 for name in graph.robot_names})
    flagged = {v.subject for v in stability_margins(graph, naive, initial_states=start)}
    assert flagged == {"robot 'xarm' joint 'joint7'", "robot 'so' joint 'wrist_flex'", "robot 'so' joint 'wrist_roll'"}
    result = _simulate(_controller("delayed", gains.graph(graph), naive, q0, start), start, 1.0)
    assert result.status == "diverged" and result.time[-1] < 0.01  # measured: t = 0.003 s
    for kind in CONTROLLERS:
        gains = derive_gains(graph, DT, controller=kind, initial_states=start)
        result = _simulate(_controller(kind, gains.graph(graph), gains, q0, start), start, 4.0)
        assert result.completed and result.max_formation_error() > 0.05
        assert result.max_formation_error(last_seconds=1.0) < 1e-3, kind  # m


# -- overrides and bad input ------------------------------------------------------------


def test_explicit_gains_override_per_robot_and_per_joint():
    graph, _, start = _team("ur5", task=False)
    auto = derive_gains(graph, DT, initial_states=start)
    mixed = derive_gains(
        graph, DT, initial_states=start, damping={"b": [None, 7.0, "auto", None, None, float("nan")]},
        lam=12.0, beta={"c": 3.0}, epsilon="auto", edge_gains={"a-c": 55.0},
    )
    expected = np.array(auto.damping["b"])
    expected[1] = 7.0
    np.testing.assert_array_equal(mixed.damping["b"], expected)
    np.testing.assert_array_equal(mixed.damping["a"], auto.damping["a"])
    assert mixed.lam == 12.0 and mixed.beta["c"] == 3.0 and mixed.beta["b"] == auto.beta["b"]
    assert dict(mixed.epsilon) == dict(auto.epsilon)
    assert float(mixed.edge_gains["a-c"]) == 55.0 and mixed.reasons["edge/a-c"] == "given"
    assert mixed.reasons["damping/b"] == "given, the rest derived"


def test_bad_input_is_named():
    graph, _, _ = _team("ur3", task=False)
    with pytest.raises(GainError, match="unknown controller 'pid'"):
        derive_gains(graph, DT, controller="pid")
    with pytest.raises(GainError, match="damping names unknown robots 'z'"):
        derive_gains(graph, DT, damping={"z": 1.0})
    with pytest.raises(GainError, match="damping of robot 'a': one entry per joint needs 6 entries, got 2"):
        derive_gains(graph, DT, damping={"a": [1.0, 2.0]})
    with pytest.raises(GainError, match="edge_gains name unknown edges 'a-z'"):
        derive_gains(graph, DT, edge_gains={"a-z": 1.0})
    with pytest.raises(GainError, match="control_period must be a positive number"):
        derive_gains(graph, 0.0)
    mixed = FormationGraph(
        list(_team("ur3", task=True)[0].robots.values()),
        [Edge("a", "b", JointSynchronization()), Edge("c", "a", FramePositionOffset("tool0", "tool0"))],
        "a",
    )
    with pytest.raises(GainError, match="one scalar K for edges in different units"):
        derive_gains(mixed, DT, edge_gain_form="shared")
    assert set(derive_gains(mixed, DT).reasons["edge/a-b"].split()) >= {"ω_o/λ_max(M_e)"}  # per edge instead
