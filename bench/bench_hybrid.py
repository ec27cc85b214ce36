"""Benchmark of the hybrid law (not a test): steps against the gradient law, and its basin.

    .venv/bin/python bench/bench_hybrid.py [--shapes 40] [--starts 5] [--samples 1000]

For the paper example and random shapes (four points uniform in a square, rescaled to the
paper's size, refused as by ``check_config``): the centralised model (the lockstep run's
twin) from random starts (uniform in a square of half-side 1.5 x the size) to the tolerance
1e-3 m with the gradient law, the virtual law (agent 4, alpha 1 m, as the paper), the
hybrid law (the same virtual law until v < 0.9 c*) and the hybrid law whose virtual phase has
``analyze``'s recommended agent and alpha, at ``dt = 0.5 / lambda_max`` (the largest of the
laws').  Prints the median and 90th percentile of hybrid / gradient
steps over the runs where both converged within 200,000 steps, the same against the virtual
law, the share of starts where the gradient law failed; then a basin study per shape
(``classify``, ``--samples`` starts) of all three laws; and the c* search time (what a node
pays at start-up).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import sys
import time

from k4_formation_agent.core.analysis import recommend
from k4_formation_agent.core.basin import classify, CONVERGED, INCORRECT
from k4_formation_agent.core.checks import parse_spec, with_hybrid
from k4_formation_agent.core.critical import _search, find_critical_points
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.linearization import linearize
from k4_formation_agent.core.model import simulate
import numpy as np
from paper_size import PAPER_D2, random_specs

MAX_STEPS = 200_000
TOL = 1e-3


def shapes(n: int, rng: np.random.Generator):
    """Yield ('paper', spec) and n random ('random', spec) of the paper's size."""
    yield 'paper', parse_spec({'desired_squared_distances': PAPER_D2, 'alpha': 1.0})
    for spec in random_specs(n, rng):
        yield 'random', spec


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--shapes', type=int, default=40)
    parser.add_argument('--starts', type=int, default=5)
    parser.add_argument('--samples', type=int, default=1000)
    parser.add_argument('--seed', type=int, default=3)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    settings = ('hybrid', 'hybrid_recommended')
    ratios = {(label, h): [] for label in ('paper', 'random') for h in settings}
    hybrid_failed = dict.fromkeys(ratios, 0)
    gradient_failed = {'paper': 0, 'random': 0}
    runs = {'paper': 0, 'random': 0}
    laws = ('gradient', 'virtual', 'hybrid', 'hybrid_recommended')
    basin = {law: [] for law in laws}
    incorrect = dict.fromkeys(laws, 0.0)
    search_times = []
    t0 = time.monotonic()
    for label, spec in shapes(args.shapes, rng):
        _search.cache_clear()
        ts = time.monotonic()
        find_critical_points(spec.d2)
        search_times.append(time.monotonic() - ts)
        hybrid = with_hybrid(spec)
        rec = recommend(spec)
        tuned = replace(hybrid, virtual_agent=rec.virtual_agent, alpha=rec.alpha)
        gradient = spec.with_law(ControlLaw.GRADIENT)
        specs = {'gradient': gradient, 'virtual': spec, 'hybrid': hybrid,
                 'hybrid_recommended': tuned}
        dt = 0.5 / max(linearize(s).lambda_max for s in specs.values())
        for _ in range(args.starts):
            p0 = rng.uniform(-1.5, 1.5, (4, 2)) * spec.scale
            res = {name: simulate(s, p0, s.alpha if name != 'gradient' else 1.0, dt,
                                  MAX_STEPS, TOL) for name, s in specs.items()}
            runs[label] += 1
            if not res['gradient'].converged:
                gradient_failed[label] += 1
            for h in settings:
                if not res[h].converged:
                    hybrid_failed[(label, h)] += 1
                if res[h].converged and res['gradient'].converged:
                    ratios[(label, h)].append(
                        (res[h].steps / res['gradient'].steps,
                         res[h].steps / res['virtual'].steps
                         if res['virtual'].converged else np.nan))
        p0 = rng.uniform(-1.5, 1.5, (args.samples, 4, 2)) * spec.scale
        for name, s in specs.items():
            try:
                out = classify(s, p0, np.full(args.samples, s.alpha), TOL,
                               max_horizon_steps=2e5)
                basin[name].append(out.fraction(CONVERGED))
                incorrect[name] = max(incorrect[name], out.fraction(INCORRECT))
            except ValueError:
                basin[name].append(np.nan)           # horizon beyond the budget
    wall = time.monotonic() - t0
    print(f'{args.shapes} random shapes + the paper example, {args.starts} starts each, '
          f'tolerance {TOL:g} m, dt = 0.5 / lambda_max, {wall:.0f} s')
    for (label, h), rs in ratios.items():
        r = np.array(rs) if rs else np.full((1, 2), np.nan)
        print(f'{label:>7} {h:>18}: / gradient steps: median {np.nanmedian(r[:, 0]):.3f}, '
              f'90 % {np.nanquantile(r[:, 0], 0.9):.3f}, max {np.nanmax(r[:, 0]):.3f} '
              f'({len(rs)} runs); / virtual: median {np.nanmedian(r[:, 1]):.3f}; not '
              f'converged in budget {hybrid_failed[(label, h)]} of {runs[label]}, the '
              f'gradient law {gradient_failed[label]}')
    for name, fr in basin.items():
        f = np.array(fr, dtype=float)
        print(f'basin ({args.samples} starts per shape), {name:>18}: 100 % on '
              f'{int(np.sum(f == 1.0))} of {np.sum(np.isfinite(f))} shapes, worst '
              f'{np.nanmin(f):.2%}, most incorrect {incorrect[name]:.2%} (refused for the '
              f'budget: {int(np.sum(~np.isfinite(f)))})')
    st = np.array(search_times)
    print(f'c* search (536 starts): median {np.median(st) * 1e3:.0f} ms, max '
          f'{st.max() * 1e3:.0f} ms per shape')
    return 0


if __name__ == '__main__':
    sys.exit(main())
