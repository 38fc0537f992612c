"""Teams with frame_pose (SE(3)) edges, for the compiled-loop tests (tests/test_compiled.py and others).

``PANDA_XARM7``: a Panda (fingers locked) leads along a joint-space sinusoid; an
xArm7 facing it keeps its ``link_eef`` at a fixed pose in the Panda's
``panda_hand_tcp`` (one ``frame_pose`` edge: 6 rows, a wide 6 × 7 Jacobian with
a one-dimensional null space for the posture task). The desired pose is 2-3 cm
and about 0.05 rad away from the initial one, so the edge pulls from the start;
every gain is derived (``auto``). The xArm7 is kept away from ``joint2 = 0``,
where its joints 1 and 3 line up: there the derived per-joint damping is too
large for the light mode that turns them against each other, and the
sampled-data loop chatters (a property of the gains, seen on both engines).
``benchmarks/bench_frame_pose.py`` runs the same team for 10 s.
"""

from __future__ import annotations

from formation.scenario import build, parse_scenario

PANDA_XARM7 = """
name: panda_xarm7_pose
description: "A Panda leads; an xArm7 holds its hand at a fixed pose (SE(3)) in the Panda's hand frame"
robots:
  - name: panda
    example-robot-data: panda
    locked_joints: {panda_finger_joint1: 0.02, panda_finger_joint2: 0.02}
    base: {xyz: [0, 0, 0]}
    initial: {q: [0, -0.3, 0, -2.2, 0, 1.9, 0.8]}
  - name: xarm
    example-robot-data: xarm7
    base: {xyz: [0.9, 0, 0], rpy: [0, 0, pi]}
    initial: {q: [0, 0.4, 0, 1.2, 0, 0.8, 0]}
leader: panda
edges:
  - i: xarm
    j: panda
    constraint: {kind: frame_pose, frame_i: link_eef, frame_j: panda_hand_tcp,
                 offset_xyz: [-0.08, 0.02, 0.15], offset_rpy: [0.05, -0.05, 3.1]}
controller:
  type: tracking
  propagation: delayed
  pinv_damping: 1.0e-3
  posture_gain: auto
reference:
  kind: sinusoid
  offset: [0, -0.3, 0, -2.2, 0, 1.9, 0.8]
  amplitude: [0.2, 0.1, 0.2, 0.1, 0.2, 0.1, 0.2]
  frequency: 0.25
simulation:
  duration: 10
  control_period: 1.0e-3
  integrator: rk4
  saturate_torques: true
"""


def panda_xarm7(duration: float = 0.3, text: str = PANDA_XARM7):
    """The built Panda → xArm7 team (formation.scenario.build), ``duration`` simulated seconds."""
    return build(parse_scenario(text).with_duration(duration))


def planar_pose_chain(count: int = 6, duration: float = 0.2):
    """``count`` planar 2-DOF arms 0.5 m apart along y, each holding its tool's pose to the previous one's.

    ``scenarios/frame_offset.yaml``'s arms with full poses: tall 6 × 2 edge Jacobians (rank 2),
    desired poses that equal joint angles reach, delayed tracking with a damped pseudo-inverse,
    the arms starting apart. Returns what tests use of a built scenario: ``graph``,
    ``controller``, ``settings``, ``initial``.
    """
    from types import SimpleNamespace

    import numpy as np

    from formation.constraints import FramePoseOffset
    from formation.control import DelayedFormationTracking
    from formation.graph import Edge, FormationGraph
    from formation.paper import PLANAR_2DOF_URDF
    from formation.reference import SinusoidReference
    from formation.robot import Robot, placement
    from formation.simulation import SimulationSettings, initial_states

    robots = [Robot.from_urdf(str(k + 1), PLANAR_2DOF_URDF, placement(xyz=(0.0, 0.5 * k, 0.0))) for k in range(count)]
    edges = [Edge(str(k), str(k + 1), FramePoseOffset("tool", "tool", (0.0, -0.5, 0.0)), 20.0) for k in range(1, count)]
    graph = FormationGraph(robots, edges, leader="1")
    controller = DelayedFormationTracking(graph, SinusoidReference.paper(), damping=2.0, lam=10.0, beta=2.0,
                                          epsilon=5.0, pinv_damping=1e-2)
    rng = np.random.default_rng(count)
    initial = initial_states(graph, {name: rng.uniform(0.3, 1.2, 2) for name in graph.robot_names})
    settings = SimulationSettings(duration=duration, control_period=1e-3)
    return SimpleNamespace(graph=graph, controller=controller, settings=settings, initial=initial)
