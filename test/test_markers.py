"""RViz markers on the controller's ``~/markers``, received over real topics in-process."""

import math

from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from adaptive_tracker.core import orientation as o
from adaptive_tracker.core import params
from adaptive_tracker.core.robots import load_robot
from adaptive_tracker.nodes import markers
from adaptive_tracker.nodes.controller import ControllerNode
from adaptive_tracker.nodes.kinematic_plant import PlantNode
from adaptive_tracker.nodes.support import make_executor
from adaptive_tracker.sim import scenario
from rosutil import spin_until

DEADLINE = 60.0
DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def loop(ctx):
    """An executor, a probe node that keeps every MarkerArray, and the nodes added to it."""
    executor = make_executor(ctx)
    probe = rclpy.create_node('marker_probe', context=ctx)
    executor.add_node(probe)
    got = []
    probe.create_subscription(MarkerArray, '/adaptive_tracker/markers', got.append, 10)
    nodes = [probe]

    def add(node):
        nodes.append(node)
        executor.add_node(node)
        return node

    try:
        yield executor, probe, got, add
    finally:
        for node in reversed(nodes):
            node.destroy_node()
        executor.shutdown()


def by_ns(msg, ns, kind=None):
    found = [m for m in msg.markers if m.ns == ns and (kind is None or m.type == kind)]
    assert len(found) == 1, (ns, [(m.ns, m.type) for m in msg.markers])
    return found[0]


def circle(s, center=(0.4, 0.3), radius=0.2, omega=2.0):
    return (center[0] + radius * math.cos(omega * s), center[1] + radius * math.sin(omega * s))


def cardioid(s, center=(0.6, 0.2), r=0.1, omega=2.0):
    w = omega * s
    return (center[0] + r * (2 * math.sin(w) - math.sin(2 * w)),
            center[1] + r * (2 * math.cos(w) - math.cos(2 * w)))


@pytest.mark.parametrize('overrides, curve', [
    ({}, circle),
    ({'path': 'cardioid', 'path_center': [0.6, 0.2], 'path_size': 0.1}, cardioid),
    # k_return 0: the time-to-go return of this fast circle by the base asks 17 rad/s near T
    # (refused at start, derivation section 15); the strip is what is tested here
    ({'path_center': [0.1, -0.2], 'path_size': 0.05, 'path_omega': 4.0, 'k_return': 0.0},
     lambda s: circle(s, (0.1, -0.2), 0.05, 4.0)),
])
def test_path_strip_is_one_period_of_the_configured_path(loop, overrides, curve):
    executor, _, got, add = loop
    add(ControllerNode(context=executor.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in {'frame_id': 'world', **overrides}.items()]))
    assert spin_until(executor, lambda: got, DEADLINE), 'no MarkerArray on ~/markers'
    strip = by_ns(got[-1], 'desired_path')
    assert strip.type == Marker.LINE_STRIP and strip.header.frame_id == 'world'
    omega = overrides.get('path_omega', 2.0)
    n = len(strip.points) - 1
    assert n >= 100
    worst = max(math.dist((p.x, p.y), curve(k * 2 * math.pi / omega / n))
                for k, p in enumerate(strip.points))
    assert worst < 1e-9, worst
    assert all(p.z == 0.0 for p in strip.points)
    # no measurement yet: no arm, no tip, an empty trace
    assert {m.ns for m in got[-1].markers} == {'desired_path', 'measured_trace'}
    assert not by_ns(got[-1], 'measured_trace').points


def test_trace_and_arm_come_from_the_measurements_and_a_hat(loop):
    executor, probe, got, add = loop
    poses, a_hats = set(), []
    probe.create_subscription(
        Float64MultiArray, 'link_length_estimate', lambda m: a_hats.append(tuple(m.data)), DEEP)
    probe.create_subscription(
        PoseStamped, 'ee_pose', lambda m: poses.add((m.pose.position.x, m.pose.position.y)),
        DEEP)
    add(PlantNode(context=executor.context))
    # the only commander: no 4 s watch for another (command_claim_wait) before the loop runs
    add(ControllerNode(context=executor.context, parameter_overrides=[
        Parameter('command_claim_wait', value=0.0)]))

    def traced():
        return got and len(by_ns(got[-1], 'measured_trace').points) >= 50 and any(
            m.ns == 'estimated_arm' for m in got[-1].markers)

    assert spin_until(executor, traced, DEADLINE), 'the loop did not run long enough'
    msg = got[-1]
    arm = by_ns(msg, 'estimated_arm', Marker.LINE_STRIP).points
    lengths = [math.dist((a.x, a.y), (b.x, b.y)) for a, b in zip(arm, arm[1:])]

    def drawn_with_a_published_a_hat():     # that tick's a_hat may arrive after the markers
        return any(max(abs(u - v) for u, v in zip(lengths, a)) < 1e-9 for a in a_hats)

    assert spin_until(executor, drawn_with_a_published_a_hat, DEADLINE)
    assert len(arm) == len(params.DEFAULT_JOINTS) + 1 and (arm[0].x, arm[0].y) == (0.0, 0.0)
    assert not {m.ns for m in msg.markers} & set(markers.ORIENTATION_NAMESPACES)  # task position
    joints = by_ns(msg, 'estimated_arm', Marker.SPHERE_LIST).points
    assert [(p.x, p.y) for p in arm] == [(p.x, p.y) for p in joints]
    # trace and tip are measured positions: the probe saw each, or (the plant's reliable
    # keep-last-1 may skip a sample for one reader on a loaded machine) one 1 ms away
    seen = list(poses)

    def off(p):
        return min(math.dist((p.x, p.y), q) for q in seen)

    trace = by_ns(msg, 'measured_trace').points
    assert len(trace) <= 151
    assert max(off(p) for p in trace) < 2e-3
    tip = by_ns(msg, 'measured_tip').pose.position
    assert off(tip) < 2e-3
    # (how far the arm's end is from the tip is the estimate's error, not the markers': it
    # was 15 cm once early in a run on the loaded machine, so it is not asserted)


def test_triad_draws_the_frame_axes_from_the_origin():
    """x red, y green, z blue, AXIS_LENGTH long along R's columns."""
    R = o.exp((0.3, -0.2, 1.1))
    m = markers.triad('desired_orientation', (0.1, 0.2, 0.3), R)
    assert m.type == Marker.LINE_LIST and len(m.points) == 6 == len(m.colors)
    for k in range(3):
        a, b = m.points[2 * k], m.points[2 * k + 1]
        assert (a.x, a.y, a.z) == (0.1, 0.2, 0.3)
        axis = np.array((b.x - a.x, b.y - a.y, b.z - a.z)) / markers.AXIS_LENGTH
        assert np.allclose(axis, R[:, k], atol=1e-12)
        c = m.colors[2 * k]
        assert max(range(3), key=lambda i: (c.r, c.g, c.b)[i]) == k
    assert m.colors[0].a == markers.TRIAD_ALPHA['desired_orientation'] < 1.0


def test_task_pose_draws_the_tool_and_the_desired_orientation(loop, tmp_path):
    """Panda circle, task pose, hold: the tool's triad at the tip is R(q), R_d's at x_d."""
    executor, probe, got, add = loop
    extra = tmp_path / 'pose.yaml'
    extra.write_text('adaptive_tracker:\n  ros__parameters:\n    task: pose\n'
                     '    command_claim_wait: 0.0\n')
    base = str(scenario.config_file('panda', 'circle'))
    add(PlantNode(context=executor.context, cli_args=['--ros-args', '--params-file', base]))
    ctrl = add(ControllerNode(context=executor.context, cli_args=[
        '--ros-args', '--params-file', base, '--params-file', str(extra)]))
    robot = load_robot('panda')
    R0 = o.rotation(robot.arm, robot.q_ini)

    def drawn():
        return got and {'tool_orientation', 'desired_orientation'} <= {
            m.ns for m in got[-1].markers} and ctrl.law.status.value == 'tracking'

    assert spin_until(executor, drawn, DEADLINE), 'no orientation triads on ~/markers'
    msg = got[-1]

    def frame(m):
        p = m.points
        return (np.array((p[0].x, p[0].y, p[0].z)),
                np.column_stack([(np.array((p[2 * k + 1].x, p[2 * k + 1].y, p[2 * k + 1].z))
                                  - np.array((p[2 * k].x, p[2 * k].y, p[2 * k].z)))
                                 / markers.AXIS_LENGTH for k in range(3)]))
    tip, R_tool = frame(by_ns(msg, 'tool_orientation'))
    xd, R_d = frame(by_ns(msg, 'desired_orientation'))
    pos = by_ns(msg, 'measured_tip').pose.position
    assert np.allclose(tip, (pos.x, pos.y, pos.z), atol=1e-12)      # at the measured tip
    assert np.allclose(R_tool.T @ R_tool, np.eye(3), atol=1e-9)     # a rotation
    assert o.angle_between(R_d, R0) < 1e-9                          # hold: the start's
    assert o.angle_between(R_tool, R0) < 1e-3                       # the tool holds it
    assert math.dist(xd, tip) < 5e-3                                # x_d near the tip
