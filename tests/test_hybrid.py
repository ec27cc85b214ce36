"""The hybrid law: c* from the critical points of v, the certified switch, distributed = model."""

import json

import numpy as np
import pytest
from k4_formation_agent.core.config import ConfigError, FormationSpec, parse
from k4_formation_agent.core.critical import (find_critical_points, gradient_potential,
                                              potential_gradient_hessian)
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.model import simulate
from k4_testing import PAPER_D2, paper_params, run_system


def centralised(params):
    cfg = parse(params)
    return simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                    cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance, record=True)


def _saddle_start():
    """Positions near the paper example's lowest incorrect critical point (v = 81.6)."""
    from k4_formation_agent.core.geometry import classical_mds
    c = find_critical_points(PAPER_D2).incorrect[0]
    p = classical_mds(np.array(c.distances) ** 2)
    return (p + 0.01 * np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])).ravel().tolist()


def test_paper_example_critical_value_matches_the_measurement():
    search = find_critical_points(PAPER_D2)
    assert search.critical_value == pytest.approx(81.6, abs=0.05)     # issue 12's figure
    assert search.starts >= 400 and len(search.points) >= 5
    correct = [c for c in search.points if c.correct]
    assert len(correct) == 1 and correct[0].value < 1e-20 and correct[0].inertia == (0, 3, 5)
    # each a genuine critical point of v, classified (the all-at-one-point one, v = 404.75,
    # has only the two translations as zero modes)
    for c in search.incorrect:
        assert c.value >= search.critical_value and sum(c.inertia) == 8 and c.inertia[1] >= 2


@pytest.mark.parametrize('start', ['paper', 'saddle'])
def test_hybrid_lockstep_equals_the_centralised_model_switch_step_included(ros_context, start):
    extra = {} if start == 'paper' else {'initial_positions': _saddle_start()}
    params = paper_params(control_law='hybrid', convergence_tolerance=0.0, max_steps=400,
                          **extra)
    ref = centralised(params)
    assert ref.switched_at_step is not None and 0 < ref.switched_at_step < 400
    run = run_system(ros_context, params, timeout=120)
    s = run.summary
    assert s['control_law'] == 'hybrid' and s['steps'] == 400
    assert s['switched_at_step'] == ref.switched_at_step
    assert s['switch_level'] == pytest.approx(81.583, abs=1e-3) and s['switch_margin'] == 0.9
    assert run.trajectory.shape == (401, 22)
    np.testing.assert_allclose(run.trajectory[:, 2:11], ref.trajectory[:, :9], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(run.trajectory[:, 21], ref.trajectory[:, 13])   # the law
    k = ref.switched_at_step
    assert run.trajectory[k - 1, 21] == 0.0 and run.trajectory[k, 21] == 1.0
    assert np.all(run.trajectory[k:, 10] == run.trajectory[k, 10])    # z frozen after it
