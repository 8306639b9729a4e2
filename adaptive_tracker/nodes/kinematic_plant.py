"""Node ``kinematic_plant``: a simulated arm that integrates joint velocity commands.

The arm is ``robot`` (or ``robot_description``; core/robots.py), kinematic, q_dot = u, with
its true offsets (``true_offsets``, or ``a_true`` for the planar arm) and an unknown
``tool`` along the tip z axis, starting at ``q0`` (default: the robot's home pose).
The newest ``joint_velocity_commands`` (std_msgs/Float64MultiArray, in ``joint_names``
order) acts from the moment it arrives until the next one, or until it is older than
``command_timeout``: then the arm stops (a dead controller cannot drive it). A command from
before or during a stall of this process never moves the arm: the middleware drops one
older than that (lifespan QoS, from the ``command_timeout`` at start-up), and one taken
before the first tick after the stall or in the ``BACKLOG`` periods after it (the queued
ones, which the middleware delivers one by one after the resume, before its purge has run)
is dated at the stall's start, so it counts as expired. The integration is exact for
piecewise-constant commands (:func:`adaptive_tracker.core.plant.plant_step`, the one plant
function the offline simulator also uses), over the time that actually elapsed.

At ``rate_hz`` it publishes ``joint_states`` (position, the velocity it applied, names,
stamp) and ``ee_pose`` (the true FK, frame ``frame_id``), both stamped with the time
the sample was taken. Fault injection: Gaussian noise on positions (``noise_joint_std``,
``noise_ee_std``), a delay (``delay``: the published sample is the one from ``delay`` ago),
random dropout of each message (``dropout``), all from one generator seeded by ``seed``.
A joint within ``LIMIT_MARGIN`` of the robot's position limits is reported at WARN in
``/diagnostics``. A joint that reaches a limit does what ``joint_limit_behaviour`` says:
``stop``, it is held there (the kinematic arm clamps it, MuJoCo's joint range holds the
physics arm) and reported at WARN; ``fault``, the whole arm stops and ignores every command
from then on, reported at ERROR, as a Franka's reflex does, until the node is restarted.

One commander at a time (``exclusive_commands``, :class:`~adaptive_tracker.nodes.command_gate.
GatedCommands`): commands from any other publisher are ignored, counted by sender and
reported at ERROR, until the commander has gone (left the graph, or silent for
``handover_silence``) and the arm has stood still for one period. With ``command_key_file``
(and ``command_key_file_next``) a command is obeyed only if it is signed with a key the plant
holds and newer than the last obeyed (core/signing.py); the others are rejected, counted as
``rejected.command.bad_mac``, ``.replay`` or ``.unsigned`` and reported at ERROR.
"""

import collections
import copy
import math
import random
from typing import Dict

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from adaptive_tracker.core import orientation
from adaptive_tracker.core.params import PLANT_PARAMS
from adaptive_tracker.core.plant import plant_step
from adaptive_tracker.core.robots import RobotError
from adaptive_tracker.core.sensor import (
    PARAM_FIELDS,
    PRESETS,
    resolve,
    Sensor,
    SensorFrame,
    SensorSpec,
)
from adaptive_tracker.nodes.command_gate import GatedCommands, load_keys
from adaptive_tracker.nodes.conversions import (
    fill_joint_state,
    fill_pose,
    InputRejected,
    read_command,
    Reject,
    set_orientation,
)
from adaptive_tracker.nodes.support import (
    check_parameters,
    clock_ns,
    coerce_parameters,
    ConfigError,
    declare_table,
    explicit_parameters,
    load_robot_parameters,
    plain,
    robot_defaults,
    run_node,
)

#: Measurements: reliable keep-last-1, which best-effort readers (the controller) and
#: reliable ones (RViz, robot_state_publisher) can both subscribe to; nothing is queued.
MEASUREMENT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                             history=HistoryPolicy.KEEP_LAST, depth=1)
#: Commands: reliable, keep last 10. One queue holds the samples of every publisher on the
#: topic: at depth 1 a stranger publishing just after each command displaced the
#: commander's, which then looked silent and lost the arm (seen in
#: test_command_gate.py). Queued commands are applied in order, each from its arrival.
#: ``lifespan`` is set to command_timeout when subscribing: an expired command is never
#: delivered.
COMMAND_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST, depth=10)
BACKLOG = 5   # periods after a stall of the plant in which commands taken are from the queue
LIMIT_MARGIN = 0.05   # rad: a joint this close to a position limit of the robot is reported


class PlantNode(Node):
    """The kinematic arm; parameters from ``params.PLANT_PARAMS``.

    The plant's interface (command gate, timeout, fault injection, topics, diagnostics) for
    any arm model: a subclass (nodes/physics_plant.py) sets ``NODE_NAME``, ``TABLE`` and
    ``TITLE`` and overrides the model hooks ``_setup_plant``, ``_advance``, ``_measure``,
    ``_is_at_rest`` and ``_plant_diagnostics``.
    """

    NODE_NAME = 'kinematic_plant'
    TABLE = PLANT_PARAMS
    TITLE = 'kinematic plant'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self._table = {s.name: s for s in self.TABLE}
        self._started = False
        self.add_pre_set_parameters_callback(coerce_parameters(self._table))
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        robot = self._robot = load_robot_parameters(self, self.TABLE)
        explicit = explicit_parameters(self)
        v = self._values = declare_table(self, self.TABLE,
                                         robot_defaults(robot, self.TABLE))
        names = v['joint_names']
        n = len(names)
        if n != robot.n:
            raise ConfigError(f'joint_names has {n} entries but robot {robot.name} has '
                              f'{robot.n} joints {list(robot.joint_names)}')
        if len(v['q0']) != n:
            raise ConfigError(f'q0 has {len(v["q0"])} entries but joint_names has {n}')
        # the truth: true_offsets if set, else a_true (if set, or the planar arm's default),
        # else the nominal offsets
        if 'true_offsets' in explicit:
            offsets, source = v['true_offsets'], 'true_offsets'
        elif 'a_true' in explicit or robot.name == 'planar4':
            offsets, source = v['a_true'], 'a_true'
        else:
            offsets, source = robot.offset_nominal, 'the nominal offsets'
        try:
            self._arm, self._a_true = robot.true_arm(offsets, v['tool'])
        except RobotError as err:
            raise ConfigError(f'{source}: {err}') from None
        self._n = n
        self._zero = (0.0,) * n
        self._rng = random.Random(v['seed'])
        # ee_pose (core/sensor.py), in the sensor's frame with its stamp error (issue 25)
        self._sensor_frame = SensorFrame(v['sensor_stamp_error'], tuple(v['sensor_frame_xyz']),
                                         tuple(v['sensor_frame_rpy']))
        try:
            self._sensor_frame.apply((0.0,) * robot.arm.m)
        except (ValueError, IndexError) as err:
            raise ConfigError(f'sensor_frame_rpy / sensor_frame_xyz: {err}') from None
        self._stamp_error_ns = int(round(v['sensor_stamp_error'] * 1e9))
        self._sensor = Sensor(self._sensor_spec(v), self._rng, self._sensor_frame)
        self._clock_ros = self.get_clock()
        self._now_ns = clock_ns(self._clock_ros)     # the hot path's clock read (support.py)
        self._epoch_ns = self._clock_ros.now().nanoseconds
        self._q = list(v['q0'])
        self._u = self._zero
        self._u_time = float('-inf')   # when the newest command arrived [s since epoch]
        self._t = 0.0                  # time up to which q is integrated
        self._t_tick = 0.0             # time of the last tick
        # this diagnostics period's longest tick gap (s) and largest step of the applied
        # velocity between two ticks (rad/s): what the soak (tools/soak.py) judges
        self._win_gap = self._win_step = 0.0
        self._u_prev = self._zero
        self._stall = (-math.inf, -math.inf)   # the last stall of this process: from, to
        self._backlog = BACKLOG / v['rate_hz']
        self._queue = collections.deque()  # delayed samples (t_ns, q, u, x)
        self._ignored: Dict[str, int] = {
            Reject.WRONG_LENGTH.value: 0, Reject.NON_FINITE.value: 0}
        self._n_commands = self._n_expired = 0
        self._was_fresh = False
        # position limits: reported (WARN) when a joint comes within LIMIT_MARGIN of one
        self._lo = [lo + LIMIT_MARGIN for lo in robot.q_min]
        self._hi = [hi - LIMIT_MARGIN for hi in robot.q_max]
        self._near_limit = set()       # joints near a limit since the last status
        self._q_min, self._q_max = list(robot.q_min), list(robot.q_max)
        self._at_limit = set()         # joints at a limit since the last status
        self._limit_fault = ''         # joint_limit_behaviour fault: why the arm stopped
        self._n_limit_hits = 0
        self._at_rest = True           # the velocity applied at the last tick was zero
        self._non_finite = 0           # samples not published because not finite
        self._setup_plant(v)

        self._js_msg = JointState()
        self._js_msg.name = list(names)
        self._pose_msg = PoseStamped()
        self._pose_msg.header.frame_id = v['sensor_frame_id'] or v['frame_id']
        self._pose_msg.pose.orientation.w = 1.0
        self._pub_js = self.create_publisher(JointState, 'joint_states', MEASUREMENT_QOS)
        self._pub_pose = self.create_publisher(PoseStamped, 'ee_pose', MEASUREMENT_QOS)
        # a sensor that is not exact: the perfect tip too, for judging the loop (ee_pose_true)
        self._pub_truth = self._truth_msg = None
        if self._sensor.spec != PRESETS['ideal'] or not self._sensor_frame.exact:
            self._truth_msg = PoseStamped()
            self._truth_msg.header.frame_id = v['frame_id']
            self._truth_msg.pose.orientation.w = 1.0
            self._pub_truth = self.create_publisher(PoseStamped, 'ee_pose_true',
                                                    MEASUREMENT_QOS)
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        command_qos = copy.copy(COMMAND_QOS)
        command_qos.lifespan = Duration(seconds=v['command_timeout'])
        sub = self.create_subscription(Float64MultiArray, 'joint_velocity_commands',
                                       self._on_command, command_qos)
        self._commands = GatedCommands(self, sub.topic_name, v['handover_silence'],
                                       v['exclusive_commands'], keys=load_keys(v))
        self.create_timer(1.0 / v['rate_hz'], self._on_tick)
        self.create_timer(1.0, self._on_diagnostics)
        self._started = True
        self.get_logger().info(
            f'robot {robot.name} ({robot.source}), {n} joints {list(names)}; true offsets '
            f'({source}) {dict(zip(robot.offset_names, offsets))} m, tool {v["tool"]:g} m: '
            f'parameters {dict(zip(robot.param_names, self._a_true))}; q0 {list(v["q0"])} '
            f'rad, {v["rate_hz"]:g} Hz; ee_pose sensor {v["sensor"]} '
            f'{self._sensor.spec._asdict()}' + self._describe_plant())

    # ----------------------------------------------------------- model hooks
    def _setup_plant(self, v) -> None:
        """Build the arm model from the parameter values ``v`` (kinematic: nothing more)."""

    def _describe_plant(self) -> str:
        """Return what the start-up log line adds about the model."""
        return ''

    def _measure(self, t: float, u):
        """Return the sample (q, q_dot, x) at ``t``, ``u`` the velocity command in force."""
        q = tuple(self._q)
        return q, u, self._arm.fk(q, self._a_true)

    def _is_at_rest(self, qdot) -> bool:
        """Whether the arm stands still with the velocity ``qdot`` (the gate's handover)."""
        return not any(qdot)

    def _plant_diagnostics(self):
        """Return (level, note or '', {key: value}) the model adds to the diagnostics."""
        return DiagnosticStatus.OK, '', {}

    @staticmethod
    def _sensor_spec(v) -> SensorSpec:
        """Return the ee_pose sensor: the preset ``sensor``, each sensor_* value >= 0 put in."""
        try:
            return resolve(v['sensor'], {name: (v[name] if v[name] >= 0.0 else None)
                                         for name, _ in PARAM_FIELDS})
        except ValueError as err:
            raise ConfigError(f'sensor: {err}') from None

    # --------------------------------------------------------------- parameters
    def _validate_parameters(self, parameters) -> SetParametersResult:
        why = check_parameters(self._table, parameters)
        if why:
            return SetParametersResult(successful=False, reason=why)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters) -> None:
        if not self._started:
            return
        for p in parameters:
            self._values[p.name] = plain(p.value)
            if p.name == 'seed':
                self._rng.seed(p.value)
            if p.name == 'delay':
                self._queue.clear()
            if p.name == 'noise_ee_std':
                self._sensor.spec = self._sensor_spec(self._values)
        self.get_logger().info('set ' + ', '.join(
            f'{p.name}={plain(p.value)}' for p in parameters))

    # ------------------------------------------------------------------ plant
    def _now(self) -> float:
        return (self._now_ns() - self._epoch_ns) * 1e-9

    def _advance(self, t: float) -> None:
        """Integrate q_dot = u from the last integration time to ``t``; u lapses at timeout."""
        dt = t - self._t
        if dt < 0.0:                  # clock went back: stand still, forget the command
            self._t = t
            self._u_time = float('-inf')
            return
        lapse = self._u_time + self._values['command_timeout'] - self._t
        h = dt if lapse >= dt else max(lapse, 0.0)
        if h > 0.0:
            self._q = plant_step(self._q, self._u, h)
            for j, (qj, lo, hi) in enumerate(zip(self._q, self._q_min, self._q_max)):
                if not lo <= qj <= hi:          # the joint stops at its limit
                    self._q[j] = min(max(qj, lo), hi)
        self._t = t

    def applied_velocity(self, t: float):
        """Return the velocity the arm moves with at ``t``: the command, or zero if stale."""
        if t - self._u_time <= self._values['command_timeout']:
            return self._u
        return self._zero

    def _on_command(self, msg: Float64MultiArray) -> None:
        try:
            u = read_command(msg.data, self._n)
        except InputRejected as err:
            self._ignored[err.kind.value] += 1
            self.get_logger().warning(f'ignored command: {err}', throttle_duration_sec=2.0)
            return
        t = self._now()
        if not self._commands.accept(msg, t, self._at_rest):
            return                    # not from the commander: counted and reported
        if self._limit_fault:
            return                    # faulted at a joint limit: nothing moves the arm
        self._advance(t)              # the old command acted until now
        self._u, self._u_time = u, self._arrival(t)
        self._n_commands += 1

    def _arrival(self, t: float) -> float:
        """Return when a command taken at ``t`` arrived, at the earliest it may have."""
        if t - self._t_tick > self._values['command_timeout']:
            return self._t_tick               # before the first tick after a stall
        start, end = self._stall
        return start if t - end < self._backlog else t

    def _on_tick(self) -> None:
        t_ns = self._now_ns()
        t = (t_ns - self._epoch_ns) * 1e-9
        gap = t - self._t_tick
        if gap > self._values['command_timeout']:
            self._stall = (self._t_tick, t)     # this process (or its clock) stood still
        if gap > self._win_gap:
            self._win_gap = gap
        self._t_tick = t
        self._advance(t)
        u = self.applied_velocity(t)
        if u is not self._u_prev:
            # the arm's velocity step this tick: a lurch shows here; a stop (to zero) is the
            # safety's, counted as commands_expired or seen as zero commands
            if any(u):
                step = max((abs(a - b) for a, b in zip(u, self._u_prev)), default=0.0)
                if step > self._win_step:
                    self._win_step = step
            self._u_prev = u
        fresh = u is self._u and self._u_time > float('-inf')
        if self._was_fresh and not fresh:
            self._n_expired += 1
        self._was_fresh = fresh
        q, qdot, x = self._measure(t, u)
        self._check_limits(q, qdot)
        self._at_rest = self._is_at_rest(qdot)
        for j, (qj, lo, hi) in enumerate(zip(q, self._lo, self._hi)):
            if not lo <= qj <= hi:
                self._near_limit.add(j)
        sample = (t_ns, q, qdot, x)
        v = self._values
        delay = v['delay']
        if delay > 0.0:
            queue = self._queue
            queue.append(sample)
            due = t_ns - int(delay * 1e9)
            while len(queue) > 1 and queue[1][0] <= due:
                queue.popleft()
            if queue[0][0] > due:
                return                 # nothing old enough yet
            sample = queue[0]
        self._publish(sample, v)

    #: rad: a joint this close to a limit has reached it (the kinematic arm clamps exactly)
    LIMIT_REACHED = 1e-9

    def _check_limits(self, q, qdot) -> None:
        """Note the joints at a position limit; with joint_limit_behaviour fault, stop the arm."""
        touch = self.LIMIT_REACHED
        for j, (qj, lo, hi) in enumerate(zip(q, self._q_min, self._q_max)):
            if qj > lo + touch and qj < hi - touch:
                continue
            if j not in self._at_limit:
                self._n_limit_hits += 1
            self._at_limit.add(j)
            if self._values['joint_limit_behaviour'] == 'fault' and not self._limit_fault:
                side = 'upper' if qj >= hi - touch else 'lower'
                self._limit_fault = (
                    f'joint limit reflex: {self._js_msg.name[j]} reached its {side} limit '
                    f'({hi if side == "upper" else lo:.6g} rad, at {qj:.6g}); the arm is '
                    'stopped and ignores commands until the node is restarted')
                self._u, self._u_time = self._zero, float('-inf')
                self.get_logger().error(self._limit_fault)

    def _publish(self, sample, v) -> None:
        t_ns, q, u, x = sample
        if not all(map(math.isfinite, (*q, *u, *x))):
            self._non_finite += 1      # never published: a reader would take it as the arm
            return
        rng = self._rng
        dropout = v['dropout']
        if not dropout or rng.random() >= dropout:
            std = v['noise_joint_std']
            if std:
                q = [qi + rng.gauss(0.0, std) for qi in q]
            fill_joint_state(self._js_msg, t_ns, q, u)
            self._pub_js.publish(self._js_msg)
        sensor = self._sensor       # samples at its rate, noise, outliers, its latency
        quat = self._tool_orientation(q)
        if self._pub_truth is not None:        # the truth the sensor samples, every tick
            fill_pose(self._truth_msg, t_ns, *x)
            if quat is not None:
                set_orientation(self._truth_msg, quat[0])
            self._pub_truth.publish(self._truth_msg)
        t_s = (t_ns - self._epoch_ns) * 1e-9
        sensor.push(t_s, x, (t_ns, quat))
        for _, xs, _, (stamp_ns, q_of) in sensor.due(t_s):
            if not dropout or rng.random() >= dropout:
                fill_pose(self._pose_msg, stamp_ns + self._stamp_error_ns, *xs)
                if q_of is not None:           # the tool's orientation of the same instant
                    set_orientation(self._pose_msg, q_of[1])
                self._pub_pose.publish(self._pose_msg)     # z too, for a spatial arm

    def _tool_orientation(self, q):
        """Return (base, sensor frame) quaternions (x, y, z, w) of the tool at q, or None.

        A spatial arm's ee_pose carries its tool's orientation (issue 28): the true chain's
        R(q), exact (the lengths and the tool along z do not turn it; core/orientation.py),
        in the sensor's frame R_s^T R like the position; no noise on it. Planar: identity.
        """
        if self._arm.m != 3:
            return None
        R = orientation.rotation(self._arm, q)
        base = orientation.quaternion(R)
        if not any(self._sensor_frame.rpy):
            return base, base
        R_s = orientation.rpy_matrix(self._sensor_frame.rpy)
        return base, orientation.quaternion(R_s.T @ R)

    # --------------------------------------------------------------- diagnostics
    def _on_diagnostics(self) -> None:
        fresh = self._was_fresh
        level, note, gate_values = self._commands.diagnostics()
        message = 'moving with the newest command' if fresh else 'no fresh command: standing still'
        near = [self._js_msg.name[j] for j in sorted(self._near_limit)]
        self._near_limit = set()
        if near:
            note = '; '.join(filter(None, (note, f'within {LIMIT_MARGIN:g} rad of a position '
                                               f'limit (or past it): {", ".join(near)}')))
            level = max(level, DiagnosticStatus.WARN)
        at_limit = [self._js_msg.name[j] for j in sorted(self._at_limit)]
        self._at_limit = set()
        if self._limit_fault:
            note = '; '.join(filter(None, (note, self._limit_fault)))
            level = max(level, DiagnosticStatus.ERROR)
        elif at_limit:
            note = '; '.join(filter(None, (note, 'at a position limit, held there: '
                                           + ', '.join(at_limit))))
            level = max(level, DiagnosticStatus.WARN)
        plant_level, plant_note, plant_values = self._plant_diagnostics()
        if plant_note:
            message = plant_note if plant_level == DiagnosticStatus.ERROR else \
                f'{message}; {plant_note}'
        status = DiagnosticStatus(
            level=max(level, plant_level,
                      DiagnosticStatus.OK if fresh else DiagnosticStatus.WARN),
            name=f'{self.get_name()}: {self.TITLE}',
            message=message + (f'; {note}' if note else ''),
            hardware_id=self.get_fully_qualified_name())
        values = {'q_rad': '[' + ', '.join(f'{v:.6g}' for v in self._q) + ']',
                  'commands_received': self._n_commands, 'commands_expired': self._n_expired,
                  'near_position_limit': ', '.join(near),
                  'at_position_limit': ', '.join(at_limit),
                  'position_limit_hits': self._n_limit_hits,
                  'joint_limit_fault': self._limit_fault}
        values.update({f'ignored.{k}': c for k, c in self._ignored.items()})
        values.update(gate_values)
        if self._non_finite:
            values['non_finite_samples'] = self._non_finite
        values.update(plant_values)
        values['max_tick_gap_ms'] = f'{self._win_gap * 1e3:.3g}'
        values['max_velocity_step'] = f'{self._win_step:.6g}'
        values['scheduler'] = getattr(self, 'scheduler', 'SCHED_OTHER')
        self._win_gap = self._win_step = 0.0
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self._clock_ros.now().to_msg()
        msg.status = [status]
        self._pub_diag.publish(msg)

    @property
    def limit_fault(self) -> str:
        """Return why the arm stopped at a joint limit (joint_limit_behaviour fault), or ''."""
        return self._limit_fault

    @property
    def q(self):
        """Return the current joint positions (rad), integrated up to the last event."""
        return tuple(self._q)

    def ignored(self) -> Dict[str, int]:
        """Return counts of ignored commands by kind."""
        return dict(self._ignored)


def main(args=None) -> int:
    """Entry point of the ``plant`` executable."""
    return run_node(PlantNode, args, logger_name='kinematic_plant')


if __name__ == '__main__':
    import sys
    sys.exit(main())
