# docs/safety.md's realistic-robot table: TurtleBot-like unicycles (0.22 m/s,
# 2.8 rad/s, hand 0.05 m: the robots' example, config/paper_example_safe.yaml) with the
# safety filter at D = 0.4 m, in whole runs of the centralised model (the robot centres
# integrated, the commands limited, the filter and its escape in the loop), from lab starts:
# every robot uniform in a square of half-side 0.75 x the shape's size (6 m for the paper's
# shape), no two hand points closer than D.  A run not at the formation after 20 T_opt is
# unsettled.  The old laws against the lifted one, with equal gains, with analyze's
# per-agent gains and with each agent's block Jacobi metric (preconditioner: jacobi, the
# example's own setting), all at dt x gain x lambda_max = 1.5 (the robots' margin); the
# escape orbit, and with the metric also pass (the example's own escape).
#   ./ros2run.sh k4_formation_sim sweep config/sweeps/robots.yaml --out robots.csv
#   python3 bench/sweep_tables.py robots robots.csv      (the markdown table)
#   python3 bench/bench_robots_lockstep.py               (a handful of them in lockstep)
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
  control_law: [virtual, hybrid, gradient, lifted]
cases:
  - {preconditioner: none, gain: margin 1.5, deadlock_escape: orbit}
  - {preconditioner: none, agent_gains: recommended, gain: margin 1.5, deadlock_escape: orbit}
  - {preconditioner: jacobi, gain: margin 1.5, deadlock_escape: orbit}
  - {preconditioner: jacobi, gain: margin 1.5, deadlock_escape: pass}
