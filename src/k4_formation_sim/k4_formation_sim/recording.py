"""Trajectory recording: one row per step, streamed to a file or kept (numpy only)."""

from __future__ import annotations

import os

from k4_formation_agent.core.geometry import EDGE_LABELS
import numpy as np

__all__ = ['COLUMNS', 'Trajectory', 'read_csv']

#: CSV columns: step, sim time [s], controlled points [m; world] (hand points for unicycles),
#: virtual z [m], signed errors [m], robot headings [rad], the law in force (0 virtual, 1
#: gradient: a hybrid run switches from 0 to 1).
COLUMNS: tuple[str, ...] = (('step', 't') + tuple(f'p{i}{c}' for i in range(1, 5) for c in 'xy')
                            + ('z',) + tuple(f'e{lab}' for lab in EDGE_LABELS)
                            + tuple(f'th{i}' for i in range(1, 5)) + ('law',))


class Trajectory:
    """
    Rows of (step, t, p (8), z, e (6), headings (4), law), one per step.

    :param path: stream every row to this file as it comes (CSV; ``.npz``: raw rows to
        ``PATH.part`` while running, compressed into the archive by :meth:`close`); None:
        no file.
    :param keep: also keep the rows in memory (:meth:`array`).  A simulator node keeps
        nothing (its memory stays flat however long it runs); tools and tests that need the
        rows keep them.
    """

    def __init__(self, path: str | None = None, keep: bool = True) -> None:
        self.path = path
        self.keep = keep
        self._rows: list[np.ndarray] = []
        self._count = 0
        self._fh = None
        if path:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            if path.endswith('.npz'):
                self._fh = open(f'{path}.part', 'wb')
            else:
                self._fh = open(path, 'w', encoding='utf-8')
                self._fh.write(','.join(COLUMNS) + '\n')

    def append(self, step: int, t: float, p: np.ndarray, z: float, err: np.ndarray,
               headings: np.ndarray | None = None, law: float = 0.0) -> None:
        """Record one step (headings default to zero, the law to 0 = virtual)."""
        th = np.zeros(4) if headings is None else np.ravel(headings)
        row = np.concatenate([[step, t], np.ravel(p), [z], np.ravel(err), th, [law]])
        self._count += 1
        if self.keep:
            self._rows.append(row)
        if self._fh is not None:
            if self.path.endswith('.npz'):
                self._fh.write(row.astype('<f8').tobytes())
            else:
                self._fh.write(','.join(f'{x:.10g}' for x in row) + '\n')

    def __len__(self) -> int:
        return self._count

    def array(self) -> np.ndarray:
        """``(n, 22)`` array in :data:`COLUMNS` order (the kept rows)."""
        if not self.keep:
            raise ValueError('this trajectory keeps no rows in memory (keep=False)')
        return np.array(self._rows).reshape(-1, len(COLUMNS))

    def close(self) -> None:
        """Finish the file (an NPZ archive is compressed now); rows appended later are lost."""
        if self._fh is None:
            return
        self._fh.close()
        self._fh = None
        if self.path.endswith('.npz'):
            part = f'{self.path}.part'
            data = np.fromfile(part, dtype='<f8').reshape(-1, len(COLUMNS))
            np.savez_compressed(self.path, columns=np.array(COLUMNS), data=data)
            os.remove(part)

    def write(self, path: str) -> None:
        """Write the kept rows as CSV (header + one row per step), or NPZ by extension."""
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        data = self.array()
        if path.endswith('.npz'):
            np.savez_compressed(path, columns=np.array(COLUMNS), data=data)
        else:
            np.savetxt(path, data, delimiter=',', header=','.join(COLUMNS), comments='',
                       fmt='%.10g')


def read_csv(path: str) -> np.ndarray:
    """
    Read a trajectory CSV back as an ``(n, 22)`` array.

    Older CSVs: 17 columns (before headings were recorded) get zero headings, and 17 or 21
    columns (before the law was recorded) a ``law`` column of NaN (unknown).
    """
    data = np.loadtxt(path, delimiter=',', skiprows=1, ndmin=2)
    if data.shape[1] == len(COLUMNS) - 5:
        data = np.hstack([data, np.zeros((data.shape[0], 4))])
    if data.shape[1] == len(COLUMNS) - 1:
        data = np.hstack([data, np.full((data.shape[0], 1), np.nan)])
    return data
