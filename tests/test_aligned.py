"""The aligned law's core (issue 41): the scalar tier against the array tier, and its behaviour."""

import math

import numpy as np
import pytest
from k4_formation_agent.core import scalar
from k4_formation_agent.core.geometry import (classical_mds, distance_errors, neighbours,
                                              pairwise_squared_distances)
from k4_formation_agent.core.laws import aligned_velocity
from k4_testing import PAPER_D2

SHAPE = classical_mds(PAPER_D2)
A = SHAPE - SHAPE.mean(axis=0)
KEEP = 1.05


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def _scalar(p: np.ndarray, agent: int, heading: float, mirror: int) -> tuple:
    """Agent ``agent``'s law from its own measurements in a frame turned by ``heading``."""
    rel = (p[list(neighbours(agent))] - p[agent]) @ _rot(heading)     # world -> body
    ux, uy, use = scalar.aligned(tuple(rel[:, 0]), tuple(rel[:, 1]), agent, tuple(A[:, 0]),
                                 tuple(A[:, 1]), mirror, KEEP)
    return _rot(heading) @ np.array([ux, uy]), use                   # body -> world


def _residual(p: np.ndarray, image: float) -> float:
    """min over proper rotations of sum_k |b_k - R a_k|^2 for one image of the shape."""
    b = p - p.mean(axis=0)
    a = A * np.array([1.0, image])
    c = np.sum(a * b)
    s = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    return float(np.sum(a * a) + np.sum(b * b) - 2.0 * math.hypot(c, s))


def test_each_agents_scalar_law_equals_the_array_tier_at_any_heading():
    rng = np.random.default_rng(41)
    p = rng.uniform(-4.0, 4.0, (300, 4, 2))
    mirror = rng.choice([-1, 0, 1], (300, 4))
    u, use = aligned_velocity(p, SHAPE, mirror, KEEP)
    for n in range(300):
        for i in range(4):
            v, m = _scalar(p[n], i, rng.uniform(-math.pi, math.pi), int(mirror[n, i]))
            np.testing.assert_allclose(v, u[n, i], rtol=1e-9, atol=1e-9)
            assert m == use[n, i]


@pytest.mark.parametrize('image', [1, -1])
def test_the_target_and_its_mirror_image_are_equilibria(image):
    rng = np.random.default_rng(3)
    for _ in range(20):
        p = (A * np.array([1.0, image])) @ _rot(rng.uniform(0, 6.3)).T + rng.normal(size=2)
        u, use = aligned_velocity(p, SHAPE, np.zeros(4), KEEP)
        np.testing.assert_allclose(u, 0.0, atol=1e-12)
        assert np.all(use == image)


def test_it_descends_the_residual_of_the_best_fit():
    """u_i = -1/2 d(residual)/dp_i for the image in use (finite differences)."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        p = rng.uniform(-3.0, 3.0, (4, 2))
        u, use = aligned_velocity(p, SHAPE, np.zeros(4), KEEP)
        image = float(use[0])
        grad = np.zeros((4, 2))
        for k in range(4):
            for d in range(2):
                e = np.zeros((4, 2))
                e[k, d] = 1e-6
                grad[k, d] = (_residual(p + e, image) - _residual(p - e, image)) / 2e-6
        np.testing.assert_allclose(u, -0.5 * grad, atol=1e-6)


def test_a_mirror_tie_does_not_chatter():
    """
    On a line both images fit equally well; points that cross it back and forth each step.

    Without the hysteresis (keep 1) the image flips with every crossing; with it, it stays.
    """
    line = np.array([[-2.0, 0.0], [-0.5, 0.0], [0.7, 0.0], [1.9, 0.0]])
    wobble = np.array([[0.0, 1.0], [0.0, -1.0], [0.0, 1.0], [0.0, -1.0]]) * 0.02

    def flips(keep: float) -> int:
        m, count = np.ones(4), 0
        for k in range(40):
            p = line + wobble * (1 if k % 2 else -1)
            rel = p[1:] - p[0]
            _, _, use = scalar.aligned(tuple(rel[:, 0]), tuple(rel[:, 1]), 0, tuple(A[:, 0]),
                                       tuple(A[:, 1]), int(m[0]), keep)
            count += use != m[0]
            m[0] = use
        return count
    assert flips(1.0) >= 20
    assert flips(KEEP) == 0


def test_every_random_start_reaches_the_shape():
    """The continuous law (small Euler steps, the array tier) from 400 random starts."""
    rng = np.random.default_rng(12)
    p = rng.uniform(-10.0, 10.0, (400, 4, 2))
    mirror = np.zeros((400, 4))
    for _ in range(400):
        u, mirror = aligned_velocity(p, SHAPE, mirror, KEEP)
        p = p + 0.1 * u
    err = np.max(np.abs(distance_errors(p, PAPER_D2)), axis=-1)
    assert np.all(err < 1e-9), np.sort(err)[-5:]
    assert np.all(mirror == mirror[:, :1])            # every agent took the same image
    np.testing.assert_allclose(pairwise_squared_distances(p[0]), PAPER_D2, rtol=1e-9)
