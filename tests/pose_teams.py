"""Teams with frame_pose (SE(3)) edges, for the compiled-loop tests (tests/test_compiled.py and others).

:func:`panda_xarm7`: ``scenarios/panda_xarm7_pose.yaml`` (shipped; its header
says what it shows), built and shortened: a Panda (fingers locked) leads along
a joint-space sinusoid; an xArm7 facing it keeps its ``link_eef`` at a fixed
pose in the Panda's ``panda_hand_tcp`` (one ``frame_pose`` edge: 6 rows, a wide
6 × 7 Jacobian with a one-dimensional null space for the posture task), every
gain derived. ``benchmarks/bench_frame_pose.py`` runs the same file for 10 s.
:func:`planar_pose_chain`: planar arms chained by full poses, built in code.
"""

from __future__ import annotations

from formation.scenario import build, load_scenario
from formation.shipped import shipped_scenarios

#: The shipped scenario file of the Panda → xArm7 team.
PANDA_XARM7 = shipped_scenarios()["panda_xarm7_pose"]


def panda_xarm7(duration: float = 0.3):
    """The built Panda → xArm7 team (formation.scenario.build), ``duration`` simulated seconds."""
    return build(load_scenario(PANDA_XARM7).with_duration(duration))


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
