"""
FormationSpec: what every agent needs to know, the target shape and the law (numpy only).

The data of one formation (desired squared distances, the law and its parameters, the robots'
kinematics and limits) and the geometry derived from it (the virtual targets D^2, the size,
the shortest distance).  It is built by :mod:`.settings` from the key table and completed by
:mod:`.checks`; everything above it takes one.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
import math

import numpy as np

from .geometry import classical_mds, Realizability, virtual_squared_distances
from .kinematics import Kinematics
from .laws import ControlLaw

__all__ = ['FormationSpec']


@dataclass(frozen=True)
class FormationSpec:
    """
    What every agent needs to know: the target shape and the law.

    :ivar d2: ``(6,)`` desired squared distances [m^2] in edge order (12,13,14,23,24,34).
    :ivar alpha: height of the virtual tetrahedron [m], > 0.
    :ivar law: the control law.
    :ivar gain: scalar gain [1/(m^2 s); the aligned law's: 1/s] multiplying the unit-gain law.
    :ivar virtual_agent: 0-based index of the agent carrying the virtual coordinate.
    """

    d2: np.ndarray
    alpha: float = 1.0
    law: ControlLaw = ControlLaw.VIRTUAL
    gain: float = 1.0
    virtual_agent: int = 3
    #: Set when the distances are only approximately planar (rounded input).
    input_warning: str | None = field(default=None, compare=False)
    #: The realizability verdict of the distances (None: a spec built in code), and the key
    #: that gave them: a rounded set whose verdict needs the law's least-squares fit is
    #: decided by :mod:`.checks` (``realizability.fit_needed``).
    realizability: Realizability | None = field(default=None, compare=False, repr=False)
    distances_key: str = field(default='desired_squared_distances', compare=False)
    #: Per-agent gain multipliers ``(4,)`` and the virtual agent's multiplier on u_z: each is
    #: applied by that agent alone, so the law stays local.  A positive diagonal metric on
    #: the gradient flow: equilibria and their stability types are unchanged.
    agent_gains: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    virtual_gain: float = 1.0
    #: ``jacobi``: each agent also applies its block Jacobi metric (:func:`.laws.precondition`)
    #: to its input, before its gains; ``none``: the law as it is.
    preconditioner: str = 'none'
    #: The robots (see :mod:`.kinematics`): how a command is taken and its limits; the
    #: defaults are the paper's single integrators without limits.
    kinematics: Kinematics = Kinematics.SINGLE_INTEGRATOR
    max_speed: float = 0.0          # [m/s], 0 = unlimited
    max_turn_rate: float = 0.0      # [rad/s], unicycle only, 0 = unlimited
    hand_offset: float = 0.1        # [m], unicycle only
    #: Safety (see :mod:`.safety`): no pair of controlled points closer than
    #: ``safety_distance`` D [m] (0 = off); the barrier gain gamma [1/s]; the deadlock escape,
    #: and the escapes taken in turn after each declared deadlock (:meth:`after_deadlocks`).
    safety_distance: float = 0.0
    safety_gain: float = 40.0
    deadlock_escape: str = 'orbit'
    deadlock_then: tuple[str, ...] = ()
    #: Delay (see :mod:`.prediction`): each agent's own-motion compensation (``own_motion``
    #: or ``off``) and, in lockstep, the loop's deterministic delay [steps]: a command
    #: answering step k is integrated at step k + loop_delay_steps.
    delay_compensation: str = 'own_motion'
    loop_delay_steps: int = 0
    #: Hybrid law: switch once v(p) < switch_margin * critical_value (c* [m^4]).
    switch_margin: float = 0.9
    critical_value: float | None = None
    #: Lifted law: the stall window [s] (see :mod:`.schedule`).
    lift_window: float = 2.0

    @property
    def hybrid(self) -> bool:
        """Tell whether the law is the hybrid one (virtual first, gradient after the switch)."""
        return self.law is ControlLaw.HYBRID

    @property
    def switching(self) -> bool:
        """Tell whether the law switches on v below c* (hybrid, lifted): shares, c*, a flag."""
        return self.law in (ControlLaw.HYBRID, ControlLaw.LIFTED)

    @property
    def lifted(self) -> bool:
        """Tell whether the law is the lifted one (gradient first, virtual if it stalls)."""
        return self.law is ControlLaw.LIFTED

    @property
    def switch_potential(self) -> float:
        """Return the gradient potential [m^4] below which the hybrid law switches."""
        return self.switch_margin * (self.critical_value or 0.0)

    @property
    def safe(self) -> bool:
        """Tell whether the safety filter is on (a positive safety distance)."""
        return self.safety_distance > 0

    @property
    def limited(self) -> bool:
        """Tell whether the robots' commands have a limit (on the speed or the turn rate)."""
        return self.max_speed > 0 or (self.unicycle and self.max_turn_rate > 0)

    @property
    def limit_first(self) -> bool:
        """
        Tell whether the safety filter sees the limited command (the filter and a limit on).

        The filter then bends only what the robot would do: far from a collision a limited
        command cannot reach a barrier, so the filter acts only where one is near.
        """
        return self.safe and self.limited

    @property
    def point_speed(self) -> float:
        """
        Return the top speed [m/s] of a controlled point: ``inf`` when nothing bounds it.

        ``max_speed`` (0: no limit, ``inf``); a unicycle's hand point adds ``l omega``:
        ``hypot(max_speed, l max_turn_rate)``, and ``inf`` with the turn rate unlimited
        (turning on the spot moves the hand point at any speed).
        """
        if self.max_speed <= 0 or (self.unicycle and self.max_turn_rate <= 0):
            return math.inf
        if self.unicycle:
            return math.hypot(self.max_speed, self.hand_offset * self.max_turn_rate)
        return self.max_speed

    @property
    def filter_reach(self) -> float | None:
        """
        Return r* [m]: beyond it no command of a robot with a top speed meets the barrier.

        r* = 2v/gamma + sqrt((2v/gamma)^2 + D^2), v the controlled point's top speed: the
        filter (``limit_first``) acts only on pairs closer than that.  None without the
        filter or without a bound on that speed (the command can then reach a barrier from
        any distance).
        """
        if not self.safe or math.isinf(self.point_speed):
            return None
        a = 2.0 * self.point_speed / self.safety_gain
        return a + math.sqrt(a * a + self.safety_distance ** 2)

    @property
    def compensating(self) -> bool:
        """Tell whether the agents predict their own motion over the loop's delay."""
        return self.delay_compensation == 'own_motion'

    @property
    def jacobi(self) -> bool:
        """Tell whether each agent applies its block Jacobi metric (``preconditioner``)."""
        return self.preconditioner == 'jacobi'

    @property
    def unicycle(self) -> bool:
        """Tell whether the robots are unicycles (the hand points are controlled)."""
        return self.kinematics is Kinematics.UNICYCLE

    @property
    def virtual_index(self) -> int | None:
        """0-based virtual agent for the virtual (and hybrid) law, None for the gradient law."""
        if self.law in (ControlLaw.GRADIENT, ControlLaw.ALIGNED):
            return None
        return self.virtual_agent

    @property
    def aligned(self) -> bool:
        """Tell whether the law is the aligned one (no virtual coordinate, no potential of d)."""
        return self.law is ControlLaw.ALIGNED

    @cached_property
    def shape(self) -> np.ndarray:
        """Return the desired shape ``(4, 2)`` [m] about its centroid (MDS; the aligned law)."""
        p = classical_mds(self.d2)
        return p - p.mean(axis=0)

    @property
    def target_d2(self) -> np.ndarray:
        """``(6,)`` squared lengths the law drives to [m^2]: D^2 (virtual, hybrid) or d^2."""
        if self.virtual_index is not None:
            return virtual_squared_distances(self.d2, self.alpha, self.virtual_agent)
        return np.array(self.d2, dtype=float)

    @property
    def metric(self) -> np.ndarray:
        """Diagonal gain multipliers of the state (p1x p1y ... p4y [z]): ``(8,)`` or ``(9,)``."""
        g = np.repeat(np.asarray(self.agent_gains, dtype=float), 2)
        return np.append(g, self.virtual_gain) if self.virtual_index is not None else g

    @property
    def scale(self) -> float:
        """Return the formation size [m]: root mean square of the desired distances."""
        return float(np.sqrt(np.mean(self.d2)))

    @property
    def shortest_distance(self) -> float:
        """Return the shortest desired distance [m]: tolerances and alpha scale with it."""
        return float(np.sqrt(np.min(self.d2)))

    def with_law(self, law: ControlLaw) -> 'FormationSpec':
        """Return the same formation under another law."""
        return replace(self, law=ControlLaw(law))

    def after_deadlocks(self, n: int) -> 'FormationSpec':
        """
        Return the formation as it runs after ``n`` declared deadlocks (``n`` 0: itself).

        Each declared deadlock moves every agent, by itself at the step its watch declares,
        to the next escape of ``deadlock_then``; the watch starts again.  A deadlock once
        none is left ends the run (:class:`.separation.DeadlockWatch`).
        """
        if n == 0:
            return self
        return replace(self, deadlock_escape=self.deadlock_then[n - 1])
