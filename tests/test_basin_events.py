"""The basin study decides what the model decides, at the same steps (core/basin_events.py)."""

import math

import numpy as np
import pytest
from k4_formation_agent.core.basin import classify, CONVERGED, DEADLOCK
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.critical import find_critical_points
from k4_formation_agent.core.geometry import classical_mds
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.model import simulate
from k4_formation_agent.core.separation import DEADLOCK_STEPS
from k4_formation_agent.core.spec import FormationSpec
from k4_formation_sim.basin_study import safe_starts
from k4_testing import PAPER_D2, paper_params
from test_safety import HARD_D2, HARD_START

DT = 0.01


def _model_events(spec: FormationSpec, p0: np.ndarray, z0: float, steps: int,
                  tolerance: float) -> tuple:
    r = simulate(spec, p0, z0, DT, steps, tolerance)
    end = 'deadlock' if r.deadlock else 'converged' if r.converged else 'neither'
    return (r.lifted_at_step if spec.lifted else None,
            r.switched_at_step if spec.switching else None,
            r.steps if end != 'neither' else -1, end)


def _basin_events(spec: FormationSpec, p0: np.ndarray, z0: np.ndarray, steps: int,
                  tolerance: float) -> list[tuple]:
    """Run the basin as the model steps: chunk 1, dt x gain, every step judged, no cap."""
    res = classify(spec, p0, z0, tolerance, chunk=1, max_move=None, step=DT * spec.gain,
                   horizon_steps=steps, max_extensions=0, deadlock_every=1,
                   held_checks=DEADLOCK_STEPS)

    def at(a, i):
        return None if a is None or a[i] < 0 else int(a[i])
    names = {CONVERGED: 'converged', DEADLOCK: 'deadlock'}
    return [(at(res.lifted_at, i), at(res.switched_at, i), int(res.decided_at[i]),
             names.get(int(res.outcome[i]), 'neither')) for i in range(len(p0))]


@pytest.mark.parametrize('law', ['lifted', 'hybrid'])
def test_the_basin_lifts_and_switches_at_the_models_steps_near_a_saddle(law):
    """
    Starts at the paper's incorrect equilibrium (the gradient law's saddle), lift window 0.1 s.

    Before: the basin lifted one step early (its decision in force at once, its first stall
    reference after its first chunk, its window in summed float time).
    """
    c = find_critical_points(PAPER_D2).incorrect[0]
    base = classical_mds(np.array(c.distances) ** 2)
    rng = np.random.default_rng(0)
    starts = np.array([base + e * rng.normal(size=(4, 2))
                       for e in (1e-10, 1e-8, 1e-6, 1e-4, 1e-3)])
    spec = parse(paper_params(control_law=law, lift_window=0.1)).spec
    want = [_model_events(spec, p, 1.0, 3000, 1e-3) for p in starts]
    assert all(w[1] is not None and w[3] == 'converged' for w in want)
    if law == 'lifted':
        assert all(w[0] is not None for w in want)
    assert _basin_events(spec, starts, np.ones(len(starts)), 3000, 1e-3) == want


@pytest.mark.parametrize('law, escape, limits', [
    ('lifted', 'none', {}), ('hybrid', 'none', {}), ('gradient', 'none', {}),
    ('lifted', 'orbit', {'max_speed': 0.5})])
def test_the_basin_decides_lifts_switches_and_deadlocks_at_the_models_steps(law, escape,
                                                                            limits):
    """A thin shape at D = 0.75 d_min: starts near a deadlock and random ones."""
    d_min = math.sqrt(HARD_D2.min())
    spec = FormationSpec(HARD_D2, law=ControlLaw(law), safety_distance=0.75 * d_min,
                         safety_gain=40.0, deadlock_escape=escape, lift_window=0.3, **limits)
    rng = np.random.default_rng(5)
    p0 = np.concatenate([HARD_START[None] + 0.05 * rng.normal(size=(4, 4, 2)),
                         safe_starts(np.random.default_rng(3), 4, 1.5 * spec.scale,
                                     spec.safety_distance)])
    tol = 1e-4 * d_min
    want = [_model_events(spec, p, spec.alpha, 3000, tol) for p in p0]
    got = _basin_events(spec, p0, np.full(len(p0), spec.alpha), 3000, tol)
    assert got == want
    ends = {w[3] for w in want}
    assert ends == ({'converged'} if escape == 'orbit' else {'converged', 'deadlock'})
    if law == 'lifted' and escape == 'none':
        assert sum(w[0] is not None for w in want) >= 3        # lifts, then held
