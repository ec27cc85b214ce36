"""A flood of junk on every input topic neither stalls a lockstep run nor changes it."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

from k4_testing import make_system, paper_params, ROOT, spinning
import numpy as np

from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.model import simulate
from k4_formation_agent.runtime import spin_until

STEPS = 1500


def test_lockstep_run_under_a_flood_completes_and_equals_the_model(ros_context, domain_id):
    """
    2,000 junk messages/s from one process on every input topic, from before step 0.

    The nodes are created first and step 0 waits until the flooder reports that each of its
    writers reaches its targets (three agents and the simulator on ``virtual_z``): DDS
    discovery between two processes can take seconds, and a flood that has not arrived
    proves nothing.
    """
    params = paper_params(convergence_tolerance=0.0, max_steps=STEPS)
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id)}
    sim, agents = make_system(ros_context, params)
    flood = subprocess.Popen([sys.executable, os.path.join(ROOT, 'bench', 'flood.py'),
                              '--rate', '2000', '--seconds', '300'], env=env,
                             stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(flood.stderr.readline, '')),
                              daemon=True)
    reader.start()
    try:
        with spinning(ros_context, [*agents]) as executor:
            # the simulator is not spun (no step 0) until the flood reaches every target;
            # discovery runs in DDS's own threads meanwhile
            deadline = time.monotonic() + 60
            while 'flood: matched\n' not in lines and time.monotonic() < deadline:
                assert flood.poll() is None, ''.join(lines)
                executor.spin_once(timeout_sec=0.05)
            assert 'flood: matched\n' in lines, 'the flood never reached its targets'
            executor.add_node(sim)
            assert spin_until(executor, sim.finished, 180), f'stalled at step {sim.step}'
            traj = sim.trajectory.array()
            rejected = sim.rejected + sum(a.rejected for a in agents)
    finally:
        flood.terminate()
        flood.wait(timeout=30)
        sim.destroy_node()
    assert sim.step == STEPS and rejected > 0
    cfg = parse(params)
    ref = simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z, cfg.sim.dt,
                   cfg.sim.max_steps, 0.0, record=True)
    np.testing.assert_allclose(traj[:, 2:11], ref.trajectory[:, :9], atol=1e-6)
