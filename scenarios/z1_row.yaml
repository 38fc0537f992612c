# Three identical meshed arms holding a shape with their grippers.
#
# What it demonstrates: several copies of one example-robot-data URDF
# (Unitree Z1, meshes resolved from package:// URIs in the browser view), each
# with its own name and base placement, gripper joint locked; task-space
# constraints on the grippers (frame gripperStator, world frame) hold the
# three grippers on a line 0.3 m apart while the middle arm (the leader)
# sways. Delayed reference propagation; the followers are redundant (6 joints,
# 3 constraint rows), so a null-space posture task holds their elbows.
# The followers start out of formation (different elbow angles).
name: z1_row
description: "Three Unitree Z1 arms keep their grippers on a line while the middle one moves"

x-z1: &z1
  example-robot-data: z1
  locked_joints: {jointGripper: 0.0}
  gains: {damping: [1.38, 5.81, 3.01, 0.535, 0.224, 0.0076]}   # 10 diag H(q0), N m s/rad

robots:
  - {<<: *z1, name: left,   base: {xyz: [0, 0.4, 0]},  initial: {q: [0, 1.0, -1.1, 0, 0, 0]}}
  - {<<: *z1, name: middle, base: {xyz: [0, 0.0, 0]},  initial: {q: [0, 1.2, -1.2, 0, 0, 0]}}
  - {<<: *z1, name: right,  base: {xyz: [0, -0.4, 0]}, initial: {q: [0, 1.4, -1.3, 0, 0, 0]}}

leader: middle

# p_follower - p_middle = d in the world frame (m), K = 100 N/m.
edges:
  - {i: left,  j: middle, gain: 100, constraint: {kind: frame_offset, frame_i: gripperStator, frame_j: gripperStator, offset: [0, 0.3, 0]}}
  - {i: right, j: middle, gain: 100, constraint: {kind: frame_offset, frame_i: gripperStator, frame_j: gripperStator, offset: [0, -0.3, 0]}}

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
  kind: sinusoid
  offset: [0, 1.2, -1.2, 0, 0, 0]
  amplitude: [0.25, 0.2, 0.15, 0, 0, 0]
  frequency: 0.2        # Hz
  phase: 0

simulation:
  duration: 10
  control_period: 1.0e-3
  integration_step: 1.0e-3
  integrator: rk4
  saturate_torques: true

outputs:
  convergence_tolerance: 1.0e-3
