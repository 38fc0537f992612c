# scenarios/ur5_pandas.yaml with an unknown payload: panda_a holds 1 kg that
# its controller's model (the URDF) does not have.
#
# The plant of panda_a is its URDF plus a rigid 1 kg body at panda_hand_tcp;
# its controller keeps computing H q_r'' + C q_r' + G from the nominal model,
# so the unmodelled gravity load (about 10 N at the hand) is fought only by
# the feedback terms (-B s - K J^T df). The formation then holds with a steady
# offset instead of converging. The paper's theorems assume the exact model;
# this is outside them (docs/imperfections.md).
#
# What to look for: the run completes but does not converge under the 1e-3
# tolerance. panda_a's edge keeps an offset of about 2 cm (against about 1e-5 m
# in ur5_pandas.yaml), panda_a's virtual force pulls the UR5 off its circle, and
# panda_b, which carries nothing, is pulled off through the leader.
# How to measure it: `formation-run ur5_pandas_payload` and
# `formation-run ur5_pandas`, side by side: each prints its errors over the
# final second.
name: ur5_pandas_payload
description: "ur5_pandas with an unknown 1 kg payload in panda_a's hand: the controller keeps the nominal model"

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
    # The plant carries 1 kg the controller does not know of: a 10 cm cube
    # (I = m a^2 / 6 about its centre) 5 cm beyond the fingertips' frame.
    model_error:
      payload: {frame: panda_hand_tcp, mass: 1.0, com: [0, 0, 0.05], inertia: [1.67e-3, 1.67e-3, 1.67e-3]}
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
