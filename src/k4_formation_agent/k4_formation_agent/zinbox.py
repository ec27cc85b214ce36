"""
The virtual-z samples a non-virtual agent holds, by simulator run and stamp (plain Python).

Every z message carries the run it belongs to (the simulator's random run id, 0 when no
simulator announces one, e.g. robots behind a pose bridge).  An agent uses only the z of the
run it has joined; samples of another run are kept (bounded) because a restarted simulator's
first z may arrive before its run announcement (two topics, no order between them), and are
dropped when the agent joins a run they are not of.
"""

from __future__ import annotations

__all__ = ['ZInbox', 'ZSample']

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

    def put(self, run: int, stamp: int, sample: ZSample, arrival_ns: int) -> bool:
        """Keep a sample; return whether it belongs to the joined run."""
        self._samples[(run, stamp)] = sample
        if len(self._samples) > self.size:
            del self._samples[min(self._samples, key=lambda k: k[1])]
        if run != self.run:
            self.other_runs += 1
            return False
        self.latest = sample
        self.arrival_ns = arrival_ns
        return True

    def join(self, run: int, arrival_ns: int) -> None:
        """Use run ``run`` from now on: forget other runs' samples, keep what came of it."""
        self.run = run
        self._samples = {k: s for k, s in self._samples.items() if k[0] == run}
        newest = max((k[1] for k in self._samples), default=None)
        self.latest = None if newest is None else self._samples[(run, newest)]
        self.arrival_ns = arrival_ns

    def at(self, stamp: int) -> ZSample | None:
        """Return the joined run's sample of step ``stamp`` [ns], if it came."""
        return self._samples.get((self.run, stamp))

    def forget_after(self, stamp: int) -> None:
        """Drop the joined run's samples later than ``stamp`` (its simulator went back)."""
        self._samples = {k: s for k, s in self._samples.items()
                         if k[0] != self.run or k[1] <= stamp}
