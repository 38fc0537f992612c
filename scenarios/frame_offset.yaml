# TASK-SPACE formation: the arms' tool frames keep fixed offsets in the
# world's x-z plane (the frame_offset constraint, f = S (p_i - p_j - d)).
#
# What it demonstrates: a constraint whose Jacobians depend on the state
# (world-frame frame Jacobians, base placements applied, their rates from
# Pinocchio), the damped pseudo-inverse J_il^+ of eq. 46 (pinv_damping), and
# arms that reach the same formation with different joint angles. Three arms
# stand 0.5 m apart along y; only x and z are constrained, so the y spacing
# does not count. Robot 2's tool stays 5 cm below the leader's tool, robot 3's
# 5 cm below robot 2's and 3 cm behind it (-x). The elbows stay bent: with a
# stretched elbow the 2x2 Jacobian is singular.
#
# Residuals are in metres, so the edge gain is in N/m and larger than the
# joint-space ones; the convergence tolerance (m) is 1 mm.
name: frame_offset
description: "Tool frames at fixed x-z offsets (task-space constraint), chain 1-2-3"

x-arm: &arm
  urdf: ../robots/planar_2dof.urdf

robots:
  - {<<: *arm, name: "1", base: {xyz: [0, 0.0, 0]}, initial: {q: [0.3, 1.2]}}
  - {<<: *arm, name: "2", base: {xyz: [0, 0.5, 0]}, initial: {q: [0.1, 1.0]}}
  - {<<: *arm, name: "3", base: {xyz: [0, 1.0, 0]}, initial: {q: [0.4, 1.6]}}

leader: "1"

edges:
  - i: "1"
    j: "2"
    constraint:
      kind: frame_offset
      frame_i: tool           # a frame of robot 1's URDF
      frame_j: tool           # a frame of robot 2's URDF
      offset: [0, 0, 0.05]    # p_1 - p_2, m (x, y, z; y is not constrained)
      axes: xz
    gain: 400                 # K_12, N/m
  - i: "2"
    j: "3"
    constraint: {kind: frame_offset, frame_i: tool, frame_j: tool, offset: [0.03, 0, 0.05], axes: xz}
    gain: 400

controller:
  type: tracking
  propagation: delayed
  damping: 4
  lam: 20
  beta: 20
  epsilon: 20
  pinv_damping: 0.001         # mu of J^+ = J^T (J J^T + mu^2 I)^-1, m

reference:
  kind: sinusoid
  offset: [0.3, 1.2]          # rad
  amplitude: [0.3, 0.3]       # rad
  frequency: 0.25             # Hz
  phase: [0, pi/2]            # rad

simulation:
  duration: 8
  control_period: 0.001
  integrator: rk4
  saturate_torques: true
  state_limit: 1000

outputs:
  convergence_tolerance: 0.001   # m for the edges, rad for the leader
  final_window: 1.0
