# A full-pose (SE(3)) edge: an xArm7 holds its hand at a fixed pose in the
# hand frame of a Panda that leads.
#
# What it demonstrates: the frame_pose constraint, f = log6(T_d^-1 T_j^-1 T_i)
# (six rows: 3 in m, 3 in rad; docs/scenarios.md), between two different arms
# from example-robot-data. The Panda (fingers locked) leads along a joint-space
# sinusoid; the xArm7 stands facing it 0.9 m away and keeps its link_eef at a
# fixed pose in the Panda's panda_hand_tcp. The edge's Jacobian is a wide 6 x 7
# matrix, so a posture task in its one-dimensional null space holds the
# xArm7's posture. The desired pose is 2-3 cm and about 0.05 rad from the one
# the arms start in, so the edge pulls from the start. Every gain is derived
# (`formation-run panda_xarm7_pose --check` prints them); the damping is
# ω_B H(q) at every sample, so the light mode between the xArm7's joints 1 and
# 3 near joint2 = 0 keeps its margin too (docs/gains.md, section 5). Tracking
# only: as a regulation to a constant goal (0.1 rad from the Panda's start,
# gains derived for it), the edge's margin is lost along the motion (the run
# says when, on stderr and in summary.json) and the xArm7 diverges.
# How to measure it: `formation-run panda_xarm7_pose` prints the leader's and
# the edge's error over the final second (m and rad); the compiled-loop tests
# run this team (tests/pose_teams.py), and benchmarks/bench_frame_pose.py times
# it on both engines.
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
