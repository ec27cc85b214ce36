"""
Every agent halts itself in a formation the safety filter holds (real time, the filter on).

The simulator stops a run its deadlock watch declares; on real robots nothing else would,
and a held formation can drive on as a convoy (:mod:`.core.watch`).  Every agent runs the
same watch on its own measurements (each sees the whole shape; z and the law in force come
with z, which the others hold as received); once it declares, the agent logs one line,
commands zero and stops answering until a new run.  The virtual agent also stops publishing
z, so an agent that has not declared yet holds still through its z watchdog
(``input_timeout``); with ``input_timeout: 0`` its own watch still stops it (it sees the
same shape, and z no longer changes).  Lockstep runs always have a simulator, which stops
them at the same step, so there the watch is off, unless ``deadlock_then`` names escapes to
go on with: a declaration with one left makes the agent take it from its next command on
(:attr:`DeadlockHalt.command_spec`), in lockstep too, each agent by itself at the step it
declares (every agent's watch sees the same shape, so that is the same step).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .core.separation import DEADLOCK_STEPS, pairs_text
from .core.spec import FormationSpec
from .core.watch import MeasuredWatch, own_points

__all__ = ['DeadlockHalt', 'deadlock_halt']


class DeadlockHalt:
    """
    One agent's deadlock watch and halt.

    :param spec: the formation as the agent runs it (updated on live changes: :attr:`spec`).
    :param index: the agent (0-based), which halts itself; ``dt_ns``: the step [ns].
    :param log: called once with the line to log when the watch declares (the halt).
    :param note: called with the line of each escape taken (``deadlock_then``); default
        ``log``.
    """

    def __init__(self, spec: FormationSpec, index: int, dt_ns: int,
                 log: Callable[[str], None], note: Callable[[str], None] | None = None) -> None:
        self.watch = MeasuredWatch(spec)
        self.index, self.dt_ns, self.log = index, dt_ns, log
        self.note = log if note is None else note
        self.virtual = spec.virtual_index == index
        self._stage, self._command_spec = 0, spec

    @property
    def spec(self) -> FormationSpec:
        """Return the formation the watch judges by."""
        return self.watch.spec

    @spec.setter
    def spec(self, spec: FormationSpec) -> None:
        self.watch.spec = spec
        self._command_spec = spec.after_deadlocks(self._stage)

    @property
    def command_spec(self) -> FormationSpec:
        """Return the formation the agent commands with: the escape of this stage."""
        return self._command_spec

    @property
    def deadlock(self) -> dict | None:
        """Return ``{step, pairs}`` once declared (this run), else None."""
        return self.watch.deadlock

    def reset(self) -> None:
        """Watch again (a new run), with the first escape."""
        self.watch.reset()
        self._stage, self._command_spec = 0, self.spec

    def halted(self, stamp: int, rel: np.ndarray, z: float, gradient: bool,
               stop: Callable[[], None]) -> bool:
        """
        Take step ``stamp``'s measurements; return True while halted.

        ``stamp`` [ns]; ``rel`` ``(3, 2)`` [m, own frame]; z and the law at that step.  The
        call that declares logs the line, calls ``stop`` (the agent's one zero command) and
        returns True.
        """
        if self.watch.deadlock is not None:
            return True
        found = self.watch.update(round(stamp / self.dt_ns), own_points(self.index, rel), z,
                                  gradient, self.dt_ns * 1e-9)
        if self.watch.stage != self._stage:                   # the next escape, by itself
            self._stage = self.watch.stage
            self._command_spec = self.spec.after_deadlocks(self._stage)
            sw = self.watch.switches[-1]
            self.note(f"deadlock at step {sw['step']}: the safety filter holds pair(s) "
                      f"{pairs_text(sw['pairs'])}: going on with escape {sw['escape']}")
        if found is None:
            return False
        stop()
        pairs = pairs_text(found['pairs'])
        how = ('no more z: the others hold still within input_timeout' if self.virtual
               else 'every agent halts itself')
        self.log(f"DEADLOCK at step {found['step']}: the safety filter holds pair(s) {pairs} "
                 f'and the shape has not changed for {DEADLOCK_STEPS} steps (the robots may '
                 f'still be moving, all one way): halting (zero command, {how}) until a new '
                 'run')
        return True


def deadlock_halt(spec: FormationSpec, index: int, dt_ns: int, lockstep: bool,
                  logger) -> DeadlockHalt | None:
    """
    Return agent ``index``'s halt: the filter on, in real time or with ``deadlock_then``.

    ``logger``: the node's; the halt is an error, an escape taken a warning.
    """
    if spec.safe and (spec.deadlock_then or not lockstep):
        return DeadlockHalt(spec, index, dt_ns, logger.error, logger.warning)
    return None
