"""Issue 28 through the nodes: ee_pose's orientation, tracking_error's 6 entries, desired_pose.

In-process plant and controller on config/panda_circle.yaml (the true offsets, the unknown
0.10 m tool) with task pose, on a fresh Context; the figures are judged from the topics and
an FK not the project's (sim/tool_orientation.py, yourdfpy's URDF).
"""

import contextlib
import math

from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from adaptive_tracker.core import orientation as o
from adaptive_tracker.core.robots import load_robot
from adaptive_tracker.nodes.controller import ControllerNode
from adaptive_tracker.nodes.kinematic_plant import PlantNode
from adaptive_tracker.nodes.support import make_executor
from adaptive_tracker.sim import scenario
from adaptive_tracker.sim.tool_orientation import UrdfOrientation
from rosutil import spin_until


def _quat(msg):
    q = msg.pose.orientation
    return (q.x, q.y, q.z, q.w)


def _args(tmp_path, robot, path, lines):
    extra = tmp_path / 'pose.yaml'
    extra.write_text('adaptive_tracker:\n  ros__parameters:\n'
                     + ''.join(f'    {ln}\n' for ln in lines))
    base = str(scenario.config_file(robot, path))
    return (['--ros-args', '--params-file', base],
            ['--ros-args', '--params-file', base, '--params-file', str(extra)])


@contextlib.contextmanager
def _panda_streamed(ctx, tmp_path, reference, msg_type):
    """Yield (ctrl, listen, pub, ex): the Panda with task pose and ``reference`` (pose or
    trajectory), tracking, and a publisher of ``reference_<reference>`` matched."""
    plant_args, ctrl_args = _args(tmp_path, 'panda', 'circle', [
        'task: pose', f'reference: {reference}', 'command_claim_wait: 0.0'])
    plant = PlantNode(context=ctx, cli_args=plant_args)
    ctrl = ControllerNode(context=ctx, cli_args=ctrl_args)
    listen = Listener(ctx)
    pub = listen.node.create_publisher(msg_type, f'reference_{reference}', 10)
    ex = make_executor(ctx)
    for n in (plant, ctrl, listen.node):
        ex.add_node(n)
    try:
        assert spin_until(ex, lambda: ctrl.last_step is not None and listen.js
                          and pub.get_subscription_count() > 0, 30.0)
        yield ctrl, listen, pub, ex
    finally:
        ex.shutdown()
        for n in (plant, ctrl, listen.node):
            n.destroy_node()


class Listener:
    """Keeps joint_states, ee_pose, tracking_error and desired_pose."""

    def __init__(self, ctx):
        self.node = Node('orientation_test_listener', context=ctx)
        self.js, self.poses, self.errors, self.desired = [], [], [], []
        self.node.create_subscription(JointState, 'joint_states', self.js.append, 100)
        self.node.create_subscription(PoseStamped, 'ee_pose', self.poses.append, 100)
        self.node.create_subscription(Float64MultiArray, 'tracking_error',
                                      lambda m: self.errors.append(list(m.data)), 100)
        self.node.create_subscription(PoseStamped, 'desired_pose', self.desired.append, 100)


@pytest.mark.parametrize('source', ['model', 'measured'])
def test_panda_task_pose_through_the_nodes(ctx, tmp_path, source):
    plant_args, ctrl_args = _args(tmp_path, 'panda', 'circle', [
        'task: pose', f'orientation_source: {source}', 'command_claim_wait: 0.0'])
    plant = PlantNode(context=ctx, cli_args=plant_args)
    ctrl = ControllerNode(context=ctx, cli_args=ctrl_args)
    listen = Listener(ctx)
    ex = make_executor(ctx)
    for n in (plant, ctrl, listen.node):
        ex.add_node(n)
    robot = load_robot('panda')
    checker = UrdfOrientation.of_robot(robot)
    R0 = checker.rotation(robot.q_ini)
    try:
        assert ctrl.law.config.task == 'pose'
        assert spin_until(ex, lambda: listen.poses and listen.js, 20.0)
        # ee_pose carries the tool's orientation: yourdfpy's R of the published joints
        pose, js = listen.poses[0], listen.js[0]
        assert o.angle_between(o.quaternion_matrix(_quat(pose)),
                               checker.rotation(js.position)) < 1e-9
        # 1.5 s of tracking: the tip moves on the circle, the tool keeps R(q_ini)
        assert spin_until(ex, lambda: len(listen.errors) >= 75, 60.0)
        assert all(len(e) == 6 for e in listen.errors)
        last = listen.desired[-1]
        assert o.angle_between(o.quaternion_matrix(_quat(last)), R0) < 1e-9     # hold
        moved = max(math.dist(robot.fk(js.position), robot.fk(robot.q_ini))
                    for js in listen.js[-50:])
        turn = max(o.angle_between(checker.rotation(js.position), R0) for js in listen.js)
        worst = max(np.linalg.norm(e[3:]) for e in listen.errors)
        print(f'\n{source}: tip moved {moved * 1e3:.1f} mm, tool turned {turn * 1e3:.4f} mrad '
              f'(yourdfpy), |e_o| <= {worst * 1e3:.4f} mrad over {len(listen.errors)} '
              'tracking_error messages')
        assert moved > 0.01
        assert turn < 2e-3 and worst < 2e-3       # the live bound, 2 mrad
    finally:
        ex.shutdown()
        for n in (plant, ctrl, listen.node):
            n.destroy_node()


def test_ur5_task_pose_logs_that_the_repeatability_term_is_off(ctx, tmp_path):
    _, ctrl_args = _args(tmp_path, 'ur5', 'circle', ['task: pose', 'command_claim_wait: 0.0'])
    ctrl = ControllerNode(context=ctx, cli_args=ctrl_args)
    try:
        assert ctrl.law.orientation_reference is not None
        # the start-up log line's text
        assert 'no null space left: the repeatability term (26c) is OFF' in ctrl.task_note
    finally:
        ctrl.destroy_node()


def test_a_reference_pose_turns_the_tool_to_its_orientation(ctx, tmp_path):
    """reference: pose with task pose: the target's quaternion, a bad one counted."""
    robot = load_robot('panda')
    checker = UrdfOrientation.of_robot(robot)
    goal = o.exp((0.15, 0.0, 0.0)) @ checker.rotation(robot.q_ini)
    with _panda_streamed(ctx, tmp_path, 'pose', PoseStamped) as (ctrl, listen, pub, ex):
        def target(quat):
            msg = PoseStamped()
            msg.header.frame_id = 'base_link'
            msg.header.stamp = listen.node.get_clock().now().to_msg()
            x = ctrl._pose.x
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x
            o_ = msg.pose.orientation
            o_.x, o_.y, o_.z, o_.w = quat
            return msg
        pub.publish(target((0.0, 0.0, 0.0, 2.0)))          # not a unit quaternion
        assert spin_until(ex, lambda: ctrl._counts['reference_pose.bad_orientation'] == 1,
                          20.0)
        pub.publish(target(o.quaternion(goal)))
        assert spin_until(ex, lambda: o.angle_between(
            checker.rotation(listen.js[-1].position), goal) < 1e-3, 60.0)


def test_live_orientation_parameters_are_applied_or_refused_with_a_reason(ctx, tmp_path):
    """ros2 param set: orientation_rpy turns R_d; path for a streamed reference is refused."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    plant_args, ctrl_args = _args(tmp_path, 'panda', 'circle', [
        'task: pose', 'reference: pose', 'command_claim_wait: 0.0'])
    plant = PlantNode(context=ctx, cli_args=plant_args)
    ctrl = ControllerNode(context=ctx, cli_args=ctrl_args)
    probe = Node('orientation_param_probe', context=ctx)
    ex = make_executor(ctx)
    for n in (plant, ctrl, probe):
        ex.add_node(n)
    client = AsyncParameterClient(probe, 'adaptive_tracker')
    robot = load_robot('panda')
    R0 = o.rotation(robot.arm, robot.q_ini)

    def set_(name, value):
        future = client.set_parameters([Parameter(name, value=value)])
        assert spin_until(ex, future.done, 30.0)
        res, = future.result().results
        return res
    try:
        assert client.wait_for_services(timeout_sec=30.0)
        assert spin_until(ex, lambda: ctrl.last_step is not None, 30.0)
        res = set_('orientation_reference', 'path')
        assert not res.successful and 'path in a plane' in res.reason
        assert ctrl.law.config.orientation_reference == 'hold'
        goal = o.exp((0.0, 0.0, 0.2)) @ R0
        rpy = [math.atan2(goal[2, 1], goal[2, 2]), -math.asin(goal[2, 0]),
               math.atan2(goal[1, 0], goal[0, 0])]
        assert set_('orientation_rpy', rpy).successful
        assert set_('orientation_reference', 'fixed').successful
        ref = ctrl.law.orientation_reference
        assert o.angle_between(ref.goal, goal) < 1e-9
        assert spin_until(ex, lambda: o.angle_between(
            o.rotation(robot.arm, ctrl._js_history.at(ctrl._pose.stamp_ns)[0]), goal) < 1e-3,
            60.0)
    finally:
        ex.shutdown()
        for n in (plant, ctrl, probe):
            n.destroy_node()


def test_a_reference_trajectory_turns_the_tool_through_its_orientations(ctx, tmp_path):
    """reference: trajectory with task pose: the points' rotations; bad ones counted."""
    from builtin_interfaces.msg import Duration
    from geometry_msgs.msg import Transform
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    robot = load_robot('panda')
    checker = UrdfOrientation.of_robot(robot)
    R0 = checker.rotation(robot.q_ini)
    turns = [o.exp(v) @ R0 for v in ((0.05, 0.0, 0.0), (0.1, 0.05, 0.0), (0.1, 0.1, 0.05))]

    def trajectory(quats, x):
        msg = MultiDOFJointTrajectory()
        msg.header.frame_id = 'base_link'        # stamp 0: from now
        msg.joint_names = ['tip']
        for k, quat in enumerate(quats):
            pt = MultiDOFJointTrajectoryPoint()
            tr = Transform()
            tr.translation.x, tr.translation.y, tr.translation.z = (
                x[0] + 0.005 * (k + 1), x[1], x[2])
            tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w = quat
            pt.transforms = [tr]
            pt.time_from_start = Duration(sec=k + 1)
            msg.points.append(pt)
        return msg
    with _panda_streamed(ctx, tmp_path, 'trajectory', MultiDOFJointTrajectory) as (
            ctrl, listen, pub, ex):
        # some points with a rotation and one all zero: dropped, counted, nothing changed
        pub.publish(trajectory([o.quaternion(turns[0]), (0.0, 0.0, 0.0, 0.0)], ctrl._pose.x))
        assert spin_until(
            ex, lambda: ctrl._counts['reference_trajectory.bad_orientation'] == 1, 20.0)
        assert ctrl.law.path.end == -math.inf
        pub.publish(trajectory([o.quaternion(R) for R in turns], ctrl._pose.x))
        assert spin_until(ex, lambda: ctrl.law.path.end > -math.inf, 20.0), 'not taken'
        # desired_pose carries R_d to the last point's; the tool (yourdfpy) follows it there
        assert spin_until(ex, lambda: o.angle_between(
            o.quaternion_matrix(_quat(listen.desired[-1])), turns[-1]) < 1e-9, 60.0)
        assert spin_until(ex, lambda: o.angle_between(
            checker.rotation(listen.js[-1].position), turns[-1]) < 1e-3, 60.0)
        # tracking_error's orientation entries once R_d holds the last point
        n = len(listen.errors)
        assert spin_until(ex, lambda: len(listen.errors) >= n + 10, 20.0)
        worst = max(np.linalg.norm(e[3:]) for e in listen.errors[n:])
        print(f'|e_o| after the last point <= {worst * 1e3:.4f} mrad')
        assert worst < 1e-3
