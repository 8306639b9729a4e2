"""Test session set-up: DDS isolation before anything imports rclpy, and shared fixtures."""

import os

from hypothesis import settings
import pytest

# Each test session gets its own DDS domain (0-101 is the safe range on Linux) so concurrent
# sessions on one machine never see each other's nodes. ADAPTIVE_TRACKER_TEST_DOMAIN forces one.
os.environ['ROS_DOMAIN_ID'] = os.environ.get(
    'ADAPTIVE_TRACKER_TEST_DOMAIN', str(1 + os.getpid() % 100))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

# In CI the property tests draw the same examples every run, so a red run is reproducible
# and never a lottery; locally they explore new ones each time.
settings.register_profile('ci', derandomize=True, print_blob=True)
if os.environ.get('CI'):
    settings.load_profile('ci')


#: Fixtures that put a test on DDS or a live loop; those tests (and the ones marked ``live``
#: themselves: test_two_hosts.py's loop, started by a tool) run in a second, serial pass of
#: scripts/test, alone on the machine, after the offline ones ran on both cores: a live loop
#: shares no core with another test.
LIVE_FIXTURES = frozenset({'ctx', 'installed', 'loop', 'private_loop', 'recorder',
                           'recorder_exe'})


def pytest_collection_modifyitems(config, items):
    """Mark every live test ``live`` (``-m live`` / ``-m 'not live'``)."""
    for item in items:
        if LIVE_FIXTURES.intersection(item.fixturenames):
            item.add_marker(pytest.mark.live)


@pytest.fixture
def ctx():
    """Yield a fresh, initialised rclpy.Context; shut it down afterwards."""
    import rclpy  # lazily: the core tests must not need ROS

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture
def h(ctx):
    """Yield test_nodes.Harness: the node tests' in-process executor with a probe node."""
    from test_nodes import Harness  # lazily: rclpy and the nodes (ctx imports them too)

    harness = Harness(ctx)
    try:
        yield harness
    finally:
        harness.close()
