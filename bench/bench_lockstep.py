"""Benchmark of the distributed system (not a test): prints ratios measured in one run.

    ./ros2run.sh does the set-up; run as:  .venv/bin/python bench/bench_lockstep.py
    (or: source scripts/k4env.sh && k4_setup && python3 bench/bench_lockstep.py)

1. The rclpy ping-pong round trip between two processes (bench/pingpong.py).
2. Lockstep: the step period of the five-process system (simulator + four agents), from two
   runs of different length so start-up cancels, and the CPU each process spends per step.
   Targets: step period <= 1.5 x the round trip, and <= 1.2 x its floor (the CPU per step
   over the cores: what the cores could give if nothing waited).
3. Real time: for increasing rate_hz, the achieved rate, the p50 and p99 lateness of the
   simulator's loop against its schedule and the ticks it fell behind; the highest rate held
   with p99 < 5 ms.  The ladder runs at ``realtime_priority`` 10 (the simulator's loop at
   SCHED_FIFO where permitted); 400 Hz once more at normal scheduling, the default (and the
   only setting of the commits before it).
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time

import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

import pingpong  # noqa: E402
from k4_formation_msgs_py.isolation import LOCALHOST_ENV, claim_domain_id  # noqa: E402

PAPER = os.path.join(ROOT, 'config', 'paper_example.yaml')
#: The real-time ladder's realtime_priority (docs/running.md).
PRIORITY = 10


def exe(pkg: str, name: str) -> str:
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(':'):
        path = os.path.join(prefix, 'lib', pkg, name)
        if os.access(path, os.X_OK):
            return path
    raise SystemExit(f'{pkg}/{name} not found: source install/setup.bash first')


def run_system(overrides: dict, timeout: float = 300.0) -> tuple[dict, dict]:
    """Run sim + 4 agents as processes; return (summary, CPU seconds per process)."""
    with open(PAPER) as fh:
        doc = yaml.safe_load(fh)
    doc['/**']['ros__parameters'].update(overrides)
    tmp = tempfile.mkdtemp(prefix='k4_bench_')
    cfg = os.path.join(tmp, 'cfg.yaml')
    summary = os.path.join(tmp, 'summary.json')
    with open(cfg, 'w') as fh:
        yaml.safe_dump(doc, fh)
    agents = [subprocess.Popen([exe('k4_formation_agent', 'agent'), '--ros-args', '-r',
                                f'__ns:=/agent_{i}', '-p', f'agent_id:={i}',
                                '--params-file', cfg], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL) for i in range(1, 5)]
    sim = subprocess.Popen([exe('k4_formation_sim', 'simulator'), '--ros-args', '--params-file',
                            cfg, '-p', f'summary_file:={summary}', '-p', 'progress_period:=0.0'],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    cpu = {}
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pid, _, usage = os.wait4(sim.pid, os.WNOHANG)
        if pid:
            cpu['simulator'] = usage.ru_utime + usage.ru_stime
            break
        time.sleep(0.05)
    else:
        sim.kill()
        raise SystemExit('simulator did not finish')
    for name, proc in [(f'agent_{i}', a) for i, a in enumerate(agents, 1)]:
        proc.send_signal(signal.SIGINT)
        _, _, usage = os.wait4(proc.pid, 0)
        cpu[name] = usage.ru_utime + usage.ru_stime
    with open(summary) as fh:
        return json.load(fh), cpu


def main() -> int:
    lease = claim_domain_id()
    os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
    os.environ.update(LOCALHOST_ENV)
    print(f'# k4_formation benchmark ({os.cpu_count()} cores, domain {lease.domain_id})')
    rtt = statistics.median(pingpong.measure(2000))
    rtt_raw = statistics.median(pingpong.measure(2000, raw=True))
    print(f'ping-pong round trip (2 processes): median {rtt * 1e3:.3f} ms with rosidl '
          f'messages, {rtt_raw * 1e3:.3f} ms with serialized ones (as the control loop)')

    short_steps, long_steps = 1000, 4000
    runs = {}
    for steps in (short_steps, long_steps):
        runs[steps] = run_system({'convergence_tolerance': 0.0, 'max_steps': steps})
    (s1, c1), (s2, c2) = runs[short_steps], runs[long_steps]
    period = (s2['wall_time'] - s1['wall_time']) / (long_steps - short_steps)
    print(f'lockstep step period (5 processes): {period * 1e3:.3f} ms '
          f'({1 / period:.0f} steps/s)')
    print(f'ratio step period / round trip: {period / rtt:.2f} (rosidl), '
          f'{period / rtt_raw:.2f} (serialized)  (target <= 1.5)')
    per_step = {k: (c2[k] - c1[k]) / (long_steps - short_steps) for k in c1}
    total = sum(per_step.values())
    print('CPU per lockstep step [ms]: ' + ', '.join(f'{k} {v * 1e3:.3f}'
                                                     for k, v in per_step.items())
          + f'; total {total * 1e3:.3f} ms over {os.cpu_count()} cores '
          f'= floor {total / os.cpu_count() * 1e3:.3f} ms/step')
    print(f'ratio step period / floor: {period / (total / os.cpu_count()):.3f}  (target <= 1.2)')

    best = None
    # behind: ticks the timer skipped (each adds a period to every later tick's lateness)
    print('real time: rate_hz  achieved_hz  p50_ms  p99_ms  behind')
    for rate in (100, 200, 400, 600, 800, 1000):
        s, _ = run_system({'lockstep': False, 'rate_hz': float(rate), 'dt': 0.001,
                           'convergence_tolerance': 0.0, 'max_steps': int(rate * 3),
                           'realtime_priority': PRIORITY})
        ok = s.get('tick_lateness_p99_ms', 1e9) < 5.0 and s['achieved_rate_hz'] > 0.95 * rate
        print(f'           {rate:7d}  {s["achieved_rate_hz"]:11.1f}  '
              f'{s["tick_lateness_p50_ms"]:6.2f}  {s["tick_lateness_p99_ms"]:6.2f}  '
              f'{s.get("ticks_behind_schedule", 0):6d}'
              + ('' if ok else '   (not held)'))
        if ok:
            best = rate
        fifo = s.get('realtime_priority', 0)
    print(f'highest rate_hz held with p99 lateness < 5 ms: {best}')
    # the ladder ran at realtime_priority PRIORITY (the simulator's loop at SCHED_FIFO where
    # permitted); 400 Hz again at normal scheduling (the default, and commits before it)
    s, _ = run_system({'lockstep': False, 'rate_hz': 400.0, 'dt': 0.001,
                       'convergence_tolerance': 0.0, 'max_steps': 1200,
                       'realtime_priority': 0})
    print((f'the ladder ran at SCHED_FIFO {fifo}' if fifo else 'the ladder ran at normal '
           'scheduling (SCHED_FIFO not permitted here)') + '; 400 Hz at normal scheduling '
          f'(realtime_priority: 0, the default): p50 {s["tick_lateness_p50_ms"]:.2f} ms, p99 '
          f'{s["tick_lateness_p99_ms"]:.2f} ms, {s.get("ticks_behind_schedule", 0)} behind')
    lease.release()
    return 0


if __name__ == '__main__':
    sys.exit(main())
