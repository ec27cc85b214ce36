"""
A sweep file: the cells of a study, each checked before anything runs (numpy, no ROS).

A sweep file is YAML with these top-level keys (any other is refused):

* ``base`` (required): a scenario (ROS params file), relative to the sweep file;
* ``shapes``: ``config`` (the base's own distances, the default), ``{random: N, seed: S}``
  (N random shapes of the base's size, four points uniform in a square; it may also set
  scenario keys for them, in the axes' forms: ``{random: 20, seed: 12, alpha:
  recommended}``), a six-value ``desired_squared_distances`` list, or a list of these;
* ``axes``: a mapping from a scenario key (:data:`k4_formation_agent.core.keys.SCENARIO_KEYS`,
  the distances aside: they are the shapes) to its list of values.  A value is what the
  params file takes, or a relative form: ``'K x size'`` (K times the formation's rms
  distance) or ``'K x d_min'`` (K times its shortest distance) for a length, and
  ``recommended`` for ``alpha`` and ``virtual_agent`` (``analyze``'s recommendation for the
  shape), ``'margin M'`` for ``gain`` (the gain at which dt * gain * lambda_max = M, the
  largest lambda_max of the cell's law and, any law but ``gradient`` and ``aligned``, of the
  gradient law it may run, with the cell's own law, gains and dt; 0 < M < 2), and
  ``recommended`` for ``agent_gains`` (``analyze``'s per-agent gains for the law the cell
  ends in: the virtual law's for ``virtual``, the gradient law's for the others);
* ``cases``: a list of mappings (scenario key: value) crossed with the axes where a full
  product would repeat cells (``{safety_distance: 0}`` once, then each escape with the
  filter on); a key a case leaves out keeps the base's value;
* ``kind``: ``basin`` (the default: outcome fractions of the basin study) or ``runs``
  (whole closed-loop runs of the centralised model, or of the agents' computations on a
  MuJoCo world, one per sample);
* ``samples`` (default 100) and ``seed`` (default 0): per cell, sample i starts from the
  random generator ``[seed, shape, i]``, so a sample is the same whoever runs it;
* ``box`` (default 1.5): starts uniform in a square of half-side ``box`` x the size, every
  pair of controlled points at least ``safety_distance`` apart (MuJoCo: the bodies too);
* ``tolerance`` (default: the cell's ``convergence_tolerance``), ``max_horizon`` (the basin
  study's step budget per sample, default 1e6), ``chunk`` (samples per task, default 50),
  ``t_opt_limit`` (a sample not at the formation after this many T_opt is not converged;
  run cells default to their ``max_steps`` only), ``fixed_step`` (basin cells: run the basin
  kernel at the robots' own step ``dt * gain`` without the displacement cap, so each sample
  is the discrete loop the robots run, its time to the formation against T_opt in the table
  as for run cells, to ``t_opt_limit``; the kernel's unicycles are the continuous flow of
  their hand points, where run cells integrate their centres: the same to O(dt); thousands
  of times faster than run cells).

The cells are every shape x every combination of the axes' values x every case, in file
order.  Each
cell's scenario is the base with the shape's distances and the cell's values; it is checked
as ``check_config`` checks a file (and, for basin cells, against the step budget), so a bad
cell is one line naming the cell, the key and the value before anything runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import itertools
import json
import math
import os
import re
from typing import Any

from k4_formation_agent.core.analysis import recommend, recommend_gains
from k4_formation_agent.core.basin import (DEFAULT_MARGIN, DEFAULT_MAX_HORIZON_STEPS,
                                           horizon_steps_needed)
from k4_formation_agent.core.basin_delay import delayed_horizon_steps
from k4_formation_agent.core.checks import config_warnings, parse
from k4_formation_agent.core.errors import ConfigError
from k4_formation_agent.core.geometry import (classical_mds, distance_errors,
                                              pairwise_squared_distances)
from k4_formation_agent.core.keys import key, SCENARIO_KEYS
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.linearization import linearize
from k4_formation_agent.core.rosyaml import load_yaml
from k4_formation_agent.core.separation import pair_distances
from k4_formation_agent.core.settings import default_tolerance, FormationConfig
from k4_formation_agent.core.world import controlled_points
import numpy as np
import yaml

__all__ = ['Cell', 'Sweep', 'TOP_KEYS', 'load_sweep', 'sample_starts']

#: The keys a sweep file may have.
TOP_KEYS = ('base', 'shapes', 'axes', 'cases', 'kind', 'samples', 'seed', 'box', 'tolerance',
            'max_horizon', 'chunk', 't_opt_limit', 'fixed_step')
_RELATIVE = re.compile(r'^\s*([-+0-9.eE]+)\s*x\s*(size|d_min)\s*$')
_LATE = ('agent_gains', 'gain')      # resolved after the cell's other keys, in this order
_MARGIN = re.compile(r'^\s*margin\s+([-+0-9.eE]+)\s*$')


@dataclass(frozen=True)
class Cell:
    """One cell: a shape and one value per axis, resolved into a checked scenario."""

    index: int
    shape: str                       # 'config', 'random 3', 'list 2'
    shape_index: int
    values: tuple[tuple[str, Any], ...]      # (axis key, value as written)
    params: dict = field(compare=False, repr=False)   # the cell's scenario (params)
    tolerance: float = 0.0
    horizon_steps: float = 0.0       # basin cells: the horizon of every sample [steps]
    size: float = 0.0                # the shape's rms distance [m]
    d_min: float = 0.0               # its shortest distance [m]

    @property
    def key(self) -> str:
        """Return the cell's identity in a table (resumed sweeps skip what they hold)."""
        return json.dumps([self.shape, *[_text(v) for _, v in self.values]])

    def label(self) -> str:
        """Return the cell as the messages name it: its number, shape and values."""
        vals = ', '.join(f'{k}={_text(v)}' for k, v in self.values)
        return f'cell {self.index} (shape {self.shape}' + (f', {vals})' if vals else ')')


@dataclass(frozen=True)
class Sweep:
    """A whole sweep: its settings and its cells."""

    path: str
    kind: str
    samples: int
    seed: int
    box: float
    chunk: int
    max_horizon: float
    axes: tuple[str, ...]
    cells: tuple[Cell, ...]
    t_opt_limit: float = 0.0         # not converged after this many T_opt (0: off)
    fixed_step: bool = False         # basin cells: the robots' own discrete loop, timed


def _text(v: Any) -> str:
    """Return an axis value as a table cell holds it."""
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return f'{v:g}'
    if isinstance(v, (list, tuple)):
        return json.dumps(list(v))
    return str(v)


def _fail(where: str, message: str) -> ConfigError:
    return ConfigError(f'{where}: {message}')


_SHAPES_FORMS = ('config, {random: N, seed: S} or a six-value desired_squared_distances '
                 'list, or a list of them')


def _shape_group(entry: Any, base: dict, path: str, count: int
                 ) -> list[tuple[str, list[float], dict]]:
    """Return one entry's shapes: ``[(label, d2 (6 floats), scenario overrides)]``."""
    if entry == 'config':
        cfg = parse(base, positions_required=False)
        return [('config', [float(x) for x in cfg.spec.d2], {})]
    if isinstance(entry, list) and len(entry) == 6 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in entry):
        return [(f'list {count + 1}', [float(x) for x in entry], {})]
    if isinstance(entry, dict) and isinstance(entry.get('random'), int) and entry['random'] >= 1:
        over = {k: v for k, v in entry.items() if k not in ('random', 'seed')}
        for name in over:
            _check_axis_key(name, path, 'shapes')
        size = parse(base, positions_required=False).spec.scale
        rng = np.random.default_rng(int(entry.get('seed', 0)))
        out: list[tuple[str, list[float], dict]] = []
        while len(out) < entry['random']:
            d2 = pairwise_squared_distances(rng.uniform(-1, 1, (4, 2)))
            d2 = d2 * (size ** 2 / np.mean(d2))
            try:
                parse({**base, 'desired_squared_distances': [float(x) for x in d2],
                       'desired_distances': None}, positions_required=False)
            except ConfigError:
                continue                 # e.g. a virtual base collinear to rounding
            out.append((f'random {len(out) + 1}', [float(x) for x in d2], over))
        return out
    raise _fail(path, f'shapes: expected {_SHAPES_FORMS}, got {entry!r}')


def _shapes(raw: Any, base: dict, path: str) -> list[tuple[str, list[float], dict]]:
    """
    Return ``[(label, d2, overrides)]`` for the ``shapes`` entry.

    One form, or a list of forms (``[config, {random: 20, seed: 12}]``); a ``random`` entry
    may also set scenario keys for its shapes (``{random: 20, seed: 12, alpha:
    recommended}``), in the axes' forms.
    """
    if raw is None:
        raw = 'config'
    is_one = (raw == 'config' or isinstance(raw, dict)
              or (isinstance(raw, list) and len(raw) == 6
                  and all(isinstance(x, (int, float)) for x in raw)))
    entries = [raw] if is_one else raw
    if not isinstance(entries, list) or not entries:
        raise _fail(path, f'shapes: expected {_SHAPES_FORMS}, got {raw!r}')
    out: list[tuple[str, list[float], dict]] = []
    for entry in entries:
        out += _shape_group(entry, base, path, sum(1 for o in out if o[0].startswith('list')))
    labels = [o[0] for o in out]
    if len(set(labels)) != len(labels):
        raise _fail(path, 'shapes: two random entries name the same shapes (random 1, ...): '
                          'give one random entry')
    return out


def _check_axis_key(name: str, path: str, where: str = 'axes') -> None:
    if name in ('desired_squared_distances', 'desired_distances'):
        raise _fail(path, f'{where}: {name}: the distances are the shapes (shapes:), not an '
                          'axis')
    if name not in SCENARIO_KEYS:
        raise _fail(path, f'{where}: {name}: not a scenario key (axes run over: '
                          f'{", ".join(k for k in SCENARIO_KEYS if "distances" not in k)})')


_RECOMMENDED: dict[tuple, Any] = {}      # a shape's recommendation (0.2 s each) for its cells


def _resolve(name: str, value: Any, spec, dt: float = 0.01) -> Any:
    """Return an axis value for the params file: relative forms resolved for the shape."""
    if value == 'recommended' and name in ('alpha', 'virtual_agent'):
        which = (tuple(spec.d2), spec.agent_gains, spec.virtual_gain)
        rec = _RECOMMENDED.get(which)
        if rec is None:
            rec = _RECOMMENDED[which] = recommend(spec)
        return float(rec.alpha) if name == 'alpha' else rec.virtual_agent + 1
    if value == 'recommended' and name == 'agent_gains':
        final = ControlLaw.VIRTUAL if spec.law is ControlLaw.VIRTUAL else ControlLaw.GRADIENT
        return list(recommend_gains(spec.with_law(final)).agent_gains)
    m = _MARGIN.match(value) if isinstance(value, str) and name == 'gain' else None
    if m:                          # the gain at which dt * gain * lambda_max = M (every phase)
        if not 0.0 < float(m.group(1)) < 2.0:
            raise ConfigError(f'gain: {value!r}: the margin M = dt x gain x lambda_max must '
                              "be in (0, 2) (explicit Euler's bound)")
        laws = ([spec.law] if spec.law in (ControlLaw.GRADIENT, ControlLaw.ALIGNED)
                else [ControlLaw.VIRTUAL, ControlLaw.GRADIENT])
        lam = max(linearize(spec.with_law(law)).lambda_max for law in laws)
        return float(m.group(1)) / (dt * lam)
    m = _RELATIVE.match(value) if isinstance(value, str) else None
    if m and key(name).ros_type == 'double':
        unit = spec.scale if m.group(2) == 'size' else spec.shortest_distance
        return float(m.group(1)) * unit
    return value


def sample_starts(cfg: FormationConfig, box: float, seed: int, shape_index: int,
                  indices) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the starts of samples ``indices``: robots ``(n, 4, 2)`` [m] and headings ``(n, 4)``.

    Sample i draws from ``default_rng([seed, shape_index, i])`` until its controlled points
    are pairwise at least ``safety_distance`` apart (MuJoCo: the bodies at least 2.4 robot
    radii): the same sample whatever else runs, in whatever task.
    """
    spec = cfg.spec
    half = box * spec.scale
    gap = 2.4 * cfg.world.robot_radius if cfg.world.physics else 0.0
    robots, headings = [], []
    for i in indices:
        rng = np.random.default_rng([seed, shape_index, int(i)])
        while True:
            p = rng.uniform(-half, half, (4, 2))
            th = rng.uniform(-np.pi, np.pi, 4) if spec.unicycle else np.zeros(4)
            pts = controlled_points(p, th, spec.kinematics, spec.hand_offset)
            if (pair_distances(pts).min() >= spec.safety_distance
                    and pair_distances(p).min() >= gap):
                break
        robots.append(p)
        headings.append(th)
    return np.array(robots), np.array(headings)


def _number(raw: dict, name: str, default: Any, kind: type, path: str, positive: bool = True):
    v = raw.get(name, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (kind is int and not
                                                                  float(v).is_integer()):
        raise _fail(path, f'{name}: expected {"an integer" if kind is int else "a number"}, '
                          f'got {v!r}')
    if positive and not v > 0 or not math.isfinite(float(v)):
        raise _fail(path, f'{name}: must be > 0, got {v!r}')
    return kind(v)


def load_sweep(path: str) -> Sweep:
    """Read and check a sweep file and every cell; raise a one-line ConfigError otherwise."""
    try:
        with open(path, encoding='utf-8') as fh:
            raw = yaml.safe_load(fh)
    except OSError as err:
        raise ConfigError(f'{path}: {err.strerror}') from None
    except yaml.YAMLError as err:
        raise ConfigError(f'{path}: invalid YAML ({str(err).splitlines()[0]})') from None
    if not isinstance(raw, dict):
        raise _fail(path, f'expected a mapping of {", ".join(TOP_KEYS)}, got {raw!r}')
    unknown = sorted(set(raw) - set(TOP_KEYS))
    if unknown:
        raise _fail(path, f'{unknown[0]}: unknown key (known: {", ".join(TOP_KEYS)})')
    if not isinstance(raw.get('base'), str):
        raise _fail(path, 'base: required, a scenario file (relative to the sweep file), got '
                          f"{raw.get('base')!r}")
    base_path = os.path.join(os.path.dirname(os.path.abspath(path)), raw['base'])
    base = load_yaml(base_path)
    kind = raw.get('kind', 'basin')
    if kind not in ('basin', 'runs'):
        raise _fail(path, f"kind: expected 'basin' or 'runs', got {kind!r}")
    samples = _number(raw, 'samples', 100, int, path)
    seed = _number(raw, 'seed', 0, int, path, positive=False)
    if seed < 0:
        raise _fail(path, f'seed: must be >= 0, got {seed!r}')
    box = _number(raw, 'box', 1.5, float, path)
    chunk = _number(raw, 'chunk', 50, int, path)
    max_horizon = _number(raw, 'max_horizon', DEFAULT_MAX_HORIZON_STEPS, float, path)
    fixed_step = raw.get('fixed_step', False)
    if not isinstance(fixed_step, bool):
        raise _fail(path, f'fixed_step: expected true or false, got {fixed_step!r}')
    if fixed_step and kind != 'basin':
        raise _fail(path, 'fixed_step: basin cells only (run cells step at dt already)')
    t_opt_limit = raw.get('t_opt_limit')
    if t_opt_limit is not None:
        t_opt_limit = _number(raw, 't_opt_limit', None, float, path)
    tolerance = raw.get('tolerance')
    if tolerance is not None:
        tolerance = _number(raw, 'tolerance', None, float, path)
    axes = raw.get('axes') or {}
    if not isinstance(axes, dict):
        raise _fail(path, f'axes: expected a mapping from a scenario key to its values, got '
                          f'{axes!r}')
    for name, values in axes.items():
        _check_axis_key(name, path)
        if not isinstance(values, list) or not values:
            raise _fail(path, f'axes: {name}: expected a non-empty list of values, got '
                              f'{values!r}')
    cases = raw.get('cases') or [{}]
    if not isinstance(cases, list) or not all(isinstance(c, dict) for c in cases):
        raise _fail(path, f'cases: expected a list of mappings (scenario key: value), got '
                          f'{cases!r}')
    case_keys = list(dict.fromkeys(k for c in cases for k in c))
    for name in case_keys:
        _check_axis_key(name, path, 'cases')
        if name in axes:
            raise _fail(path, f'cases: {name}: already an axis')
    shapes = _shapes(raw.get('shapes'), base, path)
    names = tuple(axes) + tuple(case_keys)
    cells = []
    for s_index, (label, d2, over) in enumerate(shapes):
        for combo in itertools.product(*(axes[n] for n in axes)):
            for case in cases:
                values = tuple(zip(axes, combo)) + tuple((k, case.get(k)) for k in case_keys)
                cell = Cell(len(cells), label, s_index, values, {})
                cells.append(_checked(cell, base, d2, over, kind, samples, seed, box,
                                      tolerance, max_horizon, fixed_step, t_opt_limit or 0.0))
    return Sweep(path, kind, samples, seed, box, chunk, max_horizon, names, tuple(cells),
                 t_opt_limit or 0.0, fixed_step)


_ERRORS: dict[tuple, tuple[float, float]] = {}   # the starts' errors, by what decides them


def _largest_error(cfg: FormationConfig, box: float, seed: int, shape_index: int,
                   samples: int) -> tuple[float, float]:
    """
    Return a cell's starts' largest distance error [m] (the horizon's) and a travel bound.

    The bound [m] is no point's distance to its place in any placement of the target centred
    at the starts' centroid beyond: the farthest point from the centroid plus the target's
    largest distance from its own (with the hand offset's 2 l for unicycles).
    """
    spec = cfg.spec
    key = (tuple(spec.d2), box, seed, shape_index, samples, spec.safety_distance,
           spec.kinematics, spec.hand_offset, cfg.world.physics, cfg.world.robot_radius)
    if key not in _ERRORS:
        robots, th = sample_starts(cfg, box, seed, shape_index, range(samples))
        pts = controlled_points(robots, th, spec.kinematics, spec.hand_offset)
        q = classical_mds(spec.d2)
        reach = (np.max(np.linalg.norm(pts - pts.mean(axis=1, keepdims=True), axis=-1))
                 + np.max(np.linalg.norm(q - q.mean(axis=0), axis=-1))
                 + (2 * spec.hand_offset if spec.unicycle else 0.0))
        _ERRORS[key] = (float(np.max(np.abs(distance_errors(pts, spec.d2)))), float(reach))
    return _ERRORS[key]


def _checked(cell: Cell, base: dict, d2: list[float], over: dict, kind: str, samples: int,
             seed: int, box: float, tolerance: float | None, max_horizon: float,
             fixed_step: bool = False, t_opt_limit: float = 0.0) -> Cell:
    """Resolve and check one cell; return it with its scenario, tolerance and horizon."""
    params = {**base, 'desired_squared_distances': d2}
    params.pop('desired_distances', None)
    try:
        shape_spec = parse(params, positions_required=False).spec
        values = [*over.items(), *((k, v) for k, v in cell.values if v is not None)]
        # a case that leaves a key out keeps the base's; the forms that depend on the rest of
        # the cell (recommended gains: its law; a margin: its law, gains and dt) come last
        late = [(n, v) for n, v in values if n in _LATE]
        for name, value in [(n, v) for n, v in values if n not in _LATE]:
            params[name] = _resolve(name, value, shape_spec)
        for name, value in sorted(late, key=lambda nv: _LATE.index(nv[0])):
            params[name] = _resolve(name, value, parse(params, positions_required=False).spec,
                                    float(params.get('dt', 0.01)))
        cfg = parse(params, positions_required=False)
        if kind == 'runs' or cfg.spec.loop_delay_steps > 0:     # they step at dt: Euler's 2
            config_warnings(cfg.spec, cfg.sim.dt, conditioning=False)
    except (ConfigError, ValueError) as err:
        raise ConfigError(f'{cell.label()}: {err}') from None
    tol = tolerance or cfg.sim.convergence_tolerance or default_tolerance(cfg.spec)
    horizon = 0.0
    if kind == 'basin':
        e0, reach = _largest_error(cfg, box, seed, cell.shape_index, samples)
        if fixed_step:
            if not (cfg.spec.limited and t_opt_limit):
                raise ConfigError(f"{cell.label()}: fixed_step: the robots' own discrete loop "
                                  'is timed against T_opt: it needs a speed limit and '
                                  't_opt_limit')
            config_warnings(cfg.spec, cfg.sim.dt, conditioning=False)   # it steps at dt
            # an upper bound on every sample's T_opt: its farthest point to the target's
            horizon = t_opt_limit * reach / (cfg.spec.max_speed * cfg.sim.dt)
        elif cfg.spec.loop_delay_steps > 0:
            if cfg.spec.switching:
                raise ConfigError(f'{cell.label()}: loop_delay_steps: the basin study of the '
                                  'delayed loop runs the virtual and gradient laws, not '
                                  f'{cfg.spec.law.value}')
            horizon = delayed_horizon_steps(cfg.spec, e0, tol, cfg.sim.dt)
        else:
            horizon = horizon_steps_needed(cfg.spec, e0, tol, DEFAULT_MARGIN)
        if not horizon <= max_horizon:
            raise ConfigError(f'{cell.label()}: the basin study needs {horizon:.3g} steps per '
                              f'sample, beyond max_horizon {max_horizon:.3g} (raise it in the '
                              'sweep file)')
    return Cell(cell.index, cell.shape, cell.shape_index, cell.values, params, tol, horizon,
                cfg.spec.scale, cfg.spec.shortest_distance)
