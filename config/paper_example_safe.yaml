# The paper's Section V example on four small differential-drive robots that never touch.
# Robots of radius 0.11 m (a small lab robot), controlled at hand points 0.05 m ahead of their
# centres, at most 0.22 m/s and 2.8 rad/s.  Every agent filters its own command so that no
# two hand points come closer than safety_distance 0.4 m (docs/safety.md): bodies of radius
# rho with hand offset l cannot touch while D >= 2 rho + 2 l = 0.32 m, and 0.08 m is kept for
# the unicycles' first-order Euler error, noise and delay.
# The robots' law is `lifted` (docs/safety.md, "Arrival: the robots' law"): the gradient law,
# the fastest to the formation under a speed limit, lifted to the paper's virtual law only if
# it stalls above 0.9 c*, and the gradient law again below that level; every agent applies
# its block Jacobi metric (preconditioner: jacobi), which keeps thin shapes as fast as this
# one; an agent the barrier holds goes round that neighbour on the side its command leans
# to (deadlock_escape: pass, which with the metric arrives faster than orbit).  From this
# start it never stalls and the barrier never holds: 13.2 s = 1.09 T_opt (12.8 s without the
# metric, whose gain here is 1.0), where the virtual law alone takes 13.8 s (1.14 T_opt).
# Edge order everywhere: (1,2) (1,3) (1,4) (2,3) (2,4) (3,4).
/**:
  ros__parameters:
    # --- formation (all nodes) ---
    desired_squared_distances: [16, 25, 10, 17, 18, 5]   # d_ij^2 [m^2] of the hand points
    alpha: 1.0
    control_law: lifted      # gradient first, virtual only on a stall (lift_window 2 s)
    gain: 4.6                # dt*gain*lambda_max = 1.5 with the metric (analyze: the robots' law)
    preconditioner: jacobi   # each agent's block Jacobi metric: kappa 1.9 (docs/safety.md)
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
    deadlock_escape: pass    # held by the barrier: around that neighbour, the side it leans to
    # --- simulator only ---
    initial_positions: [0.5, -1.2, 2.3, 3.1, -1.0, 2.0, 3.5, -0.5]   # robot centres [m; world]
    headings: [0.3, -1.2, 2.5, 0.9]   # initial robot headings [rad]; they turn
    max_steps: 40000
    convergence_tolerance: 0.001      # [m] on the hand points' distance errors
    rate_hz: 100.0
    command_timeout: 0.2
