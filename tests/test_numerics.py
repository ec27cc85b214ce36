"""Honest numerics at the edges: scale, conditioning, rounding, and what the tools claim.

Each test reproduces a numerical edge case (a formation 1e-6 the paper's size, a virtual base
collinear to rounding, alpha 1e-9 and 1e9, rounded distances, a horizon beyond any budget,
files without initial_positions) and asserts what the tools now say.
"""

import json
import math

import numpy as np
import pytest
from k4_formation_agent.check_config import main as check_config
from k4_formation_agent.core.analysis import conditioning_warnings, predicted_steps, recommend
from k4_formation_agent.core.basin import classify, CONVERGED, HorizonError, INCORRECT
from k4_formation_agent.core.checks import load, parse
from k4_formation_agent.core.errors import ConfigError
from k4_formation_agent.core.spec import FormationSpec
from k4_formation_agent.core.geometry import pairwise_squared_distances
from k4_formation_agent.core.checks import fit_tolerance
from k4_formation_agent.core.linearization import law_fit, linearize, ZERO_EIGEN_RTOL
from k4_formation_agent.core.model import simulate
from k4_formation_agent.core.report import format_summary, make_summary
from k4_formation_sim.analyze import analyze, main as analyze_main, render
from k4_formation_sim.basin_study import main as basin_main
from k4_testing import PAPER_D2, PAPER_YAML, paper_params

#: A near-collinear shape: agents 1 2 3 collinear to 1e-3 over 4 m, agent 4 off the line.
COLLINEAR_BASE = np.array([[0, 0], [4, 0], [2, 0.001], [1, 3]], dtype=float)


def _yaml(tmp_path, params, name='cfg.yaml'):
    def fmt(v):
        if isinstance(v, bool):
            return 'true' if v else 'false'
        if isinstance(v, (list, tuple)):
            return '[' + ', '.join(fmt(x) for x in v) + ']'
        return repr(v) if isinstance(v, float) else str(v)
    body = ''.join(f'    {k}: {fmt(v)}\n' for k, v in params.items())
    path = tmp_path / name
    path.write_text('/**:\n  ros__parameters:\n' + body)
    return str(path)


def _formation_only(d2, **extra):
    return {'desired_squared_distances': [float(x) for x in d2], **extra}


# --- scale -----------------------------------------------------------------------------------

def test_tiny_formation_gets_scaled_defaults_and_never_converges_at_step_0():
    d2 = PAPER_D2 * 1e-12                       # 1e-6 of the paper's size
    p0 = (np.array(paper_params()['initial_positions']) * 1e-6).tolist()
    cfg = parse({'desired_squared_distances': d2.tolist(), 'initial_positions': p0,
                 'gain': 1e12})                  # the rates scale with size^2: so must gain
    d_min = math.sqrt(d2.min())
    assert cfg.sim.convergence_tolerance == pytest.approx(1e-4 * d_min)
    assert cfg.spec.alpha == pytest.approx(math.sqrt(np.mean(d2)))
    res = simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z, 1e-2,
                   20000, cfg.sim.convergence_tolerance)
    assert res.steps > 0 and res.converged
    assert res.max_abs_distance_error <= 1e-4 * d_min
    text = format_summary(make_summary(cfg.spec, res.positions, res.virtual_z, res.steps,
                                       0.01, True, 0.0))
    import re
    assert not re.search(r'[(,] ?-?0\.0000[,)]', text)          # no coordinate reads 0.0000
    for x in res.positions.ravel():                            # each one to 1e-4 of d_min
        assert f'{x:.10f}' in text


def test_explicit_tolerance_far_above_the_size_is_refused(tmp_path):
    d2 = PAPER_D2 * 1e-12
    with pytest.raises(ConfigError, match=r'convergence_tolerance: 0.001 m is 447 x'):
        parse({'desired_squared_distances': d2.tolist(), 'convergence_tolerance': 1e-3,
               'initial_positions': [0.0] * 8})


def test_tolerance_above_one_percent_is_warned(tmp_path, capsys):
    path = _yaml(tmp_path, paper_params(convergence_tolerance=0.05))
    assert check_config([path, '--quiet']) == 0
    assert 'convergence_tolerance: 0.05 m is 2.2% of the shortest' in capsys.readouterr().err


def test_tiny_gain_for_the_size_is_warned(tmp_path, capsys):
    d2 = PAPER_D2 * 1e-12
    path = _yaml(tmp_path, {'desired_squared_distances': d2.tolist(),
                            'initial_positions': [0.0, 1e-6, 2e-6, 0.0, 0.0, 3e-6, 1e-6, 1e-6]})
    assert check_config([path, '--quiet']) == 0
    err = capsys.readouterr().err
    assert 'dt*gain*lambda_max = 1.78e-12' in err and 'steps per tenfold' in err


def test_paper_example_keeps_its_explicit_settings():
    cfg = load(PAPER_YAML)
    assert cfg.spec.alpha == 1.0 and cfg.sim.convergence_tolerance == 0.001
    assert not cfg.sim.default_tolerance and cfg.sim.tolerance_warning is None
    res = simulate(cfg.spec, cfg.sim.initial_positions, 1.0, 0.01, 20000, 1e-3)
    assert res.converged and res.steps == 321          # the README's figure, unchanged


# --- conditioning ----------------------------------------------------------------------------

def test_eigenvalues_at_rounding_level_count_as_zero():
    lin = linearize(FormationSpec(pairwise_squared_distances(COLLINEAR_BASE)))
    assert lin.lambda_min <= ZERO_EIGEN_RTOL * lin.lambda_max
    assert lin.degenerate and lin.kappa == math.inf
    assert math.isnan(predicted_steps(lin, 0.01, 1.0, 1e-3))


def test_collinear_virtual_base_is_refused_naming_the_agents_that_work(tmp_path, capsys):
    d2 = pairwise_squared_distances(COLLINEAR_BASE)
    path = _yaml(tmp_path, _formation_only(d2, initial_positions=[0.5, -1.2, 2.3, 3.1, -1.0,
                                                                  2.0, 3.5, -0.5]))
    assert check_config([path]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert 'virtual_agent: 4 is degenerate' in err[0] and 'agents 1 2 3 are collinear' in err[0]
    assert 'virtual agents that work: 1, 2, 3' in err[0] and 'virtual_agent: 3' in err[0]


def test_analyze_never_recommends_a_degenerate_agent(tmp_path):
    d2 = pairwise_squared_distances(COLLINEAR_BASE)
    rec = recommend(FormationSpec(d2, virtual_agent=2))
    assert rec.virtual_agent == 2 and rec.kappa == pytest.approx(12.63, rel=0.01)
    assert rec.kappa_by_agent[3] == math.inf
    cfg = parse(_formation_only(d2, virtual_agent=3), positions_required=False)
    text = render(analyze(cfg), 'x.yaml')
    assert '4: none (degenerate for any alpha)' in text
    assert '-' not in text.split('kappa')[1].split()[0]           # no negative kappa anywhere
    assert 'inf' not in text and 'nan' not in text


def test_kappa_far_above_the_recommendation_is_warned():
    d2 = pairwise_squared_distances(np.array([[0, 0], [4, 0], [2, 0.03], [1, 3]]))
    spec = FormationSpec(d2, alpha=1.0)           # agent 4 over a base 0.03 m high
    warnings = conditioning_warnings(spec)
    assert any('kappa' in w and 'recommended: virtual_agent: 3' in w for w in warnings), warnings


def test_the_warning_skips_the_search_only_where_no_kappa_warning_can_be_due(monkeypatch):
    """Every node start checks the conditioning: kappa <= 100 (the paper's 99.1) cannot be
    100 x a recommended kappa (>= 1), so the 0.18 s search is not run; above it, it is."""
    from k4_formation_agent.core import analysis
    searched = []

    def counted(spec):
        searched.append(recommend(spec))
        return searched[-1]

    monkeypatch.setattr(analysis, 'recommend', counted)
    paper = parse(paper_params()).spec
    assert linearize(paper).kappa <= analysis.KAPPA_WARN_RATIO
    assert conditioning_warnings(paper) == [] and searched == []
    rng = np.random.default_rng(5)
    kinds = set()
    for _ in range(6):                  # random shapes: warned exactly where one is due
        spec = FormationSpec(pairwise_squared_distances(rng.uniform(-3, 3, (4, 2))),
                             alpha=float(rng.uniform(0.3, 3)))
        searched.clear()
        got = any('recommended' in w for w in conditioning_warnings(spec))
        lin = linearize(spec)
        low = not lin.degenerate and lin.kappa <= analysis.KAPPA_WARN_RATIO
        kinds.add(low)
        assert (searched == []) is low
        assert got is (not low and (lin.degenerate or lin.kappa > analysis.KAPPA_WARN_RATIO
                                    * searched[0].kappa))
    assert kinds == {True, False}       # both branches seen


def test_tiny_alpha_is_warned_and_not_called_unstable(tmp_path):
    path = _yaml(tmp_path, paper_params(alpha=1e-9))
    text_alpha = open(path).read()
    assert 'alpha: 1e-09' in text_alpha                 # the YAML 1.2 double, no decimal point
    cfg = load(path)
    assert any('negligible' in w for w in conditioning_warnings(cfg.spec))
    res = analyze(cfg)
    assert not res['virtual']['unstable'] and res['virtual']['kappa'] is None
    assert 'unstable' not in render(res, path)
    assert res['virtual']['simulated']['converged']        # ... and the run does converge


def test_unstable_only_past_the_euler_bound():
    lin = linearize(FormationSpec(PAPER_D2))
    h = 1.999 / lin.lambda_max
    assert math.isfinite(predicted_steps(lin, h, 1.0, 1e-3))
    assert predicted_steps(lin, 2.0 / lin.lambda_max, 1.0, 1e-3) == math.inf
    tiny = 1e-17 / lin.lambda_min                          # 1 - h lambda_min rounds to 1
    assert 1.0 - tiny * lin.lambda_min == 1.0
    assert 0 < predicted_steps(lin, tiny, 1.0, 1e-3) < math.inf


def test_alpha_that_loses_the_distances_to_rounding_is_refused():
    with pytest.raises(ConfigError, match=r'alpha: 1000000000.0 m makes d\^2 \+ alpha\^2 lose'):
        parse(paper_params(alpha=1e9))


# --- rounding --------------------------------------------------------------------------------

def _rounded(decimals):
    return [round(float(x), decimals) for x in np.sqrt(PAPER_D2)]


@pytest.mark.parametrize('decimals', [1, 2, 4])
def test_rounded_distances_are_accepted_and_settle_on_the_laws_limit(decimals):
    params = paper_params(convergence_tolerance=1e-6, desired_distances=_rounded(decimals))
    del params['desired_squared_distances']
    cfg = parse(params)
    assert cfg.spec.input_warning and 'rounded input' in cfg.spec.input_warning
    residual = law_fit(cfg.spec)[2]
    assert cfg.sim.convergence_tolerance == pytest.approx(1.1 * residual)
    assert 'raised to' in cfg.sim.tolerance_warning
    res = simulate(cfg.spec, cfg.sim.initial_positions, 1.0, 0.01, 20000,
                   cfg.sim.convergence_tolerance)
    assert res.converged


def test_basin_study_never_lists_the_target_as_incorrect_with_rounded_distances():
    d2 = np.array(_rounded(4)) ** 2
    spec = parse({'desired_squared_distances': d2.tolist()}, positions_required=False).spec
    tol, warning = fit_tolerance(spec, 1e-6)
    assert warning and tol > 1e-6
    rng = np.random.default_rng(1)
    res = classify(spec, rng.uniform(-6, 6, (300, 4, 2)), np.full(300, spec.alpha), tol)
    assert res.fraction(CONVERGED) == 1.0 and res.fraction(INCORRECT) == 0.0


def test_rounding_is_never_read_into_more_than_1_percent_of_the_shortest_distance():
    # one decimal explains 0.05 m: on the paper's shape (shortest 2.24 m) the fit's 0.011 m is
    # rounding; at half the size (shortest 1.12 m) its 0.019 m is more than 1 % of it
    def spec_of(factor):
        d = [round(float(x) * factor, 1) for x in np.sqrt(PAPER_D2)]
        return parse({'desired_distances': d}, positions_required=False).spec
    assert 'rounded input' in spec_of(1.0).input_warning
    with pytest.raises(ConfigError, match=r'0\.0173 of the shortest distance'):
        spec_of(0.5)


def test_alpha_far_above_the_size_is_warned():
    spec = parse(paper_params(alpha=200.0)).spec
    assert any('more than 30 x the formation size' in w for w in conditioning_warnings(spec))
    assert not any('30 x' in w for w in conditioning_warnings(parse(paper_params()).spec))


def test_non_planar_beyond_rounding_says_how_far_relative():
    d2 = PAPER_D2.copy()
    d2[5] = 6.0                                    # the integer 5 -> 6: no rounding explains it
    with pytest.raises(ConfigError, match=r'best planar fit misses a distance by .* of the '
                                          r'shortest distance \(the values carry no rounding'):
        parse(_formation_only(d2), positions_required=False)


# --- budgets and files with only the formation -----------------------------------------------

def test_basin_study_refuses_a_horizon_beyond_its_budget(tmp_path, capsys):
    d2 = pairwise_squared_distances(np.array([[0, 0], [4, 0], [2, 0.03], [1, 3]]))
    path = _yaml(tmp_path, _formation_only(d2, alpha=1.0))
    assert basin_main(['--config', path, '--samples', '50']) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert 'beyond the budget' in err and '(kappa 3.3e+09)' in err
    assert 'recommended: virtual_agent: 3' in err
    with pytest.raises(HorizonError):
        classify(FormationSpec(d2), np.zeros((2, 4, 2)), np.ones(2), 1e-3,
                 max_horizon_steps=1e5)


def test_analysis_tools_need_only_the_formation(tmp_path, capsys):
    path = _yaml(tmp_path, _formation_only(PAPER_D2, alpha=1.0))
    out = tmp_path / 'a.json'
    assert analyze_main(['--config', path, '--json', str(out)]) == 0
    res = json.loads(out.read_text())
    assert not res['has_initial_positions'] and 'predicted_steps' not in res['virtual']
    assert res['virtual']['steps_per_decade'] > 0
    assert 'no initial_positions' in capsys.readouterr().out
    assert basin_main(['--config', path, '--samples', '100', '--law', 'gradient']) == 0
    assert basin_main(['--config', path, '--samples', '10', '--plot',
                       str(tmp_path / 'x.png')]) == 2
    assert 'initial_positions' in capsys.readouterr().err.strip().splitlines()[-1]


#: A shape and start where the virtual law (agent 4, alpha 1) lingers on a plateau: found by
#: bench/bench_prediction.py's generator; 29,240 steps against 5,541 predicted.
PLATEAU_D2 = [3.820345, 41.010527, 3.464139, 21.42629, 0.086568, 21.192131]
PLATEAU_P0 = [-5.77, -1.49, 5.38, -4.45, 4.32, 1.78, -2.41, 3.25]


@pytest.mark.slow
def test_analyze_flags_a_prediction_the_simulation_contradicts():
    cfg = parse(_formation_only(PLATEAU_D2, alpha=1.0, dt=0.00215, max_steps=100000,
                                initial_positions=PLATEAU_P0, convergence_tolerance=1e-3))
    res = analyze(cfg)
    run = res['virtual']['simulated']
    assert run['converged'] and run['steps'] == 29240
    assert run['ratio_to_prediction'] > 5 and not run['prediction_reliable']
    assert 'the prediction is unreliable here' in render(res, 'x')
    assert res['gradient']['simulated']['prediction_reliable']


def test_a_slow_valley_is_unsettled_never_an_incorrect_equilibrium():
    """kappa 3.3e9: the flow crawls with a gradient below any fixed threshold, yet no
    equilibrium is near; only a point where Newton's method converges counts as one."""
    from k4_formation_agent.core.basin import _equilibrium_near, UNSETTLED
    from k4_formation_agent.core.batch import gradient_norm, integrate_batch
    d2 = pairwise_squared_distances(np.array([[0, 0], [4, 0], [2, 0.03], [1, 3]]))
    spec = FormationSpec(d2, alpha=1.0)
    lin = linearize(spec)
    assert lin.kappa > 1e9
    rng = np.random.default_rng(0)
    p0 = rng.uniform(-6, 6, (300, 4, 2))
    # the premise: most samples end with a gradient below the stall threshold and a
    # Hessian without negative eigenvalues (the old test called them incorrect)
    p, z, _, _ = integrate_batch(spec, p0, np.ones(300), 0.5 / lin.lambda_max, 20000,
                                 0.02 * spec.scale)
    slow = np.flatnonzero(gradient_norm(spec, p, z) < 1e-9 * spec.scale ** 3)
    assert len(slow) > 100
    assert all(_equilibrium_near(spec, p[s], float(z[s])) is None for s in slow[:20])
    res = classify(spec, p0, np.ones(300), 1e-3, horizon_steps=20000, max_extensions=0,
                   max_horizon_steps=1e9)
    assert res.fraction(INCORRECT) == 0.0 and res.fraction(UNSETTLED) == 1.0
