"""
Simulated faults on the measurement links: noise, drops, delay with jitter (numpy, no ROS).

Seeded, so a run with faults is repeatable.  The random numbers are drawn in one fixed
order per step: the noise of the whole step first, then for each message in the publishing
order a drop draw (when drops are on) and a delay draw (when delays are on).
"""

from __future__ import annotations

from typing import Any, Iterator

import numpy as np

__all__ = ['LinkFaults']


class LinkFaults:
    """
    The measurement links' faults.

    :param seed: the random seed.
    :param noise_sigma: Gaussian noise sigma on every measured coordinate [m]; 0 = none.
    :param drop: probability that a message is dropped, in [0, 1).
    :param delay: delay of every message [s, steady clock]; 0 = none.
    :param jitter: the delay varies uniformly by +- this [s].
    """

    def __init__(self, seed: int, noise_sigma: float = 0.0, drop: float = 0.0,
                 delay: float = 0.0, jitter: float = 0.0) -> None:
        self._rng = np.random.default_rng(seed)
        self.noise_sigma, self.drop, self.delay, self.jitter = noise_sigma, drop, delay, jitter
        self.dropped = 0
        self._queue: list[tuple[float, int, Any, float]] = []   # (release, agent, msg, born)

    def noisy(self, values: np.ndarray) -> np.ndarray:
        """Return ``values`` with the links' noise added (unchanged without noise)."""
        if self.noise_sigma > 0:
            return values + self._rng.normal(0.0, self.noise_sigma, values.shape)
        return values

    def deliveries(self, order: list[int], now: float) -> Iterator[tuple[int, float | None]]:
        """
        Yield ``(agent index, release time)`` for each message not dropped, in ``order``.

        The release time [s, steady clock] is None for a message to send now.
        """
        for i in order:
            if self.drop > 0 and self._rng.random() < self.drop:
                self.dropped += 1
                continue
            if self.delay > 0:
                yield i, now + self.delay + self._rng.uniform(-self.jitter, self.jitter)
            else:
                yield i, None

    def hold(self, release: float, agent: int, message: Any, born: float = 0.0) -> None:
        """Keep a delayed message until ``release`` [s, steady]; ``born``: its step's time."""
        self._queue.append((release, agent, message, born))

    def due(self, now: float) -> list[tuple[int, Any, float]]:
        """Return (and forget) ``(agent, message, born)`` due at ``now``, earliest first."""
        if not self._queue:
            return []
        due = sorted((d for d in self._queue if d[0] <= now), key=lambda d: d[0])
        if due:
            self._queue = [d for d in self._queue if d[0] > now]
        return [(i, msg, born) for _, i, msg, born in due]
