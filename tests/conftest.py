"""Shared fixtures: a private DDS domain per test session, one rclpy Context per test."""

from __future__ import annotations

import os
import signal

import pytest
from k4_formation_msgs_py.isolation import LOCALHOST_ENV, claim_domain_id
from k4_testing import close_context

# Started as a background job of a non-interactive shell, this process inherits SIGINT
# ignored, and so would every child it starts: the tests that stop a node with SIGINT would
# then fail.  A handler (not SIG_IGN) is reset to the default in each exec'd child.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope='session', autouse=True)
def domain_id():
    """
    A ROS domain id no other k4 run on this host holds, with localhost-only discovery.

    Every test gets it (autouse): a test that starts node processes without asking for it
    would otherwise put them on the default domain 0, or on the domain of whichever earlier
    test asked, depending on which tests run.
    """
    lease = claim_domain_id()
    old = {k: os.environ.get(k) for k in ('ROS_DOMAIN_ID', *LOCALHOST_ENV)}
    os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
    os.environ.update(LOCALHOST_ENV)
    try:
        yield lease.domain_id
    finally:
        from k4_formation_msgs_py.isolation import clean_shm
        clean_shm(lease.domain_id)       # what SIGKILLed test processes left on this domain
        lease.release()
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture
def ros_context(domain_id):
    """A fresh rclpy Context initialised on the session's private domain."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        yield ctx
    finally:
        close_context(ctx)
