"""Benchmark of the speed limit (not a test): time to the formation against the physical bound.

    .venv/bin/python bench/bench_speed_limit.py [--shapes 40] [--speeds 0.5 2.0]

For a limit v, no run can reach the formation before
``T_lb = max_ij | |p_i(0) - p_j(0)| - d_ij | / (2 v)`` (a distance changes at most 2v;
unicycles: ``core.analysis.time_lower_bound``, which counts the hand point's turn).  For
the paper example (its start) and for random shapes and starts (points in a 6 m square, no two
closer than 1 m, start points in a 12 m square), the centralised model (the run's own
explicit-Euler step, dt = min(0.01, 0.5 / lambda_max)) is run with the limit for both laws
(virtual: agent 4, alpha 1, as the paper) and both kinematics (unicycle: hand offset 0.1 m,
max_turn_rate v / 0.1 m, the turn limit that lets the hand point move sideways at v, random
headings), to the tolerance 1e-3 m.  Prints T / T_lb: median, 90th percentile
and maximum over the runs that converged within 200,000 steps, and how many did.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from k4_formation_agent.core.analysis import time_lower_bound
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.errors import ConfigError
from k4_formation_agent.core.rosyaml import load_yaml
from k4_formation_agent.core.linearization import linearize
from k4_formation_agent.core.model import simulate
from k4_formation_agent.core.world import controlled_points

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
MAX_STEPS = 200_000


def scenarios(n: int, rng: np.random.Generator):
    """(label, params) of the paper example and n random shapes and starts."""
    paper = load_yaml(os.path.join(ROOT, 'config', 'paper_example.yaml'))
    yield 'paper', paper
    k = 0
    while k < n:
        q = rng.uniform(-3, 3, (4, 2))
        d2 = [float(np.sum((q[i] - q[j]) ** 2)) for i, j in EDGES]
        if min(d2) < 1.0:
            continue
        start = rng.uniform(-6, 6, (4, 2))
        params = {**paper, 'desired_squared_distances': d2,
                  'initial_positions': [float(x) for x in start.ravel()],
                  'headings': [float(x) for x in rng.uniform(-np.pi, np.pi, 4)]}
        try:
            parse(params)
        except ConfigError:
            continue
        k += 1
        yield f'random {k}', params


def run(params: dict, law: str, kinematics: str,
        v: float) -> tuple[float | None, float, float]:
    """Return (T / T_lb or None if not converged, wall seconds, kappa of the law)."""
    extra = {'control_law': law, 'max_speed': v, 'kinematics': kinematics}
    if kinematics == 'unicycle':
        extra.update(hand_offset=0.1, max_turn_rate=v / 0.1)
    cfg = parse({**params, **extra, 'max_steps': MAX_STEPS})
    spec, sim = cfg.spec, cfg.sim
    lin = linearize(spec)
    dt = min(0.01, 0.5 / lin.lambda_max)
    t_lb = time_lower_bound(spec, controlled_points(sim.initial_positions, sim.headings,
                                                    spec.kinematics, spec.hand_offset))
    t0 = time.perf_counter()
    res = simulate(spec, sim.initial_positions, sim.initial_virtual_z, dt, MAX_STEPS, 1e-3,
                   headings=sim.headings)
    wall = time.perf_counter() - t0
    return (res.steps * dt / t_lb if res.converged and t_lb > 0 else None), wall, lin.kappa


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--shapes', type=int, default=40)
    parser.add_argument('--speeds', type=float, nargs='+', default=[0.5, 2.0])
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    cases = list(scenarios(args.shapes, np.random.default_rng(args.seed)))
    print(f'{len(cases) - 1} random shapes and starts + the paper example; tolerance 1e-3 m')
    print(f"{'kinematics':<18}{'v [m/s]':>8}{'law':>10}{'paper':>8}{'median':>8}{'p90':>8}"
          f"{'max':>8}{'converged':>11}{'wall':>8}")
    for kinematics in ('single_integrator', 'unicycle'):
        for v in args.speeds:
            for law in ('gradient', 'virtual'):
                ratios, wall, slow = [], 0.0, []
                paper_ratio = None
                for label, params in cases:
                    r, w, kappa = run(params, law, kinematics, v)
                    wall += w
                    if label == 'paper':
                        paper_ratio = r
                    elif r is not None:
                        ratios.append(r)
                    else:
                        slow.append(kappa)
                rs = np.array(ratios)
                cell = (lambda x: f'{x:>8.2f}' if x is not None else f"{'-':>8}")
                print(f'{kinematics:<18}{v:>8g}{law:>10}{cell(paper_ratio)}'
                      + (f'{np.median(rs):>8.2f}{np.percentile(rs, 90):>8.2f}{rs.max():>8.2f}'
                         if rs.size else f"{'-':>8}" * 3)
                      + f'{rs.size:>7}/{len(cases) - 1:<3}{wall:>7.1f}s', flush=True)
                if slow:   # the rate at the target, not the limit: see docs/benchmarks.md
                    print(f'{"":<18}  not converged: kappa of the law there '
                          + ', '.join(f'{k:.2g}' for k in sorted(slow)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
