"""QoS profiles, chosen on purpose (the only place they are built)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions

__all__ = ['READER_DEPTH', 'clock_qos', 'control_qos', 'latched_qos', 'monitoring_qos',
           'overridable', 'pose_qos', 'reader',
           'virtual_z_qos']


def overridable() -> QoSOverridingOptions:
    """
    Let a deployment override history, depth, reliability and durability by parameter.

    The control topics (measurements, cmd_vel, virtual_z) are created with these options, so
    e.g. ``qos_overrides./agent_1/measurements.subscription.reliability: best_effort`` in a
    params file changes that endpoint without code (read-only once the node runs).
    """
    return QoSOverridingOptions.with_default_policies()


def clock_qos() -> QoSProfile:
    """``/clock``: best effort, depth 1, as rclpy's and rclcpp's time sources subscribe."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def control_qos() -> QoSProfile:
    """
    Measurements and commands: reliable, so lockstep never waits on a lost sample.

    Depth 10: in lockstep at most one step is in flight; in real time a slow reader keeps the
    newest samples.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def virtual_z_qos() -> QoSProfile:
    """
    p_4z: reliable and transient-local, so an agent that starts late gets the current z.

    Depth 10 (not 1): agent 4 publishes z(k+1) while others may still be reading z(k).
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def latched_qos() -> QoSProfile:
    """Latch the final summary: reliable, transient-local, depth 1 (late joiners get it)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def monitoring_qos() -> QoSProfile:
    """Ground truth and markers: best effort, high rate, never back-pressures the loop."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


#: History depth of every control-loop *reader*.  A flood of junk on an input topic (any node
#: on the domain can publish there) must not push a genuine sample out of the reader's
#: history before the executor takes it: with depth 10 a flood of 1,500 messages/s on
#: ``virtual_z`` lost a genuine z (the run stayed at step 0 for 20 s, measured); 1000 samples
#: cover a quarter of a second of a 4,000 messages/s flood.  Writers keep depth 10.
READER_DEPTH = 1000


def reader(profile: QoSProfile) -> QoSProfile:
    """Return the reader side of ``profile``: its policies with :data:`READER_DEPTH`."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=READER_DEPTH,
                      reliability=profile.reliability, durability=profile.durability)


def pose_qos() -> QoSProfile:
    """
    Robot poses: best-effort reader, depth 10, so any pose source matches.

    Motion-capture drivers publish reliable or best effort; a best-effort reader matches both
    (a reliable reader would silently never match a best-effort publisher).  The simulator
    publishes its poses reliable.  Overridable like the control topics.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)
