"""
Per-node settings read from the key table (pure Python + numpy, no model, no analysis).

Every value is read by the key table's generic reader (:func:`.keys.read`), which applies
the key's record (rcl's type, integers accepted for doubles; an array's count; ``positive`` /
``nonneg`` / ``nonzero``; an integer's range, a string's choices): a bad value raises
:class:`.errors.ConfigError`, one line naming the key and the value.  On top of that, the
rules between keys that need no model (a turn-rate limit only for unicycles, drops only in
real time, ...) and the geometry of the distances (:func:`.geometry.check_realizable`).

What needs the model or the analysis (a rounded set judged by the law's fit, a flat virtual
tetrahedron, c*, the Euler bound) is :mod:`.checks`' job: nodes read here, then run the checks.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import numpy as np

from .errors import ConfigError
from .geometry import check_realizable, EDGES, RealizabilityError, rounding_of
from .keys import check_known_keys, live_keys, read
from .kinematics import Kinematics
from .laws import ControlLaw
from .rosyaml import load_yaml
from .separation import pair_distances
from .spec import FormationSpec
from .world import controlled_points

__all__ = [
    'ALPHA_MAX_FACTOR', 'AgentSettings', 'BridgeSettings', 'DEFAULT_TOLERANCE_RTOL',
    'FormationConfig', 'SimSettings', 'TOLERANCE_MAX_RTOL', 'TOLERANCE_WARN_RTOL', 'WorldSettings',
    'check_agent_loop', 'default_tolerance', 'live_value', 'read_agent', 'read_bridge',
    'read_scenario', 'read_scenario_file', 'read_spec', 'tolerance_warnings',
]


@dataclass(frozen=True)
class SimSettings:
    """What the simulator (and the centralised model) needs beyond :class:`FormationSpec`."""

    initial_positions: np.ndarray | None     # (4, 2) [m; world frame]; None: not given
    headings: np.ndarray = field(default_factory=lambda: np.zeros(4))  # (4,) [rad]
    initial_virtual_z: float = 1.0           # [m], nonzero
    dt: float = 0.01                         # [s]
    max_steps: int = 20000
    convergence_tolerance: float = 1e-3      # [m] on max |d_ij(p) - d_ij|; 0 disables
    #: True when ``convergence_tolerance`` was computed (:data:`DEFAULT_TOLERANCE_RTOL`).
    default_tolerance: bool = False
    #: Set when the tolerance was raised to what the law can reach (rounded distances).
    tolerance_warning: str | None = field(default=None, compare=False)
    lockstep: bool = True
    rate_hz: float = 100.0                   # [Hz] wall-clock rate in real-time mode
    realtime_priority: int = 0               # SCHED_FIFO of the real-time loop; 0: none
    command_timeout: float = 0.2             # [s wall] older commands count as zero velocity
    seed: int = 0
    measurement_noise: float = 0.0           # sigma / formation size
    measurement_drop: float = 0.0            # probability, real time only
    measurement_delay: float = 0.0           # [s wall], real time only
    measurement_jitter: float = 0.0          # [s wall], real time only
    command_delay: float = 0.0               # [s wall], real time only
    command_jitter: float = 0.0              # [s wall], real time only
    publish_poses: bool = False              # poses for pose_bridge instead of measurements
    input_timeout: float = 0.5               # [s] the agents' watchdog (the loop stays below)

    @property
    def loop_delay(self) -> float:
        """Return the longest loop delay declared [s]: both links' delays and jitters."""
        return sum((self.measurement_delay, self.measurement_jitter, self.command_delay,
                    self.command_jitter))


@dataclass(frozen=True)
class WorldSettings:
    """The world the simulator integrates and, for MuJoCo, its robots (TurtleBot3 Burger)."""

    kind: str = 'kinematic'          # 'kinematic' | 'mujoco'
    robot_radius: float = 0.105      # [m]
    wheel_radius: float = 0.033      # [m]
    wheel_track: float = 0.160       # [m]
    robot_mass: float = 1.0          # [kg]
    max_wheel_speed: float = 6.9     # [rad/s]
    max_wheel_torque: float = 0.5    # [N m]
    wheel_gain: float = 0.2          # [N m s/rad] the velocity actuators' gain
    friction: float = 1.0            # wheels on the floor
    physics_timestep: float = 0.002  # [s]

    @property
    def physics(self) -> bool:
        """Tell whether the world is MuJoCo's."""
        return self.kind == 'mujoco'


@dataclass(frozen=True)
class FormationConfig:
    """A whole scenario: the formation, the simulator's settings and its world."""

    spec: FormationSpec
    sim: SimSettings
    world: WorldSettings = field(default_factory=WorldSettings)


@dataclass(frozen=True)
class AgentSettings:
    """What one agent node needs: the formation, its step and the initial z."""

    spec: FormationSpec
    dt: float                  # [s], the simulator's step (z is integrated with it)
    initial_virtual_z: float   # [m], nonzero
    lockstep: bool
    input_timeout: float = 0.5  # [s wall]; real time: stale z -> zero command; 0 disables
    loop_delay: float = 0.0     # [s] real time: the loop compensated where none is reported


@dataclass(frozen=True)
class BridgeSettings:
    """What the pose bridge needs: the robots' kinematics, the pose topics, the timeout."""

    kinematics: Kinematics
    hand_offset: float                      # [m], unicycles
    pose_topics: tuple[str, ...] | None     # four topics, or None for NS/robot_<i>/pose
    pose_timeout: float                     # [s, node clock], > 0


def _present(raw: Mapping[str, Any]) -> dict[str, Any]:
    """Drop keys whose value is None (ROS reports unset parameters as None)."""
    return {k: v for k, v in raw.items() if v is not None}


# --- the formation -----------------------------------------------------------------------------

#: The virtual targets D^2 = d^2 + alpha^2 are stored in doubles: alpha beyond this many times
#: the shortest desired distance leaves d^2 fewer than six significant digits in D^2
#: (relative rounding eps alpha^2 / d_min^2 > 1e-6), far less than the planar check needs.
ALPHA_MAX_FACTOR = float(np.sqrt(1e-6 / np.finfo(float).eps))


def _distances(raw: Mapping[str, Any]) -> tuple[str, np.ndarray, float]:
    """Return (the key that gave them, d^2 (6,) [m^2], the rounding they carry [m])."""
    has_sq = 'desired_squared_distances' in raw
    has_d = 'desired_distances' in raw
    if has_sq == has_d:
        which = 'both' if has_sq else 'neither'
        raise ConfigError('desired_squared_distances / desired_distances: give exactly one '
                          f'(six values in edge order 12 13 14 23 24 34), got {which}')
    if has_sq:
        d2 = read(raw, 'desired_squared_distances')
        return 'desired_squared_distances', d2, rounding_of(d2, squared=True)
    given = read(raw, 'desired_distances')
    return 'desired_distances', given ** 2, rounding_of(given, squared=False)


def read_spec(raw: Mapping[str, Any]) -> FormationSpec:
    """
    Read the formation keys of ``raw`` (missing keys take their defaults).

    The distances' geometry is checked (triangle inequalities, collinearity, planarity);
    a rounded set whose verdict needs the least-squares fit, a flat virtual tetrahedron and
    the hybrid law's c* are left to :func:`.checks.check_spec`.
    """
    raw = _present(raw)
    dkey, d2, rounding = _distances(raw)
    try:
        realizability = check_realizable(d2, dkey, rounding)
    except RealizabilityError as err:
        raise ConfigError(str(err)) from None
    # default alpha: the formation's size.  Measured on 60 random shapes: the kappa-minimising
    # alpha is a median 0.92 x the size, and kappa at the size is a median 1.01 x (90 %:
    # 1.07 x) the best.  The paper's example sets alpha: 1 itself.
    alpha = read(raw, 'alpha')
    alpha = float(np.sqrt(np.mean(d2))) if alpha is None else alpha
    gain = read(raw, 'gain')
    law = ControlLaw(read(raw, 'control_law'))
    virtual_agent = read(raw, 'virtual_agent') - 1
    agent_gains = tuple(float(g) for g in read(raw, 'agent_gains'))
    kinematics = Kinematics(read(raw, 'kinematics'))
    max_turn_rate = read(raw, 'max_turn_rate')
    if max_turn_rate > 0 and kinematics is not Kinematics.UNICYCLE:
        raise ConfigError(f'max_turn_rate: {max_turn_rate!r} applies to kinematics: unicycle '
                          f'only (this is {kinematics.value}); remove it or set it to 0')
    spec = FormationSpec(d2=d2, alpha=alpha, law=law, gain=gain, virtual_agent=virtual_agent,
                         input_warning=realizability.warning, realizability=realizability,
                         distances_key=dkey, agent_gains=agent_gains,
                         virtual_gain=read(raw, 'virtual_gain'), kinematics=kinematics,
                         preconditioner=read(raw, 'preconditioner'),
                         max_speed=read(raw, 'max_speed'), max_turn_rate=max_turn_rate,
                         hand_offset=read(raw, 'hand_offset'),
                         safety_distance=read(raw, 'safety_distance'),
                         safety_gain=read(raw, 'safety_gain'),
                         deadlock_escape=read(raw, 'deadlock_escape'),
                         deadlock_then=read(raw, 'deadlock_then') or (),
                         delay_compensation=read(raw, 'delay_compensation'),
                         loop_delay_steps=read(raw, 'loop_delay_steps'))
    if spec.safety_distance >= spec.shortest_distance:
        raise ConfigError(
            f'safety_distance: {spec.safety_distance!r} m is not below the shortest desired '
            f'distance ({spec.shortest_distance:.4g} m): the formation itself would violate it')
    if law is not ControlLaw.GRADIENT and spec.alpha > ALPHA_MAX_FACTOR * spec.shortest_distance:
        raise ConfigError(
            f'alpha: {spec.alpha!r} m makes d^2 + alpha^2 lose the desired distances to '
            f'rounding (bound: {ALPHA_MAX_FACTOR:.3g} x the shortest distance = '
            f'{ALPHA_MAX_FACTOR * spec.shortest_distance:.3g} m); choose alpha near the '
            f'formation size ({spec.scale:.3g} m)')
    if law in (ControlLaw.HYBRID, ControlLaw.LIFTED):
        margin = read(raw, 'switch_margin')
        if margin > 1.0:
            raise ConfigError(f'switch_margin: must be in (0, 1] (a fraction of c*), '
                              f'got {margin!r}')
        spec = replace(spec, switch_margin=margin, critical_value=read(raw, 'critical_value'),
                       lift_window=read(raw, 'lift_window'))
    return spec


# --- tolerance ---------------------------------------------------------------------------------

#: The default ``convergence_tolerance``, relative to the shortest desired distance.
DEFAULT_TOLERANCE_RTOL = 1e-4
#: An explicit tolerance above this fraction of the shortest desired distance gets a warning
#: (:func:`tolerance_warnings`), above :data:`TOLERANCE_MAX_RTOL` it is refused: a formation
#: with an edge that far off is not the formation asked for.
TOLERANCE_WARN_RTOL = 0.01
TOLERANCE_MAX_RTOL = 0.1


def default_tolerance(spec: FormationSpec) -> float:
    """Return the default convergence tolerance [m]: 1e-4 x the shortest desired distance."""
    return DEFAULT_TOLERANCE_RTOL * spec.shortest_distance


def tolerance_warnings(spec: FormationSpec, tolerance: float) -> list[str]:
    """Warn about a tolerance above 1 % of the shortest desired distance (one line)."""
    d_min = spec.shortest_distance
    if tolerance > TOLERANCE_WARN_RTOL * d_min:
        return [f'convergence_tolerance: {tolerance:.3g} m is {tolerance / d_min:.1%} of the '
                f'shortest desired distance ({d_min:.3g} m): "converged" then allows an edge '
                f'that far off (the default is {DEFAULT_TOLERANCE_RTOL:g} x, '
                f'{default_tolerance(spec):.3g} m)']
    return []


def _tolerance(raw: Mapping[str, Any], spec: FormationSpec) -> tuple[float, bool]:
    tol = read(raw, 'convergence_tolerance')
    if tol is None:
        return default_tolerance(spec), True
    d_min = spec.shortest_distance
    if tol > TOLERANCE_MAX_RTOL * d_min:
        raise ConfigError(
            f'convergence_tolerance: {raw["convergence_tolerance"]!r} m is '
            f'{tol / d_min:.3g} x the shortest desired distance ({d_min:.3g} m), above the '
            f'bound {TOLERANCE_MAX_RTOL:g} x: the formation would count as converged with an '
            f'edge that far off; leave it out for the default ({default_tolerance(spec):.3g} m)')
    return tol, False


# --- the nodes' settings -----------------------------------------------------------------------

def _check_safety_step(spec: FormationSpec, dt: float) -> None:
    """Refuse a barrier gain the explicit-Euler step cannot keep (safety_gain * dt > 1)."""
    if spec.safe and spec.safety_gain * dt > 1.0:
        raise ConfigError(
            f'safety_gain: {spec.safety_gain!r} /s x dt {dt:g} s = {spec.safety_gain * dt:.3g} '
            f'> 1: the discrete-time barrier needs safety_gain * dt <= 1 '
            f'(use safety_gain <= {1.0 / dt:.4g})')


def _check_safe_start(spec: FormationSpec, p0: np.ndarray, headings: np.ndarray) -> None:
    """Refuse initial positions with a pair of controlled points closer than D."""
    if not spec.safe:
        return
    points = controlled_points(p0, headings, spec.kinematics, spec.hand_offset)
    d = pair_distances(points)
    k = int(np.argmin(d))
    if d[k] < spec.safety_distance:
        i, j = EDGES[k]
        what = 'hand points' if spec.unicycle else 'agents'
        raise ConfigError(
            f'initial_positions: {what} {i + 1} and {j + 1} start {d[k]:.4g} m apart, closer '
            f'than safety_distance {spec.safety_distance:g} m')


def _initial_z(raw: Mapping[str, Any], spec: FormationSpec) -> float:
    z0 = read(raw, 'initial_virtual_z')
    return spec.alpha if z0 is None else z0


def read_scenario(raw: Mapping[str, Any], *, strict: bool = True,
                  positions_required: bool = True) -> FormationConfig:
    """
    Read a whole scenario (the merged ``ros__parameters`` the simulator sees).

    :param raw: key -> value, as read from YAML or from ROS parameters.
    :param strict: reject keys not in the key table (typos such as ``alfa``).
    :param positions_required: refuse a scenario without ``initial_positions`` (the
        analysis tools pass False: they need only the formation).
    """
    if strict:
        check_known_keys(raw)
    raw = _present(raw)
    spec = read_spec(raw)
    p0 = read(raw, 'initial_positions')
    if p0 is not None:
        p0 = p0.reshape(4, 2)
    elif positions_required:
        raise ConfigError('initial_positions: required (8 values x1 y1 ... x4 y4, world frame)')
    tolerance, tolerance_is_default = _tolerance(raw, spec)
    _check_safety_step(spec, read(raw, 'dt'))
    if p0 is not None:
        _check_safe_start(spec, p0, read(raw, 'headings'))
    sim = SimSettings(
        initial_positions=p0, headings=read(raw, 'headings'),
        initial_virtual_z=_initial_z(raw, spec), dt=read(raw, 'dt'),
        max_steps=read(raw, 'max_steps'), convergence_tolerance=tolerance,
        default_tolerance=tolerance_is_default, lockstep=read(raw, 'lockstep'),
        rate_hz=read(raw, 'rate_hz'), realtime_priority=read(raw, 'realtime_priority'),
        command_timeout=read(raw, 'command_timeout'),
        seed=read(raw, 'seed'), measurement_noise=read(raw, 'measurement_noise'),
        measurement_drop=read(raw, 'measurement_drop'),
        measurement_delay=read(raw, 'measurement_delay'),
        measurement_jitter=read(raw, 'measurement_jitter'),
        command_delay=read(raw, 'command_delay'), command_jitter=read(raw, 'command_jitter'),
        publish_poses=read(raw, 'publish_poses'), input_timeout=read(raw, 'input_timeout'))
    if sim.measurement_drop >= 1.0:
        raise ConfigError(f'measurement_drop: must be in [0, 1), got {sim.measurement_drop!r}')
    if sim.measurement_jitter > sim.measurement_delay:
        raise ConfigError(f'measurement_jitter: must not exceed measurement_delay '
                          f'({sim.measurement_delay!r}), got {sim.measurement_jitter!r}')
    if sim.publish_poses and sim.measurement_delay > 0:
        raise ConfigError('measurement_delay: delays the measurements, which publish_poses '
                          'replaces by poses; set one of them to 0 / false')
    if sim.lockstep and (sim.measurement_drop > 0 or sim.measurement_delay > 0):
        raise ConfigError('measurement_drop / measurement_delay: real-time mode only (lockstep '
                          'is the deterministic reference); set lockstep: false')
    _check_delays(spec, sim)
    check_agent_loop(read(raw, 'loop_delay'), sim.input_timeout)   # the agents' (check_config)
    return FormationConfig(spec=spec, sim=sim, world=_read_world(raw, spec, sim))


def _check_delays(spec: FormationSpec, sim: SimSettings) -> None:
    """Refuse delays the run cannot have: the wrong mode, jitter past delay, past a watchdog."""
    if sim.command_jitter > sim.command_delay:
        raise ConfigError(f'command_jitter: must not exceed command_delay '
                          f'({sim.command_delay!r}), got {sim.command_jitter!r}')
    if sim.lockstep and sim.command_delay > 0:
        raise ConfigError(f'command_delay: {sim.command_delay!r} is real-time mode only (in '
                          'lockstep the delayed loop is loop_delay_steps); set lockstep: false')
    if not sim.lockstep and spec.loop_delay_steps > 0:
        raise ConfigError(f'loop_delay_steps: {spec.loop_delay_steps!r} is lockstep only (a '
                          'deterministic delayed loop); in real time use measurement_delay '
                          'and command_delay, or set lockstep: true')
    loop = spec.loop_delay_steps * sim.dt if sim.lockstep else sim.loop_delay
    what = (f'loop_delay_steps: {spec.loop_delay_steps} (x dt = {loop:g} s)' if sim.lockstep
            else f'measurement_delay + command_delay (+ their jitters): {loop:g} s')
    for name, timeout in (('command_timeout', sim.command_timeout),
                          ('input_timeout', sim.input_timeout)):
        if loop > 0 and 0 < timeout <= loop:
            raise ConfigError(f'{what} reaches {name} {timeout:g} s: every command would be '
                              f'stale before it acts (the watchdog would fire first); keep the '
                              f'loop delay below {name} or raise it')


def _read_world(raw: Mapping[str, Any], spec: FormationSpec, sim: SimSettings) -> WorldSettings:
    """Read the world's keys; refuse a MuJoCo world its robots cannot be (one line each)."""
    world = WorldSettings(read(raw, 'world'), *(read(raw, k) for k in (
        'robot_radius', 'wheel_radius', 'wheel_track', 'robot_mass', 'max_wheel_speed',
        'max_wheel_torque', 'wheel_gain', 'friction', 'physics_timestep')))
    if not world.physics:
        return world
    if not spec.unicycle:
        raise ConfigError(f'world: mujoco simulates differential-drive robots; it needs '
                          f'kinematics: unicycle (this is {spec.kinematics.value})')
    needed = spec.max_speed / world.wheel_radius
    if spec.max_speed > 0 and world.max_wheel_speed < needed:
        raise ConfigError(
            f'max_wheel_speed: {world.max_wheel_speed:g} rad/s is below what max_speed '
            f'{spec.max_speed:g} m/s needs ({spec.max_speed:g} / wheel_radius '
            f'{world.wheel_radius:g} m = {needed:.4g} rad/s)')
    substeps = sim.dt / world.physics_timestep
    if abs(substeps - round(substeps)) > 1e-9 * substeps or round(substeps) < 1:
        raise ConfigError(
            f'physics_timestep: dt {sim.dt:g} s is not a whole number of physics timesteps '
            f'of {world.physics_timestep:g} s ({substeps:.6g}); choose dt = k x '
            'physics_timestep')
    if sim.initial_positions is not None:
        d = pair_distances(sim.initial_positions)
        k = int(np.argmin(d))
        if d[k] < 2 * world.robot_radius:
            i, j = EDGES[k]
            raise ConfigError(
                f'initial_positions: the bodies of robots {i + 1} and {j + 1} overlap at the '
                f'start: centres {d[k]:.4g} m apart, closer than 2 x robot_radius '
                f'{world.robot_radius:g} m')
    return world


def read_scenario_file(path: str, node_names: tuple[str, ...] = ('/simulator',),
                       strict: bool = True, positions_required: bool = True) -> FormationConfig:
    """:func:`.rosyaml.load_yaml` then :func:`read_scenario`: one node's scenario."""
    return read_scenario(load_yaml(path, node_names), strict=strict,
                         positions_required=positions_required)


def read_agent(raw: Mapping[str, Any]) -> AgentSettings:
    """Read the keys an agent node reads (simulator-only keys are ignored)."""
    raw = _present(raw)
    spec = read_spec(raw)
    _check_safety_step(spec, read(raw, 'dt'))
    check_agent_loop(read(raw, 'loop_delay'), read(raw, 'input_timeout'))
    return AgentSettings(spec, read(raw, 'dt'), _initial_z(raw, spec), read(raw, 'lockstep'),
                         read(raw, 'input_timeout'), read(raw, 'loop_delay'))


def check_agent_loop(loop_delay: float, timeout: float) -> None:
    """Refuse an agent's ``loop_delay`` [s] at or past its ``input_timeout`` (one line)."""
    if 0 < timeout <= loop_delay:
        raise ConfigError(f'loop_delay: {loop_delay:g} s reaches input_timeout '
                          f'{timeout:g} s: every measurement would be stale before its command '
                          'acts; keep the loop delay below input_timeout or raise it')


def read_bridge(raw: Mapping[str, Any]) -> BridgeSettings:
    """Read the keys the pose bridge reads (one-line :class:`ConfigError` otherwise)."""
    raw = _present(raw)
    topics = raw.get('pose_topics')
    if topics is not None:
        if (isinstance(topics, str) or not hasattr(topics, '__len__') or len(topics) != 4
                or not all(isinstance(t, str) and t.strip() for t in topics)):
            raise ConfigError(f'pose_topics: expected 4 topic names (robots 1..4), '
                              f'got {topics!r}')
        if len(set(topics)) != 4:
            raise ConfigError(f'pose_topics: each robot needs its own topic, got {topics!r}')
    return BridgeSettings(Kinematics(read(raw, 'kinematics')), read(raw, 'hand_offset'),
                          read(raw, 'pose_topics'), read(raw, 'pose_timeout'))


def live_value(node: str, name: str, value: Any) -> Any:
    """
    Validate the value of a key set on a running ``node`` on its own; return it converted.

    Raises :class:`ConfigError` (one line) for a key that is read-only on that node or a bad
    value.  Checks that need the model (the Euler bound) are :func:`.checks.apply_live`'s.
    """
    if name not in live_keys(node):
        raise ConfigError(f'{name}: read-only while the node runs')
    v = read({name: value}, name)
    return tuple(float(g) for g in v) if isinstance(v, np.ndarray) else v
