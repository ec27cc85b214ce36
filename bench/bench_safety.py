"""
The safety filter's cost and the basin study's throughput with it (the basin table itself is
a sweep: ``config/sweeps/safety.yaml``, rendered by ``bench/sweep_tables.py safety``).

    python3 bench/bench_safety.py [--throughput 10000]

Prints the cost of one filter call (the agents' plain-Python path) and, for the paper's
example (virtual law, D = 0.75 d_min, safety_gain 40 /s), the basin study's throughput
without the filter and with it under each ``deadlock_escape``, each in one run.  The shapes
and cases (``shapes``, ``law_spec``, ``run_case``) are also what ``bench_escapes.py`` and
``bench_unsettled.py`` use.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import time

from k4_formation_agent.core.analysis import recommend
from k4_formation_agent.core.basin import classify, CONVERGED, DEADLOCK, UNSETTLED
from k4_formation_agent.core.checks import parse_spec, with_hybrid
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.safety import ESCAPES, filter_command
from k4_formation_sim.basin_study import safe_starts
import numpy as np
from paper_size import PAPER_D2, random_specs

GAMMA = 40.0
FRACTIONS = (0.25, 0.75)


def shapes(n: int, rng: np.random.Generator):
    """Yield the paper's example, then n random shapes with the recommended setting."""
    yield 'paper', parse_spec({'desired_squared_distances': PAPER_D2, 'alpha': 1.0})
    for k, spec in enumerate(random_specs(n, rng)):
        rec = recommend(spec)
        yield f'random {k + 1}', replace(spec, virtual_agent=rec.virtual_agent, alpha=rec.alpha)


def law_spec(spec, law: str):
    if law == 'hybrid':
        return with_hybrid(spec.with_law(ControlLaw.VIRTUAL))
    return spec.with_law(ControlLaw(law))


def run_case(spec, d: float, escape: str | None, samples: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    case = spec if escape is None else replace(spec, safety_distance=d, safety_gain=GAMMA,
                                               deadlock_escape=escape)
    p0 = safe_starts(rng, samples, 1.5 * spec.scale, d)
    z0 = np.full(samples, spec.alpha)
    t0 = time.perf_counter()
    res = classify(case, p0, z0, 1e-4 * spec.shortest_distance)
    wall = time.perf_counter() - t0
    return {'converged': res.fraction(CONVERGED), 'deadlock': res.fraction(DEADLOCK),
            'unsettled': res.fraction(UNSETTLED),
            'min_separation_over_d': float(np.min(res.min_separation)) / d,
            'sample_steps': res.sample_steps, 'wall': wall}


def filter_cost() -> float:
    """Return the mean cost [s] of one plain-Python filter call on random instances."""
    rng = np.random.default_rng(0)
    rel = rng.normal(size=(4000, 3, 2)) * 2.0
    u = rng.normal(size=(4000, 2))
    t0 = time.perf_counter()
    for n in range(4000):
        filter_command(u[n], rel[n], 0.6, GAMMA)
    return (time.perf_counter() - t0) / 4000


def throughput(samples: int) -> None:
    """Print the basin study's throughput on the paper's example, each setting, one run."""
    spec = parse_spec({'desired_squared_distances': PAPER_D2, 'alpha': 1.0})
    d = 0.75 * spec.shortest_distance
    print(f'basin study, paper example, virtual law, D 0.75 d_min, {samples} samples:')
    for esc in (None, *ESCAPES):
        r = run_case(spec, d, esc, samples, seed=1)
        name = 'no filter' if esc is None else f'filter, escape {esc}'
        print(f"  {name:<22} {r['sample_steps'] / r['wall']:.3g} sample-steps/s "
              f"({r['sample_steps']:.3g} in {r['wall']:.1f} s; converged {r['converged']:.2%}, "
              f"deadlock {r['deadlock']:.2%}, unsettled {r['unsettled']:.2%})", flush=True)


def main() -> int:
    """Print the filter's cost and the throughput."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--throughput', type=int, default=10000, metavar='N',
                        help="samples of the throughput study (basin_study's default 10000)")
    args = parser.parse_args()
    print(f"one filter call (plain Python, the agents' path): {filter_cost() * 1e6:.1f} us")
    throughput(args.throughput)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
