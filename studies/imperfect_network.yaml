# The paper's Section VI over an imperfect network, as a study: the errors
# against the reference messages' delay and their loss (docs/imperfections.md).
#
# What it shows: with every message on time but delayed by d samples, the
# leader and formation errors grow linearly in d (Theorem 3's c * dt read with
# d * dt); losing 30 % of the messages (reference and neighbour states, the
# last one received kept) adds an error of the order of c * dt times the
# oldest message used. Outside the paper's proofs for d > 1 or any loss.
#
# How to measure it: `formation-study studies/imperfect_network.yaml` writes
# one row per run to results.parquet: the delay d, the loss, and the leader's
# and the worst formation error over the final second.
name: imperfect_network
scenario: ../scenarios/paper.yaml
vary:
  network.message_delay: [1, 2, 5, 10, 20]   # samples (1 is eq. 46)
  network.loss: [0.0, 0.3]
metrics:
  - leader_error.final_window_max
  - formation_errors.*.final_window_max
