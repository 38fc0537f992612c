# Three meshed arms whose grippers keep their mutual distances: a distance-based formation.
#
# What it demonstrates: the `distance` edge kind, |p_i - p_j| = d between two
# frames in the world frame. Three Unitree Z1 arms stand on a triangle; each
# pair of grippers (frame gripperStator) is held at a distance, so the three
# edges form a cycle, a rigid triangle of grippers that may still turn and
# move as a whole (only distances are held, not directions). Regulation
# (Theorem 1 holds on any connected graph): the leader is pulled to a goal
# posture while the followers, which start out of formation, bring their
# grippers to 0.45 m from the leader's and `initial` (their starting
# distance) from each other. No gain is written: each is derived from the
# models and the control period (docs/gains.md).
# How to measure it: `formation-run z1_distances` prints the leader's and each
# edge's error over the final second against the tolerance;
# tests/test_distance_edges.py checks that it converges, with V(t) never
# increasing, and that both engines run it alike (to 1e-9).
name: z1_distances
description: "Three Unitree Z1 arms keep their grippers at mutual distances (a rigid triangle) while the leader moves"

x-z1: &z1
  example-robot-data: z1
  locked_joints: {jointGripper: 0.0}

robots:
  - {<<: *z1, name: lead,  base: {xyz: [0, 0, 0]},        initial: {q: [0, 1.2, -1.2, 0, 0, 0]}}
  - {<<: *z1, name: left,  base: {xyz: [0.5, 0.35, 0]},   initial: {q: [0.3, 1.0, -1.1, 0, 0, 0]}}
  - {<<: *z1, name: right, base: {xyz: [0.5, -0.35, 0]},  initial: {q: [-0.3, 1.4, -1.3, 0, 0, 0]}}

leader: lead

# |p_i - p_j| = d, m, world frame (the grippers' origins).
edges:
  - {i: left,  j: lead,  constraint: {kind: distance, frame_i: gripperStator, frame_j: gripperStator, distance: 0.45}}
  - {i: right, j: lead,  constraint: {kind: distance, frame_i: gripperStator, frame_j: gripperStator, distance: 0.45}}
  - {i: left,  j: right, constraint: {kind: distance, frame_i: gripperStator, frame_j: gripperStator, distance: initial}}

controller:
  type: regulation

reference:
  kind: constant
  position: [0.3, 1.0, -1.0, 0, 0.2, 0]   # q_Ld, rad

simulation:
  duration: 10
  control_period: 1.0e-3
  integration_step: 1.0e-3
  integrator: rk4
  saturate_torques: true

outputs:
  convergence_tolerance: 1.0e-3
