# The paper's Section V example on four differential-drive robots (unicycles).
# The formation is that of the hand points, 0.1 m ahead of each robot's centre; each agent
# commands linear.x (v) and angular.z (omega) of its TwistStamped, as a Jazzy
# diff_drive_controller takes them, scaled by one factor to at most 0.5 m/s and 2 rad/s.
# Edge order everywhere: (1,2) (1,3) (1,4) (2,3) (2,4) (3,4).
/**:
  ros__parameters:
    # --- formation (all nodes) ---
    desired_squared_distances: [16, 25, 10, 17, 18, 5]   # d_ij^2 [m^2] of the hand points
    alpha: 1.0
    control_law: virtual
    gain: 1.0
    virtual_agent: 4
    dt: 0.01
    lockstep: true
    # --- robots (all nodes: the agents apply them, the simulator integrates them) ---
    kinematics: unicycle     # single_integrator (default) | unicycle
    hand_offset: 0.1         # [m] controlled point ahead of the robot centre, > 0
    max_speed: 0.5           # [m/s] limit on |v|; 0 = unlimited
    max_turn_rate: 2.0       # [rad/s] limit on |omega|; 0 = unlimited
    # --- simulator only ---
    initial_positions: [0.5, -1.2, 2.3, 3.1, -1.0, 2.0, 3.5, -0.5]   # robot centres [m; world]
    headings: [0.3, -1.2, 2.5, 0.9]   # initial robot headings [rad]; they turn
    max_steps: 20000
    convergence_tolerance: 0.001      # [m] on the hand points' distance errors
    rate_hz: 100.0
    command_timeout: 0.2
