# The paper's Section VI over an imperfect network, as a study: the errors
# against the reference messages' delay and their loss (docs/imperfections.md).
#
# What it shows: with every message on time but delayed by d samples, the
# leader and formation errors grow linearly in d (Theorem 3's c * dt read with
# d * dt); losing 30 % of the messages (reference and neighbour states, the
# last one received kept) adds an error of the order of c * dt times the
# oldest message used. Outside the paper's proofs for d > 1 or any loss.
#
# Measured (formation-study studies/imperfect_network.yaml, 10 runs, 2 workers,
# 2026-12-17), leader error over the final second, rad:
#   loss 0:   d = 1: 4.06e-4, 2: 7.29e-4, 5: 1.77e-3, 10: 3.53e-3, 20: 7.10e-3
#   loss 0.3: d = 1: 1.99e-3, 2: 2.17e-3, 5: 2.95e-3, 10: 4.25e-3, 20: 7.63e-3
#   converged (every error < 1e-2): 8 of 10 (not d = 20, formation 1.2e-2)
name: imperfect_network
scenario: ../scenarios/paper.yaml
vary:
  network.message_delay: [1, 2, 5, 10, 20]   # samples (1 is eq. 46)
  network.loss: [0.0, 0.3]
metrics:
  - leader_error.final_window_max
  - formation_errors.*.final_window_max
