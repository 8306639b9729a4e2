"""Issue 26 through the nodes: a streamed reference that leads into a joint limit, and a
path that needs a margin, refused live."""

import math

from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from test_nodes import controller, DEADLINE, plant, set_params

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


def test_pose_reference_into_a_limit_stops_short_warns_and_resumes(h):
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


def test_live_path_change_that_needs_a_margin_is_refused(h):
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


def test_panda_from_issue_row_one_on_a_fault_plant_never_faults(h):
    """Issue 26's live target: the Panda from the first row's start on the kinematic plant
    with joint_limit_behaviour fault and the row's 0.10 m tool, unknown to the controller.
    The row's horizontal circle (r 0.12 m, T pi s) is refused before anything moves; a path
    the check accepts from there (a vertical figure eight) is tracked past its first
    period; the row's circle asked live is refused again; the plant never faults and no
    joint comes inside its margin."""
    import pytest

    from adaptive_tracker.nodes.controller import ControllerNode
    from adaptive_tracker.nodes.support import ConfigError
    q0 = [0.0, 0.3, 0.0, -0.25, 0.0, 0.6, 0.785]
    row = dict(path='circle', path_size=0.12, path_omega=2.0, path_plane_rpy=[0.0, 0.0, 0.0])
    arm = plant(h, robot='panda', q0=q0, tool=0.1, joint_limit_behaviour='fault')
    common = dict(robot='panda', q_ini=q0, path_center=[0.0, 0.0, 0.0],
                  path_start='current', max_joint_velocity=2.175, command_claim_wait=0.0)
    with pytest.raises(ConfigError, match=r'path refused: .*panda_joint\d.*limit margin'):
        ControllerNode(context=h.ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in dict(common, **row).items()])
    ctrl = controller(h, **dict(common, path='figure_eight', path_size=0.05, path_omega=1.0,
                                path_plane_rpy=[math.pi / 2, 0.0, 0.0]))
    margin = ctrl.law.config.joint_limit_margin
    nearest = {'d': math.inf}

    def watch():
        nearest['d'] = min(nearest['d'], min(min(q - lo, hi - q) for q, lo, hi in zip(
            arm.q, PANDA.q_min, PANDA.q_max)))
    h.probe.create_timer(0.01, watch)
    period = ctrl.law.path.period

    def past_first_period():
        s = ctrl.last_step
        return s is not None and ctrl.state() is NodeState.RUNNING and \
            s.path_time >= 1.25 * period
    assert h.until(past_first_period, 4.0 * DEADLINE), ctrl.state()
    client = AsyncParameterClient(h.probe, 'adaptive_tracker')
    assert client.wait_for_services(timeout_sec=DEADLINE)
    bad, = set_params(h, client, [Parameter(k, value=v) for k, v in row.items()],
                      atomically=True)
    assert not bad.successful and 'limit margin' in bad.reason, bad.reason
    assert h.until(lambda: ctrl.last_step.path_time >= 1.5 * period, 4.0 * DEADLINE)
    assert not arm.limit_fault, arm.limit_fault
    assert ctrl.state() is NodeState.RUNNING
    assert margin - 1e-9 <= nearest['d'] < math.inf, nearest
    assert math.dist(ctrl._pose.x, ctrl.last_step.x_d) < 1e-3
