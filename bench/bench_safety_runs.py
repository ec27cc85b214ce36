"""
How close pairs come against the safety distance where the discrete-time argument stops.

    python3 bench/bench_safety_runs.py [--starts 300] [--realtime]

1. Unicycles (Euler on x, y, theta moves the hand point as a single integrator only to first
   order): the centralised model from random starts with every pair of hand points at least
   D apart, the paper's example and the safe example's robots (hand offset 0.05 m, 0.22 m/s,
   2.8 rad/s), D = 0.4 m, at dt 0.01 and 0.05 s: the smallest hand-point distance over all
   runs and steps, relative to D.
2. With ``--realtime``: the paper's safe example through ``run_formation.sh --realtime``
   (five processes, 100 Hz) with measurement noise and delay, from the random start whose
   hand points came closest in 1. (the configured start never brings a pair near D): the
   run's ``min_separation`` against D, and the centres' ``min_robot_separation``.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import json
import os
import subprocess
import sys
import tempfile

from k4_formation_agent.core.checks import load
from k4_formation_agent.core.model import step
from k4_formation_agent.core.separation import pair_distances
from k4_formation_agent.core.world import controlled_points
import numpy as np
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAFE = os.path.join(ROOT, 'config', 'paper_example_safe.yaml')


def unicycle_violation(starts: int, dt: float, steps: int) -> tuple[float, float, tuple]:
    """
    Return (smallest hand-point distance / D, smallest centre distance [m], worst start).

    Over all runs and steps; the worst start ``(centres (4, 2), headings (4,))`` is the one
    whose hand points came closest (the real-time runs start there).
    """
    spec = load(SAFE).spec
    if spec.safety_gain * dt > 1:
        spec = replace(spec, safety_gain=1.0 / dt)
    d = spec.safety_distance
    rng = np.random.default_rng(1)
    robots, theta = [], []
    while len(robots) < starts:
        p = rng.uniform(-3, 3, (4, 2))
        th = rng.uniform(-np.pi, np.pi, 4)
        if np.min(pair_distances(controlled_points(p, th, spec.kinematics,
                                                   spec.hand_offset))) >= d:
            robots.append(p)
            theta.append(th)
    p, th, z = np.array(robots), np.array(theta), np.ones(starts)
    first = (p.copy(), th.copy())
    per_start = np.full(starts, np.inf)
    centres = np.inf
    for _ in range(steps):
        out = step(spec, p, th, z, dt)
        p, th, z = out.robots, out.theta, out.z
        h = controlled_points(p, th, spec.kinematics, spec.hand_offset)
        per_start = np.minimum(per_start, np.min(pair_distances(h), axis=-1))
        centres = min(centres, float(np.min(pair_distances(p))))
    k = int(np.argmin(per_start))
    return float(per_start[k]) / d, centres, (first[0][k], first[1][k])


def realtime_run(noise: float, delay: float, folder: str, start) -> dict:
    """Run the safe example in real time with noise and delay from ``start``; the summary."""
    with open(SAFE) as fh:
        doc = yaml.safe_load(fh)
    params = doc['/**']['ros__parameters']
    params.update(lockstep=False, measurement_noise=noise, measurement_delay=delay,
                  measurement_jitter=delay / 2, max_steps=6000,
                  initial_positions=[float(x) for x in start[0].ravel()],
                  headings=[float(x) for x in start[1]])
    cfg = os.path.join(folder, f'rt_{noise}_{delay}.yaml')
    with open(cfg, 'w') as fh:
        yaml.safe_dump(doc, fh)
    summary = os.path.join(folder, f'rt_{noise}_{delay}.json')
    subprocess.run([os.path.join(ROOT, 'run_formation.sh'), '--config', cfg, '--summary',
                    summary, '--no-trajectory', '--timeout', '120'], cwd=ROOT,
                   capture_output=True, text=True, timeout=200)
    with open(summary) as fh:
        return json.load(fh)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--starts', type=int, default=300)
    parser.add_argument('--realtime', action='store_true')
    args = parser.parse_args()
    worst = None
    for dt, steps in ((0.01, 4000), (0.025, 1600)):
        ratio, centres, start = unicycle_violation(args.starts, dt, steps)
        worst = worst or start
        print(f'unicycles, dt {dt:g} s, {args.starts} starts x {steps} steps: closest hand '
              f'points {ratio:.5f} D, closest centres {centres:.4f} m', flush=True)
    if args.realtime:
        with tempfile.TemporaryDirectory() as folder:
            for noise, delay in ((0.0, 0.0), (0.001, 0.0), (0.003, 0.0), (0.0, 0.02),
                                 (0.0, 0.05), (0.003, 0.05)):
                s = realtime_run(noise, delay, folder, worst)
                d = s['safety_distance']
                print(f"real time, noise {noise:g} x size, delay {delay:g} s: "
                      f"{'converged' if s['converged'] else 'NOT converged'}, closest hand "
                      f"points {s['min_separation'] / d:.4f} D, centres "
                      f"{s.get('min_robot_separation', float('nan')):.4f} m, filter active "
                      f"{s['safety_active_steps']} steps, infeasible "
                      f"{s['safety_infeasible_steps']}", flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
