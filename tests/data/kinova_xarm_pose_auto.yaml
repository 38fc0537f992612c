# A Kinova arm leads along a joint-space sinusoid; an xArm7 keeps its link_eef at the pose it starts
# in, in the Kinova's end frame (frame_pose, offset: initial), delayed propagation, no gain written:
# a heterogeneous team the derived gains were not tuned for.
name: kinova_xarm_pose_auto
description: "A Kinova leads; an xArm7 keeps the hand pose it starts in; no gain written"
robots:
  - name: kinova
    example-robot-data: kinova
    initial: {q: [-1.5708, 3.4, 1.5, 0, 3.0, 0]}
  - name: xarm
    example-robot-data: xarm7
    base: {xyz: [1.1, 0, 0], rpy: [0, 0, pi]}
    initial: {q: [0, 0.3, 0, 1.0, 0, 0.7, 0]}
leader: kinova
edges:
  - i: xarm
    j: kinova
    constraint: {kind: frame_pose, frame_i: link_eef, frame_j: j2s6s200_end_effector, offset: initial}
controller:
  type: tracking
  propagation: delayed
reference:
  kind: sinusoid
  offset: [-1.5708, 3.4, 1.5, 0, 3.0, 0]
  amplitude: [0.2, 0.1, 0.15, 0.2, 0.2, 0.2]
  frequency: 0.2
simulation:
  duration: 10
  control_period: 1.0e-3
  integrator: rk4
