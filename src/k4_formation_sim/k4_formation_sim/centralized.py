"""
``centralized --config FILE [--world kinematic|mujoco]``: the run without ROS traffic.

Kinematic world: the centralised model of the core (positions and p_4z integrated in one
process with the same explicit-Euler step as the distributed lockstep run), the reference
the distributed run must equal.  MuJoCo world (``world: mujoco`` in the config, or
``--world mujoco``): the agents' own computations in one process on the same physics
(:mod:`.emulation`), which a lockstep run of the five nodes equals; ``--video FILE`` renders
it (``.mp4`` or a folder of PNG frames).  ``--trajectory FILE`` writes the rows as the
simulator does.  Exit status 0 if converged, 1 if not, 2 on a bad configuration.
"""

from __future__ import annotations

import argparse
import sys
import time

from k4_formation_agent.cli import fail, run_main
from k4_formation_agent.core.checks import parse, scenario_warnings
from k4_formation_agent.core.geometry import distance_errors
from k4_formation_agent.core.model import hybrid_summary, simulate
from k4_formation_agent.core.report import format_summary, make_summary, write_json
from k4_formation_agent.core.rosyaml import load_yaml
from k4_formation_agent.core.world import controlled_points
import numpy as np

from .emulation import emulate
from .recording import COLUMNS, Trajectory
from .video import make_video, VideoError
from .worlds import make_world

PROG = 'centralized'


def _model_run(cfg) -> tuple[dict, np.ndarray]:
    """Run the core's centralised model; return the summary and its trajectory rows."""
    t0 = time.monotonic()
    res = simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                   cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance,
                   record=True, headings=cfg.sim.headings)
    note = ('diverged: reduce dt' if res.diverged else
            f"deadlock at step {res.deadlock['step']}" if res.deadlock else '')
    summary = make_summary(cfg.spec, res.positions, res.virtual_z, res.steps, cfg.sim.dt,
                           res.converged, time.monotonic() - t0,
                           headings=res.headings, robot_positions=res.robot_positions,
                           start_points=controlled_points(
                               cfg.sim.initial_positions, cfg.sim.headings, cfg.spec.kinematics,
                               cfg.spec.hand_offset),
                           model='centralised (core, one process)', note=note,
                           **res.safety, world='kinematic',
                           **hybrid_summary(cfg.spec, res.switched_at_step,
                                            res.lifted_at_step))
    traj = res.trajectory
    rows = np.zeros((len(traj), len(COLUMNS)))
    rows[:, 0] = np.arange(len(traj))
    rows[:, 1] = rows[:, 0] * cfg.sim.dt
    rows[:, 2:11] = traj[:, :9]
    rows[:, 17:22] = traj[:, 9:14]
    rows[:, 11:17] = distance_errors(traj[:, :8].reshape(-1, 4, 2), cfg.spec.d2)
    return summary, rows


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[1])
    parser.add_argument('--config', required=True, help='formation YAML')
    parser.add_argument('--summary', help='write the JSON summary here')
    parser.add_argument('--trajectory', help='write the trajectory CSV here')
    parser.add_argument('--world', choices=('kinematic', 'mujoco'),
                        help="the world to run (default: the config's)")
    parser.add_argument('--video', help='MuJoCo world: render the run (.mp4 or a folder)')
    args = parser.parse_args(argv)

    def body() -> int:
        raw = load_yaml(args.config)
        if args.world is not None:
            raw['world'] = args.world
        cfg = parse(raw)
        for warning in scenario_warnings(cfg):
            print(f'{PROG}: warning: {warning}', file=sys.stderr)
        if args.video and not cfg.world.physics:
            return fail('--video: only the MuJoCo world renders a video (--world mujoco)',
                        PROG)
        if cfg.world.physics:
            world = make_world(cfg)
            video = None
            if args.video:
                try:
                    video = make_video(world, cfg, args.video)
                except VideoError as err:
                    print(f'{PROG}: warning: {err}', file=sys.stderr)
            summary, rows = emulate(cfg, world, video=video)
            print("[the agents' computations in one process, MuJoCo world]")
        else:
            summary, rows = _model_run(cfg)
            print('[centralised model of the core]')
        print(format_summary(summary))
        if args.summary:
            write_json(args.summary, summary)
        if args.trajectory:
            traj = Trajectory()
            for row in rows:
                traj.append(int(row[0]), row[1], row[2:10], row[10], row[11:17], row[17:21],
                            row[21])
            traj.write(args.trajectory)
        return 0 if summary['converged'] else 1

    return run_main(body, PROG)


if __name__ == '__main__':
    sys.exit(main())
