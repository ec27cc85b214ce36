# The paper's Section V example on four small differential-drive robots that never touch.
# Robots of radius 0.11 m (a small lab robot), controlled at hand points 0.05 m ahead of their
# centres, at most 0.22 m/s and 2.8 rad/s.  Every agent filters its own command so that no
# two hand points come closer than safety_distance 0.4 m (docs/safety.md): bodies of radius
# rho with hand offset l cannot touch while D >= 2 rho + 2 l = 0.32 m, and 0.08 m is kept for
# the unicycles' first-order Euler error, noise and delay.
# The robots' law is `aligned` (docs/safety.md, "Choosing the law and the escape for
# robots"): every agent fits the desired shape to what it measures, both mirror images, and
# drives its hand point to its own place in that fit; no shared north, no virtual coordinate.
# On every arrival table measured it arrived from every start and fastest against T_opt.
# An agent the barrier holds adds the excess speed turned sideways (deadlock_escape:
# tangent, the unicycles' best); after a declared deadlock every agent goes on with orbit,
# after a second with none (deadlock_then).  From this start: 12.9 s = 1.07 T_opt (the
# lifted law, the example before: 13.2 s = 1.09 T_opt; the virtual law 13.8 s = 1.14 T_opt).
# Edge order everywhere: (1,2) (1,3) (1,4) (2,3) (2,4) (3,4).
/**:
  ros__parameters:
    # --- formation (all nodes) ---
    desired_squared_distances: [16, 25, 10, 17, 18, 5]   # d_ij^2 [m^2] of the hand points
    control_law: aligned     # each agent's least-squares fit of the shape (docs/analysis.md)
    gain: 100.0              # [1/s] dt*gain = 1 (analyze: the robots' law)
    alpha: 1.0               # (the paper's laws only: the virtual coordinate)
    virtual_agent: 4
    dt: 0.01
    lockstep: true
    # --- robots (all nodes) ---
    kinematics: unicycle
    hand_offset: 0.05        # [m] controlled point ahead of the robot centre
    max_speed: 0.22          # [m/s] limit on |v|
    max_turn_rate: 2.8       # [rad/s] limit on |omega|
    # --- safety (all nodes) ---
    safety_distance: 0.4     # [m] no two hand points closer than this
    safety_gain: 40.0        # [1/s] the barrier's gamma; safety_gain * dt <= 1
    deadlock_escape: tangent # held by the barrier: the excess speed turned sideways
    deadlock_then: [orbit, none]   # after each declared deadlock, the next escape
    # --- simulator only ---
    initial_positions: [0.5, -1.2, 2.3, 3.1, -1.0, 2.0, 3.5, -0.5]   # robot centres [m; world]
    headings: [0.3, -1.2, 2.5, 0.9]   # initial robot headings [rad]; they turn
    max_steps: 40000
    convergence_tolerance: 0.001      # [m] on the hand points' distance errors
    rate_hz: 100.0
    command_timeout: 0.2
