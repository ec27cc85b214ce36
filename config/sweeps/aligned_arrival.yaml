# The aligned law (docs/analysis.md) on docs/safety.md's arrival sweep (config/sweeps/
# arrival.yaml: its shapes, starts, D, robots, fixed step and 20 T_opt), at dt x gain = 1,
# with deadlock_escape: pass for single integrators and tangent for unicycles (the escapes
# whose tails at D = 0.75 were shortest: docs/results/arrival.md);
# the other laws' rows are that sweep's.
#   ./ros2run.sh k4_formation_sim sweep config/sweeps/aligned_arrival.yaml --out T.csv
#   python3 bench/sweep_tables.py arrival T.csv
base: ../paper_example.yaml
kind: basin
fixed_step: true
t_opt_limit: 20
shapes:
  - config
  - {random: 20, seed: 12, virtual_agent: recommended, alpha: recommended}
samples: 40
chunk: 20
seed: 2
axes:
  control_law: [aligned]
  safety_distance: [0.25 x d_min, 0.75 x d_min]
cases:
  - {kinematics: single_integrator, max_speed: 0.5, gain: margin 1, deadlock_escape: pass}
  - {kinematics: unicycle, max_speed: 0.22, max_turn_rate: 2.8, hand_offset: 0.05,
     gain: margin 1, deadlock_escape: tangent}
