"""
``sweep SWEEP.yaml --out TABLE.csv|TABLE.parquet``: a study over shapes x axes, at scale.

    sweep SWEEP.yaml --out TABLE.csv [--workers N] [--scheduler tcp://HOST:PORT]
          [--plot PNG --x KEY [--y KEY] [--value COLUMN]]

Reads a sweep file (:mod:`.sweepfile`: a base scenario, the shapes, the axes, the samples per
cell, the seed, the kind of cell), checks every cell up front (a bad one: one line naming it,
the key and the value, exit 2, nothing run), splits the cells into tasks of ``chunk``
samples (:mod:`.sweeptasks`: pure functions of their inputs, so one slow shape does not hold
a whole worker and the same seeds give the same table whoever runs it) and runs them:

* ``--workers 1``: serially, in this process;
* by default on every local core: an embedded Dask ``LocalCluster`` (one single-threaded
  worker process per core).  Dask, not a process pool, so that one code path serves a laptop
  and a cluster, a worker that dies has its task rerun by the scheduler, and results are
  gathered as they complete;
* ``--scheduler tcp://HOST:PORT``: the same tasks on a running Dask cluster (start it with
  ``sweep_scheduler`` and one ``sweep_worker tcp://HOST:PORT`` per core on each host: they
  run in the project's environment).  An address where no scheduler answers within 10 s is
  one line, exit 2.

Progress (tqdm: samples, cells done, failures, rate and time left; quiet when not a
terminal) as tasks complete.  Each finished task goes to the journal beside the table and
each finished cell's row to the table (:mod:`.sweeptable`), so a killed sweep loses at most
the tasks in flight: run the same command again and it resumes.  ``--plot`` draws a heat map
of ``--value`` over ``--x`` and ``--y`` (or lines over ``--x``), averaged over the shapes and
the other axes.  Exit status 0 when every cell is in the table, 1 when a task failed or the
sweep was interrupted, 2 on bad input.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Iterator

from k4_formation_agent.cli import fail, run_main
from k4_formation_agent.core.errors import ConfigError

from .sweepfile import load_sweep, Sweep
from .sweeptable import code_version, columns, Journal, row, Table
from .sweeptasks import run_task, Task

PROG = 'sweep'
#: How long a scheduler given with --scheduler has to answer [s].
CONNECT_TIMEOUT = 10.0
#: A LocalCluster's keywords for no dashboard: its scheduler's HTTP server (always started) on
#: a free loopback port, not 8787, which another cluster may hold (Dask then warns and moves).
NO_DASHBOARD = {'dashboard_address': None,
                'scheduler_kwargs': {'dashboard_address': '127.0.0.1:0'}}


def plan(sweep: Sweep, cells, journal: Journal) -> list[Task]:
    """Return the tasks still to run for ``cells``: their chunks not in the journal."""
    tasks = []
    for cell in cells:
        done = journal.done.get(cell.key, {})
        params = _json(cell.params)
        for k, start in enumerate(range(0, sweep.samples, sweep.chunk)):
            if k in done:
                continue
            tasks.append(Task(cell.key, k, sweep.kind, params, cell.shape_index, sweep.seed,
                              sweep.box, tuple(range(start, min(start + sweep.chunk,
                                                                sweep.samples))),
                              cell.tolerance, cell.horizon_steps, sweep.max_horizon,
                              sweep.t_opt_limit, sweep.fixed_step))
    return tasks


def _json(params: dict) -> str:
    import json                              # deferred: the CLI's start-up stays small
    return json.dumps(params, sort_keys=True, default=float)


def serial(tasks: list[Task]) -> Iterator[tuple[Task, Any]]:
    """Run the tasks here, one after another; yield ``(task, result or exception)``."""
    for task in tasks:
        try:
            yield task, run_task(task)
        except Exception as err:            # noqa: B902 - a failed task is reported, not fatal
            yield task, err


def on_dask(tasks: list[Task], workers: int, scheduler: str | None
            ) -> Iterator[tuple[Task, Any]]:
    """Run the tasks on Dask (a LocalCluster, or ``scheduler``); yield as they complete."""
    import logging                           # deferred for start-up, with Dask:
    from distributed import as_completed, Client, LocalCluster   # Dask is large
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               silence_logs=logging.ERROR, **NO_DASHBOARD)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as err:
            raise ConfigError(f'--scheduler {scheduler}: no Dask scheduler answered within '
                              f'{CONNECT_TIMEOUT:g} s ({str(err).splitlines()[0]})') from None
    try:
        futures = {client.submit(run_task, t, key=t.name, pure=False): t for t in tasks}
        for future in as_completed(futures):
            task = futures[future]
            if future.status == 'error':
                yield task, future.exception()
            else:
                yield task, future.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _progress(total: int, cells: int):
    from tqdm import tqdm                   # deferred for start-up
    return tqdm(total=total, unit='sample', desc=PROG, disable=None, dynamic_ncols=True,
                postfix={'cells': f'0/{cells}', 'failed': 0})


def run_sweep(sweep: Sweep, out: str, workers: int, scheduler: str | None,
              log=print) -> tuple[int, int, list[str]]:
    """Run what the table and journal at ``out`` lack; return (cells done, cells, failures)."""
    table = Table(out, columns(sweep.axes, sweep.kind, sweep.fixed_step), sweep.axes)
    journal = Journal(out)
    version = code_version()
    pending = [c for c in sweep.cells if c.key not in table.rows]
    results = {c.key: list(journal.done.get(c.key, {}).values()) for c in pending}
    by_key = {c.key: c for c in pending}
    chunks = -(-sweep.samples // sweep.chunk)
    for key, res in list(results.items()):        # complete in the journal, not yet a row
        if len(res) == chunks:
            table.add(key, row(by_key[key], sweep.kind, res, version, sweep.fixed_step))
            del results[key]
    tasks = plan(sweep, [by_key[k] for k in results], journal)
    if len(sweep.cells) != len(pending):
        log(f'{PROG}: resuming: {len(sweep.cells) - len(results)} of {len(sweep.cells)} cells '
            f'already in {out}')
    failures: list[str] = []
    bar = _progress(sum(len(t.indices) for t in tasks), len(results))
    done_cells = 0
    local = workers == 1 and scheduler is None
    runner = serial(tasks) if local else on_dask(tasks, workers, scheduler)
    complete = False
    try:
        for task, result in runner:
            bar.update(len(task.indices))
            if isinstance(result, BaseException):
                failures.append(f'{by_key[task.cell_key].label()}, samples {task.indices[0]}-'
                                f'{task.indices[-1]}: {type(result).__name__}: '
                                f'{str(result).splitlines()[0] if str(result) else ""}')
            else:
                journal.add(result)
                results[task.cell_key].append(result)
                if len(results[task.cell_key]) == chunks:
                    table.add(task.cell_key, row(by_key[task.cell_key], sweep.kind,
                                                 results[task.cell_key], version,
                                                 sweep.fixed_step))
                    done_cells += 1
            bar.set_postfix(cells=f'{done_cells}/{len(results)}', failed=len(failures))
        complete = len(table.rows) == len(sweep.cells)
    finally:
        bar.close()
        journal.close(complete)
    if not table.rows or not os.path.exists(out):
        table.write()                               # an empty sweep still writes its header
    return len(table.rows), len(sweep.cells), failures


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[1])
    parser.add_argument('sweep', help='sweep file (YAML)')
    parser.add_argument('--out', required=True, help='the table: TABLE.csv or TABLE.parquet')
    parser.add_argument('--workers', type=int, default=None,
                        help='local worker processes (default: every core; 1: serial, here)')
    parser.add_argument('--scheduler', help='a running Dask scheduler, tcp://HOST:PORT')
    parser.add_argument('--plot', help='PNG: a summary plot of the table')
    parser.add_argument('--x', help='--plot: the axis along x')
    parser.add_argument('--y', help='--plot: the axis along y (a heat map)')
    parser.add_argument('--value', default='converged_fraction',
                        help='--plot: the column drawn (default converged_fraction)')
    args = parser.parse_args(argv)

    def body() -> int:
        workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
        if workers < 1:
            return fail(f'--workers: must be >= 1, got {workers}', PROG)
        if args.scheduler is not None and args.workers is not None:
            return fail("--workers: the workers of --scheduler are the cluster's; give one "
                        'of the two', PROG)
        t_start = time.monotonic()
        sweep = load_sweep(args.sweep)
        if args.plot and args.x not in sweep.axes:
            return fail(f'--x: {args.x!r} is not an axis of {args.sweep} '
                        f'({", ".join(sweep.axes) or "none"})', PROG)
        if args.plot and args.y is not None and args.y not in sweep.axes:
            return fail(f'--y: {args.y!r} is not an axis of {args.sweep}', PROG)
        t0 = time.monotonic()
        print(f'{PROG}: {len(sweep.cells)} cells checked ({t0 - t_start:.1f} s)', file=sys.stderr)
        try:
            done, total, failures = run_sweep(sweep, args.out, workers, args.scheduler)
        except KeyboardInterrupt:
            print(f'{PROG}: interrupted: rerun the same command to resume from {args.out}',
                  file=sys.stderr)
            return 1
        print(f'{PROG}: {done} of {total} cells in {args.out} ({time.monotonic() - t0:.1f} s '
              'running)')
        for line in failures[:5]:
            print(f'{PROG}: task failed: {line}', file=sys.stderr)
        if args.plot and done:
            from .plots import plot_sweep          # deferred for start-up: matplotlib
            cols = columns(sweep.axes, sweep.kind, sweep.fixed_step)
            plot_sweep(Table(args.out, cols, sweep.axes).rows, args.x, args.y, args.value,
                       args.plot)
            print(f'{PROG}: plot written to {args.plot}')
        return 0 if done == total and not failures else 1

    return run_main(body, PROG)


if __name__ == '__main__':
    sys.exit(main())
