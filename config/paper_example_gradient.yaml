# The paper's example under the classical gradient law (Krick et al.), for comparison.
/**:
  ros__parameters:
    desired_squared_distances: [16, 25, 10, 17, 18, 5]
    alpha: 1.0
    control_law: gradient
    gain: 1.0
    dt: 0.01
    initial_positions: [0.5, -1.2, 2.3, 3.1, -1.0, 2.0, 3.5, -0.5]
    headings: [0.3, -1.2, 2.5, 0.9]
    max_steps: 20000
    convergence_tolerance: 0.001
