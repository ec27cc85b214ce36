"""
``sweep_scheduler [--port P]`` and ``sweep_worker tcp://HOST:PORT``: a Dask cluster for sweeps.

Thin wrappers of Dask's own scheduler and worker (``distributed.Scheduler``, and a
``distributed.Nanny`` that restarts its worker if it dies), started in the project's
environment so that the workers import the same code as the sweep::

    ./ros2run.sh k4_formation_sim sweep_scheduler --port 8786          # on one host
    ./ros2run.sh k4_formation_sim sweep_worker tcp://HOST:8786         # once per core, each host
    ./ros2run.sh k4_formation_sim sweep SWEEP.yaml --out T.csv --scheduler tcp://HOST:8786

Each worker runs one task at a time (``--nthreads 1``: the tasks are single-threaded numpy
and numba; start one worker per core).  Both print their address and run until SIGINT or
SIGTERM; the scheduler listens on every interface unless ``--host`` says otherwise
(Dask's own protocol, unauthenticated: keep it on a trusted network).  A worker whose
scheduler is unreachable gives up after ``--timeout`` seconds with one line, exit 2.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys

from k4_formation_agent.cli import fail

__all__ = ['scheduler_main', 'worker_main']


def _quiet() -> None:
    """Keep Dask's own logging to warnings: the wrappers print their one line."""
    import logging                      # deferred for start-up, with Dask
    logging.getLogger('distributed').setLevel(logging.WARNING)


async def _until_signalled(server) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    done = asyncio.ensure_future(server.finished())
    await asyncio.wait([done, asyncio.ensure_future(stop.wait())],
                       return_when=asyncio.FIRST_COMPLETED)
    await server.close()


def scheduler_main(argv: list[str] | None = None) -> int:
    """Entry point of ``sweep_scheduler``."""
    parser = argparse.ArgumentParser(prog='sweep_scheduler',
                                     description='a Dask scheduler for sweeps')
    parser.add_argument('--port', type=int, default=8786, help='TCP port (default 8786)')
    parser.add_argument('--host', default='', help='interface to listen on (default: all)')
    args = parser.parse_args(argv)
    if not 0 < args.port < 65536:
        return fail(f'--port: must be in 1..65535, got {args.port}', 'sweep_scheduler')

    async def run() -> int:
        from distributed import Scheduler       # deferred for start-up: Dask is large
        _quiet()
        try:
            server = await Scheduler(host=args.host or None, port=args.port,
                                     dashboard_address=None)
        except OSError as err:
            return fail(f'--port {args.port}: {err.strerror or err}', 'sweep_scheduler')
        print(f'sweep_scheduler: listening at {server.address}', flush=True)
        await _until_signalled(server)
        return 0

    return asyncio.run(run())


def worker_main(argv: list[str] | None = None) -> int:
    """Entry point of ``sweep_worker``."""
    parser = argparse.ArgumentParser(prog='sweep_worker', description='a Dask worker for sweeps')
    parser.add_argument('scheduler', help='the scheduler, tcp://HOST:PORT')
    parser.add_argument('--nthreads', type=int, default=1, help='tasks at once (default 1)')
    parser.add_argument('--timeout', type=float, default=30.0,
                        help='give up if the scheduler does not answer within this [s]')
    args = parser.parse_args(argv)
    if args.nthreads < 1:
        return fail(f'--nthreads: must be >= 1, got {args.nthreads}', 'sweep_worker')

    async def run() -> int:
        from distributed import Nanny           # deferred for start-up: Dask is large
        _quiet()
        try:
            server = await asyncio.wait_for(Nanny(args.scheduler, nthreads=args.nthreads,
                                                  dashboard_address=None), args.timeout)
        except (OSError, asyncio.TimeoutError, ValueError) as err:
            return fail(f'{args.scheduler}: no Dask scheduler answered within '
                        f'{args.timeout:g} s ({type(err).__name__})', 'sweep_worker')
        print(f'sweep_worker: {server.worker_address} working for {args.scheduler}', flush=True)
        await _until_signalled(server)
        return 0

    return asyncio.run(run())


if __name__ == '__main__':
    sys.exit(worker_main())
