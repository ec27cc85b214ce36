"""Benchmark of floods (not a test): lockstep wall time against the rate of junk messages.

    .venv/bin/python bench/bench_flood.py [--rates 1000 2000 4000 8000 0] [--repeat 3]

For each rate, ``bench/flood.py`` floods every input topic (measurements, cmd_vel, virtual_z)
from one process while ``run_formation.sh`` runs the paper example in lockstep on the same
domain for 1500 steps (tolerance 0: long enough, about 2 s, for the flooder to be discovered
well within the run).  Prints the median wall time of the run over ``--repeat`` runs, its ratio to the clean
run's, the messages the simulator rejected, whether every trajectory still equals the
centralised model, and the re-sends over all runs (a lockstep step is re-sent only after
``resend_period`` without progress: a genuine message lost, e.g. to a reader history that
overflowed).  The agents' rejections are in their logs, not counted here.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


STEPS = 1500


def run(rate: float | None, domain: int, folder: str, cfg: str) -> dict:
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    flood = None
    if rate is not None:
        flood = subprocess.Popen([sys.executable, os.path.join(ROOT, 'bench', 'flood.py'),
                                  '--rate', str(rate), '--seconds', '120'], env=env,
                                 stderr=subprocess.DEVNULL)
        time.sleep(2.0)          # the flood is under way before the run starts
    summary = os.path.join(folder, 'summary.json')
    try:
        subprocess.run([os.path.join(ROOT, 'run_formation.sh'), '--config', cfg,
                        '--domain-id', str(domain), '--summary', summary, '--timeout', '60'],
                       env=env, cwd=ROOT,
                       capture_output=True, timeout=180)
    finally:
        if flood is not None:
            flood.terminate()
            flood.wait(timeout=30)
    s = json.load(open(summary))
    traj = np.loadtxt(summary.replace('.json', '_trajectory.csv'), delimiter=',', skiprows=1)
    return {'wall': s['wall_time'], 'steps': s['steps'], 'rejected': s['rejected_messages'],
            'traj': traj, 'resends': s['resends']}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rates', type=float, nargs='+', default=[1000, 2000, 4000, 8000, 0])
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--domain', type=int, default=150)
    args = parser.parse_args()
    import yaml
    from k4_formation_agent.core.checks import load
    from k4_formation_agent.core.rosyaml import load_yaml
    from k4_formation_agent.core.model import simulate
    folder = os.path.join(ROOT, 'log', 'bench_flood')
    os.makedirs(folder, exist_ok=True)
    params = {**load_yaml(os.path.join(ROOT, 'config', 'paper_example.yaml')),
              'convergence_tolerance': 0.0, 'max_steps': STEPS}
    path = os.path.join(folder, 'cfg.yaml')
    with open(path, 'w') as fh:
        yaml.safe_dump({'/**': {'ros__parameters': params}}, fh)
    cfg = load(path)
    ref = simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z, cfg.sim.dt,
                   cfg.sim.max_steps, 0.0, record=True)
    clean = [run(None, args.domain, folder, path) for _ in range(args.repeat)]
    t_clean = float(np.median([r['wall'] for r in clean]))
    print(f"{'flood [msg/s]':>14}{'wall [s]':>10}{'x clean':>9}{'rejected':>10}"
          f"{'steps':>7}{'== model':>10}{'resends':>9}")
    print(f"{'none':>14}{t_clean:>10.3f}{1.0:>9.2f}{0:>10}{clean[0]['steps']:>7}{'':>10}"
          f"{sum(r['resends'] for r in clean):>9}")
    for rate in args.rates:
        rs = [run(rate, args.domain, folder, path) for _ in range(args.repeat)]
        wall = float(np.median([r['wall'] for r in rs]))
        equal = all(r['traj'].shape[0] == ref.steps + 1 and np.max(
            np.abs(r['traj'][:, 2:11] - ref.trajectory[:, :9])) <= 1e-6 for r in rs)
        label = 'flat out' if rate == 0 else f'{rate:g}'
        print(f"{label:>14}{wall:>10.3f}{wall / t_clean:>9.2f}"
              f"{int(np.median([r['rejected'] for r in rs])):>10}{rs[0]['steps']:>7}"
              f"{str(equal):>10}{sum(r['resends'] for r in rs):>9}", flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
