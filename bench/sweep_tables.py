"""
The docs' tables from sweep tables (``sweep ... --out TABLE.csv``).

    python3 bench/sweep_tables.py safety TABLE.csv      # docs/safety.md's basin table
    python3 bench/sweep_tables.py hybrid TABLE.csv      # docs/analysis.md's hybrid basin
    python3 bench/sweep_tables.py arrival TABLE.csv     # docs/safety.md's arrival table
    python3 bench/sweep_tables.py robots TABLE.csv      # docs/safety.md's robot table
    python3 bench/sweep_tables.py physics TABLE.csv     # docs/physics.md's contacts table

``safety``: config/sweeps/safety.yaml's table: per law, setting (no filter, or the filter
with each escape) and D / d_min, the paper's outcome fractions, the random shapes' means, the
shapes below 100 % and the closest approach relative to D (without the filter: against each
D the filter rows use).  ``hybrid``: config/sweeps/hybrid_basin.yaml's: per setting of the
virtual phase, the shapes at 100 % and the worst.  ``arrival``: config/sweeps/arrival.yaml's:
per law, robot, gains and D / d_min over every shape, the outcome fractions (pooled), the
cells (shapes) at 100 %, T / T_opt of the converged samples (the median cell's and the
worst cell's median and 90th percentile, the largest) and the closest approach / D.
``robots``: config/sweeps/robots.yaml's: the same columns per law and gains (D = 0.4 m).
"""

from __future__ import annotations

import csv
import json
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
    present = {r['control_law'] for r in rows}     # a sweep of some of the laws: their rows
    for law in [law for law in ('virtual', 'gradient', 'hybrid') if law in present]:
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


def _median(xs: list[float]) -> float:
    xs = sorted(xs)
    n = len(xs)
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])


def _timed_row(cell: list[dict], safety_distance: float | None = None) -> str:
    """The outcome, T / T_opt and closest-approach columns of one table row (a list of cells)."""
    mean = {k: sum(r[f'{k}_fraction'] for r in cell) / len(cell)
            for k in ('converged', 'unsettled', 'deadlock')}
    full = sum(1 for r in cell if r['converged_fraction'] >= 1)
    timed = [r for r in cell if isinstance(r['t_over_t_opt_median'], float)]
    med = [r['t_over_t_opt_median'] for r in timed]
    p90 = [r['t_over_t_opt_p90'] for r in timed]
    top = max((r['t_over_t_opt_max'] for r in timed), default=float('nan'))
    closest = min(r['min_separation'] / (safety_distance or r['_d']) for r in cell)
    return (f"{_pct(mean['converged'])} | {_pct(mean['unsettled'])} | "
            f"{_pct(mean['deadlock'])} | {full} of {len(cell)} | "
            f'{_median(med):.2f}, {max(med):.2f} | '
            f'{_median(p90):.2f}, {max(p90):.2f} | {top:.2f} | {closest:.4f} |')


def _header(rows: list[dict], first: str) -> None:
    print(f"{len(set(r['shape'] for r in rows))} shapes, {int(rows[0]['samples'])} samples "
          f"per cell, {sum(r['wall_time'] for r in rows) / 60:.1f} CPU-minutes in the tasks")
    print(f'| law | {first}converged | unsettled | deadlock | shapes at 100 % | '
          'T/T_opt median: median cell, worst | p90: median cell, worst | max | closest / D |')
    print('|---|' + '---|' * (first.count('|') + 8))


def _gains(r: dict) -> str:
    """
    The gains column: each agent's block Jacobi metric, analyze's per-agent gains, or one.

    Then the escape where it is not the default ``orbit`` (``jacobi, pass``: the robots' law
    before the aligned one), and ``deadlock_then``'s escapes (``then orbit, none``).
    """
    base = ('jacobi' if r.get('preconditioner') == 'jacobi' else
            'recommended' if r.get('agent_gains') == 'recommended' else 'one')
    escape = r.get('deadlock_escape') or 'orbit'
    label = base if escape == 'orbit' else f'{base}, {escape}'
    then = json.loads(r['deadlock_then']) if r.get('deadlock_then') else []
    return label + (f", then {', '.join(then)}" if then else '')


GAINS = ('one', 'recommended', 'jacobi', 'jacobi, pass')


def _labels(rows: list[dict]) -> list[str]:
    """The gains column's values in the table's order: :data:`GAINS`, then the others."""
    seen = dict.fromkeys(_gains(r) for r in rows)
    return [g for g in GAINS if g in seen] + [g for g in seen if g not in GAINS]


def arrival(path: str) -> None:
    """Print docs/safety.md's arrival table."""
    rows = _rows(path)
    _header(rows, 'robots | gains | D / d_min | ')
    laws = list(dict.fromkeys(r['control_law'] for r in rows))
    fracs = sorted({float(r['safety_distance'].split()[0]) for r in rows})   # 'K x d_min'
    for kin in dict.fromkeys(r['kinematics'] for r in rows):
        for gains in _labels(rows):
            for law in laws:
                for frac in fracs:
                    cell = [{**r, '_d': frac * r['d_min']} for r in rows
                            if r['kinematics'] == kin and r['control_law'] == law
                            and r['safety_distance'] == f'{frac:g} x d_min'
                            and _gains(r) == gains]
                    if not cell:
                        continue
                    robot = ('single integrator' if kin == 'single_integrator' else kin) + \
                        f" {cell[0]['max_speed']:g} m/s"
                    print(f'| {law} | {robot} | {gains} | {frac:g} | ' + _timed_row(cell))


def robots(path: str, safety_distance: float = 0.4) -> None:
    """Print docs/safety.md's realistic-robot table (config/sweeps/robots.yaml: D = 0.4 m)."""
    rows = _rows(path)
    _header(rows, 'gains | ')
    for gains in _labels(rows):
        for law in dict.fromkeys(r['control_law'] for r in rows):
            cell = [r for r in rows if r['control_law'] == law and _gains(r) == gains]
            if cell:
                print(f'| {law} | {gains} | ' + _timed_row(cell, safety_distance))


def physics(path: str) -> None:
    """Print docs/physics.md's contacts table (config/sweeps/physics_contacts.yaml)."""
    rows = _rows(path)
    print('| safety filter | runs | converged | runs with a contact | closest hand points [m] '
          '| median steps | T/T_opt median, p90 | CPU minutes |')
    print('|---|---|---|---|---|---|---|---|')
    for r in rows:
        d = r['safety_distance']
        print(f"| {'off' if not d else f'D = {d:g} m'} | {int(r['samples'])} | "
              f"{_pct(r['converged_fraction'])} | {int(r['contact_runs'])} | "
              f"{r['min_separation']:.3f} | {r['median_steps']:.0f} | "
              f"{r['t_over_t_opt_median']:.2f}, {r['t_over_t_opt_p90']:.2f} | "
              f"{r['wall_time'] / 60:.1f} |")


def main() -> int:
    """Dispatch."""
    tables = {'safety': safety, 'hybrid': hybrid, 'arrival': arrival, 'robots': robots,
              'physics': physics}
    if len(sys.argv) != 3 or sys.argv[1] not in tables:
        print(__doc__.splitlines()[3], file=sys.stderr)
        return 2
    tables[sys.argv[1]](sys.argv[2])
    return 0


if __name__ == '__main__':
    sys.exit(main())
