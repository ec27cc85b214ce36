# docs/analysis.md's aligned law against the robots' law (lifted, jacobi, pass): robots with a
# top speed and the safety filter, as the robots step (fixed_step: dt x gain per step, no
# move cap), timed against T_opt; a sample not at the formation after 20 T_opt is unsettled.
# The paper's example and 20 random shapes of its size (analyze's virtual agent and alpha for
# the lifted law's virtual phase), starts in a square of half-side 2.5 x the size, D = 0.5 x
# each shape's shortest distance; single integrators at 1.0 m/s and unicycles at 0.3 m/s,
# 1.5 rad/s, hand 0.1 m; the aligned law at dt x gain = 1 (deadlock_escape: pass for single
# integrators, tangent for unicycles), the lifted law at margin 1.5 with pass.
#   ./ros2run.sh k4_formation_sim sweep config/sweeps/aligned.yaml --out aligned.csv
#   python3 bench/sweep_tables.py arrival aligned.csv      (the markdown table)
base: ../paper_example.yaml
kind: basin
fixed_step: true
t_opt_limit: 20
shapes:
  - config
  - {random: 20, seed: 12, virtual_agent: recommended, alpha: recommended}
samples: 40
chunk: 20
seed: 3
box: 2.5
axes:
  safety_distance: [0.5 x d_min]
cases:
  - {control_law: aligned, gain: margin 1, kinematics: single_integrator, max_speed: 1.0,
     deadlock_escape: pass}
  - {control_law: lifted, preconditioner: jacobi, deadlock_escape: pass, gain: margin 1.5,
     kinematics: single_integrator, max_speed: 1.0}
  - {control_law: aligned, gain: margin 1, kinematics: unicycle, max_speed: 0.3,
     max_turn_rate: 1.5, hand_offset: 0.1, deadlock_escape: tangent}
  - {control_law: lifted, preconditioner: jacobi, deadlock_escape: pass, gain: margin 1.5,
     kinematics: unicycle, max_speed: 0.3, max_turn_rate: 1.5, hand_offset: 0.1}
