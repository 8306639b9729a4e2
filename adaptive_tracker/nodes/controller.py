"""Node ``adaptive_tracker``: the adaptive task-space tracking law between ROS topics.

Inputs, best effort keep-last-1 (fresh data beats queued data in a control loop):
``joint_states`` (sensor_msgs/JointState, matched to ``joint_names`` by name) and
``ee_pose`` (geometry_msgs/PoseStamped, the measured end-effector position). Each message is
validated and turned into tuples in its callback; a bad one is dropped and counted by kind.

A timer at ``rate_hz`` takes the newest valid measurement, runs one
:meth:`AdaptiveLaw.step <adaptive_tracker.core.law.AdaptiveLaw.step>` and publishes
``joint_velocity_commands`` (std_msgs/Float64MultiArray in ``joint_names`` order, reliable
depth 10) every tick, and at ``monitor_rate_hz`` (0: every tick) the monitor topics
``link_length_estimate`` (a_hat), ``tracking_error`` (e) and ``desired_pose`` (stamped with
the ee_pose it was computed from), all three on the same ticks.
``/diagnostics`` reports the state at 1 Hz; ``~/reset`` restarts the law, ``~/enable``
deactivates and activates it: the node is a lifecycle (managed) node (issue 27; README,
Managed bring-up), which ``autostart`` configures and activates at start-up. With
``reference: pose`` or ``trajectory`` (issue 11) x_d comes from ``reference_pose``
(core/reference.PoseReference) or ``reference_trajectory`` (trajectory_msgs/
MultiDOFJointTrajectory, core/trajectory.TrajectoryReference); bad ones are dropped and
counted as ``rejected.reference_<pose|trajectory>.<kind>``.

Timing policy (README, "Nodes"):

* Every tick steps the law at the node clock's now, with the pose and q interpolated to the
  pose's stamp (:class:`~adaptive_tracker.nodes.conversions.JointHistory`) and that stamp as
  ``t_q = t_x``: the law's filters and update compare x, q and x_d of one instant, and it
  moves the measurement to now by the commands it sent since, so transport delay does not
  bias e.
* No new pose since the last step: the law steps on the prediction alone (counted as
  ``ticks_without_new_pose``).
* Freshness is judged by the node clock at reception: a joint state or pose older than
  ``measurement_timeout`` gives zero commands and ``law.hold()`` (the law
  re-primes from the measured state when data returns, so the command restarts from the
  measured velocity without a jump). A tick that is itself late is not judged (samples may
  be queued behind it).
* A tick late after the last command (a stall of this process, of the machine, or of the
  sim clock): :class:`~adaptive_tracker.core.stall.StallMonitor` judges from the joint
  states whether the arm kept executing the held command (``arm_command_timeout`` where
  they cannot tell). If it did, the law steps through the gap; if it stopped,
  ``law.hold()`` and the law re-primes where the arm is; until a sample can tell, the tick
  is skipped.
* A tick that itself stood still longer than ``arm_command_timeout`` after reading the
  clock (frozen between its step and its publish) sends nothing: its command is for an
  instant the arm's driver has given up on. ``law.hold()``, counted as
  ``late_commands_dropped``.
* After every re-prime (start, stale data, a stall), :class:`~adaptive_tracker.core.resume.
  ResumeWatch` checks that the joint states show the arm executing the commands; if not (a
  restarted driver whose command subscription has not matched yet), zero command and
  ``law.hold()``: the law re-primes with a new smooth start once it obeys
  (``unobeyed_resumes`` in diagnostics).
* The node clock going backwards (``use_sim_time`` reset): zero command, hold, and the
  samples from before the jump are discarded.
* A LawError from the step (non-finite state): zero commands until ``~/reset``.

One commander per arm (:class:`~adaptive_tracker.nodes.command_gate.CommandClaim`): for
``command_claim_wait`` after start-up the node watches the graph and sends nothing; another
publisher on its command topic seen by then makes it stand down (ERROR naming it, nothing
sent until ``~/enable true`` finds the topic free); otherwise the control timer starts.
``lock_parameters`` refuses every parameter change after start-up, ``lock_services`` every
``~/enable`` and ``~/reset``; with ``command_key_file`` every command is signed
(core/signing.py, :class:`~adaptive_tracker.nodes.command_gate.CommandClaim`). ``estimate_file``
(core/estimate.py): a_hat kept across restarts, written every few seconds and on shutdown off
the control thread, read at start-up when it was written for the same robot model.
"""

from array import array
import collections
import copy
from dataclasses import replace
import enum
import math
from pathlib import Path
import time
from typing import Deque, Dict, NamedTuple, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TransformStamped
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, LifecycleNodeMixin, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.time import Duration
from rclpy.timer import Timer
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import MarkerArray

from adaptive_tracker.core import estimate, joint_limits, orientation
from adaptive_tracker.core.command_gate import Claim
from adaptive_tracker.core.fusion import matrix_rpy
from adaptive_tracker.core.joint_speeds import check_path_speeds, robot_law_options
from adaptive_tracker.core.kinematics import ModelError
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig, LawError, stable_rate_range, Status
from adaptive_tracker.core.params import CONTROLLER_PARAMS, PATH_PARAMS
from adaptive_tracker.core.paths import path_from_params, PathError, waypoint_pairs
from adaptive_tracker.core.reference import PoseReference
from adaptive_tracker.core.resume import Obeyed, ResumeWatch
from adaptive_tracker.core.sensor import SensorStats
from adaptive_tracker.core.stall import StallMonitor, Verdict
from adaptive_tracker.core.trajectory import Kind, TrajectoryReference, TrajectoryRejected
from adaptive_tracker.nodes import markers
from adaptive_tracker.nodes.command_gate import CommandClaim, load_keys, WHAT_TO_DO
from adaptive_tracker.nodes.conversions import (
    f64,
    InputRejected,
    JointHistory,
    JointStateReader,
    PoseReader,
    read_orientation,
    read_trajectory,
    read_trajectory_orientations,
    Reject,
    set_orientation,
    set_stamp,
)
from adaptive_tracker.nodes.support import (
    check_parameters,
    clock_ns,
    coerce_parameters,
    ConfigError,
    declare_table,
    explicit_parameters,
    load_robot_parameters,
    parameter_overrides,
    plain,
    robot_defaults,
    run_node,
)

#: Best effort, keep last 1: the law wants the newest sample, never a queued one.
SENSOR_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                        history=HistoryPolicy.KEEP_LAST, depth=1,
                        durability=DurabilityPolicy.VOLATILE)
#: Commands: reliable, so the last (zero) command reaches the arm; ``lifespan`` is set to
#: arm_command_timeout when publishing: the middleware never delivers (or resends) a command
#: the arm would no longer execute.
COMMAND_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST, depth=10)

JOINT_STATE_REJECTS = (Reject.NON_FINITE, Reject.WRONG_LENGTH, Reject.MISSING_VELOCITY,
                       Reject.UNKNOWN_NAME, Reject.MISSING_NAME, Reject.DUPLICATE_NAME,
                       Reject.OLD_STAMP)
POSE_REJECTS = (Reject.NON_FINITE, Reject.WRONG_FRAME, Reject.OLD_STAMP)
#: no_pose: a reference before the first ee_pose has no arm to be judged against (issue 27)
REFERENCE_POSE_REJECTS = ('non_finite', 'wrong_frame', 'old_stamp', 'jump', 'no_pose',
                          'bad_orientation')
#: ``rejected.reference_trajectory.<kind>`` (core/trajectory.Kind, and no_pose as above)
REFERENCE_TRAJECTORY_REJECTS = tuple(k.value for k in Kind) + ('no_pose',)
NO_POSE = 'no ee_pose yet: a first reference is judged against where the arm is'
#: A target stream: reliable, a few queued (a teleoperation or perception node's targets).
REFERENCE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                           history=HistoryPolicy.KEEP_LAST, depth=10)
LATE_TICK = 1.5  # a tick later than this many periods counts as late in the diagnostics
JOINT_HISTORY = 512   # joint states kept: q at the instant of a pose up to 0.5 s old at 1 kHz
POSE_BUFFER = 16      # poses kept: a pose waits for a joint state newer than it



#: the parent frame of ``sensor_calibration`` (the robot's base, in which the model predicts)
CALIBRATION_PARENT = 'base_link'


def _rotation3(R) -> np.ndarray:
    """Return a planar (2 x 2) or spatial rotation as 3 x 3 (a planar one about z)."""
    R = np.asarray(R, dtype=float)
    out = np.eye(3)
    out[:R.shape[0], :R.shape[1]] = R
    return out


def _rpy_deg(R) -> str:
    """Return the rotation's URDF roll, pitch, yaw in degrees, as /diagnostics shows them."""
    return ', '.join(f'{math.degrees(v):.4f}' for v in matrix_rpy(_rotation3(R)))


def rotation_quaternion(R) -> Tuple[float, float, float, float]:
    """Return (x, y, z, w) of the rotation matrix R (Shepperd's method)."""
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0.0:
        s = 2.0 * math.sqrt(1.0 + t)
        return ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s,
                0.25 * s)
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
    q = [0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (R[j, i] + R[i, j]) / s
    q[k] = (R[k, i] + R[i, k]) / s
    return q[0], q[1], q[2], (R[k, j] - R[j, k]) / s

class PoseSample(NamedTuple):
    """The newest valid ee_pose: position, node-clock time of receipt, stamp."""

    x: Tuple[float, ...]    # m, in frame_id
    received: float         # s since the node's epoch, when the callback took it
    stamp_ns: int           # header.stamp, when the pose was measured
    orientation: Optional[Tuple[float, ...]] = None   # (x, y, z, w), orientation_source measured


class NodeState(enum.Enum):
    """What the controller is doing; ERROR in diagnostics for STALE, HALTED, STOOD_DOWN."""

    WAITING = 'waiting for the first valid joint_states and ee_pose'
    RUNNING = 'tracking'
    STALE = 'measurement older than measurement_timeout: zero command'
    DISABLED = 'inactive (lifecycle deactivate or ~/enable false): zero command sent, law held'
    HALTED = 'law halted: zero command until ~/reset'
    WATCHING = 'watching the graph before the first command'
    STOOD_DOWN = 'stood down, sending nothing'
    UNCONFIGURED = 'unconfigured: nothing loaded, sending nothing'


def _transition(callback):
    """Log what a lifecycle callback raises (rclpy drops it) and return ERROR for it."""
    def run(self, state=None):
        try:
            return callback(self, state)
        except Exception as err:  # noqa: BLE001 -- rclpy would swallow it unlogged
            self.get_logger().error(f'{callback.__name__} failed: {type(err).__name__}: {err}')
            return TransitionCallbackReturn.ERROR
    run.__name__, run.__doc__ = callback.__name__, callback.__doc__
    return run


class ControllerNode(LifecycleNode):
    """The adaptive tracking controller, a managed node; parameters from ``CONTROLLER_PARAMS``.

    Lifecycle (README, Managed bring-up): constructed unconfigured with every parameter
    declared; configure builds and checks the law and creates its topics, services and
    timers, commanding nothing; activate starts the claim watch, then the control timer;
    deactivate sends a zero command and holds (a_hat kept); cleanup destroys what configure
    made; shutdown sends a zero last command. ``autostart`` (the default) configures and
    activates in the constructor, which raises ConfigError when configure refuses.
    """

    def __init__(self, **kwargs):
        Node.__init__(self, 'adaptive_tracker', **kwargs)
        try:
            self._construct()
        except BaseException:
            self.destroy_node()   # a refused start leaves nothing in the graph (the services)
            raise

    def _construct(self) -> None:
        self._table = {s.name: s for s in CONTROLLER_PARAMS}
        autostart, lock = self._start_options()
        # lock_services: no lifecycle services either (no other node may start or stop it)
        LifecycleNodeMixin.__init__(self, enable_communication_interface=not lock)
        if not lock:      # a transition invalid in this state is refused, not raised
            change = self._service_change_state
            change.callback = self._refusing_invalid(change.callback)
        self._law: Optional[AdaptiveLaw] = None
        self._pending = None
        self._pub_cmd: Optional[CommandClaim] = None
        self._estimate: Optional[estimate.EstimateWriter] = None
        self._entities = []        # what configure created: cleanup destroys it
        self._enabled = False      # lifecycle active
        self._autostart = autostart
        self._refused = ''         # why the last configure failed (diagnostics)
        self._configure_error: Optional[Exception] = None
        self.add_pre_set_parameters_callback(coerce_parameters(self._table))
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._clock_ros = self.get_clock()
        self._now_ns = clock_ns(self._clock_ros)     # the hot path's clock read (support.py)
        self._declared = ''        # why the declaration refused a start-up value
        try:
            self._declare()
        except ConfigError as err:
            if autostart:
                raise
            self._declared = str(err)
            self.get_logger().error(f'{err}: configure will be refused (restart the node with '
                                    'the value corrected)')
        # /diagnostics in every state: the lifecycle state, and why configure refused
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(1.0, self._on_diagnostics)
        if autostart:
            self.trigger_configure()
            if self.lifecycle_state != 'inactive':
                raise self._configure_error or ConfigError(self._refused)
            self.trigger_activate()
        else:
            name = self.get_fully_qualified_name()
            self.get_logger().info(
                f'unconfigured (autostart false): ros2 lifecycle set {name} configure, then '
                f'ros2 lifecycle set {name} activate')

    # ------------------------------------------------------------------ lifecycle
    def destroy_node(self) -> None:
        """Destroy the node and its lifecycle state machine.

        rclpy 7.1.6's destroy_node leaves the state machine's services, and with them the
        node, in the graph until the process ends (measured): a later node of the same
        name would share its ``change_state``.
        """
        super().destroy_node()
        machine = getattr(self, '_state_machine', None)
        if machine is not None:
            machine.destroy_when_not_in_use()

    def _refusing_invalid(self, on_change_state):
        """Wrap rclpy's change_state callback: an invalid transition answers success false.

        rclpy 7.1.6 raises RCLError from the service callback for a transition the current
        state does not have (``ros2 lifecycle set`` shutdown's wrong id, a second configure),
        which ends the spin and the process (measured); rclcpp refuses it.
        """
        def callback(request, response):
            try:
                return on_change_state(request, response)
            except Exception as err:  # noqa: BLE001 -- rclpy's RCLError is private
                self.get_logger().warning(
                    f'transition {request.transition.label or request.transition.id} refused '
                    f'in state {self.lifecycle_state}: {err}')
                response.success = False
                return response
        return callback

    @property
    def lifecycle_state(self) -> str:
        """Return the lifecycle state's label ('unconfigured', 'inactive', 'active', ...)."""
        return self._state_machine.current_state[1]

    def _start_options(self) -> Tuple[bool, bool]:
        """Return (autostart, lock_services) as given at start-up (needed before declaring)."""
        overrides = parameter_overrides(self)

        def flag(name):
            p = overrides.get(name)
            value = self._table[name].default if p is None else p.value
            return value if isinstance(value, bool) else self._table[name].default
        autostart, lock = flag('autostart'), flag('lock_services')
        if lock and not autostart:
            raise ConfigError('lock_services true refuses the lifecycle services too, so '
                              'autostart false would leave the node unconfigured for good: '
                              'set one of them the other way')
        return autostart, lock

    def _declare(self) -> None:
        """Declare the table; the robot first: joint_names, a_nominal, q_ini default to it."""
        try:
            self._robot = load_robot_parameters(self, CONTROLLER_PARAMS)
        except ConfigError:
            self._robot = None
            self._explicit = explicit_parameters(self)
            self._values = declare_table(self, CONTROLLER_PARAMS)    # to be inspected
            raise
        self._explicit = explicit_parameters(self)
        self._values = declare_table(self, CONTROLLER_PARAMS,
                                     robot_defaults(self._robot, CONTROLLER_PARAMS))

    def on_configure(self, state) -> TransitionCallbackReturn:
        """Build and check the law, create the topics, services and timers; command nothing.

        A refused configuration fails the transition (the node stays unconfigured), with
        the reason logged and in /diagnostics.
        """
        self._configure_error = None
        try:
            if self._declared:
                raise ConfigError(f'{self._declared} (read-only at start-up: restart the node '
                                  'with the value corrected)')
            self._configure()
        except Exception as err:  # noqa: BLE001 -- a refusal, or a defect: both fail configure
            self._configure_error = err
            self._refused = str(err) if isinstance(err, ConfigError) else \
                f'{type(err).__name__}: {err}'
            if not self._autostart:     # with autostart the constructor raises it
                self.get_logger().error(f'configure refused: {self._refused}')
            self._teardown()
            return TransitionCallbackReturn.FAILURE
        self._refused = ''
        return super().on_configure(state)

    @_transition
    def on_activate(self, state) -> TransitionCallbackReturn:
        """Start the claim watch; the control timer starts once the topic is this node's.

        The first activation after configure starts the watch; a later one finds the claim
        as deactivate left it (kept while inactive): owned, it commands at once.
        """
        ret = super().on_activate(state)       # the monitor topics' lifecycle publishers
        self._enabled = True
        self._t_monitor = -math.inf
        self.get_logger().info('activated: the law re-primes from where the arm is')
        claim = self._pub_cmd.state
        if claim is Claim.RELEASED:
            self._pub_cmd.watch()
        elif claim is Claim.OWNED:
            self._on_claimed()
        return ret

    @_transition
    def on_deactivate(self, state) -> TransitionCallbackReturn:
        """Zero command and hold, a_hat kept: an activation approaches the path again.

        Nothing is sent while inactive; the claim on the command topic is kept (a watch in
        progress goes on), so an activation commands again at once (README, Managed bring-up).
        """
        self._enabled = False
        self._timer.cancel()
        self._law.hold()
        self._stopped_ns = self._now_ns()       # a re-prime takes samples newer than this
        self._t_monitor = -math.inf
        self._stop_commanding('deactivated')
        return super().on_deactivate(state)

    @_transition
    def on_cleanup(self, state) -> TransitionCallbackReturn:
        """Destroy what configure created (a_hat written first with estimate_file)."""
        self._close_estimate()
        self._teardown()
        self.get_logger().info('cleaned up: unconfigured')
        return super().on_cleanup(state)

    def on_error(self, state) -> TransitionCallbackReturn:
        """Handle a transition that raised: zero command if commanding, then unconfigured."""
        try:
            self._enabled = False
            if self._pub_cmd is not None:
                self._timer.cancel()
                self._stop_commanding('transition error')
        finally:
            self._close_estimate()
            self._teardown()
        return super().on_error(state)

    def _own(self, entity):
        """Keep ``entity`` (publisher, subscription, service, timer) for the cleanup."""
        self._entities.append(entity)
        return entity

    def _teardown(self) -> None:
        """Destroy every entity configure made; the node is as constructed."""
        for e in reversed(self._entities):
            if isinstance(e, Publisher):
                self.destroy_lifecycle_publisher(e)
            elif isinstance(e, Subscription):
                self.destroy_subscription(e)
            elif isinstance(e, Service):
                self.destroy_service(e)
            elif isinstance(e, Timer):
                self.destroy_timer(e)
        self._entities = []
        if self._pub_cmd is not None:
            self._pub_cmd.destroy()
        if self._estimate is not None:      # a refused configuration: nothing to write
            self._estimate.close()
        self._pub_cmd = None
        self._law = None
        self._last = None
        self._estimate = None

    def _configure(self) -> None:
        """Configure (on_configure): raise ConfigError with the reason to refuse."""
        # values set while unconfigured (the live ones) count; read-only ones are as declared
        self._values = {s.name: plain(self.get_parameter(s.name).value)
                        for s in CONTROLLER_PARAMS}
        v = self._values
        self._law = self._make_law(v)
        self._estimate = self._open_estimate(v)
        self._estimate_error_logged = False
        self._timeout = v['measurement_timeout']
        self._pose_timeout = v['pose_timeout']
        self._sensor = SensorStats()            # the poses' measured rate and age
        self._latency = v['command_latency']
        self._period = 1.0 / v['rate_hz']
        self._monitor_period = self._monitor_period_of(v['monitor_rate_hz'])
        self._t_monitor = -math.inf   # node time of the last monitor publication
        self._stall = StallMonitor(v['arm_command_timeout'], self._period, AdaptiveLaw.MAX_GAP)
        self._resume = ResumeWatch()     # after a re-prime: does the arm obey? (core/resume.py)
        self._n_unobeyed = 0
        n = len(v['joint_names'])

        self._js_reader = JointStateReader(v['joint_names'])
        self._pose_reader = PoseReader(v['frame_id'], self._robot.m)
        # joint states back to the oldest pose a slow, late sensor gives (0.5 s at 1 kHz)
        self._js_history = JointHistory(JOINT_HISTORY)
        self._joints_received: Optional[float] = None   # s, receipt of the newest joint state
        self._pose: Optional[PoseSample] = None
        # the newest poses: one stamped after the newest joint state waits for a newer one,
        # and must not be lost to the next pose meanwhile (_pose_to_fuse)
        self._poses: Deque[PoseSample] = collections.deque(maxlen=POSE_BUFFER)
        self._t_step = -math.inf   # law time of the last step
        self._stopped_ns = -1      # stamp of the last stop: a re-prime needs a newer sample
        self._rest_ns = -1         # a stall's re-prime: the arm known at rest from this stamp
        self._enabled = True
        self._state = NodeState.WAITING
        self._halt_reason = ''
        self._stale_reason = ''
        self._t_command = -math.inf   # node time of the last command the law computed
        self._last = None    # newest StepResult
        self._a_shown = None  # a_hat last published on link_length_estimate (the markers')
        self._counts: Dict[str, int] = {f'joint_states.{k.value}': 0 for k in JOINT_STATE_REJECTS}
        self._counts.update({f'ee_pose.{k.value}': 0 for k in POSE_REJECTS})
        self._counts['ee_pose.outlier'] = 0     # dropped by the tip filter's gate
        # task pose with orientation_source measured (issue 28): ee_pose's orientation is used
        self._measured_orientation = (v['task'] == 'pose'
                                      and v['orientation_source'] == 'measured')
        if self._measured_orientation:
            self._counts['ee_pose.bad_orientation'] = 0
        if v['reference'] == 'pose':     # issue 11: a streamed target
            self._counts.update({f'reference_pose.{k}': 0 for k in REFERENCE_POSE_REJECTS})
            self._ref_reader = PoseReader(v['frame_id'], self._robot.m)
            self._own(self.create_subscription(PoseStamped, 'reference_pose',
                                               self._on_reference_pose, REFERENCE_QOS))
        elif v['reference'] == 'trajectory':     # issue 11: a timed trajectory
            self._counts.update({f'reference_trajectory.{k}': 0
                                 for k in REFERENCE_TRAJECTORY_REJECTS})
            self._own(self.create_subscription(MultiDOFJointTrajectory, 'reference_trajectory',
                                               self._on_reference_trajectory, REFERENCE_QOS))
        self._n_ticks = self._n_late = self._n_saturated = 0
        self._n_stale = self._n_clock_jumps = self._n_held = self._n_stalls = 0
        self._n_restarted = 0      # stalls after which the arm moved on a late command
        self._n_dropped_late = 0   # commands not sent: their tick stalled before publishing
        self._window = {'rejected': 0, 'saturated': 0, 'max_gap': 0.0, 'stalls': 0,
                        'mismatch': ''}
        self._limits_seen = LimitWindow()

        self._zero = f64([0.0] * n)
        self._cmd = Float64MultiArray()
        self._a_msg = Float64MultiArray()
        self._e_msg = Float64MultiArray()
        self._xd_msg = PoseStamped()
        self._xd_msg.header.frame_id = v['frame_id']
        self._xd_msg.pose.orientation.w = 1.0

        # A command older than the arm's timeout is never delivered (lifespan). Sends nothing
        # until activated and owning the topic; then the control timer starts (_on_claimed).
        command_qos = copy.copy(COMMAND_QOS)
        command_qos.lifespan = Duration(seconds=v['arm_command_timeout'])
        key, = load_keys(v, ('command_key_file',)) or (None,)     # signed commands
        self._pub_cmd = CommandClaim(self, Float64MultiArray, 'joint_velocity_commands',
                                     command_qos, n, v['command_claim_wait'], self._on_claimed,
                                     key=key, watch=False)
        # the monitor topics publish while active (rclpy's lifecycle publishers)
        pub = self.create_lifecycle_publisher
        self._pub_a = self._own(pub(Float64MultiArray, 'link_length_estimate', 10))
        self._pub_e = self._own(pub(Float64MultiArray, 'tracking_error', 10))
        self._pub_xd = self._own(pub(PoseStamped, 'desired_pose', 10))
        self._pub_cal = self._own(pub(TransformStamped, 'sensor_calibration', 10))
        self._cal_msg = TransformStamped()
        self._cal_msg.header.frame_id = CALIBRATION_PARENT
        self._cal_msg.child_frame_id = v['frame_id']
        own = self._own
        own(self.create_subscription(JointState, 'joint_states', self._on_joint_state,
                                     SENSOR_QOS))
        own(self.create_subscription(PoseStamped, 'ee_pose', self._on_pose, SENSOR_QOS))
        own(self.create_service(Trigger, '~/reset', self._on_reset))
        own(self.create_service(SetBool, '~/enable', self._on_enable))
        # Times handed to the law are seconds since this epoch: full float precision for dt.
        self._epoch_ns = self.get_clock().now().nanoseconds
        self._t_last = 0.0
        self._timer = own(self.create_timer(self._period, self._on_tick, autostart=False))
        if self._estimate is not None:
            own(self.create_timer(estimate.WRITE_PERIOD, self._on_estimate_timer))
        # RViz markers (nodes/markers.py) on a timer of their own, off the control tick
        self._markers = markers.LoopMarkers(self._law.path, v['frame_id'], self._law.model)
        self._pub_markers = own(self.create_lifecycle_publisher(MarkerArray, '~/markers', 1))
        own(self.create_timer(0.1, self._on_markers))
        robot = self._robot
        from_robot = [p for p in ('joint_names', 'a_nominal', 'q_ini')
                      if p not in self._explicit]
        self.get_logger().info(
            f'robot {robot.name} ({robot.source}): parameters '
            f'{dict(zip(robot.param_names, v["a_nominal"]))} m; '
            f'{", ".join(from_robot) or "nothing"} from the robot description; structure: '
            f'{robot.structure.describe()}')
        #: task pose: what is left of the redundancy, said at start-up (issue 28)
        self.task_note = ''
        if v['task'] == 'pose':
            left = n - 6
            self.task_note = (
                f'task pose: position (adaptive) and orientation ({v["orientation_reference"]}'
                f', from the {v["orientation_source"]}), 6 task rows on {n} joints: '
                + (f'{left} redundant degree(s) of freedom left for the repeatability term'
                   if left > 0 else 'no null space left: the repeatability term (26c) is '
                   "OFF and the joints' return at each period end is not promised"))
            self.get_logger().info(self.task_note)
        self.get_logger().info(
            f'{n} joints {list(v["joint_names"])}, {v["rate_hz"]:g} Hz, path {v["path"]} '
            f'(T = {self._law.path.period:.4g} s); waiting for joint_states and ee_pose')

    # ------------------------------------------------------------------ set-up
    def _path(self, v):
        """Return the path of the values ``v``, checked against the robot (ConfigError)."""
        model = self._robot.arm
        try:
            waypoint_pairs(v['path_waypoints'])      # refused even while unused
            path = path_from_params(v, model.m)
        except (ModelError, PathError) as err:
            raise ConfigError(str(err)) from None
        dim = len(path.position(0.0))
        if dim != model.m:
            raise ConfigError(f'path {v["path"]} is {dim}-D but robot {self._robot.name} '
                              f'tracks {model.m}-D positions')
        return path

    def _check_speeds(self, path, v, cfg) -> None:
        """Refuse (ConfigError) a path that needs more speed than a joint has."""
        robot = self._robot
        options = robot_law_options(robot, v['tool_bound'])
        limits = [min(lim, cfg.max_joint_velocity) for lim in robot.qdot_max]
        check = check_path_speeds(robot.arm, v['a_nominal'], path, v['q_ini'], cfg,
                                  v['rate_hz'], limits, v['joint_names'], law_options=options)
        if check.refused:
            raise ConfigError(f'path refused: {check.refused}')
        if check.unchecked:
            self.get_logger().warning(check.unchecked)

    def _make_law(self, v) -> AdaptiveLaw:
        robot = self._robot
        model = robot.arm
        path = self._path(v)      # checked in every mode: it is the mode path's reference
        if v['reference'] == 'pose':
            path = PoseReference(model.m, v['reference_max_speed'], v['reference_max_accel'])
        elif v['reference'] == 'trajectory':
            path = TrajectoryReference(model.m, v['reference_max_speed'],
                                       v['reference_max_accel'], v['reference_max_jump'])
        if len(v['joint_names']) != model.n:
            raise ConfigError(f'joint_names has {len(v["joint_names"])} entries but robot '
                              f'{robot.name} has {model.n} joints {list(robot.joint_names)}')
        for name, names in (('a_nominal', robot.param_names), ('q_ini', robot.joint_names)):
            if len(v[name]) != len(names):
                raise ConfigError(f'{name} has {len(v[name])} entries but robot {robot.name} '
                                  f'has {len(names)}: {list(names)}')
        cfg = self._config(v)
        options = robot_law_options(robot, v['tool_bound'])
        try:
            law = AdaptiveLaw(model, path, v['a_nominal'], v['q_ini'], cfg, v['rate_hz'],
                              **options)
        except LawError as err:
            raise ConfigError(str(err)) from None
        # Refused before it starts: a path that needs more speed than a joint has.
        if path.periodic:
            self._check_speeds(path, v, cfg)
        return law

    def _fingerprint(self, v) -> str:
        """Return the robot model's fingerprint (core/estimate.py): what the law's model is."""
        robot = self._robot
        try:
            with open(robot.source, 'rb') as f:
                source = f.read().decode(errors='replace')
        except (OSError, TypeError):
            source = str(robot.source)
        return estimate.robot_fingerprint({
            'robot': robot.name, 'source': source, 'description': v['robot_description'],
            'base_link': v['base_link'], 'tip_link': v['tip_link'],
            'joint_names': list(v['joint_names']), 'param_names': list(robot.param_names),
            'a_nominal': list(v['a_nominal']), 'tool_bound': v['tool_bound'],
            'chain': repr(robot.arm.chain)})

    def _open_estimate(self, v) -> Optional[estimate.EstimateWriter]:
        """Start from the estimate file's a_hat if it fits this robot; return its writer."""
        path = v['estimate_file']
        if not path:
            return None
        fingerprint = self._fingerprint(v)
        log = self.get_logger()
        try:
            stored = estimate.read_estimate_file(path, fingerprint, self._law.model.l)
        except estimate.EstimateRefused as err:
            log.warning(f'estimate_file refused, starting from a_nominal: {err}')
            stored = None
        if stored is not None:
            a, cal = stored
            self._law.set_a_hat(a)
            log.info(f'estimate_file {path}: starting from a_hat {self._law.a_hat} m')
            if cal is not None and self._learns_calibration():
                try:      # issue 25: the sensor's calibration too, where the filter learns it
                    self._law.fusion.seed(cal.rotation, cal.stamp_error)
                    log.info(f'estimate_file {path}: starting from the sensor calibration '
                             f'of the file: stamp error {cal.stamp_error * 1e3:.3f} ms, '
                             f'frame rpy {_rpy_deg(cal.rotation)} deg')
                except ValueError as err:
                    log.warning(f'estimate_file: calibration not taken ({err}); starting '
                                'from the nominal')
        elif not Path(path).exists():
            log.info(f'estimate_file {path}: none yet, starting from a_nominal')
        return estimate.EstimateWriter(Path(path), fingerprint)

    def _learns_calibration(self) -> bool:
        """Return whether the tip filter estimates the sensor's frame or stamp error (issue 25)."""
        c = self._law.config
        return c.sensor_fusion and (c.estimate_sensor_frame or c.estimate_stamp_error)

    def _stored_calibration(self) -> Optional[estimate.Calibration]:
        """Return the calibration to keep in estimate_file: the filter's, while it learns it."""
        f = self._law.fusion
        if not (self._learns_calibration() and f.primed):
            return None
        cal = f.calibration()
        return estimate.Calibration(tuple(map(tuple, cal.rotation.tolist())),
                                    float(cal.stamp_error))

    def _on_estimate_timer(self) -> None:
        """Hand a_hat to the writer thread (a slow or full disk never delays a tick)."""
        w = self._estimate
        if w is None:         # closed by shutdown
            return
        if w.error:
            if not self._estimate_error_logged:
                self._estimate_error_logged = True
                self.get_logger().error(f'estimate_file: {w.error}')
            return
        if self._law.status is Status.TRACKING:
            w.submit(self._law.a_hat, self._stored_calibration())

    def _config(self, values) -> LawConfig:
        """LawConfig of the values, the velocity limit at most the robot's slowest joint."""
        cfg = LawConfig.from_params(values)
        limit = min(self._robot.qdot_max)
        if cfg.max_joint_velocity > limit:
            cfg = replace(cfg, max_joint_velocity=limit)
        return cfg

    def _validate_parameters(self, parameters) -> SetParametersResult:
        """Refuse with a reason unless every value fits the table and the law is stable."""
        if self._law is not None and self._values['lock_parameters']:
            return SetParametersResult(successful=False, reason=(
                'lock_parameters is true: parameters are read-only after start-up; restart '
                'the node with the new values'))
        why = check_parameters(self._table, parameters)
        if why is None and self._law is not None:      # after start-up: the law must accept
            candidate = dict(self._values)
            candidate.update({p.name: plain(p.value) for p in parameters
                              if p.name in self._table})
            try:
                cfg = self._config(candidate)
                why = stable_rate_range(cfg, self._law.rate_hz) or self._law.task_refused(cfg)
            except LawError as err:
                why = str(err)
            path = None
            if why is None and any(p.name in PATH_PARAMS for p in parameters) \
                    and candidate['reference'] == 'path':
                try:     # issue 11: a new path, refused with a reason before anything moves
                    path = self._path(candidate)
                    if path == self._law._template:
                        path = None          # the same path: nothing to change
                    elif self._law.status is Status.TRACKING:
                        self._stop()      # the arm waits while the joint speeds are checked
                    if path is not None:
                        self._check_speeds(path, candidate, cfg)
                except ConfigError as err:
                    why = str(err)
            if why is None:
                self._pending = (candidate, cfg, path)
        if why:
            return SetParametersResult(successful=False, reason=why)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters) -> None:
        """Apply what ``_validate_parameters`` accepted (rclpy calls this after storing)."""
        if self._pending is None:     # declaration at start-up
            return
        candidate, cfg, path = self._pending
        self._pending = None
        self._values = candidate
        if cfg != self._law.config:
            self._law.set_config(cfg)
        ref = self._law.path
        if isinstance(ref, PoseReference):       # reference pose: the filter's live limits
            ref.set_limits(candidate['reference_max_speed'], candidate['reference_max_accel'])
        elif isinstance(ref, TrajectoryReference):     # for the trajectories taken from now on
            ref.set_limits(candidate['reference_max_speed'], candidate['reference_max_accel'],
                           candidate['reference_max_jump'])
        if path is not None:      # the next step approaches it from where the arm is
            self._law.set_path(path)
            self._markers = markers.LoopMarkers(path, candidate['frame_id'], self._law.model)
            self.get_logger().info(f'path {candidate["path"]} (T = {path.period:.4g} s): '
                                   'approaching it from where the arm is')
        self._timeout = candidate['measurement_timeout']
        self._pose_timeout = candidate['pose_timeout']
        self._latency = candidate['command_latency']
        self._stall.arm_command_timeout = candidate['arm_command_timeout']
        self._monitor_period = self._monitor_period_of(candidate['monitor_rate_hz'])
        self.get_logger().info('set ' + ', '.join(
            f'{p.name}={plain(p.value)}' for p in parameters))

    def _monitor_period_of(self, rate_hz: float) -> float:
        """Return the spacing of monitor ticks for ``monitor_rate_hz`` (0: every tick).

        Monitor ticks are control ticks, at least this far apart: half a control period is
        taken off so that a rate that divides the control rate keeps its exact spacing.
        """
        if rate_hz <= 0.0:
            return 0.0
        return 1.0 / rate_hz - 0.5 * self._period

    def _on_claimed(self) -> None:
        """Start the control timer: this controller owns its command topic (if active)."""
        if not self._enabled:
            return          # inactive: the timer starts at the activation
        self._t_last = (self._clock_ros.now().nanoseconds - self._epoch_ns) * 1e-9
        self._timer.reset()

    # ------------------------------------------------------------------- inputs
    def _reject(self, topic: str, err: InputRejected) -> None:
        self._counts[f'{topic}.{err.kind.value}'] += 1
        self._window['rejected'] += 1
        if err.kind in (Reject.UNKNOWN_NAME, Reject.MISSING_NAME):
            # a plant of another arm (or another description): refused, said loudly
            self._window['mismatch'] = (
                f'joint_states names do not match joint_names {list(self._values["joint_names"])}'
                f' of robot {self._robot.name}: {err}; refused')
            self.get_logger().error(self._window['mismatch'], throttle_duration_sec=2.0)
            return
        self.get_logger().warning(f'dropped {topic}: {err}', throttle_duration_sec=2.0)

    def _on_joint_state(self, msg: JointState) -> None:
        try:
            q, qdot, t_ns = self._js_reader.read(msg)
        except InputRejected as err:
            self._reject('joint_states', err)
            return
        self._js_history.add(t_ns, q, qdot)
        self._joints_received = (self._now_ns() - self._epoch_ns) * 1e-9

    def _on_reference_pose(self, msg: PoseStamped) -> None:
        """Take a new target for the pose reference filter; drop and count a bad one."""
        try:
            x, _ = self._ref_reader.read(msg)
            quat = None
            if self._law.orientation_reference is not None:     # task pose: its orientation
                o = msg.pose.orientation
                if (o.x, o.y, o.z, o.w) != (0.0, 0.0, 0.0, 0.0):  # all zero: position only
                    quat = read_orientation(msg)
        except InputRejected as err:
            self._reject('reference_pose', err)
            return
        ref = self._law.path
        last = ref.target if ref.target is not None else (
            self._pose.x if self._pose is not None else None)
        if last is None:
            self._counts['reference_pose.no_pose'] += 1
            self._window['rejected'] += 1
            self.get_logger().warning(f'dropped reference_pose: {NO_POSE}',
                                      throttle_duration_sec=2.0)
            return
        limit = self._values['reference_max_jump']
        if math.dist(x, last) > limit:
            self._counts['reference_pose.jump'] += 1
            self._window['rejected'] += 1
            self.get_logger().warning(
                f'dropped reference_pose: {math.dist(x, last):.4g} m from '
                f'{"the last target" if ref.target is not None else "the arm"} {list(last)}, '
                f'over reference_max_jump {limit:g} m', throttle_duration_sec=2.0)
            return
        ref.set_target(x)
        if quat is not None:
            self._law.set_orientation_goal(quat)

    def _on_reference_trajectory(self, msg: MultiDOFJointTrajectory) -> None:
        """Take a trajectory of the tip (core/trajectory.py); drop and count a bad one.

        Point times are header.stamp (zero: now) + time_from_start on the node clock, the
        law's time axis (:func:`read_trajectory`).
        """
        ref = self._law.path
        try:
            stamp_ns, offsets, pos, vel, acc = read_trajectory(
                msg, self._values['frame_id'], self._robot.m)
            now_ns = self._clock_ros.now().nanoseconds
            t_start = ((stamp_ns or now_ns) - self._epoch_ns) * 1e-9
            if not ref.started:
                if self._pose is None:
                    self._counts['reference_trajectory.no_pose'] += 1
                    self._window['rejected'] += 1
                    self.get_logger().warning(f'dropped reference_trajectory: {NO_POSE}',
                                              throttle_duration_sec=2.0)
                    return
                # not tracking yet: the reference is the arm, at rest (the jump is from it)
                ref.restart(self._pose.x, (0.0,) * self._robot.m,
                            (now_ns - self._epoch_ns) * 1e-9)
            times = [t_start + d for d in offsets]
            turn = None
            if self._law.orientation_reference is not None:     # task pose: orientations
                quats = read_trajectory_orientations(msg)
                if quats is not None:      # checked (speed, turn) before anything changes
                    turn = self._law.orientation_trajectory(t_start, times, quats)
            ref.replace(t_start, times, pos, vel, acc)
            if turn is not None:
                self._law.follow_orientation(turn)
        except TrajectoryRejected as err:
            self._counts[f'reference_trajectory.{err.kind.value}'] += 1
            self._window['rejected'] += 1
            self.get_logger().warning(f'dropped reference_trajectory ({err.kind.value}): {err}',
                                      throttle_duration_sec=2.0)

    def _on_pose(self, msg: PoseStamped) -> None:
        try:
            x, t_ns = self._pose_reader.read(msg)
        except InputRejected as err:
            self._reject('ee_pose', err)
            return
        now_ns = self._now_ns()
        received = (now_ns - self._epoch_ns) * 1e-9
        quat = None
        if self._measured_orientation:
            try:
                quat = read_orientation(msg)
            except InputRejected as err:
                self._reject('ee_pose', err)
                return
        self._pose = PoseSample(x, received, t_ns, quat)
        self._poses.append(self._pose)
        self._sensor.add(received, (now_ns - t_ns) * 1e-9)
        self._markers.trace.add(t_ns, x)

    # --------------------------------------------------------------- hot path
    def _on_tick(self) -> None:
        """One control period: newest measurement -> law.step -> publish."""
        t_ns = self._now_ns()
        t = (t_ns - self._epoch_ns) * 1e-9
        gap = t - self._t_last
        self._t_last = t
        joints_received, pose = self._joints_received, self._pose
        if joints_received is None or pose is None:
            return                                   # no command before the first valid pair
        self._n_ticks += 1
        if gap > LATE_TICK * self._period:
            self._n_late += 1
            if gap > self._window['max_gap']:
                self._window['max_gap'] = gap
        if gap < 0.0:                                # clock jumped back (e.g. sim time reset)
            self._n_clock_jumps += 1
            self._t_step = -math.inf
            self._rest_ns = -1
            self._t_monitor = -math.inf
            self._js_reader.reset_order()
            self._pose_reader.reset_order()
            self._js_history.clear()
            # stale until samples of the new time line arrive: zeros meanwhile
            self._joints_received = -math.inf
            self._pose = pose._replace(received=-math.inf)
            self._poses.clear()
            self._stop()
            return
        if not self._enabled or self._state is NodeState.HALTED:
            self._pub_cmd.publish(self._zero_msg())
            return
        fused = self._law.config.sensor_fusion
        # With the tip filter the joints carry the estimate between poses: each input has
        # its own timeout. Without it the pose is the measurement: both within one.
        timeout = self._timeout
        age = t - joints_received if fused else t - min(joints_received, pose.received)
        pose_stale = fused and t - pose.received > self._pose_timeout
        if age > timeout or pose_stale:
            if gap > 2.0 * self._period and age < 2.0 * timeout and \
                    t - pose.received < 2.0 * self._pose_timeout:
                return      # this tick is late: newer samples may wait behind it; decide next
            if self._state is not NodeState.STALE:
                self._n_stale += 1
                self._state = NodeState.STALE
                self._stale_reason = ('ee_pose older than pose_timeout' if age <= timeout
                                      else 'joint_states older than measurement_timeout')
            self._stop()
            return
        # q_dot at the pose's stamp is the newest joint state's, extrapolated if the pose is
        # newer: after a stall of both processes by up to the whole stall, at the velocity of
        # an arm that has stopped since (the 'both frozen' lurch). So the joint state's own
        # time is what the stall judge goes by (with the filter the pose's stamp does not enter
        # it: it may be a camera's 30-80 ms old). A re-prime waits for both samples newer than
        # the stop: one taken before it shows the arm as it was, and desired_pose would be
        # stamped before the restarted path clock (a 20-62 mm report, a lurch once).
        js_ns = self._js_history.newest_ns()
        if fused and pose.stamp_ns > js_ns:
            pose = self._pose_to_fuse(js_ns, pose)
        if min(pose.stamp_ns, js_ns) < self._stopped_ns and \
                self._law.status is not Status.TRACKING:
            return     # taken before the stop (queued behind a stall): it shows a moving arm
        t_x = (pose.stamp_ns - self._epoch_ns) * 1e-9    # when x was measured
        t_js = (js_ns - self._epoch_ns) * 1e-9
        t_law = t + self._latency        # plan for when the command will act
        q_x_error, t_fuse = None, t_x
        if fused:
            q, qdot = self._js_history.at(js_ns)           # the newest joint state
            # the joints at the pose's own instant, for a pose the filter has not seen
            # (and their velocity: the stamp error's Phi_dot, issue 25), interpolated
            # between joint states, with a bound on their error
            q_x, qdot_x = q, qdot
            if t_x > self._t_step:
                paired = self._js_history.pair(pose.stamp_ns)
                if paired is not None:
                    q_x, qdot_x, q_x_error = paired
                elif not self._law.fusion.primed or self._t_step == -math.inf or (
                        pose.stamp_ns > js_ns and self._law.status is not Status.TRACKING):
                    return     # (re-)prime on a pose between joint states: wait for one
                else:          # newer than the joints: fuse it later; older: never
                    t_fuse = self._t_step      # the last pose fused: nothing new
                    if pose.stamp_ns < js_ns:
                        self._t_step = t_x
            t_judge = t_js
        else:
            q, qdot = self._js_history.at(pose.stamp_ns)  # q at the same instant as x
            t_judge = min(t_x, t_js)
        stall = self._stall
        if self._law.status is Status.TRACKING and stall.late(t):
            verdict = stall.judge(t, t_judge, qdot, self._executed(stall, t_judge))
            if verdict is Verdict.WAIT:
                return            # no sample can tell yet what the arm did: decide next tick
            if verdict is Verdict.RESTARTED:   # moving on a command from before the stall
                self._n_stalls += 1
                self._window['stalls'] += 1
                self._n_restarted += 1
                self._stop()
                return
            if verdict is Verdict.STOPPED:     # the arm stood still: take it where it is
                if fused:
                    self._rest_ns = js_ns
                self._n_stalls += 1
                self._window['stalls'] += 1
                self._law.hold()
                self._t_monitor = -math.inf
        if self._resume.judge(t_judge, qdot) is Obeyed.NO:
            # a new driver's commands subscription not matched yet: re-prime once it obeys
            self._n_unobeyed += 1
            self._stop()
            return
        if t_fuse <= self._t_step:            # no new pose: the law predicts from the old one
            self._n_held += 1
        self._t_step = max(t_fuse, self._t_step)
        priming = self._law.status is not Status.TRACKING
        outliers = self._law.n_outliers
        try:
            if fused:
                res = self._law.step(t_law, q, qdot, pose.x, t_q=t_js, t_x=t_fuse, q_x=q_x,
                                     qdot_x=qdot_x, joints_at=self._joints_at,
                                     q_x_error=q_x_error, orientation=pose.orientation)
            else:
                res = self._law.step(t_law, q, qdot, pose.x, t_q=t_x, t_x=t_x,
                                     orientation=pose.orientation)
        except LawError as err:
            self._halt(str(err))
            return
        if self._law.n_outliers != outliers:
            self._on_outlier()
            if self._state is NodeState.HALTED:
                return
        if self._now_ns() - t_ns > self._stall.arm_command_timeout * 1e9:
            # This tick stood still after it read the clock (SIGSTOP, a GC pause, starvation):
            # the arm's driver has dropped the held command since, and this command, for an
            # instant long past, would restart the stopped arm at the old speed (0 to 0.59
            # rad/s live after a 400 ms freeze). Not sent: the law re-primes from the arm.
            self._n_dropped_late += 1
            self._law.hold()
            self._stopped_ns = self._now_ns()
            self._t_monitor = -math.inf
            return
        if priming:
            self._resume.start(t)
        self._state = NodeState.RUNNING
        self._t_command = t
        self._last = res
        if self._law.limit_code:
            self._limits_seen.add(self._law.limit_report)
        if res.saturated:
            self._n_saturated += 1
            self._window['saturated'] += 1
        cmd = self._cmd
        cmd.data = array('d', res.qdot_cmd)
        self._pub_cmd.publish(cmd)
        stall.sent(t, res.qdot_cmd)
        self._resume.sent(t, res.qdot_cmd)
        if t - self._t_monitor < self._monitor_period:
            return      # the monitor topics at monitor_rate_hz; always the first step after
            # a start, reset or stop (the re-primed a_hat and x_d are seen)
        self._t_monitor = t
        self._a_shown = res.a_hat
        self._a_msg.data = array('d', res.a_hat)
        self._pub_a.publish(self._a_msg)
        if pose.stamp_ns < self._rest_ns:
            # With the filter a stall may re-prime while the newest pose is from before
            # it, where the arm still moved: x_d of the restarted path means nothing at its
            # stamp (a 19 mm 'error' in the freeze test). e waits for a pose after the stop.
            self._t_monitor = -math.inf
            return
        # e as measured: the pose against x_d at the pose's own stamp (res.e is predicted)
        xd = self._law.desired(t_x)
        M = self._law.sensor_frame         # (issue 25) x_d back to the sensor frame
        if M is not None:
            xd = tuple((M @ np.asarray(xd)).tolist())
        x = pose.x
        # m entries; task pose: then the orientation error log(R R_d^T), rad (the law's)
        self._e_msg.data = array('d', [a - b for a, b in zip(x, xd)] + list(res.e_o))
        self._pub_e.publish(self._e_msg)
        msg = self._xd_msg
        set_stamp(msg.header.stamp, pose.stamp_ns)
        p = msg.pose.position
        p.x, p.y = xd[0], xd[1]
        if len(xd) > 2:
            p.z = xd[2]
        ref = self._law.orientation_reference
        if ref is not None and ref.active:      # task pose: R_d at the pose's stamp
            set_orientation(msg, orientation.quaternion(ref.at(t_x)))
        self._pub_xd.publish(msg)
        if self._law.fusion.calibrating and self._law.fusion.primed:
            self._publish_calibration(pose.stamp_ns)

    def _executed(self, stall: StallMonitor, t_m: float) -> Optional[float]:
        """Return the share of the held command's displacement the arm made by ``t_m``.

        core/stall.py's ``executed``, from the joint states; None if they cannot tell.
        """
        u = stall.command
        uu = sum(v * v for v in u)
        span = t_m - stall.t_start
        if uu == 0.0 or span <= 0.0:
            return None
        before = self._js_history.pair(self._epoch_ns + int(round(stall.t_start * 1e9)))
        after = self._js_history.pair(self._epoch_ns + int(round(t_m * 1e9)))
        if before is None or after is None:
            return None
        return sum((b - a) * v for a, b, v in zip(before[0], after[0], u)) / (uu * span)

    def _joints_at(self, t: float):
        """Return (q, q_dot) of the joint states at law time ``t`` (s since the epoch)."""
        return self._js_history.at(self._epoch_ns + int(round(t * 1e9)))

    def _publish_calibration(self, stamp_ns: int) -> None:
        """``sensor_calibration``: the estimated rotation base -> sensor frame (issue 25).

        The translation is left 0: c holds the frame's shift and the model's constant error
        together, which the motion cannot tell apart.
        """
        cal = self._law.fusion.calibration()
        msg = self._cal_msg
        set_stamp(msg.header.stamp, stamp_ns)
        qx, qy, qz, qw = rotation_quaternion(_rotation3(cal.rotation))
        r = msg.transform.rotation
        r.x, r.y, r.z, r.w = qx, qy, qz, qw
        self._pub_cal.publish(msg)

    def _zero_msg(self) -> Float64MultiArray:
        self._cmd.data = self._zero
        return self._cmd

    def _pose_to_fuse(self, js_ns: int, newest: PoseSample) -> PoseSample:
        """Return the newest pose not after the joint state ``js_ns`` and not fused yet.

        A pose stamped after the newest joint state is paired once a newer joint state
        comes; a sensor that stamps each pose just after a joint state (a relay stamping
        with now) would otherwise have it replaced by the next pose first, every time: the
        filter would never prime, or never be corrected again. ``newest`` if none.
        """
        t_fused = self._epoch_ns + self._t_step * 1e9
        for sample in reversed(self._poses):
            if sample.stamp_ns <= js_ns:
                return sample if sample.stamp_ns > t_fused else newest
        return newest

    def _stop(self) -> None:
        """Zero command; the law holds and re-primes, on the path where the arm is, on new data."""
        self._law.hold()
        self._pub_cmd.publish(self._zero_msg())
        self._stopped_ns = self._now_ns()
        self._t_monitor = -math.inf       # the re-primed step is published in full

    def _on_outlier(self) -> None:
        """Count a pose dropped by the tip filter's gate: count it; a run of them stops the arm."""
        self._counts['ee_pose.outlier'] += 1
        self._window['rejected'] += 1
        run, limit = self._law.fusion.consecutive_outliers, self._values['sensor_outlier_limit']
        upd = self._law.last_update
        if run >= limit:
            self._halt(f'{run} ee_pose outliers in a row (sensor_outlier_limit {limit}; the '
                       f'last {upd.distance:.3g} sigmas from the prediction): the sensor or the '
                       'model is wrong')
        elif 2 * run >= limit:
            self.get_logger().warning(
                f'{run} ee_pose outliers in a row, the last {upd.distance:.3g} sigmas from the '
                f'prediction; the arm stops at {limit} (sensor_outlier_limit)',
                throttle_duration_sec=1.0)

    def _halt(self, reason: str) -> None:
        self._state = NodeState.HALTED
        self._halt_reason = reason
        self._pub_cmd.publish(self._zero_msg())
        self.get_logger().error(f'halted with zero commands: {reason}; call ~/reset')

    # ------------------------------------------------------------------ services
    def _locked(self, service: str, response):
        """Refuse a service call with lock_services set; return the response, or None."""
        if not self._values['lock_services']:
            return None
        response.success = False
        response.message = (f'lock_services is true: {service} is refused for every caller; '
                            'restart the node to change its state')
        self.get_logger().warning(response.message, throttle_duration_sec=2.0)
        return response

    def _on_reset(self, request, response):
        if self._locked('~/reset', response):
            return response
        self._law.reset()
        self._t_monitor = -math.inf       # the first step after it is published in full
        self._js_reader.reset_order()
        self._pose_reader.reset_order()
        if self._state is NodeState.HALTED:
            self._state = NodeState.WAITING
            self._halt_reason = ''
        response.success = True
        response.message = ('a_hat back to nominal; filters and path time restart from the '
                            'current pose at the next valid measurement')
        self.get_logger().info('reset: ' + response.message)
        return response

    def _on_enable(self, request, response):
        """``~/enable``: the lifecycle's activate (true) and deactivate (false) transitions.

        So it always agrees with the lifecycle state. ``true`` on an active controller that
        stood down takes the topic if it is free now.
        """
        if self._locked('~/enable', response):
            return response
        label = self.lifecycle_state
        response.success = True
        if request.data and label == 'inactive':
            ok = self.trigger_activate() == TransitionCallbackReturn.SUCCESS
            response.success = ok
            response.message = ('enabled: activated; the law re-primes from the current pose, '
                                'at the path point nearest the arm' if ok else
                                'not enabled: the activate transition failed (see the log)')
        elif request.data:
            why = self._pub_cmd.resume()
            if why:
                response.success = False
                response.message = f'not enabled: {why}. {WHAT_TO_DO}'
                self.get_logger().error(response.message)
                return response
            response.message = 'enabled: already active'
        elif label == 'active':
            self.trigger_deactivate()
            response.message = ('disabled: deactivated (lifecycle inactive), zero command '
                                'sent, path time held, a_hat kept')
        else:
            response.message = f'disabled: already {label}'
        self.get_logger().info(response.message)
        return response

    # --------------------------------------------------------------- diagnostics
    @property
    def law(self) -> AdaptiveLaw:
        """Return the law this node steps (for inspection; change it through parameters)."""
        return self._law

    @property
    def last_step(self):
        """Return the newest StepResult of the law (None before the first step)."""
        return self._last

    def state(self) -> NodeState:
        """Return what the controller is doing (STOOD_DOWN, then DISABLED override the others)."""
        if self._law is None:
            return NodeState.UNCONFIGURED
        claim = self._pub_cmd.state
        if claim is Claim.STOOD_DOWN:
            return NodeState.STOOD_DOWN
        if not self._enabled and self._state is not NodeState.HALTED:
            return NodeState.DISABLED
        if claim is Claim.WATCHING:
            return NodeState.WATCHING
        return self._state

    def counts(self) -> Dict[str, int]:
        """Return the counters reported in diagnostics (rejected inputs by kind, events)."""
        out = {f'rejected.{k}': v for k, v in self._counts.items()}
        out.update({'ticks': self._n_ticks, 'late_ticks': self._n_late,
                    'saturated_commands': self._n_saturated, 'stale_events': self._n_stale,
                    'ticks_without_new_pose': self._n_held,
                    'clock_jumps_back': self._n_clock_jumps, 'arm_stalls': self._n_stalls,
                    'arm_moved_after_stall': self._n_restarted,
                    'late_commands_dropped': self._n_dropped_late,
                    'unobeyed_resumes': self._n_unobeyed})
        return out

    def diagnostic_status(self) -> DiagnosticStatus:
        """Build the DiagnosticStatus of the last period (and reset its window counters)."""
        state = self.state()
        if state is NodeState.UNCONFIGURED:
            return self._unconfigured_status()
        w = self._window
        res = self._last
        level, notes = DiagnosticStatus.OK, []
        if state in (NodeState.STALE, NodeState.HALTED, NodeState.STOOD_DOWN):
            level = DiagnosticStatus.ERROR
        elif state in (NodeState.WAITING, NodeState.DISABLED, NodeState.WATCHING):
            level = DiagnosticStatus.WARN
        claim = self._pub_cmd.describe()
        if claim and state not in (NodeState.STOOD_DOWN, NodeState.WATCHING):
            notes.append(claim)
        if w['mismatch']:
            level = DiagnosticStatus.ERROR
            notes.append(w['mismatch'])
        if w['rejected']:
            notes.append(f'{w["rejected"]} inputs rejected')
        if w['saturated']:
            notes.append(f'{w["saturated"]} commands saturated')
        if w['stalls']:
            notes.append(f'{w["stalls"]} stalls with the arm stopped: re-primed')
        silent = (self._now_ns() - self._epoch_ns) * 1e-9 - self._t_command
        if state is NodeState.RUNNING and silent > max(self._timeout, 10 * self._period):
            level = DiagnosticStatus.ERROR
            notes.append(f'no command computed for {silent:.3g} s')
        if state is NodeState.STALE and self._stale_reason:
            notes.append(self._stale_reason)
        names = self._values['joint_names']
        limits = self._limits_seen
        if limits.held:
            # issue 26: the command stage held a joint short of its margin
            notes.append('joint_limit: ' + limits.describe(names))
        if res is not None and state is NodeState.RUNNING and \
                res.sigma_min < self._values['singular_threshold']:
            notes.append(f'near singular (sigma_min {res.sigma_min:.3g} m)')
        if notes and level == DiagnosticStatus.OK:
            level = DiagnosticStatus.WARN
        message = state.value + (f': {self._halt_reason}' if state is NodeState.HALTED else '')
        if state in (NodeState.STOOD_DOWN, NodeState.WATCHING):
            message += f': {claim}'
        if notes:
            message += '; ' + ', '.join(notes)
        if limits.avoiding:      # normal operation, but Eq. (26c)'s return is not kept
            message += ('; repeatability traded to keep away from the limits of '
                        + ', '.join(names[j] for j in sorted(limits.avoiding)))
        robot = self._robot
        structure = robot.structure
        values = {'state': state.name.lower(), 'lifecycle_state': self.lifecycle_state,
                  'law_status': self._law.status.value,
                  'robot': robot.name, 'parameters': ', '.join(robot.param_names),
                  'structure': structure.describe(),
                  'unobservable_held_at_nominal': ', '.join(structure.unobservable),
                  'merged': '; '.join(f'{p} = {" + ".join(o)}' for p, o in structure.merged),
                  'never_commanded': ', '.join(structure.uncommanded)}
        if res is not None:
            values.update({
                'error_norm_m': f'{math.sqrt(sum(c * c for c in res.e)):.6g}',
                'a_hat_m': '[' + ', '.join(f'{a:.6g}' for a in res.a_hat) + ']',
                'sigma_min_m': f'{res.sigma_min:.6g}',
                'path_time_s': f'{res.path_time:.6g}',
                'repeat_weight_K': f'{res.K:.6g}',
            })
        seen, back = self._law.period_return
        values['period_end_return_rad'] = 'none' if seen is None else f'{seen[0]:.3g}'
        values['period_end_self_motion_rad'] = 'none' if seen is None else f'{seen[1]:.3g}'
        values['time_to_go_return'] = str(back).lower()    # derivation section 15
        values['actuator_lag_s'] = f'{self._law.actuator_lag:.6g}'       # planned for
        values['actuator_lag_estimate_s'] = f'{self._law.actuator_lag_estimate:.6g}'
        values.update({k: str(v) for k, v in self.counts().items()})
        values.update(self._pub_cmd.diagnostic_values())
        if self._estimate is not None:
            values['estimate_file'] = str(self._estimate.path)
            values['estimate_writes'] = str(self._estimate.writes)
            if self._estimate.error:
                level = DiagnosticStatus.ERROR
                message += f'; estimate_file: {self._estimate.error}'
        values.update(limits.values(names, self._law.limit_report))
        self._limits_seen = LimitWindow()
        values['max_tick_gap_ms'] = f'{w["max_gap"] * 1e3:.3g}'
        rate, age50, age_max = self._sensor.summary()
        values['sensor_rate_hz'] = 'none' if rate is None else f'{rate:.4g}'
        values['sensor_latency_ms'] = 'none' if age50 is None else \
            f'p50 {age50 * 1e3:.3g}, max {age_max * 1e3:.3g}'
        noise = self._law.fusion.noise_estimate
        values['sensor_noise_mm'] = 'none' if noise is None else f'{noise * 1e3:.3g}'
        values['sensor_fusion'] = str(self._law.config.sensor_fusion).lower()
        f = self._law.fusion
        if f.calibrating:
            cal = f.calibration()
            learnt = ', '.join(f'{n} {"learnt" if k else "held"}'
                               for n, k in zip(('roll', 'pitch', 'yaw')[-f.nw:] + ('stamp',),
                                               cal.learnt))
            values['stamp_error_ms'] = f'{cal.stamp_error * 1e3:.3f}'
            values['sensor_frame_rpy_deg'] = _rpy_deg(cal.rotation)
            values['sensor_calibration'] = learnt
        values['scheduler'] = getattr(self, 'scheduler', 'SCHED_OTHER')
        self._window = {'rejected': 0, 'saturated': 0, 'max_gap': 0.0, 'stalls': 0,
                        'mismatch': ''}
        return DiagnosticStatus(
            level=level, name=f'{self.get_name()}: adaptive tracking controller',
            message=message, hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=v) for k, v in values.items()])

    def _unconfigured_status(self) -> DiagnosticStatus:
        """Return the status before configure, or after a refused one (ERROR with the reason)."""
        name = self.get_fully_qualified_name()
        if self._refused:
            level = DiagnosticStatus.ERROR
            message = f'unconfigured: configuration refused: {self._refused}'
        else:
            level = DiagnosticStatus.WARN
            message = (f'{NodeState.UNCONFIGURED.value}; ros2 lifecycle set {name} configure'
                       if self.lifecycle_state == 'unconfigured' else
                       f'{self.lifecycle_state}: sending nothing')
        values = {'state': NodeState.UNCONFIGURED.name.lower(),
                  'lifecycle_state': self.lifecycle_state,
                  'configure_refused': self._refused,
                  'robot': self._robot.name if self._robot is not None else 'none'}
        return DiagnosticStatus(
            level=level, name=f'{self.get_name()}: adaptive tracking controller',
            message=message, hardware_id=name,
            values=[KeyValue(key=k, value=v) for k, v in values.items()])

    def _on_markers(self) -> None:
        """Publish the markers at 10 Hz while anyone subscribes: the arm is drawn with a_hat."""
        if not self._enabled or self._pub_markers.get_subscription_count() == 0:
            return
        pose, res = self._pose, self._last
        arm, turn = (), {}
        if pose is not None and res is not None and len(self._js_history):
            # drawn with the a_hat the monitor topic published (monitor_rate_hz)
            a_hat = res.a_hat if self._a_shown is None else self._a_shown
            q = self._js_history.at(pose.stamp_ns)[0]
            arm = (q, a_hat, pose.x)
            ref = self._law.orientation_reference
            if ref is not None and ref.active:
                # task pose: the tool's orientation and R_d at the pose's stamp, as e_o has them
                t_x = (pose.stamp_ns - self._epoch_ns) * 1e-9
                xd = self._law.desired(t_x)
                M = self._law.sensor_frame
                if M is not None:
                    xd = tuple((M @ np.asarray(xd)).tolist())
                tool = (orientation.quaternion_matrix(pose.orientation)
                        if self._measured_orientation and pose.orientation is not None
                        else orientation.rotation(self._law.model, q))
                turn = dict(tool=tool, desired=(xd, ref.at(t_x)))
        self._pub_markers.publish(self._markers.build(self._clock_ros.now().to_msg(), *arm,
                                                      **turn))

    def _on_diagnostics(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self._clock_ros.now().to_msg()
        msg.status = [self.diagnostic_status()]
        self._pub_diag.publish(msg)

    # ------------------------------------------------------------------- shutdown
    @_transition
    def on_shutdown(self, state=None) -> TransitionCallbackReturn:
        """Send a zero last command and wait (up to 1 s) until reliable subscribers have it.

        The lifecycle's shutdown transition (run_node takes it on SIGINT/SIGTERM), from any
        state. With ``estimate_file``, then write the last a_hat (if the law ever tracked).
        """
        try:
            if self._pub_cmd is not None:
                self._stop_commanding()
                self._timer.cancel()
                self._pub_cmd.release()
            self._enabled = False
        finally:
            self._close_estimate()
        return TransitionCallbackReturn.SUCCESS

    def _close_estimate(self) -> None:
        """Write the last a_hat (if the law ever tracked) and stop the estimate writer."""
        if self._estimate is None:
            return
        w, self._estimate = self._estimate, None
        tracked = self._last is not None
        w.close(self._law.a_hat if tracked else None,
                calibration=self._stored_calibration() if tracked else None)
        if w.error:
            self.get_logger().error(f'estimate_file: {w.error}')
        elif tracked:
            self.get_logger().info(f'estimate_file {w.path}: wrote the last a_hat '
                                   f'{self._law.a_hat} m')

    def _stop_commanding(self, what: str = 'stopped') -> None:
        if self._pub_cmd.state is not Claim.OWNED:
            self.get_logger().info(f'{what}: sent nothing (not commanding: '
                                   f'{self._pub_cmd.state.name.lower()})')
            return
        t0 = time.monotonic()
        acked = False
        for _ in range(10):
            self._pub_cmd.publish(self._zero_msg())
            acked = self._pub_cmd.wait_for_all_acked(Duration(seconds=0.1))
            if acked:
                break
        self.get_logger().info(
            f'{what}: sent a zero command ({"acknowledged" if acked else "not acknowledged"}'
            f' by all subscribers after {time.monotonic() - t0:.3f} s)')


class LimitWindow:
    """What the law's joint-limit stage did over one diagnostics period (issue 26)."""

    def __init__(self):
        self.held = {}           # joint -> least distance to its limit while held, rad
        self.avoiding = set()    # joints the null-space push acted on
        self.cut = 0             # ticks whose task velocity a limit cut

    def add(self, report) -> None:
        """Take the report of a tick whose stage acted."""
        for j, d in zip(report.bounded, report.bounded_distance):
            self.held[j] = min(self.held.get(j, math.inf), d)
        self.avoiding.update(report.avoiding)
        if report.code & joint_limits.TASK_CUT:
            self.cut += 1

    def describe(self, names) -> str:
        """Name the joints held, how near their limits, and whether the path was left."""
        held = ', '.join(f'{names[j]} ({d:.3g} rad from its limit)'
                         for j, d in sorted(self.held.items()))
        if self.cut:
            return (f'{held} stopped short of its limit margin: the reference leads into '
                    f'the limit and is not followed ({self.cut} ticks); tracking resumes '
                    'when it comes back')
        return f'{held} braked towards its limit margin'

    def values(self, names, report) -> Dict[str, str]:
        """Return the diagnostics' key values of the period."""
        out = {'joint_limit_held': ', '.join(names[j] for j in sorted(self.held)),
               'joint_limit_cut_ticks': str(self.cut),
               'joint_limit_avoiding': ', '.join(names[j] for j in sorted(self.avoiding))}
        if report is not None:
            out['nearest_joint_limit'] = f'{names[report.nearest]} {report.distance:.4g} rad'
        return out


def main(args=None) -> int:
    """Entry point of the ``controller`` executable."""
    return run_node(ControllerNode, args, logger_name='adaptive_tracker')


if __name__ == '__main__':
    import sys
    sys.exit(main())
