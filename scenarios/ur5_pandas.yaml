# A heterogeneous team in task space: a UR5 leads two Franka Pandas.
#
# What it demonstrates: robots with different numbers of joints (6 and 7) from
# example-robot-data, the Pandas' fingers locked (reduced models), and
# task-space constraints on named frames in the world frame. Each Panda holds
# its hand (panda_hand_tcp) at a fixed offset from the UR5's tool0, so the
# three end effectors form a triangle that moves with the leader. The leader's
# tool0 draws a horizontal circle (radius 0.1 m, 0.25 Hz): a task-space
# reference the leader alone resolves into its joint reference before the run
# (closed-loop differential IK, formation/task_reference.py), so the
# controllers keep the paper's structure. The Pandas know nothing of it. Delayed reference propagation (eq. 46), with the bracketing of
# eq. 46 (defined for robots of different joint counts).
#
# Additions to the paper, both documented in formation/control/tracking.py:
#   - posture_gain: the Pandas are redundant (7 joints, 3 constraint rows), so
#     a damped posture task in the null space of J_il holds them near their
#     start posture instead of drifting;
#   - pinv_damping mu = 1e-3 m keeps J_il^+ bounded near singularities.
# Gains: B_i = 10 diag H_i(q0), per robot (light wrist joints need small
# damping for the sampled loop to stay stable at 1 ms).
# How to measure it: `formation-run ur5_pandas` prints the errors over the
# final second; tests/test_any_urdf.py checks them against Theorem 3's c * dt.
name: ur5_pandas
description: "UR5 leader, two Pandas (fingers locked) holding a triangle of end-effector positions"

robots:
  - name: ur5
    example-robot-data: ur5
    base: {xyz: [0, 0, 0]}
    initial: {q: [0, -1.2, 1.5, -1.9, -1.57, 0]}
    gains: {damping: [17.0, 27.2, 8.5, 2.41, 2.53, 0.17]}
  - name: panda_a
    example-robot-data: panda
    locked_joints: {panda_finger_joint1: 0.02, panda_finger_joint2: 0.02}
    base: {xyz: [0.9, 0.5, 0], rpy: [0, 0, pi]}
    initial: {q: [0, -0.3, 0, -2.2, 0, 1.9, 0.8]}
    gains: {damping: [9.5, 18.6, 12.2, 10.0, 0.34, 0.54, 0.07]}
  - name: panda_b
    example-robot-data: panda
    locked_joints: {panda_finger_joint1: 0.02, panda_finger_joint2: 0.02}
    base: {xyz: [0.9, -0.5, 0], rpy: [0, 0, pi]}
    initial: {q: [0, -0.3, 0, -2.2, 0, 1.9, 0.8]}
    gains: {damping: [9.5, 18.6, 12.2, 10.0, 0.34, 0.54, 0.07]}

leader: ur5

# p_panda_hand - p_ur5_tool0 = d (world frame, m); K = 200 N/m.
edges:
  - {i: panda_a, j: ur5, gain: 200, constraint: {kind: frame_offset, frame_i: panda_hand_tcp, frame_j: tool0, offset: [0.0, 0.25, 0.1]}}
  - {i: panda_b, j: ur5, gain: 200, constraint: {kind: frame_offset, frame_i: panda_hand_tcp, frame_j: tool0, offset: [0.0, -0.25, 0.1]}}

controller:
  type: tracking
  propagation: delayed
  damping: 1.0          # overridden per robot above
  lam: 5                # 1/s
  beta: 1
  epsilon: 5            # 1/s
  pinv_damping: 1.0e-3  # m
  posture_gain: 2       # 1/s

reference:
  kind: circle
  frame: tool0
  center: [0.5257455, 0.1092155, 0.2898567]   # m, world: tool0 starts on the circle
  radius: 0.1           # m
  frequency: 0.25       # Hz
  normal: [0, 0, 1]     # a horizontal circle

simulation:
  duration: 12
  control_period: 1.0e-3
  integration_step: 1.0e-3
  integrator: rk4
  saturate_torques: true

outputs:
  convergence_tolerance: 1.0e-3
