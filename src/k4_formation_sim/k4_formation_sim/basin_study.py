"""
``basin_study``: basin of attraction of each law over random initial conditions.

    basin_study --config FILE --law virtual|gradient|both --samples N --seed S
                [--box L] [--tolerance T] [--max-horizon STEPS] [--json OUT] [--plot PNG]
                [--slice N]

Draws N initial conditions (positions uniform in a square of half-side L times the formation's
size, centred on the origin; z as configured), integrates them all at once with the vectorised
centralised model and classifies each as converged, incorrect (stalled at a local minimum other
than the target, checked by the Hessian) or unsettled (see ``k4_formation_agent.core.basin``).
Prints a progress bar and a table per law with 95% confidence intervals; writes JSON; with
``--plot`` draws the outcomes over a slice (one agent's initial position on an N x N grid, the
others fixed at their configured initial positions; only the plot needs initial_positions).
The horizon follows from the slowest mode; a law that would need more than ``--max-horizon``
steps per sample is refused up front with the kappa behind it and the recommended setting,
and extensions stop at that budget.  With distances planar only to rounding, each law is
judged against its own limit (the tolerance is raised to it, with a warning).  Exit status 0,
or 2 on bad input or a refused horizon.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any

from k4_formation_agent.cli import fail, run_main
from k4_formation_agent.core.analysis import recommend
from k4_formation_agent.core.basin import (classify, CONVERGED, DEFAULT_MARGIN,
                                           DEFAULT_MAX_HORIZON_STEPS,
                                           horizon_steps_needed, HorizonError,
                                           OUTCOME_NAMES, wilson_interval)
from k4_formation_agent.core.basin_delay import classify_delayed, delayed_horizon_steps
from k4_formation_agent.core.checks import fit_tolerance, load, with_hybrid
from k4_formation_agent.core.geometry import distance_errors
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.linearization import linearize
from k4_formation_agent.core.report import write_json
from k4_formation_agent.core.separation import pair_distances
from k4_formation_agent.core.settings import default_tolerance
import numpy as np

PROG = 'basin_study'


class ProgressBar:
    """
    The study's progress as tqdm draws it (rate and time left; quiet when not a terminal).

    Called with the fraction done (0..1), as :func:`k4_formation_agent.core.basin.classify`
    reports it; closed at 1.
    """

    def __init__(self, label: str) -> None:
        from tqdm import tqdm                # deferred for start-up
        self._bar = tqdm(total=100, desc=f'{label:>9}', unit='%', disable=None,
                         bar_format='{desc} {percentage:3.0f}%|{bar}| {elapsed}<{remaining}')
        self._done = 0

    def __call__(self, frac: float) -> None:
        pct = int(frac * 100)
        if pct > self._done:
            self._bar.update(pct - self._done)
            self._done = pct
        if pct >= 100:
            self._bar.close()


def safe_starts(rng: np.random.Generator, n: int, half: float,
                safety_distance: float) -> np.ndarray:
    """
    Return ``(n, 4, 2)`` starts uniform in the square ``[-half, half]^2``, every pair >= D.

    Rejection sampling: draws in batches and keeps the starts whose six pair distances are
    all at least the safety distance, in the order drawn, until there are ``n`` (with D = 0
    every draw is kept, as before the filter existed).  The kept starts are uniform in the
    safe part of the square.
    """
    if safety_distance <= 0:
        return rng.uniform(-half, half, (n, 4, 2))
    kept: list[np.ndarray] = []
    count = 0
    while count < n:
        draw = rng.uniform(-half, half, (max(n, 64), 4, 2))
        ok = draw[np.all(pair_distances(draw) >= safety_distance, axis=-1)]
        kept.append(ok[:n - count])
        count += len(kept[-1])
    return np.concatenate(kept)


def classify_any(spec, p0, z0, tolerance, dt, **kw):
    """Classify the samples: the delayed loop at ``dt`` (loop_delay_steps), else the law's."""
    if spec.loop_delay_steps > 0:
        return classify_delayed(spec, p0, z0, tolerance, dt, **kw)
    return classify(spec, p0, z0, tolerance, **kw)


def study(spec, p0, z0, tolerance, label, theta0=None, budget=DEFAULT_MAX_HORIZON_STEPS,
          dt=0.01):
    """Classify one law; return (result, wall seconds)."""
    t0 = time.monotonic()
    res = classify_any(spec, p0, z0, tolerance, dt, progress=ProgressBar(label),
                       theta0=theta0, max_horizon_steps=budget)
    return res, time.monotonic() - t0


def horizon_refusal(spec, law: str, e0: float, tol: float, budget: float,
                    dt: float = 0.01) -> str | None:
    """Return the one-line refusal when ``law`` needs a horizon past ``budget``, else None."""
    if spec.loop_delay_steps > 0 and spec.switching:
        return (f'--law {law}: loop_delay_steps: the basin study of the delayed loop runs the '
                f'virtual and gradient laws, not {law}')
    needed = (delayed_horizon_steps(spec, e0, tol, dt) if spec.loop_delay_steps > 0
              else horizon_steps_needed(spec, e0, tol, DEFAULT_MARGIN))
    if needed <= budget:
        return None
    err = HorizonError(needed, budget, linearize(spec).kappa)
    hint = ''
    if spec.virtual_index is not None:
        try:
            rec = recommend(spec)
            hint = (f'; recommended: virtual_agent: {rec.virtual_agent + 1}, alpha: '
                    f'{rec.alpha:.4g} (kappa {rec.kappa:.4g})')
        except ValueError:
            pass
    more = ' (raise --max-horizon to run it anyway)' if math.isfinite(needed) else ''
    return f'--law {law}: {err}{more}{hint}'


def law_spec(spec, law: str):
    """Return ``spec`` under ``law``; the switching laws get c* (the config's, or searched)."""
    if law in ('hybrid', 'lifted'):
        if spec.law.value == law:
            return spec
        base = spec.with_law(ControlLaw.LIFTED if law == 'lifted' else ControlLaw.VIRTUAL)
        return with_hybrid(base, spec.switch_margin, spec.critical_value)
    return spec.with_law(ControlLaw(law))


def law_tolerance(spec, tol: float) -> float:
    """Return the tolerance the law can reach (rounded distances raise it, with a warning)."""
    tol_law, warning = fit_tolerance(spec, tol)
    if warning:
        print(f'{PROG}: warning: {warning}', file=sys.stderr)
    return tol_law


def summarize(res, wall: float) -> dict[str, Any]:
    n = res.outcome.size
    out: dict[str, Any] = {'samples': int(n)}
    for kind, name in enumerate(OUTCOME_NAMES):
        k = int(np.sum(res.outcome == kind))
        out[f'{name}_fraction'] = k / n if n else 0.0
        out[f'{name}_ci95'] = list(wilson_interval(k, n))
    settled = res.settling_time[res.outcome == CONVERGED]
    out['median_settling_time'] = float(np.median(settled)) if settled.size else None
    out['horizon_time'] = res.horizon_time
    out['horizon_extensions'] = res.extensions
    out['incorrect_equilibria'] = [
        {'distances': e.distances, 'potential': e.potential,
         'hessian_inertia': {'negative': e.inertia[0], 'zero': e.inertia[1],
                             'positive': e.inertia[2]}, 'count': e.count}
        for e in res.equilibria]
    out['budget_reached'] = res.budget_reached
    if res.switched is not None:
        out['switched_fraction'] = float(np.mean(res.switched))
    out['min_separation'] = (float(np.min(res.min_separation))
                             if res.min_separation is not None and n else None)
    out['sample_steps'] = res.sample_steps
    out['wall_time'] = wall
    out['sample_steps_per_second'] = res.sample_steps / wall if wall > 0 else 0.0
    return out


def render(results: dict[str, dict[str, Any]]) -> str:
    lines = [f"{'law':<10}" + ''.join(f'{n:>24}' for n in OUTCOME_NAMES)
             + f"{'median settle':>15}{'horizon':>10}"]
    for law, r in results.items():
        cells = ''.join(
            f"{r[f'{n}_fraction']:>9.2%} [{r[f'{n}_ci95'][0]:.4f},{r[f'{n}_ci95'][1]:.4f}]"
            for n in OUTCOME_NAMES)
        med = r['median_settling_time']
        lines.append(f"{law:<10}{cells}{(f'{med:.3g} s' if med is not None else '-'):>15}"
                     f"{r['horizon_time']:>9.3g}s")
        for e in r['incorrect_equilibria']:
            lines.append(f"  incorrect equilibrium x{e['count']}: distances "
                         + ' '.join(f'{d:.3f}' for d in e['distances'])
                         + f", potential {e['potential']:.4g}, Hessian inertia "
                         f"(-,0,+) = ({e['hessian_inertia']['negative']}, "
                         f"{e['hessian_inertia']['zero']}, {e['hessian_inertia']['positive']})")
        if r['budget_reached']:
            lines.append('  the step budget (--max-horizon) ended the extensions: the unsettled '
                         'samples were not classified')
        lines.append(f"  {r['samples']} samples, {r['sample_steps']:.3g} sample-steps in "
                     f"{r['wall_time']:.2f} s ({r['sample_steps_per_second']:.3g}/s), "
                     f"tolerance {r['tolerance']:.3g} m, closest approach "
                     f"{r['min_separation']:.4g} m")
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument('--config', required=True)
    parser.add_argument('--law', choices=('virtual', 'gradient', 'hybrid', 'lifted', 'both',
                                          'all'),
                        default='both', help='both: virtual and gradient; all: and hybrid')
    parser.add_argument('--samples', type=int, default=10000)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--box', type=float, default=1.5,
                        help='half-side of the initial square / formation size (default 1.5)')
    parser.add_argument('--tolerance', type=float, default=None,
                        help="convergence tolerance [m] (default: the config's, or 1e-3)")
    parser.add_argument('--max-horizon', type=float, default=DEFAULT_MAX_HORIZON_STEPS,
                        help='budget of steps per sample, extensions included (default '
                        f'{DEFAULT_MAX_HORIZON_STEPS:g}); a law that needs more is refused')
    parser.add_argument('--json')
    parser.add_argument('--plot', help='PNG of outcomes over a slice of initial conditions')
    parser.add_argument('--slice', type=int, default=60, help='slice grid size (default 60)')
    args = parser.parse_args(argv)

    def body() -> int:
        if args.samples < 1:
            return fail(f'--samples: must be >= 1, got {args.samples}', PROG)
        if not (args.box > 0 and np.isfinite(args.box)):
            return fail(f'--box: must be > 0, got {args.box}', PROG)
        if args.slice < 2:
            return fail(f'--slice: must be >= 2, got {args.slice}', PROG)
        if not args.max_horizon >= 1:
            return fail(f'--max-horizon: must be >= 1, got {args.max_horizon}', PROG)
        cfg = load(args.config, positions_required=False)
        if args.plot and cfg.sim.initial_positions is None:
            return fail('--plot: the slice holds the other agents at initial_positions, which '
                        f'{args.config} does not give', PROG)
        if args.tolerance is not None and not (args.tolerance > 0
                                               and np.isfinite(args.tolerance)):
            return fail(f'--tolerance: must be > 0, got {args.tolerance}', PROG)
        tol = args.tolerance if args.tolerance is not None else (
            cfg.sim.convergence_tolerance or default_tolerance(cfg.spec))
        if cfg.spec.input_warning:
            print(f'{PROG}: warning: {cfg.spec.input_warning}', file=sys.stderr)
        laws = {'both': ['virtual', 'gradient'],
                'all': ['virtual', 'gradient', 'hybrid']}.get(args.law, [args.law])
        rng = np.random.default_rng(args.seed)
        half = args.box * cfg.spec.scale
        p0 = safe_starts(rng, args.samples, half, cfg.spec.safety_distance)
        z0 = np.full(args.samples, cfg.sim.initial_virtual_z)
        # unicycles: the hand points are sampled, the headings uniformly (they set the limits)
        theta0 = (rng.uniform(-np.pi, np.pi, (args.samples, 4)) if cfg.spec.unicycle
                  else None)
        e0 = float(np.max(np.abs(distance_errors(p0, cfg.spec.d2))))
        specs = {law: law_spec(cfg.spec, law) for law in laws}
        tols = {law: law_tolerance(spec, tol) for law, spec in specs.items()}
        for law, spec in specs.items():       # refuse up front: nothing is run in vain
            refusal = horizon_refusal(spec, law, e0, tols[law], args.max_horizon, cfg.sim.dt)
            if refusal:
                return fail(refusal, PROG)
        results = {}
        for law, spec in specs.items():
            res, wall = study(spec, p0, z0, tols[law], law, theta0, args.max_horizon,
                              cfg.sim.dt)
            results[law] = {**summarize(res, wall), 'tolerance': tols[law]}
        print(render(results))
        out = {'config': args.config, 'seed': args.seed, 'box': args.box, 'tolerance': tol,
               **results}
        if args.plot:
            out['slice'] = slice_plot(cfg, laws, tol, half, args.slice, args.plot)
            print(f'{PROG}: slice picture written to {args.plot}')
        if args.json:
            write_json(args.json, out)
        return 0

    return run_main(body, PROG)


def slice_plot(cfg, laws, tol, half, n, path) -> dict[str, Any]:
    """Outcomes with the virtual agent's initial position on an n x n grid."""
    from .plots import plot_basin_slice      # deferred for start-up: matplotlib
    moving = cfg.spec.virtual_agent
    xs = np.linspace(-half, half, n)
    gx, gy = np.meshgrid(xs, xs)
    p0 = np.repeat(cfg.sim.initial_positions[None], n * n, axis=0)
    p0[:, moving, 0] = gx.ravel()
    p0[:, moving, 1] = gy.ravel()
    z0 = np.full(n * n, cfg.sim.initial_virtual_z)
    panels, fractions = [], {}
    for law in laws:
        spec = law_spec(cfg.spec, law)
        res = classify_any(spec, p0, z0, fit_tolerance(spec, tol)[0], cfg.sim.dt,
                           progress=ProgressBar(f'slice {law[:4]}'))
        grid = res.outcome.reshape(n, n)
        panels.append((law, grid))
        fractions[law] = {name: float(np.mean(grid == k)) for k, name in enumerate(OUTCOME_NAMES)}
    plot_basin_slice(panels, (-half, half, -half, half), cfg.sim.initial_positions, moving, path,
                     f'outcome over the initial position of agent {moving + 1}')
    return {'moving_agent': moving + 1, 'grid': n, 'fractions': fractions}


if __name__ == '__main__':
    sys.exit(main())
