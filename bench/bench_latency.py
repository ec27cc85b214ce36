"""
The formation under the delays real loops have: real time through the five processes.

    python3 bench/bench_latency.py [--starts 3] [--configs paper unicycle safe mujoco]
                                   [--delays 0 0.02 0.05 0.1] [--repeats 1] [--out DIR]
                                   [--compensations own_motion off]

For each config (the paper's example at gain 1, config/paper_example_unicycle.yaml, the safe
example, the MuJoCo example; ``paper_gains``: the paper's example with the per-agent gains
``check_config`` proposes for a 100 ms loop, see ``TUNED_FOR``), each whole-loop delay (split evenly between the measurement
link and the robot's command side, +- 5 ms of jitter on each: +- 10 ms on the loop; none at
0), 10 % of the measurements lost, with and without ``delay_compensation``, and ``--starts``
starts (the config's own, then random ones: robots in a square of half-side 1.2 x the
formation's size (0.75 x for the paper's unlimited law, see ``BOX``), every pair of controlled points at least the safety distance (or 1.2 x
the bodies) apart, random headings; seeded), one ``./run_formation.sh --realtime`` at 100 Hz.

``--repeats N`` runs every cell N times with different fault seeds (the loss and the
jitter draw differently; the start is the same): a real-time run's time varies from run to
run by more than the delay costs (measured: the paper's own start with 10 % loss and no delay
took 252-322 steps over four seeds), so a single run's ratio mixes that spread with the
delay's cost.  With N > 1 the ratio is against the median of the delay-free compensated
runs from the same start, and the table gives each start's median ratio with its range.

Reported per run: converged / diverged / not converged, steps, the time to formation
against the delay-free compensated run from the same start, the closest approach against
D, the loop the simulator measured (``loop_delay_ms`` p50 / p99 of agent 1).  The runs are
capped at 6 x the delay-free model's steps (plus 3000) and a wall timeout, so a run that
oscillates ends.  Writes ``latency.json`` and prints a markdown table (docs/robustness.md).
One core busy or not changes the real-time loop: note the machine's state with the figures.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import tempfile
import time

from k4_formation_agent.core.checks import load
from k4_formation_agent.core.latency import delay_verdict
from k4_formation_agent.core.model import simulate
from k4_formation_agent.core.rosyaml import load_yaml
from k4_formation_agent.core.separation import pair_distances
from k4_formation_agent.core.world import controlled_points
import numpy as np
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = {'paper': 'paper_example.yaml', 'unicycle': 'paper_example_unicycle.yaml',
           'safe': 'paper_example_safe.yaml', 'mujoco': 'paper_example_mujoco.yaml',
           'paper_gains': 'paper_example.yaml'}
#: ``paper_gains``: the paper's example with the per-agent gains and the gain that
#: ``check_config`` proposes for a loop of this many seconds (:func:`.latency.delay_gains`),
#: the same settings at every delay of the table.
TUNED_FOR = {'paper_gains': 0.1}


@functools.cache
def tuned(name: str) -> dict:
    """Return the parameters a config name sets over its file (none for the shipped ones)."""
    if name not in TUNED_FOR:
        return {}
    cfg = load(os.path.join(ROOT, 'config', CONFIGS[name]))
    return delay_verdict(cfg.spec, cfg.sim.dt, TUNED_FOR[name]).gains.params()


#: Half-side of the random starts' square / the formation's size.  The paper's law without a
#: speed limit at gain 1 is stiff far from the target (its fixed Euler step blows up from 57 %
#: of the basin study's starts at 1.5 x, delay or not: docs/analysis.md); from 0.75 x every
#: start converges without delay, so what is measured there is the delay.
BOX = {'paper': 0.75, 'paper_gains': 0.75}


def starts(name: str, n: int, seed: int = 11) -> list[tuple[list[float], list[float]]]:
    """Return ``n`` starts ``(initial_positions (8), headings (4))``: the config's, then random."""
    path = os.path.join(ROOT, 'config', CONFIGS[name])
    cfg = load(path)
    out = [([float(x) for x in cfg.sim.initial_positions.ravel()],
            [float(x) for x in cfg.sim.headings])]
    rng = np.random.default_rng(seed)
    half = BOX.get(name, 1.2) * cfg.spec.scale
    gap = max(cfg.spec.safety_distance,
              2.4 * cfg.world.robot_radius if cfg.world.physics else 0.0, 0.05 * cfg.spec.scale)
    while len(out) < n:
        p = rng.uniform(-half, half, (4, 2))
        th = rng.uniform(-np.pi, np.pi, 4)
        pts = controlled_points(p, th, cfg.spec.kinematics, cfg.spec.hand_offset)
        if min(pair_distances(pts).min(), pair_distances(p).min()) >= gap:
            out.append(([float(x) for x in p.ravel()], [float(x) for x in th]))
    return out


def model_steps(name: str, p0: list[float], th: list[float]) -> int:
    """Return the delay-free lockstep model's steps from a start (the cap's basis)."""
    cfg = load(os.path.join(ROOT, 'config', CONFIGS[name]))
    if cfg.world.physics:
        return 4000
    res = simulate(cfg.spec, np.reshape(p0, (4, 2)), cfg.sim.initial_virtual_z, cfg.sim.dt,
                   cfg.sim.max_steps, cfg.sim.convergence_tolerance, headings=np.array(th))
    return res.steps


def run(name: str, delay: float, compensation: str, p0, th, cap: int, folder: str,
        seed: int = 3) -> dict:
    """Make one real-time run, the faults drawn from ``seed``; return what the table needs."""
    params = load_yaml(os.path.join(ROOT, 'config', CONFIGS[name]))
    params.update(tuned(name))
    jitter = 0.005 if delay > 0 else 0.0
    params.update(lockstep=False, initial_positions=p0, headings=th, max_steps=cap,
                  measurement_delay=delay / 2, measurement_jitter=jitter,
                  command_delay=delay / 2, command_jitter=jitter, measurement_drop=0.1,
                  delay_compensation=compensation, command_timeout=0.5, input_timeout=1.0,
                  seed=seed)
    tag = f'{name}_{int(round(delay * 1000))}_{compensation}_{seed}_{time.monotonic_ns()}'
    cfg = os.path.join(folder, f'{tag}.yaml')
    with open(cfg, 'w') as fh:
        yaml.safe_dump({'/**': {'ros__parameters': params}}, fh)
    summary = os.path.join(folder, f'{tag}.json')
    wall = cap * 0.01 * 1.5 + 30
    proc = subprocess.run([os.path.join(ROOT, 'run_formation.sh'), '--config', cfg,
                           '--summary', summary, '--no-trajectory', '--timeout', str(wall)],
                          cwd=ROOT, capture_output=True, text=True, timeout=wall + 60)
    if not os.path.exists(summary):
        return {'outcome': 'no summary', 'stderr': proc.stderr[-500:]}
    s = json.load(open(summary))
    note = s.get('note') or ''
    outcome = ('converged' if s['converged'] else 'diverged' if 'diverged' in note
               else 'not converged')
    loop = (s.get('loop') or {}).get('agent_1', {}).get('loop_delay_ms', {})
    return {'outcome': outcome, 'steps': s['steps'], 'min_separation': s.get('min_separation'),
            'safety_distance': s.get('safety_distance'), 'contacts': len(s.get('contacts') or []),
            'loop_p50_ms': loop.get('p50'), 'loop_p99_ms': loop.get('p99'),
            'max_abs_distance_error': s['max_abs_distance_error']}


def _ratios(runs: list[dict]) -> str:
    """Return one start's ratio: the run's, or the median (min-max) over its repeats."""
    got = [r['ratio'] for r in runs if r.get('ratio')]
    if not got:
        return '-'
    if len(runs) == 1:
        return f'{got[0]:.2f}'
    missed = len(runs) - len(got)
    return (f'{np.median(got):.2f} ({min(got):.2f}-{max(got):.2f}'
            + (f', {missed} not converged)' if missed else ')'))


def main() -> int:
    """Run the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--starts', type=int, default=3)
    parser.add_argument('--configs', nargs='+', default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument('--delays', nargs='+', type=float, default=[0.0, 0.02, 0.05, 0.1])
    parser.add_argument('--repeats', type=int, default=1)
    parser.add_argument('--compensations', nargs='+', default=['own_motion', 'off'],
                        choices=['own_motion', 'off'])
    parser.add_argument('--out', default=tempfile.mkdtemp(prefix='k4_latency_'))
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    rows = []
    for name in args.configs:
        for k, (p0, th) in enumerate(starts(name, args.starts)):
            cap = 6 * model_steps(name, p0, th) + 3000
            this_start = []
            for delay in args.delays:
                for comp in args.compensations:
                    for rep in range(args.repeats):
                        r = run(name, delay, comp, p0, th, cap, args.out, seed=3 + rep)
                        r.update(config=name, start=k, delay_ms=delay * 1e3, compensation=comp,
                                 repeat=rep)
                        this_start.append(r)
                        rows.append(r)
                        print(json.dumps(r), file=sys.stderr, flush=True)
            base = [r['steps'] for r in this_start if r['delay_ms'] == 0
                    and r['compensation'] == 'own_motion' and r['outcome'] == 'converged']
            ref = float(np.median(base)) if base else None
            for r in this_start:
                r['ratio'] = (r['steps'] / ref if ref and r['outcome'] == 'converged'
                              else None)
    with open(os.path.join(args.out, 'latency.json'), 'w') as fh:
        json.dump(rows, fh, indent=1)
    print('| config | loop delay | compensation | converged | diverged | T / T(0) per start '
          '| closest / D | loop p50 / p99 [ms] |')
    print('|---|---|---|---|---|---|---|---|')
    for name in args.configs:
        for delay in args.delays:
            for comp in args.compensations:
                g = [r for r in rows if r['config'] == name and r['delay_ms'] == delay * 1e3
                     and r['compensation'] == comp]
                conv = sum(r['outcome'] == 'converged' for r in g)
                div = sum(r['outcome'] == 'diverged' for r in g)
                ratios = ' '.join(_ratios([r for r in g if r['start'] == k])
                                  for k in sorted({r['start'] for r in g}))
                seps = [r['min_separation'] / r['safety_distance'] for r in g
                        if r.get('min_separation') and r.get('safety_distance')]
                sep = f'{min(seps):.3f}' if seps else '-'
                loops = [r for r in g if r.get('loop_p50_ms') is not None]
                lp = (f"{loops[0]['loop_p50_ms']:.0f} / {loops[0]['loop_p99_ms']:.0f}"
                      if loops else '-')
                print(f'| {name} | {delay * 1e3:.0f} ms | {comp} | {conv}/{len(g)} | {div} | '
                      f'{ratios} | {sep} | {lp} |')
    print(f'(raw: {args.out}/latency.json)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
