"""Realizability, reference realisation and shape error."""

import numpy as np
import pytest
from k4_formation_agent.core.geometry import (EDGES, RealizabilityError, check_realizable,
                                              classical_mds, pairwise_squared_distances,
                                              shape_error, virtual_squared_distances)
from k4_testing import PAPER_D2, PAPER_REALIZATION


def d2_of(points):
    return pairwise_squared_distances(np.asarray(points, dtype=float))


@pytest.mark.parametrize('scale', [1e-3, 1.0, 1000.0])
def test_paper_example_is_planar_at_every_scale(scale):
    r = check_realizable(PAPER_D2 * scale ** 2)
    assert abs(r.normalized_cayley_menger) < 1e-12
    assert r.warning is None


@pytest.mark.parametrize('scale', [1.0, 1000.0])
def test_three_dimensional_distances_rejected_at_every_scale(scale):
    tetra = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0.8, 0], [0.4, 0.3, 0.6]]) * scale
    d2 = np.array([np.sum((tetra[i] - tetra[j]) ** 2) for i, j in EDGES])
    with pytest.raises(RealizabilityError, match='only in 3-D'):
        check_realizable(d2)


def test_not_realizable_in_any_dimension():
    # point 4 at 0.52 from every vertex of a unit equilateral triangle (circumradius 0.577)
    d2 = np.array([1, 1, 0.52 ** 2, 1, 0.52 ** 2, 0.52 ** 2])
    with pytest.raises(RealizabilityError, match='any dimension'):
        check_realizable(d2)


def test_triangle_inequality_violation_names_the_triangle():
    d2 = np.array([1.0, 9.0, 1.0, 1.0, 1.0, 1.0])   # d13 = 3 > d12 + d23 = 2
    with pytest.raises(RealizabilityError, match='triangle 123'):
        check_realizable(d2)


@pytest.mark.parametrize('scale', [1.0, 1000.0])
def test_collinear_target_rejected_as_degenerate(scale):
    line = np.array([[0, 0], [1, 0], [2.5, 0], [4, 0]]) * scale
    with pytest.raises(RealizabilityError, match='collinear'):
        check_realizable(d2_of(line))


@pytest.mark.parametrize('scale', [1.0, 1000.0])
def test_near_collinear_but_rigid_shape_accepted(scale):
    thin = np.array([[0, 0], [1, 0], [2.5, 1e-3], [4, -1e-3]]) * scale
    r = check_realizable(d2_of(thin))
    assert r.warning is None


def test_rounded_distances_accepted_with_warning():
    d = np.round(np.sqrt(PAPER_D2), 4)        # what a user types: 3.1623 for sqrt(10)
    r = check_realizable(d ** 2)
    assert r.warning is not None and 'planar only to' in r.warning
    assert r.planar_residual < 1e-4


def test_mds_reproduces_the_paper_realization_up_to_congruence():
    x = classical_mds(PAPER_D2)
    np.testing.assert_allclose(d2_of(x), PAPER_D2, atol=1e-9)
    assert shape_error(x, PAPER_REALIZATION) < 1e-9


def test_shape_error_is_invariant_to_rigid_motions_and_reflection():
    rng = np.random.default_rng(1)
    th = 0.7
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    moved = PAPER_REALIZATION @ rot.T + np.array([3.0, -2.0])
    moved[:, 0] *= -1.0
    assert shape_error(moved, PAPER_REALIZATION) < 1e-12
    assert shape_error(PAPER_REALIZATION + rng.normal(0, 0.1, (4, 2)), PAPER_REALIZATION) > 1e-3


def test_virtual_distances_match_the_paper():
    np.testing.assert_allclose(virtual_squared_distances(PAPER_D2, 1.0, 3),
                               [16, 25, 11, 17, 19, 6])
