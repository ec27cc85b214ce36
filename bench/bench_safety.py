"""
The safety filter's basin study: every law, without and with the filter and each escape.

    python3 bench/bench_safety.py [--samples N] [--paper-samples N] [--shapes 21] [--first K]
                                  [--json OUT]
    python3 bench/bench_safety.py --throughput 10000
    python3 bench/bench_safety.py --table LOG [LOG ...]

Shapes: the paper's example and ``--shapes`` random ones of the paper's size
(``bench/paper_size.py``; a random shape runs the virtual law with the recommended virtual
agent and alpha, as ``analyze`` gives them; a shape whose slowest mode still needs more than
the basin's step budget per sample is skipped and named).  For each shape,
D = 0.25 and 0.75 x its shortest desired distance (safety_gain 40 /s), each law (virtual,
gradient, hybrid) without the filter and with it under each ``deadlock_escape``; starts
uniform in the square of half-side 1.5 x the formation's size with every pair at least D
apart (``basin_study.safe_starts``).  Prints, per law and setting, the fractions converged /
deadlocked / unsettled over all shapes, the number of shapes below 100 %, and the closest
approach relative to D (the filter's runs must stay at or above 1); and the cost of one
filter call (the agents' plain-Python path) and the vectorised throughput.  ``--table``
merges the printed case lines of runs split across processes (``--first``, ``--skip``)
into the markdown table of docs/safety.md (shapes with all their cases only).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import json
import math
import re
import time
import zlib

from k4_formation_agent.core.analysis import recommend
from k4_formation_agent.core.basin import classify, CONVERGED, DEADLOCK, HorizonError, UNSETTLED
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


def too_slow(spec, laws) -> str | None:
    """Return why a shape cannot be studied (a horizon beyond the budget), or None."""
    for law in laws:
        try:
            classify(law_spec(spec, law), np.zeros((0, 4, 2)), np.zeros(0),
                     1e-4 * spec.shortest_distance)
        except HorizonError as err:
            return f'{law}: {err}'
        except ValueError:
            continue                                 # hybrid without critical points
    return None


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


_CASE = re.compile(r'^\s*(paper|random \d+) D=([\d.]+) d_min (\w+)\s+'
                   r'(no filter|none|tangent|slide|orbit)\s+converged\s+([\d.]+)%\s+'
                   r'deadlock\s+([\d.]+)%\s+closest ([\d.]+) D')


def print_table(paths: list[str]) -> None:
    """Print docs/safety.md's basin table from the case lines of one or more runs' output."""
    cases = {}
    for path in paths:
        with open(path) as fh:
            for line in fh:
                m = _CASE.match(line)
                if m:
                    cases[(m[1], float(m[2]), m[3], m[4])] = (float(m[5]), float(m[6]),
                                                              float(m[7]))
    count: dict = {}
    for key in cases:
        count[key[0]] = count.get(key[0], 0) + 1
    full = 2 * 3 * (1 + len(ESCAPES))               # D values x laws x settings
    done = [s for s, c in count.items() if c == full]
    rand = sorted((s for s in done if s != 'paper'), key=lambda s: int(s.split()[1]))
    print(f"shapes: {', '.join((['paper'] if 'paper' in done else []) + rand)}; incomplete: "
          + (', '.join(f'{s} ({c} cases)' for s, c in count.items() if c != full) or 'none'))
    print('| law | filter / escape | D / d_min | paper: converged | paper: deadlock | '
          'paper: unsettled | random shapes: converged | deadlock | unsettled | '
          'shapes below 100 % | closest / D |')
    print('|---|---|---|---|---|---|---|---|---|---|---|')
    for law in ('virtual', 'gradient', 'hybrid'):
        for setting in ('no filter', *ESCAPES):
            for frac in FRACTIONS:
                paper = cases.get(('paper', frac, law, setting)) if 'paper' in done else None
                rows = [(s, cases[(s, frac, law, setting)]) for s in rand]
                cols = ['-'] * 3
                if paper:
                    cols = [f'{paper[0]:.2f}%', f'{paper[1]:.2f}%',
                            f'{max(0.0, 100 - paper[0] - paper[1]):.2f}%']
                conv = sum(r[0] for _, r in rows) / len(rows)
                dead = sum(r[1] for _, r in rows) / len(rows)
                below = [f'{s.split()[1]} ({r[0]:.0f}%)' for s, r in rows if r[0] < 100]
                closest = min([r[2] for _, r in rows] + ([paper[2]] if paper else []))
                print(f'| {law} | {setting} | {frac:g} | ' + ' | '.join(cols)
                      + f' | {conv:.2f}% | {dead:.2f}% | {max(0.0, 100 - conv - dead):.2f}% | '
                      + f'{len(below)} of {len(rows)}' + (': ' + ', '.join(below) if below else '')
                      + f' | {closest:.4f} |')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--samples', type=int, default=200, help='per random shape and case')
    parser.add_argument('--paper-samples', type=int, default=2000)
    parser.add_argument('--shapes', type=int, default=21,
                        help='random shapes 1..N (random 9 is skipped: beyond the budget)')
    parser.add_argument('--laws', default='virtual,gradient,hybrid')
    parser.add_argument('--first', type=int, default=0,
                        help='start at random shape K (the same shapes: to split a run '
                             'across processes; 0 = the paper first)')
    parser.add_argument('--skip', default='',
                        help='random shapes to leave out, e.g. 16,9 (said in the output)')
    parser.add_argument('--settings', default=','.join(('no filter', *ESCAPES)),
                        help="the settings to run: 'no filter' and escapes, comma-separated")
    parser.add_argument('--json')
    parser.add_argument('--table', nargs='+', metavar='LOG',
                        help='only print the markdown table from the output of runs, and exit')
    parser.add_argument('--throughput', type=int, default=0, metavar='N',
                        help="only measure the throughput with N samples (basin_study's "
                             'default is 10000) and exit')
    args = parser.parse_args()
    if args.table:
        print_table(args.table)
        return 0
    if args.throughput:
        throughput(args.throughput)
        print("one filter call (plain Python, the agents' path): "
              f'{filter_cost() * 1e6:.1f} us')
        return 0
    laws = args.laws.split(',')
    settings = [None if x == 'no filter' else x for x in args.settings.split(',')]
    table: dict = {}
    per_shape = []
    sample_steps = wall_filtered = 0.0
    skipped = []
    for k, (name, spec) in enumerate(shapes(args.shapes, np.random.default_rng(12))):
        if k < args.first:
            continue
        if name.startswith('random') and name.split()[1] in args.skip.split(','):
            print(f'{name}: skipped (--skip)', flush=True)
            skipped.append(f'{name}: --skip')
            continue
        n = args.paper_samples if name == 'paper' else args.samples
        why = too_slow(spec, laws)
        if why is not None:
            print(f'{name}: skipped ({why})', flush=True)
            skipped.append(f'{name}: {why}')
            continue
        for frac in FRACTIONS:
            d = frac * spec.shortest_distance
            for law in laws:
                try:
                    ls = law_spec(spec, law)
                except ValueError as err:            # hybrid without critical points
                    print(f'{name} {law}: skipped ({err})')
                    continue
                for esc in settings:
                    try:
                        r = run_case(ls, d, esc, n, seed=zlib.crc32(f'{name} {frac}'.encode()))
                    except HorizonError as err:          # these starts need longer
                        print(f'{name} D={frac:g} {law} {esc}: skipped ({err})', flush=True)
                        skipped.append(f'{name} D={frac:g} {law} {esc}: {err}')
                        continue
                    key = (law, 'no filter' if esc is None else esc, frac)
                    agg = table.setdefault(key, {'samples': 0, 'converged': 0.0,
                                                 'deadlock': 0.0, 'unsettled': 0.0,
                                                 'min_sep': math.inf, 'below_100': []})
                    agg['samples'] += n
                    for k in ('converged', 'deadlock', 'unsettled'):
                        agg[k] += r[k] * n
                    agg['min_sep'] = min(agg['min_sep'], r['min_separation_over_d'])
                    if r['converged'] < 1.0:
                        agg['below_100'].append(f"{name} ({r['converged']:.1%})")
                    if esc is not None:
                        sample_steps += r['sample_steps']
                        wall_filtered += r['wall']
                    per_shape.append({'shape': name, 'law': law, 'setting': key[1],
                                      'd_over_d_min': frac, **r})
                    print(f'{name:>10} D={frac:g} d_min {law:<8} {key[1]:<10} '
                          f"converged {r['converged']:7.2%}  deadlock {r['deadlock']:6.2%}  "
                          f"closest {r['min_separation_over_d']:.4f} D", flush=True)
    print('\nlaw       setting     D/d_min  samples  converged  deadlock  unsettled  '
          'closest/D  shapes below 100 %')
    for (law, setting, frac), agg in sorted(table.items()):
        s = agg['samples']
        print(f"{law:<9} {setting:<11} {frac:<8g} {s:>7}  {agg['converged'] / s:9.2%}  "
              f"{agg['deadlock'] / s:8.2%}  {agg['unsettled'] / s:9.2%}  "
              f"{agg['min_sep']:9.4f}  {len(agg['below_100'])}: "
              + ', '.join(agg['below_100'][:6]))
    if skipped:
        print(f'shapes skipped ({len(skipped)}): ' + '; '.join(skipped))
    cost = filter_cost()
    print(f"\none filter call (plain Python, the agents' path): {cost * 1e6:.1f} us")
    print(f'vectorised, filter on: {sample_steps / wall_filtered:.3g} sample-steps/s '
          f'({sample_steps:.3g} sample-steps in {wall_filtered:.1f} s)')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump({'table': {f'{k[0]}|{k[1]}|{k[2]}': v for k, v in table.items()},
                       'cases': per_shape, 'skipped': skipped, 'filter_call_s': cost,
                       'sample_steps_per_s': sample_steps / wall_filtered}, fh, indent=1)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
