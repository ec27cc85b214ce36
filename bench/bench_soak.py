"""Soak benchmark (not a test): a long real-time run with loss and noise; memory and lateness.

    .venv/bin/python bench/bench_soak.py [--minutes 30] [--trajectory] [--json OUT]

Runs the paper example in real time at 100 Hz for ``--minutes`` (tolerance 0, so it never
stops early) with 10 % of the measurement messages dropped and measurement noise 0.001 x the
formation's size, through ``run_formation.sh`` (``--no-trajectory`` unless ``--trajectory``:
then the rows stream to a CSV, which must not grow the simulator either).  Samples the
resident memory (VmRSS) of every process of the run (the five nodes, the script and its
``tee``) every 5 s and prints, per process, the first and the last minute and the slope of a
least-squares line through the samples after the first two minutes (warm-up: allocator
arenas, DDS history caches filling), in MB per hour; the goal is below 1 MB/h for every
process.  Also the simulator's tick lateness (p99) in the first and the last minute and the
rejected and dropped message counts.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import uuid

import numpy as np
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _nodes(tag: str) -> dict[int, str]:
    """pid -> role of the run's node processes (found by their environment tag)."""
    out = {}
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            with open(f'/proc/{pid}/environ', 'rb') as fh:
                if f'K4_SOAK_TAG={tag}'.encode() not in fh.read().split(b'\0'):
                    continue
            with open(f'/proc/{pid}/cmdline', 'rb') as fh:
                cmd = fh.read().split(b'\0')
        except OSError:
            continue
        text = b' '.join(cmd).decode(errors='replace')
        if b'python' not in cmd[0]:
            if cmd[0].endswith(b'tee'):
                out[int(pid)] = 'tee'
            elif 'run_formation.sh' in text and 'bash' in cmd[0].decode(errors='replace'):
                out.setdefault(int(pid), 'script')
            continue             # subshells, sleep
        if 'agent_id:=' in text:
            out[int(pid)] = 'agent_' + text.split('agent_id:=')[1].split()[0]
        elif '/simulator' in text.split(' --ros-args')[0]:
            out[int(pid)] = 'simulator'
    return out


def _rss_kb(pid: int) -> int | None:
    try:
        with open(f'/proc/{pid}/status') as fh:
            for line in fh:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--minutes', type=float, default=30.0)
    parser.add_argument('--trajectory', action='store_true',
                        help='stream the trajectory to a CSV (default: --no-trajectory)')
    parser.add_argument('--json', help='write the figures here')
    args = parser.parse_args()
    sys.path.insert(0, ROOT)
    from k4_formation_agent.core.rosyaml import load_yaml
    folder = os.path.join(ROOT, 'log', 'bench_soak')
    os.makedirs(folder, exist_ok=True)
    steps = int(args.minutes * 60 * 100)
    params = {**load_yaml(os.path.join(ROOT, 'config', 'paper_example.yaml')),
              'lockstep': False, 'rate_hz': 100.0, 'convergence_tolerance': 0.0,
              'max_steps': steps, 'measurement_drop': 0.1, 'measurement_noise': 0.001}
    cfg = os.path.join(folder, 'soak.yaml')
    with open(cfg, 'w') as fh:
        yaml.safe_dump({'/**': {'ros__parameters': params}}, fh)
    tag = uuid.uuid4().hex
    summary = os.path.join(folder, 'summary.json')
    env = {**os.environ, 'K4_SOAK_TAG': tag}
    env.pop('ROS_DOMAIN_ID', None)
    traj = ['--trajectory', os.path.join(folder, 'soak.csv')] if args.trajectory else [
        '--no-trajectory']
    proc = subprocess.Popen([os.path.join(ROOT, 'run_formation.sh'), '--config', cfg,
                             '--summary', summary, *traj,
                             '--timeout', str(int(args.minutes * 60 + 120))],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=open(os.path.join(folder, 'run.err'), 'w'))
    samples: list[tuple[float, dict[str, int]]] = []
    t0 = None
    while proc.poll() is None:
        nodes = _nodes(tag)
        if sum(1 for r in nodes.values() if r.startswith(('agent', 'sim'))) == 5:
            if t0 is None:
                t0 = time.monotonic()
            rss = {role: _rss_kb(pid) for pid, role in nodes.items()}
            samples.append((time.monotonic() - t0, {k: v for k, v in rss.items() if v}))
        time.sleep(5.0 if t0 is not None else 0.2)
    s = json.load(open(summary))
    total = samples[-1][0] if samples else 0.0
    first = [r for t, r in samples if t <= 60.0]
    last = [r for t, r in samples if t >= total - 60.0]
    print(f"soak: {s['steps']} steps in {s['wall_time']:.0f} s wall, achieved "
          f"{s.get('achieved_rate_hz', 0):.1f} Hz; rejected {s['rejected_messages']}, "
          f"dropped {s['dropped_measurements']} measurement messages")
    print(f"tick lateness p99 (against the schedule anchored at the first tick): first minute "
          f"{s.get('tick_lateness_first_minute_p99_ms', 0):.2f} ms, last minute "
          f"{s.get('tick_lateness_last_minute_p99_ms', 0):.2f} ms; whole run p50 "
          f"{s['tick_lateness_p50_ms']:.2f} ms, p99 {s['tick_lateness_p99_ms']:.2f} ms; "
          f"ticks skipped (behind schedule at the end): {s.get('ticks_behind_schedule')}")
    print(f"tick interval p99 (period 10 ms): first minute "
          f"{s.get('tick_interval_first_minute_p99_ms', 0):.2f} ms, last minute "
          f"{s.get('tick_interval_last_minute_p99_ms', 0):.2f} ms")
    print(f"{'process':<12}{'RSS first min [MB]':>20}{'RSS last min [MB]':>20}"
          f"{'growth [MB]':>13}{'slope [MB/h]':>14}")
    figures = {}
    for role in sorted({k for _, r in samples for k in r}):
        a = max(r.get(role, 0) for r in first) / 1024
        b = max(r.get(role, 0) for r in last) / 1024
        pts = np.array([(t, r[role] / 1024) for t, r in samples if role in r and t >= 120.0])
        slope = float(np.polyfit(pts[:, 0], pts[:, 1], 1)[0] * 3600) if len(pts) > 2 else 0.0
        figures[role] = {'first_minute_mb': a, 'last_minute_mb': b, 'slope_mb_per_h': slope}
        print(f'{role:<12}{a:>20.1f}{b:>20.1f}{b - a:>+13.2f}{slope:>+14.2f}')
    worst = max(figures.items(), key=lambda kv: kv[1]['slope_mb_per_h'])
    print(f"largest slope: {worst[0]} {worst[1]['slope_mb_per_h']:+.2f} MB/h (goal < 1 MB/h)")
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump({'minutes': args.minutes, 'summary': s, 'processes': figures,
                       'samples': samples}, fh, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
