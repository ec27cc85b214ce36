"""
``analyze`` for ``control_law: aligned``: its rate, its gain and its time from the start.

The aligned law has no potential of the distances and no virtual coordinate, so the
paper's laws' report (both laws' rates, the recommended virtual agent and alpha, c*) does
not apply; :func:`.linearization.aligned_analysis` gives its rate and gain, and with
``initial_positions`` the centralised model runs it from there (the limits, the filter and
the escapes as configured): steps, time against T_opt, closest approach, deadlocks.
:func:`from_start` is every ``analyze`` run of the model from the configured start.
"""

from __future__ import annotations

from typing import Any

from k4_formation_agent.core.analysis import time_lower_bound_opt
from k4_formation_agent.core.linearization import aligned_analysis
from k4_formation_agent.core.model import SimResult, simulate
from k4_formation_agent.core.settings import default_tolerance, FormationConfig, SimSettings
from k4_formation_agent.core.spec import FormationSpec
from k4_formation_agent.core.world import controlled_points

__all__ = ['aligned_report', 'from_start']


def from_start(spec: FormationSpec, sim: SimSettings, tolerance: float,
               record: bool = False) -> SimResult:
    """Run the centralised model of ``spec`` from ``sim``'s start (z0, dt, max_steps, headings)."""
    return simulate(spec, sim.initial_positions, sim.initial_virtual_z, sim.dt, sim.max_steps,
                    tolerance, record=record, headings=sim.headings)


def aligned_report(cfg: FormationConfig, path: str) -> dict[str, Any]:
    """Return :func:`aligned_analysis` and, from a configured start, the model's run."""
    spec, sim = cfg.spec, cfg.sim
    out = aligned_analysis(spec, sim.dt, path)
    if sim.initial_positions is None:
        return out
    tol = sim.convergence_tolerance if sim.convergence_tolerance > 0 else default_tolerance(spec)
    res = from_start(spec, sim, tol)
    start = controlled_points(sim.initial_positions, sim.headings, spec.kinematics,
                              spec.hand_offset)
    t = res.steps * sim.dt
    t_opt = time_lower_bound_opt(spec, start) if spec.max_speed > 0 else None
    run = {'converged': res.converged, 'steps': res.steps, 'sim_time': t, 'tolerance': tol,
           'time_lower_bound_opt': t_opt,
           'ratio_to_t_opt': t / t_opt if t_opt and res.converged else None,
           'min_separation': res.safety['min_separation'], 'deadlock': res.deadlock,
           'deadlock_switches': res.safety.get('deadlock_switches', [])}
    out['simulated'] = run
    state = ('converged' if res.converged else
             f"DEADLOCK at step {res.deadlock['step']}" if res.deadlock else 'NOT converged')
    line = (f'from the configured start (centralised model): {state} in {res.steps} steps '
            f'({t:.3g} s')
    if run['ratio_to_t_opt'] is not None:
        line += f", {run['ratio_to_t_opt']:.3g} x T_opt = {t_opt:.3g} s"
    line += ')'
    if spec.safe:
        line += f"; closest approach {run['min_separation']:.4g} m (D = {spec.safety_distance:g})"
    for s in run['deadlock_switches']:
        line += f"; escape {s['escape']} from step {s['step']}"
    out['report'] += '\n' + line
    return out
