# A MOBILE MANIPULATOR working with fixed arms in task space: TIAGo on a planar root.
#
# What it shows: TIAGo from example-robot-data on a planar root with its wheels,
# head and last wrist joint locked (a holonomic mobile manipulator: its base's
# x, y and heading, the torso lift and six arm joints, 10 velocity
# coordinates), in one formation with two fixed-base arms. A UR5 leads, its
# tool drawing a circle (resolved by the UR5 alone); TIAGo holds its tool at an
# offset from the UR5's tool, a Panda holds its hand at an offset from TIAGo's,
# positions in the world frame (frame_offset edges). Each offset is 5 cm from
# where the tools start, so the team starts out of formation, and TIAGo's base
# and arm share the motion (its null-space posture task keeps its joints, base
# included, near their initial values). Delayed propagation (eq. 46); no gain
# written (derived from the models, docs/gains.md).
#
# How to measure it:
#   formation-run mobile_manipulator --check   # the coordinates, the derived gains, the pre-check
#   formation-run mobile_manipulator           # leader and formation errors over the final second
name: mobile_manipulator
description: "TIAGo on a planar root (wheels locked) with a UR5 and a Panda in task space; derived gains"

robots:
  - name: ur5
    example-robot-data: ur5
    initial: {q: [0.0, -1.2, 1.5, -1.9, -1.57, 0.0]}
  - name: tiago
    example-robot-data: tiago_no_hand
    root_joint: planar
    locked_joints: {wheel_left_joint: 0, wheel_right_joint: 0, head_1_joint: 0, head_2_joint: 0, arm_7_joint: 0}
    initial:
      pose: {xyz: [1.2, 0, 0], rpy: [0, 0, 3.14159265]}
      q: [0.15, 0.2, -1.0, -0.2, 1.5, -1.57, 0.5]      # torso_lift_joint (m), arm_1_joint ... arm_6_joint (rad)
  - name: panda
    example-robot-data: panda
    base: {xyz: [0.6, -0.7, 0], rpy: [0, 0, 1.5707963]}
    locked_joints: {panda_finger_joint1: 0.02, panda_finger_joint2: 0.02}
    initial: {q: [0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.8]}

leader: ur5

# p_i − p_j = offset (m, world): the tools' offsets at t = 0, each moved by 5 cm
edges:
  - {i: tiago, j: ur5, constraint: {kind: frame_offset, frame_i: arm_tool_link, frame_j: tool0, offset: [0.4443, -0.1417, 0.0385]}}
  - {i: panda, j: tiago, constraint: {kind: frame_offset, frame_i: panda_hand_tcp, frame_j: arm_tool_link, offset: [-0.4200, -0.1541, 0.0745]}}

controller:
  type: tracking
  propagation: delayed
  pinv_damping: 0.001
  posture_gain: auto

reference:
  kind: circle
  frame: tool0
  center: [0.5257, 0.1092, 0.2899]
  radius: 0.1
  frequency: 0.25

simulation:
  duration: 10
  control_period: 0.001
