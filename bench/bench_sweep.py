"""
The sweep on one core, on local workers and on a two-"host" cluster: wall times, same tables.

    python3 bench/bench_sweep.py [--samples 100] [--chunk 25] [--shapes 3] [--out DIR]

One sweep (the paper's example and ``--shapes`` random shapes, recommended virtual agent
and alpha, the virtual and gradient laws with the safety filter at D = 0.75 d_min, escape
``orbit``: cells of a second or more of work) run four ways in one session, each into its
own table: serially (``--workers 1``), on an embedded LocalCluster of 1 and of 2 workers, and
on a cluster started as a user would start one on separate hosts (``sweep_scheduler`` and
two ``sweep_worker`` processes talking over TCP on this machine, ``--scheduler``).  Prints the
seconds each spent running its tasks (the sweep's own line: the cells' checks and the
imports, a few seconds, are not in it; the embedded cluster's start is), the speed-up from 1 to 2 workers, the cluster's overhead per task against the
local run, and whether the four tables are equal (every column but the wall time).
"""

from __future__ import annotations

import argparse
import csv
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def sweep_file(folder: str, samples: int, chunk: int, shapes: int) -> str:
    path = os.path.join(folder, 'sweep.yaml')
    with open(path, 'w') as fh:
        yaml.safe_dump({
            'base': os.path.join(ROOT, 'config', 'paper_example.yaml'),
            'shapes': ['config', {'random': shapes, 'seed': 12, 'virtual_agent': 'recommended',
                                  'alpha': 'recommended'}],
            'samples': samples, 'chunk': chunk, 'seed': 0,
            'axes': {'control_law': ['virtual', 'gradient'],
                     'safety_distance': ['0.75 x d_min'], 'deadlock_escape': ['orbit']}}, fh)
    return path


def run(args: list[str]) -> float:
    """Run a sweep; return the seconds it spent running its tasks (checks and imports aside)."""
    proc = subprocess.run([os.path.join(ROOT, 'ros2run.sh'), 'k4_formation_sim', 'sweep',
                           *args], cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr[-2000:])
    return float(proc.stdout.rsplit('(', 1)[1].split()[0])


def table(path: str) -> list[dict]:
    with open(path, newline='') as fh:
        return sorted(({k: v for k, v in r.items() if k != 'wall_time'}
                       for r in csv.DictReader(fh)), key=lambda r: (r['shape'],
                                                                    r['control_law']))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def main() -> int:
    """Run the four ways and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--samples', type=int, default=1000)
    parser.add_argument('--chunk', type=int, default=100)
    parser.add_argument('--shapes', type=int, default=5)
    parser.add_argument('--out', default=tempfile.mkdtemp(prefix='k4_sweep_'))
    args = parser.parse_args()
    sweep = sweep_file(args.out, args.samples, args.chunk, args.shapes)
    cells = 2 * (1 + args.shapes)
    tasks = cells * -(-args.samples // args.chunk)
    walls = {}
    for name, extra in (('serial', ['--workers', '1']),
                        ('embedded, 2 workers', ['--workers', '2'])):
        walls[name] = run([sweep, '--out', os.path.join(args.out, f'{name[0]}.csv'), *extra])
        print(f'{name}: {walls[name]:.1f} s', flush=True)
    # LocalClusters started here (their start-up outside the timing): 1 and 2 workers
    from distributed import LocalCluster   # the same engine the sweep embeds
    from k4_formation_sim.sweep import NO_DASHBOARD
    for n in (1, 2):
        with LocalCluster(n_workers=n, threads_per_worker=1, silence_logs=logging.ERROR,
                          **NO_DASHBOARD) as lc:
            name = f'{n} worker' + ('s' if n > 1 else '')
            walls[name] = run([sweep, '--out', os.path.join(args.out, f'local{n}.csv'),
                               '--scheduler', lc.scheduler_address])
        print(f'{name}: {walls[name]:.1f} s', flush=True)
    port = free_port()
    address = f'tcp://127.0.0.1:{port}'
    exe = os.path.join(ROOT, 'ros2run.sh')
    procs = [subprocess.Popen([exe, 'k4_formation_sim', 'sweep_scheduler', '--port', str(port),
                               '--host', '127.0.0.1'], stdout=subprocess.PIPE, text=True)]
    try:
        while 'listening' not in (line := procs[0].stdout.readline()):
            if not line:
                raise SystemExit('sweep_scheduler did not start')
        procs += [subprocess.Popen([exe, 'k4_formation_sim', 'sweep_worker', address],
                                   stdout=subprocess.DEVNULL) for _ in range(2)]
        time.sleep(3)                     # the workers register (a user waits for this too)
        walls['cluster'] = run([sweep, '--out', os.path.join(args.out, 'cluster.csv'),
                                '--scheduler', address])
        print(f"cluster (scheduler + 2 workers over TCP): {walls['cluster']:.1f} s", flush=True)
    finally:
        for p in procs[::-1]:
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=20)
    tables = {n: table(os.path.join(args.out, f)) for n, f in (
        ('serial', 's.csv'), ('embedded', 'e.csv'), ('1 worker', 'local1.csv'),
        ('2 workers', 'local2.csv'), ('cluster', 'cluster.csv'))}
    same = all(t == tables['serial'] for t in tables.values())
    work = sum(float(r['wall_time']) for r in csv.DictReader(open(os.path.join(args.out,
                                                                             's.csv'))))
    print(f'{cells} cells, {tasks} tasks, {work:.1f} s of work in the tasks '
          f'({work / cells:.2f} s a cell)')
    print(f"speed-up 1 -> 2 workers: {walls['1 worker'] / walls['2 workers']:.2f}x; serial / "
          f"2 workers: {walls['serial'] / walls['2 workers']:.2f}x")
    print(f"cluster overhead per task against the local 2 workers: "
          f"{(walls['cluster'] - walls['2 workers']) / tasks * 1e3:.0f} ms")
    print(f'tables equal (all columns but the wall time): {same}')
    return 0 if same else 1


if __name__ == '__main__':
    sys.exit(main())
