"""Benchmark of the basin study (not a test): prints ratios measured in one run.

    .venv/bin/python bench/bench_basin.py        (after ./run_tests.sh or ./run_formation.sh)

1. Vectorised integration throughput [sample-steps/s] on one core (numpy element-wise work
   is single-threaded) for 1e5 samples.  Target >= 1e7.
2. The same work as a per-sample Python loop over the core's euler_step.  Target ratio >= 100.
3. basin_study's classification of 1e5 samples for both laws on the paper example, wall time.
   Target < 60 s.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np
from k4_formation_agent.core.basin import CONVERGED, classify
from k4_formation_agent.core.batch import integrate_batch
from k4_formation_agent.core.checks import load
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.linearization import linearize
from k4_formation_agent.core.model import euler_step

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main() -> int:
    cfg = load(os.path.join(ROOT, 'config', 'paper_example.yaml'))
    spec = cfg.spec
    h = 0.5 / linearize(spec).lambda_max
    rng = np.random.default_rng(0)
    n, steps = 100_000, 100
    half = 1.5 * spec.scale
    p0 = rng.uniform(-half, half, (n, 4, 2))
    z0 = np.full(n, spec.alpha)

    # the first call loads the compiled kernel from its cache (0.3-0.4 s here, as much as the
    # run itself, and as noisy): timed apart, the throughput is the second call's
    t0 = time.perf_counter()
    integrate_batch(spec, p0, z0, h, steps, 0.02 * spec.scale)
    first = n * steps / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    integrate_batch(spec, p0, z0, h, steps, 0.02 * spec.scale)
    vec = n * steps / (time.perf_counter() - t0)
    print(f'vectorised: {vec:.3g} sample-steps/s ({n} samples x {steps} steps)  (target >= 1e7; '
          f'the first call, the kernel loaded: {first:.3g})')

    m, loop_steps = 200, 100
    # (near the target, so the uncapped Euler step of the loop stays finite)
    from k4_formation_agent.core.linearization import target_state
    near = target_state(spec)[0] + rng.normal(0, 0.05 * spec.scale, (m, 4, 2))
    t0 = time.perf_counter()
    for b in range(m):
        p, z = near[b], z0[b]
        for _ in range(loop_steps):
            p, z = euler_step(spec, p, z, h)
    loop = m * loop_steps / (time.perf_counter() - t0)
    print(f'per-sample Python loop: {loop:.3g} sample-steps/s')
    print(f'ratio vectorised / loop: {vec / loop:.0f}  (target >= 100)')

    t0 = time.perf_counter()
    fractions = {}
    for law in (ControlLaw.VIRTUAL, ControlLaw.GRADIENT):
        res = classify(spec.with_law(law), p0, z0, cfg.sim.convergence_tolerance)
        fractions[law.value] = res.fraction(CONVERGED)
    wall = time.perf_counter() - t0
    print(f'basin study, {n} samples, both laws: {wall:.1f} s  (target < 60 s); '
          f'converged: ' + ', '.join(f'{k} {v:.2%}' for k, v in fractions.items()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
