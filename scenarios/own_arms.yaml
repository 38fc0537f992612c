# Bring your own arms, with NO gain written anywhere: an xArm7 leads an SO-101
# and a UR10 in task space.
#
# What it demonstrates: three different arms from example-robot-data, from the
# lightest (the SO-101: smallest joint-space inertia eigenvalue about 1e-5
# kg·m², gripper locked) to the heaviest (the UR10: about 7 kg·m² on the
# shoulder). Every gain is left out, so each one is derived from the robots'
# models at their initial state and the 1 ms control period (docs/gains.md):
# per-joint damping B_i from each joint's ZOH bound, one shared edge gain K
# (Theorem 2), λ, β, ε and the posture gain from the sampling rate and the
# effective task-space inertia. `formation-run own_arms --check` prints them
# and the stability pre-check; with one scalar `damping: 1.0` instead, the
# pre-check flags three joints, and the run diverges within a few samples with
# the torques unsaturated (examples/own_arms.ipynb runs both).
#
# The formation is the one the arms start in (`offset: initial`): the SO-101's
# and the UR10's tool frames keep their initial offsets from the xArm7's end
# frame while it draws a horizontal circle (radius 3 cm, 0.2 Hz). The two
# followers are redundant (5 and 6 joints for 3 rows), so the null-space
# posture task holds them near their start posture.
# How to measure it: `formation-run own_arms` prints the leader's and each edge's
# error over the final second against the tolerance; tests/test_shipped_teams.py
# checks that it converges with every gain derived.
name: own_arms
description: "xArm7 leader, SO-101 and UR10 followers holding their initial tool offsets; every gain derived"

robots:
  - name: xarm
    example-robot-data: xarm7
    base: {xyz: [0, 0, 0]}
    initial: {q: [0, -0.5, 0, 0.8, 0, 1.3, 0]}
  - name: so
    example-robot-data: so101
    locked_joints: {gripper: 0.0}
    base: {xyz: [0.35, 0.35, 0], rpy: [0, 0, -pi/2]}
    initial: {q: [0, -0.6, 0.6, 0.9, 0]}
  - name: ur10
    example-robot-data: ur10
    base: {xyz: [1.0, -0.3, 0], rpy: [0, 0, pi]}
    initial: {q: [0, -1.2, 1.5, -1.9, -1.57, 0]}

leader: xarm

edges:
  - {i: so, j: xarm, constraint: {kind: frame_offset, frame_i: gripper_frame_link, frame_j: link_eef, offset: initial}}
  - {i: ur10, j: xarm, constraint: {kind: frame_offset, frame_i: tool0, frame_j: link_eef, offset: initial}}

controller:
  type: tracking
  propagation: delayed
  pinv_damping: 1.0e-3  # m: keeps J_il^+ bounded near a singularity (a regulariser, not a gain)
  posture_gain: auto

reference:
  kind: circle
  frame: link_eef
  center: [0.302351239, 3.58465206e-06, 0.435358942]   # m: link_eef starts on the circle
  radius: 0.03          # m
  frequency: 0.2        # Hz
  normal: [0, 0, 1]

simulation:
  duration: 8
  control_period: 1.0e-3
  integrator: rk4
  saturate_torques: true

outputs:
  convergence_tolerance: 1.0e-3
