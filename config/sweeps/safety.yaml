# docs/safety.md's basin table: every law without the filter and with it under each escape, at
# D = 0.25 and 0.75 x each shape's shortest distance; the paper's example and 21 random shapes
# of its size (recommended virtual agent and alpha), random 9 and 16 included.
#   ./ros2run.sh k4_formation_sim sweep config/sweeps/safety.yaml --out safety.csv
#   python3 bench/sweep_tables.py safety safety.csv      (the markdown table)
base: ../paper_example.yaml
shapes:
  - config
  - {random: 21, seed: 12, virtual_agent: recommended, alpha: recommended}
samples: 200
seed: 0
box: 1.5
max_horizon: 4.0e+6          # random 9's slowest mode needs 1.4e6 steps per sample
axes:
  control_law: [virtual, gradient, hybrid]
cases:
  - {safety_distance: 0}
  - {safety_distance: 0.25 x d_min, deadlock_escape: none}
  - {safety_distance: 0.25 x d_min, deadlock_escape: tangent}
  - {safety_distance: 0.25 x d_min, deadlock_escape: slide}
  - {safety_distance: 0.25 x d_min, deadlock_escape: orbit}
  - {safety_distance: 0.75 x d_min, deadlock_escape: none}
  - {safety_distance: 0.75 x d_min, deadlock_escape: tangent}
  - {safety_distance: 0.75 x d_min, deadlock_escape: slide}
  - {safety_distance: 0.75 x d_min, deadlock_escape: orbit}
