"""Real-time measurements over a lossy link: reliable depth 10 against best effort depth 1.

Two network namespaces ('hosts') joined by a veth pair: the simulator on one, the four agents
on the other, real-time mode at 100 Hz.  netem drops (and delays) packets on the simulator's
side only, i.e. on the measurements' way to the agents, so the commands are unaffected.  For
each loss rate the run is made twice, with the agents' measurement subscriptions reliable
(depth 10, the default) and best effort (depth 1, through QoS overrides in the params file).
Printed: converged, steps, wall time, and the ratio of steps best-effort / reliable.

Needs root and iproute2 (ip, tc); run from the repository with the workspace sourced:
    python3 bench/bench_qos_loss.py [--loss 0 10 30] [--delay-ms 5]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'tests'))
from k4_testing import ip, paper_params, Processes, two_hosts  # noqa: E402
import yaml  # noqa: E402


def run(folder, ns, best_effort, domain):
    params = paper_params(lockstep=False, max_steps=4000)
    if best_effort:
        params['qos_overrides'] = {
            f'/agent_{i}/measurements': {'subscription': {'reliability': 'best_effort',
                                                          'depth': 1}}
            for i in range(1, 5)}
    cfg = os.path.join(folder, f'cfg_{int(best_effort)}.yaml')
    with open(cfg, 'w') as fh:
        yaml.safe_dump({'/**': {'ros__parameters': params}}, fh)
    summary = os.path.join(folder, f'summary_{int(best_effort)}.json')
    env = {'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
           'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
    procs = Processes(folder, env)
    try:
        tag = int(best_effort)
        for i in range(1, 5):
            procs.agent(i, cfg, f'agent_{i}_{tag}', prefix=['ip', 'netns', 'exec', ns[1]])
        sim = procs.simulator(cfg, summary, f'sim_{tag}', ['-p', 'wall_timeout:=60.0'],
                              prefix=['ip', 'netns', 'exec', ns[0]])
        sim.wait(timeout=120)
        with open(summary) as fh:
            return json.load(fh)
    finally:
        procs.stop_all()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--loss', type=float, nargs='+', default=[0.0, 10.0, 30.0])
    ap.add_argument('--delay-ms', type=float, default=5.0)
    args = ap.parse_args()
    domain = 200 + os.getpid() % 30
    with two_hosts('k4q', f'10.232.{os.getpid() % 250}') as (ns, veth):
        print('loss%  delay  QoS            converged  steps  wall[s]  p99 late[ms]')
        for loss in args.loss:
            ip('-n', ns[0], 'link', 'set', veth[0], 'up')
            tc = subprocess.run(['ip', 'netns', 'exec', ns[0], 'tc', 'qdisc', 'replace', 'dev',
                                 veth[0], 'root', 'netem', 'loss', f'{loss}%', 'delay',
                                 f'{args.delay_ms}ms'], capture_output=True, text=True,
                                timeout=20)
            if tc.returncode != 0:
                print(f'{loss:5.0f}  netem unavailable here ({tc.stderr.strip()})'
                      + (': the link runs without loss or delay' if loss == 0 else ': skipped'))
                if loss != 0:
                    continue
            steps = {}
            with tempfile.TemporaryDirectory() as folder:
                for be in (False, True):
                    s = run(folder, ns, be, domain)
                    steps[be] = s['steps'] if s['converged'] else float('nan')
                    name = 'best effort, 1' if be else 'reliable, 10'
                    print(f'{loss:5.0f}  {args.delay_ms:3.0f}ms  {name:14s} '
                          f'{str(s["converged"]):9s}  {s["steps"]:5d}  {s["wall_time"]:7.2f}  '
                          f'{s.get("tick_lateness_p99_ms", float("nan")):8.2f}', flush=True)
            print(f'       steps best effort / reliable = {steps[True] / steps[False]:.3f}')


if __name__ == '__main__':
    main()
