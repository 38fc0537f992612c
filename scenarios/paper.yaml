# The paper's Section VI (Y.-H. Liu, "Formation Control of Multiple Robots
# Using Constrained Motion Formulation"): formation tracking with DELAYED
# reference propagation (Section V, eq. 46).
#
# What it demonstrates: five identical 2-DOF planar arms in the tree of Fig. 1
# (1 -> {2, 3}, 2 -> {4, 5}) keep the joint synchronisation q_i - q_j = 0
# (eq. 47) on every edge while the leader, robot 1, tracks eq. 48,
# theta(t) = pi/4 + (pi/3) sin(pi t) on both joints. Every arm starts at rest
# at q = 0: the arms start *in* formation, and the formation errors of Fig. 4
# come from the one-sample message delay. Theorem 3 bounds the steady errors
# by c * control_period: at 1 ms they settle around 5e-4 rad.
#
# The paper gives no gains, link parameters, sampling period or duration;
# these are ours (formation/paper.py, SECTION6_GAINS):
#   - B = 4 N m s/rad: a zero-order-hold controller stays stable while roughly
#     B * dt < 2 lambda_min(H); lambda_min(H) = 0.011 kg m^2 for this arm
#     (stretched), so B = 4 leaves a margin even at dt = 4 ms.
#   - lam = 20 1/s, beta = 5, epsilon = 10 1/s, K = 20 N m/rad.
#   - The reference starts at full velocity while the arms rest, so the first
#     fraction of a second asks for large torques: torques are saturated to
#     the URDF's effort limits (40 N m shoulder, 20 N m elbow).
name: paper
description: "Section VI: five planar arms, tree 1->{2,3}, 2->{4,5}, delayed propagation, eq. 48"

# One robot entry, reused below with YAML merge keys (<<: *arm). Keys that
# start with "x-" are ignored by the loader: a place for anchors.
x-arm: &arm
  urdf: ../robots/planar_2dof.urdf   # relative to this file
  initial: {q: [0, 0], v: [0, 0]}    # rad, rad/s: at rest, stretched

robots:
  - {<<: *arm, name: "1", base: {xyz: [0, 0.0, 0]}}
  - {<<: *arm, name: "2", base: {xyz: [0, 0.5, 0]}}
  - {<<: *arm, name: "3", base: {xyz: [0, 1.0, 0]}}
  - {<<: *arm, name: "4", base: {xyz: [0, 1.5, 0]}}
  - {<<: *arm, name: "5", base: {xyz: [0, 2.0, 0]}}

leader: "1"

# The tree of Fig. 1; every edge is q_i - q_j = 0 with K_ij = 20 N m/rad.
edges:
  - {i: "1", j: "2", constraint: joint_sync, gain: 20}
  - {i: "1", j: "3", constraint: joint_sync, gain: 20}
  - {i: "2", j: "4", constraint: joint_sync, gain: 20}
  - {i: "2", j: "5", constraint: joint_sync, gain: 20}

controller:
  type: tracking          # eqs. 28-35
  propagation: delayed    # eq. 46: each child uses its parent's message from one sample ago
  damping: 4              # B_i, N m s/rad
  lam: 20                 # lambda_L, 1/s (eq. 28)
  beta: 5                 # beta_i (eqs. 29, 33)
  epsilon: 10             # epsilon_i, 1/s (eq. 46)

reference:                # eq. 48 on both joints
  kind: sinusoid
  offset: pi/4            # rad
  amplitude: pi/3         # rad
  frequency: 0.5          # Hz: sin(pi t)
  phase: 0                # rad

simulation:
  duration: 10            # s
  control_period: 0.001   # s (1 ms)
  integration_step: 0.001 # s
  integrator: rk4
  saturate_torques: true
  state_limit: 1000       # rad, rad/s: beyond this the run stops as diverged

outputs:
  convergence_tolerance: 0.01   # rad, over the final second
  final_window: 1.0             # s
  figures: true
