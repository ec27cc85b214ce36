# docs/physics.md's contacts table: the MuJoCo example's robots (TurtleBot3-like, 0.11 m/s)
# from 100 random starts (robot centres uniform in a 6 m square, the bodies apart, random
# headings, hand points at least D apart), the agents emulated on the physics, without the
# safety filter and with the example's D = 0.4 m.  Whole runs, one per sample.
#   ./ros2run.sh k4_formation_sim sweep config/sweeps/physics_contacts.yaml --out physics.csv
#   python3 bench/sweep_tables.py physics physics.csv      (the markdown table)
base: ../paper_example_mujoco.yaml
kind: runs
shapes:
  - config
samples: 100
chunk: 10
seed: 4
box: 0.77
cases:
  - {safety_distance: 0.0}
  - {safety_distance: 0.4}
