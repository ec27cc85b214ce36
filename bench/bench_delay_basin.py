"""
The basin of the delayed loop: converged fraction against loop_delay_steps, with and without
compensation.

    python3 bench/bench_delay_basin.py [--samples 200] [--shapes 4] [--delays 0 2 5 10]
                                       [--gains configured|proposed]

The paper's example and ``--shapes`` random shapes of its size (``bench/paper_size.py``,
the recommended virtual agent and alpha), virtual law, dt 0.01, gain 1 or, where that
is beyond Euler's bound, the gain at about the paper example's margin, dt x gain x
lambda_max = 1.46 (the paper's is 1.451; random shapes are often stiffer: at gain 1 the delayed loop of random 1 has no stable
step at all), in two settings:
robots at 0.5 m/s from starts in a square of half-side 1.5 x the size (the limit keeps the
fixed-step Euler of the delayed loop stable far from the target), and the paper's unlimited
law from half-side 0.75 x the size (further out the fixed step itself blows up, delay or
not: 57 % of paper-example starts at 1.5 x with d = 0).  Each cell:
:func:`k4_formation_agent.core.basin_delay.classify_delayed` (d = 0 is the undelayed law at
the same fixed step).  Prints a markdown table: converged / diverged / unsettled fractions
and the median settling time.  Unsettled: not converged within the horizon (3 settling
times of the delay-free loop and the limit's travel, doubled ``--extensions`` times).
``--gains proposed``: every shape runs, at every delay, the per-agent gains and the gain
that ``check_config`` proposes for the longest of ``--delays``
(:func:`k4_formation_agent.core.latency.delay_gains`).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import sys
import time

from k4_formation_agent.core.analysis import recommend
from k4_formation_agent.core.basin import CONVERGED, DIVERGED, UNSETTLED
from k4_formation_agent.core.basin_delay import classify_delayed
from k4_formation_agent.core.checks import parse_spec
from k4_formation_agent.core.latency import delay_gains
from k4_formation_agent.core.linearization import linearize
import numpy as np
from paper_size import PAPER_D2, random_specs


#: dt x gain x lambda_max of the paper's example at gain 1 (the margin kept on stiffer shapes).
PAPER_MARGIN = 1.46


def shapes(n: int):
    """Yield (name, spec): the paper's example, then n random shapes (recommended setting)."""
    yield 'paper', parse_spec({'desired_squared_distances': PAPER_D2, 'alpha': 1.0})
    for k, spec in enumerate(random_specs(n, np.random.default_rng(12))):
        rec = recommend(spec)
        yield f'random {k + 1}', replace(spec, virtual_agent=rec.virtual_agent, alpha=rec.alpha)


def main() -> int:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--samples', type=int, default=200)
    parser.add_argument('--shapes', type=int, default=4)
    parser.add_argument('--delays', nargs='+', type=int, default=[0, 2, 5, 10])
    parser.add_argument('--extensions', type=int, default=1,
                        help='horizon doublings while samples are unsettled (default 1)')
    parser.add_argument('--gains', choices=['configured', 'proposed'], default='configured')
    args = parser.parse_args()
    print('| setting | shape | loop_delay_steps | compensation | converged | diverged | '
          'unsettled | median settle [s] |')
    print('|---|---|---|---|---|---|---|---|')
    for setting, max_speed, box in (('0.5 m/s, box 1.5', 0.5, 1.5),
                                    ('unlimited, box 0.75', 0.0, 0.75)):
        for name, spec in shapes(args.shapes):
            lam = linearize(spec).lambda_max
            if 0.01 * lam > PAPER_MARGIN:          # stiffer than the paper's: its margin
                spec = replace(spec, gain=PAPER_MARGIN / (0.01 * lam))
            if args.gains == 'proposed':
                spec = delay_gains(spec, 0.01, max(args.delays)).applied_to(spec)
            rng = np.random.default_rng(7)
            half = box * spec.scale
            p0 = rng.uniform(-half, half, (args.samples, 4, 2))
            z0 = np.full(args.samples, spec.alpha)
            for d in args.delays:
                for comp in (('own_motion',) if d == 0 else ('own_motion', 'off')):
                    case = replace(spec, max_speed=max_speed, loop_delay_steps=d,
                                   delay_compensation=comp)
                    t0 = time.monotonic()
                    res = classify_delayed(case, p0, z0, 1e-4 * spec.shortest_distance, 0.01,
                                           max_extensions=args.extensions)
                    settle = res.settling_time[res.outcome == CONVERGED]
                    med = f'{np.median(settle):.3g}' if settle.size else '-'
                    print(f'| {setting} | {name} (gain {spec.gain:.3g}) | {d} | '
                          f'{comp if d else "-"} | '
                          f'{res.fraction(CONVERGED):.1%} | {res.fraction(DIVERGED):.1%} | '
                          f'{res.fraction(UNSETTLED):.1%} | {med} |', flush=True)
                    print(f'  ({time.monotonic() - t0:.1f} s)', file=sys.stderr, flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
