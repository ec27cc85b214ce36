"""
``centralized --config FILE``: run the centralised model of the core (no ROS traffic).

The whole system (positions and p_4z) integrated in one process with the same explicit-Euler
step as the distributed lockstep run; used as the reference the distributed run must equal.
Exit status 0 if converged, 1 if not, 2 on a bad configuration.
"""

from __future__ import annotations

import argparse
import sys
import time

from k4_formation_agent.cli import run_main
from k4_formation_agent.core.checks import load, scenario_warnings
from k4_formation_agent.core.model import hybrid_summary, simulate
from k4_formation_agent.core.report import format_summary, make_summary, write_json

PROG = 'centralized'


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument('--config', required=True, help='formation YAML')
    parser.add_argument('--summary', help='write the JSON summary here')
    args = parser.parse_args(argv)

    def body() -> int:
        cfg = load(args.config)
        for warning in scenario_warnings(cfg):
            print(f'{PROG}: warning: {warning}', file=sys.stderr)
        t0 = time.monotonic()
        res = simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                       cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance,
                       headings=cfg.sim.headings)
        note = ('diverged: reduce dt' if res.diverged else
                f"deadlock at step {res.deadlock['step']}" if res.deadlock else '')
        summary = make_summary(cfg.spec, res.positions, res.virtual_z, res.steps, cfg.sim.dt,
                               res.converged, time.monotonic() - t0,
                               headings=res.headings, robot_positions=res.robot_positions,
                               model='centralised (core, one process)', note=note,
                               **res.safety, **hybrid_summary(cfg.spec, res.switched_at_step))
        print('[centralised model of the core]')
        print(format_summary(summary))
        if args.summary:
            write_json(args.summary, summary)
        return 0 if res.converged else 1

    return run_main(body, PROG)


if __name__ == '__main__':
    sys.exit(main())
