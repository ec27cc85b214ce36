"""
A sweep's tasks: pure functions of their inputs, run wherever the scheduler puts them.

A task is one chunk of one cell's samples (:class:`Task`): the cell's scenario, the sample
indices, the seed and the horizon fixed for the whole cell, so a sample's outcome does not
depend on which task, process or host ran it.  :func:`run_task` returns the per-sample
results as plain lists (cheap to ship, JSON for the journal):

* ``basin`` cells: the basin study's classification (:func:`k4_formation_agent.core.basin.
  classify`, or the delayed loop's :mod:`k4_formation_agent.core.basin_delay`), its
  settling time in steps of the scenario's dt, each sample's closest approach;
* ``runs`` cells: one closed-loop run per sample, the centralised model
  (:func:`k4_formation_agent.core.model.simulate`) or, with ``world: mujoco``, the agents'
  computations on the physics (:func:`.emulation.emulate`): its outcome, steps, closest
  approach, contacts, and the time to the formation against the lower bound T_opt
  (:func:`k4_formation_agent.core.analysis.time_lower_bound_opt`).

Numpy, no ROS.  The compiled basin kernel runs single-threaded inside a task.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import functools
import hashlib
import json
import math
import time
from typing import Any

from k4_formation_agent.core.analysis import time_lower_bound_opt
from k4_formation_agent.core.basin import (classify, CONVERGED, DEADLOCK, DIVERGED,
                                           UNSETTLED)
from k4_formation_agent.core.basin_delay import classify_delayed
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.model import simulate
from k4_formation_agent.core.world import controlled_points
import numpy as np

from .sweepfile import sample_starts

__all__ = ['Task', 'run_task']


@dataclass(frozen=True)
class Task:
    """One chunk of one cell (everything a worker needs, nothing it must look up)."""

    cell_key: str
    chunk: int
    kind: str
    params_json: str          # the cell's scenario, JSON (sorted keys: a cache key too)
    shape_index: int
    seed: int
    box: float
    indices: tuple[int, ...]
    tolerance: float
    horizon_steps: float
    max_horizon: float
    t_opt_limit: float = 0.0
    fixed_step: bool = False

    @property
    def name(self) -> str:
        """Return the task's name for the scheduler (unique in a sweep)."""
        digest = hashlib.sha1(self.cell_key.encode()).hexdigest()[:12]
        return f'k4sweep-{digest}-{self.chunk}'


@functools.lru_cache(maxsize=64)
def _config(params_json: str):
    """Return the checked scenario of a cell (once per process: a hybrid law seeks c*)."""
    return parse(json.loads(params_json), positions_required=False)


def run_task(task: Task) -> dict[str, Any]:
    """Run one task; return its per-sample results and its wall time [s]."""
    t0 = time.monotonic()
    cfg = _config(task.params_json)
    robots, theta = sample_starts(cfg, task.box, task.seed, task.shape_index, task.indices)
    out = _basin(task, cfg, robots, theta) if task.kind == 'basin' else _runs(task, cfg, robots,
                                                                              theta)
    out.update(cell=task.cell_key, chunk=task.chunk, indices=list(task.indices),
               wall=time.monotonic() - t0)
    return out


def _basin(task: Task, cfg, robots: np.ndarray, theta: np.ndarray) -> dict[str, Any]:
    spec, sim = cfg.spec, cfg.sim
    z0 = np.full(len(robots), sim.initial_virtual_z)
    theta0 = theta if spec.unicycle else None
    # the basin kernel integrates the controlled points (a unicycle's hand point), the delayed
    # loop's the robots themselves: the same starts either way
    points = controlled_points(robots, theta, spec.kinematics, spec.hand_offset)
    if spec.loop_delay_steps > 0:
        res = classify_delayed(spec, robots, z0, task.tolerance, sim.dt,
                               horizon_steps=int(task.horizon_steps), theta0=theta0,
                               max_horizon_steps=task.max_horizon)
    elif task.fixed_step:          # the robots' own loop: dt * gain, no cap, checked often
        res = classify(spec, points, z0, task.tolerance, max_move=None, step=sim.dt * spec.gain,
                       horizon_steps=int(math.ceil(task.horizon_steps)), max_extensions=0,
                       chunk=5, theta0=theta0, max_horizon_steps=task.max_horizon)
    else:
        res = classify(spec, points, z0, task.tolerance, horizon_steps=int(task.horizon_steps),
                       theta0=theta0, max_horizon_steps=task.max_horizon)
    outcome = res.outcome.copy()
    steps = res.settling_time / sim.dt
    out = {'min_separation': [float(x) for x in res.min_separation],
           'sample_steps': int(res.sample_steps)}
    if task.fixed_step:
        t_opt = np.array([time_lower_bound_opt(spec, p) for p in points])
        ratio = res.settling_time / t_opt
        late = (outcome == CONVERGED) & ~(ratio <= task.t_opt_limit)
        outcome[late] = UNSETTLED                   # at the formation, but past the limit
        steps[late] = np.nan
        out['t_opt'] = t_opt.tolist()
        out['t_over_t_opt'] = [float(r) if o == CONVERGED else None
                               for r, o in zip(ratio, outcome)]
    out.update(outcome=outcome.tolist(),
               steps=[None if not np.isfinite(s) else float(s) for s in steps])
    return out


def _runs(task: Task, cfg, robots: np.ndarray, theta: np.ndarray) -> dict[str, Any]:
    spec, sim = cfg.spec, cfg.sim
    keys = ('outcome', 'steps', 'min_separation', 'contacts', 't_opt', 't_over_t_opt')
    out: dict[str, list] = {k: [] for k in keys}
    for p0, th in zip(robots, theta):
        points = controlled_points(p0, th, spec.kinematics, spec.hand_offset)
        t_opt = time_lower_bound_opt(spec, points)
        if cfg.world.physics:
            converged, diverged, deadlock, steps, sep, contacts = _mujoco(cfg, p0, th, task)
        else:
            steps = sim.max_steps
            if task.t_opt_limit > 0 and t_opt > 0:
                steps = min(steps, int(math.ceil(task.t_opt_limit * t_opt / sim.dt)))
            res = simulate(spec, p0, sim.initial_virtual_z, sim.dt, steps, task.tolerance,
                           headings=th)
            converged, diverged, deadlock = res.converged, res.diverged, res.deadlock
            steps, sep, contacts = res.steps, res.safety['min_separation'], 0
        outcome = (CONVERGED if converged else DIVERGED if diverged
                   else DEADLOCK if deadlock else UNSETTLED)
        t = steps * sim.dt
        out['outcome'].append(outcome)
        out['steps'].append(float(steps) if converged else None)
        out['min_separation'].append(float(sep))
        out['contacts'].append(int(contacts))
        out['t_opt'].append(float(t_opt))
        out['t_over_t_opt'].append(float(t / t_opt) if converged and t_opt > 0 else None)
    return out


def _mujoco(cfg, p0: np.ndarray, th: np.ndarray, task: Task):
    """One run of the agents' computations on a MuJoCo world from ``(p0, th)``."""
    from .emulation import emulate        # deferred for start-up: mujoco loads only for
    from .worlds import make_world        # physics cells (start-up)
    steps = cfg.sim.max_steps
    t_opt = time_lower_bound_opt(cfg.spec, controlled_points(p0, th, cfg.spec.kinematics,
                                                             cfg.spec.hand_offset))
    if task.t_opt_limit > 0 and t_opt > 0:
        steps = min(steps, int(math.ceil(task.t_opt_limit * t_opt / cfg.sim.dt)))
    start = replace(cfg, sim=replace(cfg.sim, initial_positions=np.array(p0),
                                     headings=np.array(th), convergence_tolerance=task.tolerance,
                                     max_steps=steps))
    summary, _ = emulate(start, make_world(start))
    note = summary.get('note') or ''
    return (summary['converged'], 'diverged' in note, summary.get('deadlock') is not None,
            summary['steps'], summary.get('min_separation', np.inf),
            len(summary.get('contacts') or []))
