# The paper's Section V example (Park, Sun, Trinh, Anderson, Ahn).
# Every node reads this one file; all keys sit under /** so each node sees them.
# Edge order everywhere: (1,2) (1,3) (1,4) (2,3) (2,4) (3,4).
# A realization of the target: (0,0) (4,0) (3,4) (1,3).
/**:
  ros__parameters:
    # --- formation (all nodes) ---
    desired_squared_distances: [16, 25, 10, 17, 18, 5]   # d_ij^2 [m^2]
    alpha: 1.0               # virtual tetrahedron height [m], > 0
    control_law: virtual     # virtual (Park et al.) | gradient (Krick et al.)
    gain: 1.0                # [1/(m^2 s)], > 0
    virtual_agent: 4         # the agent carrying the virtual coordinate p_4z
    dt: 0.01                 # integration step [s]; dt*gain*lambda_max must stay < 2
    lockstep: true           # true: deterministic lockstep; false: fixed-rate real time
    # --- simulator only ---
    initial_positions: [0.5, -1.2, 2.3, 3.1, -1.0, 2.0, 3.5, -0.5]   # x1 y1 ... x4 y4 [m; world]
    headings: [0.3, -1.2, 2.5, 0.9]   # each agent's local x-axis in the world [rad]; hidden from agents
    max_steps: 20000
    convergence_tolerance: 0.001      # [m] on max |d_ij(p) - d_ij|; 0 disables the early stop
    rate_hz: 100.0                    # real-time mode: wall-clock step rate [Hz]
    command_timeout: 0.2              # real-time mode: older commands count as zero velocity [s, node clock]
