"""
``check_config FILE``: validate a formation YAML and print its key numbers.

Exit status 0 if valid, 2 with one line naming the offending key and value otherwise.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from .cli import fail, run_main
from .core.analysis import format_kappa
from .core.checks import load, scenario_warnings
from .core.geometry import EDGE_LABELS
from .core.latency import declared_delay, delay_lines, delay_verdict
from .core.linearization import linearize

PROG = 'check_config'


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument('config', help='ROS params YAML (keys under /**: ros__parameters:)')
    parser.add_argument('--node', default='/simulator',
                        help='fully qualified node whose sections apply (default /simulator)')
    parser.add_argument('--quiet', action='store_true', help='print nothing when valid')
    parser.add_argument('--loop-delay', type=float, metavar='S',
                        help='judge this loop delay [s] (e.g. one measured on a run: the '
                             "summary's loop_delay_ms p99 / 1000) instead of the declared one")
    args = parser.parse_args(argv)

    def body() -> int:
        if args.loop_delay is not None and not args.loop_delay >= 0:
            return fail(f'--loop-delay: must be >= 0 s, got {args.loop_delay!r}', PROG)
        cfg = load(args.config, (args.node,))
        for warning in scenario_warnings(cfg):
            print(f'{PROG}: warning: {warning}', file=sys.stderr)
        if not args.quiet:
            spec = cfg.spec
            lin = linearize(spec)
            print(f'{args.config}: valid')
            print('  d [m]: ' + ' '.join(
                f'{lab}={d:.4g}' for lab, d in zip(EDGE_LABELS, np.sqrt(spec.d2))))
            print(f'  law={spec.law.value} gain={spec.gain:g} alpha={spec.alpha:g} '
                  f'virtual_agent={spec.virtual_agent + 1} dt={cfg.sim.dt:g}'
                  + (' preconditioner=jacobi' if spec.jacobi else ''))
            margin = cfg.sim.dt * spec.gain * lin.lambda_max
            print(f'  lambda_min={lin.lambda_min:.4g} lambda_max={lin.lambda_max:.4g} '
                  f'kappa={format_kappa(lin.kappa)} dt*gain*lambda_max={margin:.3g} '
                  '(< 2 required)')
            limit = (lambda x, unit: f'{x:g} {unit}' if x > 0 else 'unlimited')
            robots = f'  robots: {spec.kinematics.value}, max_speed {limit(spec.max_speed, "m/s")}'
            if spec.unicycle:
                robots += (f', max_turn_rate {limit(spec.max_turn_rate, "rad/s")}, '
                           f'hand_offset {spec.hand_offset:g} m')
            print(robots)
            if spec.safe:
                print(f'  safety: safety_distance {spec.safety_distance:g} m, safety_gain '
                      f'{spec.safety_gain:g} /s, deadlock_escape {spec.deadlock_escape}'
                      + (f", then {', '.join(spec.deadlock_then)}" if spec.deadlock_then else ''))
            w = cfg.world
            if w.physics:
                print(f'  world: mujoco, robots of radius {w.robot_radius:g} m and '
                      f'{w.robot_mass:g} kg, wheels {w.wheel_radius:g} m, {w.wheel_track:g} m '
                      f'apart, <= {w.max_wheel_speed:g} rad/s and {w.max_wheel_torque:g} N m, '
                      f'physics step {w.physics_timestep:g} s')
            delay, source = declared_delay(cfg)
            if args.loop_delay is not None:
                delay, source = args.loop_delay, 'given with --loop-delay'
            verdict = delay_verdict(spec, cfg.sim.dt, delay, source)
            if verdict is not None:
                print('\n'.join(delay_lines(verdict)))
            if spec.hybrid:
                print(f'  hybrid: switch to the gradient law once v < {spec.switch_margin:g} x '
                      f'c* = {spec.switch_potential:.4g} m^4 (c* = {spec.critical_value:.4g} '
                      'm^4; analyze lists the critical points behind it)')
        return 0

    return run_main(body, PROG)


if __name__ == '__main__':
    sys.exit(main())
