"""
``analyze --config FILE [--json OUT]``: convergence rates at the target, and tuning.

Reports lambda_min (smallest nonzero) and lambda_max of the linearisation for both laws, kappa,
the largest stable dt for the configured gain, and the predicted steps and simulated time to
settle from the configured initial positions to the configured tolerance.  Then recommends
the virtual agent and alpha minimising kappa, with the predicted speed-up at the same
stability margin.  Exit status 0, or 2 on a bad configuration.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import math
import sys
from typing import Any

from k4_formation_agent.cli import run_main
from k4_formation_agent.core.analysis import (predicted_steps, recommend, recommend_gains,
                                              time_lower_bound, with_gains)
from k4_formation_agent.core.config import load
from k4_formation_agent.core.geometry import distance_errors
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.model import linearize, simulate
from k4_formation_agent.core.report import write_json
from k4_formation_agent.core.world import controlled_points
import numpy as np

PROG = 'analyze'
#: Stability margin dt * gain * lambda_max at which speed-ups are compared.
COMPARISON_MARGIN = 1.0


def analyze(cfg) -> dict[str, Any]:
    """All the numbers ``analyze`` prints, as a JSON-ready dict."""
    spec, sim = cfg.spec, cfg.sim
    tol = sim.convergence_tolerance if sim.convergence_tolerance > 0 else 1e-3
    points = controlled_points(sim.initial_positions, sim.headings, spec.kinematics,
                               spec.hand_offset)                # hand points for unicycles
    e0 = float(np.max(np.abs(distance_errors(points, spec.d2))))
    h = sim.dt * spec.gain
    out: dict[str, Any] = {'tolerance': tol, 'initial_max_abs_error': e0, 'dt': sim.dt,
                           'gain': spec.gain}
    for law in (ControlLaw.GRADIENT, ControlLaw.VIRTUAL):
        lin = linearize(spec.with_law(law))
        steps = predicted_steps(lin, h, e0, tol)
        out[law.value] = {
            'lambda_min': lin.lambda_min, 'lambda_max': lin.lambda_max, 'kappa': lin.kappa,
            'max_stable_dt': lin.max_stable_dt(spec.gain),
            'predicted_steps': steps, 'predicted_sim_time': steps * sim.dt,
            'predicted_steps_at_margin': predicted_steps(
                lin, COMPARISON_MARGIN / lin.lambda_max, e0, tol),
        }
    out['virtual'].update(virtual_agent=spec.virtual_agent + 1, alpha=spec.alpha)
    rec = recommend(spec)
    rec_lin = linearize(replace(spec, law=ControlLaw.VIRTUAL, virtual_agent=rec.virtual_agent,
                                alpha=rec.alpha, input_warning=None))
    rec_steps = predicted_steps(rec_lin, COMPARISON_MARGIN / rec_lin.lambda_max, e0, tol)
    out['recommended'] = {
        'virtual_agent': rec.virtual_agent + 1, 'alpha': rec.alpha, 'kappa': rec.kappa,
        'lambda_min': rec.lambda_min, 'lambda_max': rec.lambda_max,
        'max_stable_dt': rec_lin.max_stable_dt(spec.gain),
        'predicted_steps_at_margin': rec_steps,
        'speedup_over_configured': out['virtual']['kappa'] / rec.kappa,
        'kappa_by_agent': {str(i + 1): k for i, k in enumerate(rec.kappa_by_agent)},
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
        'speedup_over_configured': out['virtual']['kappa'] / gains.kappa,
    }
    out['comparison_margin'] = COMPARISON_MARGIN
    if spec.max_speed > 0 or spec.unicycle:
        out['robots'] = _robots(cfg)
    return out


def _robots(cfg) -> dict[str, Any]:
    """
    Report the robots' limits: the physical lower bound, the centralised model with them.

    The linear prediction holds near the target, where the limits are inactive; far from it
    the limits decide, so the limited model is run (both laws, up to ``max_steps``).
    """
    spec, sim = cfg.spec, cfg.sim
    points = controlled_points(sim.initial_positions, sim.headings, spec.kinematics,
                               spec.hand_offset)
    t_lb = time_lower_bound(spec, points)
    out: dict[str, Any] = {'kinematics': spec.kinematics.value, 'max_speed': spec.max_speed,
                           'max_turn_rate': spec.max_turn_rate, 'lower_bound_time': t_lb}
    tol = sim.convergence_tolerance if sim.convergence_tolerance > 0 else 1e-3
    for law in (ControlLaw.GRADIENT, ControlLaw.VIRTUAL):
        res = simulate(spec.with_law(law), sim.initial_positions, sim.initial_virtual_z,
                       sim.dt, sim.max_steps, tol, headings=sim.headings)
        t = res.steps * sim.dt
        out[law.value] = {'converged': res.converged, 'steps': res.steps, 'sim_time': t,
                          'ratio_to_lower_bound': t / t_lb if t_lb > 0 and res.converged
                          else None}
    return out


def _fmt_steps(x: float) -> str:
    return 'unstable' if math.isinf(x) else f'{x:.0f}'


def render(res: dict[str, Any], path: str) -> str:
    """Human-readable report."""
    g, v, r = res['gradient'], res['virtual'], res['recommended']
    lines = [
        f"{path}: tolerance {res['tolerance']:g} m, dt {res['dt']:g} s, gain {res['gain']:g}, "
        f"initial max |error| {res['initial_max_abs_error']:.3g} m",
        f"{'law':<10}{'agent':>6}{'alpha':>8}{'lambda_min':>12}{'lambda_max':>12}{'kappa':>10}"
        f"{'max dt':>10}{'pred. steps':>13}{'sim time':>10}",
    ]
    for name, d, agent, alpha in (('gradient', g, '-', '-'),
                                  ('virtual', v, str(v['virtual_agent']), f"{v['alpha']:g}")):
        lines.append(
            f"{name:<10}{agent:>6}{alpha:>8}{d['lambda_min']:>12.4g}{d['lambda_max']:>12.4g}"
            f"{d['kappa']:>10.4g}{d['max_stable_dt']:>10.4g}{_fmt_steps(d['predicted_steps']):>13}"
            f"{d['predicted_sim_time']:>9.3g}s")
    lines.append(
        f"recommended: virtual_agent {r['virtual_agent']}, alpha {r['alpha']:.4g}: kappa "
        f"{r['kappa']:.4g}, about {r['speedup_over_configured']:.3g}x fewer steps than the "
        'configured virtual law at the same stability margin '
        f"(dt*gain*lambda_max = {res['comparison_margin']:g}; "
        f"max stable dt {r['max_stable_dt']:.4g})")
    lines.append('  best kappa per virtual agent: ' + ', '.join(
        f"{a}: {k:.4g} (alpha {r['alpha_by_agent'][a]:.3g})"
        for a, k in r['kappa_by_agent'].items()))
    lines.append(f"  to apply: virtual_agent: {r['virtual_agent']}, alpha: {r['alpha']:.4g} "
                 '(no robot is renamed: the paper\'s "agent 4" is a label)')
    g = res['recommended_gains']
    lines.append(
        f"going further, per-agent gains there: kappa {g['kappa']:.4g} "
        f"({g['speedup_over_configured']:.3g}x fewer steps than configured); to apply: "
        f"agent_gains: [{', '.join(f'{x:.3g}' for x in g['agent_gains'])}], "
        f"virtual_gain: {g['virtual_gain']:.3g} (each agent applies its own; same equilibria)")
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
            lines.append(f"  physical lower bound T_lb = {rb['lower_bound_time']:.3g} s "
                         '(a distance changes at most 2 max_speed)')
        for law in ('gradient', 'virtual'):
            d = rb[law]
            ratio = (f", {d['ratio_to_lower_bound']:.3g} x T_lb"
                     if d['ratio_to_lower_bound'] is not None else '')
            state = 'converged' if d['converged'] else 'NOT converged'
            lines.append(f"  {law:<9} {state} in {d['steps']} steps ({d['sim_time']:.3g} s"
                         + ratio + ')')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument('--config', required=True, help='formation YAML')
    parser.add_argument('--json', help='write the results here')
    args = parser.parse_args(argv)

    def body() -> int:
        cfg = load(args.config)
        res = analyze(cfg)
        print(render(res, args.config))
        if args.json:
            write_json(args.json, res)
        return 0

    return run_main(body, PROG)


if __name__ == '__main__':
    sys.exit(main())
