"""Intruders under ``foreign_publishers: hold`` (not a test): what an intruder gets to move.

    .venv/bin/python bench/bench_intruders.py [--prestart 20] [--midrun 60] [--json OUT]

In one process, on a private domain (the tests' helpers: ``tests/k4_testing.py``):

* **Before the run** (``--prestart`` runs, lockstep, the paper's example): an intruder on
  agent 2's ``cmd_vel`` is started first, alternately as ``/teleop`` and under agent 2's own
  name, and the formation's nodes are created; once the simulator has discovered it (its
  writer matched) they spin: step 0 must wait while it is there (1 s); then it goes and the
  run ends.  Counted: steps integrated while it was there, commands of it integrated
  (its velocity is distinctive), and the largest difference of the whole trajectory from the
  intruder-free run (0 means bit for bit).
* **Mid-run** (``--midrun`` intrusions, real time, one endless run): an intruder appears,
  in turn a ``/teleop`` on agent 2's ``cmd_vel``, one under agent 2's name, and a
  ``/spoofer`` on agent 1's measurements; the window is from its first message that can reach
  the formation (the first it publishes once its writer and the reader it targets have
  matched each other: the simulator's, agent 1's) to the simulator's hold; then it goes and
  the run resumes.  Prints p50 / p99 / max per kind and over all.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, 'tests'))

def _foreign_commands(integrated: list, signature: float) -> int:
    """Count the integrated velocity arrays that hold the intruder's ``signature``."""
    return sum(bool(np.any(np.isclose(v, signature, rtol=0, atol=1e-12))) for v in integrated)


def prestart(context, runs: int) -> dict:
    """Runs with an intruder there first; each compared with the intruder-free run."""
    from k4_testing import (HOLD, make_system, own_context, paper_params, record_integrations,
                            run_system, spin_with, spinning, Teleop, TELEOP_V)
    params = paper_params()
    with own_context() as own:
        clean = run_system(own, params, sim_extra=HOLD, agent_extra=HOLD).trajectory
    rows = []
    for k in range(runs):
        stolen = bool(k % 2)
        teleop = Teleop(context, stolen)
        with own_context() as own:        # each run a participant of its own, as a process
            sim, agents = make_system(own, params, HOLD, agent_extra=HOLD)
            integrated = record_integrations(sim)
            assert teleop.matched(sim._cmd_subs[1]), 'the simulator never matched it'
            with spinning(own, [sim, *agents]) as ex:
                try:
                    up = spin_with(ex, teleop, lambda: sim.start_gate.missing() == [], 20.0)
                    spin_with(ex, teleop, lambda: False, 1.0)
                    steps_while_there = sim.step + (1 if sim._started else 0)
                finally:
                    teleop.close()
                done = spin_with(ex, None, sim.finished, 60.0)
        traj = sim.trajectory.array()
        diff = (float(np.max(np.abs(traj - clean))) if traj.shape == clean.shape
                else float('inf'))
        rows.append({'stolen_name': stolen, 'up': up, 'finished': done,
                     'steps_while_there': steps_while_there,
                     'foreign_commands': _foreign_commands(integrated, TELEOP_V[0]),
                     'max_trajectory_difference': diff, 'sent': teleop.sent})
        print(f'  pre-start {k + 1:2d}/{runs} ({"stolen name" if stolen else "/teleop"}): '
              f'{steps_while_there} steps while there, '
              f'{rows[-1]["foreign_commands"]} of its commands integrated, '
              f'max |trajectory - clean| = {diff:.1e} m ({teleop.sent} sent)', flush=True)
    return {'runs': rows,
            'foreign_steps': sum(r['steps_while_there'] for r in rows),
            'foreign_commands': sum(r['foreign_commands'] for r in rows),
            'max_trajectory_difference': max(r['max_trajectory_difference'] for r in rows)}


def midrun(context, intrusions: int) -> dict:
    """One endless real-time run; intruders come and go; the window to each hold."""
    from k4_testing import (hold_system, record_integrations, spin_with, spinning, Spoofer,
                            Teleop, TELEOP_V)
    sim, agents = hold_system(context, lockstep=False, max_steps=10 ** 8,
                              convergence_tolerance=0.0)
    integrated = record_integrations(sim)
    kinds = ('teleop', 'stolen_name', 'measurements')
    windows: dict[str, list[float]] = {k: [] for k in kinds}
    missed = 0
    with spinning(context, [sim, *agents]) as ex:
        assert spin_with(ex, None, lambda: sim.step >= 50, 30.0), sim.step
        for k in range(intrusions):
            kind = kinds[k % 3]
            intruder = (Spoofer(context, lambda: sim.step * 10_000_000) if kind == 'measurements'
                        else Teleop(context, kind == 'stolen_name'))
            # the reader its messages reach: matching is not symmetric in time (under load the
            # reader matched the writer seconds after the writer matched it; until then the
            # reader drops what the writer sends)
            reader = agents[0]._meas_sub if kind == 'measurements' else sim._cmd_subs[1]
            t_reader: list[float] = []

            def held_or_reached() -> bool:
                if not t_reader and reader.get_publisher_count() >= 2:
                    t_reader.append(time.monotonic())
                return sim.holding

            try:
                held = spin_with(ex, intruder, held_or_reached, 10.0)
                spin_with(ex, intruder, lambda: intruder.first_delivered is not None, 2.0)
                if held and intruder.first_delivered is not None:
                    first = max([intruder.first_delivered, *t_reader])
                    windows[kind].append(max(0.0, sim.intruders.t_hold - first))
                else:
                    missed += 1
            finally:
                intruder.close()
            spin_with(ex, None, lambda: not sim.holding, 10.0)
            spin_with(ex, None, lambda: False, 0.3)          # it runs again before the next one
        sim.request_stop('bench')
    every = [w for ws in windows.values() for w in ws]

    def stats(ws: list[float]) -> dict:
        return ({'n': len(ws), 'p50': float(np.percentile(ws, 50)),
                 'p99': float(np.percentile(ws, 99)), 'max': float(max(ws))} if ws else
                {'n': 0})

    out = {kind: stats(ws) for kind, ws in windows.items()}
    out['all'] = stats(every)
    out['never_held'] = missed
    out['foreign_commands'] = _foreign_commands(integrated, TELEOP_V[0])
    return out


def main() -> int:
    """Run the benchmark; print the figures (and write them with ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--prestart', type=int, default=20)
    ap.add_argument('--midrun', type=int, default=60)
    ap.add_argument('--json', default='')
    args = ap.parse_args()
    import rclpy
    from k4_formation_msgs_py.isolation import claim_domain_id, LOCALHOST_ENV
    from rclpy.context import Context
    lease = claim_domain_id()
    os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
    os.environ.update(LOCALHOST_ENV)
    context = Context()
    rclpy.init(context=context, domain_id=lease.domain_id)
    result = {}
    try:
        if args.prestart:
            print(f'before the run: {args.prestart} runs (lockstep, hold)', flush=True)
            pre = result['prestart'] = prestart(context, args.prestart)
            print(f'  => {pre["foreign_steps"]} steps integrated while an intruder was there, '
                  f'{pre["foreign_commands"]} of its commands, max |trajectory - clean| = '
                  f'{pre["max_trajectory_difference"]:.1e} m')
        if args.midrun:
            print(f'mid-run: {args.midrun} intrusions (real time, hold)', flush=True)
            mid = result['midrun'] = midrun(context, args.midrun)
            for kind in ('teleop', 'stolen_name', 'measurements', 'all'):
                s = mid[kind]
                if s['n']:
                    print(f'  {kind:13s} n={s["n"]:3d}  window to the hold: p50 '
                          f'{s["p50"] * 1e3:6.1f} ms  p99 {s["p99"] * 1e3:6.1f} ms  max '
                          f'{s["max"] * 1e3:6.1f} ms')
            print(f'  never held: {mid["never_held"]}; commands of an intruder integrated: '
                  f'{mid["foreign_commands"]}')
    finally:
        rclpy.try_shutdown(context=context)
        lease.release()
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(result, fh, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
