"""The two tiers of one agent's decision: the scalar tier (core/scalar.py, what the agents run
and the compiled kernel is made of) against the array tier (the model, barrier, kinematics),
on random inputs, every law, escape, robot kind and limit; and the packages without numba."""

import math
import subprocess
import sys

import numpy as np
import pytest
from k4_formation_agent.core import scalar
from k4_formation_agent.core.barrier import escape_xy, filter_xy
from k4_formation_agent.core.command import agent_command
from k4_formation_agent.core.kinematics import Kinematics
from k4_formation_agent.core.laws import agent_control, ControlLaw, precondition
from k4_formation_agent.core.model import limit_factors, velocities
from k4_formation_agent.core.safety import ESCAPE_CAP, ESCAPES, escape_cap
from k4_formation_agent.core.spec import FormationSpec
from k4_testing import PAPER_D2, random_filter_instances, safe_starts

D = 0.75 * math.sqrt(PAPER_D2.min())
ROBOTS = {
    'single': {},
    'limited, gains': {'max_speed': 0.4, 'agent_gains': (1.0, 0.5, 2.0, 1.0)},
    'unicycle': {'kinematics': Kinematics.UNICYCLE, 'max_speed': 0.5, 'max_turn_rate': 2.0,
                 'hand_offset': 0.1},
    'limited, jacobi': {'max_speed': 0.4, 'preconditioner': 'jacobi'},
}


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


@pytest.mark.parametrize('robot', list(ROBOTS))
@pytest.mark.parametrize('escape', ['off', *ESCAPES])
@pytest.mark.parametrize('law', ['virtual', 'gradient'])
def test_each_agents_scalar_step_equals_the_model_in_its_own_frame(law, escape, robot):
    """Every agent, in its own frame (a random heading: a unicycle's body), through
    agent_control and agent_command (the scalar tier), against model.velocities and
    limit_factors on the whole batch (the array tier: 200 states, so the filter is
    barrier's batched one): the same world velocity and rate of z to 1e-9."""
    rng = np.random.default_rng(5)
    n = 200
    safety = {} if escape == 'off' else {'safety_distance': D, 'safety_gain': 40.0,
                                         'deadlock_escape': escape}
    spec = FormationSpec(PAPER_D2, law=ControlLaw(law), virtual_agent=int(rng.integers(1, 5)),
                         **safety, **ROBOTS[robot])
    # half the states scaled so that their closest pair is just outside D (the filter and the
    # escapes at work, whatever the speed limit), half as they come
    p = safe_starts(rng, n, D)
    gaps = np.min(np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) + 1e9 * np.eye(4),
                  axis=(1, 2))
    near = D * (1.0 + rng.uniform(1e-4, 1e-2, n // 2)) / gaps[: n // 2]
    p[: n // 2] *= near[:, None, None]
    z = rng.uniform(0.2, 1.5, n)
    theta = rng.uniform(-math.pi, math.pi, (n, 4))
    ref = velocities(spec, p, z, theta)
    factors = limit_factors(spec, ref.vel, theta)
    final = ref.vel * factors[..., None]
    held = scale = 0
    for b in range(n):
        for i in range(4):
            r = _rot(theta[b, i])
            rel = (np.delete(p[b], i, axis=0) - p[b, i]) @ r          # in its own frame
            u, uz = agent_control(i, rel, z[b], spec.target_d2, spec.virtual_index)
            out = agent_command(spec, i, u, rel)
            body = out.command * ([1.0, spec.hand_offset] if spec.unicycle else 1.0)
            world = r @ body
            scale = max(scale, np.linalg.norm(final[b, i]))
            np.testing.assert_allclose(world, final[b, i], rtol=0,
                                       atol=1e-9 * (1.0 + np.linalg.norm(final[b, i])))
            if i == spec.virtual_index:
                s = factors[b, i] * ref.pre[b, i]
                np.testing.assert_allclose(out.factor * uz, s * ref.u_z[b], rtol=1e-9,
                                           atol=1e-12)
            held += out.active
    assert scale > 0.1                                            # not vacuous
    if escape != 'off':
        assert held > 20                                          # the filter worked


def test_the_scalar_law_and_metric_equal_the_centralised_ones():
    from k4_formation_agent.core.laws import centralized_velocity
    rng = np.random.default_rng(1)
    for v in (None, 0, 1, 2, 3):
        target = PAPER_D2 + (0.0 if v is None else 1.0)
        for _ in range(200):
            p = rng.normal(size=(4, 2)) * 3
            z = float(rng.uniform(-2, 2))
            u, uz = centralized_velocity(p, z, target, v)
            for i in range(4):
                rel = np.delete(p, i, axis=0) - p[i]
                ui, uzi = agent_control(i, rel, z, target, v)
                np.testing.assert_allclose(ui, u[i], rtol=1e-12, atol=1e-12)
                if i == v:
                    assert uzi == pytest.approx(float(uz), rel=1e-12, abs=1e-12)
                rx, ry = tuple(rel[:, 0]), tuple(rel[:, 1])
                np.testing.assert_allclose(scalar.jacobi(rx, ry, *ui, 9.0, 9e-4),
                                           precondition(rel, ui, 3.0), rtol=1e-12)


@pytest.mark.parametrize('escape', ESCAPES)
def test_the_scalar_safety_layer_equals_barriers_batched_one(escape):
    """scalar.safe against barrier.escape_xy then barrier.filter_xy on 10,000 instances."""
    u, rel = random_filter_instances(10000)
    d, gamma = 0.6, 40.0
    rx, ry = rel[..., 0].T, rel[..., 1].T
    ux, uy = (u[:, 0], u[:, 1]) if escape == 'none' else escape_xy(
        u[:, 0], u[:, 1], rx, ry, d, gamma, escape, ESCAPE_CAP[escape])
    x, y, _, infeasible = filter_xy(ux, uy, rx, ry, d, gamma)
    cap = escape_cap(escape, d, gamma)
    changed = 0
    for n in range(len(u)):
        sx, sy, sinf = scalar.safe(u[n, 0], u[n, 1], tuple(rx[:, n]), tuple(ry[:, n]), d,
                                   gamma, scalar.ESCAPE_CODE[escape], cap)
        tol = 1e-9 * max(1.0, math.hypot(u[n, 0], u[n, 1]))
        assert abs(sx - x[n]) <= tol and abs(sy - y[n]) <= tol, n
        assert sinf == infeasible[n], n
        changed += (sx, sy) != (u[n, 0], u[n, 1])
    assert changed > 1000 and np.sum(infeasible) > 100          # both kinds exercised


def test_the_agents_never_import_numba():
    code = ('import sys\n'
            'import k4_formation_agent.agent_node, k4_formation_sim.sim_node\n'
            'from k4_formation_agent.core import command, laws, model, safety\n'
            "print('numba' in sys.modules)\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == 'False'


def test_without_numba_the_kernel_runs_in_numpy_and_gives_the_same_numbers():
    """numba made unimportable: the batch runs (numpy), and equals the compiled kernel's."""
    pytest.importorskip('numba')
    code = '''
import sys
if sys.argv[1] == 'blocked':
    sys.modules['numba'] = None
import numpy as np
from k4_formation_agent.core import batch, jit
from k4_formation_agent.core.spec import FormationSpec
from k4_testing import PAPER_D2, safe_starts
assert jit.enabled() is (sys.argv[1] != 'blocked')
d = 0.75 * float(np.sqrt(PAPER_D2.min()))
spec = FormationSpec(PAPER_D2, safety_distance=d, safety_gain=40.0, deadlock_escape='pass',
                     max_speed=0.4)
p = safe_starts(np.random.default_rng(3), 32, d)
out = batch.integrate_batch(spec, p, np.ones(32), 0.002, 200, 0.02 * spec.scale)
np.save(sys.argv[2], np.concatenate([out[0].ravel(), out[1], out[2]]))
'''
    import os
    import tempfile
    here = os.path.dirname(os.path.abspath(__file__))
    env = {**os.environ, 'PYTHONPATH': here + os.pathsep + os.environ.get('PYTHONPATH', '')}
    with tempfile.TemporaryDirectory() as tmp:
        res = {}
        for mode in ('blocked', 'compiled'):
            path = os.path.join(tmp, f'{mode}.npy')
            run = subprocess.run([sys.executable, '-c', code, mode, path], env=env,
                                 capture_output=True, text=True, timeout=300)
            assert run.returncode == 0, run.stderr[-2000:]
            res[mode] = np.load(path)
    np.testing.assert_allclose(res['blocked'], res['compiled'], rtol=0,
                               atol=1e-9 * math.sqrt(PAPER_D2.max()))
    assert np.ptp(res['blocked']) > 0
