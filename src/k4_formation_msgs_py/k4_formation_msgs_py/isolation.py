"""
DDS isolation for runs and tests sharing one host.

Each run claims a ROS domain id with an exclusive lock file, so two concurrent runs (or test
sessions) never share a domain; with localhost-only discovery their traffic never meets.
``run_formation.sh`` uses the same lock files (``scripts/k4env.sh: k4_claim_domain``).

Shared memory.  Fast DDS's shared-memory transport keeps, per port of a domain,
``fastrtps_port<P>``, ``sem.fastrtps_port<P>_mutex`` and the lock file
``fastrtps_port<P>_el``, and per participant a data segment ``fastrtps_<16 hex>`` with its
``_el``; a participant that is killed (SIGKILL) cannot remove its own, and the ``fastdds shm
clean`` shipped with the PyPI wheels looks for another file prefix and removes none of them
(measured: "0 zombie ports cleaned" with 60 stale files present).  Besides its domain's
ports, every participant also opens one port numbered from 7000 up, the lowest one free,
whatever its domain (measured: participants of domains 3 and 4 alive together opened
``fastrtps_port7000`` and ``7001``; a clean exit removes them, a SIGKILL leaves the segment,
the mutex and the lock): a port below the RTPS domain ports (``7400 + 250 d``), Fast DDS's
own, shared by every domain on the host.  :func:`clean_shm` removes exactly the files of one
domain's ports (``7400 + 250 d`` up to the next domain), of the shared ports 7000-7399 and
the participant segments of nobody, that no live process uses (none maps the segment, none
holds its ``_el`` lock), so a live run's files, or another domain's ports, are never
touched.  ``python -m
k4_formation_msgs_py.isolation clean-shm D`` does the same from a script.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import sys
import tempfile
import time
from typing import IO, Iterable, Iterator

__all__ = ['DomainLease', 'claim_domain_id', 'cleaners_held', 'clean_shm', 'domain_shm_files',
           'LOCALHOST_ENV', 'mapped_paths', 'port_in_use', 'SHARED_PORTS']

#: Where Fast DDS keeps its shared-memory segments, and their names.
SHM_DIR = '/dev/shm'
_SHM_FILE = re.compile(r'^(?:sem\.)?fastrtps_port(\d+)(?:_mutex|_el)?$')
#: A participant's data segment (not domain-scoped) and its lock file.
_SEGMENT_FILE = re.compile(r'^fastrtps_([0-9a-f]{16})(?:_el)?$')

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


def _lock_folder() -> str:
    folder = os.path.join(os.environ.get('TMPDIR', tempfile.gettempdir()), 'k4_formation_domains')
    os.makedirs(folder, exist_ok=True)
    return folder


@contextlib.contextmanager
def cleaners_held(timeout: float = 30.0) -> Iterator[None]:
    """
    Hold every :func:`clean_shm` on this host off while the block runs (at most ``timeout`` s).

    The shared ports are every domain's: runs in parallel clean them too.  One that looks at
    what a cleaning removed (a test) holds the others off meanwhile.  Within one process it
    nests (a cleaning inside the block runs at once).
    """
    if _held[0]:
        _held[0] += 1
        try:
            yield
        finally:
            _held[0] -= 1
        return
    handle = open(os.path.join(_lock_folder(), 'shm-clean.lock'), 'w')
    deadline = time.monotonic() + timeout
    try:
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError:
                if time.monotonic() > deadline:
                    break                   # a stuck holder never stops a cleaning for good
                time.sleep(0.01)
        _held[0] = 1
        yield
    finally:
        _held[0] = 0
        handle.close()                      # (closing releases the lock)


_held = [0]     # this process's depth of cleaners_held


def claim_domain_id(exclude: tuple[int, ...] = ()) -> DomainLease:
    """
    Claim a free domain id in 1..100 (raises RuntimeError if all are taken).

    The claimed domain's unused Fast DDS shared-memory files are removed first.
    """
    folder = _lock_folder()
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
        # the domain is ours now: segments no process maps are an earlier run's leftovers,
        # and a new participant reusing such a port can lose its shared-memory traffic
        clean_shm(domain)
        return DomainLease(domain, handle)
    raise RuntimeError('no free ROS domain id in 1..100')


def _domain_ports(domain_id: int) -> range:
    base = 7400 + 250 * int(domain_id)
    return range(base, base + 250)


#: The ports every participant opens besides its domain's (one each, from 7000 up): below
#: the lowest RTPS domain port, 7400.
SHARED_PORTS = range(7000, 7400)


def domain_shm_files(domain_id: int | None, folder: str = SHM_DIR) -> list[str]:
    """
    Names of the Fast DDS shared-memory files of ``domain_id``'s ports in ``folder``.

    ``None``: the files of the ports every domain shares (:data:`SHARED_PORTS`).
    """
    ports = SHARED_PORTS if domain_id is None else _domain_ports(domain_id)
    try:
        names = os.listdir(folder)
    except OSError:
        return []
    return sorted(n for n in names if (m := _SHM_FILE.match(n)) and int(m.group(1)) in ports)


def mapped_paths(pids: Iterable[int] | None = None) -> set[str]:
    """Every /dev/shm path the live processes ``pids`` map (default: all; from /proc/*/maps)."""
    found: set[str] = set()
    for pid in (os.listdir('/proc') if pids is None else map(str, pids)):
        if not pid.isdigit():
            continue
        try:
            with open(f'/proc/{pid}/maps', encoding='utf-8', errors='replace') as fh:
                for line in fh:
                    i = line.find(SHM_DIR + '/')
                    if i >= 0:
                        found.add(line[i:].strip().removesuffix(' (deleted)'))
        except OSError:
            continue
    return found


def _locked(path: str) -> bool:
    """Tell whether some process holds the Fast DDS lock file ``path`` (an ``_el`` file)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def clean_shm(domain_id: int, folder: str = SHM_DIR) -> list[str]:
    """
    Remove the unused Fast DDS shared-memory files of ``domain_id``; return their names.

    The domain's ports, the ports every domain shares (:data:`SHARED_PORTS`) and the
    participant segments.  A port's segment, mutex and lock go together, and only if no live
    process maps the segment and none holds the lock; participant segments
    (``fastrtps_<hex>``, no domain of their own) go by the same rule.
    """
    if folder != SHM_DIR:
        return _clean(domain_id, folder, set())
    with cleaners_held():
        return _clean(domain_id, folder, mapped_paths())


def port_in_use(name: str, folder: str = SHM_DIR) -> bool:
    """Tell whether a live process uses the port of the shared-memory file ``name``."""
    return _in_use(f'fastrtps_port{_SHM_FILE.match(name).group(1)}', folder,
                   mapped_paths() if folder == SHM_DIR else set())


def _in_use(base: str, folder: str, mapped: set[str]) -> bool:
    """Tell whether the group ``base`` is used: its segment mapped or its lock held."""
    return (os.path.join(SHM_DIR, base) in mapped
            or _locked(os.path.join(folder, f'{base}_el')))


def _clean(domain_id: int, folder: str, mapped: set[str]) -> list[str]:

    names = domain_shm_files(domain_id, folder) + domain_shm_files(None, folder)
    try:
        segments = sorted(n for n in os.listdir(folder) if _SEGMENT_FILE.match(n))
    except OSError:
        segments = []
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(f'fastrtps_port{_SHM_FILE.match(n).group(1)}', []).append(n)
    for n in segments:
        groups.setdefault(f'fastrtps_{_SEGMENT_FILE.match(n).group(1)}', []).append(n)
    removed = []
    for base, files in sorted(groups.items()):
        if _in_use(base, folder, mapped):
            continue
        for n in files:
            try:
                os.unlink(os.path.join(folder, n))
                removed.append(n)
            except OSError:
                pass
    return removed


def main(argv: list[str] | None = None) -> int:
    """``python -m k4_formation_msgs_py.isolation clean-shm DOMAIN``."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2 or args[0] != 'clean-shm' or not args[1].isdigit():
        print('usage: python -m k4_formation_msgs_py.isolation clean-shm DOMAIN', file=sys.stderr)
        return 2
    clean_shm(int(args[1]))
    return 0


if __name__ == '__main__':
    sys.exit(main())
