"""
The deadlock escapes that were tried, shipped or not, judged by the basin study.

    python3 bench/bench_escapes.py [--shapes paper,3,7,17,18] [--laws virtual,gradient]
                                   [--fraction 0.75] [--only NAME,...] [--json OUT]

Each design replaces the nominal command of an agent the barrier holds (as
``deadlock_escape`` does); the shipped filter (:func:`barrier.filter_xy`) is applied after
it, so every design is safe by construction and only convergence is at stake.  The designs
that did not ship live here only: the bench swaps them into the basin study's kernel
(the ``safe_rows`` name that :mod:`core.batch` calls; ``gamma near``: its
``_filter_block``), and the shipped ones run through the same hook, so their rows must
equal the basin table's (``bench_safety.py``: same shapes, seeds, sample counts; a check
of the hook).

Designs (n: the unit normal towards the holding neighbour, t: n turned -90 deg, to the
right; e: the excess speed into it over the allowed rate; c = gamma D / 4, the barrier's
speed scale; b: the allowed approach rate):

* ``none``, ``tangent`` (the nominal plus min(e, c) t per holder), ``slide`` (b n plus
  min(|u|, c) t for the strongest holder): shipped (``orbit``: see ``slide cap x4``).
* ``tangent uncapped``: the nominal plus e t per holder.
* ``slide cap x4``: ``slide`` with the speed capped at 4 c (shipped since as ``orbit``, the
  default: this bench's copy is what it was measured as).
* ``slide outward`` / ``slide inward``: ``slide`` with its sideways part turned 45 deg away
  from / towards the neighbour.
* ``gamma near``: no escape; the barrier's rate alpha(h) = gamma h^2 / (h + D^2) instead of
  gamma h (slower near the barrier, the same far from it; still <= gamma h, so the safety
  argument holds; where no command is feasible the agent stops: none was needed).
* ``slide + z floor``: ``slide``, and the virtual coordinate never falls below alpha / 2
  (its Euler step projected; the target's z is alpha).  Measured first
  (``bench_unsettled.py``): the virtual law's unsettled samples are formations whose z
  collapsed while the barrier held them, left at the plane's incorrect equilibria (a
  saddle of the virtual law) with z regrowing from 1e-4 alpha.
* ``slide cap x4 + z floor``: both changes at once.
* ``slide + z floor near``: the floor only while one of the virtual agent's own three
  pairs is closer than 1.5 D (an encounter it measures itself; elsewhere the paper's law).

Prints per design, law and shape the fractions converged / deadlocked / unsettled and the
closest approach relative to D (at or above 1 for every design: the filter comes last), and
each case's wall time.  A case is given ``--case-budget`` seconds of wall time; one that
passes it is stopped and reported as such (``tangent uncapped`` can crawl: its step is cut
to the displacement cap while it spins).
"""

from __future__ import annotations

import argparse
from contextlib import contextmanager
import json
import signal
import time
import zlib

from bench_safety import law_spec, run_case, shapes
from k4_formation_agent.core import basin, batch
from k4_formation_agent.core.barrier import escape_xy, filter_xy, holders, solve
from k4_formation_agent.core.basin import HorizonError
import numpy as np


def _capped(escape: str, factor: float):
    """Return the shipped ``escape`` with its sideways cap at ``factor`` gamma D / 4."""
    def fn(ux, uy, rx, ry, d, gamma):
        return escape_xy(ux, uy, rx, ry, d, gamma, escape, factor)
    return fn


def _slide_turned(turn: float):
    """Return a ``slide`` with its sideways part turned by ``turn`` (+: away from the holder)."""
    c, s = np.cos(turn), np.sin(turn)

    def escape(ux, uy, rx, ry, d, gamma):
        nx, ny, bound, excess = holders(ux, uy, rx, ry, d, gamma)
        j = np.argmax(excess, axis=0)
        col = np.arange(ux.shape[0])
        held = excess[j, col] > 0
        njx, njy, bj = nx[j, col], ny[j, col], bound[j, col]
        dx, dy = c * njy + s * -njx, c * -njx + s * -njy     # right of the holder, turned
        speed = np.minimum(np.hypot(ux, uy), 0.25 * gamma * d)
        return (np.where(held, bj * njx + speed * dx, ux),
                np.where(held, bj * njy + speed * dy, uy))
    return escape


def _gamma_near_block(spec, x, y, ux, uy, k, w):
    """
    Filter as the kernel's ``_filter_block``, with alpha(h) = gamma h^2 / (h + D^2).

    Every agent of every sample is projected (the kernel's screen assumes the rate gamma h,
    which this design lowers), with the shipped exact solver.
    """
    d = spec.safety_distance
    for a in range(4):
        nbr = batch._NBR[a]
        rx, ry = x[nbr] - x[a], y[nbr] - y[a]                # (3, B)
        h = np.maximum(rx * rx + ry * ry - d * d, 0.0)
        bb = 0.25 * spec.safety_gain * h * h / (h + d * d)
        vx, vy = k[a, 0] * ux[a], k[a, 0] * uy[a]
        ox, oy, ok = solve(vx, vy, rx, ry, bb)
        ux[a], uy[a] = np.where(ok, ox, 0.0) / k[a, 0], np.where(ok, oy, 0.0) / k[a, 0]


#: The z floor as a fraction of alpha (``--z-floor``).
Z_FLOOR = [0.5]


def _z_floor(integrate, fraction: float = 0.5, near: float | None = None):
    """
    Wrap the kernel so that z never falls below ``fraction`` alpha (a projection).

    With ``near``, only while one of the virtual agent's own pairs is closer than
    ``near`` D (what that agent measures: an encounter of its own).
    """
    def run(spec, p, z, h, steps, max_move=None, theta=None, separation=None):
        floor = fraction * spec.alpha
        v = spec.virtual_index
        t = np.zeros(p.shape[0])
        for _ in range(steps):
            if near is not None and v is not None:
                r = p - p[:, v:v + 1, :]                       # (B, 4, 2)
                r2 = np.sum(r * r, axis=-1)
                r2[:, v] = np.inf
                gate = np.min(r2, axis=1) < (near * spec.safety_distance) ** 2
            p, z, ti, theta = integrate(spec, p, z, h, 1, max_move, theta, separation)
            if near is None or v is None:
                np.maximum(z, floor, out=z)
            else:
                z[gate] = np.maximum(z[gate], floor)
            t += ti
        return p, z, t, theta
    return run


#: name -> (the held agents' escape: a shipped one's name or a function of the bench; the
#: kernel's filter block, None for its own; the z floor: None, 'always' or 'near')
DESIGNS = {
    'none': ('none', None, None),
    'tangent': ('tangent', None, None),
    'slide': ('slide', None, None),
    'tangent uncapped': (_capped('tangent', np.inf), None, None),
    'slide cap x4': (_capped('slide', 4.0), None, None),
    'slide outward': (_slide_turned(np.pi / 4), None, None),
    'slide inward': (_slide_turned(-np.pi / 4), None, None),
    'gamma near': ('none', _gamma_near_block, None),
    'slide + z floor': ('slide', None, 'always'),
    'slide + z floor near': ('slide', None, 'near'),
    'slide cap x4 + z floor': (_capped('slide', 4.0), None, 'always'),
}


@contextmanager
def design(name: str):
    """Swap ``name`` into the basin kernel for the duration; yield the spec's escape."""
    escape, block, floor = DESIGNS[name]
    saved = batch.safe_rows, batch._filter_block, basin.integrate_batch
    if callable(escape):
        def rows(ux, uy, rx, ry, d, gamma, _escape='none'):
            vx, vy = escape(ux, uy, rx, ry, d, gamma)
            return filter_xy(vx, vy, rx, ry, d, gamma)[:2]
        batch.safe_rows = rows
    if block is not None:
        batch._filter_block = block
    if floor is not None:
        basin.integrate_batch = _z_floor(saved[2], Z_FLOOR[0], 1.5 if floor == 'near' else None)
    try:
        yield escape if isinstance(escape, str) else 'none'
    finally:
        batch.safe_rows, batch._filter_block, basin.integrate_batch = saved


class CaseTimeout(Exception):
    pass


def _alarm(signum, frame):
    raise CaseTimeout


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--shapes', default='paper,3,7,17,18',
                        help="paper and random shape numbers (bench_safety.py's)")
    parser.add_argument('--laws', default='virtual,gradient')
    parser.add_argument('--fraction', type=float, default=0.75, help='D / d_min')
    parser.add_argument('--samples', type=int, default=100)
    parser.add_argument('--paper-samples', type=int, default=1000)
    parser.add_argument('--only', default='', help='designs to run (default: all)')
    parser.add_argument('--case-budget', type=float, default=600.0, help='[s] of wall time')
    parser.add_argument('--z-floor', type=float, default=0.5,
                        help='slide + z floor: the floor as a fraction of alpha')
    parser.add_argument('--json')
    args = parser.parse_args()
    Z_FLOOR[0] = args.z_floor
    wanted = ['paper' if s == 'paper' else f'random {s}' for s in args.shapes.split(',')]
    names = [n for n in DESIGNS if not args.only or n in args.only.split(',')]
    top = max(int(s) for s in args.shapes.split(',') if s != 'paper') if any(
        s != 'paper' for s in args.shapes.split(',')) else 0
    specs = {n: s for n, s in shapes(top, np.random.default_rng(12)) if n in wanted}
    signal.signal(signal.SIGALRM, _alarm)
    rows = []
    for name in names:
        for law in args.laws.split(','):
            for shape in wanted:
                spec = law_spec(specs[shape], law)
                d = args.fraction * spec.shortest_distance
                n = args.paper_samples if shape == 'paper' else args.samples
                seed = zlib.crc32(f'{shape} {args.fraction:g}'.encode())
                t0 = time.perf_counter()
                signal.setitimer(signal.ITIMER_REAL, args.case_budget)
                try:
                    with design(name) as esc:
                        r = run_case(spec, d, esc, n, seed)
                    status = 'done'
                except CaseTimeout:
                    r, status = {}, f'stopped after {args.case_budget:g} s'
                except HorizonError as err:
                    r, status = {}, f'skipped ({err})'
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                wall = time.perf_counter() - t0
                rows.append({'design': name, 'law': law, 'shape': shape, 'samples': n,
                             'status': status, 'wall': wall, **r})
                if r:
                    print(f"{name:<17} {law:<8} {shape:>9}  converged {r['converged']:7.2%}  "
                          f"deadlock {r['deadlock']:6.2%}  unsettled {r['unsettled']:6.2%}  "
                          f"closest {r['min_separation_over_d']:.4f} D  {wall:6.1f} s",
                          flush=True)
                else:
                    print(f'{name:<17} {law:<8} {shape:>9}  {status}', flush=True)
    print('\ndesign            law       converged  deadlock  unsettled  closest/D  cases')
    for name in names:
        for law in args.laws.split(','):
            done = [r for r in rows if r['design'] == name and r['law'] == law and r.get(
                'converged') is not None]
            if not done:
                print(f'{name:<17} {law:<8}  (no case finished)')
                continue
            s = sum(r['samples'] for r in done)
            mean = {k: sum(r[k] * r['samples'] for r in done) / s
                    for k in ('converged', 'deadlock', 'unsettled')}
            closest = min(r['min_separation_over_d'] for r in done)
            print(f"{name:<17} {law:<8} {mean['converged']:9.2%} {mean['deadlock']:9.2%} "
                  f"{mean['unsettled']:10.2%} {closest:10.4f}  {len(done)} of "
                  f'{len(wanted)}', flush=True)
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump({'fraction': args.fraction, 'rows': rows}, fh, indent=1)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
