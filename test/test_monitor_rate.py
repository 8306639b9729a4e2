"""monitor_rate_hz (issue 13.2): the monitor topics at their own rate, live; 0 = every tick.

In-process plant and controller (as test_nodes.py): the command goes out every tick, the
three monitor topics on the same subset of ticks, and each desired_pose carries the stamp of
an ee_pose the plant published. Counts of messages are compared, never wall-clock time.
"""

import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

from adaptive_tracker.core import params
from adaptive_tracker.nodes.controller import ControllerNode
from adaptive_tracker.nodes.kinematic_plant import PlantNode
from adaptive_tracker.nodes.support import make_executor
from adaptive_tracker.tools.observer import Recorder
from rosutil import spin_until

DEADLINE = 60.0
DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def test_monitor_rate_is_in_the_table_live_and_defaults_below_the_control_rate():
    s = params.spec(params.CONTROLLER_PARAMS, 'monitor_rate_hz')
    assert not s.read_only and s.lo == 0.0
    assert 0.0 < s.default < params.spec(params.CONTROLLER_PARAMS, 'rate_hz').default
    assert s.check(-1.0) and s.check(0.0) is None


@pytest.fixture
def loop(ctx):
    executor = make_executor(ctx)
    probe = rclpy.create_node('probe', context=ctx)
    executor.add_node(probe)
    rec = Recorder(probe, executor)
    errors = []
    probe.create_subscription(Float64MultiArray, 'tracking_error',
                              lambda m: errors.append(tuple(m.data)), DEEP)
    nodes = [PlantNode(context=ctx), ControllerNode(context=ctx, parameter_overrides=[
        Parameter('command_claim_wait', value=0.0), Parameter('monitor_rate_hz', value=50.0)])]
    for n in nodes:
        executor.add_node(n)
    try:
        yield executor, probe, rec, errors, nodes[1]
    finally:
        for n in reversed(nodes + [probe]):
            n.destroy_node()
        executor.shutdown()


def window(executor, rec, errors, commands: int):
    """Spin until ``commands`` more commands came; return (commands, desired, a_hat, e) counts."""
    r = rec.record
    c0, d0, a0, e0 = r.n_commands, len(r.desired), len(r.a_hats), len(errors)
    assert spin_until(executor, lambda: r.n_commands >= c0 + commands, DEADLINE)
    spin_until(executor, lambda: False, 0.1)      # the monitor messages of the last tick
    return (r.n_commands - c0, len(r.desired) - d0, len(r.a_hats) - a0, len(errors) - e0)


def test_monitor_topics_at_their_rate_then_every_tick_when_set_live(loop):
    executor, probe, rec, errors, ctrl = loop
    r = rec.record
    assert spin_until(executor, lambda: len(r.desired) >= 3, DEADLINE), 'loop did not run'
    n_cmd, n_xd, n_a, n_e = window(executor, rec, errors, 500)
    # 500 Hz control, 50 Hz monitor: about one monitor tick in ten (late ticks shift it)
    assert 4 * n_xd <= n_cmd <= 20 * n_xd, (n_cmd, n_xd)
    assert abs(n_a - n_xd) <= 2 and abs(n_e - n_xd) <= 2       # the same ticks
    # every desired_pose is stamped like an ee_pose the plant published
    assert spin_until(executor, lambda: all(t in r.pose for t, _ in r.desired[-20:]), DEADLINE)

    client = AsyncParameterClient(probe, 'adaptive_tracker')
    assert client.wait_for_services(timeout_sec=DEADLINE)
    future = client.set_parameters([Parameter('monitor_rate_hz', value=-5.0)])
    assert spin_until(executor, future.done, DEADLINE)
    assert not future.result().results[0].successful
    future = client.set_parameters([Parameter('monitor_rate_hz', value=0)])   # an integer
    assert spin_until(executor, future.done, DEADLINE)
    assert future.result().results[0].successful
    window(executor, rec, errors, 20)          # past the change
    n_cmd, n_xd, n_a, n_e = window(executor, rec, errors, 300)
    assert abs(n_cmd - n_xd) <= 3 and abs(n_a - n_xd) <= 3 and abs(n_e - n_xd) <= 3, \
        (n_cmd, n_xd, n_a, n_e)
    assert spin_until(executor, lambda: all(t in r.pose for t, _ in r.desired[-50:]), DEADLINE)


def test_clock_ns_reads_the_node_clock(ctx):
    from adaptive_tracker.nodes.support import clock_ns

    node = rclpy.create_node('clock_probe', context=ctx)
    try:
        clock = node.get_clock()
        read = clock_ns(clock)
        a = clock.now().nanoseconds
        b = read()
        c = clock.now().nanoseconds
        assert isinstance(b, int) and a <= b <= c

        class Plain:              # a clock without rclpy's handle: falls back to now()
            def now(self):
                return clock.now()
        assert clock_ns(Plain())() >= c
    finally:
        node.destroy_node()
