"""Trajectory recording: one row per step (numpy only)."""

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
    """Rows of (step, t, p (8), z, e (6), headings (4), law) appended once per step."""

    def __init__(self) -> None:
        self._rows: list[np.ndarray] = []

    def append(self, step: int, t: float, p: np.ndarray, z: float, err: np.ndarray,
               headings: np.ndarray | None = None, law: float = 0.0) -> None:
        """Record one step (headings default to zero, the law to 0 = virtual)."""
        th = np.zeros(4) if headings is None else np.ravel(headings)
        self._rows.append(np.concatenate([[step, t], np.ravel(p), [z], np.ravel(err), th,
                                          [law]]))

    def __len__(self) -> int:
        return len(self._rows)

    def array(self) -> np.ndarray:
        """``(n, 22)`` array in :data:`COLUMNS` order."""
        return np.array(self._rows).reshape(-1, len(COLUMNS))

    def write(self, path: str) -> None:
        """Write CSV (header + one row per step); ``.npz`` paths get a compressed archive."""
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
