# The paper's Section VI over an imperfect network: what a longer delay, lost
# packets and real encoders do to the formation of scenarios/paper.yaml.
#
# Same arms, tree, gains and reference as paper.yaml (delayed propagation,
# eq. 46), but each child uses its parent's reference message from 5 samples
# ago instead of 1, a fifth of all messages (reference messages and the
# neighbour states each robot receives) are lost -- the receiver keeps the
# last one it got -- and every joint sensor adds Gaussian noise (1e-4 rad,
# 1e-3 rad/s) before a 1e-4 rad quantiser. Theorem 3 covers only the
# one-sample delay with exact states; this run is outside every proof.
#
# What to look for: the run still converges under the 1e-2 rad tolerance, with
# errors about 5 times those of the ideal paper.yaml, close to what Theorem 3's
# c * dt predicts when read with the 5-sample delay as the period.
# How to measure it: `formation-run paper_lossy` prints the errors over the
# final second; examples/imperfect_world.ipynb sets them beside paper.yaml's
# and beside c * 5 dt (docs/imperfections.md).
name: paper_lossy
description: "Section VI over a lossy network: 5-sample message delay, 20 % loss, encoder noise and quantisation"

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

# The imperfect world (docs/imperfections.md): outside the paper's proofs.
network:
  message_delay: 5        # samples: each child uses its parent's message from 5 ms ago
  state_delay: 0          # samples: neighbour states are current
  loss: 0.2               # 20 % of the messages (reference and state) are lost; the last one received is kept
  seed: 1

sensing:
  q_noise: 1.0e-4         # rad, standard deviation on every measured joint angle
  v_noise: 1.0e-3         # rad/s
  q_resolution: 1.0e-4    # rad: an encoder of about 63 000 counts per turn
  seed: 2
