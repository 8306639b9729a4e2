"""The plant's uncalibrated sensor (issue 25): ee_pose in the sensor's frame, stamped off.

In-process kinematic plant (as test_monitor_rate.py); counts of messages, never wall-clock.
"""

import json
import math

from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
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


def test_controller_publishes_its_calibration_estimate_and_diagnoses_it(ctx, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TransformStamped

    from adaptive_tracker.core.law import Status
    from adaptive_tracker.nodes.controller import ControllerNode

    executor = make_executor(ctx)
    probe = rclpy.create_node('probe', context=ctx)
    executor.add_node(probe)
    cals, diags = [], []
    probe.create_subscription(TransformStamped, 'sensor_calibration', cals.append, DEEP)

    def on_diag(msg):
        for st in msg.status:
            kv = {k.key: k.value for k in st.values}
            if 'stamp_error_ms' in kv:
                diags.append(dict(kv, message=st.message))
    probe.create_subscription(DiagnosticArray, '/diagnostics', on_diag, DEEP)
    nodes = [PlantNode(context=ctx, parameter_overrides=[
        Parameter('sensor_stamp_error', value=-0.01)]),
        ControllerNode(context=ctx, parameter_overrides=[
            Parameter('command_claim_wait', value=0.0),
            Parameter('estimate_stamp_error', value=True),
            Parameter('estimate_sensor_frame', value=False),
            Parameter('estimate_file', value=str(tmp_path / 'estimate.json')),
            Parameter('sensor_fusion', value=True)])]
    for n in nodes:
        executor.add_node(n)
    try:
        assert spin_until(executor, lambda: len(cals) >= 5 and diags, DEADLINE), (
            len(cals), len(diags), nodes[1]._law.status, diags[-1]['message'] if diags else None)
        msg = cals[-1]
        assert msg.header.frame_id == 'base_link' and msg.child_frame_id == 'base_link'
        r = msg.transform.rotation
        assert math.isclose(r.x ** 2 + r.y ** 2 + r.z ** 2 + r.w ** 2, 1.0, rel_tol=1e-9)
        assert abs(r.w) == 1.0                   # the frame is not estimated: the nominal
        assert 'stamp' in diags[-1]['sensor_calibration']
        # the ideal sensor's stamps 10 ms early: learnt live, the loop never halted
        assert spin_until(executor, lambda: abs(float(diags[-1]['stamp_error_ms']) + 10.0)
                          < 1.0, DEADLINE), diags[-1]
        assert nodes[1]._law.status is Status.TRACKING and nodes[1]._law.n_outliers == 0
        # estimate_file keeps the calibration with a_hat; a restart starts from both
        nodes[1].on_shutdown()
        learnt = nodes[1]._law.fusion.stamp_error
        stored = json.loads((tmp_path / 'estimate.json').read_text())
        assert stored['calibration']['stamp_error'] == pytest.approx(learnt, abs=1e-12)
        assert stored['a_hat'] == pytest.approx(nodes[1]._law.a_hat, abs=1e-12)
        again = ControllerNode(context=ctx, parameter_overrides=[
            Parameter('command_claim_wait', value=0.0), Parameter('autostart', value=False),
            Parameter('estimate_stamp_error', value=True), Parameter('sensor_fusion', value=True),
            Parameter('estimate_sensor_frame', value=False),
            Parameter('estimate_file', value=str(tmp_path / 'estimate.json'))])
        nodes.append(again)
        again.trigger_configure()
        assert again._law.fusion.stamp_error == pytest.approx(learnt, abs=1e-12)
        assert again._law.a_hat == pytest.approx(stored['a_hat'], abs=1e-12)
    finally:
        for n in reversed(nodes + [probe]):
            n.destroy_node()
        executor.shutdown()
