# Baxter's two arms as two robots of one formation; NO gain written anywhere.
#
# What it demonstrates: one robot per arm of a multi-arm URDF. Both entries load
# example-robot-data's Baxter; `joints:` selects the seven joints each robot
# controls, and every other joint (the head, the other arm, the fingers) is
# locked at 0. The left arm leads along a joint-space sinusoid; the right
# gripper keeps the offset from the left gripper that the two start in
# (`offset: initial`, world frame: 0.61 m apart), as two hands carrying a box would. Every
# gain is derived from each arm's model at its initial state and the 1 ms
# period (docs/gains.md); `formation-run baxter_arms --check` prints them, with
# each robot's selected and locked joints and the computed offset.
# The viewer draws the whole Baxter once per robot (each robot's model holds the
# other arm locked at 0), so the two drawings overlap at the torso.
# How to measure it: `formation-run baxter_arms` prints the leader's and each edge's
# error over the final second against the tolerance; tests/test_shipped_teams.py
# checks that it converges with every gain derived.
name: baxter_arms
description: "Baxter's left arm leads, its right gripper keeps the initial offset from the left one"

robots:
  - name: left
    example-robot-data: baxter
    joints: [left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2]
    initial: {q: [-0.7, -0.3, 0, 1.6, 0, 0.3, 0]}
  - name: right
    example-robot-data: baxter
    joints: [right_s0, right_s1, right_e0, right_e1, right_w0, right_w1, right_w2]
    initial: {q: [0.7, -0.3, 0, 1.6, 0, 0.3, 0]}

leader: left

edges:
  - {i: right, j: left, constraint: {kind: frame_offset, frame_i: right_gripper, frame_j: left_gripper, offset: initial}}

controller:
  type: tracking
  propagation: delayed
  pinv_damping: 1.0e-3  # m: keeps J_il^+ bounded near a singularity (a regulariser, not a gain)
  posture_gain: auto

reference:
  kind: sinusoid
  offset: [-0.7, -0.3, 0, 1.6, 0, 0.3, 0]    # rad: the initial posture
  amplitude: [0.15, 0.1, 0, 0.15, 0, 0.1, 0]   # rad
  frequency: 0.25                              # Hz

simulation:
  duration: 8
  control_period: 1.0e-3
  integrator: rk4
  saturate_torques: true

outputs:
  convergence_tolerance: 1.0e-3
