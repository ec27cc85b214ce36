"""
What the basin study's *unsettled* samples are: followed further than its horizon.

    python3 bench/bench_unsettled.py [--shapes 3,7,17] [--law virtual] [--escape slide]
                                     [--fraction 0.75] [--follow 10] [--json OUT]

For each random shape (``bench_safety.py``'s shapes, seeds and 100 samples) the basin study
classifies the samples as in the basin table; the unsettled ones are then integrated on from
the start with the same kernel for ``--follow`` times the study's final horizon, checked
every 50 steps: converged (error within tolerance), and at the end, for the rest, whether
the barrier holds a pair, how fast the shape still changes against the rate the law asks
(the deadlock watch's ratio, 1e-3), and whether the distance error still falls (its value
at the end against half-way).  Prints one line per shape and a line per sample left.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import json
import zlib

from bench_safety import GAMMA, law_spec, shapes
from k4_formation_agent.core.basin import _max_abs_error, _step_of, classify, DEFAULT_MARGIN
from k4_formation_agent.core.basin import UNSETTLED
from k4_formation_agent.core.batch import integrate_batch
from k4_formation_agent.core.model import velocities
from k4_formation_agent.core.separation import pair_distances
from k4_formation_sim.basin_study import safe_starts
import numpy as np

CHUNK = 50


def follow(spec, p, z, tol: float, steps: int) -> dict:
    """Integrate ``p`` ``(n, 4, 2)``, ``z`` on for ``steps``; what each sample does."""
    _, h = _step_of(spec, DEFAULT_MARGIN)
    n = p.shape[0]
    th = np.zeros((n, 4))
    t = np.zeros(n)
    done = np.full(n, -1)                       # the step each sample converged at
    zmin = np.abs(z).copy()                     # smallest |z| at the checks
    half_err = None
    last_shape = last_t = last_live = None
    for k in range(0, steps, CHUNK):
        live = np.flatnonzero(done < 0)
        if not live.size:
            break
        pi, zi, ti, thi = integrate_batch(spec, p[live], z[live], h, CHUNK,
                                          0.02 * spec.scale, th[live])
        shape_before = np.concatenate([pair_distances(p[live]), z[live, None]], axis=1)
        p[live], z[live], th[live] = pi, zi, thi
        t[live] += ti
        zmin[live] = np.minimum(zmin[live], np.abs(zi))
        err = _max_abs_error(spec, p[live])
        done[live[err <= tol]] = k + CHUNK
        if half_err is None and k >= steps // 2:
            half_err = _max_abs_error(spec, p)
        last_shape, last_t, last_live = shape_before, ti, live
    left = np.flatnonzero(done < 0)
    out = {'followed_steps': steps, 'converged_later': int(np.sum(done >= 0)),
           'converged_at_steps': sorted(int(s) for s in done[done >= 0]), 'left': []}
    if left.size:
        asked = velocities(spec, p[left], z[left])
        now = np.concatenate([pair_distances(p[left]), z[left, None]], axis=1)
        pos = np.searchsorted(last_live, left)   # their rows in the last chunk
        moved = np.sqrt(np.sum((now - last_shape[pos]) ** 2, axis=1))
        rate = moved / (last_t[pos] / spec.gain)
        err_end = _max_abs_error(spec, p[left])
        for m, s in enumerate(left):
            out['left'].append({
                'error_end': float(err_end[m]), 'z_end': float(z[s]),
                'z_min': float(zmin[s]),
                'error_half': float(half_err[s]) if half_err is not None else None,
                'held_pairs': int(np.sum(asked.held[m])),
                'rate_over_asked': float(rate[m] / max(asked.nominal_rate[m], 1e-300))})
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--shapes', default='3,7,17')
    parser.add_argument('--law', default='virtual')
    parser.add_argument('--escape', default='slide')
    parser.add_argument('--fraction', type=float, default=0.75)
    parser.add_argument('--samples', type=int, default=100)
    parser.add_argument('--follow', type=float, default=10.0,
                        help="times the study's final horizon")
    parser.add_argument('--json')
    args = parser.parse_args()
    wanted = [f'random {s}' for s in args.shapes.split(',')]
    top = max(int(s) for s in args.shapes.split(','))
    report = []
    for name, spec in shapes(top, np.random.default_rng(12)):
        if name not in wanted:
            continue
        base = law_spec(spec, args.law)
        d = args.fraction * spec.shortest_distance
        case = replace(base, safety_distance=d, safety_gain=GAMMA,
                       deadlock_escape=args.escape)
        rng = np.random.default_rng(zlib.crc32(f'{name} {args.fraction:g}'.encode()))
        p0 = safe_starts(rng, args.samples, 1.5 * spec.scale, d)
        z0 = np.full(args.samples, spec.alpha)
        tol = 1e-4 * spec.shortest_distance
        res = classify(case, p0, z0, tol)
        _, h = _step_of(case, DEFAULT_MARGIN)
        horizon = int(round(res.horizon_time * case.gain / h))
        idx = np.flatnonzero(res.outcome == UNSETTLED)
        line = (f'{name}: {args.law} {args.escape} D={args.fraction:g} d_min: '
                f'unsettled {idx.size} of {args.samples} after {horizon} steps')
        row = {'shape': name, 'unsettled': int(idx.size), 'horizon_steps': horizon}
        if idx.size:
            f = follow(case, p0[idx].copy(), z0[idx].copy(), tol, int(args.follow * horizon))
            row.update(f)
            line += (f"; run again from the start for {int(args.follow * horizon)} steps: "
                     f"{f['converged_later']} converged, {len(f['left'])} left")
        print(line, flush=True)
        for s in row.get('left', []):
            half = s['error_half']
            print(f"    left: error {s['error_end']:.3g} m (half-way {half:.3g}), z {s['z_end']:.3g} "
                  f"(min {s['z_min']:.3g}), held pairs "
                  f"{s['held_pairs']}, shape rate / asked {s['rate_over_asked']:.2g}",
                  flush=True)
        report.append(row)
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(report, fh, indent=1)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
