"""Run summaries: the JSON record of a run and its human-readable form (pure Python/numpy)."""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

from .analysis import time_lower_bound, time_lower_bound_opt
from .geometry import distance_errors, EDGE_LABELS
from .separation import pairs_text
from .spec import FormationSpec

__all__ = ['format_summary', 'make_summary', 'position_decimals', 'safety_lines', 'write_json']


def make_summary(spec: FormationSpec, positions: np.ndarray, virtual_z: float, steps: int,
                 dt: float, converged: bool, wall_time: float,
                 headings: np.ndarray | None = None, robot_positions: np.ndarray | None = None,
                 start_points: np.ndarray | None = None, **extra: Any) -> dict[str, Any]:
    """
    Build the summary every run writes.

    Keys: ``converged`` (bool), ``steps``, ``sim_time`` [s], ``positions`` (8 floats
    [m; world frame]: the controlled points, hand points for unicycles), ``virtual_z`` [m],
    ``distance_errors`` (6 signed values ||p_i - p_j|| - d_ij [m] of the controlled points
    in edge order 12 13 14 23 24 34), ``max_abs_distance_error`` [m], ``headings`` (4 final
    headings [rad]), ``robot_positions`` (8 floats, robot centres [m; world]),
    ``kinematics``, ``max_speed``, ``shortest_desired_distance`` [m], ``safety_distance``
    [m], ``wall_time`` [s], plus ``extra`` (the safety record's keys among them:
    ``min_separation``, ``min_separation_at``, ``safety_active_steps``, ``deadlock``).

    With a speed limit and ``start_points`` (the controlled points at step 0, ``(4, 2)``
    [m; world]), also the time to the formation against its lower bounds:
    ``time_lower_bound`` (the edge bound [s]), ``time_lower_bound_opt`` (T_opt [s], every
    robot to its place in the best placement) and ``time_over_t_opt`` (``sim_time / T_opt``
    of a converged run, else None).
    """
    p = np.asarray(positions, dtype=float).reshape(4, 2)
    robots = p if robot_positions is None else np.asarray(robot_positions,
                                                          dtype=float).reshape(4, 2)
    theta = np.zeros(4) if headings is None else np.asarray(headings, dtype=float).reshape(4)
    err = distance_errors(p, spec.d2)
    out: dict[str, Any] = {
        'converged': bool(converged),
        'steps': int(steps),
        'sim_time': float(steps * dt),
        'positions': [float(x) for x in p.ravel()],
        'virtual_z': float(virtual_z),
        'distance_errors': [float(x) for x in err],
        'edge_order': list(EDGE_LABELS),
        'max_abs_distance_error': float(np.max(np.abs(err))),
        'wall_time': float(wall_time),
        'control_law': spec.law.value,
        'virtual_agent': spec.virtual_agent + 1,
        'alpha': spec.alpha,
        'gain': spec.gain,
        'agent_gains': list(spec.agent_gains),
        'virtual_gain': spec.virtual_gain,
        'preconditioner': spec.preconditioner,
        'dt': float(dt),
        'kinematics': spec.kinematics.value,
        'max_speed': spec.max_speed,
        'headings': [float(x) for x in theta],
        'robot_positions': [float(x) for x in robots.ravel()],
        'shortest_desired_distance': spec.shortest_distance,
        'safety_distance': spec.safety_distance,
    }
    if spec.unicycle:
        out.update(max_turn_rate=spec.max_turn_rate, hand_offset=spec.hand_offset)
    if spec.safe:
        out['deadlock_escape'] = spec.deadlock_escape
        if spec.deadlock_then:
            out['deadlock_then'] = list(spec.deadlock_then)
    if spec.max_speed > 0 and start_points is not None:
        start = np.asarray(start_points, dtype=float).reshape(4, 2)
        t_opt = time_lower_bound_opt(spec, start)
        out.update(time_lower_bound=time_lower_bound(spec, start), time_lower_bound_opt=t_opt,
                   time_over_t_opt=(out['sim_time'] / t_opt if converged and t_opt > 0
                                    else None))
    out.update(extra)
    return out


def position_decimals(shortest_distance: float | None) -> int:
    """
    Decimals that print positions [m] of a formation to 1e-4 of its shortest distance.

    4 for formations of 1 to 10 m (the paper's example), more for smaller ones, never fewer.
    """
    if shortest_distance is None or not shortest_distance > 0:
        return 4
    return max(4, 4 - math.floor(math.log10(shortest_distance)))


def format_summary(s: dict[str, Any]) -> str:
    """Multi-line human-readable summary (positions to 1e-4 of the shortest distance)."""
    verdict = 'CONVERGED' if s['converged'] else 'NOT converged'
    nd = position_decimals(s.get('shortest_desired_distance'))
    lines = [
        f"{verdict} after {s['steps']} steps ({s['sim_time']:.3f} s simulated, "
        f"{s['wall_time']:.2f} s wall), law={s['control_law']}"
        + (f", virtual agent {s['virtual_agent']}" if s['control_law'] == 'virtual' else ''),
        f"  max |distance error| = {s['max_abs_distance_error']:.3e} m"
        + (f",  virtual z = {s['virtual_z']:.{nd + 2}f} m"      # the laws without z: none
           if s['control_law'] not in ('gradient', 'aligned') else ''),
        '  positions [m, world]: ' + '  '.join(
            f'{i + 1}:({s["positions"][2 * i]:.{nd}f}, {s["positions"][2 * i + 1]:.{nd}f})'
            for i in range(4)),
        '  distance errors [m]: ' + '  '.join(
            f'e{lab}={e:+.2e}' for lab, e in zip(s['edge_order'], s['distance_errors'])),
    ]
    if s.get('time_lower_bound_opt'):
        ratio = s.get('time_over_t_opt')
        lines.append('  time to formation vs its lower bounds: T_opt = '
                     f"{s['time_lower_bound_opt']:.3g} s (every robot to its place), edge bound "
                     f"{s['time_lower_bound']:.3g} s"
                     + (f'; {ratio:.3g} x T_opt' if ratio is not None else ''))
    lines += safety_lines(s)
    foreign = s.get('foreign_publishers')
    if foreign:
        held = s.get('foreign_hold_s', 0.0)
        lines.append(f'  FOREIGN PUBLISHERS ({len(foreign)}): ' + '; '.join(foreign)
                     + (f' (held still {held:.2f} s)' if held else ''))
    if s.get('note'):
        lines.append(f"  note: {s['note']}")
    return '\n'.join(lines)


def safety_lines(s: dict[str, Any]) -> list[str]:
    """Return the closing lines about safety: the deadlock, the closest approach, contacts."""
    out = []
    dead = s.get('deadlock')
    if dead:
        out.append(f"  DEADLOCK at step {dead['step']}: the safety filter holds pair(s) "
                   f"{pairs_text(dead['pairs'])} "
                   'at the safety distance while the law pushes them together')
    d = s.get('safety_distance') or 0.0
    if d > 0 and s.get('min_separation') is not None:
        at = s.get('min_separation_at') or {}
        pair = '-'.join(str(i) for i in at.get('pair', ()))
        out.append(f"  closest approach {s['min_separation']:.4g} m (pair {pair}, step "
                   f"{at.get('step')}), safety distance {d:g} m; filter active on "
                   f"{s.get('safety_active_steps', 0)} steps"
                   + (f", infeasible on {s['safety_infeasible_steps']}"
                      if s.get('safety_infeasible_steps') else ''))
    contacts = s.get('contacts')
    if contacts:
        first = contacts[0]
        deepest = max(c['deepest_penetration'] for c in contacts)
        verdict = 'converged, but with contacts' if s.get('converged') else 'contacts'
        pairs = ', '.join('-'.join(map(str, c['pair'])) for c in contacts)
        out.append(f'  {verdict}: {len(contacts)} robot pair(s) touched ({pairs}; first '
                   f"{'-'.join(map(str, first['pair']))} at step {first['first_step']}, "
                   f'deepest penetration {deepest * 1e3:.2g} mm)')
    elif contacts is not None:
        out.append('  no contact between robots (closest centres '
                   f"{s.get('min_robot_separation', float('nan')):.4g} m)")
    return out


def write_json(path: str, data: dict[str, Any]) -> None:
    """Write ``data`` as JSON atomically (temporary file + rename), creating parent folders."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = f'{path}.tmp{os.getpid()}'
    with open(tmp, 'w', encoding='utf-8') as fh:
        json.dump(data, fh, indent=2)
        fh.write('\n')
    os.replace(tmp, path)
