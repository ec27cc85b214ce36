"""rclpy ping-pong between two processes: the round-trip time one lockstep step cannot beat.

``python3 bench/pingpong.py [--count N]`` starts an echo process and measures N round trips of
a small stamped message (the same QoS and executor the formation uses).  Prints the median
round trip in ms.  Used by bench_lockstep.py; runnable on its own.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.serialization import serialize_message
from geometry_msgs.msg import TwistStamped
from k4_formation_agent.runtime import make_executor
from k4_formation_msgs_py.qos import control_qos

PING, PONG = '/k4_bench/ping', '/k4_bench/pong'


def echo(raw: bool = False) -> None:
    """Echo every ping back as a pong (``raw``: as serialized bytes) until terminated."""
    rclpy.init()
    node = rclpy.create_node('k4_bench_echo')
    pub = node.create_publisher(TwistStamped, PONG, control_qos())
    node.create_subscription(TwistStamped, PING, pub.publish, control_qos(), raw=raw)
    ex = make_executor()
    ex.add_node(node)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        rclpy.try_shutdown()


def measure(count: int = 2000, warmup: int = 200, raw: bool = False) -> list[float]:
    """Round-trip times [s] of ``count`` pings to a freshly started echo process.

    ``raw``: both sides publish and take serialized bytes, as the formation's control loop
    does; otherwise rosidl Python messages (plain rclpy usage).
    """
    proc = subprocess.Popen([sys.executable, __file__, '--echo'] + (['--raw'] if raw else []))
    rclpy.init()
    node = rclpy.create_node('k4_bench_ping')
    pub = node.create_publisher(TwistStamped, PING, control_qos())
    got = []
    sub = node.create_subscription(TwistStamped, PONG, lambda m: got.append(time.perf_counter()),
                                   control_qos(), raw=raw)
    ex = make_executor()
    ex.add_node(node)
    try:
        deadline = time.monotonic() + 30
        while (pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1):
            if time.monotonic() > deadline:
                raise RuntimeError('echo process not discovered in 30 s')
            ex.spin_once(timeout_sec=0.05)
        rtts = []
        msg = serialize_message(TwistStamped()) if raw else TwistStamped()
        for i in range(count + warmup):
            n = len(got)
            t0 = time.perf_counter()
            pub.publish(msg)
            limit = t0 + 1.0
            while len(got) == n and time.perf_counter() < limit:
                ex.spin_once(timeout_sec=0.01)
            if len(got) == n:
                continue          # lost (should not happen with reliable QoS)
            if i >= warmup:
                rtts.append(got[-1] - t0)
        return rtts
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        proc.terminate()
        proc.wait(timeout=10)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--count', type=int, default=2000)
    parser.add_argument('--raw', action='store_true', help='serialized messages on both sides')
    parser.add_argument('--echo', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        echo(args.raw)
        return 0
    rtts = measure(args.count, raw=args.raw)
    print(f'ping-pong round trip: median {statistics.median(rtts) * 1e3:.3f} ms, '
          f'p90 {sorted(rtts)[int(0.9 * len(rtts))] * 1e3:.3f} ms over {len(rtts)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
