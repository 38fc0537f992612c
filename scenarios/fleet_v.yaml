# A FLEET of seven holonomic bases in a V behind a leader that follows frame waypoints.
#
# What it shows: the classic mobile-robot formation with the paper's laws. Each
# base is robots/holonomic_base.urdf on a planar root (x, y, heading; fully
# actuated, as mecanum wheels make a base). The leader's base_link goes through
# four waypoints (positions and headings, minimum-jerk in between), resolved by
# the leader alone before the run; the six others form a V, each holding its
# pose in its parent's frame (joint_sync of the roots: the difference on SE(2),
# so the V turns with the leader). They start out of formation. Tracking,
# instant propagation down the two arms of the V; no gain written (derived from
# the models, docs/gains.md).
#
# How to measure it:
#   formation-run fleet_v --check     # the coordinates, the derived gains, the pre-check
#   formation-run fleet_v             # leader and formation errors over the final second
name: fleet_v
description: "Seven holonomic bases in a V behind a leader following frame waypoints; derived gains"

x-base: &base
  urdf: ../robots/holonomic_base.urdf
  root_joint: planar

robots:
  - {<<: *base, name: leader}
  - {<<: *base, name: left1, initial: {pose: {xyz: [-1.2, 0.7, 0], rpy: [0, 0, 0.2]}}}
  - {<<: *base, name: left2, initial: {pose: {xyz: [-1.9, 2.0, 0], rpy: [0, 0, -0.3]}}}
  - {<<: *base, name: left3, initial: {pose: {xyz: [-3.2, 2.5, 0], rpy: [0, 0, 0.1]}}}
  - {<<: *base, name: right1, initial: {pose: {xyz: [-0.8, -1.1, 0], rpy: [0, 0, -0.2]}}}
  - {<<: *base, name: right2, initial: {pose: {xyz: [-2.2, -1.6, 0], rpy: [0, 0, 0.3]}}}
  - {<<: *base, name: right3, initial: {pose: {xyz: [-2.8, -2.9, 0], rpy: [0, 0, 0]}}}

leader: leader

# f = q_i ⊖ (q_j ⊕ offset): robot i at (x, y, θ) = offset in robot j's frame (m, m, rad)
edges:
  - {i: left1, j: leader, constraint: {kind: joint_sync, offset: [-1.0, 0.9, 0]}}
  - {i: left2, j: left1, constraint: {kind: joint_sync, offset: [-1.0, 0.9, 0]}}
  - {i: left3, j: left2, constraint: {kind: joint_sync, offset: [-1.0, 0.9, 0]}}
  - {i: right1, j: leader, constraint: {kind: joint_sync, offset: [-1.0, -0.9, 0]}}
  - {i: right2, j: right1, constraint: {kind: joint_sync, offset: [-1.0, -0.9, 0]}}
  - {i: right3, j: right2, constraint: {kind: joint_sync, offset: [-1.0, -0.9, 0]}}

controller:
  type: tracking
  propagation: instant

reference:
  kind: frame_waypoints
  frame: base_link
  axes: xy
  times: [0, 4, 8, 12]
  positions: [[0, 0, 0], [4, 0, 0], [7, 3, 0], [7, 7, 0]]
  orientations: [[0, 0, 0], [0, 0, 0], [0, 0, 1.5707963], [0, 0, 1.5707963]]

simulation:
  duration: 15
  control_period: 0.002
