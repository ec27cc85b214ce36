"""
The virtual-z samples a non-virtual agent holds, by simulator run and stamp (plain Python).

(:class:`VirtualZ` is the virtual agent's own z: its value at a stamp, integrated with the
simulator's zero-order hold.)

Every z message carries the run it belongs to (the simulator's random run id, 0 when no
simulator announces one, e.g. robots behind a pose bridge).  An agent uses only the z of the
run it has joined; samples of another run are kept (bounded) because a restarted simulator's
first z may arrive before its run announcement (two topics, no order between them), and are
dropped when the agent joins a run they are not of.
"""

from __future__ import annotations

import heapq

__all__ = ['VirtualZ', 'ZInbox', 'ZSample']

#: ``(z [m], gradient flag)``: the virtual coordinate and whether the hybrid law has switched.
ZSample = tuple[float, bool]


class ZInbox:
    """
    The z samples of the joined run (lockstep pairs by stamp) and the newest (real time).

    :param size: samples kept over all runs (the oldest stamps go first).
    """

    def __init__(self, size: int = 64) -> None:
        self.size = size
        self.run = 0                  # the run joined (0: none announced)
        self.latest: ZSample | None = None
        self.arrival_ns = 0           # node-clock time [ns] the newest sample of the run came
        self.other_runs = 0           # samples received of a run other than the joined one
        self._samples: dict[tuple[int, int], ZSample] = {}
        self._order: list[tuple[int, int]] = []    # heap of (stamp, run) of the samples kept

    def put(self, run: int, stamp: int, sample: ZSample, arrival_ns: int) -> bool:
        """Keep a sample; return whether it belongs to the joined run."""
        key = (run, stamp)
        if key not in self._samples:
            heapq.heappush(self._order, (stamp, run))
        self._samples[key] = sample
        while len(self._samples) > self.size:         # the oldest stamp goes
            oldest, of_run = heapq.heappop(self._order)
            self._samples.pop((of_run, oldest), None)
        if run != self.run:
            self.other_runs += 1
            return False
        self.latest = sample
        self.arrival_ns = arrival_ns
        return True

    def join(self, run: int, arrival_ns: int) -> None:
        """Use run ``run`` from now on: forget other runs' samples, keep what came of it."""
        self.run = run
        self._keep({k: s for k, s in self._samples.items() if k[0] == run})
        newest = max((k[1] for k in self._samples), default=None)
        self.latest = None if newest is None else self._samples[(run, newest)]
        self.arrival_ns = arrival_ns

    def at(self, stamp: int) -> ZSample | None:
        """Return the joined run's sample of step ``stamp`` [ns], if it came."""
        return self._samples.get((self.run, stamp))

    def forget_after(self, stamp: int) -> None:
        """Drop the joined run's samples later than ``stamp`` (its simulator went back)."""
        self._keep({k: s for k, s in self._samples.items()
                    if k[0] != self.run or k[1] <= stamp})

    def _keep(self, samples: dict[tuple[int, int], ZSample]) -> None:
        self._samples = samples
        self._order = [(k[1], k[0]) for k in samples]
        heapq.heapify(self._order)


class VirtualZ:
    """
    The virtual agent's z: z(t) at the stamp t it answered and the rate held since then.

    ``z(t') = z(t) + (t' - t) * kz * rate`` (the simulator's zero-order hold; a step of exactly
    ``dt_ns`` integrates ``dt`` itself, not its nanosecond rounding).

    :param z0: the initial z [m] (``initial_virtual_z``).
    :param dt: the step [s]; dt_ns: the same in ns.
    """

    def __init__(self, z0: float, dt: float, dt_ns: int) -> None:
        self.z0, self.dt, self.dt_ns = z0, dt, dt_ns
        self.reset()

    def reset(self) -> None:
        """Start again from z0 (a new run)."""
        self.z, self.stamp, self.rate = self.z0, None, 0.0

    def at(self, stamp: int, kz: float) -> tuple[float, str]:
        """
        Return z at ``stamp`` and how it was found: ``'initial'``, ``'again'`` or ``'held'``.

        ``'initial'``: the first step, or one before the last (the simulator restarted);
        ``'again'``: the same stamp as the last (a re-sent step).
        """
        if self.stamp is None or stamp < self.stamp:
            return self.z0, 'initial'
        if stamp == self.stamp:
            return self.z, 'again'
        elapsed = stamp - self.stamp
        h = self.dt if elapsed == self.dt_ns else elapsed * 1e-9
        return self.z + h * kz * self.rate, 'held'

    def hold(self, z: float, stamp: int, rate: float) -> None:
        """Keep z at ``stamp`` and the rate [m/s per unit kz] it changes with from there."""
        self.z, self.stamp, self.rate = z, stamp, rate
