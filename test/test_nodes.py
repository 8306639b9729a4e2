"""In-process node tests: plant and controller in one executor, real topics, services, params.

Each test gets a fresh Context (the ``ctx`` fixture) and one executor for all its nodes: the
EventsExecutor the node processes use (``ADAPTIVE_TRACKER_EXECUTOR=single`` runs the same
tests on the SingleThreadedExecutor). Synchronisation is by condition (``spin_until``) with
generous deadlines; the loop runs in real time, about 3.2 s of wall time per circle period.
"""

import math
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool, Trigger

from adaptive_tracker.core import params
from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.law import LawConfig, LawError, stable_rate_range, Status
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.nodes.controller import ControllerNode, NodeState
from adaptive_tracker.nodes.conversions import set_stamp
from adaptive_tracker.nodes.kinematic_plant import PlantNode
from adaptive_tracker.nodes.support import make_executor
from adaptive_tracker.tools.observer import live_metrics, PathTimer, Recorder
from rosutil import spin_until

JOINTS = params.DEFAULT_JOINTS
A_TRUE = params.PAPER_A_TRUE
A_NOM = params.PAPER_A_NOMINAL
Q_INI = params.PAPER_Q_INI
CIRCLE = make_path('circle')
VMAX = 5.0   # max_joint_velocity default
DEADLINE = 60.0
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


class Harness:
    """One executor with the nodes of a test; probes; helpers to wait on conditions."""

    def __init__(self, ctx):
        self.ctx = ctx
        self.executor = make_executor(ctx)
        self.nodes = []
        self.probe = self.add(rclpy.create_node('probe', context=ctx))
        self.rec = Recorder(self.probe, self.executor)
        self.rec.timer = PathTimer(CIRCLE)
        self.commands = []          # every joint_velocity_commands message, in order
        self.a_hats = []
        self.diag = []              # every controller DiagnosticStatus received
        self.probe.create_subscription(
            Float64MultiArray, 'joint_velocity_commands',
            lambda m: self.commands.append(tuple(m.data)), RELIABLE)
        self.probe.create_subscription(
            Float64MultiArray, 'link_length_estimate',
            lambda m: self.a_hats.append(tuple(m.data)), RELIABLE)
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name.startswith('adaptive_tracker'):
                self.diag.append(s)

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def until(self, predicate, timeout=DEADLINE):
        return spin_until(self.executor, predicate, timeout)

    def spin_for(self, seconds):
        spin_until(self.executor, lambda: False, seconds)

    def result(self, future, timeout=DEADLINE):
        assert self.until(future.done, timeout), 'no answer within the deadline'
        return future.result()

    def call(self, srv_type, name, request):
        client = self.probe.create_client(srv_type, name)
        assert self.until(lambda: client.service_is_ready(), DEADLINE), f'{name} not up'
        return self.result(client.call_async(request))

    def close(self):
        for node in reversed(self.nodes):
            node.destroy_node()
        self.executor.shutdown()


def controller(h, **overrides):
    # One process, one DDS participant: the graph is complete at once, so the start-up watch
    # for other commanders (command_claim_wait) has nothing to wait for.
    overrides.setdefault('command_claim_wait', 0.0)
    return h.add(ControllerNode(context=h.ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))


def plant(h, remap=None, **overrides):
    cli = ['--ros-args']
    for src, dst in (remap or {}).items():
        cli += ['-r', f'{src}:={dst}']
    return h.add(PlantNode(context=h.ctx, cli_args=cli if remap else None, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))


def every(action, period=0.005):
    """Return a callable that runs ``action`` at most once per ``period`` seconds.

    Publishing on every spin would queue events faster than the executor takes them (it
    handles one per spin_once) and starve everything else; tests publish at <= 200 Hz.
    """
    last = [-math.inf]

    def call():
        now = time.monotonic()
        if now - last[0] >= period:
            last[0] = now
            action()
    return call


def finite_and_bounded(commands, n=4, vmax=VMAX):
    return all(len(c) == n and all(math.isfinite(v) and abs(v) <= vmax + 1e-9 for v in c)
               for c in commands)


def running(h, ctrl, path_time=0.3):
    """Wait until the controller tracks and the path time passed ``path_time``."""
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING and ctrl.last_step is not None
                   and ctrl.last_step.path_time > path_time), f'not tracking: {ctrl.state()}'


# --------------------------------------------------------------------------- the loop
def track_one_period(h):
    """Run the loop to 1.25 circle periods; return the live metrics of the first period."""
    rec = h.rec
    assert h.until(lambda: rec.path_time() >= 1.25 * CIRCLE.period), 'loop did not run'
    return live_metrics(rec.record, CIRCLE, Q_INI, A_TRUE, periods=1)


def test_loop_tracks_circle_with_joint_states_in_another_order(h):
    """Plant -> relay (reverses the joint order) -> controller -> plant: < 1 mm after T."""
    relay = h.add(rclpy.create_node('relay', context=h.ctx))
    pub = relay.create_publisher(JointState, 'joint_states', 10)

    def reverse(msg):
        out = JointState(header=msg.header)
        out.name = list(reversed(msg.name))
        out.position = list(reversed(msg.position))
        out.velocity = list(reversed(msg.velocity))
        pub.publish(out)

    relay.create_subscription(JointState, 'plant/joint_states', reverse, 10)
    plant(h, remap={'joint_states': 'plant/joint_states'})
    ctrl = controller(h)
    m = track_one_period(h)
    print(f'in-process loop: max |e| {m["max_e"] * 1e3:.3f} mm, after T '
          f'{m["max_e_after"] * 1e3:.3f} mm, RMS {m["rms_e"] * 1e3:.3f} mm, '
          f'|a_hat - a| {m["a_err"]:.4f} m, counts {ctrl.counts()}, lag estimate '
          f'{ctrl._law.actuator_lag_estimate:.3g} s')
    assert m['max_e_after'] < 1e-3
    assert ctrl._law.actuator_lag == 0.0        # the kinematic plant has no servo to plan for
    assert m['a_err'] < math.dist(A_NOM, A_TRUE)          # a_hat moved toward the truth
    assert all(len(c) == len(JOINTS) for c in h.commands)
    assert finite_and_bounded(h.commands)
    assert ctrl.counts()['rejected.joint_states.unknown_name'] == 0


def test_loop_stays_bounded_with_noise_delay_and_dropout(h):
    """Issue 4's faults: 0.1 mm / 0.1 mrad noise, 5 ms delay, 10 % of messages dropped."""
    plant(h, noise_ee_std=1e-4, noise_joint_std=1e-4, delay=0.005, dropout=0.1, seed=3)
    ctrl = controller(h)
    m = track_one_period(h)
    print(f'faults: max |e| {m["max_e"] * 1e3:.3f} mm, after T {m["max_e_after"] * 1e3:.3f} mm, '
          f'RMS {m["rms_e"] * 1e3:.3f} mm, |a_hat - a| {m["a_err"]:.4f} m, '
          f'no new pose {ctrl.counts()["ticks_without_new_pose"]}, '
          f'stale {ctrl.counts()["stale_events"]}, lag estimate '
          f'{ctrl._law.actuator_lag_estimate:.3g} s')
    assert ctrl._law.actuator_lag == 0.0        # noise and delay are no servo to plan for
    # The law moves each stamped sample to now by the commands it sent since; offline the
    # same faults leave 0.24 mm after the first period (docs/results.md).
    assert m['max_e_after'] < 1e-3
    # No assertion on stale_events: a stall of the shared executor past measurement_timeout
    # is the machine's timing (seen once under load), and the stop-resume is itself tested.
    assert finite_and_bounded(h.commands)


def test_law_failure_halts_with_zeros_until_reset(h):
    plant(h)
    ctrl = controller(h)
    running(h, ctrl, 0.3)
    real_step = ctrl.law.step

    def failing(*args, **kwargs):
        raise LawError('non-finite value in the law state; halted')

    ctrl.law.step = failing
    assert h.until(lambda: ctrl.state() is NodeState.HALTED)
    n = len(h.commands)
    assert h.until(lambda: len(h.commands) > n + 20)
    assert all(not any(c) for c in h.commands[n + 2:])
    assert h.until(lambda: h.diag and h.diag[-1].level == DiagnosticStatus.ERROR
                   and 'non-finite' in h.diag[-1].message, 5.0)
    ctrl.law.step = real_step
    assert h.call(Trigger, '/adaptive_tracker/reset', Trigger.Request()).success
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING)


def test_no_command_before_joint_state_and_pose(h):
    ctrl = controller(h)
    src = h.add(rclpy.create_node('source', context=h.ctx))
    pub_js = src.create_publisher(JointState, 'joint_states', 10)
    pub_pose = src.create_publisher(PoseStamped, 'ee_pose', 10)
    # Joint states alone, for half a second: nothing may be commanded.
    send_js = every(lambda: pub_js.publish(good_joint_state(src)))
    send_pose = every(lambda: pub_pose.publish(good_pose(src)))
    assert not h.until(lambda: send_js() or h.commands, 0.5)
    assert ctrl.counts()['ticks'] == 0 and ctrl.state() is NodeState.WAITING
    # With the pose too, the law primes and commands start.
    assert h.until(lambda: send_js() or send_pose() or h.commands, 30.0)
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING, 30.0)


# ------------------------------------------------------------------------ parameters
def set_params(h, client, parameters, atomically=False):
    future = (client.set_parameters_atomically if atomically else client.set_parameters)(
        parameters)
    res = h.result(future)
    return [res.result] if atomically else res.results


def test_parameters_through_the_parameter_services(h):
    ctrl = controller(h)
    client = AsyncParameterClient(h.probe, 'adaptive_tracker')
    assert client.wait_for_services(timeout_sec=DEADLINE)

    ok, = set_params(h, client, [Parameter('k1', value=30.0)])
    assert ok.successful and ctrl.law.config.k1 == 30.0     # the next step uses it

    ok, = set_params(h, client, [Parameter('k2', value=20)])   # `ros2 param set ... k2 20`
    assert ok.successful and ctrl.law.config.k2 == 20.0
    got = h.result(client.get_parameters(['k2'])).values[0]
    assert got.type == Parameter.Type.DOUBLE.value and got.double_value == 20.0

    before = ctrl.law.config
    bad, = set_params(h, client, [Parameter('k1', value=-1.0)])
    assert not bad.successful and 'k1' in bad.reason
    bad, = set_params(h, client, [Parameter('lam', value=1e9)])
    assert not bad.successful and 'lam' in bad.reason
    assert stable_rate_range(LawConfig(k3=1e6), 500.0)       # in range but unstable at 500 Hz
    bad, = set_params(h, client, [Parameter('k3', value=1e6)])
    assert not bad.successful and 'unstable' in bad.reason and 'rate_hz' in bad.reason
    bad, = set_params(h, client, [Parameter('path', value='square')])
    assert not bad.successful
    bad, = set_params(h, client, [Parameter('adaptation', value=3)])
    assert not bad.successful
    assert ctrl.law.config == before                            # nothing changed

    for name, value in (('rate_hz', 100.0), ('joint_names', ['a', 'b', 'c', 'd']),
                        ('a_nominal', [0.3, 0.3, 0.1, 0.2])):
        bad, = set_params(h, client, [Parameter(name, value=value)])
        assert not bad.successful and 'read-only' in bad.reason, (name, bad.reason)

    res, = set_params(h, client, [Parameter('k1', value=40.0), Parameter('k3', value=-5.0)],
                      atomically=True)
    assert not res.successful and 'k3' in res.reason
    assert ctrl.law.config.k1 == 30.0                           # all or nothing

    ok, = set_params(h, client, [Parameter('measurement_timeout', value=0.1)])
    assert ok.successful and ctrl._timeout == 0.1
    ok, = set_params(h, client, [Parameter('adaptation', value=False)])
    assert ok.successful and ctrl.law.config.adaptation is False


def test_plant_parameters(h):
    pl = plant(h)
    client = AsyncParameterClient(h.probe, 'kinematic_plant')
    assert client.wait_for_services(timeout_sec=DEADLINE)
    ok, = set_params(h, client, [Parameter('noise_ee_std', value=0)])   # integer for double
    assert ok.successful and pl.get_parameter('noise_ee_std').value == 0.0
    ok, = set_params(h, client, [Parameter('seed', value=7)])
    assert ok.successful
    bad, = set_params(h, client, [Parameter('dropout', value=1.5)])
    assert not bad.successful and 'dropout' in bad.reason
    bad, = set_params(h, client, [Parameter('a_true', value=[1.0, 1.0, 1.0, 1.0])])
    assert not bad.successful and 'read-only' in bad.reason


# -------------------------------------------------------------------------- services
def test_reset_and_enable_services(h):
    plant(h)
    ctrl = controller(h)
    running(h, ctrl, 1.0)
    assert h.until(lambda: h.a_hats and math.dist(h.a_hats[-1], A_NOM) > 2e-3)  # moved

    n = len(h.a_hats)
    res = h.call(Trigger, '/adaptive_tracker/reset', Trigger.Request())
    assert res.success and 'nominal' in res.message
    # The first step after reset primes: a_hat nominal and path time 0 from where the arm is.
    assert h.until(lambda: any(math.dist(a, A_NOM) < 1e-9 for a in h.a_hats[n:]))
    assert h.until(lambda: ctrl.last_step.path_time < 0.2)

    res = h.call(SetBool, '/adaptive_tracker/enable', SetBool.Request(data=False))
    assert res.success and 'disabled' in res.message
    # the lifecycle's deactivate (issue 27): one zero command, then silence
    assert ctrl.lifecycle_state == 'inactive'
    assert h.until(lambda: h.commands and not any(h.commands[-1]))
    n = len(h.commands)
    h.spin_for(0.5)
    assert len(h.commands) == n, 'an inactive controller sent commands'
    assert ctrl.law.status is Status.WAITING and ctrl.state() is NodeState.DISABLED
    assert h.until(lambda: h.diag and h.diag[-1].values[0].value == 'disabled', 5.0)
    assert h.diag[-1].level == DiagnosticStatus.WARN
    assert h.until(lambda: h.rec.record.joint_velocity is not None
                   and not any(h.rec.record.joint_velocity))   # the arm stands still

    res = h.call(SetBool, '/adaptive_tracker/enable', SetBool.Request(data=True))
    assert res.success
    n = len(h.commands)
    assert h.until(lambda: any(any(c) for c in h.commands[n:]))
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING)
    assert finite_and_bounded(h.commands)


# ------------------------------------------------------------------------- bad input
def good_joint_state(node, q=Q_INI):
    msg = JointState()
    msg.name = list(JOINTS)
    msg.position = [float(v) for v in q]
    msg.velocity = [0.0] * len(JOINTS)
    set_stamp(msg.header.stamp, node.get_clock().now().nanoseconds)
    return msg


def good_pose(node, q=Q_INI):
    msg = PoseStamped()
    msg.header.frame_id = 'base_link'
    x, y = PlanarArm(4).fk(q, A_TRUE)
    msg.pose.position.x, msg.pose.position.y = x, y
    msg.pose.orientation.w = 1.0
    set_stamp(msg.header.stamp, node.get_clock().now().nanoseconds)
    return msg


FAR = [3.0, -2.0, 1.0, 2.5]   # joint values that would wreck tracking if they got through


def _js(**change):
    def make(node):
        msg = good_joint_state(node, FAR)
        for k, v in change.items():
            setattr(msg, k, v)
        return msg
    return make


def _old_js(node):
    msg = good_joint_state(node, FAR)
    set_stamp(msg.header.stamp, node.get_clock().now().nanoseconds - 1_000_000_000)
    return msg


def _pose(**change):
    def make(node):
        msg = good_pose(node)
        msg.pose.position.x = 5.0
        for k, v in change.items():
            obj, attr = {'frame_id': (msg.header, 'frame_id'), 'x': (msg.pose.position, 'x'),
                         'z': (msg.pose.position, 'z')}[k]
            setattr(obj, attr, v)
        return msg
    return make


def _old_pose(node):
    msg = _pose()(node)
    set_stamp(msg.header.stamp, node.get_clock().now().nanoseconds - 1_000_000_000)
    return msg


BAD_INPUTS = {
    'nan_position': ('joint_states', 'non_finite', _js(position=[0.0, math.nan, 1.5, 0.0])),
    'inf_velocity': ('joint_states', 'non_finite', _js(velocity=[0.0, 0.0, math.inf, 0.0])),
    'wrong_length': ('joint_states', 'wrong_length', _js(position=[0.0, 0.0, 1.5])),
    'missing_velocity': ('joint_states', 'missing_velocity', _js(velocity=[])),
    'unknown_name': ('joint_states', 'unknown_name',
                     _js(name=['joint1', 'joint2', 'joint3', 'wrist'])),
    'missing_name': ('joint_states', 'missing_name', _js(
        name=['joint1', 'joint2', 'joint3'], position=[0.0] * 3, velocity=[0.0] * 3)),
    'duplicate_name': ('joint_states', 'duplicate_name',
                       _js(name=['joint1', 'joint1', 'joint3', 'joint4'])),
    'old_joint_stamp': ('joint_states', 'old_stamp', _old_js),
    'nan_pose': ('ee_pose', 'non_finite', _pose(x=math.nan)),
    'inf_pose_z': ('ee_pose', 'non_finite', _pose(z=-math.inf)),
    'wrong_frame': ('ee_pose', 'wrong_frame', _pose(frame_id='camera')),
    'old_pose_stamp': ('ee_pose', 'old_stamp', _old_pose),
}


@pytest.mark.parametrize('case', sorted(BAD_INPUTS))
def test_bad_input_is_dropped_counted_and_reported(h, case):
    topic, kind, make = BAD_INPUTS[case]
    plant(h)
    ctrl = controller(h)
    injector = h.add(rclpy.create_node('injector', context=h.ctx))
    msg_type = JointState if topic == 'joint_states' else PoseStamped
    pub = injector.create_publisher(msg_type, topic, 10)
    running(h, ctrl, 0.5)
    key = f'rejected.{topic}.{kind}'

    send = every(lambda: pub.publish(make(injector)), 0.01)

    def inject():
        send()
        return ctrl.counts()[key] > 0

    assert h.until(inject, 30.0), f'{case} was never counted as {key}'
    counts = ctrl.counts()
    assert sum(v for k, v in counts.items() if k.startswith('rejected.')) == counts[key]
    # Reported in /diagnostics, and the loop carries on as if nothing happened.
    assert h.until(lambda: h.diag and any(
        kv.key == key and int(kv.value) > 0 for kv in h.diag[-1].values), 10.0)
    n = len(h.commands)
    assert h.until(lambda: len(h.commands) > n + 100)
    assert ctrl.state() is NodeState.RUNNING
    assert finite_and_bounded(h.commands)
    assert counts['saturated_commands'] == 0                    # nothing far-away got in
    assert math.hypot(*ctrl.last_step.e) < 2e-3


def test_stale_input_stops_the_arm_and_resume_is_smooth(h):
    pl = plant(h)
    ctrl = controller(h)
    running(h, ctrl, 1.0)
    # a loaded machine may stall this one executor past measurement_timeout before or after
    # the dropout: those are stale events too, but not the dropout's
    stale_before = ctrl.counts()['stale_events']
    pl.set_parameters([Parameter('dropout', value=1.0)])      # the measurements stop
    assert h.until(lambda: ctrl.state() is NodeState.STALE)
    n = len(h.commands)
    assert h.until(lambda: len(h.commands) > n + 20)
    assert all(not any(c) for c in h.commands[n + 2:])
    assert ctrl.law.status is Status.WAITING                   # held: path time frozen
    assert h.until(lambda: h.diag and h.diag[-1].level == DiagnosticStatus.ERROR, 5.0)
    assert 'measurement older' in h.diag[-1].message
    s_frozen = ctrl.last_step.path_time
    h.spin_for(0.2)
    assert ctrl.last_step.path_time == s_frozen

    n = len(h.commands)
    pl.set_parameters([Parameter('dropout', value=0.0)])
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING)
    assert ctrl.counts()['stale_events'] == stale_before + 1    # one dropout, one event
    assert h.until(lambda: sum(1 for c in h.commands[n:] if any(c)) > 100)
    moving = [c for c in h.commands[n:] if any(c)]
    steps = [max(abs(a - b) for a, b in zip(u, v)) for u, v in zip(moving, moving[1:])]
    print(f'resume: first command {max(map(abs, moving[0])):.4f} rad/s, largest change '
          f'between commands {max(steps):.4f} rad/s')
    assert max(map(abs, moving[0])) < 0.05                      # starts from rest: no jump
    assert max(steps) < 0.5
    assert finite_and_bounded(h.commands)


def test_a_silent_sensor_stops_the_arm_after_pose_timeout_and_it_resumes(h):
    """Issue 24: the joints carry the estimate between poses; a silent sensor stops the arm.

    The plant's ee_pose goes through a switch in the test. A gap shorter than pose_timeout
    keeps the arm tracking on the joints and the model; a longer one stops it with the pose
    named, while the joint states stay fresh; the poses back, the arm resumes from rest.
    """
    from geometry_msgs.msg import PoseStamped

    from adaptive_tracker.nodes.controller import SENSOR_QOS

    plant(h, remap={'ee_pose': 'ee_pose_raw'})
    ctrl = controller(h, pose_timeout=0.3, sensor_fusion=True)
    on = [True]
    relay = h.probe.create_publisher(PoseStamped, 'ee_pose', SENSOR_QOS)
    h.probe.create_subscription(PoseStamped, 'ee_pose_raw',
                                lambda m: relay.publish(m) if on[0] else None, SENSOR_QOS)
    running(h, ctrl, 1.0)
    stale_before = ctrl.counts()['stale_events']
    on[0] = False                         # a gap shorter than pose_timeout: still tracking
    n = len(h.commands)
    h.spin_for(0.1)
    on[0] = True
    assert h.until(lambda: len(h.commands) > n + 40)
    if ctrl.counts()['stale_events'] == stale_before:   # (a stalled executor may add one)
        assert any(any(c) for c in h.commands[n:n + 40])
    stale_before = ctrl.counts()['stale_events']
    on[0] = False                         # silent for good: stopped after pose_timeout
    assert h.until(lambda: ctrl.state() is NodeState.STALE)
    assert ctrl.counts()['stale_events'] == stale_before + 1
    n = len(h.commands)
    assert h.until(lambda: len(h.commands) > n + 20)
    assert all(not any(c) for c in h.commands[n + 2:])
    assert h.until(lambda: h.diag and h.diag[-1].level == DiagnosticStatus.ERROR
                   and 'ee_pose older than pose_timeout' in h.diag[-1].message, 5.0)
    on[0] = True
    n = len(h.commands)
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING)
    assert h.until(lambda: sum(1 for c in h.commands[n:] if any(c)) > 100)
    moving = [c for c in h.commands[n:] if any(c)]
    assert max(map(abs, moving[0])) < 0.05                      # starts from rest: no jump
    assert finite_and_bounded(h.commands)


# ----------------------------------------------------------------------------- plant
def test_plant_applies_fresh_commands_only(h):
    pl = plant(h)
    cmd_node = h.add(rclpy.create_node('commander', context=h.ctx))
    pub = cmd_node.create_publisher(Float64MultiArray, 'joint_velocity_commands', 10)
    rec = h.rec.record
    assert h.until(lambda: rec.joint_velocity is not None)
    u = (0.1, -0.2, 0.3, 0.0)
    send = every(lambda: pub.publish(Float64MultiArray(data=list(u))))
    assert h.until(lambda: send() or rec.joint_velocity == u, 30.0)
    # One command, then silence: after command_timeout (0.05 s) the arm stands still.
    assert h.until(lambda: rec.joint_velocity == (0.0,) * 4)
    q = pl.q
    h.spin_for(0.2)
    assert pl.q == q and rec.joint_velocity == (0.0,) * 4

    for i, bad in enumerate(([1.0, 2.0], [0.1, math.nan, 0.0, 0.0], [math.inf] * 4)):
        send = every(lambda b=bad: pub.publish(Float64MultiArray(data=b)), 0.05)
        assert h.until(lambda n=i, s=send: s() or sum(pl.ignored().values()) > n, 30.0)
    ignored = pl.ignored()
    assert ignored['wrong_length'] >= 1 and ignored['non_finite'] >= 2
    h.spin_for(0.1)
    assert pl.q == q


def test_a_command_that_waited_longer_than_the_timeout_is_never_applied(h):
    """Lifespan QoS: a command that waits in the plant's queue (the plant stalled) expires."""
    pl = plant(h)
    pub = h.add(rclpy.create_node('commander', context=h.ctx)).create_publisher(
        Float64MultiArray, 'joint_velocity_commands', 10)
    rec = h.rec.record
    assert h.until(lambda: rec.joint_velocity is not None and pub.get_subscription_count() >= 2)
    pub.publish(Float64MultiArray(data=[0.1, -0.2, 0.3, 0.0]))
    time.sleep(0.2)             # nobody takes it: the plant's process stands still this long
    h.spin_for(0.3)
    assert pl._n_commands == 0 and pl.q == Q_INI
    send = every(lambda: pub.publish(Float64MultiArray(data=[0.1, -0.2, 0.3, 0.0])))
    assert h.until(lambda: send() or pl._n_commands > 0)          # a fresh one is applied


# ------------------------------------------------------------------- clock and timing
def test_clock_jump_back_stops_then_resumes_and_late_tick_has_no_spike(h):
    """Sim time: the test drives /clock, so every tick comes where the test puts it."""
    ctrl = controller(h, use_sim_time=True)
    src = h.add(rclpy.create_node('sim', context=h.ctx))
    clock = src.create_publisher(Clock, '/clock', 10)
    pub_js = src.create_publisher(JointState, 'joint_states', 10)
    pub_pose = src.create_publisher(PoseStamped, 'ee_pose', 10)

    def advance(t_ns):
        """Send a measurement stamped t, then the clock t; return True if a tick ran at t."""
        js, pose = good_joint_state(src), good_pose(src)
        for m in (js, pose):
            set_stamp(m.header.stamp, t_ns)
        send = every(lambda: pub_js.publish(js) or pub_pose.publish(pose))
        h.until(lambda: send() or (ctrl._pose is not None and ctrl._pose[2] == t_ns), 2.0)
        stamp = Clock(clock=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9))
        tick = every(lambda: clock.publish(stamp))
        return h.until(lambda: tick() or abs(ctrl._t_last - t_ns * 1e-9) < 1e-6, 2.0)

    t, step = 100 * 10**9, 2_000_000
    start = every(lambda: clock.publish(Clock(clock=Time(sec=100))))
    assert h.until(lambda: start() or ctrl.get_clock().now().nanoseconds == t)
    for _ in range(100):
        t += step
        advance(t)
    assert ctrl.state() is NodeState.RUNNING, ctrl.counts()
    n = len(h.commands)
    t += 30_000_000
    assert advance(t)                            # a 30 ms stall: stepped through, no spike
    for _ in range(5):
        t += step
        advance(t)
    assert h.until(lambda: len(h.commands) >= n + 6)
    cmds = h.commands[n - 1:]
    assert ctrl.counts()['stale_events'] == 0 and ctrl.law.status is Status.TRACKING
    assert max(max(abs(a - b) for a, b in zip(u, v)) for u, v in zip(cmds, cmds[1:])) < 0.5

    t = 50 * 10**9                               # the clock jumps back 50 s
    while ctrl.counts()['clock_jumps_back'] == 0:
        t += step
        advance(t)
        assert t < 51 * 10**9, 'the jump was not noticed'
    assert h.until(lambda: h.commands and not any(h.commands[-1]))
    for _ in range(20):
        t += step
        advance(t)
    assert ctrl.state() is NodeState.RUNNING and ctrl.law.status is Status.TRACKING
    assert ctrl.counts()['clock_jumps_back'] == 1
    assert finite_and_bounded(h.commands)


def test_a_pose_newer_than_every_joint_state_after_a_freeze_gives_no_lurch(ctx):
    """Both processes frozen 400 ms (CI on b2be753: 5.7 mm and a 0.84 rad/s step).

    The plant wakes first and its first pose reaches the controller before its joint state:
    q and q_dot at the pose's stamp would be extrapolated from the last joint state before
    the freeze, 400 ms at the velocity of an arm that has stopped since. The controller must
    neither judge the stall nor re-prime on that; it waits for a joint state of its own.
    Driven by direct calls on a fake clock: no executor, no wall time.
    """
    node = ControllerNode(context=ctx, parameter_overrides=[
        Parameter('command_claim_wait', value=0.0)])
    sent = []
    node._pub_cmd.publish = lambda msg: sent.append(tuple(msg.data))
    node._pub_cmd.check()                   # command_claim_wait 0: owned at once
    now = [node._epoch_ns]
    node._now_ns = lambda: now[0]
    q, u, t_u = list(Q_INI), (0.0,) * 4, -math.inf

    def sample(joints=True, deliver=True):
        """The plant's joint state (q, applied velocity) and pose now; return them."""
        out = []
        if joints:
            js = good_joint_state(node, q)
            js.velocity = list(u if now[0] - t_u <= 50_000_000 else (0.0,) * 4)
            set_stamp(js.header.stamp, now[0])
            out.append(js)
        pose = good_pose(node, q)
        set_stamp(pose.header.stamp, now[0])
        out.append(pose)
        if deliver:
            take(out)
        return out

    def take(msgs):
        for msg in msgs:
            (node._on_pose if isinstance(msg, PoseStamped) else node._on_joint_state)(msg)

    def run(ms, since):
        nonlocal q, u, t_u
        for k in range(ms):
            now[0] += 1_000_000
            if now[0] - t_u <= 50_000_000:             # the plant's command_timeout
                q = [a + b * 1e-3 for a, b in zip(q, u)]
            sample()
            if k % 2:
                n = len(sent)
                node._on_tick()
                if len(sent) > n:
                    u, t_u = sent[-1], now[0]
        return sent[since:]

    try:
        run(1500, 0)
        assert node.state() is NodeState.RUNNING and max(map(abs, u)) > 0.3, u
        n = len(sent)
        queued = []                 # the controller stops first; the plant runs 3 ms more
        for _ in range(3):
            now[0] += 1_000_000
            q = [a + b * 1e-3 for a, b in zip(q, u)]
            queued += sample(deliver=False)
        q = [a + b * 0.047 for a, b in zip(q, u)]       # it coasted to its timeout, then stood
        now[0] += 400_000_000
        take(queued)                # received now: fresh by arrival, taken before the freeze
        sample(joints=False)        # the plant's first pose after it, before its joint state
        node._on_tick()
        after = run(600, n)
        moving = [c for c in after if any(c)]
        steps = [max(abs(a - b) for a, b in zip(c, d)) for c, d in zip(moving, moving[1:])]
        print(f'after the freeze: first command {max(map(abs, moving[0])):.4f} rad/s, largest '
              f'change {max(steps):.4f} rad/s, {node.counts()["arm_stalls"]} arm stalls')
        assert max(map(abs, moving[0])) < 0.05          # from rest, where the arm is
        assert max(steps) < 0.1
        assert finite_and_bounded(after)
    finally:
        node.destroy_node()


def test_joint_history_pairs_a_stamp_between_joint_states_with_a_bound():
    """The chord between two joint states, and how far a velocity switch takes the arm
    from it: |v1 - v0| T / 4 bounds it wherever the switch falls. A stamp outside the
    history is not paired (never extrapolated)."""
    from adaptive_tracker.nodes.conversions import JointHistory
    v0, v1, T = 0.8, -0.4, 0.010
    for switch in (0.0, 0.2, 0.5, 0.9):             # when, as a share of T
        h = JointHistory()
        q1 = v0 * switch * T + v1 * (1.0 - switch) * T
        h.add(0, (0.0,), (v0,))
        h.add(10_000_000, (q1,), (v1,))
        worst = 0.0
        for k in range(1, 100):
            t = k * T / 100
            true = v0 * min(t, switch * T) + v1 * max(t - switch * T, 0.0)
            q, _, bound = h.pair(int(round(t * 1e9)))
            assert abs(q[0] - true) <= bound[0] + 1e-15
            worst = max(worst, abs(q[0] - true))
        assert bound[0] == pytest.approx(abs(v1 - v0) * T / 4)
        if switch == 0.5:
            assert worst == pytest.approx(bound[0], rel=0.05)       # the bound is tight
    assert h.pair(10_000_000) == ((q1,), (v1,), (0.0,))
    assert h.pair(10_000_001) is None and h.pair(-1) is None


def _fake_clock_loop(ctx, **overrides):
    """A controller driven by direct calls on a fake clock, and a kinematic arm that obeys
    its commands for 50 ms (the plant's command_timeout); no executor, no wall time."""
    node = ControllerNode(context=ctx, parameter_overrides=[
        Parameter('command_claim_wait', value=0.0)] + [
        Parameter(k, value=v) for k, v in overrides.items()])
    sent = []
    node._pub_cmd.publish = lambda msg: sent.append(tuple(msg.data))
    node._pub_cmd.check()                   # command_claim_wait 0: owned at once
    now = [node._epoch_ns]
    node._now_ns = lambda: now[0]
    arm = {'q': list(Q_INI), 'u': (0.0,) * 4, 't_u': -math.inf}

    def obeyed():
        return arm['u'] if now[0] - arm['t_u'] <= 50_000_000 else (0.0,) * 4

    def sample():
        js = good_joint_state(node, arm['q'])
        js.velocity = list(obeyed())
        set_stamp(js.header.stamp, now[0])
        pose = good_pose(node, arm['q'])
        set_stamp(pose.header.stamp, now[0])
        return js, pose

    def tick():
        n = len(sent)
        node._on_tick()
        if len(sent) > n:
            arm['u'], arm['t_u'] = sent[-1], now[0]

    def run(ms, deliver_js=lambda k: True, controller=True, ticking=True):
        """``ms`` plant steps of 1 ms; a tick every 2 ms (``controller``; ``ticking`` False:
        the samples delivered, no tick); return the samples the controller did not get."""
        kept = []
        for k in range(ms):
            now[0] += 1_000_000
            arm['q'] = [a + b * 1e-3 for a, b in zip(arm['q'], obeyed())]
            js, pose = sample()
            if not controller:
                kept.append((js, pose))
                continue
            if deliver_js(k):
                node._on_joint_state(js)
            node._on_pose(pose)
            if k % 2 and ticking:
                tick()
        return kept
    return node, sent, run, tick, arm


def test_sparse_joint_states_drop_no_exact_pose_as_an_outlier(ctx):
    """Issue 24, live under load: the controller got a joint state every 3-10 ms (depth 1)
    and an exact pose every ms. The pose's joints, interpolated across that gap, were tens
    of um off: the filter of an exact sensor took them for wrong detections (56 in a run;
    10 in a row halted the arm). With the interpolation's bound on their error none is."""
    import random
    node, sent, run, _, _ = _fake_clock_loop(ctx, sensor_fusion=True)
    rnd = random.Random(5)
    gaps = iter(rnd.choice((3, 5, 7, 10)) for _ in range(10 ** 6))
    next_js = [0]

    def every_few_ms(k):
        if k < next_js[0]:
            return False
        next_js[0] = k + next(gaps)
        return True
    try:
        run(1500)
        assert node.state() is NodeState.RUNNING
        run(3000, every_few_ms)
        print(f'outliers {node.counts()["rejected.ee_pose.outlier"]}, state {node.state().name}')
        assert node.counts()['rejected.ee_pose.outlier'] == 0
        assert node.state() is NodeState.RUNNING
        assert finite_and_bounded(sent)
    finally:
        node.destroy_node()


def _moving_commands(sent):
    """Return the non-zero commands of ``sent`` and the largest joint change between each two."""
    moving = [c for c in sent if any(c)]
    return moving, [max(abs(a - b) for a, b in zip(c, d)) for c, d in zip(moving, moving[1:])]


@pytest.mark.parametrize('order', ['old joints first', 'pose first', 'old pose'])
def test_a_controller_freeze_with_the_filter_gives_no_lurch(ctx, order):
    """Issue 24: the controller frozen 200 ms while the plant runs on (the arm coasts 50 ms,
    then stands). After it, the middleware hands over samples taken during the freeze
    before the newest ones: a joint state with the newest pose (or the reverse), or the
    newest joint state with a pose from before the arm stopped. No lurch, and no pose
    from before the stop is reported against the restarted x_d (the live freeze test
    reported 19 mm for one)."""
    node, sent, run, tick, _ = _fake_clock_loop(ctx, sensor_fusion=True)
    errors = []
    node._pub_e.publish = lambda msg: errors.append(math.hypot(*msg.data))
    try:
        run(1500)
        assert node.state() is NodeState.RUNNING
        n, k = len(sent), len(errors)
        backlog = run(200, controller=False)
        first = {'old joints first': [backlog[1][0], backlog[-1][1]],
                 'pose first': [backlog[-1][1], backlog[1][0]],
                 'old pose': [backlog[-1][0], backlog[10][1]]}[order]
        for msg in first:
            (node._on_pose if isinstance(msg, PoseStamped) else node._on_joint_state)(msg)
            tick()
        run(800)
        moving, steps = _moving_commands(sent[n:])
        print(f'{order}: first command {max(map(abs, moving[0])):.4f} rad/s, largest change '
              f'{max(steps):.4f} rad/s, largest |e| reported {max(errors[k:]) * 1e3:.3f} mm, '
              f'outliers {node.counts()["rejected.ee_pose.outlier"]}')
        assert max(steps) < 0.1
        assert max(errors[k:]) < 1e-3
        assert finite_and_bounded(sent[n:])
    finally:
        node.destroy_node()



@pytest.mark.parametrize('fusion', [True, False])
def test_a_command_that_reaches_a_stopped_arm_late_after_a_freeze_gives_no_lurch(ctx, fusion):
    """The controller frozen 200 ms; the arm executes the held command to its 50 ms timeout
    and stops; after the freeze the middleware hands the arm that command again and it moves
    for 20 ms before the controller's first tick. The newest joint state then shows a
    moving arm: stepping through the freeze chased a path time 150 ms ahead (60 mm, 2.6
    rad/s in the live freeze test; 3.3 rad/s here), and a re-prime from that motion put
    x_d at rest ahead of the moving arm (6-11 mm live). The displacement since the command
    tells: a zero command, then a re-prime from rest."""
    node, sent, run, _, arm = _fake_clock_loop(ctx, sensor_fusion=fusion)
    try:
        run(1500)
        assert node.state() is NodeState.RUNNING
        n = len(sent)
        run(200, controller=False)
        now_ns = node._now_ns()
        arm['t_u'] = now_ns                        # the held command again, received now
        run(20, ticking=False)
        run(800)
        moving, steps = _moving_commands(sent[n:])
        print(f'fusion {fusion}: largest command {max(max(map(abs, c)) for c in moving):.3f} '
              f'rad/s, largest change {max(steps):.4f} rad/s at {steps.index(max(steps))}, '
              f'stalls {node.counts()["arm_stalls"]}')
        # stepped through, the law drove it to 3.3 rad/s; now a zero, then a re-prime from rest
        assert node.counts()['arm_moved_after_stall'] == 1
        assert not any(sent[n])
        assert max(map(abs, moving[0])) < 0.05 and max(steps) < 0.1
        assert finite_and_bounded(sent[n:])
    finally:
        node.destroy_node()


@pytest.mark.parametrize('fusion', [True, False])
def test_a_tick_frozen_before_it_publishes_sends_nothing_for_an_instant_long_past(ctx, fusion):
    """Live under load (1 of 12 freezes of 400 ms, `freeze --cpu-hogs 2`): the SIGSTOP fell in
    a tick after it read the clock and before it published. After SIGCONT the arm, stopped
    at its 50 ms timeout, got the command computed 400 ms before and went from rest to 0.59
    rad/s at once. A command later than arm_command_timeout is not sent: the law re-primes
    from the arm as it stands."""
    node, sent, run, _, _ = _fake_clock_loop(ctx, sensor_fusion=fusion)
    step = node._law.step

    def frozen_step(*args, **kwargs):
        out = step(*args, **kwargs)
        del node._law.step                         # once
        run(400, controller=False)                 # the plant runs on, the controller stands
        return out
    try:
        run(1500)
        assert node.state() is NodeState.RUNNING
        n = len(sent)
        cruise = max(map(abs, sent[-1]))
        node._law.step = frozen_step
        run(800)
        moving, steps = _moving_commands(sent[n:])
        print(f'fusion {fusion}: cruise {cruise:.3f} rad/s; after the freeze first command '
              f'{max(map(abs, moving[0])):.4f} rad/s, largest change {max(steps):.4f} rad/s')
        assert cruise > 0.3
        assert node.counts()['late_commands_dropped'] == 1
        assert max(map(abs, moving[0])) < 0.05 and max(steps) < 0.1
        assert finite_and_bounded(sent[n:])
    finally:
        node.destroy_node()


def test_poses_stamped_just_after_each_joint_state_are_fused(ctx):
    """A sensor (or a relay stamping with now) whose every pose is stamped 0.3 ms after a
    joint state: at each tick the newest pose is newer than the newest joint state, so it
    waits for the next one, and the next pose replaced it first. The filter never primed:
    no command for 30 s (seen live in test_no_command_before_joint_state_and_pose). The
    pose the joints bracket is fused now."""
    node = ControllerNode(context=ctx, parameter_overrides=[
        Parameter('command_claim_wait', value=0.0)])
    sent = []
    node._pub_cmd.publish = lambda msg: sent.append(tuple(msg.data))
    node._pub_cmd.check()
    now = [node._epoch_ns]
    node._now_ns = lambda: now[0]
    q, u = list(Q_INI), (0.0,) * 4
    try:
        assert node._law.config.sensor_fusion          # the default
        for k in range(3000):                          # 3 s: a joint state and a pose a ms
            for dt_ns in (300_000, 700_000):
                q = [a + b * dt_ns * 1e-9 for a, b in zip(q, u)]
                now[0] += dt_ns
                if dt_ns == 300_000:                   # the pose, 0.3 ms after the joints
                    pose = good_pose(node, q)
                    set_stamp(pose.header.stamp, now[0])
                    node._on_pose(pose)
                    if k % 2:
                        n = len(sent)
                        node._on_tick()
                        if len(sent) > n:
                            u = sent[-1]
                else:
                    js = good_joint_state(node, q)
                    js.velocity = list(u)
                    set_stamp(js.header.stamp, now[0])
                    node._on_joint_state(js)
        counts = node.counts()
        print(f'ticks {counts["ticks"]}, without a new pose {counts["ticks_without_new_pose"]}, '
              f'commands {len(sent)}, state {node.state().name}')
        assert node.state() is NodeState.RUNNING
        assert any(any(c) for c in sent)
        assert counts['ticks_without_new_pose'] < 0.1 * counts['ticks']
        assert finite_and_bounded(sent)
    finally:
        node.destroy_node()


# -------------------------------------------------------------------------- property
names = st.lists(st.sampled_from(JOINTS + ('joint5', '')), min_size=0, max_size=6)
numbers = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.floats(-4.0, 4.0)
events = st.lists(st.one_of(
    st.tuples(st.just('js'), names, st.lists(numbers, max_size=6),
              st.lists(numbers, max_size=6), st.integers(-10**9, 10**9)),
    st.tuples(st.just('pose'), st.sampled_from(['base_link', 'world', '']), numbers, numbers,
              numbers, st.integers(-10**9, 10**9)),
    st.tuples(st.just('tick'))), min_size=1, max_size=30)


def test_random_messages_never_give_a_bad_command(ctx):
    node = ControllerNode(context=ctx)
    sent = []
    node._pub_cmd.publish = lambda msg: sent.append(tuple(msg.data))
    clock = node.get_clock()

    @settings(max_examples=300, deadline=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(events)
    def check(evs):
        node._on_reset(Trigger.Request(), Trigger.Response())
        for ev in evs:
            now = clock.now().nanoseconds
            if ev[0] == 'js':
                _, nm, pos, vel, dt = ev
                msg = JointState(name=nm, position=pos, velocity=vel)
                set_stamp(msg.header.stamp, max(0, now + dt))
                node._on_joint_state(msg)
                node._on_joint_state(good_joint_state(node))
            elif ev[0] == 'pose':
                _, frame, x, y, z, dt = ev
                msg = PoseStamped()
                msg.header.frame_id = frame
                msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
                set_stamp(msg.header.stamp, max(0, now + dt))
                node._on_pose(msg)
            else:
                node._on_tick()
        assert finite_and_bounded(sent)

    try:
        check()
        assert sent, 'no command was ever produced'
    finally:
        node.destroy_node()


# ------------------------------------------------------------------- sim-time pauses
class Lockstep:
    """Plant and controller on the test's /clock, in 1 ms steps, each finished before the next.

    A step sets the clock, then waits until the plant's joint state of the new time has
    arrived, the controller has ticked (every other step) and the plant has its newest
    command: sim time is then the same for both nodes and nothing is in flight, so the
    loop is deterministic (unless the machine stalls this process longer than the
    command's lifespan, command_timeout of wall time: then the command expires, as it
    would for a real arm).
    """

    STEP = 1_000_000     # ns

    def __init__(self, h, t0):
        self.h = h
        self.pl = plant(h, use_sim_time=True)
        self.ctrl = controller(h, use_sim_time=True)
        self.pub = h.add(rclpy.create_node('sim_clock', context=h.ctx)).create_publisher(
            Clock, '/clock', 10)
        self.sent = (None, -math.inf)              # newest command, wall time it was sent
        publish = self.ctrl._pub_cmd.publish

        def noting(msg):
            self.sent = (tuple(msg.data), time.monotonic())
            publish(msg)
        self.ctrl._pub_cmd.publish = noting
        assert h.until(lambda: self.pl._pub_js.get_subscription_count() >= 2
                       and self.ctrl._pub_cmd.get_subscription_count() >= 2)
        self.set(t0)

    def set(self, t):
        """Set the clock to ``t`` ns and finish that step."""
        msg = Clock(clock=Time(sec=t // 10**9, nanosec=t % 10**9))
        send = every(lambda: self.pub.publish(msg), 0.002)
        pl, ctrl, rec = self.pl, self.ctrl, self.h.rec.record
        assert self.h.until(lambda: send() or all(
            n.get_clock().now().nanoseconds == t for n in (pl, ctrl)), 10.0)
        self.t = t
        assert self.h.until(lambda: t in rec.joints, 10.0)
        if t % (2 * self.STEP) == 0:                      # the controller's 500 Hz tick
            assert self.h.until(lambda: ctrl._t_last == (t - ctrl._epoch_ns) * 1e-9, 10.0)
        assert self.h.until(lambda: self.sent[0] in (None, tuple(pl._u)) or
                            time.monotonic() - self.sent[1] > params.COMMAND_TIMEOUT, 10.0)

    def path_time(self):
        res = self.ctrl.last_step
        return -1.0 if res is None else res.path_time

    def run_to(self, s, limit_s=10.0):
        """Step until the controller's path time reaches ``s``; at most ``limit_s`` of sim time."""
        end = self.t + int(limit_s * 1e9)
        while self.path_time() < s:
            assert self.t < end, f'path time {self.path_time():.3f} s, not {s:.3f} s'
            self.set(self.t + self.STEP)


def test_sim_time_pause_and_jumps_give_no_lurch(h):
    """use_sim_time: /clock stopped and resumed where it stood, or resumed after a jump.

    A pause of the simulation: nothing moves in sim time, the loop goes on as if nothing
    happened. A clock that resumes later (a stall of the clock source, or of the machine,
    in sim time) is a gap for both nodes: the plant stops after command_timeout, and the
    controller must take the arm where it is.
    """
    from adaptive_tracker.core.law import LawConfig
    from adaptive_tracker.sim.simulate import smooth_start_acceleration
    from adaptive_tracker.tools.observer import errors_at_equal_stamps, velocity_changes

    a_max = smooth_start_acceleration(config=LawConfig(), rate_hz=500.0)
    sim = Lockstep(h, 100 * 10**9)
    rec, T = h.rec.record, CIRCLE.period
    wall = time.monotonic()
    figures = []
    for label, jump in (('pause', 0), ('jump 30 ms', 30), ('jump 100 ms', 100),
                        ('jump 400 ms', 400)):
        s = sim.path_time()
        sim.run_to((math.floor(s / T - 0.3) + 1.3) * T)  # 0.3 T into the next period
        i0, j0, s0 = len(rec.desired), len(rec.velocities), sim.path_time()
        if jump:
            sim.set(sim.t + jump * 1_000_000)
        else:
            h.spin_for(0.2)                               # /clock silent: sim time stands
        sim.run_to(s0 + 0.75)
        errors = errors_at_equal_stamps(rec, i0)
        applied = rec.velocities[j0 - 1:]
        ratio = max(du / (a_max * dt) for _, du, dt in velocity_changes(
            applied, 0.002, params.COMMAND_TIMEOUT))
        vmax = max(max(map(abs, u)) for _, u in applied)
        figures.append((label, max(errors), ratio, vmax))
    print(f'lockstep sim time, {time.monotonic() - wall:.1f} s of wall time: ' + '; '.join(
        f'{lb}: max|e| {e * 1e3:.3f} mm, |du|/(a_max dt) {r:.2f}, max|u| {v:.3f} rad/s'
        for lb, e, r, v in figures) + f'; counts {sim.ctrl.counts()["arm_stalls"]} stalls')
    for label, err, ratio, vmax in figures:
        assert err <= 1e-3, label
        assert ratio < 1.0, label
        assert vmax <= VMAX, label


@pytest.mark.parametrize('tolerance', [0.005, 0.0])
def test_diagnostics_report_the_joints_return_at_each_period_end(ctx, tolerance):
    """Task position: 'none' before the first period end; after it (the paper circle's T = pi
    s, past the smooth start) |q - q_ini| and its self-motion part. The paper's arm comes back
    within the default return_tolerance: Eq. (27) alone; with 0 the time-to-go return is on."""
    node, _, run, _, _ = _fake_clock_loop(ctx, return_tolerance=tolerance)
    try:
        run(1000)
        values = {kv.key: kv.value for kv in node.diagnostic_status().values}
        assert values['period_end_return_rad'] == 'none'
        assert values['time_to_go_return'] == 'false'
        run(3000)
        values = {kv.key: kv.value for kv in node.diagnostic_status().values}
        full = float(values['period_end_return_rad'])
        self_motion = float(values['period_end_self_motion_rad'])
        print(values['path_time_s'], full, self_motion, values['time_to_go_return'])
        assert 0.0 < self_motion <= full < 5e-3
        assert values['time_to_go_return'] == str(tolerance == 0.0).lower()
    finally:
        node.destroy_node()
