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
``loop_delay_ms`` p99).

Compensation leaves the neighbours' motion during the loop late, and in the stiff modes of a
badly conditioned law (the paper's example: lambda_max / lambda_min = 99) that lateness
rings longer than the slowest mode takes: at 100 ms the paper's law at gain 1 is two times
slower than without delay, and no scalar gain helps enough.  :func:`delay_gains` proposes
what does: the per-agent gains that minimise kappa (:func:`.analysis.recommend_gains`, a
diagonal metric on the gradient flow, so the equilibria and their stability types, and
with them the paper's certificate, are unchanged) with the largest gain whose delayed
loop at the target stays within :data:`CONDITIONED_SLACK` of its own delay-free loop
(docs/robustness.md).  Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math

from .analysis import recommend_gains, with_gains
from .laws import ControlLaw
from .linearization import delay_bound, delayed_loop_radius, linearize
from .settings import FormationConfig
from .spec import FormationSpec

__all__ = ['CONDITIONED_SLACK', 'DelayGains', 'DelayVerdict', 'MARGINS', 'MAX_ANALYSED_STEPS',
           'MAX_CONDITIONED_STEPS', 'declared_delay', 'delay_gains', 'delay_lines',
           'delay_verdict']

#: Loops longer than this many steps are not analysed (the matrix grows with 8 d).
MAX_ANALYSED_STEPS = 200
#: :func:`delay_gains` scans these margins dt * gain * lambda_max, largest first (not above
#: 0.8: far from the target the cubic law is stiffer than at it, and whole runs of the
#: paper's shape with its per-agent gains diverged from 2 of 20 starts at 1.0 with a 50 ms
#: loop, 4 of 20 at 1.5 without delay; at 0.8 none, up to 100 ms: docs/robustness.md) ...
MARGINS = (0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.15, 0.1, 0.05)
#: ... for the first whose delayed loop needs at most this factor of its own delay-free
#: loop's steps per tenfold error reduction.
CONDITIONED_SLACK = 1.1
#: Longer loops get no proposal (each margin costs two eigenproblems of size 9 + 8 d).
MAX_CONDITIONED_STEPS = 50


@dataclass(frozen=True)
class DelayGains:
    """Per-agent gains and a gain for a loop of d steps (:func:`delay_gains`)."""

    agent_gains: tuple[float, float, float, float]
    virtual_gain: float | None   # None for the gradient law
    gain: float             # [1/(m^2 s)]
    margin: float           # dt * gain * lambda_max with these gains
    radius_free: float      # their linearised loop without delay
    radius_delayed: float   # ... with the loop, own_motion compensation

    def params(self) -> dict[str, float | list[float]]:
        """Return the config keys that apply these settings (agents and simulator)."""
        out: dict[str, float | list[float]] = {'agent_gains': list(self.agent_gains),
                                               'gain': self.gain}
        if self.virtual_gain is not None:
            out['virtual_gain'] = self.virtual_gain
        return out

    def applied_to(self, spec: FormationSpec) -> FormationSpec:
        """Return ``spec`` with these gains and this gain."""
        return replace(spec, agent_gains=self.agent_gains, gain=self.gain,
                       virtual_gain=(spec.virtual_gain if self.virtual_gain is None
                                     else self.virtual_gain), input_warning=None)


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
    #: what makes the loop as fast as without delay (printed when faster than the
    #: configured law's loop)
    gains: DelayGains | None = None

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
    that is the law judged there.  Gains for the loop (:func:`delay_gains`) are proposed
    for the unlimited law only: robots with a top speed met the delay goals without them,
    and on the paper's shape at 0.5 m/s the proposed gains left 1 start in 100 unsettled
    that gain 1 brings home (docs/robustness.md).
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
                        delayed_loop_radius(spec, dt, d, True), spec.delay_compensation,
                        None if spec.limited else delay_gains(spec, dt, d))


def _per_decade(radius: float) -> float:
    return -1.0 / math.log10(radius) if 0.0 < radius < 1.0 else math.inf


def delay_gains(spec: FormationSpec, dt: float, d: int) -> DelayGains | None:
    """
    Propose per-agent gains and a gain for a loop of ``d`` steps, with ``own_motion``.

    The gains minimise kappa for the configured law, virtual agent and alpha; the gain is
    the largest of :data:`MARGINS` (as dt * gain * lambda_max) whose delayed loop at the
    target is within :data:`CONDITIONED_SLACK` of the same gains' delay-free loop.  None
    when ``d`` is 0 or beyond :data:`MAX_CONDITIONED_STEPS`, or no margin qualifies.  A
    linearisation at the target: far from it the cubic law is stiffer, which the margins
    below Euler's 2 leave room for (measured: docs/robustness.md).
    """
    if d < 1 or d > MAX_CONDITIONED_STEPS:
        return None
    rec = recommend_gains(spec)
    metric = with_gains(spec, list(rec.agent_gains) + [rec.virtual_gain])
    lam = linearize(metric).lambda_max
    for m in MARGINS:
        trial = replace(metric, gain=m / (dt * lam))
        free = delayed_loop_radius(trial, dt, 0)
        delayed = delayed_loop_radius(trial, dt, d, True)
        if _per_decade(delayed) <= CONDITIONED_SLACK * _per_decade(free):
            return DelayGains(rec.agent_gains, rec.virtual_gain if spec.virtual_index is not None
                              else None, trial.gain, m, free, delayed)
    return None


def _steps(radius: float) -> str:
    return f'{_per_decade(radius):.4g} steps per tenfold error reduction'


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
    g = v.gains
    if g is not None and g.radius_delayed < v.radius_own:
        z = f', virtual_gain: {g.virtual_gain:.4g}' if g.virtual_gain is not None else ''
        lines.append(
            f'    for this loop (own_motion; per-agent gains, same equilibria): agent_gains: '
            f"[{', '.join(f'{x:.4g}' for x in g.agent_gains)}]{z}, gain: {g.gain:.4g} "
            f'(dt*gain*lambda_max = {g.margin:g}): {_steps(g.radius_delayed)} with the '
            f'loop, {_steps(g.radius_free)} without')
    return lines
