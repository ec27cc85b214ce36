# The paper's Section V example on four simulated differential-drive robots (MuJoCo).
# The robots are a small lab robot's size (a TurtleBot3 Burger's published figures: body
# radius 0.105 m, wheels of radius 0.033 m 0.16 m apart, 1 kg, wheel speed up to 6.9 rad/s);
# each agent commands linear.x and angular.z as it would a diff_drive_controller, the world
# turns them into wheel set-points for torque-limited velocity actuators (docs/physics.md).
# The formation is that of the hand points, 0.05 m ahead of each robot's centre.
/**:
  ros__parameters:
    # --- formation (all nodes) ---
    desired_squared_distances: [16, 25, 10, 17, 18, 5]   # d_ij^2 [m^2] of the hand points
    alpha: 1.0
    control_law: virtual
    gain: 1.0
    virtual_agent: 4
    dt: 0.01                 # the control period: 5 physics steps of 2 ms
    lockstep: true
    # --- robots (all nodes) ---
    kinematics: unicycle
    hand_offset: 0.05
    max_speed: 0.11          # [m/s] |v|: with the turn rate, within what the wheels can do
    max_turn_rate: 1.4       # [rad/s] |omega|: 0.11 + 1.4 x 0.08 <= 0.033 x 6.9 m/s
    # --- safety (all nodes): hand points 0.4 m apart keep bodies of 0.105 m apart ---
    safety_distance: 0.4
    # --- the world (simulator) ---
    world: mujoco
    robot_radius: 0.105      # [m]
    wheel_radius: 0.033      # [m]
    wheel_track: 0.160       # [m]
    robot_mass: 1.0          # [kg]
    max_wheel_speed: 6.9     # [rad/s]
    max_wheel_torque: 0.5    # [N m]
    wheel_gain: 0.2          # [N m s/rad] the velocity actuators' stiffness
    friction: 1.0            # wheels on the floor
    physics_timestep: 0.002  # [s]
    # --- simulator only ---
    initial_positions: [0.5, -1.2, 2.3, 3.1, -1.0, 2.0, 3.5, -0.5]   # robot centres [m; world]
    headings: [0.3, -1.2, 2.5, 0.9]
    max_steps: 40000
    convergence_tolerance: 0.001      # [m], the paper example's: the robots come to rest (docs/physics.md)
    rate_hz: 100.0
    command_timeout: 0.2
