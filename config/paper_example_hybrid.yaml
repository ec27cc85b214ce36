# The paper's example under the hybrid law: the virtual law (agent 4, alpha 1, as the paper)
# until the gradient potential v(p) falls below switch_margin x c*, the gradient law after.
# c* (81.58 m^4 here) is searched at start-up unless critical_value gives it (`analyze`
# prints it with the critical points behind it).
/**:
  ros__parameters:
    desired_squared_distances: [16, 25, 10, 17, 18, 5]
    alpha: 1.0
    control_law: hybrid
    switch_margin: 0.9
    virtual_agent: 4
    gain: 1.0
    dt: 0.008               # below the certified bound 0.00832 s (analyze: "certified dt")
    initial_positions: [0.5, -1.2, 2.3, 3.1, -1.0, 2.0, 3.5, -0.5]
    headings: [0.3, -1.2, 2.5, 0.9]
    max_steps: 20000
    convergence_tolerance: 0.001
