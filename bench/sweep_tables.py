"""
The docs' tables from sweep tables (``sweep ... --out TABLE.csv``).

    python3 bench/sweep_tables.py safety TABLE.csv      # docs/safety.md's basin table
    python3 bench/sweep_tables.py hybrid TABLE.csv      # docs/analysis.md's hybrid basin

``safety``: config/sweeps/safety.yaml's table: per law, setting (no filter, or the filter
with each escape) and D / d_min, the paper's outcome fractions, the random shapes' means, the
shapes below 100 % and the closest approach relative to D (without the filter: against each
D the filter rows use).  ``hybrid``: config/sweeps/hybrid_basin.yaml's: per setting of the
virtual phase, the shapes at 100 % and the worst.
"""

from __future__ import annotations

import csv
import sys

ESCAPES = ('none', 'tangent', 'slide', 'orbit')


def _rows(path: str) -> list[dict]:
    def num(v: str):
        try:
            return float(v)
        except ValueError:
            return v
    with open(path, newline='') as fh:
        return [{k: num(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def _pct(x: float) -> str:
    return f'{100 * x:.2f}%'


def safety(path: str) -> None:
    """Print docs/safety.md's basin table."""
    rows = _rows(path)
    shapes = list(dict.fromkeys(r['shape'] for r in rows))
    rand = [s for s in shapes if s != 'config']
    print(f'{len(shapes)} shapes ({len(rand)} random), '
          f"{int(rows[0]['samples'])} samples per cell, "
          f"{sum(r['wall_time'] for r in rows) / 60:.1f} CPU-minutes in the tasks")
    print('| law | filter / escape | D / d_min | paper: converged | paper: deadlock | '
          'paper: unsettled | random shapes: converged | deadlock | unsettled | '
          'shapes below 100 % | closest / D |')
    print('|---|---|---|---|---|---|---|---|---|---|---|')
    for law in ('virtual', 'gradient', 'hybrid'):
        for setting in ('no filter', *ESCAPES):
            for frac in (0.25, 0.75):
                if setting == 'no filter':
                    cell = [r for r in rows if r['control_law'] == law
                            and r['safety_distance'] in (0, 0.0, '0')]
                else:
                    cell = [r for r in rows if r['control_law'] == law
                            and r['safety_distance'] == f'{frac:g} x d_min'
                            and r['deadlock_escape'] == setting]
                paper = [r for r in cell if r['shape'] == 'config']
                rnd = [r for r in cell if r['shape'] != 'config']
                cols = ['-'] * 3
                if paper:
                    p = paper[0]
                    cols = [_pct(p['converged_fraction']), _pct(p['deadlock_fraction']),
                            _pct(p['unsettled_fraction'])]
                mean = {k: sum(r[f'{k}_fraction'] for r in rnd) / max(len(rnd), 1)
                        for k in ('converged', 'deadlock', 'unsettled')}
                below = [f"{r['shape'].split()[1]} ({100 * r['converged_fraction']:.0f}%)"
                         for r in rnd if r['converged_fraction'] < 1]
                closest = min(r['min_separation'] / (frac * r['d_min']) for r in cell)
                print(f'| {law} | {setting} | {frac:g} | ' + ' | '.join(cols)
                      + f" | {_pct(mean['converged'])} | {_pct(mean['deadlock'])} | "
                      f"{_pct(mean['unsettled'])} | {len(below)} of {len(rnd)}"
                      + (': ' + ', '.join(below) if below else '') + f' | {closest:.4f} |')


def hybrid(path: str) -> None:
    """Print docs/analysis.md's hybrid basin column."""
    rows = _rows(path)
    print('| setting (the virtual phase) | shapes | basin: shapes at 100 % | worst | '
          'incorrect |')
    print('|---|---|---|---|---|')
    for paper in (True, False):
        for setting in ('base', 'recommended'):
            cell = [r for r in rows if (r['shape'] == 'config') == paper
                    and ((r.get('alpha') == 'recommended') == (setting == 'recommended'))]
            if not cell:
                continue
            full = sum(1 for r in cell if r['converged_fraction'] >= 1)
            worst = min(cell, key=lambda r: r['converged_fraction'])
            what = ('agent 4, alpha 1' if setting == 'base' else 'recommended agent and alpha')
            print(f"| {'paper example' if paper else 'random shapes'}, hybrid ({what}) | "
                  f'{len(cell)} | {full} of {len(cell)} | '
                  f"{_pct(worst['converged_fraction'])} | "
                  f"{sum(r['incorrect_fraction'] for r in cell) / len(cell):.4f} |")


def main() -> int:
    """Dispatch."""
    if len(sys.argv) != 3 or sys.argv[1] not in ('safety', 'hybrid'):
        print(__doc__.splitlines()[3], file=sys.stderr)
        return 2
    {'safety': safety, 'hybrid': hybrid}[sys.argv[1]](sys.argv[2])
    return 0


if __name__ == '__main__':
    sys.exit(main())
