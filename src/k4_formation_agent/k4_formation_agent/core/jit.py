"""
The batch integrator compiled (numba, optional): one sample at a time, in machine code.

:func:`.batch.integrate_batch` vectorises over samples with numpy, which costs a few
hundred numpy calls a step whatever the batch: with the safety filter on, the transient
(almost every command held, measured: 13,000 of 16,000) and the basin study's tail (a few
dozen unsettled samples run every horizon extension) are bound by that overhead.  This
module compiles the scalar tier (:mod:`.scalar`: each agent's law, metric, limits, escape
and filter, the functions the agent nodes call) with numba, together with its loop over
samples (:func:`.scalar.integrate_samples`), and only marshals the arrays: it has no
formula of its own.  Against the array tier (:mod:`.batch`) it agrees to rounding
(``tests/test_jit.py``: 1e-9 of the formation's size on every law, escape and robot).

numba is optional: without it (or with ``K4_JIT=0`` in the environment)
:func:`.batch.integrate_batch` uses numpy, and every result is the same to rounding.  The
module imports numba only when first used, so nodes never pay for it.  Compiled code is
cached next to :mod:`.scalar` (``cache=True``): the first use in a fresh install compiles
for a few seconds.
"""

from __future__ import annotations

import functools
import os
import types

import numpy as np

from . import scalar
from .geometry import neighbours
from .laws import agent_edges, JACOBI_DAMPING
from .safety import escape_cap

__all__ = ['ENV', 'compiled', 'enabled', 'integrate']

#: Environment variable: ``0`` turns the compiled kernel off (numpy is used).
ENV = 'K4_JIT'
#: The functions of :mod:`.scalar` that are compiled (every one the kernel loop reaches).
_COMPILED = ('law', 'aligned', 'jacobi', 'limit', 'robot_factor', '_bounds', '_norms',
             '_feasible', '_project', 'least_slack', '_screened', 'escape', 'safe_filter',
             'safe', 'command', 'agent_step', 'integrate_samples')


def enabled() -> bool:
    """Tell whether the compiled kernel is used (numba importable and ``K4_JIT`` not 0)."""
    if os.environ.get(ENV, '1').strip() == '0':
        return False
    return _load() is not None


def compiled(name: str):
    """Look up the machine-code twin of :mod:`.scalar`'s function ``name`` (None: no numba)."""
    found = _load()
    return None if found is None else found[name]


@functools.cache
def _load() -> dict | None:
    """
    Compile :mod:`.scalar`'s functions (tried once); None without numba.

    numba.njit of each function's own code, with its compiled siblings as its globals (so a
    compiled caller calls the compiled callee; the Python functions stay as they are for the
    nodes).  The code is scalar.py's, so its cache lives and is invalidated with that file.
    """
    try:
        import numba     # here, for start-up: nodes import the core and never need it (1 s)
    except ImportError:
        return None
    space = dict(vars(scalar))
    for name in _COMPILED:
        fn = getattr(scalar, name)
        twin = types.FunctionType(fn.__code__, space, fn.__name__, fn.__defaults__)
        twin.__qualname__, twin.__module__ = fn.__qualname__, fn.__module__
        opts = {'inline': 'always'} if name in scalar.INLINED else {}
        try:
            space[name] = numba.njit(cache=True, nogil=True, **opts)(twin)
        except RuntimeError:     # no writable cache location: compile on every start
            space[name] = numba.njit(nogil=True, **opts)(twin)
    return {name: space[name] for name in _COMPILED}


def _agent_tables(spec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each agent's neighbours, its edges' targets and their z flags, ``(4, 3)`` each."""
    edges = [agent_edges(i, spec.target_d2, spec.virtual_index) for i in range(4)]
    return (np.array([neighbours(i) for i in range(4)], dtype=np.int64),
            np.array([d2 for d2, _ in edges]), np.array([touch for _, touch in edges]))


def _constants(spec, h: float, steps: int, max_move: float, track: bool) -> tuple:
    """Return the kernel's arguments after the state, from ``spec`` (built once per spec)."""
    hit = _CONSTANTS.get(id(spec))
    if hit is None or hit[0] is not spec:
        safe = bool(spec.safe)
        code = scalar.ESCAPE_CODE[spec.deadlock_escape] if safe else 0
        cap = (escape_cap(spec.deadlock_escape, spec.safety_distance, spec.safety_gain)
               if safe else 0.0)
        v = spec.virtual_index
        s2 = float(spec.scale) ** 2
        nb, d2, touch = _agent_tables(spec)
        uni = bool(spec.unicycle)
        head = (nb, d2, touch, -1 if v is None else int(v))
        tail = (np.asarray(spec.agent_gains, dtype=float), float(spec.gain),
                float(spec.virtual_gain), float(spec.safety_distance) if safe else 0.0,
                float(spec.safety_gain) if safe else 0.0, code, cap, float(spec.max_speed), uni,
                float(spec.max_turn_rate) if uni else 0.0,
                float(spec.hand_offset) if uni else 1.0)
        shape = np.asarray(spec.shape if spec.aligned else np.zeros((4, 2)), dtype=float)
        last = (bool(spec.limit_first), bool(spec.jacobi), s2, JACOBI_DAMPING * s2)
        images = (bool(spec.aligned), np.ascontiguousarray(shape[:, 0]),
                  np.ascontiguousarray(shape[:, 1]))
        if len(_CONSTANTS) >= 64:
            _CONSTANTS.clear()
        hit = _CONSTANTS[id(spec)] = (spec, head, tail, last, images)
    _, head, tail, last, images = hit
    return head + (h, steps, max_move) + tail + (track,) + last + (np.zeros((4, 3)),) + images


#: The kernel's ``mirror`` for the laws without images (never read: their branch skips it).
_NO_IMAGES = np.zeros((0, 4))
#: :func:`_constants` by ``id(spec)``, the spec kept with them (a basin study calls the kernel
#: for each chunk with the same two specs: 0.2 ms a call of building them, measured).
_CONSTANTS: dict[int, tuple] = {}


def integrate(spec, p: np.ndarray, z: np.ndarray, h: float, steps: int,
              max_move: float | None, theta: np.ndarray, separation: np.ndarray | None,
              mirror: np.ndarray | None = None, compiled: bool = True
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    :func:`.batch.integrate_batch` compiled: the same arguments (``theta`` given) and results.

    ``p`` ``(B, 4, 2)`` [m], ``z`` ``(B,)`` [m], ``theta`` ``(B, 4)`` [rad]; ``separation``
    ``(B,)`` [m] is lowered in place (None: not tracked); ``mirror`` ``(B, 4)``: the aligned
    law's images, updated in place.  Returns ``(p, z, t, theta)``.  ``compiled`` False runs
    the same kernel as Python (the aligned law without numba: slow, the same numbers).
    """
    kernel = _load()['integrate_samples'] if compiled else scalar.integrate_samples
    b = p.shape[0]
    x = np.array(p[:, :, 0], dtype=float, order='C')
    y = np.array(p[:, :, 1], dtype=float, order='C')
    zz = np.array(z, dtype=float).reshape(b)
    th = np.array(theta, dtype=float).reshape(b, 4)
    t = np.zeros(b)
    track = separation is not None
    sep = np.array(separation, dtype=float) if track else np.full(b, np.inf)
    images = (_NO_IMAGES if mirror is None
              else np.array(mirror, dtype=float, order='C').reshape(b, 4))
    kernel(x, y, zz, th, t, sep, *_constants(spec, float(h), int(steps),
                                             -1.0 if max_move is None else float(max_move),
                                             track), images)
    if track:
        separation[...] = sep
    if mirror is not None:
        mirror[...] = images
    return np.stack([x, y], axis=-1), zz, t, th
