# A UR5 leads along a joint-space sinusoid; a Panda (fingers locked) keeps its hand at the world
# offset it starts in from the UR5's tool0 (frame_offset, offset: initial), instant propagation,
# no gain written: a heterogeneous team the derived gains were not tuned for.
name: ur5_panda_position_auto
description: "A UR5 leads; a Panda keeps its hand's position from the UR5's tool; no gain written"
robots:
  - name: ur5
    example-robot-data: ur5
    initial: {q: [0, -1.2, 1.5, -1.9, -1.57, 0]}
  - name: panda
    example-robot-data: panda
    locked_joints: {panda_finger_joint1: 0.02, panda_finger_joint2: 0.02}
    base: {xyz: [0.9, 0.3, 0], rpy: [0, 0, pi]}
    initial: {q: [0, -0.3, 0, -2.2, 0, 1.9, 0.8]}
leader: ur5
edges:
  - {i: panda, j: ur5, constraint: {kind: frame_offset, frame_i: panda_hand_tcp, frame_j: tool0, offset: initial}}
controller:
  type: tracking
  propagation: instant
reference:
  kind: sinusoid
  offset: [0, -1.2, 1.5, -1.9, -1.57, 0]
  amplitude: [0.3, 0.15, 0.2, 0.2, 0.2, 0.3]
  frequency: 0.2
simulation:
  duration: 10
  control_period: 1.0e-3
  integrator: rk4
