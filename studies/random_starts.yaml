# Monte Carlo: the paper's five arms (scenarios/paper_instant.yaml, instant
# propagation, Theorem 2) from 240 random initial states.
#
# What it shows: how often the formation converges (every error below the
# scenario's convergence_tolerance, 0.01 rad, over t in [2, 2.5] s) when each
# follower starts anywhere within +-2.5 rad on each joint (the leader at rest
# at q = 0) and with a random joint velocity (normal, sigma 1 rad/s), and the
# distribution of the settling errors over that window (the histograms).
# (Run longer, every start converges to a formation error of exactly 0 in
# double precision: identical arms, instant propagation.)
#
# Draws: sample s uses numpy.random.default_rng([seed, s]); raising samples
# keeps the earlier samples, so a rerun into the same folder runs only the new ones.
#
# How to measure it: `formation-study studies/random_starts.yaml` prints the
# converged share; results.parquet has every run's errors and the histograms
# their distribution (examples/study.ipynb runs a smaller one).
name: random_starts
scenario: ../scenarios/paper_instant.yaml
seed: 2026
set:
  simulation.duration: 2.5     # s: the errors are read while the formation settles
  outputs.final_window: 0.5    # s: over t in [2, 2.5]
  outputs.figures: false
random:
  samples: 240
  keys:
    robots[1].initial.q: {uniform: [-2.5, 2.5]}
    robots[2].initial.q: {uniform: [-2.5, 2.5]}
    robots[3].initial.q: {uniform: [-2.5, 2.5]}
    robots[4].initial.q: {uniform: [-2.5, 2.5]}
    robots[1].initial.v: {normal: [[0, 0], [1.0, 1.0]]}
    robots[2].initial.v: {normal: [[0, 0], [1.0, 1.0]]}
    robots[3].initial.v: {normal: [[0, 0], [1.0, 1.0]]}
    robots[4].initial.v: {normal: [[0, 0], [1.0, 1.0]]}
metrics:
  - leader_error.final_window_max
  - formation_errors.*.final_window_max
  - formation_errors.*.final
figures:
  - {histogram: formation_errors.*.final_window_max}
  - {histogram: leader_error.final_window_max}
