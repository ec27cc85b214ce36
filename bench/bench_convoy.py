"""
What the robots' law's failed arrival starts are: convoys or stops.

    python3 bench/bench_convoy.py [--escape orbit|pass] [--shapes "random 16,random 18"]
                                  [--then orbit,none]

config/sweeps/arrival.yaml's cells of the lifted law with ``preconditioner: jacobi`` and the
given escape (single integrators and unicycles, D = 0.25 and 0.75 d_min): every sample of
each cell is classified as the sweep does (the same tasks, ``sweeptasks.run_task``); each one
that did not converge is run again from its start in the centralised model
(``core.model.simulate``, 20 T_opt), and its last 50 steps are printed: the held pairs, each
controlled point's speed against the robots' limit, how far the four velocities are from
one rigid translation, and each agent's descent rate ``-grad_i V . v_i`` of the gradient
potential (the agent whose escape changed its command is the one going uphill).  A *convoy*:
every point within 2 % of the robots' top speed (``max_speed``; a unicycle's hand point going
straight) and the velocities within 1 % of it of one translation; *turning*: within 1 % of one
rigid motion (a translation and a turn), not all at the top speed.  ``--then``: each such
start is run again in the model with ``deadlock_then`` set to those escapes.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import json
import os
from types import SimpleNamespace

from k4_formation_agent.core.analysis import time_lower_bound_opt
from k4_formation_agent.core.laws import ControlLaw, centralized_velocity
from k4_formation_agent.core.model import simulate
from k4_formation_agent.core.world import controlled_points
from k4_formation_sim.sweep import plan
from k4_formation_sim.sweepfile import load_sweep, sample_starts
from k4_formation_sim.sweeptasks import _config, run_task
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SWEEP = os.path.join(ROOT, 'config', 'sweeps', 'arrival.yaml')
LAST = 50                                      # the steps the motion is judged over


def _cells(sweep, escape: str, shapes: set[str] | None):
    for cell in sweep.cells:
        v = dict(cell.values)
        if (v.get('control_law') == 'lifted' and v.get('preconditioner') == 'jacobi'
                and (v.get('deadlock_escape') or 'orbit') == escape
                and (shapes is None or cell.shape in shapes)):
            yield cell


def _follow(task, index: int, then: list[str]) -> str:
    """Run sample ``index`` of ``task``'s cell in the model; describe how it ends."""
    cfg = _config(task.params_json)
    spec, sim = cfg.spec, cfg.sim
    robots, theta = sample_starts(cfg, task.box, task.seed, task.shape_index, [index])
    start = controlled_points(robots[0], theta[0], spec.kinematics, spec.hand_offset)
    t_opt = time_lower_bound_opt(spec, start)
    steps = int(task.t_opt_limit * t_opt / sim.dt)
    res = simulate(spec, robots[0], sim.initial_virtual_z, sim.dt, steps, task.tolerance,
                   record=True, headings=theta[0])
    if res.converged:
        return f'converged in the model ({res.steps} steps)'
    tr = res.trajectory
    vel = (tr[-1, :8] - tr[-1 - LAST, :8]).reshape(4, 2) / (LAST * sim.dt)
    top = spec.max_speed                      # a unicycle's hand point, straight ahead
    speed = np.linalg.norm(vel, axis=1)
    rigid = float(np.max(np.linalg.norm(vel - vel.mean(axis=0), axis=1)) / top)
    turning = _rigid_residual(tr[-1 - LAST // 2, :8].reshape(4, 2), vel) / top
    law = spec.with_law(ControlLaw.GRADIENT)
    u, _ = centralized_velocity(tr[-1, :8].reshape(4, 2), 0.0, law.target_d2, None)
    descent = np.einsum('ij,ij->i', u, vel)                   # -grad_i V . v_i [m^4/s]
    convoy = bool(np.all(np.abs(speed / top - 1) < 0.02) and rigid < 0.01)
    kind = ('CONVOY' if convoy else 'stop' if speed.max() < 1e-3 * top
            else 'TURNING' if turning < 0.01 else 'moving')
    held = res.deadlock['pairs'] if res.deadlock else '-'
    line = (f'{kind}: held {held}, speed / top {np.round(speed / top, 3).tolist()}, off one '
            f'translation {rigid:.1e} of top, off one rigid motion {turning:.1e}, '
            f'descent {np.round(descent, 3).tolist()}')
    if then:
        line += '; ' + _escalate(spec, then, robots[0], theta[0], steps, task.tolerance, sim,
                                 t_opt)
    return line


def _escalate(spec, then: list[str], start, headings, steps: int, tolerance: float, sim,
              t_opt: float) -> str:
    """
    Run the start again in the model with ``deadlock_then: then`` (the shipped rule).

    Every agent takes the next escape at the step its watch declares a deadlock, z and the
    law's schedule going on as they are; a deadlock once none is left ends the run.
    """
    res = simulate(replace(spec, deadlock_then=tuple(then)), start, sim.initial_virtual_z,
                   sim.dt, steps, tolerance, headings=headings)
    taken = [f"{s['escape']} at step {s['step']}" for s in res.safety['deadlock_switches']]
    path = ' -> '.join([spec.deadlock_escape] + taken)
    end = (f'converged, {res.steps * sim.dt / t_opt:.2f} T_opt' if res.converged
           else 'deadlock' if res.deadlock else 'not converged')
    return f'with deadlock_then {then}: {path}: {end}'


def _rigid_residual(p: np.ndarray, vel: np.ndarray) -> float:
    """Return how far [m/s] ``vel`` ``(4, 2)`` is from the best rigid motion of ``p``."""
    c = p - p.mean(axis=0)
    a = np.zeros((8, 3))
    a[0::2, 0], a[1::2, 1] = 1.0, 1.0
    a[0::2, 2], a[1::2, 2] = -c[:, 1], c[:, 0]             # omega x (p - centroid)
    fit, *_ = np.linalg.lstsq(a, vel.ravel(), rcond=None)
    return float(np.max(np.linalg.norm((vel.ravel() - a @ fit).reshape(4, 2), axis=1)))


def main() -> None:
    """Classify the cells' samples, follow the failed ones, print one line per sample."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--escape', default='pass', choices=('orbit', 'pass'))
    parser.add_argument('--shapes', help='comma-separated shape names (default: all)')
    parser.add_argument('--then', help='run those starts again with deadlock_then: these '
                        'escapes, e.g. orbit,none (docs/safety.md)')
    args = parser.parse_args()
    then = args.then.split(',') if args.then else []
    sweep = load_sweep(SWEEP)
    shapes = set(args.shapes.split(',')) if args.shapes else None
    cells = list(_cells(sweep, args.escape, shapes))
    failed = 0
    for task in plan(sweep, cells, SimpleNamespace(done={})):     # nothing done yet
        out = run_task(task)
        key = json.loads(task.cell_key)
        for index, outcome in zip(out['indices'], out['outcome']):
            if outcome:
                failed += 1
                kin = json.loads(task.params_json)['kinematics']
                print(f'{key[0]}, {kin}, '
                      f'D {key[2]}, sample {index}: {_follow(task, index, then)}', flush=True)
    print(f'{failed} of {len(cells) * sweep.samples} samples not converged '
          f'({len(cells)} cells, escape {args.escape})')


if __name__ == '__main__':
    main()
