"""The ``physics_plant`` executable as a real process: command storms, a killed controller.

Installed by colcon (what ``ros2 run`` starts), with ``config/paper_setup.yaml``, in this
session's ROS domain. Every wait is on a condition with a generous deadline.
"""

import math
import os
from pathlib import Path
import signal
import time

import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.tools import demo, observer

REPO = Path(__file__).resolve().parents[1]
CIRCLE = make_path('circle')
VELOCITY_LIMIT = 5.0       # rad/s: planar4's velocity limit (config/robots/planar4.yaml)


@pytest.fixture
def recorder():
    rec = observer.Recorder.standalone(int(os.environ['ROS_DOMAIN_ID']),
                                       name='physics_test_recorder')
    yield rec
    rec.close()


def _start_plant(tmp_path, *args):
    return demo.start_node('physics_plant', demo.find_params_file('paper_setup.yaml'),
                           int(os.environ['ROS_DOMAIN_ID']), tmp_path, args)


def _all_samples_finite(rec):
    r = rec.record
    values = [v for q in r.joints.values() for v in q]
    values += [v for _, qd in r.velocities for v in qd]
    values += [v for x in r.pose.values() for v in x]
    return values and all(map(math.isfinite, values))


def test_a_command_storm_never_makes_the_simulation_non_finite(recorder, tmp_path):
    """NaN, Inf, wrong lengths and huge values, as fast as the test can publish them."""
    from std_msgs.msg import Float64MultiArray

    rec = recorder
    plant = _start_plant(tmp_path)
    try:
        assert rec.spin_until(lambda: len(rec.record.joints) > 10, 60.0), plant.tail()
        pub = rec.node.create_publisher(Float64MultiArray, 'joint_velocity_commands', 10)
        assert rec.spin_until(lambda: pub.get_subscription_count() > 0, 30.0)
        storm = [[math.nan] * 4, [math.inf, 0.0, 0.0, 0.0], [1.0] * 3, [1.0] * 5, [],
                 [1e300, -1e300, 1e308, -1e308], [1e12, 1e12, -1e12, 1e12],
                 [2.0, -2.0, 2.0, -2.0], [-math.inf] * 4]
        sent = 0
        deadline = time.monotonic() + 30.0
        while sent < 3000 and time.monotonic() < deadline:
            msg = Float64MultiArray()
            msg.data = storm[sent % len(storm)]
            pub.publish(msg)
            sent += 1
            rec.executor.spin_once(timeout_sec=0.0005)
        n = len(rec.record.joints)
        # the plant is still up and publishing after the storm
        assert rec.spin_until(lambda: len(rec.record.joints) > n + 200, 30.0), plant.tail()
        assert plant.popen.poll() is None
        r = rec.record

        def top_speed():
            return max(abs(v) for _, qd in r.velocities for v in qd)

        # ... and still obeys a huge finite command, clipped: on a loaded machine the
        # recorder may have seen no joint state while one of the storm's drove the arm
        huge = Float64MultiArray()
        huge.data = storm[6]
        deadline = time.monotonic() + 30.0
        while top_speed() <= 1.0 and time.monotonic() < deadline:
            pub.publish(huge)
            rec.spin_until(lambda: False, 0.01)
        assert _all_samples_finite(rec)
        top = top_speed()
        print(f'storm: {sent} commands; {len(r.joints)} joint states, all finite; '
              f'largest joint speed {top:.3g} rad/s')
        assert top > 1.0                      # the huge finite command did drive it ...
        assert top <= 1.01 * VELOCITY_LIMIT   # ... at the servo's velocity limit, no more
        assert rec.spin_until(lambda: any(k.startswith('physics_plant')
                                          for k in r.diagnostics), 10.0)
        level, message, values = next(v for k, v in r.diagnostics.items()
                                      if k.startswith('physics_plant'))
        print(f'diagnostics: {message}; {values}')
        assert 'physics_failure' not in values
        assert int(values['ignored.wrong_length']) > 0 and int(values['ignored.non_finite']) > 0
        for key in ('real_time_factor', 'steps_behind', 'commands_received',
                    'commands_expired', 'q_rad'):
            assert key in values
    finally:
        code, _ = plant.stop(signal.SIGINT, 10.0)
        plant.kill()
    assert code == 0, plant.tail()


def test_a_killed_controller_stops_the_simulated_arm(recorder, tmp_path):
    """SIGKILL: no zero command; within command_timeout plus the servo's settling time the
    arm is at rest. Times are stamps: the plant's samples against the controller's last
    desired_pose, stamped with the sample its last command was computed from (so a little
    before that command was sent: the measured time is if anything too long)."""
    rec = recorder
    procs = []
    try:
        demo.start_loop(rec, demo.find_params_file('paper_setup.yaml'),
                        int(os.environ['ROS_DOMAIN_ID']), tmp_path, procs, exclusive=False,
                        plant='physics_plant',     # the only commander: no claim to wait for
                        controller_args=('-p', 'command_claim_wait:=0.0'))
        ctrl, plant = procs
        rec.timer = observer.PathTimer(CIRCLE)
        assert rec.call_enable(True, 30.0)
        r = rec.record
        assert rec.spin_until(lambda: rec.path_time() > 1.0, 60.0), ctrl.tail()
        # kill it while the arm moves (not while a stall on a loaded machine holds it)
        assert rec.spin_until(lambda: max(map(abs, r.velocities[-1][1])) > 0.1, 30.0)
        ctrl.send(signal.SIGKILL)
        ctrl.popen.wait(10)
        n = len(r.desired)
        assert rec.spin_until(lambda: r.velocities[-1][0] > r.desired[-1][0] + 0.5e9, 30.0)
        assert len(r.desired) - n < 50     # nothing more came from the dead controller
        t_last = r.desired[-1][0]
        peak = max(max(map(abs, qd)) for t, qd in r.velocities if t <= t_last)
        tau = 1.0 / (2 * math.pi * 100.0)       # the default velocity loop's time constant
        # command_timeout, five time constants, and 50 ms for transport and late ticks
        bound = params.COMMAND_TIMEOUT + 5 * tau + 0.05
        after = [(t, qd) for t, qd in r.velocities if t > t_last + bound * 1e9]
        assert after
        worst = max(max(map(abs, qd)) for _, qd in after)
        moving = [t for t, qd in r.velocities if max(map(abs, qd)) >= 0.01 * peak]
        stop = min(t for t, _ in r.velocities if t > moving[-1])    # at rest from here on
        print(f'killed controller: |q_dot| below 1 % of its peak {peak:.3f} rad/s '
              f'{(stop - t_last) * 1e-6:.1f} ms after the last command '
              f'(bound {bound * 1e3:.0f} ms); largest after the bound {worst:.2e} rad/s')
        assert worst < 0.01 * peak
        q_stopped = r.joints[max(r.joints)]
        assert math.dist(q_stopped, params.PAPER_Q_INI) > 0.05     # it had moved
    finally:
        for p in procs:
            p.stop(signal.SIGINT, 10.0)
            p.kill()


def test_a_physics_failure_stops_the_simulation_reports_error_and_publishes_zero_velocity(ctx):
    """In-process: the integration made to diverge (2 pi f dt = 2.5) under a command."""
    import rclpy
    from std_msgs.msg import Float64MultiArray

    from adaptive_tracker.nodes.physics_plant import PhysicsPlantNode
    from adaptive_tracker.nodes.support import make_executor
    from rosutil import spin_until

    executor = make_executor(ctx)
    plant = PhysicsPlantNode(context=ctx)
    probe = rclpy.create_node('failure_probe', context=ctx)
    for node in (plant, probe):
        executor.add_node(node)
    rec = observer.Recorder(probe, executor)
    try:
        pub = probe.create_publisher(Float64MultiArray, 'joint_velocity_commands', 10)
        assert spin_until(executor, lambda: rec.record.joint_velocity is not None, 30.0)
        plant.physics.omega = 2.5 / plant.physics.timestep      # unstable from now on
        last = [0.0]

        def send():
            if time.monotonic() - last[0] > 0.005:
                last[0] = time.monotonic()
                pub.publish(Float64MultiArray(data=[1.0, -1.0, 1.0, -1.0]))
            return plant.physics.failure is not None
        assert spin_until(executor, send, 30.0)
        # a joint state published before the failure may still be on its way (one CI run)
        t_fail = plant.get_clock().now().nanoseconds
        n = len(rec.record.velocities)
        assert spin_until(executor, lambda: send() and len(rec.record.velocities) > n + 50 and
                          any('physics_failure' in v[2]
                              for k, v in rec.record.diagnostics.items()
                              if k.startswith('physics_plant')), 30.0)
        level, message, values = next(v for k, v in rec.record.diagnostics.items()
                                      if k.startswith('physics_plant'))
        print(f'physics failure: {message}')
        assert level == b'\x02' and 'physics failure, simulation stopped' in message
        assert values['physics_failure'] == plant.physics.failure
        after = [qd for t, qd in rec.record.velocities[n:] if t > t_fail]
        assert len(after) > 40 and all(qd == (0.0,) * 4 for qd in after)
        assert _all_samples_finite(rec)
        q = list(rec.record.joints.values())
        assert q[-1] == q[-50]                                  # the arm is held
    finally:
        for node in (plant, probe):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()     # else the context's participant outlives the test, and its
        #                         command publisher makes the next controllers stand down


def test_ee_pose_and_joint_states_of_one_stamp_are_of_one_instant(ctx):
    """Issue 27 (2), over topics: ee_pose against yourdfpy's FK of the joint_states it
    was stamped with (the Panda, 0.5 ms steps), while the arm moves."""
    from geometry_msgs.msg import PoseStamped
    import numpy as np
    import rclpy
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from test_physics import _urdf_tip

    from adaptive_tracker.nodes.controller import SENSOR_QOS
    from adaptive_tracker.nodes.physics_plant import PhysicsPlantNode
    from adaptive_tracker.nodes.support import make_executor
    from rosutil import spin_until

    robot, tip = _urdf_tip('panda')
    executor = make_executor(ctx)
    plant = PhysicsPlantNode(context=ctx, parameter_overrides=[
        Parameter('robot', value='panda'), Parameter('physics_timestep', value=0.0005)])
    probe = rclpy.create_node('instant_probe', context=ctx)
    joints, poses = {}, {}

    def stamp(m):
        return m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec

    probe.create_subscription(JointState, 'joint_states', lambda m: joints.__setitem__(
        stamp(m), (dict(zip(m.name, m.position)), max(abs(v) for v in m.velocity))),
        SENSOR_QOS)
    probe.create_subscription(PoseStamped, 'ee_pose', lambda m: poses.__setitem__(
        stamp(m), (m.pose.position.x, m.pose.position.y, m.pose.position.z)), SENSOR_QOS)
    for node in (plant, probe):
        executor.add_node(node)
    try:
        pub = probe.create_publisher(Float64MultiArray, 'joint_velocity_commands', 10)
        u = [0.6, -0.5, 0.5, -0.6, 0.7, 0.5, 0.7]
        last = [0.0]

        def moving_pairs():
            if time.monotonic() - last[0] > 0.005:
                last[0] = time.monotonic()
                pub.publish(Float64MultiArray(data=u))
            return [t for t in poses if t in joints and joints[t][1] > 0.3]
        assert spin_until(executor, lambda: len(moving_pairs()) >= 200, 60.0), \
            (len(joints), len(poses), len(moving_pairs()))
        off = [float(np.linalg.norm(np.array(poses[t]) - tip(
            [joints[t][0][n] for n in robot.joint_names]))) for t in moving_pairs()]
        print(f'\nphysics plant, panda: ee_pose against yourdfpy FK of joint_states of the '
              f'same stamp, {len(off)} pairs while moving: worst {max(off) * 1e3:.2g} mm')
        assert max(off) <= 1e-5                  # 0.01 mm
    finally:
        for node in (plant, probe):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()


@pytest.mark.parametrize('name', ['panda_circle.yaml', 'panda_eight.yaml', 'ur5_circle.yaml',
                                  'ur5_eight.yaml'])
def test_physics_plant_on_a_spatial_scenario_file_simulates_its_robot(ctx, name):
    """Issue 27 (3): `ros2 run adaptive_tracker physics_plant --ros-args --params-file F`."""
    from adaptive_tracker.core.robots import load_robot
    from adaptive_tracker.nodes.physics_plant import PhysicsPlantNode

    path = Path(__file__).resolve().parents[1] / 'config' / name
    node = PhysicsPlantNode(context=ctx, cli_args=['--ros-args', '--params-file', str(path)])
    try:
        robot = load_robot(name.split('_')[0])
        assert node.physics.n == robot.n and node.physics.arm.m == 3
        assert node.get_parameter('tool').value == 0.1
    finally:
        node.destroy_node()


@pytest.mark.parametrize('behaviour', ['stop', 'fault'])
def test_mujoco_holds_a_joint_at_its_range_and_fault_stops_the_arm(ctx, behaviour):
    """The Panda driven into panda_joint4's upper limit: MuJoCo's joint range holds it there;
    joint_limit_behaviour fault then stops the arm with ERROR (a Franka reflex)."""
    from diagnostic_msgs.msg import DiagnosticArray
    import rclpy
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64MultiArray

    from adaptive_tracker.core.robots import load_robot
    from adaptive_tracker.nodes.physics_plant import PhysicsPlantNode
    from adaptive_tracker.nodes.support import make_executor
    from rosutil import spin_until

    robot = load_robot('panda')
    q0 = list(robot.q_ini)
    q0[3] = -0.15
    executor = make_executor(ctx)
    plant = PhysicsPlantNode(context=ctx, parameter_overrides=[
        Parameter('robot', value='panda'), Parameter('q0', value=q0),
        Parameter('joint_limit_behaviour', value=behaviour)])
    probe = rclpy.create_node('limit_probe', context=ctx)
    statuses = []
    probe.create_subscription(DiagnosticArray, '/diagnostics', lambda m: statuses.extend(
        s for s in m.status if s.name.startswith('physics_plant')), 10)
    for node in (plant, probe):
        executor.add_node(node)
    try:
        pub = probe.create_publisher(Float64MultiArray, 'joint_velocity_commands', 10)
        last = [0.0]
        peak = [-math.inf]

        def send():
            if time.monotonic() - last[0] > 0.005:
                last[0] = time.monotonic()
                pub.publish(Float64MultiArray(data=[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
            peak[0] = max(peak[0], plant.physics.q[3])
            return any('limit' in s.message for s in statuses)
        assert spin_until(executor, send, 60.0), [s.message for s in statuses]
        spin_until(executor, lambda: send() and False, 1.0)      # keep pushing for 1 s
        status = [s for s in statuses if 'limit' in s.message][-1]
        print(f'\n{behaviour}: panda_joint4 peak {peak[0]:.5f} against its limit '
              f'{robot.q_max[3]}; {status.message}')
        assert peak[0] <= robot.q_max[3] + 2e-3          # MuJoCo's range is a soft constraint
        if behaviour == 'fault':
            assert status.level == status.ERROR and 'reflex' in status.message
            assert 'panda_joint4' in status.message and plant.limit_fault
        else:
            assert status.level == status.WARN and 'at a position limit' in status.message
            assert not plant.limit_fault
    finally:
        for node in (plant, probe):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
