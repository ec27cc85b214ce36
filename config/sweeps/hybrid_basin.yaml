# docs/analysis.md's hybrid basin: the hybrid law from 200 starts per shape, its virtual phase
# as the paper (agent 4, alpha 1) or as analyze recommends; the paper's example and 30 random
# shapes of its size.
#   ./ros2run.sh k4_formation_sim sweep config/sweeps/hybrid_basin.yaml --out hybrid.csv
#   python3 bench/sweep_tables.py hybrid hybrid.csv
base: ../paper_example.yaml
shapes:
  - config
  - {random: 30, seed: 3}
samples: 200
seed: 0
box: 1.5
max_horizon: 4.0e+6          # the slowest virtual phases need more than the default 1e6
axes:
  control_law: [hybrid]
cases:
  - {}
  - {virtual_agent: recommended, alpha: recommended}
