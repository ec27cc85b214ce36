"""
``analyze --config FILE [--json OUT]``: convergence rates at the target, and tuning.

Reports lambda_min (smallest nonzero) and lambda_max of the linearisation for both laws, kappa,
the largest stable dt for the configured gain and the steps per tenfold error reduction.
With ``initial_positions`` also the predicted steps to the tolerance, checked against the
centralised model (the lockstep run's exact twin) and flagged where a plateau makes the
linear prediction unreliable.  Then recommends the virtual agent and alpha minimising kappa
(the speed-up at the same margin).  The aligned law: :mod:`.analyze_aligned`.  Exit 0, or 2.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import math
import sys
from typing import Any

from k4_formation_agent.cli import fail, run_main
from k4_formation_agent.core.analysis import (conditioning_warnings, format_kappa,
                                              predicted_steps, recommend, recommend_gains,
                                              robots_law, ROBOTS_MARGIN, steps_per_decade,
                                              time_lower_bound, time_lower_bound_opt,
                                              with_gains)
from k4_formation_agent.core.checks import load, with_hybrid
from k4_formation_agent.core.critical import find_critical_points
from k4_formation_agent.core.geometry import distance_errors
from k4_formation_agent.core.latency import declared_delay, delay_lines, delay_verdict
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.linearization import hessian, hybrid_dt_bound, linearize
from k4_formation_agent.core.report import write_json
from k4_formation_agent.core.settings import default_tolerance, tolerance_warnings
from k4_formation_agent.core.world import controlled_points
import numpy as np

from .analyze_aligned import aligned_report, from_start

PROG = 'analyze'
#: Stability margin dt * gain * lambda_max at which speed-ups are compared.
COMPARISON_MARGIN = 1.0
#: A simulated step count beyond this many times the prediction flags the prediction.
PREDICTION_FLAG_RATIO = 2.0


def _num(x: float) -> float | None:
    """Return a JSON-safe number: None for inf and nan (the text says why)."""
    return float(x) if math.isfinite(x) else None


def _path_min_curvature(spec, trajectory: np.ndarray, lambda_max: float) -> float:
    """Smallest Hessian eigenvalue / lambda_max at 50 points of the second half of a path."""
    half = trajectory[len(trajectory) // 2:]
    idx = np.unique(np.linspace(0, len(half) - 1, 50).astype(int))
    z_used = spec.virtual_index is not None
    return min(float(np.linalg.eigvalsh(hessian(spec, half[i, :8].reshape(4, 2),
                                                half[i, 8] if z_used else 0.0))[0])
               for i in idx) / lambda_max


def _simulated(spec, sim, tol: float, predicted: float, lambda_max: float) -> dict[str, Any]:
    """Run the centralised model (the lockstep run's twin) and judge the prediction."""
    res = from_start(spec, sim, tol, record=True)
    out: dict[str, Any] = {'converged': res.converged, 'steps': res.steps,
                           'sim_time': res.steps * sim.dt, 'diverged': res.diverged}
    ratio = res.steps / predicted if res.converged and predicted > 0 else math.nan
    out['ratio_to_prediction'] = _num(ratio)
    late = (res.converged and ratio > PREDICTION_FLAG_RATIO) or (
        not res.converged and not res.diverged and predicted < sim.max_steps)
    out['prediction_reliable'] = not late and not res.diverged
    out['path_min_hessian_eigenvalue'] = (
        _path_min_curvature(spec, res.trajectory, lambda_max) if late else None)
    return out


def analyze(cfg, loop_delay: float | None = None) -> dict[str, Any]:
    """
    All the numbers ``analyze`` prints, as a JSON-ready dict (None where there is none).

    ``loop_delay`` [s]: judge this loop delay instead of the one the config declares.
    """
    spec, sim = cfg.spec, cfg.sim
    tol = sim.convergence_tolerance if sim.convergence_tolerance > 0 else default_tolerance(spec)
    start = sim.initial_positions is not None
    e0 = None
    if start:
        points = controlled_points(sim.initial_positions, sim.headings, spec.kinematics,
                                   spec.hand_offset)            # hand points for unicycles
        e0 = float(np.max(np.abs(distance_errors(points, spec.d2))))
    h = sim.dt * spec.gain
    warnings = ([spec.input_warning] if spec.input_warning else []) + tolerance_warnings(
        spec, tol) + conditioning_warnings(spec)
    out: dict[str, Any] = {'tolerance': tol, 'initial_max_abs_error': e0, 'dt': sim.dt,
                           'gain': spec.gain, 'has_initial_positions': start,
                           'warnings': warnings}
    for law in (ControlLaw.GRADIENT, ControlLaw.VIRTUAL):
        law_spec = spec.with_law(law)
        lin = linearize(law_spec)
        entry: dict[str, Any] = {
            'lambda_min': lin.lambda_min, 'lambda_max': lin.lambda_max,
            'kappa': _num(lin.kappa), 'degenerate': lin.degenerate,
            'unstable': h * lin.lambda_max >= 2.0,
            'max_stable_dt': lin.max_stable_dt(spec.gain),
            'steps_per_decade': _num(steps_per_decade(lin, h)),
        }
        if start:
            steps = predicted_steps(lin, h, e0, tol)
            entry.update(predicted_steps=_num(steps), predicted_sim_time=_num(steps * sim.dt),
                         predicted_steps_at_margin=_num(predicted_steps(
                             lin, COMPARISON_MARGIN / lin.lambda_max, e0, tol)))
            if not entry['unstable']:
                entry['simulated'] = _simulated(law_spec, sim, tol, steps, lin.lambda_max)
        out[law.value] = entry
    out['virtual'].update(virtual_agent=spec.virtual_agent + 1, alpha=spec.alpha)
    rec = recommend(spec)
    rec_lin = linearize(replace(spec, law=ControlLaw.VIRTUAL, virtual_agent=rec.virtual_agent,
                                alpha=rec.alpha, input_warning=None))
    rec_h = COMPARISON_MARGIN / rec_lin.lambda_max
    configured = out['virtual']['kappa']
    out['recommended'] = {
        'virtual_agent': rec.virtual_agent + 1, 'alpha': rec.alpha, 'kappa': rec.kappa,
        'lambda_min': rec.lambda_min, 'lambda_max': rec.lambda_max,
        'max_stable_dt': rec_lin.max_stable_dt(spec.gain),
        'steps_per_decade_at_margin': _num(steps_per_decade(rec_lin, rec_h)),
        'predicted_steps_at_margin': (_num(predicted_steps(rec_lin, rec_h, e0, tol))
                                      if start else None),
        'speedup_over_configured': configured / rec.kappa if configured else None,
        'kappa_by_agent': {str(i + 1): _num(k) for i, k in enumerate(rec.kappa_by_agent)},
        'alpha_by_agent': {str(i + 1): a for i, a in enumerate(rec.alpha_by_agent)},
    }
    # going further: per-agent gains at the recommended virtual agent and alpha
    tuned = replace(spec, law=ControlLaw.VIRTUAL, virtual_agent=rec.virtual_agent,
                    alpha=rec.alpha, input_warning=None)
    gains = recommend_gains(tuned)
    gain_lin = linearize(with_gains(tuned, [*gains.agent_gains, gains.virtual_gain]))
    out['recommended_gains'] = {
        'virtual_agent': rec.virtual_agent + 1, 'alpha': rec.alpha,
        'agent_gains': list(gains.agent_gains), 'virtual_gain': gains.virtual_gain,
        'kappa': gains.kappa, 'max_stable_dt': gain_lin.max_stable_dt(spec.gain),
        'speedup_over_configured': configured / gains.kappa if configured else None,
    }
    out['comparison_margin'] = COMPARISON_MARGIN
    out['hybrid'] = _hybrid(cfg, tol)
    delay, source = declared_delay(cfg)
    if loop_delay is not None:
        delay, source = loop_delay, 'given with --loop-delay'
    verdict = delay_verdict(spec, sim.dt, delay, source)
    out['delay'] = None if verdict is None else {
        'loop_delay': verdict.delay, 'steps': verdict.steps, 'source': verdict.source,
        'margin': verdict.margin, 'bound': verdict.bound,
        'uncompensated_within_bound': verdict.within_bound,
        'radius_delay_free': verdict.radius_free, 'radius_off': verdict.radius_off,
        'radius_own_motion': verdict.radius_own, 'delay_compensation': verdict.compensation,
        'gains_for_the_loop': None if verdict.gains is None else {
            'agent_gains': list(verdict.gains.agent_gains),
            'virtual_gain': verdict.gains.virtual_gain, 'gain': verdict.gains.gain,
            'margin': verdict.gains.margin, 'radius_delay_free': verdict.gains.radius_free,
            'radius_own_motion': verdict.gains.radius_delayed},
        'lines': delay_lines(verdict)}
    if start and (spec.max_speed > 0 or spec.unicycle):
        out['robots'] = _robots(cfg, out)
    if start:
        out['safety'] = _safety(cfg, tol)
    return out


def _safety(cfg, tol: float) -> dict[str, Any]:
    """
    Report the closest approach from the configured start, without and with the filter.

    The configured law (hybrid: c* as configured) in the centralised model; "with" only when
    ``safety_distance`` > 0, with the configured escape.
    """
    spec, sim = cfg.spec, cfg.sim
    out: dict[str, Any] = {'safety_distance': spec.safety_distance,
                           'deadlock_escape': spec.deadlock_escape}
    cases = [('without_filter', replace(spec, safety_distance=0.0))]
    if spec.safe:
        cases.append(('with_filter', spec))
    for name, case in cases:
        res = from_start(case, sim, tol)
        out[name] = {'converged': res.converged, 'steps': res.steps,
                     'min_separation': res.safety['min_separation'],
                     'min_separation_at': res.safety['min_separation_at'],
                     'deadlock': res.deadlock,
                     'safety_active_steps': res.safety['safety_active_steps']}
    return out


def _safety_lines(sf: dict[str, Any]) -> list[str]:
    lines = []
    for name, label in (('without_filter', 'without the filter'),
                        ('with_filter', f"with the filter (D = {sf['safety_distance']:g} m, "
                                        f"escape {sf['deadlock_escape']})")):
        d = sf.get(name)
        if d is None:
            continue
        at = d['min_separation_at']
        state = (f"DEADLOCK at step {d['deadlock']['step']}" if d['deadlock']
                 else f"converged in {d['steps']} steps" if d['converged']
                 else f"not converged in {d['steps']} steps")
        lines.append(f"  {label}: closest approach {d['min_separation']:.4g} m (pair "
                     f"{'-'.join(map(str, at['pair']))}, step {at['step']}); {state}")
    return ['safety, from the configured start (centralised model):'] + lines


def _hybrid(cfg, tol: float) -> dict[str, Any]:
    """
    Report the hybrid law: c* with its search effort, the switch level, dt bound, steps.

    Every incorrect critical point found is listed (six edge lengths, v, Hessian inertia).
    Without one the hybrid law is refused (``available`` False).
    """
    spec, sim = cfg.spec, cfg.sim
    search = find_critical_points(spec.d2)
    out: dict[str, Any] = {
        'available': search.critical_value is not None, 'starts': search.starts,
        'distinct_critical_points': len(search.points),
        'critical_value': search.critical_value,
        'critical_points': [
            {'distances': list(c.distances), 'v': c.value,
             'hessian_inertia': {'negative': c.inertia[0], 'zero': c.inertia[1],
                                 'positive': c.inertia[2]}, 'found': c.found}
            for c in search.incorrect],
        'certificate': 'numerical: Newton from the starts above; a critical point no start '
                       'reaches is missed'}
    if not out['available']:
        return out
    hyb = spec if spec.hybrid else with_hybrid(spec.with_law(ControlLaw.VIRTUAL))
    curvature, dt_max = hybrid_dt_bound(hyb)
    out.update(switch_margin=hyb.switch_margin, switch_potential=hyb.switch_potential,
               configured_critical_value=hyb.critical_value,
               sublevel_curvature=curvature, max_certified_dt=dt_max)
    if sim.initial_positions is not None:
        res = from_start(hyb, sim, tol)
        out['simulated'] = {'converged': res.converged, 'steps': res.steps,
                            'switched_at_step': res.switched_at_step,
                            'diverged': res.diverged}
    return out


def _robots(cfg, res: dict[str, Any]) -> dict[str, Any]:
    """
    Report the robots' limits: the physical lower bounds against the limited model.

    The linear prediction holds near the target, where the limits are inactive; far from it
    the limits decide: the centralised model (with the limits, both laws, up to
    ``max_steps``) already ran for the prediction's check, and its time is compared here
    with the edge bound T_lb and with T_opt (every robot to its place in the best placement
    of the target).  A configured hybrid or lifted law is run too.
    """
    spec, sim = cfg.spec, cfg.sim
    points = controlled_points(sim.initial_positions, sim.headings, spec.kinematics,
                               spec.hand_offset)
    t_lb = time_lower_bound(spec, points)
    t_opt = time_lower_bound_opt(spec, points)
    rl = robots_law(spec, sim.dt)
    law = {'control_law': rl.control_law, 'gain': rl.gain, 'deadlock_escape': rl.deadlock_escape,
           'deadlock_then': list(rl.deadlock_then), 'margin': ROBOTS_MARGIN}
    out: dict[str, Any] = {'kinematics': spec.kinematics.value, 'max_speed': spec.max_speed,
                           'max_turn_rate': spec.max_turn_rate, 'lower_bound_time': t_lb,
                           'time_lower_bound_opt': t_opt, 'robots_law': law}
    runs = {law: res[law].get('simulated') for law in ('gradient', 'virtual')}
    r = from_start(rl.applied(spec), sim, res['tolerance'])           # the robots' law
    runs[rl.control_law] = {'converged': r.converged, 'steps': r.steps}
    if spec.hybrid:                 # _hybrid ran this very law from this start already
        runs['hybrid'] = res['hybrid'].get('simulated')
    elif spec.lifted:
        r = from_start(spec, sim, res['tolerance'])
        runs['lifted'] = {'converged': r.converged, 'steps': r.steps}
    for law, run in runs.items():
        if run is None:
            continue
        t = run['steps'] * sim.dt
        out[law] = {'converged': run['converged'], 'steps': run['steps'], 'sim_time': t,
                    'ratio_to_lower_bound': t / t_lb if t_lb > 0 and run['converged']
                    else None,
                    'ratio_to_t_opt': t / t_opt if t_opt > 0 and run['converged'] else None}
    return out


def _fmt(x: float | None, fmt: str = '.0f', none: str = 'none') -> str:
    return format(x, fmt) if x is not None else none


def _steps_cell(d: dict[str, Any], key: str) -> str:
    if d['unstable']:
        return 'unstable'
    if d.get(key) is None:
        return 'none' if d['degenerate'] else '-'
    return f'{d[key]:.0f}'


def render(res: dict[str, Any], path: str) -> str:
    """Human-readable report (no negative or non-finite kappa is ever printed)."""
    g, v, r = res['gradient'], res['virtual'], res['recommended']
    start = res['has_initial_positions']
    e0 = (f"initial max |error| {res['initial_max_abs_error']:.3g} m" if start
          else 'no initial_positions: rates and the recommendation only')
    lines = [f'{PROG}: warning: {w}' for w in res['warnings']]
    lines += [
        f"{path}: tolerance {res['tolerance']:.3g} m, dt {res['dt']:g} s, gain {res['gain']:g}, "
        + e0,
        f"{'law':<10}{'agent':>6}{'alpha':>8}{'lambda_min':>12}{'lambda_max':>12}{'kappa':>10}"
        f"{'max dt':>10}{'steps/10x':>11}"
        + (f"{'pred. steps':>13}{'simulated':>11}" if start else ''),
    ]
    for name, d, agent, alpha in (('gradient', g, '-', '-'),
                                  ('virtual', v, str(v['virtual_agent']), f"{v['alpha']:.3g}")):
        kappa = format_kappa(d['kappa'] if d['kappa'] is not None else math.inf)
        row = (f"{name:<10}{agent:>6}{alpha:>8}{d['lambda_min']:>12.4g}{d['lambda_max']:>12.4g}"
               f"{kappa.split(' ')[0]:>10}{d['max_stable_dt']:>10.4g}"
               f"{_steps_cell(d, 'steps_per_decade'):>11}")
        if start:
            run = d.get('simulated')
            sim_cell = ('-' if run is None else f"{run['steps']}" if run['converged']
                        else 'diverged' if run['diverged'] else f">{run['steps']}")
            row += f"{_steps_cell(d, 'predicted_steps'):>13}{sim_cell:>11}"
        lines.append(row)
    for name, d in (('gradient', g), ('virtual', v)):
        if d['unstable']:
            margin = res['dt'] * res['gain'] * d['lambda_max']
            lines.append(f'  {name}: dt*gain*lambda_max = {margin:.3g} >= 2: explicit Euler is '
                         f"unstable here; use dt < {d['max_stable_dt']:.4g}")
        elif d['degenerate']:
            lines.append(f'  {name}: lambda_min is zero to working precision '
                         f'({d["lambda_min"] / d["lambda_max"]:.1g} lambda_max): no linear rate, '
                         'no prediction')
        run = d.get('simulated')
        if run is not None and not run['prediction_reliable'] and not run['diverged']:
            curv = run['path_min_hessian_eigenvalue']
            why = (f', near a saddle (Hessian eigenvalue down to {curv:.2g} lambda_max on '
                   'the way)' if curv is not None and curv < 0 else '')
            seen = (f"{run['steps']} steps" if run['converged']
                    else f"not converged in max_steps {run['steps']}")
            lines.append(f'  {name}: the prediction is unreliable here: the path lingers on a '
                         f'plateau{why}; the centralised model took {seen} against '
                         f"{_fmt(d['predicted_steps'])} predicted: trust the simulation")
        elif run is not None and run['diverged']:
            lines.append(f'  {name}: the centralised model diverged from this start: the '
                         'transient is stiffer than the target; reduce dt')
    speed = (f"about {r['speedup_over_configured']:.3g}x fewer steps than the configured virtual "
             'law' if r['speedup_over_configured'] is not None
             else 'the configured virtual law has no linear rate to compare with')
    lines.append(
        f"recommended: virtual_agent {r['virtual_agent']}, alpha {r['alpha']:.4g}: kappa "
        f"{r['kappa']:.4g}, {speed} at the same stability margin "
        f"(dt*gain*lambda_max = {res['comparison_margin']:g}; "
        f"max stable dt {r['max_stable_dt']:.4g})")
    lines.append('  best kappa per virtual agent: ' + ', '.join(
        f"{a}: {k:.4g} (alpha {r['alpha_by_agent'][a]:.3g})" if k is not None
        else f'{a}: none (degenerate for any alpha)'
        for a, k in r['kappa_by_agent'].items()))
    lines.append(f"  to apply: virtual_agent: {r['virtual_agent']}, alpha: {r['alpha']:.4g} "
                 '(no robot is renamed: the paper\'s "agent 4" is a label)')
    gr = res['recommended_gains']
    speed = (f"{gr['speedup_over_configured']:.3g}x fewer steps than configured"
             if gr['speedup_over_configured'] is not None else 'configured: no linear rate')
    lines.append(
        f"going further, per-agent gains there: kappa {gr['kappa']:.4g} ({speed}); to apply: "
        f"agent_gains: [{', '.join(f'{x:.3g}' for x in gr['agent_gains'])}], "
        f"virtual_gain: {gr['virtual_gain']:.3g} (each agent applies its own; same equilibria)")
    hy = res['hybrid']
    if not hy['available']:
        lines.append(f"hybrid: no incorrect critical point of v found from {hy['starts']} "
                     'starts: the hybrid law is refused here')
    else:
        lines.append(
            f"hybrid: c* = {hy['critical_value']:.4g} m^4 (smallest of "
            f"{len(hy['critical_points'])} incorrect critical points of v, Newton from "
            f"{hy['starts']} starts; numerical); switch below {hy['switch_margin']:g} x "
            f"{hy['configured_critical_value']:.4g} = {hy['switch_potential']:.4g} m^4; "
            f"certified dt < {hy['max_certified_dt']:.4g} s (curvature "
            f"{hy['sublevel_curvature']:.4g} sampled below the level)")
        run = hy.get('simulated')
        if run is not None:
            g = res['gradient'].get('simulated')
            v = res['virtual'].get('simulated')
            steps = (f"{run['steps']} steps" if run['converged']
                     else f"not converged in {run['steps']}")
            lines.append(
                f'  from the configured start: hybrid {steps} (switch at step '
                f"{run['switched_at_step']}), gradient "
                f"{g['steps'] if g and g['converged'] else '-'}, virtual "
                f"{v['steps'] if v and v['converged'] else '-'}")
    rb = res.get('robots')
    if rb is not None:
        limits = (f"max_speed {rb['max_speed']:g} m/s" if rb['max_speed'] > 0
                  else 'no speed limit')
        if rb['max_turn_rate'] > 0:
            limits += f", max_turn_rate {rb['max_turn_rate']:g} rad/s"
        lines.append(f"robots ({rb['kinematics']}, {limits}): the predictions above hold near "
                     'the target, where the limits are inactive; the limited model from the '
                     'configured start:')
        if rb['max_speed'] > 0:
            lines.append(f"  physical lower bounds: T_opt = {rb['time_lower_bound_opt']:.3g} s "
                         '(every robot to its place, best placement of the target), T_lb = '
                         f"{rb['lower_bound_time']:.3g} s (a distance changes at most "
                         "twice a controlled point's top speed)")
        for law in ('gradient', 'virtual', 'hybrid', 'lifted', 'aligned'):
            d = rb.get(law)
            if d is None:
                continue
            ratio = (f", {d['ratio_to_t_opt']:.3g} x T_opt, {d['ratio_to_lower_bound']:.3g} "
                     'x T_lb' if d['ratio_to_t_opt'] is not None else '')
            state = 'converged' if d['converged'] else 'NOT converged'
            lines.append(f"  {law:<9} {state} in {d['steps']} steps ({d['sim_time']:.3g} s"
                         + ratio + ')')
        rl = rb['robots_law']
        lines.append(f"  the robots' law (docs/safety.md): control_law: {rl['control_law']}, "
                     f"gain: {rl['gain']:.4g} (dt*gain = {rl['margin']:g}), deadlock_escape: "
                     f"{rl['deadlock_escape']}, deadlock_then: [{', '.join(rl['deadlock_then'])}]"
                     ' (its run from this start: the aligned row above)')
    if res.get('safety') is not None:
        lines += _safety_lines(res['safety'])
    if res.get('delay') is not None:
        lines += res['delay']['lines']
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument('--config', required=True, help='formation YAML')
    parser.add_argument('--json', help='write the results here')
    parser.add_argument('--loop-delay', type=float, metavar='S',
                        help='judge this loop delay [s] instead of the declared one')
    args = parser.parse_args(argv)

    def body() -> int:
        if args.loop_delay is not None and not args.loop_delay >= 0:
            return fail(f'--loop-delay: must be >= 0 s, got {args.loop_delay!r}', PROG)
        cfg = load(args.config, positions_required=False)
        res = (aligned_report(cfg, args.config) if cfg.spec.aligned   # no potential of d
               else analyze(cfg, args.loop_delay))
        print(res.pop('report') if cfg.spec.aligned else render(res, args.config))
        if args.json:
            write_json(args.json, res)
        return 0

    return run_main(body, PROG)


if __name__ == '__main__':
    sys.exit(main())
