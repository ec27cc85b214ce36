"""
``plot_run (--trajectory CSV | --bag DIR) --out PNG [--config FILE]``: a run as in Fig. 2.

Panels: agent trajectories in the plane with the final formation and its edges, distance
errors e_ij(t) on a log scale, and the virtual coordinate p_4z(t).  Exit status 0, or 2 on
bad input.
"""

from __future__ import annotations

import argparse
import os
import sys

from k4_formation_agent.cli import fail, run_main
from k4_formation_agent.core.checks import load

from .recording import COLUMNS, read_csv

PROG = 'plot_run'


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument('--trajectory', help='trajectory CSV of a run')
    source.add_argument('--bag', help="a run's rosbag2 folder (run_formation.sh --bag)")
    parser.add_argument('--out', required=True, help='PNG to write')
    parser.add_argument('--config', help="the run's config (for the title and the law)")
    args = parser.parse_args(argv)

    def body() -> int:
        from .plots import plot_run          # deferred for start-up: matplotlib
        if args.bag is not None:
            source = args.bag
            if not os.path.isfile(os.path.join(args.bag, 'metadata.yaml')):
                return fail(f'--bag: no rosbag2 folder (metadata.yaml) at {args.bag!r}', PROG)
            from .recorder import read_bag_states   # deferred for start-up: rosbags
            try:
                traj = read_bag_states(args.bag)
            except Exception as err:   # noqa: B902 - any unreadable bag: one line
                return fail(f'--bag: cannot read {args.bag!r} ({str(err).splitlines()[0]})',
                            PROG)
            if traj.shape[0] < 2:
                return fail(f'--bag: {traj.shape[0]} state messages, need >= 2', PROG)
        else:
            source = args.trajectory
            if not os.path.isfile(args.trajectory):
                return fail(f'--trajectory: no such file {args.trajectory!r}', PROG)
            try:
                traj = read_csv(args.trajectory)
            except ValueError as err:
                return fail(f'--trajectory: not a trajectory CSV ({err})', PROG)
            if traj.ndim != 2 or traj.shape[1] != len(COLUMNS) or traj.shape[0] < 2:
                return fail(f'--trajectory: expected >= 2 rows of {len(COLUMNS)} columns (or '
                            f'17 without headings), got {traj.shape}', PROG)
        title, virtual, safety = os.path.basename(os.path.normpath(source)), 3, 0.0
        if args.config:
            spec = load(args.config).spec
            virtual, safety = spec.virtual_index, spec.safety_distance
            title = (f'{os.path.basename(args.config)}: {spec.law.value} law'
                     + (f', alpha {spec.alpha:g}' if virtual is not None else ''))
        plot_run(traj, args.out, title, virtual, safety)
        print(f'{PROG}: wrote {args.out}')
        return 0

    return run_main(body, PROG)


if __name__ == '__main__':
    sys.exit(main())
