"""A flood of junk on every input topic neither stalls a lockstep run nor changes it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from k4_testing import ROOT, run_script, write_config
import numpy as np

from k4_formation_agent.core.config import load
from k4_formation_agent.core.model import simulate

#: Long enough (about 2 s of lockstep) that the flooder's writers are discovered well within
#: the run even on a loaded machine (discovery takes 0.3-1 s).
STEPS = 1500


def test_lockstep_run_under_a_flood_completes_and_equals_the_model(tmp_path, domain_id):
    # a domain of its own, with no participants of earlier tests on it (in one full run the
    # flooder's writers never reached the simulator on the session's domain)
    from k4_formation_msgs_py.isolation import claim_domain_id
    lease = claim_domain_id(exclude=(domain_id,))
    try:
        _flooded_run(tmp_path, lease.domain_id)
    finally:
        lease.release()


def _flooded_run(tmp_path, domain_id):
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id)}
    flood = subprocess.Popen([sys.executable, os.path.join(ROOT, 'bench', 'flood.py'),
                              '--rate', '2000', '--seconds', '300'], env=env,
                             stderr=subprocess.PIPE, text=True)
    try:
        assert flood.stderr.readline().startswith('flood: publishing')   # it is under way
        assert flood.poll() is None, flood.stderr.read()
        summary = tmp_path / 's.json'
        cfg = write_config(tmp_path, convergence_tolerance=0.0, max_steps=STEPS)
        proc = run_script(['./run_formation.sh', '--config', cfg, '--domain-id',
                           str(domain_id), '--summary', str(summary), '--timeout', '120'],
                          timeout=240, env=env)
    finally:
        flood.terminate()
        flood.wait(timeout=30)
    assert proc.returncode == 1, proc.stderr[-3000:]   # tolerance 0: runs all STEPS
    s = json.loads(summary.read_text())
    assert s['steps'] == STEPS and 'max_steps' in s['note']
    assert s['rejected_messages'] > 0                  # the flood reached the simulator
    cfg = load(cfg)
    ref = simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z, cfg.sim.dt,
                   cfg.sim.max_steps, cfg.sim.convergence_tolerance, record=True)
    traj = np.loadtxt(str(summary).replace('.json', '_trajectory.csv'), delimiter=',',
                      skiprows=1)
    assert ref.steps == STEPS
    np.testing.assert_allclose(traj[:, 2:11], ref.trajectory[:, :9], atol=1e-6)
