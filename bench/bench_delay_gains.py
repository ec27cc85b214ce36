"""
The paper's law under a long loop, with the per-agent gains check_config proposes for it.

    python3 bench/bench_delay_gains.py [--starts 20] [--delays 0.02 0.05 0.1]

Whole runs of the core model (``loop_delay_steps``, ``own_motion`` compensation, no faults)
of the paper's example from the latency bench's starts (the config's own, then random ones
in the square of half-side 0.75 x the size): the paper's law at gain 1, and the settings
:func:`.latency.delay_gains` proposes for each loop (the per-agent gains that minimise
kappa, a metric that leaves the equilibria and the paper's certificate as they are, at the
largest margin whose delayed loop at the target is within 10 % of its delay-free loop).
T / T_free is against the same settings without delay; T / T_paper against the paper's law
at gain 1 without delay, from the same start.  Prints a markdown table (docs/robustness.md);
about 20 s.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import math
import os
import sys

from bench_latency import starts
from k4_formation_agent.core.checks import load
from k4_formation_agent.core.latency import delay_gains
from k4_formation_agent.core.model import simulate
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def steps(spec, p0, sim, d: int) -> int | str:
    """Return a run's steps to the tolerance, or 'diverged' / 'not converged'."""
    with np.errstate(all='ignore'):
        r = simulate(replace(spec, loop_delay_steps=d), np.reshape(p0, (4, 2)),
                     sim.initial_virtual_z, sim.dt, 20 * sim.max_steps,
                     sim.convergence_tolerance)
    return r.steps if r.converged else ('diverged' if r.diverged else 'not converged')


def summary(got: list, ref: list) -> str:
    """Return 'median (min-max)' of got / ref over the runs that converged."""
    ratio = [g / r for g, r in zip(got, ref) if isinstance(g, int) and isinstance(r, int)]
    if not ratio:
        return '-'
    return f'{np.median(ratio):.2f} ({min(ratio):.2f}-{max(ratio):.2f})'


def within(got: list, ref: list, limit: float) -> int:
    """Return how many runs converged within ``limit`` x their reference."""
    return sum(isinstance(g, int) and isinstance(r, int) and g <= limit * r
               for g, r in zip(got, ref))


def main() -> int:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--starts', type=int, default=20)
    parser.add_argument('--delays', nargs='+', type=float, default=[0.02, 0.05, 0.1])
    args = parser.parse_args()
    cfg = load(os.path.join(ROOT, 'config', 'paper_example.yaml'))
    spec, sim = cfg.spec, cfg.sim
    todo = [p for p, _ in starts('paper', args.starts)]
    paper_free = [steps(spec, p, sim, 0) for p in todo]
    print(f'{len(todo)} starts; the paper\'s law at gain 1 without delay: steps '
          f'{min(paper_free)}-{max(paper_free)}')
    print('| loop delay | settings | converged | diverged | T / T_free: median (range) '
          '| within 1.2x / 1.5x | T / T_paper: median (range) | within 1.2x / 1.5x |')
    print('|---|---|---|---|---|---|---|---|')
    for delay in args.delays:
        d = max(1, math.ceil(delay / sim.dt - 1e-9))
        g = delay_gains(spec, sim.dt, d)
        tuned = g.applied_to(spec)
        tuned_free = [steps(tuned, p, sim, 0) for p in todo]
        for label, s, free in (('paper, gain 1', spec, paper_free),
                               (f'proposed: margin {g.margin:g}, gain {g.gain:.3g}', tuned,
                                tuned_free)):
            late = [steps(s, p, sim, d) for p in todo]
            conv = sum(isinstance(x, int) for x in late)
            div = sum(x == 'diverged' for x in late)
            print(f'| {delay * 1e3:.0f} ms | {label} | {conv}/{len(todo)} | {div} | '
                  f'{summary(late, free)} | {within(late, free, 1.2)} / '
                  f'{within(late, free, 1.5)} | {summary(late, paper_free)} | '
                  f'{within(late, paper_free, 1.2)} / {within(late, paper_free, 1.5)} |',
                  flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
