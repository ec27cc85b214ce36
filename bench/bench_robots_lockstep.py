"""
A handful of the realistic-robot table's runs through the five processes, against the model.

    python3 bench/bench_robots_lockstep.py [--starts 3] [--shapes config,random 1]

config/sweeps/robots.yaml's cells of the robots' law (lifted, ``preconditioner: jacobi``,
``deadlock_escape: pass``: the robots' example's): the first ``--starts`` samples of each
named shape, exactly the starts the sweep's table ran (``sample_starts``: the same seed,
shape and index).  Each goes through ``run_formation.sh --lockstep`` (the simulator and four
agent processes, DDS between them) and through the centralised model
(``core.model.simulate``) with the same step limit (20 T_opt).  Printed per run: T_opt, the steps of both, T / T_opt, the largest difference
of the recorded trajectories (positions and z) and the closest approach / D.  Needs the
workspace built (``./ros2run.sh`` does it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile

from k4_formation_agent.core.analysis import time_lower_bound_opt
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.model import simulate
from k4_formation_agent.core.world import controlled_points
from k4_formation_sim.sweepfile import load_sweep, sample_starts
import numpy as np
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SWEEP = os.path.join(ROOT, 'config', 'sweeps', 'robots.yaml')


def _cell(sweep, shape: str):
    """The sweep's cell of ``shape`` with the robots' law: lifted, the metric, ``pass``."""
    for cell in sweep.cells:
        values = dict(cell.values)
        if (cell.shape == shape and values.get('control_law') == 'lifted'
                and values.get('preconditioner') == 'jacobi'
                and values.get('deadlock_escape') == 'pass'):
            return cell
    raise SystemExit(f"bench_robots_lockstep: no cell of shape {shape!r} with the robots' law")


def _lockstep(params: dict, folder: str, name: str, timeout: float) -> tuple[dict, np.ndarray]:
    """Run the five processes in lockstep; return the summary and the trajectory rows."""
    path = os.path.join(folder, f'{name}.yaml')
    with open(path, 'w') as fh:
        yaml.safe_dump({'/**': {'ros__parameters': params}}, fh)
    summary = os.path.join(folder, f'{name}.json')
    traj = os.path.join(folder, f'{name}.csv')
    subprocess.run([os.path.join(ROOT, 'run_formation.sh'), '--config', path, '--lockstep',
                    '--summary', summary, '--trajectory', traj, '--timeout', str(timeout)],
                   cwd=ROOT, capture_output=True, text=True, timeout=timeout + 60)
    with open(summary) as fh:
        return json.load(fh), np.loadtxt(traj, delimiter=',', skiprows=1, ndmin=2)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--starts', type=int, default=3)
    parser.add_argument('--shapes', default='config,random 1')
    args = parser.parse_args()
    sweep = load_sweep(SWEEP)
    print('| shape | start | T_opt [s] | model steps | lockstep steps | T / T_opt | '
          'max trajectory difference [m] | closest / D |')
    print('|---|---|---|---|---|---|---|---|')
    with tempfile.TemporaryDirectory() as folder:
        for shape in args.shapes.split(','):
            cell = _cell(sweep, shape.strip())
            cfg = parse(cell.params, positions_required=False)
            robots, headings = sample_starts(cfg, sweep.box, sweep.seed, cell.shape_index,
                                             range(args.starts))
            for i, (p0, th) in enumerate(zip(robots, headings)):
                spec, sim = cfg.spec, cfg.sim
                t_opt = time_lower_bound_opt(spec, controlled_points(
                    p0, th, spec.kinematics, spec.hand_offset))
                steps = min(sim.max_steps, int(math.ceil(sweep.t_opt_limit * t_opt / sim.dt)))
                ref = simulate(spec, p0, sim.initial_virtual_z, sim.dt, steps, cell.tolerance,
                               record=True, headings=th)
                params = {**cell.params, 'initial_positions': [float(x) for x in p0.ravel()],
                          'headings': [float(x) for x in th], 'max_steps': steps,
                          'convergence_tolerance': cell.tolerance, 'lockstep': True}
                s, rows = _lockstep(params, folder, f'run{cell.shape_index}_{i}',
                                    timeout=max(120.0, steps / 50))
                n = min(len(rows), len(ref.trajectory))
                diff = float(np.max(np.abs(rows[:n, 2:11] - ref.trajectory[:n, :9])))
                ratio = s.get('time_over_t_opt')
                print(f"| {shape.strip()} | {i} | {t_opt:.3g} | {ref.steps} | {s['steps']} | "
                      + (f'{ratio:.3f}' if ratio is not None else 'not converged')
                      + f" | {diff:.2e} | {s['min_separation'] / spec.safety_distance:.4f} |")
    return 0


if __name__ == '__main__':
    sys.exit(main())
