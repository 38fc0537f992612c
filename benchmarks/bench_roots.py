"""A robot-step of robots that move on the compiled path, against an arm of as many velocity coordinates.

Prints µs per robot-step (one robot's law and its plant over one control period, RK4,
``loop_seconds / (samples · robots)`` of :class:`formation.compiled.CompiledFormation`)
for teams of ``--robots`` robots of one kind, each holding a frame offset from the one
before it, under regulation and delayed tracking:

* ``base``: the holonomic base (``robots/holonomic_base.urdf`` on a planar root, nv = 3),
  against ``arm3``, a 3-joint arm (nv = 3, built here: a turret and two pitch joints);
* ``flyer``: the free flyer (``robots/free_flyer.urdf`` on a free-flyer root, nv = 6),
  against the UR5 of example-robot-data (nv = 6), both holding full-pose offsets (six
  rows: a free flyer's orientation is part of its formation), so that the two differ by
  the root alone.

A root's robot-step runs the Munthe-Kaas RK4 on its group, calling the model's dynamics at
each stage. Both kinds are timed with their generated dynamics (the default) and with
Pinocchio's generic algorithms (``FORMATION_CODEGEN=0``), one robot per call (no SIMD
lanes, which a root's library has not). The ratios root / arm, generated against
generated and generic against generic, are measured in this one run, with the load
average before and after. Each figure is the best of ``--repeat``.

Run:  python benchmarks/bench_roots.py [--robots 8] [--duration 1.0] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import pinocchio as pin

from formation.compiled import CompiledFormation
from formation.constraints import FramePoseOffset, FramePositionOffset
from formation.control import DelayedFormationTracking, FormationRegulation, RobotState
from formation.example_robots import example_robot_by_name
from formation.graph import Edge, FormationGraph
from formation.reference import ConstantReference
from formation.robot import Robot
from formation.shipped import ROBOTS_DIR
from formation.simulation import SimulationSettings


def arm3(name: str) -> Robot:
    """A 3-joint arm (z turret, two y pitch joints), links of 0.3 m and 2, 1.5, 1 kg, a ``tool`` frame."""
    model = pin.Model()
    parent = 0
    for k, (joint, mass) in enumerate(((pin.JointModelRZ(), 2.0), (pin.JointModelRY(), 1.5), (pin.JointModelRY(), 1.0))):
        offset = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.1 if k == 0 else 0.3]))
        parent = model.addJoint(parent, joint, offset, f"joint{k + 1}")
        inertia = pin.Inertia.FromCylinder(mass, 0.04, 0.3)
        model.appendBodyToJoint(parent, inertia, pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.15])))
    model.addFrame(pin.Frame("tool", parent, 0, pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.3])), pin.FrameType.OP_FRAME))
    return Robot(name, model)


#: kind: (make a robot by name, the frame its edges hold, where its team starts and goes: None for the
#: neutral configuration; the UR5 bent, rad, since stretched out at 0 its tool's pose Jacobian is singular)
KINDS = {
    "base": (lambda name: Robot.from_urdf(name, ROBOTS_DIR / "holonomic_base.urdf", root_joint="planar"), "top", None),
    "arm3": (arm3, "tool", None),
    "flyer": (lambda name: Robot.from_urdf(name, ROBOTS_DIR / "free_flyer.urdf", root_joint="free_flyer"), "body", None),
    "ur5": (lambda name: Robot.from_urdf(name, example_robot_by_name("ur5")), "tool0", (0.0, -1.2, 1.5, -1.9, -1.57, 0.0)),
}
#: (root, arm, the edges' constraint from the frame and the offset): each pair holds the same edges
PAIRS = (
    ("base", "arm3", lambda frame, d: FramePositionOffset(frame, frame, d)),
    ("flyer", "ur5", lambda frame, d: FramePoseOffset(frame, frame, d)),
)


def team(kind: str, count: int, law: str, constraint):
    make, frame, where = KINDS[kind]
    robots = [make(f"r{k}") for k in range(count)]
    edges = [Edge(f"r{k}", f"r{k - 1}", constraint(frame, (0.0, 0.0, 0.0)), 100.0) for k in range(1, count)]
    graph = FormationGraph(robots, edges, leader="r0")
    leader = graph.robots["r0"]
    goal = leader.neutral() if where is None else np.array(where)
    damping = {name: 5.0 * np.eye(r.n) for name, r in graph.robots.items()}
    if law == "regulation":
        controller = FormationRegulation(graph, goal, damping=damping, leader_stiffness=20.0)
    else:
        controller = DelayedFormationTracking(graph, ConstantReference(goal, velocity_size=leader.n), damping=damping,
                                              lam=2.0, beta=0.5, epsilon=1.0, pinv_damping=1e-3)
    rng = np.random.default_rng(1)
    initial = {}
    for name, robot in graph.robots.items():  # near the neutral configuration, moving
        q = robot.integrate(goal, 0.1 * rng.normal(size=robot.n))
        initial[name] = RobotState(q, 0.1 * rng.normal(size=robot.n))
    return controller, initial


def robot_step(kind: str, count: int, law: str, constraint, duration: float, repeat: int,
               generated: bool) -> tuple[float, str]:
    """µs per robot-step (best of ``repeat``), and the dynamics the run used."""
    previous = os.environ.get("FORMATION_CODEGEN")
    os.environ["FORMATION_CODEGEN"] = "1" if generated else "0"
    try:
        controller, initial = team(kind, count, law, constraint)
        compiled = CompiledFormation(controller, lanes=False)
    finally:
        if previous is None:
            os.environ.pop("FORMATION_CODEGEN")
        else:
            os.environ["FORMATION_CODEGEN"] = previous
    settings = SimulationSettings(duration=duration, control_period=1e-3)
    best = float("inf")
    for _ in range(repeat):
        result = compiled.run(settings, initial)
        assert result.completed, result.stop_reason
        best = min(best, compiled.loop_seconds)
    return 1e6 * best / ((settings.samples + 1) * count), compiled.dynamics_label


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=8)
    parser.add_argument("--duration", type=float, default=1.0, help="s of simulated time per run (1 ms samples)")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{args.robots} robots per team, {args.duration:g} s at 1 ms, RK4, best of {args.repeat}; µs per robot-step")
    print(f"{'law':<11} {'root':<6} {'µs gen':>7} {'µs pin':>7}   {'arm':<5} {'µs gen':>7} {'µs pin':>7}   "
          f"{'gen/gen':>8} {'pin/pin':>8}")
    started = time.perf_counter()
    for law in ("regulation", "delayed"):
        for root, arm, constraint in PAIRS:
            timed = {}
            for kind in (root, arm):
                for generated in (True, False):
                    us, label = robot_step(kind, args.robots, law, constraint, args.duration, args.repeat, generated)
                    assert label == ("generated" if generated else "generic"), (kind, label)
                    timed[kind, generated] = us
            print(f"{law:<11} {root:<6} {timed[root, True]:7.2f} {timed[root, False]:7.2f}   "
                  f"{arm:<5} {timed[arm, True]:7.2f} {timed[arm, False]:7.2f}   "
                  f"{timed[root, True] / timed[arm, True]:8.2f} {timed[root, False] / timed[arm, False]:8.2f}")
    print(f"({time.perf_counter() - started:.0f} s) load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
