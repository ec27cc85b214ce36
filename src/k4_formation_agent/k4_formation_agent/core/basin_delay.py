"""
The basin of the delayed loop: ``loop_delay_steps`` d > 0 over many samples (numpy only).

:func:`.basin.classify` shortens each sample's step far from the target (a time
reparametrisation of the continuous law); a delay counts steps, so the delayed loop cannot be
reparametrised: it runs at the scenario's own ``dt`` with the centralised model's
:func:`.model.delayed_step` (every agent's command integrated d steps late, each compensating
its own motion or not, z not delayed), all samples at once.  Outcomes:

* converged: max |d_ij(p) - d_ij| <= tolerance (checked every ``chunk`` steps);
* diverged: the state turned non-finite or grew past 1e6 x the formation's size (the
  uncompensated delayed loop is unstable where ``dt * gain * lambda_max`` is past the delay
  bound);
* unsettled: anything else after the horizon (``horizon_factor`` x the delay-free loop's
  settling time at ``dt``, plus the speed limit's travel time, doubled up to
  ``max_extensions`` times while samples remain).  Incorrect equilibria and deadlocks are
  not told apart here (the deadlock watch and the Hessian test are the undelayed study's):
  a sample held there is unsettled.

The switching laws (hybrid, lifted) are not run here (their per-sample switch would split
the delay queues).
"""

from __future__ import annotations

from collections import deque
import math
from typing import Callable

import numpy as np

from .basin import _max_abs_error, BasinResult, CONVERGED, DIVERGED, UNSETTLED
from .errors import ConfigError
from .linearization import linearize
from .model import delayed_step
from .separation import pair_distances
from .spec import FormationSpec
from .world import controlled_points

__all__ = ['classify_delayed', 'delayed_horizon_steps']


def delayed_horizon_steps(spec: FormationSpec, e0: float, tolerance: float, dt: float,
                          horizon_factor: float = 3.0) -> float:
    """Return the initial horizon [steps of dt]: settling times of the delay-free loop."""
    lin = linearize(spec)
    if lin.degenerate:
        return math.inf
    rate = lin.decay_rate(dt * spec.gain)
    if rate <= 0:
        return math.inf
    base = horizon_factor * math.log(max(e0, 10 * tolerance) / tolerance) / rate
    if spec.max_speed > 0:
        base += horizon_factor * e0 / (2 * spec.max_speed) / dt
    return base + spec.loop_delay_steps


def classify_delayed(spec: FormationSpec, p0: np.ndarray, z0: np.ndarray, tolerance: float,
                     dt: float, horizon_factor: float = 3.0, max_extensions: int = 4,
                     chunk: int = 50, progress: Callable[[float], None] | None = None,
                     horizon_steps: int | None = None, theta0: np.ndarray | None = None,
                     max_horizon_steps: float = 1_000_000) -> BasinResult:
    """
    Integrate every sample of the delayed loop and classify it (see the module docstring).

    :param p0: ``(B, 4, 2)`` robot positions [m]; z0: ``(B,)`` [m]; theta0: ``(B, 4)`` [rad].
    :param dt: the step [s] (the scenario's).
    :param horizon_steps: the initial horizon [steps], instead of :func:`delayed_horizon_steps`.
    :param max_horizon_steps: budget of steps, extensions included.
    """
    if spec.switching:
        raise ConfigError('loop_delay_steps: the basin study of the delayed loop runs the '
                          f'virtual and gradient laws, not {spec.law.value}')
    b = p0.shape[0]
    robots = np.array(p0, dtype=float)
    z = np.array(z0, dtype=float)
    theta = np.zeros((b, 4)) if theta0 is None else np.array(theta0, dtype=float).reshape(b, 4)
    points = controlled_points(robots, theta, spec.kinematics, spec.hand_offset)
    e0 = float(np.max(_max_abs_error(spec, points))) if b else 1.0
    steps = (float(horizon_steps) if horizon_steps is not None
             else delayed_horizon_steps(spec, e0, tolerance, dt, horizon_factor))
    if steps > max_horizon_steps:
        raise ConfigError(f'loop_delay_steps: the delayed loop needs {steps:.3g} steps per '
                          f'sample, beyond the budget of {max_horizon_steps:.3g}')
    total = int(math.ceil(steps / chunk)) * chunk
    outcome = np.full(b, UNSETTLED)
    settle = np.full(b, np.nan)
    separation = pair_distances(points).min(axis=-1)
    active = np.arange(b)
    queue: deque = deque()
    done = extensions = sample_steps = 0
    budget_reached = False
    limit = 1e6 * spec.scale
    while active.size:
        while done < total and active.size:
            with np.errstate(invalid='ignore', over='ignore'):    # diverging samples overflow
                for _ in range(chunk):
                    out = delayed_step(spec, robots[active], theta[active], z[active], dt,
                                       queue)
                    robots[active], theta[active], z[active] = out.robots, out.theta, out.z
                    pts = controlled_points(robots[active], theta[active], spec.kinematics,
                                            spec.hand_offset)
                    separation[active] = np.fmin(separation[active],
                                                 pair_distances(pts).min(axis=-1))
                pts = controlled_points(robots[active], theta[active], spec.kinematics,
                                        spec.hand_offset)
                za = np.abs(z[active])
                bad = ~(np.all(np.isfinite(pts), axis=(1, 2)) & np.isfinite(za)
                        & (np.max(np.abs(pts), axis=(1, 2)) <= limit) & (za <= limit))
                err = _max_abs_error(spec, pts)
            sample_steps += chunk * active.size
            done += chunk
            conv = ~bad & (err <= tolerance)
            outcome[active[bad]] = DIVERGED
            outcome[active[conv]] = CONVERGED
            settle[active[conv]] = done * dt
            keep = ~(bad | conv)
            active = active[keep]
            for k in range(len(queue)):                   # the queues follow their samples
                queue[k] = queue[k][keep]
            if progress is not None:
                progress(min(1.0, 1.0 - active.size / max(b, 1) * (1 - done / (total * 2 ** (
                    max_extensions - extensions)))))
        if not active.size or extensions >= max_extensions:
            break
        if 2 * total > max_horizon_steps:
            budget_reached = True
            break
        extensions += 1
        total *= 2
    if progress is not None:
        progress(1.0)
    return BasinResult(outcome, settle, total * dt, extensions, [], sample_steps,
                       budget_reached, None, separation)
