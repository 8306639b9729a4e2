"""Nodes with robot descriptions: parameters from the robot, structure reported, bad ones refused.

In-process nodes on a fresh Context each, and the installed executables as real processes
for the refusal at start-up (exit code 1, nothing published).
"""

import select
import signal
import subprocess
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from test_processes import installed  # noqa: F401  (fixture: install/ up to date)

from adaptive_tracker.core.robots import load_robot
from adaptive_tracker.nodes.controller import ControllerNode
from adaptive_tracker.nodes.kinematic_plant import PlantNode
from adaptive_tracker.nodes.support import ConfigError, make_executor
from adaptive_tracker.tools import demo
from rosutil import spin_until

PANDA_TRUE = [0.31788, 0.2965, 0.09394, -0.06301, 0.37088, 0.07377, 0.12528]
# A spatial arm that tracks x-y (task_dim 2): its d1 has a zero x-y regressor column.
XY_ARM = """name: xy_arm
convention: standard
task_dim: 2
tool: false
joints:
  - {name: s1, a: 0.3, d: 0.1, alpha: 0.0, velocity: 4.0}
  - {name: s2, a: 0.25, d: 0.0, alpha: 0.0, velocity: 4.0}
  - {name: s3, a: 0.2, d: 0.0, alpha: 0.0, velocity: 3.0}
q_ini: [0.0, 1.0, 1.0]
"""


def _params(tmp_path, node, lines):
    path = tmp_path / f'{node}.yaml'
    path.write_text(f'{node}:\n  ros__parameters:\n' + ''.join(f'    {ln}\n' for ln in lines))
    return ['--ros-args', '--params-file', str(path)]


class Listener:
    """A node that keeps what the loop publishes."""

    def __init__(self, ctx):
        self.node = Node('robot_test_listener', context=ctx)
        self.joint_states, self.poses, self.commands, self.diagnostics = [], [], [], []
        self.node.create_subscription(JointState, 'joint_states', self.joint_states.append, 10)
        self.node.create_subscription(PoseStamped, 'ee_pose', self.poses.append, 10)
        self.node.create_subscription(Float64MultiArray, 'joint_velocity_commands',
                                      self.commands.append, 10)
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: self.diagnostics.extend(m.status), 10)


def test_plant_simulates_the_panda_with_its_true_offsets_and_the_tool(ctx, tmp_path):
    plant = PlantNode(context=ctx, cli_args=_params(tmp_path, 'kinematic_plant', [
        'robot: panda', f'true_offsets: {PANDA_TRUE}', 'tool: 0.1']))
    listen = Listener(ctx)
    ex = make_executor(ctx)
    for n in (plant, listen.node):
        ex.add_node(n)
    try:
        assert spin_until(ex, lambda: listen.joint_states and listen.poses, 10.0)
        robot = load_robot('panda')
        js, pose = listen.joint_states[-1], listen.poses[-1]
        assert tuple(js.name) == robot.joint_names
        assert tuple(js.position) == robot.q_ini                 # q0 from the robot
        arm, theta = robot.true_arm(PANDA_TRUE, 0.1)
        p = pose.pose.position
        assert np.abs(np.array([p.x, p.y, p.z]) - arm.fk(robot.q_ini, theta)).max() < 1e-12
        assert tuple(plant.get_parameter('joint_names').value) == robot.joint_names
    finally:
        ex.shutdown()
        plant.destroy_node()
        listen.node.destroy_node()


def test_controller_takes_the_robot_and_reports_its_structure(ctx, tmp_path):
    arm_file = tmp_path / 'xy_arm.yaml'
    arm_file.write_text(XY_ARM)
    robot = load_robot(str(arm_file))
    assert robot.structure.unobservable == ('d1',)
    ctrl = ControllerNode(context=ctx, cli_args=_params(tmp_path, 'adaptive_tracker', [
        f'robot: {arm_file}', 'command_claim_wait: 0.0', 'path_size: 0.1']))
    listen = Listener(ctx)
    ex = make_executor(ctx)
    for n in (ctrl, listen.node):
        ex.add_node(n)
    try:
        # joint_names, a_nominal and q_ini from the robot (none set), declared as such
        assert tuple(ctrl.get_parameter('joint_names').value) == ('s1', 's2', 's3')
        assert tuple(ctrl.get_parameter('a_nominal').value) == robot.nominal
        assert tuple(ctrl.get_parameter('q_ini').value) == robot.q_ini
        # the velocity limit is the slowest joint's, not the default 5 rad/s
        assert ctrl.law.config.max_joint_velocity == 3.0
        assert ctrl.law._box[0, 0] == ctrl.law._box[1, 0] == 0.1   # d1 held at nominal
        assert spin_until(ex, lambda: any(
            dict((kv.key, kv.value) for kv in s.values).get('robot') == 'xy_arm'
            for s in listen.diagnostics), 10.0)
        values = {kv.key: kv.value for kv in listen.diagnostics[-1].values}
        assert values['unobservable_held_at_nominal'] == 'd1'
        assert 'unobservable (held at nominal): d1' in values['structure']
        assert values['parameters'] == 'd1, a1, a2, a3'
    finally:
        ex.shutdown()
        ctrl.destroy_node()
        listen.node.destroy_node()


def test_joint_states_of_another_arm_are_refused_with_a_message(ctx, tmp_path):
    plant = PlantNode(context=ctx, cli_args=_params(tmp_path, 'kinematic_plant', [
        "joint_names: ['j1', 'j2', 'j3', 'j4']"]))
    ctrl = ControllerNode(context=ctx, cli_args=_params(tmp_path, 'adaptive_tracker', [
        'command_claim_wait: 0.0']))
    listen = Listener(ctx)
    ex = make_executor(ctx)
    for n in (plant, ctrl, listen.node):
        ex.add_node(n)

    def refused():
        return any(s.level == s.ERROR and 'do not match joint_names' in s.message
                   for s in listen.diagnostics if 'adaptive_tracker' in s.name)
    try:
        assert spin_until(ex, refused, 15.0), [s.message for s in listen.diagnostics]
        assert ctrl.counts()['rejected.joint_states.unknown_name'] > 0
        assert not listen.commands           # never commanded the other arm
    finally:
        ex.shutdown()
        for n in (plant, ctrl, listen.node):
            n.destroy_node()


BAD = [
    ('robot_description', '"<robot name=\'x\'><link name=\'a\'/>"', 'malformed XML'),
    ('robot', 'kuka', "unknown robot 'kuka'"),
    ('robot_description', '"<robot name=\'x\'><link name=\'a\'/><link name=\'b\'/><joint '
     "name='j' type='prismatic'><parent link='a'/><child link='b'/><limit lower='0' "
     'upper=\'1\' velocity=\'1\' effort=\'1\'/></joint></robot>"',
     "unsupported joint type 'prismatic'"),
]


@pytest.mark.parametrize('node_cls', [ControllerNode, PlantNode])
@pytest.mark.parametrize('name,value,match', BAD, ids=[b[2] for b in BAD])
def test_a_bad_description_is_refused_before_any_publisher(ctx, tmp_path, monkeypatch,
                                                           node_cls, name, value, match):
    created = []
    original = rclpy.node.Node.create_publisher

    def recording(self, msg_type, topic, *args, **kwargs):
        created.append(topic)
        return original(self, msg_type, topic, *args, **kwargs)
    monkeypatch.setattr(rclpy.node.Node, 'create_publisher', recording)
    node = 'adaptive_tracker' if node_cls is ControllerNode else 'kinematic_plant'
    with pytest.raises(ConfigError, match=match):
        node_cls(context=ctx, cli_args=_params(tmp_path, node, [f'{name}: {value}']))
    assert created == ['/parameter_events']       # rclpy's own, made by Node.__init__


@pytest.mark.parametrize('exe,node', [('controller', 'adaptive_tracker'),
                                      ('plant', 'kinematic_plant')])
def test_a_bad_description_makes_the_process_exit_1_naming_it(installed, tmp_path, exe,  # noqa: F811
                                                               node):
    for name, value, match in BAD[:2]:
        args = _params(tmp_path, node, [f'{name}: {value}'])
        proc = subprocess.run(demo.node_command(exe) + args, capture_output=True, text=True,
                              timeout=120)
        out = proc.stdout + proc.stderr
        assert proc.returncode == 1, out
        assert 'bad robot description' in out and match in out, out


def test_plant_reports_a_joint_near_its_position_limit(ctx, tmp_path):
    q0 = list(load_robot('panda').q_ini)
    q0[3] = -0.08                    # panda_joint4's upper limit is -0.0698 rad
    plant = PlantNode(context=ctx, cli_args=_params(tmp_path, 'kinematic_plant', [
        'robot: panda', f'q0: {q0}']))
    listen = Listener(ctx)
    ex = make_executor(ctx)
    for n in (plant, listen.node):
        ex.add_node(n)
    try:
        assert spin_until(ex, lambda: any('position limit' in s.message
                                          for s in listen.diagnostics), 10.0)
        status = [s for s in listen.diagnostics if 'position limit' in s.message][-1]
        assert status.level == status.WARN and 'panda_joint4' in status.message
        assert {kv.key: kv.value for kv in status.values}['near_position_limit'] == \
            'panda_joint4'
    finally:
        ex.shutdown()
        plant.destroy_node()
        listen.node.destroy_node()


@pytest.mark.parametrize('behaviour', ['stop', 'fault'])
def test_plant_joint_at_its_limit_stops_or_faults(ctx, tmp_path, behaviour):
    """joint_limit_behaviour: stop holds the joint at its limit (WARN); fault stops the arm
    and ignores every later command (ERROR), as a Franka reflex does."""
    robot = load_robot('panda')
    q0 = list(robot.q_ini)
    q0[3] = -0.1                    # panda_joint4's upper limit is -0.0698 rad
    plant = PlantNode(context=ctx, cli_args=_params(tmp_path, 'kinematic_plant', [
        'robot: panda', f'q0: {q0}', f'joint_limit_behaviour: {behaviour}']))
    listen = Listener(ctx)
    pub = listen.node.create_publisher(Float64MultiArray, 'joint_velocity_commands', 10)
    ex = make_executor(ctx)
    for n in (plant, listen.node):
        ex.add_node(n)
    command = [Float64MultiArray(data=[0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0])]   # joint 4 up
    listen.node.create_timer(0.01, lambda: pub.publish(command[0]))
    try:
        assert spin_until(ex, lambda: any('at a position limit' in s.message or 'reflex' in
                                          s.message for s in listen.diagnostics), 20.0)
        assert plant.q[3] == robot.q_max[3]           # held exactly at the limit
        status = [s for s in listen.diagnostics if 'limit' in s.message][-1]
        values = {kv.key: kv.value for kv in status.values}
        if behaviour == 'stop':
            assert status.level == status.WARN and 'panda_joint4' in status.message
            assert values['at_position_limit'] == 'panda_joint4'
            assert not plant.limit_fault
        else:
            assert status.level == status.ERROR and 'reflex' in status.message
            assert 'panda_joint4' in values['joint_limit_fault']
            command[0] = Float64MultiArray(data=[0.0, 0.0, 0.0, -0.5, 0.0, 0.0, 0.0])
            seen = len(listen.joint_states)
            assert spin_until(ex, lambda: len(listen.joint_states) > seen + 50, 20.0)
            assert plant.q[3] == robot.q_max[3]       # commands ignored after the fault
    finally:
        ex.shutdown()
        plant.destroy_node()
        listen.node.destroy_node()


def test_the_controller_process_logs_the_structure_at_start_up(installed, tmp_path):  # noqa: F811
    """The installed controller on a description file: the structure line, then SIGINT, 0."""
    arm_file = tmp_path / 'xy_arm.yaml'
    arm_file.write_text(XY_ARM)
    args = _params(tmp_path, 'adaptive_tracker', [f'robot: {arm_file}', 'path_size: 0.1'])
    proc = subprocess.Popen(demo.node_command('controller') + args, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines = []
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            ready, _, _ = select.select([proc.stdout], [], [], 1.0)
            if ready:
                line = proc.stdout.readline()
                if not line:
                    break
                lines.append(line)
                if 'structure:' in line:
                    break
        text = ''.join(lines)
        assert 'robot xy_arm' in text and 'structure: unobservable (held at nominal): d1' in \
            text, text
        assert 'joint_names, a_nominal, q_ini from the robot description' in text, text
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30.0) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
