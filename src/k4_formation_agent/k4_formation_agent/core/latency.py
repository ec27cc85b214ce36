"""
The loop's delay judged at the target: the uncompensated bound, and what compensation changes.

A loop delay D (measurement age plus command latency) makes every command act d = ceil(D/dt)
steps after the state it answers.  Near the target the uncompensated law is the recursion
x(k+1) = x(k) - a x(k-d) in its stiffest mode, a = dt * gain * lambda_max, stable only for
``a < 2 sin(pi / (2(2d + 1)))`` (:func:`.linearization.delay_bound`).  The whole linearised
loop (:func:`.linearization.delayed_loop_radius`) says more: its spectral radius with and
without ``own_motion`` compensation (each agent's own term then acts without delay; only its
neighbours' motion during the loop is late), and the steps per tenfold error reduction
against the delay-free loop.  ``check_config`` and ``analyze`` print this
(:func:`delay_lines`) for a declared delay (``loop_delay_steps``; ``measurement_delay`` +
``command_delay``) or one measured on a run (``--loop-delay``, e.g. a summary's
``loop_delay_ms`` p99).  Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from .laws import ControlLaw
from .linearization import delay_bound, delayed_loop_radius, linearize
from .settings import FormationConfig
from .spec import FormationSpec

__all__ = ['DelayVerdict', 'MAX_ANALYSED_STEPS', 'declared_delay', 'delay_lines',
           'delay_verdict']

#: Loops longer than this many steps are not analysed (the matrix grows with 8 d).
MAX_ANALYSED_STEPS = 200


@dataclass(frozen=True)
class DelayVerdict:
    """The delay bound and the linearised loop at the target for one loop delay."""

    delay: float            # [s]
    steps: int              # d = ceil(delay / dt)
    source: str             # where the delay comes from
    margin: float           # a = dt * gain * lambda_max
    bound: float            # 2 sin(pi / (2 (2d + 1)))
    radius_free: float      # spectral radius without delay
    radius_off: float       # with the delay, uncompensated
    radius_own: float       # with the delay, own_motion compensation
    compensation: str       # the configured delay_compensation

    @property
    def within_bound(self) -> bool:
        """Tell whether the uncompensated law is within the delay bound (a < bound)."""
        return self.margin < self.bound


def declared_delay(cfg: FormationConfig) -> tuple[float, str]:
    """Return the loop delay [s] a scenario declares and its source (0 when none)."""
    spec, sim = cfg.spec, cfg.sim
    if sim.lockstep:
        return spec.loop_delay_steps * sim.dt, f'loop_delay_steps {spec.loop_delay_steps}'
    delay = sim.measurement_delay + sim.command_delay
    jitter = sim.measurement_jitter + sim.command_jitter
    return delay, ('measurement_delay + command_delay' + (f' (+- {jitter:g} s jitter)'
                                                          if jitter else ''))


def delay_verdict(spec: FormationSpec, dt: float, delay: float,
                  source: str = 'given') -> DelayVerdict | None:
    """
    Judge a loop delay [s] at the target (None for no delay or one too long to analyse).

    At the target a hybrid or lifted law runs the gradient law (it switched for good), so
    that is the law judged there.
    """
    if delay <= 0:
        return None
    if spec.switching:
        spec = spec.with_law(ControlLaw.GRADIENT)
    d = max(1, math.ceil(delay / dt - 1e-9))
    if d > MAX_ANALYSED_STEPS:
        return None
    a = dt * spec.gain * linearize(spec).lambda_max
    return DelayVerdict(delay, d, source, a, delay_bound(d),
                        delayed_loop_radius(spec, dt, 0),
                        delayed_loop_radius(spec, dt, d, False),
                        delayed_loop_radius(spec, dt, d, True), spec.delay_compensation)


def _steps(radius: float) -> str:
    return f'{-1.0 / math.log10(radius):.4g} steps per tenfold error reduction'


def _rate(radius: float) -> str:
    if radius >= 1.0:
        return f'spectral radius {radius:.4g}: unstable (it oscillates or diverges)'
    return f'spectral radius {radius:.6g}: stable, {_steps(radius)}'


def delay_lines(v: DelayVerdict) -> list[str]:
    """Return the human-readable lines of a verdict (``check_config``, ``analyze``)."""
    within = 'within' if v.within_bound else 'BEYOND'
    lines = [
        f'  delay: a loop of {v.delay * 1e3:.4g} ms ({v.source}) = {v.steps} step(s)',
        f'    delay_compensation: off: dt*gain*lambda_max = {v.margin:.3g} is {within} the '
        f'delay bound 2 sin(pi/(2(2d+1))) = {v.bound:.3g} for d = {v.steps}; linearised loop '
        f'at the target: {_rate(v.radius_off)}',
        f'    delay_compensation: own_motion: {_rate(v.radius_own)}'
        + (f' (delay-free: {_steps(v.radius_free)})' if v.radius_free < 1.0 else ''),
        f'    in force: {v.compensation}',
    ]
    return lines
