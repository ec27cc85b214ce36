"""
The MuJoCo world measured: the gap to the kinematic model, contacts, speed.

    python3 bench/bench_physics.py [--gap] [--contacts N] [--speed]

* ``--gap``: the kinematic unicycle model's closed-loop run of the MuJoCo example
  (``config/paper_example_mujoco.yaml``, the same start) gives a command sequence; it is
  replayed open loop in the MuJoCo world, and the hand points' paths are compared (maximum
  and RMS distance), for the default robot and with the actuators' gain (stiffness), the mass
  and the torque limit varied one at a time.
* ``--contacts N``: N random starts (robot centres uniform in a 6 m square, bodies apart,
  hand points at least D apart when the filter is on) of the MuJoCo example, the agents'
  computations on the physics (``emulation``), with and without the safety filter: how many
  converged, how many had a contact between robots, the deepest penetration, the closest
  centres.
* ``--speed``: ``run_formation.sh`` on the MuJoCo example in lockstep (simulated seconds per
  wall second) and in real time at 100 Hz (the ticks' lateness, p50 and p99).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.rosyaml import load_yaml
from k4_formation_agent.core.separation import pair_distances
from k4_formation_agent.core.world import controlled_points, World
from k4_formation_sim.emulation import emulate
from k4_formation_sim.worlds import make_world
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MUJOCO = os.path.join(ROOT, 'config', 'paper_example_mujoco.yaml')


class _Recorder:
    """A kinematic world that keeps the commands it is given."""

    def __init__(self, world):
        self._world, self.commands = world, []

    def __getattr__(self, name):
        return getattr(self._world, name)

    def step(self, commands, dt):
        self.commands.append(np.array(commands, dtype=float))
        self._world.step(commands, dt)


def gap_table() -> None:
    base = load_yaml(MUJOCO)
    kin_cfg = parse({**base, 'world': 'kinematic'})
    rec = _Recorder(World(kin_cfg.sim.initial_positions, kin_cfg.sim.headings,
                          kin_cfg.spec.d2, 'unicycle', kin_cfg.spec.hand_offset))
    emulate(kin_cfg, rec)
    commands = np.array(rec.commands)
    kin = World(kin_cfg.sim.initial_positions, kin_cfg.sim.headings, kin_cfg.spec.d2,
                'unicycle', kin_cfg.spec.hand_offset)
    kin_path = []
    for c in commands:
        kin.step(c, kin_cfg.sim.dt)
        kin_path.append(kin.p.copy())
    kin_path = np.array(kin_path)
    print(f'sim-to-model gap: {len(commands)} steps of the kinematic run replayed open loop: '
          'the largest hand-point distance by 1, 2 and 5 s, and the whole run (max, rms)')
    print(f"{'robot':<54}{'1 s':>8}{'2 s':>8}{'5 s':>8}{'max':>8}{'rms':>8}  [m]")
    cases = [('default (TurtleBot3-like)', {})]
    cases += [(f'wheel_gain {g:g} N m s/rad', {'wheel_gain': g}) for g in (0.05, 1.0)]
    cases += [(f'robot_mass {m:g} kg', {'robot_mass': m}) for m in (0.5, 3.0)]
    cases += [(f'max_wheel_torque {t:g} N m', {'max_wheel_torque': t}) for t in (0.1, 2.0)]
    cases += [('stiff and light: gain 1, 0.5 kg, 0.1 N m, friction 2',
               {'wheel_gain': 1.0, 'robot_mass': 0.5, 'max_wheel_torque': 0.1,
                'friction': 2.0})]
    for name, over in cases:
        cfg = parse({**base, **over})
        world = make_world(cfg)
        path = []
        for c in commands:
            world.step(c, cfg.sim.dt)
            path.append(world.p.copy())
        gap = np.linalg.norm(np.array(path) - kin_path, axis=-1)
        by = [gap[:int(t / cfg.sim.dt)].max() for t in (1.0, 2.0, 5.0)]
        print(f'{name:<54}' + ''.join(f'{g:>8.3f}' for g in by)
              + f'{gap.max():>8.3f}{np.sqrt(np.mean(gap ** 2)):>8.3f}', flush=True)


def _start(rng):
    """Return one random start (centres (4, 2), headings (4,)): bodies and hand points apart."""
    while True:
        p = rng.uniform(-3, 3, (4, 2))
        th = rng.uniform(-np.pi, np.pi, 4)
        h = controlled_points(p, th, 'unicycle', 0.05)
        if np.min(pair_distances(p)) > 0.25 and np.min(pair_distances(h)) >= 0.4:
            return p, th


def contacts_table(n: int, only: str = '') -> None:
    base = load_yaml(MUJOCO)
    rng = np.random.default_rng(3)
    print(f'{n} random starts of the MuJoCo example (agents emulated on the physics)')
    for name, d in (('no filter', 0.0), ('filter, D 0.4 m', 0.4)):
        if only and (d > 0) != (only == 'filter'):
            for _ in range(n):                   # the same starts as a run of both
                _start(rng)
            continue
        conv = touched = 0
        deepest, closest, steps = 0.0, np.inf, []
        t0 = time.perf_counter()
        for k in range(n):
            p, th = _start(rng)
            cfg = parse({**base, 'initial_positions': [float(x) for x in p.ravel()],
                         'headings': [float(x) for x in th], 'safety_distance': d,
                         'max_steps': 8000})
            s, _ = emulate(cfg, make_world(cfg))
            conv += s['converged']
            steps.append(s['steps'])
            if s['contacts']:
                touched += 1
                deepest = max(deepest, max(c['deepest_penetration'] for c in s['contacts']))
            closest = min(closest, s['min_robot_separation'])
        print(f'  {name:<16} converged {conv}/{n}, runs with a contact {touched}/{n} (deepest '
              f'{deepest * 1e3:.3g} mm), closest centres {closest:.3f} m, median '
              f'{np.median(steps):.0f} steps, {time.perf_counter() - t0:.0f} s', flush=True)


def speed_table() -> None:
    cfg = parse(load_yaml(MUJOCO))
    world = make_world(cfg)
    t0 = time.perf_counter()
    for _ in range(1000):
        world.step(np.zeros((4, 2)), cfg.sim.dt)
    per = (time.perf_counter() - t0) / 1000
    sub = round(cfg.sim.dt / 0.002)
    print(f'physics alone: one control period ({sub} physics steps, four robots) '
          f'{per * 1e3:.3f} ms = {cfg.sim.dt / per:.0f} x real time')
    t0 = time.perf_counter()
    s, _ = emulate(cfg, make_world(cfg))
    wall = time.perf_counter() - t0
    print(f"the agents' computations emulated on the physics, one process: {s['steps']} steps "
          f"in {wall:.1f} s = {s['steps'] * cfg.sim.dt / wall:.0f} x real time")
    with tempfile.TemporaryDirectory() as folder:
        for mode in ('--lockstep', '--realtime'):
            summary = os.path.join(folder, f'{mode[2:]}.json')
            t0 = time.perf_counter()
            subprocess.run([os.path.join(ROOT, 'run_formation.sh'), '--config', MUJOCO, mode,
                            '--summary', summary, '--no-trajectory'], cwd=ROOT,
                           capture_output=True, text=True, timeout=600)
            wall = time.perf_counter() - t0
            with open(summary) as fh:
                s = json.load(fh)
            if mode == '--lockstep':
                print(f"lockstep, 5 processes on MuJoCo: {s['steps']} steps, {s['sim_time']:.1f} "
                      f"s simulated in {s['wall_time']:.1f} s ({s['sim_time'] / s['wall_time']:.2f}"
                      f' x real time; the whole script {wall:.0f} s)')
            else:
                print(f"real time at {s['rate_hz']:g} Hz on MuJoCo: achieved "
                      f"{s['achieved_rate_hz']:.1f} Hz, tick lateness p50 "
                      f"{s['tick_lateness_p50_ms']:.2f} ms, p99 {s['tick_lateness_p99_ms']:.2f} "
                      f"ms, {'converged' if s['converged'] else 'NOT converged'}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--gap', action='store_true')
    parser.add_argument('--contacts', type=int, default=0)
    parser.add_argument('--only', choices=('none', 'filter'), default='',
                        help='--contacts: only the runs without (none) or with the filter')
    parser.add_argument('--speed', action='store_true')
    args = parser.parse_args()
    if args.gap:
        gap_table()
    if args.contacts:
        contacts_table(args.contacts, args.only)
    if args.speed:
        speed_table()
    return 0


if __name__ == '__main__':
    sys.exit(main())
