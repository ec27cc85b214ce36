"""The control laws: local-frame invariance, gradient structure, per-agent == centralised."""

import numpy as np
import pytest
from k4_formation_agent.core.spec import FormationSpec
from k4_formation_agent.core.geometry import neighbours
from k4_formation_agent.core.laws import (ControlLaw, agent_control, centralized_velocity,
                                          potential)
from k4_formation_agent.core.world import rotation
from k4_testing import PAPER_D2

LAWS = [ControlLaw.VIRTUAL, ControlLaw.GRADIENT]


def random_state(seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-4, 4, (4, 2)), float(rng.uniform(0.3, 2.0))


@pytest.mark.parametrize('law', LAWS)
@pytest.mark.parametrize('agent', range(4))
def test_agent_law_is_invariant_to_its_heading(law, agent):
    spec = FormationSpec(PAPER_D2, law=law)
    p, z = random_state(agent)
    rel_world = p[list(neighbours(agent))] - p[agent]
    u_world, uz_world = agent_control(agent, rel_world, z, spec.target_d2, spec.virtual_index)
    for theta in (0.4, -2.0, 3.0):
        r = rotation(theta)
        rel_local = rel_world @ r            # R^T applied to each row
        u_local, uz_local = agent_control(agent, rel_local, z, spec.target_d2,
                                          spec.virtual_index)
        np.testing.assert_allclose(r @ u_local, u_world, rtol=1e-12, atol=1e-12)
        assert uz_local == pytest.approx(uz_world) if uz_world is not None else uz_local is None
    assert np.linalg.norm(u_world) > 1e-3   # not a trivially zero command


@pytest.mark.parametrize('law', LAWS)
def test_per_agent_laws_equal_minus_the_potential_gradient(law):
    spec = FormationSpec(PAPER_D2, law=law)
    p, z = random_state(7)
    v = spec.virtual_index
    u = np.zeros((4, 2))
    uz = 0.0
    for i in range(4):
        ui, uzi = agent_control(i, p[list(neighbours(i))] - p[i], z, spec.target_d2, v)
        u[i] = ui
        if uzi is not None:
            uz = uzi
    h = 1e-6
    grad = np.zeros((4, 2))
    for i in range(4):
        for c in range(2):
            dp = np.zeros((4, 2))
            dp[i, c] = h
            grad[i, c] = (potential(p + dp, z, spec.target_d2, v)
                          - potential(p - dp, z, spec.target_d2, v)) / (2 * h)
    np.testing.assert_allclose(u, -grad, rtol=1e-6, atol=1e-5)
    if v is not None:
        gz = (potential(p, z + h, spec.target_d2, v)
              - potential(p, z - h, spec.target_d2, v)) / (2 * h)
        assert uz == pytest.approx(-gz, rel=1e-6)


@pytest.mark.parametrize('law', LAWS)
def test_batched_centralised_velocity_equals_per_agent_laws(law):
    spec = FormationSpec(PAPER_D2, law=law, virtual_agent=1)
    batch = [random_state(s) for s in range(5)]
    p = np.array([b[0] for b in batch])
    z = np.array([b[1] for b in batch])
    u, uz = centralized_velocity(p, z, spec.target_d2, spec.virtual_index)
    assert u.shape == (5, 4, 2) and uz.shape == (5,)
    for b in range(5):
        for i in range(4):
            ui, uzi = agent_control(i, p[b, list(neighbours(i))] - p[b, i], z[b],
                                    spec.target_d2, spec.virtual_index)
            np.testing.assert_allclose(u[b, i], ui, rtol=1e-12, atol=1e-12)
            if uzi is not None:
                assert uz[b] == pytest.approx(uzi)
    if law is ControlLaw.GRADIENT:
        assert np.all(uz == 0)


def test_velocities_sum_to_zero():
    # the law moves no centroid: sum_i u_i = 0 (undirected edges pull both ends)
    p, z = random_state(3)
    u, _ = centralized_velocity(p, z, FormationSpec(PAPER_D2).target_d2, 3)
    np.testing.assert_allclose(u.sum(axis=0), 0.0, atol=1e-10)
