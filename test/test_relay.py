"""tools/relay.py (issue 13.1): the controller's interface without the law, driving a plant."""

import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy

from adaptive_tracker.core import params
from adaptive_tracker.nodes.controller import ControllerNode
from adaptive_tracker.nodes.kinematic_plant import PlantNode
from adaptive_tracker.nodes.support import make_executor
from adaptive_tracker.tools.relay import RELAY_PARAMS, RelayNode
from rosutil import spin_until


def endpoints(node, topic, publishers):
    get = node.get_publishers_info_by_topic if publishers else \
        node.get_subscriptions_info_by_topic
    return {(e.qos_profile.reliability, e.qos_profile.depth, e.qos_profile.history)
            for e in get(topic) if e.node_name == 'adaptive_tracker'}


def test_relay_has_the_controllers_interface_and_drives_the_plant(ctx):
    assert set(RELAY_PARAMS) <= {s.name for s in params.CONTROLLER_PARAMS}
    executor = make_executor(ctx)
    probe = rclpy.create_node('probe', context=ctx)
    relay = RelayNode(context=ctx, parameter_overrides=[
        Parameter('command_claim_wait', value=0.0), Parameter('rate_hz', value=200.0)])
    plant = PlantNode(context=ctx)
    nodes = [probe, relay, plant]
    for n in nodes:
        executor.add_node(n)
    try:
        assert spin_until(executor, lambda: relay.ticks > 20 and plant._n_commands > 20, 60.0)
        # the plant counts only commands its one-commander gate accepted (sender tag)
        relay_eps = {t: (endpoints(probe, t, False), endpoints(probe, t, True))
                     for t in ('/joint_states', '/ee_pose', '/joint_velocity_commands')}
    finally:
        for n in reversed(nodes):
            n.destroy_node()
    # the controller, alone in the graph, has the same endpoints
    ctrl = ControllerNode(context=ctx, parameter_overrides=[
        Parameter('command_claim_wait', value=0.0)])
    executor.add_node(ctrl)
    probe = rclpy.create_node('probe2', context=ctx)
    executor.add_node(probe)
    try:
        topics = list(relay_eps)
        assert spin_until(executor, lambda: all(
            endpoints(probe, t, False) or endpoints(probe, t, True) for t in topics), 30.0)
        for t in topics:
            assert (endpoints(probe, t, False), endpoints(probe, t, True)) == relay_eps[t], t
        sub, _ = relay_eps['/ee_pose']
        assert {r for r, _, _ in sub} == {ReliabilityPolicy.BEST_EFFORT}
    finally:
        ctrl.destroy_node()
        probe.destroy_node()
        executor.shutdown()


def test_relay_takes_an_integer_rate_and_refuses_one_out_of_range(ctx):
    # `-p rate_hz:=1000` arrives as an integer: a double, as the controller takes it
    relay = RelayNode(context=ctx, parameter_overrides=[Parameter('rate_hz', value=1000)])
    try:
        p = relay.get_parameter('rate_hz')
        assert p.type_ is Parameter.Type.DOUBLE and p.value == 1000.0
    finally:
        relay.destroy_node()
    with pytest.raises(ValueError, match='rate_hz'):
        RelayNode(context=ctx, parameter_overrides=[Parameter('rate_hz', value=0)])
