"""Robots that move, in the same formations as arms: three teams on the per-robot reference path.

* ``fleet``: seven holonomic bases (robots/holonomic_base.urdf on a planar root): a
  leader whose base follows waypoints (positions and headings, minimum-jerk,
  resolved by the leader alone: formation.frame_reference) and six behind it in a V,
  each holding its pose in its parent's frame (joint synchronisation of the roots,
  the difference on SE(2)), so the V turns with the leader. Tracking, instant propagation.
* ``flyers``: three free flyers (robots/free_flyer.urdf on a free-flyer root) keeping a
  full-pose formation (frame_pose edges) while the leader turns and translates
  through waypoints in SE(3). Tracking, instant propagation.
* ``mobile``: TIAGo from example-robot-data on a planar root, its wheels, head and
  last wrist joint locked (a holonomic mobile manipulator, 10 velocity coordinates),
  working in task space with two fixed arms: a UR5 leads, its tool drawing a circle;
  TIAGo holds its tool at an offset from the UR5's, a Panda holds its hand at an
  offset from TIAGo's. Delayed propagation (eq. 46), as scenarios/ur5_pandas.yaml.

The gains are chosen by hand (printed with the results): damping ``B_i = c · diag
H_i(q0)`` per robot, one scalar edge gain, and λ, β, ε. Each team starts out of
formation; the table gives the largest leader error ``|q_L ⊖ q_Ld|`` and formation
error ``|Δf|`` over the final second.

The same teams ship as scenario files with every gain derived from the models
(``formation-run fleet_v``, ``free_flyers``, ``mobile_manipulator``): what a user
writes in YAML; this file is the same in the library's own terms.

    python examples/moving_robots.py              # all three (several minutes)
    python examples/moving_robots.py fleet        # one
"""

from __future__ import annotations

import sys
import time

import numpy as np

from formation.constraints import FramePoseOffset, FramePositionOffset, JointSynchronization
from formation.control import DelayedFormationTracking, FormationTracking, RobotState
from formation.example_robots import example_robot_by_name
from formation.frame_path import FrameWaypoints
from formation.frame_reference import FrameReference
from formation.graph import Edge, FormationGraph
from formation.robot import Robot, placement
from formation.shipped import ROBOTS_DIR
from formation.simulation import SimulationSettings, simulate
from formation.task_reference import CirclePath


def damping(robot: Robot, q: np.ndarray, rate: float) -> np.ndarray:
    """``B = rate · diag H(q)``: every coordinate's damping in proportion to its own inertia (1/s)."""
    return rate * np.diag(np.diag(robot.mass_matrix(q)))


def fleet():
    """Seven holonomic bases: a leader following waypoints, six in a V behind it."""
    urdf = ROBOTS_DIR / "holonomic_base.urdf"
    names = ["leader"] + [f"{side}{k}" for side in ("left", "right") for k in (1, 2, 3)]
    robots = {name: Robot.from_urdf(name, urdf, root_joint="planar") for name in names}
    rng = np.random.default_rng(3)
    spacing = np.array([-1.0, 0.9])  # each follower's place in its parent's frame (m): back, and out to its side
    initial = {"leader": robots["leader"].neutral()}
    edges = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        parent = "leader"
        for k in (1, 2, 3):
            name = f"{side}{k}"
            offset = (spacing[0], sign * spacing[1], 0.0)  # (x, y, θ): same heading as the parent
            edges.append(Edge(name, parent, JointSynchronization(offset), gain=200.0))
            where = k * np.array([spacing[0], sign * spacing[1]]) + rng.uniform(-0.3, 0.3, 2)  # out of formation
            initial[name] = robots[name].configuration_from(root_xyz=(*where, 0.0), root_rpy=(0.0, 0.0, rng.uniform(-0.4, 0.4)))
            parent = name
    graph = FormationGraph(list(robots.values()), edges, leader="leader")
    path = FrameWaypoints(
        [0.0, 4.0, 8.0, 12.0],
        [[0, 0, 0], [4, 0, 0], [7, 3, 0], [7, 7, 0]],
        orientations=[[0, 0, 0], [0, 0, 0], [0, 0, np.pi / 2], [0, 0, np.pi / 2]],
    )
    reference = FrameReference(robots["leader"], "base_link", path, initial["leader"], 14.0, axes="xy")
    gains = dict(damping={n: damping(r, initial[n], 20.0) for n, r in robots.items()}, lam=2.0, beta=0.05, epsilon=1.0)
    controller = FormationTracking(graph, reference, **gains)
    settings = SimulationSettings(duration=14.0, control_period=2e-3)
    states = {n: RobotState(q, np.zeros(robots[n].n)) for n, q in initial.items()}
    return controller, settings, states, "B = 20 diag H, K = 200, λ = 2, β = 0.05, ε = 1, Δt = 2 ms"


def flyers():
    """Three free flyers in a full-pose formation behind a leader that turns and translates."""
    urdf = ROBOTS_DIR / "free_flyer.urdf"
    robots = [Robot.from_urdf(name, urdf, root_joint="free_flyer") for name in ("a", "b", "c")]
    starts = {"a": ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0)), "b": ((-0.9, 0.8, 1.1), (0.1, 0.0, 0.2)), "c": ((-1.1, -0.7, 0.9), (0.0, -0.1, -0.2))}
    initial = {r.name: r.configuration_from(root_xyz=starts[r.name][0], root_rpy=starts[r.name][1]) for r in robots}
    edges = [
        Edge("b", "a", FramePoseOffset("body", "body", offset_xyz=(-1.0, 1.0, 0.0)), gain=40.0),
        Edge("c", "a", FramePoseOffset("body", "body", offset_xyz=(-1.0, -1.0, 0.0)), gain=40.0),
    ]
    graph = FormationGraph(robots, edges, leader="a")
    path = FrameWaypoints(
        [0.0, 3.0, 6.0, 9.0],
        [[0, 0, 1], [2, 0, 1], [3, 1, 1.5], [3, 2, 1.5]],
        orientations=[[0, 0, 0], [0, 0, 0.8], [0.3, 0, 1.6], [0, 0, 1.6]],
    )
    reference = FrameReference(robots[0], "body", path, initial["a"], 10.0)
    gains = dict(damping={r.name: damping(r, initial[r.name], 20.0) for r in robots}, lam=2.0, beta=0.05, epsilon=1.0)
    controller = FormationTracking(graph, reference, **gains)
    settings = SimulationSettings(duration=10.0, control_period=2e-3)
    states = {n: RobotState(q, np.zeros(6)) for n, q in initial.items()}
    return controller, settings, states, "B = 20 diag H, K = 40, λ = 2, β = 0.05, ε = 1, Δt = 2 ms"


def mobile():
    """TIAGo on a planar root working in task space with a UR5 (the leader) and a Panda."""
    locked = {"wheel_left_joint": 0.0, "wheel_right_joint": 0.0, "head_1_joint": 0.0, "head_2_joint": 0.0, "arm_7_joint": 0.0}
    tiago = Robot.from_urdf("tiago", example_robot_by_name("tiago_no_hand"), root_joint="planar", locked_joints=locked)
    ur5 = Robot.from_urdf("ur5", example_robot_by_name("ur5"))
    panda = Robot.from_urdf("panda", example_robot_by_name("panda"), placement((0.6, -0.7, 0.0), (0.0, 0.0, np.pi / 2)),
                            locked_joints={"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02})
    initial = {
        "ur5": np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0]),
        "tiago": tiago.configuration_from([0.15, 0.2, -1.0, -0.2, 1.5, -1.57, 0.5], root_xyz=(1.2, 0.0, 0.0), root_rpy=(0.0, 0.0, np.pi)),
        "panda": np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.8]),
    }
    tool = {"ur5": "tool0", "tiago": "arm_tool_link", "panda": "panda_hand_tcp"}
    at = {name: robot.frame_position(initial[name], tool[name]) for name, robot in (("ur5", ur5), ("tiago", tiago), ("panda", panda))}
    # the formation: the offsets the tools start at, each 5 cm off (so the team starts out of formation)
    tiago_offset = at["tiago"] - at["ur5"] + [0.05, 0.0, -0.05]
    panda_offset = at["panda"] - at["tiago"] + [0.0, 0.05, 0.05]
    edges = [
        Edge("tiago", "ur5", FramePositionOffset(tool["tiago"], tool["ur5"], tiago_offset), gain=200.0),
        Edge("panda", "tiago", FramePositionOffset(tool["panda"], tool["tiago"], panda_offset), gain=200.0),
    ]
    graph = FormationGraph([ur5, tiago, panda], edges, leader="ur5")
    path = CirclePath(center=at["ur5"] - [0.1, 0.0, 0.0], radius=0.1, frequency=0.25, normal=(0, 0, 1))
    reference = FrameReference(ur5, tool["ur5"], path, initial["ur5"], 8.0)
    gains = dict(
        damping={name: damping(robot, initial[name], 10.0) for name, robot in graph.robots.items()},
        lam=5.0, beta=1.0, epsilon=5.0, pinv_damping=1e-3, posture_gain=2.0,
        postures={"tiago": initial["tiago"], "panda": initial["panda"]},
    )
    controller = DelayedFormationTracking(graph, reference, **gains)
    settings = SimulationSettings(duration=8.0, control_period=1e-3)
    states = {name: RobotState(q, np.zeros(graph.robots[name].n)) for name, q in initial.items()}
    return controller, settings, states, "B = 10 diag H, K = 200, λ = 5, β = 1, ε = 5, μ = 1e-3, k_n = 2, Δt = 1 ms, delayed"


TEAMS = {"fleet": fleet, "flyers": flyers, "mobile": mobile}


def main(names) -> int:
    rows = []
    for name in names:
        start = time.perf_counter()
        controller, settings, states, gains = TEAMS[name]()
        result = simulate(controller, settings, states)
        seconds = time.perf_counter() - start
        graph = controller.graph
        robots = ", ".join(f"{r.name} ({'fixed' if r.root is None else r.root.kind}, n = {r.n})" for r in graph.robots.values())
        print(f"{name}: {robots}", flush=True)
        print(f"  status: {result.status} {result.stop_reason}".rstrip())
        print(f"  largest formation error of the run: {result.max_formation_error():.3g}")
        leader, formation = result.max_leader_error(1.0), result.max_formation_error(last_seconds=1.0)
        print(f"  final second: leader {leader:.2e}, formation {formation:.2e} ({seconds:.0f} s)")
        rows.append((name, len(graph.robots), gains, leader, formation, result.status))
    print("\n| team | robots | gains | leader error, final 1 s | formation error, final 1 s | status |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, count, gains, leader, formation, status in rows:
        print(f"| {name} | {count} | {gains} | {leader:.2e} | {formation:.2e} | {status} |")
    return 0 if all(row[-1] == "completed" for row in rows) else 1


if __name__ == "__main__":
    chosen = sys.argv[1:] or list(TEAMS)
    unknown = [name for name in chosen if name not in TEAMS]
    if unknown:
        sys.exit(f"unknown team(s) {', '.join(unknown)}; valid: {', '.join(TEAMS)}")
    sys.exit(main(chosen))
