"""
An agent's own-motion compensation: its commands, the loop's delay, the measurements it sees.

``delay_compensation: own_motion`` (the default): before the law and the safety filter, the
agent takes its neighbours' relative positions against its own controlled point predicted
over the loop's delay D from its own commands (:mod:`.core.prediction`); neighbours are
used as measured.  What D is, by where the agent runs:

* **lockstep**: ``loop_delay_steps`` x dt, exactly (the scenario every node agreed on);
* **real time with the simulator**: the mean of the world's last :data:`REPORTS_AVERAGED`
  reports (``agent_<i>/loop``: the delay of each command the world integrated, measured in
  its own steps, so no clock has to be shared).  The mean, not the latest: where a
  command's release falls near a tick the loop is L or L + 1 steps at random, and the
  latest report says nothing of the next command's (measured in a model of the loop with
  half the commands one step later: 332-1006 steps with the latest report, 314-439 with
  the mean, 311-324 with no jitter).  Before any of its commands is integrated the report
  says the state lacks all of them, exactly, and is taken as it is;
* **nothing reported** (a pose bridge, real robots): the configured ``loop_delay`` [s], the
  whole loop (measurement age plus command latency) as measured once on the robots.

A report that makes no sense is logged (throttled) and never enters the estimate as it
came: a negative delay (a command integrated before its measurement existed: the report
lies in the agent's future) is taken as 0; one beyond the horizon (longer than the agent
keeps its commands, ``input_timeout`` and at least 1 s: the measurement is too far in its
past to predict across) is cut to the horizon.  With ``delay_compensation: off`` or D = 0
nothing changes: the measurements go to the law exactly as they came.
"""

from __future__ import annotations

from collections import deque

from geometry_msgs.msg import PointStamped
from k4_formation_msgs_py import conversions as conv
from k4_formation_msgs_py import qos, topics
import numpy as np

from .core.prediction import CommandLog, compensate
from .core.settings import AgentSettings

__all__ = ['OwnMotion', 'REPORTS_AVERAGED']

#: The loop delay of real time is the mean of this many of the world's latest reports.
REPORTS_AVERAGED = 32


class OwnMotion:
    """
    One agent's command log, the loop's delay and the compensated measurements.

    :param settings: the agent's settings (its law, dt, lockstep, ``loop_delay``).
    :param dt_ns: the step [ns].
    :param log: ``log(text)`` for the throttled complaints (a :class:`.runtime.RejectLog`).
    """

    def __init__(self, settings: AgentSettings, dt_ns: int, log) -> None:
        self.settings = settings
        self._dt_ns = dt_ns
        self._log = log
        horizon = max(1.0, settings.input_timeout,
                      2 * settings.spec.loop_delay_steps * settings.dt)
        self.horizon_ns = int(round(horizon * 1e9))
        self.commands = CommandLog(2 * self.horizon_ns)
        self._reports: deque[int] = deque(maxlen=REPORTS_AVERAGED)   # integrated commands'
        self._none_yet: tuple[int, int] | None = None    # (stamp, delay) before the first
        self.reported = 0                    # loop reports received
        self.last_delay_ns = 0               # the delay used for the latest measurement

    def listen(self, node, inputs) -> None:
        """
        Real time: subscribe ``node`` to the world's loop report (``agent_<i>/loop``).

        ``inputs`` (:class:`.inputguard.InputGuard`) guards it and watches its publishers; a
        malformed report goes to the node's reject log (``node._reject``).
        """
        def on_loop(data: bytes) -> None:
            try:
                self.report(*conv.loop_report_from_cdr(data, node.agent_id))
            except conv.MessageError as err:
                node._reject(err)

        inputs.subscribe(PointStamped, topics.LOOP, on_loop, qos.reader(qos.control_qos()),
                         topics.LOOP)

    def reset(self) -> None:
        """Forget commands and reports (a new run, or the simulator went back in time)."""
        self.commands.clear()
        self._reports.clear()
        self._none_yet = None

    def sent(self, stamp_ns: int, command: np.ndarray) -> None:
        """
        Record a command sent for ``stamp_ns`` (as the world integrates it).

        Lockstep without a loop delay predicts over nothing: no log to keep.
        """
        s = self.settings
        if s.lockstep and not s.spec.loop_delay_steps:
            return
        self.commands.add(stamp_ns, command)

    def report(self, stamp_ns: int, delay_ns: int, none_yet: bool = False) -> None:
        """
        Take the world's loop report for the state stamped ``stamp_ns``.

        One that makes no sense never enters the estimate: a negative delay is taken as 0,
        one beyond the horizon as the horizon (logged, throttled).
        """
        self.reported += 1
        if delay_ns < 0:
            self._log(f'in the future (a command integrated {-delay_ns * 1e-6:.3g} ms before its '
                      'measurement): taken as no delay')
            delay_ns = 0
        elif delay_ns > self.horizon_ns:
            self._log(f'{delay_ns * 1e-6:.4g} ms is beyond the {self.horizon_ns * 1e-6:.4g} ms '
                      'the agent predicts across: cut to it')
            delay_ns = self.horizon_ns
        if none_yet:
            self._none_yet = (stamp_ns, delay_ns)
        else:
            self._reports.append(delay_ns)
            self._none_yet = None

    def delay_ns(self, stamp_ns: int) -> int:
        """Return the loop delay D [ns] to compensate for the measurement stamped ``stamp_ns``."""
        s = self.settings
        if s.lockstep:
            return s.spec.loop_delay_steps * self._dt_ns
        if self._reports:
            return int(round(sum(self._reports) / len(self._reports)))
        if self._none_yet is not None:        # the state lacks all of its commands
            t, delay = self._none_yet
            return min(max(delay + stamp_ns - t, 0), self.horizon_ns)
        return int(round(s.loop_delay * 1e9))

    def seen(self, stamp_ns: int, rel: np.ndarray) -> np.ndarray:
        """
        Return the measurements ``(3, 2)`` the law and the filter take for ``rel``.

        ``rel`` itself with compensation off or no delay; otherwise the neighbours against the
        predicted own point, in the predicted frame.
        """
        spec = self.settings.spec
        if not spec.compensating:
            return rel
        delay = self.last_delay_ns = self.delay_ns(stamp_ns)
        if delay <= 0:
            return rel
        cmds, durations = self.commands.window(stamp_ns, delay, self._dt_ns, self.settings.dt)
        return compensate(rel, cmds, durations, spec.unicycle, spec.hand_offset)
