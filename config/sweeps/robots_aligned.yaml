# docs/safety.md's realistic-robot table (config/sweeps/robots.yaml: the robots' example's
# unicycles, D = 0.4 m, lab starts, whole runs of the centralised model, 20 T_opt) for the
# aligned law at dt x gain = 1 with deadlock_escape: tangent (the unicycles' escape:
# docs/results/aligned.md); the other laws' rows are that sweep's.
#   ./ros2run.sh k4_formation_sim sweep config/sweeps/robots_aligned.yaml --out T.csv
#   python3 bench/sweep_tables.py robots T.csv
base: ../paper_example_safe.yaml
kind: runs
shapes:
  - config
  - {random: 8, seed: 5, virtual_agent: recommended, alpha: recommended}
samples: 8
chunk: 4
seed: 3
box: 0.75
t_opt_limit: 20
axes:
  control_law: [aligned]
cases:
  - {preconditioner: none, gain: margin 1, deadlock_escape: tangent}
