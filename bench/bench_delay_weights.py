"""
A law variant measured for issue 26, not shipped: edge weights scaled to the loop delay.

    python3 bench/bench_delay_weights.py [--starts 20] [--delays 0.05 0.1]

Why the paper's law under a 100 ms loop is two times slower even with ``own_motion``
compensation (docs/robustness.md): its stiff modes (lambda_max = 145 at the paper's target,
lambda_min = 1.46) have dt * gain * lambda_max far beyond 1 / d, and in them the neighbours'
half of each edge's correction arrives d steps late; those modes then ring and decay more
slowly than the slowest one.  A lower gain slows the slowest mode with them.  What is left
is to lower the stiff edges' gain only: the weighted potential 1/4 sum w_ij e_ij^2 with
w_ij = c / D_ij^2 (D the virtual distances; every edge then about equally stiff), c chosen
for the delay.  The weights come from the configuration alone, so the rule (no agent learns
anything of its neighbours beyond today's measurements) holds, and at no delay nothing
would change (w = 1).

Two measurements of the paper's example (virtual law, no speed limit, dt 0.01):

* the linearised delayed loop at the target (:func:`.linearization.delayed_loop_radius`
  with ``weights``): steps per tenfold error reduction, the best scalar gain for equal
  weights and the best c for w = c / D^2, against the delay-free paper law at gain 1;
* whole runs from the latency bench's starts (the config's own, then random ones in the
  square of half-side 0.75 x the size) of a prototype of the delayed loop below: single
  integrators, ``own_motion`` compensation (each agent's own position predicted over its
  pending commands, the others as measured), z not delayed, as
  :func:`.model.delayed_step` does for this case; with w = 1 it must give the core model's
  steps (checked on the first start before anything is printed).

The core model has no edge weights (the variant is not a shipped law), hence the
prototype loop here.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import math
import os
import sys

from bench_latency import starts
from k4_formation_agent.core.checks import load
from k4_formation_agent.core.geometry import EDGES
from k4_formation_agent.core.laws import edge_errors
from k4_formation_agent.core.linearization import delayed_loop_radius
from k4_formation_agent.core.model import simulate
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GAINS = np.geomspace(0.3, 60.0, 90)


def steps_per_decade(spec, dt: float, d: int, weights=None) -> float:
    """Return -1/log10 of the delayed loop's spectral radius (inf when unstable)."""
    r = delayed_loop_radius(spec, dt, d, True, weights)
    return -1.0 / math.log10(r) if r < 1.0 else math.inf


def best(spec, dt: float, d: int, weighted: bool) -> tuple[float, float]:
    """Return ``(steps per decade, gain or c)`` at the best value of the scan."""
    d2 = spec.target_d2
    out = []
    for g in GAINS:
        if weighted:
            out.append((steps_per_decade(spec, dt, d, g / d2), float(g)))
        else:
            out.append((steps_per_decade(replace(spec, gain=float(g)), dt, d), float(g)))
    return min(out)


def run(spec, p0: np.ndarray, z0: float, dt: float, d: int, weights: np.ndarray,
        tolerance: float, max_steps: int) -> int | None:
    """Return the steps to ``tolerance`` of the prototype loop (None: diverged or capped)."""
    v = spec.virtual_index
    d2, big = spec.d2, spec.target_d2
    p, z = np.array(p0, dtype=float), float(z0)
    queue = [np.zeros((4, 2)) for _ in range(d)]
    gain = spec.gain
    for k in range(max_steps):
        err = np.sqrt(np.maximum(edge_errors(p, 0.0, d2, None) + d2, 0.0)) - np.sqrt(d2)
        if np.max(np.abs(err)) <= tolerance:
            return k
        if not np.all(np.isfinite(p)) or np.max(np.abs(p)) > 1e6 * spec.scale:
            return None
        pending = sum(queue) if d else np.zeros((4, 2))
        u, u_z = np.zeros((4, 2)), 0.0
        for i in range(4):
            seen = p.copy()
            seen[i] = p[i] + dt * pending[i]
            e = edge_errors(seen, z, big, v) * weights
            for m, (a, b) in enumerate(EDGES):
                if i in (a, b):
                    other = b if a == i else a
                    u[i] -= e[m] * (seen[i] - seen[other])
                    if i == v:
                        u_z -= e[m] * z
        u *= gain
        z += dt * gain * u_z
        if d:
            queue.append(u)
            p = p + dt * queue.pop(0)
        else:
            p = p + dt * u
    return None


def main() -> int:
    """Print both tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--starts', type=int, default=20)
    parser.add_argument('--delays', nargs='+', type=float, default=[0.05, 0.1])
    args = parser.parse_args()
    cfg = load(os.path.join(ROOT, 'config', 'paper_example.yaml'))
    spec, sim = cfg.spec, cfg.sim
    dt = sim.dt
    free = steps_per_decade(spec, dt, 0)
    print(f'delay-free paper law, gain 1: {free:.1f} steps per tenfold error reduction')
    print('| loop delay | d | gain 1 | best gain (steps) | w = c / D^2: best c (steps) |')
    print('|---|---|---|---|---|')
    best_c = {}
    for delay in args.delays:
        d = max(1, math.ceil(delay / dt - 1e-9))
        g_steps, g = best(spec, dt, d, False)
        c_steps, c = best(spec, dt, d, True)
        best_c[delay] = c
        print(f'| {delay * 1e3:.0f} ms | {d} | {steps_per_decade(spec, dt, d):.1f} '
              f'({steps_per_decade(spec, dt, d) / free:.2f}x) | {g:.2f} ({g_steps:.1f}, '
              f'{g_steps / free:.2f}x) | {c:.1f} ({c_steps:.1f}, {c_steps / free:.2f}x) |')
    ones = np.ones(6)
    todo = starts('paper', args.starts)
    tol, cap = sim.convergence_tolerance, 20 * sim.max_steps
    p0 = np.reshape(todo[0][0], (4, 2))
    for delay in args.delays:
        d = max(1, math.ceil(delay / dt - 1e-9))
        core = simulate(replace(spec, loop_delay_steps=d), p0, sim.initial_virtual_z, dt, cap,
                        tol).steps
        mine = run(spec, p0, sim.initial_virtual_z, dt, d, ones, tol, cap)
        if core != mine:
            print(f'prototype disagrees with the core model at d = {d}: {mine} != {core}',
                  file=sys.stderr)
            return 1
    print(f'\nwhole runs, {len(todo)} starts (prototype = core model at w = 1: checked)')
    print('| loop delay | law | converged | T / T(0): median | within 1.2x | within 1.5x | max '
          '| per start |')
    print('|---|---|---|---|---|---|---|---|')
    base = [run(spec, np.reshape(s[0], (4, 2)), sim.initial_virtual_z, dt, 0, ones, tol, cap)
            for s in todo]
    rows = [(0.0, 0, f'w = {c:.1f} / D^2', c / spec.target_d2) for c in best_c.values()]
    for delay in args.delays:
        d = max(1, math.ceil(delay / dt - 1e-9))
        rows += [(delay, d, 'paper, own_motion', ones),
                 (delay, d, f'w = {best_c[delay]:.1f} / D^2', best_c[delay] / spec.target_d2)]
    for delay, d, label, w in rows:
        with np.errstate(all='ignore'):
            got = [run(spec, np.reshape(s[0], (4, 2)), sim.initial_virtual_z, dt, d, w, tol,
                       cap) for s in todo]
        ratio = [g / b for g, b in zip(got, base) if g is not None and b]
        conv = len(ratio)
        print(f'| {delay * 1e3:.0f} ms | {label} | {conv}/{len(todo)} | '
              f'{np.median(ratio):.2f} | {sum(r <= 1.2 for r in ratio)} | '
              f'{sum(r <= 1.5 for r in ratio)} | {max(ratio):.2f} | '
              + ' '.join(f'{r:.2f}' for r in ratio) + ' |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
