"""
The real-time loop's delays: the commands' simulated delay and what the loop really was.

* :class:`CommandDelay`: ``command_delay`` +- ``command_jitter`` [s, steady clock], the robot's
  side of the loop: a command is integrated no earlier than that long after it arrives (at
  the first tick after its release), and never before the one sent ahead of it: a robot's
  command link is a queue (a reliable DDS writer delivers in order; a jittered command
  waits behind a later-released one), so jitter delays commands but never reorders them.
  Seeded from ``seed`` in a stream of its own, so the measurement faults draw the same
  numbers with or without it.
* :class:`TickSchedule`: the ideal tick schedule at ``rate_hz``, anchored at the first tick,
  and how late every tick ran against it.
* :class:`LoopStats`: per agent, what each part of the loop measured in the simulator's own
  steady clock (no other clock is needed): the **measurement age** (from the tick that
  produced a state to the moment its measurement went to DDS: the simulated link delay; the
  DDS transit of well under a millisecond on one host is not in it), the **command latency**
  (from a command's arrival at the simulator to the tick that first integrates it: the
  simulated command delay plus the wait for the tick), and the **loop delay** (how many
  steps after the state it answers a command was first integrated, x dt: the whole loop,
  DDS and the agent's computation included; what the agent's compensation is told).
  Percentiles (p50, p99) and the maximum, from histograms of 0.1 ms bins allocated once:
  memory stays flat however long the run.

Numpy, no ROS.
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ['CommandDelay', 'LoopStats', 'REPORT_EVERY', 'TickSchedule', 'loop_reports']

#: Real time: an agent hears its loop every this many steps (and every step until one of
#: its commands is integrated).  It averages its last reports
#: (:data:`k4_formation_agent.ownmotion.REPORTS_AVERAGED`): a sample of the loop does as
#: well as all of it, and each report is one message more per agent and step for both
#: ends (measured: at 400 Hz half the simulator's messages were reports).
REPORT_EVERY = 4


class CommandDelay:
    """
    Commands held for ``delay`` +- ``jitter`` [s] after they arrive, then released in order.

    :param seed: the simulator's ``seed`` (its own stream: ``[seed, 1]``).
    """

    def __init__(self, seed: int, delay: float, jitter: float) -> None:
        self._rng = np.random.default_rng([seed, 1])
        self.delay, self.jitter = delay, jitter
        self._queue: list[tuple[float, int, int, np.ndarray, float]] = []
        self._last: dict[int, float] = {}          # each agent's latest release [s]

    def hold(self, agent_id: int, stamp: int, v: np.ndarray, now: float) -> None:
        """Hold agent ``agent_id``'s command (stamp [ns], ``(2,)``) that arrived at ``now`` [s]."""
        jitter = self._rng.uniform(-self.jitter, self.jitter) if self.jitter > 0 else 0.0
        release = max(now + self.delay + jitter, self._last.get(agent_id, -np.inf))
        self._last[agent_id] = release                     # in order, per agent
        self._queue.append((release, agent_id, stamp, v, now))

    def due(self, now: float) -> list[tuple[int, int, np.ndarray, float]]:
        """Return (and forget) ``(agent_id, stamp, v, arrival)`` due at ``now``, earliest first."""
        if not self._queue:
            return []
        due = sorted((q for q in self._queue if q[0] <= now), key=lambda q: q[0])
        if due:
            self._queue = [q for q in self._queue if q[0] > now]
        return [(a, stamp, v, arrival) for _, a, stamp, v, arrival in due]


class _Histogram:
    """Durations [s] in 0.1 ms bins over [0, 2 s) (longer ones in the last bin)."""

    BIN = 1e-4
    SPAN = 2.0

    def __init__(self) -> None:
        # written, not np.zeros: pages resident from the start (see TickSchedule)
        self._counts = np.full(int(round(self.SPAN / self.BIN)) + 1, 0, dtype=np.int64)
        self.n = 0
        self.max = 0.0

    def add(self, seconds: float) -> None:
        k = int(max(seconds, 0.0) / self.BIN)
        self._counts[min(k, len(self._counts) - 1)] += 1
        self.n += 1
        self.max = max(self.max, seconds)

    def summary(self) -> dict[str, float]:
        cum = np.cumsum(self._counts)

        def pct(q: float) -> float:
            return float(np.searchsorted(cum, q / 100.0 * self.n) * self.BIN * 1e3)

        return {'p50': pct(50), 'p99': pct(99), 'max': self.max * 1e3, 'count': self.n}


class LoopStats:
    """What each agent's loop measured: measurement age, command latency, loop delay."""

    KINDS = ('measurement_age_ms', 'command_latency_ms', 'loop_delay_ms')

    def __init__(self) -> None:
        self._h = {(i, kind): _Histogram() for i in range(1, 5) for kind in self.KINDS}

    def measurement_age(self, agent_id: int, seconds: float) -> None:
        """Count a measurement of ``agent_id`` sent ``seconds`` after its state's tick."""
        self._h[agent_id, 'measurement_age_ms'].add(seconds)

    def first_use(self, agent_id: int, latency: float, delay: float) -> None:
        """Count a command first integrated ``latency`` [s] after arriving, ``delay`` [s] late."""
        self._h[agent_id, 'command_latency_ms'].add(latency)
        self._h[agent_id, 'loop_delay_ms'].add(delay)

    def summary(self, compensation: str) -> dict[str, dict]:
        """Return the summary's ``loop``: per agent each kind's p50, p99, max [ms] and count."""
        out = {}
        for i in range(1, 5):
            out[f'agent_{i}'] = {kind: self._h[i, kind].summary() for kind in self.KINDS}
        out['delay_compensation'] = compensation
        return out


def loop_reports(held, step: int, dt_ns: int, stats: LoopStats,
                 now: float, every: int = 1) -> list[tuple[int, int, bool]]:
    """
    Record each command integrated for the first time; return the loop reports to publish.

    ``held`` (:class:`.run.HeldCommands`) has just given the commands of the tick that
    integrates ``step`` k to k + 1.  An agent hears the loop delay of its command integrated,
    from its first integration: the command answering m, first integrated from step m + L,
    was L steps late, so state k + 1 lacks its commands answering k + 1 - L and later (one
    held over a lost successor does not lengthen the loop).  One that has never commanded
    hears that state k + 1 lacks all of them: k + 1 steps.  One held still for staleness
    hears nothing.  Returns ``(agent index, delay [ns], none of its commands integrated yet)``;
    with ``every`` > 1 an agent with a command integrated hears it every ``every`` steps,
    staggered: agent index i at the steps k with (k + i) % every == 0, so a step carries at
    most one of those reports (four at once made every fourth tick long: at 400 Hz the
    simulator's tick then fell behind 3-45 times in 1,200, staggered 0-4).  The statistics
    still count every first integration.
    """
    for agent_id, lag, arrival in held.first_used:
        stats.first_use(agent_id, now - arrival, lag * dt_ns * 1e-9)
    return [(i, (lag if lag is not None else step + 1) * dt_ns, lag is None)
            for i, lag in enumerate(held.applied)
            if (lag is not None and (step + i) % every == 0) or not held.commanded(i + 1)]


class TickSchedule:
    """
    Real time: the ideal tick schedule at ``rate_hz`` and every tick's lateness against it.

    The schedule is anchored at the first tick; a tick the timer skips (it runs late past a
    whole period) adds one period to every later lateness, which ``ticks_behind_schedule``
    counts.  Memory stays flat however long the run: the whole run's lateness is kept as a
    histogram (:data:`LATENESS_BIN` wide bins, so its percentiles are good to 10 us), the
    first minute as it came, the last minute in a ring.
    """

    #: Histogram bin [s] and range [s] of the lateness over the whole run (outside: the edge
    #: bins, i.e. "at most -50 ms early" / "at least 1 s late").
    LATENESS_BIN = 1e-5
    LATENESS_RANGE = (-0.05, 1.0)

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self.rate_hz = rate_hz
        self.count = 0
        self.last = 0.0
        self._next = 0.0
        lo, hi = self.LATENESS_RANGE
        # written, not np.zeros: calloc'ed pages would become resident one by one as the
        # lateness reaches new bins (measured: +0.5 MB over a 30-minute soak); 0.8 MB now
        self._hist = np.full(int(round((hi - lo) / self.LATENESS_BIN)) + 1, 0, dtype=np.int64)
        self._minute = int(60 * rate_hz)
        self._first: list[float] = []
        self._recent: deque[float] = deque(maxlen=self._minute + 1)

    def tick(self, now: float) -> None:
        """Record a tick at ``now`` [s, steady clock]."""
        if not self.count:
            self._next = now
        late = now - self._next
        self._next += self.period
        self.count += 1
        self.last = late
        lo = self.LATENESS_RANGE[0]
        k = int(round((late - lo) / self.LATENESS_BIN))
        self._hist[min(max(k, 0), len(self._hist) - 1)] += 1
        if len(self._first) < self._minute:
            self._first.append(late)
        self._recent.append(late)

    def _percentile(self, q: float) -> float:
        cum = np.cumsum(self._hist)
        k = int(np.searchsorted(cum, q / 100.0 * cum[-1]))
        return self.LATENESS_RANGE[0] + k * self.LATENESS_BIN

    def summary(self, wall: float) -> dict[str, float]:
        """Return the summary keys of the ticks (none before the first tick)."""
        if not self.count:
            return {}
        out = {'rate_hz': self.rate_hz,
               'achieved_rate_hz': self.count / wall if wall > 0 else 0.0,
               'tick_lateness_p50_ms': self._percentile(50) * 1e3,
               'tick_lateness_p99_ms': self._percentile(99) * 1e3,
               'ticks_behind_schedule': int(round(self.last / self.period))}
        if self.count >= 2 * self._minute:   # long runs: does the loop get later as it runs?
            first, last = np.array(self._first), np.array(self._recent)
            out.update(
                tick_lateness_first_minute_p99_ms=float(np.percentile(first, 99) * 1e3),
                tick_lateness_last_minute_p99_ms=float(np.percentile(last[1:], 99) * 1e3),
                tick_interval_first_minute_p99_ms=float(
                    np.percentile(self.period + np.diff(first), 99) * 1e3),
                tick_interval_last_minute_p99_ms=float(
                    np.percentile(self.period + np.diff(last), 99) * 1e3))
        return out
