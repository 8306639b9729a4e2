"""The plant's uncalibrated sensor (issue 25): ee_pose in the sensor's frame, stamped off.

In-process kinematic plant (as test_monitor_rate.py); counts of messages, never wall-clock.
"""

import math

from geometry_msgs.msg import PoseStamped
import numpy as np
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

from adaptive_tracker.core.fusion import rpy_matrix
from adaptive_tracker.nodes.kinematic_plant import PlantNode
from adaptive_tracker.nodes.support import make_executor
from rosutil import spin_until

DEADLINE = 60.0
DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def test_plant_publishes_ee_pose_in_the_sensor_frame_with_the_stamp_error(ctx):
    executor = make_executor(ctx)
    probe = rclpy.create_node('probe', context=ctx)
    executor.add_node(probe)
    poses, truth = {}, {}

    def stamp(m):
        return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec

    def book(store):
        return lambda m: store.__setitem__(stamp(m), (m.header.frame_id, (
            m.pose.position.x, m.pose.position.y, m.pose.position.z)))

    probe.create_subscription(PoseStamped, 'ee_pose', book(poses), DEEP)
    probe.create_subscription(PoseStamped, 'ee_pose_true', book(truth), DEEP)
    yaw, xyz = math.radians(3.0), (0.05, -0.02, 0.0)
    plant = PlantNode(context=ctx, parameter_overrides=[
        Parameter('sensor_stamp_error', value=-0.01),
        Parameter('sensor_frame_xyz', value=list(xyz)),
        Parameter('sensor_frame_rpy', value=[0.0, 0.0, yaw]),
        Parameter('sensor_frame_id', value='mocap')])
    executor.add_node(plant)
    try:
        def matched():
            return [s for s in poses if s + 10_000_000 in truth]
        assert spin_until(executor, lambda: len(matched()) >= 20, DEADLINE)
        R = rpy_matrix((0.0, 0.0, yaw))[:2, :2]
        for s in matched()[:20]:
            frame, x = poses[s]
            base_frame, x_true = truth[s + 10_000_000]
            assert frame == 'mocap' and base_frame == 'base_link'
            want = R.T @ (np.array(x_true[:2]) - np.array(xyz[:2]))
            assert np.allclose(x[:2], want, atol=1e-12)
    finally:
        plant.destroy_node()
        probe.destroy_node()
        executor.shutdown()
