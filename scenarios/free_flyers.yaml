# Three FREE FLYERS keeping a full-pose formation while the leader turns and translates.
#
# What it shows: robots/free_flyer.urdf on a free-flyer root (a pose in SE(3),
# fully actuated: a force and a torque on the body, as thrusters give one). The
# leader's body goes through waypoints in position and orientation (minimum-jerk,
# one rotation axis per segment), resolved by the leader alone before the run;
# the two others hold their body's full pose in the leader's body frame
# (frame_pose edges: position and orientation), so the triangle turns with the
# leader, in roll and pitch too. They start out of formation, turned. Tracking,
# instant propagation; no gain written (derived from the models, docs/gains.md).
#
# How to measure it:
#   formation-run free_flyers --check   # the coordinates, the derived gains, the pre-check
#   formation-run free_flyers           # leader and formation errors over the final second
name: free_flyers
description: "Three free flyers in a full-pose formation behind a leader that turns and translates; derived gains"

x-flyer: &flyer
  urdf: ../robots/free_flyer.urdf
  root_joint: free_flyer

robots:
  - {<<: *flyer, name: a, initial: {pose: {xyz: [0, 0, 1.0]}}}
  - {<<: *flyer, name: b, initial: {pose: {xyz: [-0.9, 0.8, 1.1], rpy: [0.1, 0, 0.2]}}}
  - {<<: *flyer, name: c, initial: {pose: {xyz: [-1.1, -0.7, 0.9], rpy: [0, -0.1, -0.2]}}}

leader: a

# b's and c's body held 1 m behind and 1 m to either side of a's body, in a's frame, turned as a is
edges:
  - {i: b, j: a, constraint: {kind: frame_pose, frame_i: body, frame_j: body, offset_xyz: [-1.0, 1.0, 0]}}
  - {i: c, j: a, constraint: {kind: frame_pose, frame_i: body, frame_j: body, offset_xyz: [-1.0, -1.0, 0]}}

controller:
  type: tracking
  propagation: instant

reference:
  kind: frame_waypoints
  frame: body
  times: [0, 3, 6, 9]
  positions: [[0, 0, 1], [2, 0, 1], [3, 1, 1.5], [3, 2, 1.5]]
  orientations: [[0, 0, 0], [0, 0, 0.8], [0.3, 0, 1.6], [0, 0, 1.6]]

simulation:
  duration: 11
  control_period: 0.002
