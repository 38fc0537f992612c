# Formation REGULATION with virtual-force feedback (Section III, eqs. 11 and 13)
# on a graph WITH CYCLES.
#
# What it demonstrates: Theorem 1 holds on any connected graph, not only on
# trees. Five planar arms are joined in a ring 1-2-3-4-5-1 plus the chord
# 1-3 (two cycles); all start out of formation and some are moving. The leader
# is pulled to a constant goal by A_L, every arm is damped by B_i, and each
# edge's synchronisation error q_i - q_j pulls its two ends together. The
# Lyapunov function V(t) of eq. 16 (written to lyapunov.png and summary.json)
# never increases (up to the O(dt) of the sampled controller), and the leader
# error, every formation error and every velocity go to zero.
#
# Gains: B = 3 N m s/rad (B * dt well below 2 lambda_min(H) = 0.022 kg m^2 at
# dt = 1 ms), A_L = 20 N m/rad, K = 20 N m/rad. Gravity is compensated
# exactly (the G_i term of eqs. 11, 13), so no torque saturation is needed.
name: regulation
description: "Regulation (Theorem 1) on a ring of five arms with a chord: a graph with cycles"

x-arm: &arm
  urdf: ../robots/planar_2dof.urdf

robots:
  - {<<: *arm, name: "1", base: {xyz: [0, 0.0, 0]}, initial: {q: [0, 0]}}
  - {<<: *arm, name: "2", base: {xyz: [0, 0.5, 0]}, initial: {q: [0.8, -0.5], v: [0.5, 0]}}
  - {<<: *arm, name: "3", base: {xyz: [0, 1.0, 0]}, initial: {q: [-0.6, 1.0]}}
  - {<<: *arm, name: "4", base: {xyz: [0, 1.5, 0]}, initial: {q: [1.2, 0.4], v: [0, -1.0]}}
  - {<<: *arm, name: "5", base: {xyz: [0, 2.0, 0]}, initial: {q: [-0.2, -1.1]}}

leader: "1"

edges:
  - {i: "1", j: "2", gain: 20}     # constraint defaults to joint_sync
  - {i: "2", j: "3", gain: 20}
  - {i: "3", j: "4", gain: 20}
  - {i: "4", j: "5", gain: 20}
  - {i: "5", j: "1", gain: 20}     # closes the ring
  - {i: "1", j: "3", gain: 20}     # a chord: a second cycle

controller:
  type: regulation
  damping: 3                # B_i, N m s/rad
  leader_stiffness: 20      # A_L, N m/rad

reference:
  kind: constant
  position: [pi/4, -pi/6]   # q_Ld, rad

simulation:
  duration: 10
  control_period: 0.001
  integration_step: 0.001
  integrator: rk4
  saturate_torques: false
  state_limit: 1000

outputs:
  convergence_tolerance: 0.01
  final_window: 1.0
