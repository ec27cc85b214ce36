# docs/safety.md's arrival table: robots with a top speed and the safety filter, the
# old laws against the lifted law, as the robots step (fixed_step: dt x gain per step, no move
# cap) and timed against T_opt; a sample not at the formation after 20 T_opt is unsettled.
# The paper's example and 20 random shapes of its size (analyze's virtual agent and alpha), at
# D = 0.25 and 0.75 x each shape's shortest distance, single integrators at 0.5 m/s and
# TurtleBot-like unicycles (0.22 m/s, 2.8 rad/s, hand 0.05 m); the gain at dt x gain x
# lambda_max = 1; analyze's per-agent gains at margin 1.5; and the robots' default since
# preconditioner: jacobi (each agent's block Jacobi metric, equal gains, margin 1.5), with the
# default escape (orbit) and with deadlock_escape: pass (the robots' example since).
#   ./ros2run.sh k4_formation_sim sweep config/sweeps/arrival.yaml --out arrival.csv
#   python3 bench/sweep_tables.py arrival arrival.csv      (the markdown table)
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
  control_law: [virtual, hybrid, gradient, lifted]
  safety_distance: [0.25 x d_min, 0.75 x d_min]
cases:
  - {kinematics: single_integrator, max_speed: 0.5, gain: margin 1}
  - {kinematics: single_integrator, max_speed: 0.5, agent_gains: recommended, gain: margin 1.5}
  - {kinematics: unicycle, max_speed: 0.22, max_turn_rate: 2.8, hand_offset: 0.05,
     gain: margin 1}
  - {kinematics: unicycle, max_speed: 0.22, max_turn_rate: 2.8, hand_offset: 0.05,
     agent_gains: recommended, gain: margin 1.5}
  - {kinematics: single_integrator, max_speed: 0.5, preconditioner: jacobi, gain: margin 1.5}
  - {kinematics: unicycle, max_speed: 0.22, max_turn_rate: 2.8, hand_offset: 0.05,
     preconditioner: jacobi, gain: margin 1.5}
  - {kinematics: single_integrator, max_speed: 0.5, preconditioner: jacobi, gain: margin 1.5,
     deadlock_escape: pass}
  - {kinematics: unicycle, max_speed: 0.22, max_turn_rate: 2.8, hand_offset: 0.05,
     preconditioner: jacobi, gain: margin 1.5, deadlock_escape: pass}
