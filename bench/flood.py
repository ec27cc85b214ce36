"""
Flood every input topic of a formation with junk, from one process (a hostile neighbour).

    python bench/flood.py --rate 2000 --seconds 30 [--namespace NS]    (ROS_DOMAIN_ID as the run)

Publishes, round robin, serialized messages the nodes must refuse: each agent's measurements
in another agent's frame, NaN commands on each agent's cmd_vel, and virtual z in the wrong
frame.  ``--rate 0`` publishes as fast as it can (about 1e5 messages/s here); otherwise in
batches every 10 ms.  Used by ``bench/bench_flood.py`` and ``tests/test_flood.py``.
"""

from __future__ import annotations

import argparse
import sys
import time

from geometry_msgs.msg import PointStamped, PoseArray, TwistStamped
from k4_formation_msgs_py import conversions as conv
from k4_formation_msgs_py import qos, topics
import numpy as np
import rclpy
from rclpy.node import Node


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--rate', type=float, default=2000.0, help='messages/s (0: flat out)')
    parser.add_argument('--seconds', type=float, default=30.0)
    parser.add_argument('--namespace', default='/')
    args = parser.parse_args()
    rclpy.init()
    node = Node('flooder')
    ns = args.namespace
    pubs = []
    for i in range(1, 5):
        pubs.append((node.create_publisher(PoseArray, topics.measurements_topic(i, ns),
                                           qos.control_qos()),
                     conv.measurements_to_cdr(i % 4 + 1, np.zeros((3, 2)), 0)))
        pubs.append((node.create_publisher(TwistStamped, topics.cmd_vel_topic(i, ns),
                                           qos.control_qos()),
                     conv.command_to_cdr(i, np.array([np.nan, 0.0]), 0)))
    pubs.append((node.create_publisher(PointStamped, topics.resolve(ns, topics.VIRTUAL_Z),
                                       qos.virtual_z_qos()),
                 conv.virtual_z_to_cdr(1, 1.0, 0)))
    print('flood: publishing', file=sys.stderr, flush=True)
    t0 = time.monotonic()
    sent = 0
    matched = False
    z_pub = pubs[-1][0]
    batch = max(1, int(args.rate / 100)) if args.rate > 0 else 1000
    try:
        while time.monotonic() - t0 < args.seconds:
            for _ in range(batch):
                pub, data = pubs[sent % len(pubs)]
                pub.publish(data)
                sent += 1
            if not matched and all(p.get_subscription_count() > 0 for p, _ in pubs) \
                    and z_pub.get_subscription_count() >= 4:
                matched = True     # every target reads the flood: 3 agents + simulator on z
                print('flood: matched', file=sys.stderr, flush=True)
            if args.rate > 0:
                wake = t0 + sent / args.rate
                time.sleep(max(0.0, wake - time.monotonic()))
    except KeyboardInterrupt:
        pass
    wall = time.monotonic() - t0
    print(f'flood: {sent} messages in {wall:.1f} s = {sent / wall:.0f}/s', file=sys.stderr)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
