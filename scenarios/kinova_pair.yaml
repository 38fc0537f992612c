# Two Kinova arms in joint synchronisation across the wrap of a continuous joint;
# NO gain written anywhere.
#
# What it demonstrates: continuous joints (Kinova's j2s6s200 joints 1, 4 and 6
# turn without limits; Pinocchio stores them as (cos θ, sin θ)). formation
# keeps one angle per joint in rad, integrates it on the joint's circle, and
# measures errors the short way round (pin.difference): the leader's joint 1
# sweeps π ± 0.6 rad, so its angle crosses ±π every cycle, while the follower
# starts at −π + 0.1 rad, 0.1 rad from the leader the short way (6.18 rad the
# long way) and catches up by 0.1 rad, not by a full turn. Results keep the
# lifted angles (docs/results.md). Every gain is derived from the Kinova's
# model at its initial state and the 1 ms period (docs/gains.md);
# `formation-run kinova_pair --check` prints them.
# How to measure it: `formation-run kinova_pair` prints the leader's and each edge's
# error over the final second against the tolerance; tests/test_shipped_teams.py
# checks that it converges with every gain derived.
name: kinova_pair
description: "two Kinova arms in joint synchronisation while the leader's continuous joint 1 sweeps across ±π"

robots:
  - name: leader
    example-robot-data: kinova
    base: {xyz: [0, 0, 0]}
    initial: {q: [pi, 3.0, 1.5, 0, 3.0, 0]}
  - name: follower
    example-robot-data: kinova
    base: {xyz: [0, 0.6, 0]}
    initial: {q: [-pi + 0.1, 3.0, 1.5, 0.2, 3.0, -0.2]}

leader: leader

edges:
  - {i: leader, j: follower, constraint: joint_sync}

controller:
  type: tracking
  propagation: delayed

reference:
  kind: sinusoid
  offset: [pi, 3.0, 1.5, 0, 3.0, 0]          # rad
  amplitude: [0.6, 0.2, 0.2, 0.5, 0.2, 0.5]  # rad: joint 1 crosses ±π
  frequency: 0.25                            # Hz

simulation:
  duration: 8
  control_period: 1.0e-3
  integrator: rk4
  saturate_torques: true

outputs:
  convergence_tolerance: 1.0e-3
