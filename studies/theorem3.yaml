# Theorem 3 as a study: the paper's Section VI scenario (scenarios/paper.yaml)
# over control periods from 0.25 ms to 4 ms, for both reference propagations.
#
# What it shows: with DELAYED propagation (eq. 46) the steady errors are
# bounded by c * dt (Theorem 3), so log(error) against log(dt) is a line of
# slope ~1; the figure draws both errors against dt, log-log, with the fitted
# slopes (study.json: "fits"). With INSTANT propagation (eqs. 28-35) the arms,
# which start in formation, stay in it exactly (formation error 0, nothing to
# fit), and the leader's tracking error is the sampled-data error of eq. 28.
#
# The integration step follows the control period (null = one RK4 step per
# sample); the errors are taken over the final 4 s of 8 (two periods of eq. 48).
#
# How to measure it: `formation-study studies/theorem3.yaml` prints the fitted
# slopes (also in study.json, "fits", and the figures' legends);
# examples/study.ipynb runs it and plots the table.
name: theorem3
scenario: ../scenarios/paper.yaml
seed: 0
set:
  simulation.duration: 8
  simulation.integration_step: null
  outputs.final_window: 4
  outputs.figures: false
vary:
  simulation.control_period: {logspace: [-3.60206, -2.39794, 9]}   # 0.25 ms ... 4 ms
  controller.propagation: [delayed, instant]
metrics:
  - leader_error.final_window_max
  - formation_errors.*.final_window_max
figures:
  - {x: simulation.control_period, y: formation_errors.*.final_window_max, by: controller.propagation, loglog: true, fit: true}
  - {x: simulation.control_period, y: leader_error.final_window_max, by: controller.propagation, loglog: true, fit: true}
