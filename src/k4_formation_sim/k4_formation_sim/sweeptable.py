"""
A sweep's table and journal: one row per cell, resumable (numpy, pyarrow for Parquet).

* :func:`row`: a cell's row from its tasks' per-sample results: the shape (its size and
  shortest distance [m]), every axis value, the
  outcome fractions with their 95 % Wilson intervals, the closest approach, the median and
  90th-percentile steps to the formation, run cells' T / T_opt (median, p90, max) and the
  runs with a contact, the wall time its tasks took, the code's version.
* :class:`Table`: the rows so far, read back from a CSV or Parquet file (by extension) and
  written whole, atomically, whenever a cell completes.
* :class:`Journal`: every finished task's results, one JSON line each, appended and flushed
  as they come (``TABLE.journal.jsonl`` beside the table); a killed sweep resumed with the
  same ``--out`` recomputes only the cells not in the table and, of those, the tasks not
  in the journal.  It is removed once the table is complete.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
from typing import Any

from k4_formation_agent.core.basin import OUTCOME_NAMES, wilson_interval
from k4_formation_agent.core.errors import ConfigError
import numpy as np

from .sweepfile import _text

__all__ = ['Journal', 'Table', 'code_version', 'columns', 'row']


def code_version() -> str:
    """Return the code's version: ``git describe`` of the checkout, else the package's."""
    root = os.environ.get('K4_ROOT') or os.path.dirname(os.path.abspath(__file__))
    try:
        out = subprocess.run(['git', '-C', root, 'describe', '--always', '--dirty'],
                             capture_output=True, text=True, timeout=5)
        if out.returncode == 0 and out.stdout.strip():
            return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return 'k4_formation_sim 0.1.0'


def columns(axes: tuple[str, ...], kind: str, timed: bool = False) -> list[str]:
    """Return the table's columns, in order (``timed``: a fixed-step basin's T / T_opt too)."""
    cols = ['shape', 'size', 'd_min', *axes, 'kind', 'samples']
    for name in OUTCOME_NAMES:
        cols += [f'{name}_fraction', f'{name}_low', f'{name}_high']
    cols += ['min_separation', 'median_steps', 'p90_steps']
    if kind == 'runs' or timed:
        cols += ['t_over_t_opt_median', 't_over_t_opt_p90', 't_over_t_opt_max']
    if kind == 'runs':
        cols += ['contact_runs']
    return cols + ['wall_time', 'version']


def _percentile(values: list, q: float) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.percentile(vals, q)) if vals else None


def row(cell, kind: str, results: list[dict[str, Any]], version: str,
        timed: bool = False) -> dict[str, Any]:
    """Return the cell's row from its tasks' results (in any order)."""
    outcome = [o for r in results for o in r['outcome']]
    n = len(outcome)
    out: dict[str, Any] = {'shape': cell.shape, 'size': cell.size, 'd_min': cell.d_min}
    for name, value in cell.values:
        out[name] = (None if value is None              # a case that leaves the key out
                     else ('true' if value else 'false') if isinstance(value, bool)
                     else value if isinstance(value, (int, float, str))
                     else json.dumps(list(value)))
    out.update(kind=kind, samples=n)
    for k, name in enumerate(OUTCOME_NAMES):
        hits = sum(1 for o in outcome if o == k)
        low, high = wilson_interval(hits, n)
        out.update({f'{name}_fraction': hits / n if n else 0.0, f'{name}_low': low,
                    f'{name}_high': high})
    seps = [s for r in results for s in r['min_separation'] if s is not None and math.isfinite(s)]
    out['min_separation'] = min(seps) if seps else None
    steps = [s for r in results for s in r['steps']]
    out['median_steps'] = _percentile(steps, 50)
    out['p90_steps'] = _percentile(steps, 90)
    if kind == 'runs' or timed:
        ratio = [x for r in results for x in r['t_over_t_opt']]
        out['t_over_t_opt_median'] = _percentile(ratio, 50)
        out['t_over_t_opt_p90'] = _percentile(ratio, 90)
        out['t_over_t_opt_max'] = _percentile(ratio, 100)
    if kind == 'runs':
        out['contact_runs'] = sum(1 for r in results for c in r['contacts'] if c > 0)
    out['wall_time'] = float(sum(r['wall'] for r in results))
    out['version'] = version
    return out


class Table:
    """
    The rows of a sweep's table, by cell key, as a CSV or Parquet file holds them.

    :param path: ``.csv`` or ``.parquet``.
    :param cols: the columns (:func:`columns`); an existing file with other columns is
        refused (another sweep wrote it).
    """

    def __init__(self, path: str, cols: list[str], axes: tuple[str, ...]) -> None:
        if not path.endswith(('.csv', '.parquet')):
            raise ConfigError(f'--out: {path!r}: expected a .csv or .parquet file')
        self.path, self.cols, self.axes = path, cols, axes
        self.rows: dict[str, dict[str, Any]] = {}
        if os.path.exists(path):
            for r in self._read():
                self.rows[self.key_of(r)] = r

    def key_of(self, r: dict[str, Any]) -> str:
        """Return a row's cell key (the one :attr:`.sweepfile.Cell.key` gives)."""
        return json.dumps([str(r['shape']), *[_text(_typed(r[a])) for a in self.axes]])

    def _read(self) -> list[dict[str, Any]]:
        if self.path.endswith('.parquet'):
            import pyarrow.parquet as pq      # deferred for start-up: pyarrow is large
            table = pq.read_table(self.path)
            names = table.column_names
            rows = table.to_pylist()
        else:
            with open(self.path, newline='', encoding='utf-8') as fh:
                reader = csv.DictReader(fh)
                names = reader.fieldnames or []
                rows = [{k: _typed(v) for k, v in r.items()} for r in reader]
        if list(names) != self.cols:
            raise ConfigError(f'--out: {self.path} holds another sweep (columns '
                              f'{", ".join(names)}); choose another file or remove it')
        return rows

    def add(self, key: str, r: dict[str, Any]) -> None:
        """Keep a cell's row and write the whole table again."""
        self.rows[key] = r
        self.write()

    def write(self) -> None:
        """Write the table atomically (a temporary file and a rename)."""
        tmp = f'{self.path}.tmp{os.getpid()}'
        folder = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(folder, exist_ok=True)
        rows = list(self.rows.values())
        if self.path.endswith('.parquet'):
            import pyarrow as pa              # deferred for start-up: pyarrow is large
            import pyarrow.parquet as pq      # (start-up)
            data = {c: _column([r.get(c) for r in rows]) for c in self.cols}
            pq.write_table(pa.table(data), tmp)
        else:
            with open(tmp, 'w', newline='', encoding='utf-8') as fh:
                writer = csv.DictWriter(fh, fieldnames=self.cols)
                writer.writeheader()
                for r in rows:
                    writer.writerow({c: '' if r.get(c) is None else r.get(c) for c in self.cols})
        os.replace(tmp, self.path)


def _column(values: list) -> list:
    """Return a column Parquet can type: numbers as they are, unless any value is text."""
    numbers = all(v is None or isinstance(v, (int, float)) and not isinstance(v, bool)
                  for v in values)
    if numbers:
        return [None if v is None else float(v) if any(isinstance(w, float) for w in values)
                else v for v in values]
    return [None if v is None else _text(v) for v in values]


def _typed(v: Any) -> Any:
    """Return a CSV cell as the number it holds, or the text (empty: None)."""
    if v is None or v == '':
        return None
    if not isinstance(v, str):
        return v
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v


class Journal:
    """Finished tasks' results, one JSON line each, beside the table."""

    def __init__(self, table_path: str) -> None:
        self.path = f'{table_path}.journal.jsonl'
        self.done: dict[str, dict[int, dict[str, Any]]] = {}
        if os.path.exists(self.path):
            with open(self.path, encoding='utf-8') as fh:
                for line in fh:
                    try:
                        r = json.loads(line)
                    except ValueError:
                        continue              # a line cut by a kill: that task runs again
                    self.done.setdefault(r['cell'], {})[r['chunk']] = r
        self._fh = None

    def add(self, result: dict[str, Any]) -> None:
        """Append a finished task's results (flushed at once)."""
        if self._fh is None:
            self._fh = open(self.path, 'a', encoding='utf-8')
        self._fh.write(json.dumps(result) + '\n')
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.done.setdefault(result['cell'], {})[result['chunk']] = result

    def close(self, complete: bool) -> None:
        """Close it; remove it when the table is complete."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if complete and os.path.exists(self.path):
            os.remove(self.path)
