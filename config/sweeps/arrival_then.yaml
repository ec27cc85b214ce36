# docs/safety.md's arrival sweep (config/sweeps/arrival.yaml: its shapes, starts, D, robots,
# fixed step and 20 T_opt), the robots' law's cells only (lifted, preconditioner: jacobi,
# deadlock_escape: pass), with deadlock_then: [orbit, none]: after a declared deadlock every
# agent goes on with orbit, after a second with none (docs/safety.md, "After a deadlock").
#   ./ros2run.sh k4_formation_sim sweep config/sweeps/arrival_then.yaml --out T.csv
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
  control_law: [lifted]
  safety_distance: [0.25 x d_min, 0.75 x d_min]
cases:
  - {kinematics: single_integrator, max_speed: 0.5, preconditioner: jacobi, gain: margin 1.5,
     deadlock_escape: pass, deadlock_then: [orbit, none]}
  - {kinematics: unicycle, max_speed: 0.22, max_turn_rate: 2.8, hand_offset: 0.05,
     preconditioner: jacobi, gain: margin 1.5, deadlock_escape: pass,
     deadlock_then: [orbit, none]}
