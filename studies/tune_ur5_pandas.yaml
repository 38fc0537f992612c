# Gain tuning for the UR5 + two Pandas team of scenarios/ur5_pandas.yaml
# (task space: the Pandas hold a triangle of end-effector positions while
# the UR5 draws a circle), with Optuna's TPE sampler on the local cluster.
#
# What it shows: the largest formation error over the final second, searched
# over the shared edge gain K (both edges one K: Theorem 2 needs K_ij = k I),
# lambda, beta, epsilon and the posture gain, among the runs that converge
# (leader error too below 1e-3 over the final second): a diverged run, or one
# that trades the leader's tracking for the formation, is infeasible.
# Trial 0 is the hand-set gains of ur5_pandas.yaml, for comparison. The best
# trial is written as best.yaml, ready for formation-run.
#
# Shortened: 4 simulated seconds instead of 12 (the circle's first second
# and a bit), since each run also resolves the task-space reference at build
# time; the tuned gains are for this horizon.
#
# How to measure it: `formation-study studies/tune_ur5_pandas.yaml` writes
# every trial to results.parquet (trial 0, the hand-set gains, beside the
# others) and the best one as best.yaml; `formation-run best.yaml` runs it.
name: tune_ur5_pandas
scenario: ../scenarios/ur5_pandas.yaml
seed: 13
set:
  simulation.duration: 4
  outputs.figures: false
tune:
  trials: 40
  sampler: tpe
  minimize: formation_errors.*.final_window_max
  require: converged      # the leader's tracking error too stays below the tolerance (1e-3)
  params:
    edges[0].gain: {low: 50, high: 1000, log: true}
    edges[1].gain: {same_as: "edges[0].gain"}
    controller.lam: {low: 1, high: 20, log: true}
    controller.beta: {low: 0.2, high: 5, log: true}
    controller.epsilon: {low: 1, high: 20, log: true}
    controller.posture_gain: {low: 0.5, high: 8, log: true}
metrics:
  - leader_error.final_window_max
  - formation_errors.*.final_window_max
