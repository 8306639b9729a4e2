"""Issue 26 through the nodes: a streamed reference that leads into a joint limit, and a
path that needs a margin, refused live."""

import math

from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from test_nodes import controller, DEADLINE, h, plant, set_params  # noqa: F401

from adaptive_tracker.core.robots import load_robot
from adaptive_tracker.nodes.controller import NodeState
from adaptive_tracker.nodes.conversions import set_stamp

PANDA = load_robot('panda')


def _target(node, x):
    msg = PoseStamped()
    msg.header.frame_id = 'base_link'
    set_stamp(msg.header.stamp, node.get_clock().now().nanoseconds)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x
    msg.pose.orientation.w = 1.0
    return msg


def test_pose_reference_into_a_limit_stops_short_warns_and_resumes(h):  # noqa: F811
    """The target moves 0.5 m in and down towards the base: panda_joint4 (or another) is held
    at its margin with joint_limit at WARN, the plant (fault on a limit) never faults, and
    the arm tracks again once the target is back."""
    ctrl = controller(h, robot='panda', reference='pose', max_joint_velocity=2.175,
                      path_center=[0.0, 0.0, 0.0], path_start='current')
    arm = plant(h, robot='panda', joint_limit_behaviour='fault')
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING and ctrl.last_step is not None)
    x0 = ctrl._pose.x       # the arm: no target before the first (issue 27)
    pub = h.probe.create_publisher(PoseStamped, 'reference_pose', 10)
    assert h.until(lambda: pub.get_subscription_count() > 0)
    clock = h.probe.get_clock()
    start = clock.now().nanoseconds * 1e-9
    where = {'out': 0.0}

    def publish():
        t = clock.now().nanoseconds * 1e-9 - start
        out = min(t, 5.0) if t < 7.0 else max(0.0, 12.0 - t)
        where['out'] = out
        pub.publish(_target(h.probe, (x0[0] - 0.1 * out, x0[1], x0[2] - 0.06 * out)))
    h.probe.create_timer(0.025, publish)

    def warned():
        return any(s.level == s.WARN and 'joint_limit:' in s.message for s in h.diag)
    assert h.until(warned, DEADLINE), [s.message for s in h.diag[-3:]]
    status = next(s for s in h.diag if 'joint_limit:' in s.message)
    assert 'panda_joint' in status.message
    values = {kv.key: kv.value for kv in status.values}
    assert values['joint_limit_held'].startswith('panda_joint')
    # back at the start: tracking again, within 1 mm of the target
    assert h.until(lambda: where['out'] == 0.0 and math.dist(ctrl._pose.x, x0) < 1e-3,
                   DEADLINE), (ctrl._pose.x, x0)
    assert not arm.limit_fault
    assert ctrl.state() is NodeState.RUNNING


def test_live_path_change_that_needs_a_margin_is_refused(h):  # noqa: F811
    """The Panda from issue 26's first row: a horizontal circle that would take joint 6
    into its margin is refused with the joint, the path time and the distance."""
    q0 = [0.0, 0.3, 0.0, -0.25, 0.0, 0.6, 0.785]
    ctrl = controller(h, robot='panda', q_ini=q0, path='figure_eight', path_size=0.05,
                      path_omega=1.0, path_center=[0.0, 0.0, 0.0], path_start='current',
                      path_plane_rpy=[math.pi / 2, 0.0, 0.0], max_joint_velocity=2.175)
    plant(h, robot='panda', q0=q0)
    client = AsyncParameterClient(h.probe, 'adaptive_tracker')
    assert client.wait_for_services(timeout_sec=DEADLINE)
    before = ctrl.law.path
    bad, = set_params(h, client, [Parameter('path', value='circle'),
                                  Parameter('path_size', value=0.12),
                                  Parameter('path_omega', value=2.0),
                                  Parameter('path_plane_rpy', value=[0.0, 0.0, 0.0])],
                      atomically=True)
    assert not bad.successful
    assert 'limit margin' in bad.reason and 'panda_joint' in bad.reason, bad.reason
    assert 'path time' in bad.reason and 'rad from its' in bad.reason, bad.reason
    assert ctrl.law.path is before
