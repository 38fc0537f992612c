# The Panda -> xArm7 team of scenarios/panda_xarm7_pose.yaml as a new user writes it: a full-pose
# edge whose offset is the pose the arms start in (offset: initial), instant propagation, and no
# gain written. With a constant damping derived at t = 0 the xArm7's damping loop, λ_max(H⁻¹B) Δt,
# climbs from 0.314 to 0.54 near t = 3 s as its inertia changes; with the derived B(q) = ω_B H(q)
# it is 0.314 at every sample (docs/gains.md, section 5). tests/test_gains_along_motion.py checks
# that the team converges on both engines.
name: panda_xarm7_instant_auto
description: "A Panda leads; an xArm7 keeps the hand pose it starts in; no gain written"
robots:
  - name: panda
    example-robot-data: panda
    locked_joints: {panda_finger_joint1: 0.02, panda_finger_joint2: 0.02}
    base: {xyz: [0, 0, 0]}
    initial: {q: [0, -0.3, 0, -2.2, 0, 1.9, 0.8]}
  - name: xarm
    example-robot-data: xarm7
    base: {xyz: [0.9, 0, 0], rpy: [0, 0, pi]}
    initial: {q: [0, 0.4, 0, 1.2, 0, 0.8, 0]}
leader: panda
edges:
  - i: xarm
    j: panda
    constraint: {kind: frame_pose, frame_i: link_eef, frame_j: panda_hand_tcp, offset: initial}
controller:
  type: tracking
  propagation: instant
reference:
  kind: sinusoid
  offset: [0, -0.3, 0, -2.2, 0, 1.9, 0.8]
  amplitude: [0.2, 0.1, 0.2, 0.1, 0.2, 0.1, 0.2]
  frequency: 0.25
simulation:
  duration: 10
  control_period: 1.0e-3
  integrator: rk4
