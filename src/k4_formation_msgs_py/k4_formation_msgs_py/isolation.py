"""
DDS isolation for runs and tests sharing one host.

Each run claims a ROS domain id with an exclusive lock file, so two concurrent runs (or test
sessions) never share a domain; with localhost-only discovery their traffic never meets.
``run_formation.sh`` uses the same lock files (``scripts/k4env.sh: k4_claim_domain``).
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from typing import IO

__all__ = ['DomainLease', 'claim_domain_id', 'LOCALHOST_ENV']

#: Environment that keeps discovery on this host (Jazzy's replacement of ROS_LOCALHOST_ONLY).
LOCALHOST_ENV = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


class DomainLease:
    """A claimed domain id; the claim lasts until :meth:`release` or process exit."""

    def __init__(self, domain_id: int, handle: IO[str]) -> None:
        self.domain_id = domain_id
        self._handle = handle

    def release(self) -> None:
        """Give the domain id back."""
        if not self._handle.closed:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()


def claim_domain_id(exclude: tuple[int, ...] = ()) -> DomainLease:
    """Claim a free domain id in 1..100 (raises RuntimeError if all are taken)."""
    folder = os.path.join(os.environ.get('TMPDIR', tempfile.gettempdir()), 'k4_formation_domains')
    os.makedirs(folder, exist_ok=True)
    start = os.getpid() % 100
    for off in range(100):
        domain = (start + off) % 100 + 1
        if domain in exclude:
            continue
        handle = open(os.path.join(folder, f'{domain}.lock'), 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        return DomainLease(domain, handle)
    raise RuntimeError('no free ROS domain id in 1..100')
