"""
The checks and diagnostics of a scenario that need the model or the analysis (numpy only).

:mod:`.settings` reads every key and applies every rule that needs no model; this module
completes what it read:

* **refusals** (one line, :class:`.errors.ConfigError` / :class:`.errors.StabilityError`):
  a rounded distance set that even the least-squares planar fit (the gradient law's limit)
  misses by more than its rounding explains; a virtual tetrahedron that is flat to rounding
  (naming the agents that work and the recommended setting); a hybrid law without an
  incorrect critical point to switch below; ``dt * gain * lambda_max >= 2``;
* **resolutions**: the hybrid law's c* searched when not given; a tolerance below what the
  law can reach with rounded distances raised to it;
* **warnings** (one line each): rounded input, a tolerance above 1 % of the shortest
  distance, an Euler margin close to 2 or needlessly small, the hybrid switch's dt bound,
  alpha's range and a kappa far above the recommendation's.

Nodes and tools read their settings, then call :func:`check_scenario` /
:func:`check_agent` (or the one-call :func:`load`, :func:`parse`, :func:`parse_agent`), then
:func:`scenario_warnings`.
"""

from __future__ import annotations

from dataclasses import replace
import importlib.util
from typing import Any, Mapping

from .analysis import conditioning_warnings, recommend, working_virtual_agents
from .critical import find_critical_points
from .errors import ConfigError
from .geometry import judge_fit, RealizabilityError, triangle_is_degenerate, TRIANGLES
from .keys import AGENT
from .laws import ControlLaw
from .linearization import euler_stability, hybrid_dt_bound, law_fit
from .rosyaml import load_yaml
from .settings import (AgentSettings, check_agent_loop, FormationConfig, live_value, read_agent,
                       read_scenario, read_spec, tolerance_warnings)
from .spec import FormationSpec

__all__ = ['FIT_TOLERANCE_FACTOR', 'SLOW_WARN_MARGIN', 'STABILITY_WARN_MARGIN', 'apply_live',
           'check_agent', 'check_scenario', 'check_spec', 'config_warnings', 'fit_tolerance',
           'hybrid_warnings', 'load', 'parse', 'parse_agent', 'parse_spec',
           'scenario_warnings', 'with_hybrid', 'world_warnings']

#: Margin dt * gain * lambda_max above which a config gets a warning (error at 2).
STABILITY_WARN_MARGIN = 1.8
#: Margin below which a config gets a warning that it is needlessly slow.
SLOW_WARN_MARGIN = 0.01
#: A tolerance below the law's fit residual (rounded distances) is raised to this many times it:
#: the run approaches the fit, so the residual itself is reached only in the limit.
FIT_TOLERANCE_FACTOR = 1.1


# --- the formation -----------------------------------------------------------------------------

def check_spec(spec: FormationSpec) -> FormationSpec:
    """
    Complete a spec read by :func:`.settings.read_spec`; return it checked and resolved.

    Judges a rounded distance set by the least-squares fit, refuses a flat virtual
    tetrahedron, and resolves the hybrid law's c* (searched when not given).
    """
    real = spec.realizability
    if real is not None and real.fit_needed:
        fit = law_fit(FormationSpec(d2=spec.d2, law=ControlLaw.GRADIENT))[2]
        try:
            real = judge_fit(spec.d2, spec.distances_key, real, fit)
        except RealizabilityError as err:
            raise ConfigError(str(err)) from None
        spec = replace(spec, realizability=real, input_warning=real.warning)
    if spec.aligned and spec.jacobi:
        raise ConfigError('preconditioner: jacobi does not apply to control_law: aligned (its '
                          'rate is already the gain on every mode of the shape); use none')
    if spec.virtual_index is not None:
        _check_virtual_base(spec)
    if spec.switching:
        spec = with_hybrid(spec, spec.switch_margin, spec.critical_value)
    return spec


def _check_virtual_base(spec: FormationSpec) -> None:
    """
    Refuse a flat virtual tetrahedron, naming the agents that would work.

    The virtual tetrahedron with apex ``virtual_agent`` is flat when the other three agents
    are collinear, exactly or to within rounding (its lambda_min is then zero to working
    precision for any alpha).
    """
    base = next(t for t in TRIANGLES if spec.virtual_agent not in t)
    working, ratios = working_virtual_agents(spec)
    if spec.virtual_agent in working and not triangle_is_degenerate(spec.d2, base):
        return
    labels = ' '.join(str(v + 1) for v in base)
    how = ('collinear' if triangle_is_degenerate(spec.d2, base) else
           f'collinear to within rounding (lambda_min/lambda_max = '
           f'{ratios[spec.virtual_agent]:.1g} for any alpha)')
    if working:
        rec = recommend(spec)
        others = (f'virtual agents that work: {", ".join(str(v + 1) for v in working)} '
                  f'(best: virtual_agent: {rec.virtual_agent + 1}, alpha: {rec.alpha:.4g})')
    else:
        others = 'no agent works (the formation is nearly collinear)'
    raise ConfigError(
        f'virtual_agent: {spec.virtual_agent + 1} is degenerate for the virtual law: agents '
        f'{labels} are {how}, so its virtual tetrahedron is flat; {others}')


def with_hybrid(spec: FormationSpec, switch_margin: float | None = None,
                critical_value: float | None = None) -> FormationSpec:
    """
    Return ``spec`` under the hybrid law (the lifted one stays), c* given or searched.

    The search is :mod:`.critical`'s (cached).

    Raises a one-line :class:`ConfigError` when the search finds no incorrect critical point
    (the switch would certify nothing).
    """
    if critical_value is None:
        search = find_critical_points(spec.d2)
        critical_value = search.critical_value
        if critical_value is None:
            raise ConfigError(
                f'control_law: {spec.law.value if spec.switching else "hybrid"} needs an '
                f'incorrect critical point of the gradient potential to switch below, and none '
                f'was found from {search.starts} starts; use control_law: virtual')
    margin = spec.switch_margin if switch_margin is None else switch_margin
    law = spec.law if spec.switching else ControlLaw.HYBRID
    return replace(spec, law=law, switch_margin=margin,
                   critical_value=critical_value)


def fit_tolerance(spec: FormationSpec, tolerance: float) -> tuple[float, str | None]:
    """
    Return the tolerance [m] a run can meet, and a warning if it had to be raised.

    Exact distances: ``tolerance`` unchanged.  Distances planar only to rounding: the law
    settles on its fit (:func:`.model.law_fit`), which misses a distance by its residual; a
    tolerance below that is raised to :data:`FIT_TOLERANCE_FACTOR` x the residual.  0 stays 0.
    """
    if spec.input_warning is None or tolerance <= 0:
        return tolerance, None
    final = spec.with_law(ControlLaw.GRADIENT) if spec.switching else spec   # where it settles
    residual = law_fit(final)[2]
    if tolerance >= FIT_TOLERANCE_FACTOR * residual:
        return tolerance, None
    raised = FIT_TOLERANCE_FACTOR * residual
    return raised, (f'convergence_tolerance: {tolerance:.3g} m is below what the {spec.law.value}'
                    f' law can reach with these rounded distances (its limit misses a distance '
                    f'by {residual:.3g} m): raised to {raised:.3g} m')


# --- whole settings ----------------------------------------------------------------------------

def check_scenario(cfg: FormationConfig) -> FormationConfig:
    """Complete a scenario read by :func:`.settings.read_scenario` (spec, tolerance, world)."""
    if cfg.world.physics and importlib.util.find_spec('mujoco') is None:
        raise ConfigError('world: mujoco needs the mujoco package, which is not installed: '
                          'pip install mujoco==4.1.0 (requirements.txt has it; rerun the '
                          'set-up)')
    spec = check_spec(cfg.spec)
    tolerance, warning = fit_tolerance(spec, cfg.sim.convergence_tolerance)
    return replace(cfg, spec=spec, sim=replace(cfg.sim, convergence_tolerance=tolerance,
                                               tolerance_warning=warning))


def check_agent(settings: AgentSettings) -> AgentSettings:
    """Complete an agent's settings read by :func:`.settings.read_agent`."""
    return replace(settings, spec=check_spec(settings.spec))


def parse_spec(raw: Mapping[str, Any]) -> FormationSpec:
    """Read and check the formation keys of ``raw``: :func:`.settings.read_spec` + checks."""
    return check_spec(read_spec(raw))


def parse(raw: Mapping[str, Any], *, strict: bool = True,
          positions_required: bool = True) -> FormationConfig:
    """Read and check a whole scenario: :func:`.settings.read_scenario` + checks."""
    return check_scenario(read_scenario(raw, strict=strict,
                                        positions_required=positions_required))


def parse_agent(raw: Mapping[str, Any]) -> AgentSettings:
    """Read and check an agent's keys: :func:`.settings.read_agent` + checks."""
    return check_agent(read_agent(raw))


def load(path: str, node_names: tuple[str, ...] = ('/simulator',),
         strict: bool = True, positions_required: bool = True) -> FormationConfig:
    """Read a params file as ``node_names`` see it, then :func:`parse` it."""
    return parse(load_yaml(path, node_names), strict=strict,
                 positions_required=positions_required)


# --- warnings ----------------------------------------------------------------------------------

def hybrid_warnings(spec: FormationSpec, dt: float) -> list[str]:
    """Warn when dt is past the hybrid switch's discrete-time bound (see hybrid_dt_bound)."""
    curvature, dt_max = hybrid_dt_bound(spec)
    if dt < dt_max:
        return []
    return [f'dt: {dt:g} s is past the discrete-time bound of the hybrid switch: the gradient '
            f'potential may rise under Euler steps below the switch level (largest curvature '
            f'sampled there {curvature:.4g} m^2), so the certificate does not cover this step; '
            f'largest safe dt {dt_max:.4g} s']


def config_warnings(spec: FormationSpec, dt: float, conditioning: bool = True,
                    tolerance: float | None = None) -> list[str]:
    """
    Warnings about a valid config; raises :class:`.errors.StabilityError` past the Euler bound.

    With ``conditioning`` also :func:`.analysis.conditioning_warnings` (alpha's range and a
    kappa far above the recommended setting's; about 60 ms); with a ``tolerance`` [m] also
    :func:`.settings.tolerance_warnings`.
    """
    out = [spec.input_warning] if spec.input_warning else []
    if tolerance is not None:
        out += tolerance_warnings(spec, tolerance)
    if spec.deadlock_then and not spec.safe:
        out.append(f'deadlock_then: {list(spec.deadlock_then)} has no effect without the safety '
                   'filter (safety_distance: 0): there is no deadlock to go on from')
    if spec.switching:
        euler_stability(spec.with_law(ControlLaw.GRADIENT), dt)   # the gradient phases
        if conditioning:
            out += hybrid_warnings(spec, dt)
    margin, lin = euler_stability(spec, dt)
    if conditioning and not spec.aligned:          # alpha and kappa: the paper's laws'
        out += conditioning_warnings(spec)
    if margin < SLOW_WARN_MARGIN and not lin.degenerate:
        out.append(f'dt*gain*lambda_max = {margin:.3g}: the rates of the law scale with gain and '
                   f'the square of the formation size, so the slowest mode needs about '
                   f'{lin.steps_per_decade(dt * spec.gain):.3g} steps per tenfold error '
                   f'reduction; gain {spec.gain / margin:.3g} (margin 1) would need '
                   f'{lin.steps_per_decade(1.0 / lin.lambda_max):.3g}')
    if margin > STABILITY_WARN_MARGIN:
        out.append(f'dt*gain*lambda_max = {margin:.3g} is close to the explicit-Euler bound 2 '
                   f'(lambda_max = {lin.lambda_max:.4g}); transients far from the target may '
                   f'diverge: consider dt < '
                   f'{STABILITY_WARN_MARGIN / 2 * lin.max_stable_dt(spec.gain):.4g}')
    return out


def scenario_warnings(cfg: FormationConfig) -> list[str]:
    """Every warning about a checked scenario, one line each (StabilityError past the bound)."""
    out = config_warnings(cfg.spec, cfg.sim.dt, tolerance=cfg.sim.convergence_tolerance)
    out += [cfg.sim.tolerance_warning] if cfg.sim.tolerance_warning else []
    return out + world_warnings(cfg)


def world_warnings(cfg: FormationConfig) -> list[str]:
    """Warn about a MuJoCo world's robots: wheels that clip the commands, bodies that touch."""
    spec, world = cfg.spec, cfg.world
    if not world.physics:
        return []
    out = []
    wheel = world.wheel_radius * world.max_wheel_speed
    if (spec.max_speed <= 0 or spec.max_turn_rate <= 0
            or spec.max_speed + spec.max_turn_rate * world.wheel_track / 2 > wheel * (1 + 1e-9)):
        out.append(f'max_speed + max_turn_rate x wheel_track / 2 exceeds what the wheels give '
                   f'(wheel_radius x max_wheel_speed = {wheel:.4g} m/s): commands of both at '
                   'their limits get clipped at the wheels (docs/physics.md)')
    bodies = 2 * world.robot_radius + 2 * spec.hand_offset
    if not spec.safe:
        out.append(f'safety_distance: 0 (off) with world: mujoco: the robots (radius '
                   f'{world.robot_radius:g} m) may collide; safety_distance >= 2 x '
                   f'robot_radius + 2 x hand_offset = {bodies:.3g} m keeps them apart '
                   '(docs/safety.md)')
    elif spec.safety_distance < bodies:
        out.append(f'safety_distance: {spec.safety_distance:g} m is below 2 x robot_radius + '
                   f'2 x hand_offset = {bodies:.3g} m: hand points that far apart leave the '
                   'bodies free to touch')
    return out


# --- live sets ---------------------------------------------------------------------------------

def apply_live(settings: AgentSettings, changes: Mapping[str, Any]) -> AgentSettings:
    """
    Validate live changes ``{name: value}`` on an agent together; return its new settings.

    ``gain``, ``agent_gains`` and ``virtual_gain`` are checked as at start-up (positive,
    finite; ``loop_delay`` below ``input_timeout``) and, all changes applied, against the
    explicit-Euler bound with the agent's ``dt``; of ``agent_gains`` (a 4-list) each agent
    applies its own entry.  Raises :class:`ConfigError`, or ``StabilityError`` past the
    bound, with a one-line reason; the old settings stay.
    """
    values = {name: live_value(AGENT, name, value) for name, value in changes.items()}
    for name in ('input_timeout', 'loop_delay'):
        if name in values:
            settings = replace(settings, **{name: values.pop(name)})
    check_agent_loop(settings.loop_delay, settings.input_timeout)
    if not values:
        return settings
    spec = replace(settings.spec, **values)
    config_warnings(spec, settings.dt, conditioning=False)  # StabilityError past the bound
    return replace(settings, spec=spec)
