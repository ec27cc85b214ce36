"""Benchmark of the linear prediction (not a test): predicted against simulated steps.

    .venv/bin/python bench/bench_prediction.py [--shapes 100] [--seed 7] [--json OUT]

``analyze`` predicts the steps to the tolerance from the linearisation at the target,
``ln(e0 / tol) / -ln(rho)``.  This measures how far that is from the centralised model (the
lockstep run's exact twin) on random shapes and starts: shapes are four points uniform in a
square, rescaled to the paper's size (rms distance 3.89 m), refused as by ``check_config``;
starts are uniform in a square of half-side 1.5 x that size; tolerance 1e-3 m; the step is
``dt = 0.5 / lambda_max`` of each law (the same margin for every setting).  Three settings per
shape: the gradient law, the virtual law with the paper's settings (agent 4, alpha 1 m) and
with ``analyze``'s recommended agent and alpha.  Prints, per setting, the quantiles of
simulated / predicted steps over the runs whose prediction is under the 200,000-step budget,
and how many of those converged within the budget; runs that diverge (the transient far from
the target is stiffer than the target) are counted apart.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import json
import sys
import time

import numpy as np
from k4_formation_agent.core.analysis import predicted_steps, recommend
from k4_formation_agent.core.geometry import distance_errors
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.linearization import linearize
from k4_formation_agent.core.model import simulate
from paper_size import random_specs

MAX_STEPS = 200_000
TOL = 1e-3
MARGIN = 0.5


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--shapes', type=int, default=100)
    parser.add_argument('--seed', type=int, default=7)
    parser.add_argument('--json')
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    rows: dict[str, list[dict]] = {'gradient': [], 'paper': [], 'recommended': []}
    t0 = time.monotonic()
    for spec in random_specs(args.shapes, rng):
        p0 = rng.uniform(-1.5, 1.5, (4, 2)) * spec.scale
        e0 = float(np.max(np.abs(distance_errors(p0, spec.d2))))
        rec = recommend(spec)
        for name, s in (('gradient', spec.with_law(ControlLaw.GRADIENT)),
                        ('paper', replace(spec, virtual_agent=3, alpha=1.0)),
                        ('recommended', replace(spec, virtual_agent=rec.virtual_agent,
                                                alpha=rec.alpha))):
            lin = linearize(s)
            dt = MARGIN / lin.lambda_max
            pred = predicted_steps(lin, dt, e0, TOL)
            row = {'predicted': pred, 'kappa': lin.kappa}
            if pred <= MAX_STEPS:
                res = simulate(s, p0, s.alpha, dt, MAX_STEPS, TOL)
                row.update(simulated=res.steps, converged=res.converged, diverged=res.diverged)
            rows[name].append(row)
    wall = time.monotonic() - t0
    print(f'{args.shapes} shapes, one random start each, tolerance {TOL:g} m, '
          f'dt = {MARGIN:g} / lambda_max, budget {MAX_STEPS} steps ({wall:.0f} s)')
    print(f"{'setting':<12}{'in budget':>10}{'converged':>10}{'diverged':>9}"
          f"{'  simulated / predicted: min   10%   50%   90%   max':>52}")
    summary = {}
    for name, rs in rows.items():
        inb = [r for r in rs if 'simulated' in r]
        conv = [r for r in inb if r['converged']]
        div = sum(r['diverged'] for r in inb)
        ratio = np.array([r['simulated'] / r['predicted'] for r in conv if r['predicted'] > 0])
        q = np.quantile(ratio, [0, 0.1, 0.5, 0.9, 1]) if ratio.size else [np.nan] * 5
        # not converged in budget although predicted within it: the prediction failed outright
        stuck = len(inb) - len(conv) - div
        summary[name] = {'runs': len(rs), 'in_budget': len(inb), 'converged': len(conv),
                         'diverged': div, 'not_converged_in_budget': stuck,
                         'ratio_quantiles': [float(x) for x in q],
                         'within_2x': float(np.mean((ratio >= 0.5) & (ratio <= 2)))
                         if ratio.size else None}
        print(f'{name:<12}{len(inb):>10}{len(conv):>10}{div:>9}{"":>25}'
              + ' '.join(f'{x:5.2f}' for x in q)
              + f'   (within 2x: {summary[name]["within_2x"]:.0%}, '
              f'not converged in budget: {stuck})')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(summary, fh, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
