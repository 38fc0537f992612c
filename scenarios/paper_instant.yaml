# Section VI with INSTANT reference propagation (Section IV, eqs. 28-35):
# within one sample every child uses the message its parent computed at that
# same sample, in the tree's top-down order.
#
# What it demonstrates: Theorem 2, asymptotic formation tracking. The paper's
# initial state (every arm at rest at q = 0) would be useless here: identical
# arms that start in formation move identically under instant propagation and
# every synchronisation error stays exactly zero. So the followers start OUT
# of formation (different angles, some moving), and the formation errors of
# every edge converge while the leader tracks eq. 48. What remains at the end
# is the O(dt) error of the zero-order hold, not a delay.
#
# Gains, arms, tree and reference are those of paper.yaml (see its comments).
name: paper_instant
description: "Section VI with instant propagation, followers starting out of formation"

x-arm: &arm
  urdf: ../robots/planar_2dof.urdf

robots:
  - {<<: *arm, name: "1", base: {xyz: [0, 0.0, 0]}, initial: {q: [0, 0]}}
  - {<<: *arm, name: "2", base: {xyz: [0, 0.5, 0]}, initial: {q: [0.6, -0.4], v: [0, 1.0]}}
  - {<<: *arm, name: "3", base: {xyz: [0, 1.0, 0]}, initial: {q: [-0.5, 0.8]}}
  - {<<: *arm, name: "4", base: {xyz: [0, 1.5, 0]}, initial: {q: [1.0, 0.3], v: [-0.5, 0]}}
  - {<<: *arm, name: "5", base: {xyz: [0, 2.0, 0]}, initial: {q: [-0.3, -0.9]}}

leader: "1"

edges:
  - {i: "1", j: "2", constraint: joint_sync, gain: 20}
  - {i: "1", j: "3", constraint: joint_sync, gain: 20}
  - {i: "2", j: "4", constraint: joint_sync, gain: 20}
  - {i: "2", j: "5", constraint: joint_sync, gain: 20}

controller:
  type: tracking
  propagation: instant    # eqs. 32-35 evaluated parents-first within each sample
  damping: 4              # N m s/rad
  lam: 20                 # 1/s
  beta: 5
  epsilon: 10             # 1/s

reference:
  kind: sinusoid
  offset: pi/4
  amplitude: pi/3
  frequency: 0.5
  phase: 0

simulation:
  duration: 10
  control_period: 0.001
  integration_step: 0.001
  integrator: rk4
  saturate_torques: true   # the large initial formation errors ask for big torques at first
  state_limit: 1000

outputs:
  convergence_tolerance: 0.01
  final_window: 1.0
