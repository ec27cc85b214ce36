"""
Process plumbing shared by the node executables (rclpy).

* ``rclpy.experimental.EventsExecutor`` driven by ``spin_once`` loops: on two cores it keeps
  five processes at hundreds of Hz, where the other executors saturate the CPU or starve
  timers.  The loop wakes at least every ``POLL`` seconds, so a stop request is always seen.
* SIGINT and SIGTERM set a flag instead of raising inside a callback; the loop then lets the
  node finish (the simulator writes its summary) and shuts down cleanly.
* Once built, the node's objects are kept out of the garbage collector's reach
  (:func:`settle_heap`), and a real-time loop can run at ``SCHED_FIFO``
  (:class:`RealtimePriority`): neither a collection nor the other processes hold a tick up.
* A :class:`~core.errors.ConfigError` raised while building a node is printed as one line and
  the process exits with status 2, without a traceback.
* With ``K4_EXIT_WITH_PARENT=<pid>`` in the environment (``run_formation.sh`` sets its own
  pid) the node asks Linux for SIGTERM when its parent dies (``prctl(PR_SET_PDEATHSIG)``), so
  a script killed even by SIGKILL leaves no orphans holding the domain: they stop as on
  SIGTERM.  A node whose parent is no longer that pid when it arms (the script died during
  its start-up) stops at once.
"""

from __future__ import annotations

import ctypes
import gc
import os
import signal
import sys
import threading
import time
from typing import Any, Callable, Protocol

from k4_formation_msgs_py.qos import READER_DEPTH
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
# rclpy's documented access to its C extension (its exception types live there)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

try:
    from rclpy.experimental import EventsExecutor
except ImportError:  # pragma: no cover - older rclpy
    EventsExecutor = None

from .cli import fail
from .core.errors import ConfigError, StabilityError
from .core.rosyaml import check_params_files
from .security import explain, first_line, quiet

RCLError = _rclpy.RCLError
UnknownROSArgsError = _rclpy.UnknownROSArgsError

__all__ = ['FinishingNode', 'RealtimePriority', 'RejectLog', 'StopsWithZero', 'make_executor',
           'run_node', 'settle_heap', 'spin_until']

#: Longest time [s] one spin_once may block.
POLL = 0.05


class FinishingNode(Protocol):
    """A node that can tell when its process should end and with which status."""

    def finished(self) -> bool: ...
    def exit_code(self) -> int: ...
    def request_stop(self, reason: str) -> None: ...


def _threads() -> list[int]:
    """Return the thread ids of this process (Linux: ``/proc/self/task``)."""
    return [int(tid) for tid in os.listdir('/proc/self/task')]


class RealtimePriority:
    """
    Every thread of this process at ``SCHED_FIFO`` ``priority`` until :meth:`leave`.

    Why: on a shared machine a woken loop thread can wait behind the other processes' time
    slices.  Measured at 400 Hz on two cores (the simulator and four agents, 60-80 % busy):
    at normal priority the simulator's tick ran a period late, and so fell behind its
    schedule, in most runs; at ``SCHED_FIFO`` 10, with :func:`settle_heap`, its p99 lateness
    stayed under 5 ms in 12 of 13 runs (docs/results/benchmarks.md).
    Threads started later inherit the policy of the thread that starts them.  Not permitted
    (no root, no ``CAP_SYS_NICE``, ``ulimit -r`` below ``priority``) or not Linux: one line
    to ``log``, and the process stays at normal scheduling.

    :param priority: 1..99, the ``SCHED_FIFO`` priority; 0: leave the scheduling alone.
    :param log: ``log(text)`` for the one line when it is not permitted.
    :ivar applied: the priority in force (0: normal scheduling).
    """

    def __init__(self, priority: int, log: Callable[[str], None]) -> None:
        self.applied = 0
        self._asked = priority
        if priority <= 0:
            return
        try:
            for tid in _threads():
                try:
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
                except ProcessLookupError:
                    pass                             # the thread ended meanwhile
        except (OSError, AttributeError) as err:     # PermissionError; not Linux
            self.leave()
            why = err.strerror if isinstance(err, OSError) else 'not Linux'
            log(f'realtime_priority {priority}: not permitted ({why}): the loop runs at '
                f'normal priority (allow it with ulimit -r {priority}, or set '
                'realtime_priority: 0)')
            return
        self.applied = priority

    def leave(self) -> None:
        """Put every thread back at normal scheduling (those started since included)."""
        self.applied = 0
        if self._asked <= 0:
            return                                   # nothing was ever changed
        for tid in _threads():
            try:
                if os.sched_getscheduler(tid) == os.SCHED_FIFO:
                    os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            except (OSError, AttributeError):
                pass


def settle_heap() -> None:
    """
    Collect garbage, then keep everything alive out of the collector's reach (``gc.freeze``).

    Why: a node process is built from thousands of objects (modules, rclpy, its own set-up)
    that the cyclic collector would traverse again in its first collections of the older
    generations.  Measured in the simulator at 400 Hz: the first generation-1 collection
    took 2.1-2.5 ms in the middle of the loop, a tick late by most of a period, about a
    second into every run.  Frozen, the collections in the loop took at most 0.2 ms.
    """
    gc.collect()
    gc.freeze()


class RejectLog:
    """
    Count ignored messages and log at most one line per ``period`` seconds about them.

    Cheap when it does not log (a counter and a clock read): rclpy's own throttled logging
    costs about 170 us per call here even when it prints nothing, which a flood of junk
    turns into most of a core (measured).
    """

    def __init__(self, logger, what: str = 'message', period: float = 1.0) -> None:
        self.count = 0
        self._logger = logger
        self._what = what
        self._period = period
        self._next = 0.0
        self._quiet = 0          # ignored since the last line

    def __call__(self, reason: object) -> None:
        """Count one ignored message; log its reason if the last line is old enough."""
        self.count += 1
        now = time.monotonic()
        if now < self._next:
            self._quiet += 1
            return
        self._next = now + self._period
        more = f' ({self._quiet} more ignored since the last report)' if self._quiet else ''
        self._quiet = 0
        self._logger.warning(f'ignored {self._what}: {reason}{more}')


class StopsWithZero:
    """
    An agent node's stop: one zero command first, so a base without a command timeout stops.

    A mixin ahead of ``rclpy.node.Node``; the node provides ``_send(command, stamp)``,
    ``_cmd_pub``, ``_last_command_stamp`` and ``_stopped``.
    """

    def _publish_zero(self) -> None:
        self._send(np.zeros(2), self._last_command_stamp)

    def stop_robot(self, timeout: float = 0.5) -> None:
        """
        Publish one zero command (stamped as the last one) and wait for it to be delivered.

        Called once when the agent stops; a base without a command timeout then stops too.
        Waits at most ``timeout`` [s] for reliable subscribers to acknowledge it.
        """
        if self._stopped or not self.context.ok():
            return
        self._stopped = True
        try:
            self._publish_zero()
            self._cmd_pub.wait_for_all_acked(Duration(seconds=timeout))
        except Exception as err:   # noqa: B902 - never fail a shutdown over the last message
            self.get_logger().warning(f'zero command on stop failed: {err}')

    def destroy_node(self) -> None:
        """Stop the robot (one zero command), then destroy the node."""
        self.stop_robot()
        super().destroy_node()


def take_queued(subscription, limit: int = READER_DEPTH) -> list:
    """
    Take the messages already queued on ``subscription``, oldest first, at most ``limit``.

    ``limit`` defaults to the readers' depth (:data:`k4_formation_msgs_py.qos.READER_DEPTH`).

    The executor's events for them then find nothing to take and call nothing (measured with
    the EventsExecutor, which refuses guard conditions, so a callback cannot be deferred to
    the end of the queue instead).
    """
    out = []
    with subscription.handle:
        while len(out) < limit:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
            if taken is None:
                break
            out.append(taken[0])
    return out


def last_valid(messages: list, parse: Callable[[Any], Any],
               reject: Callable[[object], None]) -> tuple[Any, int]:
    """
    Parse every message; return the last one that parses and how many valid ones preceded it.

    ``parse`` raises :class:`ValueError` (``MessageError``) for a bad one, which goes to
    ``reject``; ``(None, n)`` when none parses.
    """
    newest, valid = None, 0
    for message in messages:
        try:
            newest = parse(message)
        except ValueError as err:
            reject(err)
            continue
        valid += 1
    return newest, max(valid - 1, 0)


def make_executor(context: Context | None = None):
    """Make an EventsExecutor bound to ``context`` (falls back to SingleThreadedExecutor)."""
    if EventsExecutor is None:  # pragma: no cover - older rclpy
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def spin_until(executor, done: Callable[[], bool], timeout: float | None = None) -> bool:
    """Spin ``executor`` until ``done()`` or ``timeout`` seconds; return ``done()``."""
    deadline = None if timeout is None else time.monotonic() + timeout
    while not done():
        if deadline is not None and time.monotonic() >= deadline:
            return done()
        executor.spin_once(timeout_sec=POLL)
    return True


#: prctl option: the signal delivered when the parent dies (linux/prctl.h).
_PR_SET_PDEATHSIG = 1


def exit_with_parent(parent: int) -> bool:
    """
    Ask for SIGTERM when the parent process dies (Linux); return whether it is armed.

    ``parent`` is the pid the parent must have; if it is already gone (we were re-parented
    before arming), SIGTERM is raised at once.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):   # not Linux
        return False
    if os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGTERM)
    return True


def run_node(factory: Callable[[], Node], prog: str, args: list[str] | None = None) -> int:
    """Create the node from ``factory`` and spin it until it finishes or is signalled."""
    argv = list(args if args is not None else sys.argv)
    parent = os.environ.get('K4_EXIT_WITH_PARENT', '')
    if parent.isdigit():
        exit_with_parent(int(parent))    # before anything slow: SIGTERM kills until handled
    try:
        check_params_files(argv)
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except ConfigError as err:
        return fail(str(err), prog)
    except (RCLError, UnknownROSArgsError) as err:   # rcl refused the command line
        if 'SECURITY ERROR' in str(err):               # ROS_SECURITY_*: keystore, enclave
            return fail(first_line(err), prog)
        return fail(f'ROS arguments: {str(err).split(", at /")[0]}', prog)
    quiet()                # ROS_SECURITY_ENABLE: nothing but the node's own one line
    stop = threading.Event()
    reason = {'text': ''}

    def on_signal(signum, _frame):
        reason['text'] = signal.Signals(signum).name
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    node = None
    executor = None
    code = 0
    try:
        try:
            node = factory()
        except (ConfigError, StabilityError) as err:
            return fail(str(err), prog)
        except RCLError as err:   # e.g. ROS_SECURITY_ENABLE with a Fast DDS lacking security
            return fail(explain(err), prog)
        settle_heap()                     # the node as built: no longer the collector's
        executor = make_executor()
        executor.add_node(node)
        finishing = hasattr(node, 'finished')
        stop_sent = False
        while rclpy.ok():
            if stop.is_set() and not stop_sent:
                stop_sent = True
                if finishing:
                    node.request_stop(reason['text'])
                else:
                    break
            if finishing and node.finished():
                break
            executor.spin_once(timeout_sec=POLL)
        code = node.exit_code() if finishing else 0
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 1
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
