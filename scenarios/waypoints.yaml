# Formation tracking of a WAYPOINT path, with joint-synchronisation OFFSETS.
#
# What it demonstrates: a leader reference other than a sinusoid (minimum-jerk
# quintic segments through joint waypoints: at rest at every waypoint, smooth
# position, velocity and acceleration), and a formation that is not "all arms
# equal": on each edge f = q_i - q_j - offset, so robot 2 keeps its shoulder
# 0.3 rad below the leader's and robot 3 keeps its elbow 0.4 rad above
# robot 2's. Four arms in a tree 1 -> {2, 4}, 2 -> {3}, delayed propagation.
# Robot 4 overrides the team's damping and epsilon (robots[k].gains).
name: waypoints
description: "Tracking a waypoint path; joint_sync with offsets; per-robot gain overrides"

x-arm: &arm
  urdf: ../robots/planar_2dof.urdf

robots:
  - {<<: *arm, name: "1", base: {xyz: [0, 0.0, 0]}, initial: {q: [0, 0]}}
  - {<<: *arm, name: "2", base: {xyz: [0, 0.5, 0]}, initial: {q: [-0.3, 0]}}
  - {<<: *arm, name: "3", base: {xyz: [0, 1.0, 0]}, initial: {q: [-0.3, 0.4]}}
  - <<: *arm
    name: "4"
    base: {xyz: [0, 1.5, 0], rpy: [0, 0, 0]}
    initial: {q: [0.5, -0.5], v: [0, 0]}       # starts out of formation
    gains: {damping: [5, 3], epsilon: 15}      # per-joint B_4, N m s/rad; epsilon_4, 1/s

leader: "1"

edges:
  - {i: "1", j: "2", constraint: {kind: joint_sync, offset: [0.3, 0]}, gain: 20}    # q_1 - q_2 = (0.3, 0) rad
  - {i: "2", j: "3", constraint: {kind: joint_sync, offset: [0, -0.4]}, gain: 20}   # q_2 - q_3 = (0, -0.4) rad
  - {i: "1", j: "4", constraint: {kind: joint_sync}, gain: [20, 15]}                # per-joint K_14, N m/rad

controller:
  type: tracking
  propagation: delayed
  damping: 4
  lam: 20
  beta: 5
  epsilon: 10

reference:
  kind: waypoints
  times: [0, 2, 4, 6]                                      # s
  positions: [[0, 0], [pi/3, -pi/4], [pi/6, pi/3], [0, 0]] # rad, one [shoulder, elbow] per time

simulation:
  duration: 8
  control_period: 0.001
  integration_step: 0.0005   # two RK4 steps per control period
  integrator: rk4
  saturate_torques: true
  state_limit: 1000

outputs:
  convergence_tolerance: 0.01
  final_window: 1.0
