"""The compiled batch kernel (core/jit.py, numba) against numpy's, step for step."""

import math

import numpy as np
import pytest
from k4_formation_agent.core import batch, jit, scalar
from k4_formation_agent.core.kinematics import Kinematics
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.spec import FormationSpec
from k4_testing import PAPER_D2, random_filter_instances, safe_starts

pytest.importorskip('numba')

D = 0.75 * math.sqrt(PAPER_D2.min())


def _both(monkeypatch, spec, p0, z0, th0, h, steps, max_move):
    """Run both kernels from the same start; return (compiled, numpy) results."""
    out = []
    for mode in ('1', '0'):
        monkeypatch.setenv(jit.ENV, mode)
        assert jit.enabled() is (mode == '1')
        sep = np.full(p0.shape[0], np.inf)
        res = batch.integrate_batch(spec, p0.copy(), z0.copy(), h, steps, max_move,
                                    th0.copy(), sep)
        out.append((*res, sep))
    return out


ROBOTS = {
    'single': {},
    'limited, gains': {'max_speed': 0.4, 'agent_gains': (1.0, 0.5, 2.0, 1.0),
                       'virtual_gain': 0.7},
    'unicycle': {'kinematics': Kinematics.UNICYCLE, 'max_speed': 0.5, 'max_turn_rate': 2.0,
                 'hand_offset': 0.1},
    'limited, gains, jacobi': {'max_speed': 0.4, 'agent_gains': (1.0, 0.5, 2.0, 1.0),
                               'preconditioner': 'jacobi'},
}


@pytest.mark.parametrize('robot', list(ROBOTS))
@pytest.mark.parametrize('escape', ['off', 'none', 'tangent', 'slide', 'orbit', 'pass'])
@pytest.mark.parametrize('law', ['virtual', 'gradient'])
def test_the_compiled_kernel_equals_numpy(monkeypatch, law, escape, robot):
    rng = np.random.default_rng(11)
    n = 64
    p0 = safe_starts(rng, n, D)
    z0 = rng.uniform(0.2, 1.5, n)
    th0 = rng.uniform(-math.pi, math.pi, (n, 4))
    safety = {} if escape == 'off' else {'safety_distance': D, 'safety_gain': 40.0,
                                         'deadlock_escape': escape}
    spec = FormationSpec(PAPER_D2, law=ControlLaw(law), **safety, **ROBOTS[robot])
    (pc, zc, tc, thc, sc), (pn, zn, tn, thn, sn) = _both(monkeypatch, spec, p0, z0, th0,
                                                         0.002, 200, 0.02 * spec.scale)
    atol = 1e-9 * spec.scale
    np.testing.assert_allclose(pc, pn, rtol=0, atol=atol)
    np.testing.assert_allclose(zc, zn, rtol=0, atol=atol)
    np.testing.assert_allclose(tc, tn, rtol=1e-12)
    np.testing.assert_allclose(thc, thn, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sc, sn, rtol=1e-12)
    assert np.max(np.abs(pc - p0)) > 0.01 * spec.scale          # it moved: not vacuous
    if escape != 'off' and robot != 'unicycle':
        assert np.min(sc) >= D * (1 - 1e-12)                   # never closer than D


def test_the_compiled_kernel_without_a_step_cap_or_separation(monkeypatch):
    spec = FormationSpec(PAPER_D2, safety_distance=D, safety_gain=40.0)
    p0 = safe_starts(np.random.default_rng(2), 16, D)
    res = []
    for mode in ('1', '0'):
        monkeypatch.setenv(jit.ENV, mode)
        res.append(batch.integrate_batch(spec, p0, np.ones(16), 0.002, 100))
    for a, b in zip(*res):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * spec.scale)


def test_the_infeasible_case_gives_the_least_violating_command(monkeypatch):
    """Agent 1 squeezed between two neighbours closer than D on opposite sides."""
    spec = FormationSpec(PAPER_D2, law=ControlLaw.GRADIENT, safety_distance=1.0,
                         safety_gain=40.0, deadlock_escape='none')
    p0 = np.array([[[0.0, 0.0], [0.6, 0.0], [-0.6, 0.0], [0.0, 3.0]]])
    a, b = _both(monkeypatch, spec, p0, np.zeros(1), np.zeros((1, 4)), 0.002, 1, None)
    np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-12)


def test_it_knows_every_escape():
    from k4_formation_agent.core.safety import ESCAPES
    assert set(scalar.ESCAPE_CODE) == set(ESCAPES)


def test_k4_jit_0_turns_it_off(monkeypatch):
    monkeypatch.setenv(jit.ENV, '0')
    assert not jit.enabled()
    monkeypatch.setenv(jit.ENV, '1')
    assert jit.enabled()


def test_the_compiled_code_reads_nothing_from_outside_its_own_file():
    """numba caches a compiled function with the constants and callees it was compiled with,
    and drops that cache only when the function's own file changes (measured: a constant
    changed in another module left a cached kernel on its old value).  So what the compiled
    functions read is scalar.py's own: its constants, its functions (compiled too), math and
    builtins; the rest (edge order, targets) comes in as arguments."""
    import builtins
    import dis
    import types
    source = open(scalar.__file__).read()
    for name in jit._COMPILED:
        fn = getattr(scalar, name)
        assert fn.__code__.co_filename == scalar.__file__
        for ins in dis.get_instructions(fn):
            if ins.opname != 'LOAD_GLOBAL':
                continue
            g = ins.argval
            if g not in vars(scalar):
                assert hasattr(builtins, g), (name, g)
                continue
            obj = vars(scalar)[g]
            if isinstance(obj, types.FunctionType):
                assert g in jit._COMPILED, (name, g)     # a compiled caller, a compiled callee
            elif isinstance(obj, types.ModuleType):
                assert obj is math, (name, g)
            else:
                assert f'\n{g} = ' in source, (name, g)  # stated in scalar.py, not imported


def test_the_compiled_functions_are_the_scalar_tiers_own_code():
    assert jit.enabled()
    for name in jit._COMPILED:
        assert jit.compiled(name).py_func.__code__ is getattr(scalar, name).__code__


def test_the_compiled_filter_equals_quadprog_on_10000_random_instances():
    """The scalar tier's safety layer (``scalar.safe``, no escape), compiled: the QP's solution
    where the constraints are consistent (quadprog), the numpy filter's least violating
    command where they are not; the instances of tests/test_safety.py's QP test."""
    quadprog = pytest.importorskip('quadprog')
    from k4_formation_agent.core.safety import barrier_bounds, filter_commands
    assert jit.enabled()
    safe = jit.compiled('safe')
    assert hasattr(safe, 'py_func')                  # the compiled function, not the Python
    u, rel = random_filter_instances(10000)
    d, gamma = 0.6, 40.0
    b = barrier_bounds(rel, d, gamma)
    exact = filter_commands(u, rel, d, gamma)
    solved = infeasible = 0
    for n in range(len(u)):
        x, y, _ = safe(u[n, 0], u[n, 1], tuple(rel[n, :, 0]), tuple(rel[n, :, 1]), d, gamma,
                       0, 0.0)
        scale = max(1.0, np.linalg.norm(u[n]))
        try:
            ref = quadprog.solve_qp(np.eye(2), u[n], -rel[n].T, -b[n])[0]
            solved += 1
        except ValueError:                  # inconsistent: the least violating command
            ref = exact.command[n]
            infeasible += 1
        assert np.linalg.norm([x - ref[0], y - ref[1]]) <= 1e-8 * scale, n
    assert solved > 9000 and infeasible > 100          # both kinds were exercised
