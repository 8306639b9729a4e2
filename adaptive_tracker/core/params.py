"""One table of every node parameter: type, default, range, unit, description.

This is the single source of truth (in the spirit of ros2_controllers'
generate_parameter_library): the nodes declare and validate from it, the
YAML files in ``config/`` and the parameter tables in ``README.md`` are
checked against it by ``test/test_params_table.py``, and
``python -m adaptive_tracker.core.params`` prints the README tables.
"""

from dataclasses import dataclass
import math
from typing import Any, Optional, Sequence, Tuple

# Paper, Sec. 4.1.
PAPER_A_TRUE = (0.3, 0.3, 0.1, 0.2)
PAPER_A_NOMINAL = (0.25, 0.25, 0.12, 0.18)
PAPER_Q_INI = (0.0, 0.0, math.pi / 2, 0.0)
DEFAULT_JOINTS = ('joint1', 'joint2', 'joint3', 'joint4')
COMMAND_TIMEOUT = 0.05   # s: the plant's command_timeout, and what the controller expects
#: Hz: the monitor topics' default rate; each matched publish costs 50-130 us, a law step's
#: several (docs/performance.md, section (g))
MONITOR_RATE_HZ = 50.0


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: the facts a node declaration, a YAML file and the docs share."""

    name: str
    default: Any
    description: str
    unit: str = ''
    lo: Optional[float] = None   # inclusive bounds; for arrays, of every element
    hi: Optional[float] = None
    read_only: bool = False
    choices: Optional[Tuple[str, ...]] = None

    @property
    def kind(self) -> str:
        """Type name: 'double', 'integer', 'bool', 'string', 'double[]' or 'string[]'."""
        d = self.default
        if isinstance(d, bool):
            return 'bool'
        if isinstance(d, int):
            return 'integer'
        if isinstance(d, float):
            return 'double'
        if isinstance(d, str):
            return 'string'
        if isinstance(d, tuple) and d and isinstance(d[0], str):
            return 'string[]'
        return 'double[]'

    def check(self, value: Any) -> Optional[str]:
        """Return why ``value`` is not acceptable, or None if it is.

        Integers are accepted for doubles (``ros2 param set /n k1 2`` sends one).
        """
        kind = self.kind
        if kind == 'bool':
            return None if isinstance(value, bool) else f'{self.name} must be a bool'
        if kind == 'string':
            if not isinstance(value, str):
                return f'{self.name} must be a string'
            if self.choices and value not in self.choices:
                return f'{self.name} must be one of {", ".join(self.choices)}, got {value!r}'
            return None
        if kind == 'string[]':
            if not all(isinstance(v, str) and v for v in value) or not len(value):
                return f'{self.name} must be a non-empty list of non-empty strings'
            if len(set(value)) != len(value):
                return f'{self.name} has duplicate entries'
            return None
        values = [value] if kind in ('double', 'integer') else list(value)
        if kind == 'double[]' and not values:
            return f'{self.name} must not be empty'
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return f'{self.name} must be a number, got {v!r}'
            if kind == 'integer' and not isinstance(v, int):
                return f'{self.name} must be an integer'
            if not math.isfinite(v):
                return f'{self.name} must be finite, got {v}'
            if self.lo is not None and v < self.lo:
                return f'{self.name} must be >= {self.lo:g} {self.unit}'.rstrip()
            if self.hi is not None and v > self.hi:
                return f'{self.name} must be <= {self.hi:g} {self.unit}'.rstrip()
        return None


P = ParamSpec
#: The robot description, shared by controller and plant (core/robots.py, docs/robots.md).
ROBOT_PARAMS: Sequence[ParamSpec] = (
    P('robot', 'planar4', 'Robot: a shipped name (planar4, panda, ur5) or a path to a DH '
      'YAML or URDF file; ignored when robot_description is set', read_only=True),
    P('robot_description', '', 'URDF XML of the robot (as robot_state_publisher takes it); '
      'empty: use robot', read_only=True),
    P('base_link', '', 'First link of the URDF chain; empty: the root link', read_only=True),
    P('tip_link', '', 'Last link of the URDF chain (the tool flange); empty: the single leaf '
      'below base_link', read_only=True),
)
#: The controller's parameters that shape its path (core.paths.path_from_params): a change
#: builds, checks and approaches the new path.
PATH_PARAMS = ('path', 'path_center', 'path_size', 'path_omega', 'path_plane_rpy',
               'path_size2', 'path_ratio', 'path_phase', 'path_waypoints', 'path_duration',
               'path_closed')
#: Parameters that default to the robot's value when not set explicitly.
FROM_ROBOT = {'joint_names': 'joint_names', 'a_nominal': 'nominal', 'q_ini': 'q_ini',
              'q0': 'q_ini'}
#: Both nodes of the loop (tracker issue 14): on a shared host the kernel may keep a Python
#: node runnable but off the CPU for tens of ms, past measurement_timeout (docs/reliability.md).
REALTIME_PRIORITY = P(
    'realtime_priority', 0, 'SCHED_FIFO priority (1-99) given to every thread of the node at '
    'start-up, as ros2_control does for its loop; 0: the normal scheduler. Refused with a '
    'warning (and the normal scheduler kept) without CAP_SYS_NICE or an rtprio limit',
    '', 0, 99, read_only=True)

#: The arm's side of signed commands (core/signing.py): the plants and command_gate.
VERIFY_PARAMS: Sequence[ParamSpec] = (
    P('command_key_file', '', 'Secret key file (hex, mode 0600; tools/security keygen '
      'writes one): a command is obeyed only if its HMAC-SHA256 verifies with this key (or '
      'command_key_file_next) and its counter is newer than the last obeyed; others are '
      'rejected and counted as rejected.command.bad_mac, .replay or .unsigned (README, Signed '
      'commands). Refused at start-up if group or others can read it; empty: no check',
      read_only=True),
    P('command_key_file_next', '', 'Second key file accepted as well, during a key rotation '
      '(the same rules); empty: none', read_only=True),
)

CONTROLLER_PARAMS: Sequence[ParamSpec] = (
    # structure (read-only)
    *ROBOT_PARAMS,
    P('rate_hz', 500.0, 'Control rate of the law step timer', 'Hz', 10.0, 2000.0,
      read_only=True),
    P('joint_names', DEFAULT_JOINTS, 'Joint order of the command vector; joint_states are '
      "matched by name. Not set: the robot's", read_only=True),
    P('a_nominal', PAPER_A_NOMINAL, "Nominal lengths a_k^n (the robot's parameters, "
      "magnitudes), the start value of a_hat. Not set: the robot's", 'm', 1e-3, 10.0,
      read_only=True),
    P('q_ini', PAPER_Q_INI, 'Home pose q_ini the repeatability term returns to (Eq. 23). '
      "Not set: the robot's", 'rad', -2 * math.pi, 2 * math.pi, read_only=True),
    P('path', 'circle', 'Reference path, in the plane of path_plane_rpy (reference path); '
      'live: a change approaches the new path from where the arm is',
      choices=('circle', 'cardioid', 'figure_eight', 'ellipse', 'lissajous', 'waypoints')),
    P('path_center', (0.4, 0.3), 'Path centre offset (circle, ellipse, lissajous: centre; '
      'cardioid: offset; figure_eight: crossing point; waypoints: their origin), one entry '
      'per task coordinate (2 planar, 3 spatial); unused with path_start current', 'm',
      -10.0, 10.0),
    P('path_size', 0.2, 'Circle radius; cardioid scale (0.1 in the paper); figure_eight '
      'half width; ellipse and lissajous: the radius along u1', 'm', 1e-4, 10.0),
    P('path_omega', 2.0, 'Angular rate of the path; period T = 2*pi/path_omega (not '
      'waypoints: path_duration)', 'rad/s', 1e-3, 100.0),
    P('path_plane_rpy', (0.0, 0.0, 0.0), 'Plane of the path: the x-y plane turned by roll '
      'about x, then pitch about y, then yaw about z (fixed axes, URDF rpy); in-plane axes '
      'u1, u2 are its turned x and y. Planar arm: roll = pitch = 0', 'rad', -2 * math.pi,
      2 * math.pi),
    P('path_start', 'center', 'center: the path is placed by path_center (the paper); '
      'current: it begins where the arm is when tracking starts (circle centre x0 - R u1)',
      choices=('center', 'current'), read_only=True),
    P('frame_id', 'base_link', 'Frame expected on ee_pose and stamped on outputs',
      read_only=True),
    # --- references (issue 11): the path library's shapes, streamed references, approach
    P('path_size2', 0.1, 'ellipse and lissajous: the radius along u2 (must be > 0)', 'm',
      1e-4, 10.0),
    P('path_ratio', (3.0, 2.0), 'lissajous: frequencies (p, q), coprime positive integers: '
      '(a, b) = (R sin(p w tau + phase), R2 sin(q w tau))', '', 1.0, 100.0),
    P('path_phase', 0.0, 'lissajous: phase of the u1 motion', 'rad', -2 * math.pi,
      2 * math.pi),
    P('path_waypoints', (0.1, 0.1, -0.1, 0.1, -0.1, -0.1, 0.1, -0.1), 'waypoints: in-plane '
      '(a, b) pairs relative to path_center, flat [a0, b0, a1, b1, ...]; closed: at least 3 '
      'points, open: at least 2', 'm', -10.0, 10.0),
    P('path_duration', 4.0, 'waypoints: time once through the points (the period when '
      'closed)', 's', 1e-3, 1e4),
    P('path_closed', True, 'waypoints: true a periodic C2 spline back to the first point; '
      'false a clamped spline that stops at the last point and holds it'),
    P('reference', 'path', 'Source of x_d: path (the path library, periodic), pose (targets '
      'on reference_pose through a limited reference filter) or trajectory '
      '(reference_trajectory, interpolated)', choices=('path', 'pose', 'trajectory'),
      read_only=True),
    P('reference_max_speed', 0.2, 'Cartesian speed limit of the pose reference filter and '
      'of an accepted reference_trajectory', 'm/s', 1e-3, 10.0),
    P('reference_max_accel', 1.0, 'Cartesian acceleration limit of the pose reference '
      'filter and of an accepted reference_trajectory', 'm/s^2', 1e-3, 100.0),
    P('reference_max_jump', 0.1, 'A reference_pose target farther than this from the last '
      'one (or, first, from the arm), or a trajectory starting farther from the reference, '
      'is dropped', 'm', 1e-4, 10.0),
    P('k_null', 1.0, 'Constant null-space gain K of Eq. (26c) for streamed references '
      '(pose, trajectory), which have no period for Eq. (27)', '1/s', 0.0, 1e3),
    # the tool's orientation (issue 28, core/orientation.py; docs/derivation.md, section 14)
    P('task', 'position', "What the law tracks: position, the tip's position only (m = 3, "
      'the redundancy to Eq. (26c)); pose, the position (adaptive) and the orientation of '
      'the last frame (exact from the joint angles), a 6-D task: the repeatability term '
      'keeps what is left of the null space (none on a 6-joint arm: it is off there). '
      'Spatial arms only', choices=('position', 'pose'), read_only=True),
    P('orientation_reference', 'hold', 'task pose: hold, the orientation at the start of '
      'tracking; fixed, orientation_rpy in frame_id; path, the tool z axis along the path '
      "plane's normal (the shortest turn from the start). A change is reached within "
      'reference_max_angular_speed', choices=('hold', 'fixed', 'path')),
    P('orientation_rpy', (0.0, 0.0, 0.0), 'task pose, orientation_reference fixed: the tool '
      'orientation, roll, pitch, yaw (fixed axes, URDF rpy) in frame_id', 'rad',
      -2 * math.pi, 2 * math.pi),
    P('orientation_gain', 20.0, 'task pose: rate k_o at which the orientation error decays '
      '(d phi/dt = -k_o phi)', '1/s', 1e-3, 1e3),
    P('orientation_weight', 0.1, 'task pose: weight w_o of the orientation rows against the '
      'position rows in the damped pseudo-inverse (a length: rad to m); no effect while the '
      '6-D task is solved exactly, it shares out the damping near a singularity', 'm/rad',
      1e-4, 10.0),
    P('reference_max_angular_speed', 0.2, 'task pose: peak angular speed of a turn of the '
      'orientation reference (a new orientation_rpy or orientation_reference, or the start '
      'away from it), a rest-to-rest min-jerk turn', 'rad/s', 1e-3, 10.0),
    P('orientation_source', 'model', 'task pose: model, the orientation from the joint '
      "angles through the chain's rotations (exact for revolute joints); measured, "
      "ee_pose's orientation (a sensor that measures it)", choices=('model', 'measured'),
      read_only=True),
    P('approach_speed', 0.1, 'Peak Cartesian speed of the straight-line approach to the '
      "reference's first point when tracking starts away from it (lowered to keep the "
      'joints within max_joint_velocity and max_joint_acceleration)', 'm/s', 1e-3, 10.0),
    P('approach_distance', 0.01, 'Tracking that starts (start-up, enable, reset, a path '
      "change, the end of a stale measurement) farther than this from the reference's first "
      'point approaches it first; nearer, the smooth start alone takes it', 'm', 0.0, 10.0),
    P('max_joint_acceleration', 20.0, 'Joint acceleration the approach is planned within '
      '(the command changes by at most this times the period per tick during it), and the '
      'deceleration a joint nearing its limit margin is braked with',
      'rad/s^2', 1e-3, 1e4),
    # joint position limits (issue 26, core/joint_limits.py)
    P('joint_limit_margin', 0.05, "No command drives a joint within this of its limit (the "
      "robot description's lower/upper): the velocity towards it is braked within "
      'max_joint_acceleration and the task re-solved with the other joints; a joint inside '
      'the margin may only move back. The start-up and live path checks refuse a path that '
      'needs a joint there', 'rad', 0.0, 0.5),
    P('joint_limit_gain', 120.0, 'Weight k_lim of the null-space push away from a joint limit, '
      'next to the repeatability term of Eq. (26c): k_lim (zone - d)^2 / zone at a distance '
      'd < joint_limit_zone from the margin; 0: no avoidance', '1/s', 0.0, 1e3),
    P('joint_limit_zone', 0.05, 'Width of the zone beyond joint_limit_margin in which the '
      'avoidance push acts (outside it the law is unchanged)', 'rad', 0.0, 2.0),
    P('command_claim_wait', 4.0, 'Watch period after start-up: another publisher on '
      'joint_velocity_commands seen by then makes this controller stand down; nothing is sent '
      'before it ends', 's', 0.0, 60.0, read_only=True),
    P('autostart', True, 'Configure and activate at start-up, as a plain node does; false: '
      'start unconfigured and wait for the lifecycle transitions (ros2 lifecycle set '
      '/adaptive_tracker configure, then activate; README, Managed bring-up)',
      read_only=True),
    P('lock_parameters', False, 'Refuse every parameter change after start-up (gains fixed '
      'for a production cell)', read_only=True),
    P('lock_services', False, 'Refuse ~/enable and ~/reset (true or false) from every '
      'caller: no other node may start, stop or reset this controller (stop it with SIGINT '
      'or SIGTERM: it sends a zero command)', read_only=True),
    P('command_key_file', '', 'Secret key file (hex; tools/security keygen writes one, mode '
      '0600): every command is signed with it, HMAC-SHA256 over a counter, the sender and '
      'the data (README, Signed commands). Refused at start-up if group or others can read '
      'it; empty: commands unsigned', read_only=True),
    # gains (live)
    P('k1', 50.0, 'Gain k1 of Eqs. (26b), (26d)', '1/s', 1e-6, 1e4),
    P('k2', 10.0, 'Gain k2 of Eq. (26b)', '1/s', 1e-6, 1e4),
    P('k3', 50.0, 'Gain k3 of Eqs. (26b), (26d)', '1/s^2', 0.0, 1e6),
    P('gamma', 10.0, 'Gain Gamma_1 of the filtered-prediction term of Eq. (26d)', '', 0.0,
      1e4),
    P('k_max', 10.0, 'Peak repeatability weight K_max of Eq. (27)', '1/s', 0.0, 1e3),
    P('k_return', 2.0, 'task pose: time-to-go weight c of the return to q_ini, added to '
      "Eq. (27)'s K over the second half of each period as c (1/(T - phase) - 2/T), K h at "
      'most 0.5: the null-space motion and its velocity are back at q_ini at each period end '
      '(docs/derivation.md, section 14.5). Task position: only from a period end at which '
      'the self-motion was past return_tolerance. 0: Eq. (27) alone', '',
      0.0, 100.0),
    P('return_tolerance', 0.005, 'task position: a period end with a self-motion N (q - '
      'q_ini) above this (N the null-space projector of J_hat) turns on the time-to-go '
      'return of k_return for the rest of the path (Eq. (27) alone lags the self-motion by '
      'about its speed / K_max; docs/derivation.md, section 15); reported in /diagnostics',
      'rad', 0.0, 10.0),
    P('lam', 40.0, 'Filter constant lambda of Eqs. (4), (12)', '1/s', 1e-3, 1e4),
    P('adaptation', True, 'Update a_hat by Eq. (26d); off holds a_hat'),
    P('repeatability', True, 'Null-space return to q_ini, Eqs. (26c), (27)'),
    P('smooth_start', True, 'Ramp the path time from zero speed (off: the paper)'),
    P('smooth_start_duration', 0.5, 'Length of the path-time ramp', 's', 1e-3, 100.0),
    # safety
    P('max_joint_velocity', 5.0, 'Limit of every joint velocity command; the whole vector '
      'is scaled so its direction is kept', 'rad/s', 1e-3, 100.0),
    P('measurement_timeout', 0.05, 'A joint state older than this stops the arm (and a pose '
      'older than it, with sensor_fusion off)', 's', 1e-3, 10.0),
    # the task-space sensor (issue 24, core/fusion.py)
    P('sensor_fusion', True, 'Act on the tip estimate that fuses joints, model and ee_pose '
      '(docs/derivation.md, section 11); off: on each raw ee_pose sample, as the paper (for '
      'an exact sensor only)'),
    P('sensor_noise', 0.0, "The sensor's noise sigma per axis, as its datasheet gives it; the "
      'filter uses the larger of this and its online estimate (0: the estimate alone)', 'm',
      0.0, 0.1),
    P('sensor_outlier_gate', 6.0, 'A pose further than this many sigmas of the innovation '
      'from the prediction is an outlier: dropped, counted, never adapted on', '', 1.0,
      1e6),
    # the sensor's calibration (issue 25, core/fusion.py; docs/derivation.md, section 13)
    P('sensor_frame_rpy', (0.0, 0.0, 0.0), "Nominal rotation of the sensor's frame (frame_id) "
      'against the base, roll, pitch, yaw (fixed axes, URDF rpy); planar arm: yaw only. '
      'ee_pose and the path are in the sensor frame', 'rad', -2 * math.pi, 2 * math.pi),
    P('estimate_sensor_frame', True, "Learn the sensor frame's rotation online from "
      'sensor_frame_rpy (with sensor_fusion). Best with estimate_stamp_error: on a circle at '
      "constant speed a turn about the path's normal and a stamp error look alike, and the "
      "start's change of speed tells them apart"),
    P('sensor_stamp_error', 0.0, "Nominal error of ee_pose's stamps: the stamp is the true "
      'sampling instant plus this (negative: the sample is younger than its stamp says)', 's',
      -0.5, 0.5),
    P('estimate_stamp_error', True, 'Learn the stamp error online from sensor_stamp_error, '
      'within max_stamp_error (with sensor_fusion); see estimate_sensor_frame'),
    P('max_stamp_error', 0.05, 'Bound of the estimated stamp error, +-', 's', 1e-4, 0.5),
    P('sensor_outlier_limit', 10, 'This many outliers in a row stop the arm with ERROR (the '
      'sensor or the model is wrong); WARN from half of it', '', 1, 100000),
    P('pose_timeout', 0.2, 'With sensor_fusion: an ee_pose older than this at a tick stops '
      'the arm (the joints and the model carry the estimate until then); the default lets a '
      '30 Hz camera with 60 ms of latency run', 's', 1e-3, 10.0),
    P('arm_command_timeout', COMMAND_TIMEOUT, 'How long the arm keeps executing a command '
      "when no newer one comes (its driver's timeout; the plant's command_timeout). After a "
      'stall, joint_states decide whether it did; this decides when they cannot (the arm too '
      'slow to tell)', 's', 1e-3, 10.0),
    P('command_latency', 0.0005, 'Time from publishing a command to the arm acting on it; '
      'each command is planned for the period starting that much later', 's', 0.0, 0.1),
    P('actuator_time_constant', 0.0, "Time constant of the arm's joint velocity loop (a "
      'first-order servo of bandwidth 1 / (2 pi T)): the law plans its commands and predicts '
      'the arm through it; 0: the arm moves at the commanded velocity at once', 's', 0.0,
      1.0),
    P('estimate_actuator_lag', True, 'With actuator_time_constant 0: estimate the time '
      "constant online from joint_states' velocities and plan for it once it exceeds one "
      'period (docs/derivation.md)'),
    P('damping', 0.01, 'Peak damping mu of the damped pseudo-inverse near singularities',
      'm', 0.0, 1.0),
    P('singular_threshold', 0.05, 'Smallest singular value of J_hat below which damping '
      'rises (the paper paths stay above 0.069)', 'm', 1e-6, 1.0),
    P('a_bound_ratio', 0.5, 'Projection bound: each a_hat stays within this fraction of its '
      'nominal value', '', 0.01, 0.99),
    P('tool_bound', 0.3, 'Longest unknown tool: the estimate of the offset that carries the '
      "tool (the robot's merged flange+tool parameter) may exceed its a_bound_ratio box by "
      'this; no effect on an arm without a tool', 'm', 0.0, 10.0, read_only=True),
    # monitor topics (issue 13: performance)
    P('monitor_rate_hz', MONITOR_RATE_HZ, 'Rate of the monitor topics link_length_estimate, '
      'tracking_error and desired_pose (the command goes out every tick); 0: every tick. '
      'Each is published on a control tick, desired_pose stamped like the ee_pose it was '
      'computed from', 'Hz', 0.0, 2000.0),
    # restarts (tracker issue 14, core/estimate.py)
    P('estimate_file', '', 'File that keeps a_hat across restarts, and the sensor '
      'calibration the tip filter learns (estimate_sensor_frame, estimate_stamp_error): '
      'written atomically every 5 s and on shutdown, read at start-up if it was written for '
      'the same robot model (a corrupt or mismatched file is refused with a warning); empty: '
      'off, start from a_nominal and the nominal calibration', read_only=True),
    REALTIME_PRIORITY,
)

PLANT_PARAMS: Sequence[ParamSpec] = (
    *ROBOT_PARAMS,
    P('rate_hz', 1000.0, 'Integration and publication rate', 'Hz', 10.0, 5000.0,
      read_only=True),
    P('joint_names', DEFAULT_JOINTS, "Joint names published in joint_states. Not set: the "
      "robot's", read_only=True),
    P('a_true', PAPER_A_TRUE, 'True link lengths a_k of the planar arm (planar4); '
      'true_offsets, when set, wins', 'm', 1e-3, 10.0, read_only=True),
    P('true_offsets', PAPER_A_TRUE, "True offsets of the simulated arm, the robot's offsets "
      'in order, signed as in its table (Robot.offset_names). Not set: a_true for planar4, '
      'the nominal offsets otherwise', 'm', -10.0, 10.0, read_only=True),
    P('tool', 0.0, 'Unknown tool length along the tip z axis (the controller assumes 0)', 'm',
      -1.0, 1.0, read_only=True),
    P('q0', PAPER_Q_INI, "Initial joint positions. Not set: the robot's q_ini", 'rad',
      -2 * math.pi, 2 * math.pi, read_only=True),
    P('frame_id', 'base_link', 'frame_id of ee_pose', read_only=True),
    P('exclusive_commands', True, 'Obey one commander at a time: others are ignored and '
      'reported until it has gone and the arm is at rest (false: obey every publisher)',
      read_only=True),
    P('handover_silence', 1.0, 'A commander silent this long, or gone from the graph, may be '
      'replaced by another publisher once the arm is at rest', 's', 1e-3, 60.0,
      read_only=True),
    *VERIFY_PARAMS,
    P('command_timeout', COMMAND_TIMEOUT, 'A command older than this counts as zero', 's',
      1e-3, 10.0),
    P('noise_joint_std', 0.0, 'Std of noise added to published joint positions', 'rad', 0.0,
      1.0),
    P('sensor', 'ideal', 'Task-space sensor preset of ee_pose (core/sensor.py): ideal (every '
      'tick, exact), mocap (120 Hz, 5 ms, 0.1 mm), camera (30 Hz, 30 ms, 0.2 mm) or '
      'laser_tracker (1 kHz, 1.5 ms, 0.015 mm); a sensor_* or noise_ee_std value set to '
      '>= 0 wins over it', read_only=True,
      choices=('ideal', 'mocap', 'camera', 'laser_tracker')),
    P('sensor_rate_hz', -1.0, 'Rate of ee_pose, apart from joint_states; 0: every tick; -1: '
      "the preset's", 'Hz', -1.0, 5000.0, read_only=True),
    P('sensor_latency', -1.0, 'Time from the sampling instant (the stamp) to publication of '
      "ee_pose; -1: the preset's", 's', -1.0, 1.0, read_only=True),
    P('noise_ee_std', -1.0, "Std of the noise on each axis of ee_pose; -1: the preset's", 'm',
      -1.0, 1.0),
    P('sensor_outlier_rate', -1.0, 'Fraction of ee_pose samples replaced by a wrong detection; '
      "-1: the preset's (0)", '', -1.0, 1.0, read_only=True),
    P('sensor_outlier_size', -1.0, 'Distance of a wrong detection from the truth (0.5-1.5 x '
      "this); -1: the preset's (0.03 m)", 'm', -1.0, 10.0, read_only=True),
    # an uncalibrated sensor (issue 25, core/sensor.SensorFrame)
    P('sensor_stamp_error', 0.0, "Error of ee_pose's stamps: the stamp is the true sampling "
      'instant plus this', 's', -0.5, 0.5, read_only=True),
    P('sensor_frame_xyz', (0.0, 0.0, 0.0), "Origin of the sensor's frame in the base (a TF "
      'transform base -> sensor); ee_pose is published in that frame (planar: x, y)', 'm',
      -10.0, 10.0, read_only=True),
    P('sensor_frame_rpy', (0.0, 0.0, 0.0), "Rotation of the sensor's frame in the base, "
      'roll, pitch, yaw (fixed axes, URDF rpy; planar: yaw only)', 'rad', -2 * math.pi,
      2 * math.pi, read_only=True),
    P('sensor_frame_id', '', 'frame_id of ee_pose when the sensor frame is not the base; '
      'empty: frame_id (ee_pose_true stays in frame_id)', read_only=True),
    P('delay', 0.0, 'Added delay of published measurements', 's', 0.0, 1.0),
    P('dropout', 0.0, 'Probability that a measurement is not published', '', 0.0, 1.0),
    P('seed', 0, 'Seed of the noise and dropout generator', '', 0, 2**31 - 1),
    P('joint_limit_behaviour', 'stop', "What a joint that reaches its position limit (the "
      "robot description's) does: stop, it is held there and reported (WARN); fault, the "
      'whole arm stops and ignores commands with ERROR, as a Franka reflex does, until '
      'restarted', choices=('stop', 'fault'), read_only=True),
    REALTIME_PRIORITY,
)

#: The physics plant (nodes/physics_plant.py): the kinematic plant's parameters, then the
#: model's and its joint velocity servo's (core/physics.py gives the reasons for defaults).
PHYSICS_PLANT_PARAMS: Sequence[ParamSpec] = (*PLANT_PARAMS, *(
    P('velocity_loop_hz', 100.0, "Bandwidth f of each joint's velocity loop: q_ddot = "
      '2 pi f (u - q_dot) by computed torque, with gravity compensation; at most '
      '1 / (2 pi physics_timestep)', 'Hz', 0.1, 1000.0, read_only=True),
    P('physics_timestep', 0.0005, 'MuJoCo timestep, also the joint servo period', 's',
      1e-5, 0.001, read_only=True),
    P('joint_damping', 1.0, 'Viscous damping of every joint (compensated by the servo)',
      'N m s/rad', 0.0, 1e3, read_only=True),
    P('joint_armature', 0.1, 'Rotor inertia reflected to every joint', 'kg m^2', 0.0, 1e3,
      read_only=True),
    P('link_density', 1000.0, 'Density of the capsule links whose description gives no mass',
      'kg/m^3', 1.0, 1e5, read_only=True),
    P('link_radius', 0.05, 'Radius of the capsule links', 'm', 1e-3, 1.0, read_only=True),
    P('gravity', True, 'Gravity along -z of the base frame (a planar arm moves in the '
      'horizontal plane: no torque from it)', read_only=True),
))

#: command_gate (nodes/command_gate_node.py): verifies signed commands in front of a driver
#: that verifies nothing (ros2_control's JointGroupVelocityController). Every parameter is
#: read-only: the parameter services are open to the network.
GATE_PARAMS: Sequence[ParamSpec] = (
    *ROBOT_PARAMS,
    P('joint_names', DEFAULT_JOINTS, "Joint order of the commands (their length is checked). "
      "Not set: the robot's", read_only=True),
    P('output_topic', '/forward_velocity_controller/commands', "The driver's command topic, "
      'on which verified commands (data only) and the zero commands go out', read_only=True),
    P('command_key_file', '', 'Secret key file (hex, mode 0600), as on the plants: only '
      'commands whose HMAC-SHA256 verifies with it (or command_key_file_next) and whose '
      'counter is newer are forwarded; required (the gate refuses to start without one)',
      read_only=True),
    VERIFY_PARAMS[1],
    P('command_timeout', COMMAND_TIMEOUT, 'The commander silent this long: zero commands go '
      'out to the driver (which holds its last command), at once and then every '
      'zero_repeat', 's', 1e-3, 10.0, read_only=True),
    P('zero_repeat', 0.5, 'While the commander is silent, the zero command is sent again '
      'this often (a driver restarted meanwhile gets it too)', 's', 0.01, 60.0,
      read_only=True),
    P('exclusive_commands', True, 'Forward the commands of one commander at a time (the '
      "plant's rule; at rest means: the gate has sent zero since the last non-zero command)",
      read_only=True),
    P('handover_silence', 1.0, 'A commander silent this long, or gone from the graph, may be '
      'replaced by another signed publisher once the gate has sent zero', 's', 1e-3, 60.0,
      read_only=True),
    REALTIME_PRIORITY,
)

#: The loop's topics, relative like the nodes' own names (a namespace moves them all).
LOOP_TOPICS = ('joint_states', 'ee_pose', 'joint_velocity_commands', 'link_length_estimate',
               'tracking_error', 'desired_pose', '/diagnostics', 'ee_pose_true')

RECORDER_PARAMS: Sequence[ParamSpec] = (
    P('output', '.', 'MCAP file to write (a name ending in .mcap), or a directory, created if '
      'needed, that gets recorder_YYYYmmdd-HHMMSS.mcap', read_only=True),
    P('topics', LOOP_TOPICS, 'Topics to record; name:pkg/msg/Type sets the type, otherwise it '
      "comes from the loop's own table or, once a publisher appears, from the graph",
      read_only=True),
    P('max_file_size_mb', 0.0, 'Start a new file (NAME_1.mcap, NAME_2.mcap, ...) once this '
      'size is reached; 0: one file', 'MB', 0.0, 1e6, read_only=True),
    P('compression', 'zstd', 'Chunk compression', choices=('zstd', 'lz4', 'none'),
      read_only=True),
    P('flush_period', 1.0, 'Close the chunk in progress and write it this often: a killed '
      'recorder loses at most this much', 's', 0.05, 60.0, read_only=True),
    P('params_file', '', 'Parameter file attached to the recording, from which analyze '
      'takes the loop parameters; empty: none', read_only=True),
)
del P

TABLES = {'adaptive_tracker': CONTROLLER_PARAMS, 'kinematic_plant': PLANT_PARAMS,
          'physics_plant': PHYSICS_PLANT_PARAMS, 'recorder': RECORDER_PARAMS,
          'command_gate': GATE_PARAMS}


def spec(table: Sequence[ParamSpec], name: str) -> ParamSpec:
    """Return the spec called ``name`` from ``table``; KeyError names the known ones."""
    for s in table:
        if s.name == name:
            return s
    raise KeyError(f'unknown parameter {name!r}; known: {", ".join(s.name for s in table)}')


def defaults(table: Sequence[ParamSpec]) -> dict:
    """Return {name: default} of a table."""
    return {s.name: s.default for s in table}


def markdown_table(table: Sequence[ParamSpec]) -> str:
    """Render a table as the Markdown rows used in README.md."""
    rows = ['| name | type | default | range | unit | live | description |',
            '|---|---|---|---|---|---|---|']
    for s in table:
        d = s.default
        if isinstance(d, tuple):
            d = '[' + ', '.join(f'{v:.6g}' if isinstance(v, float) else str(v) for v in d) + ']'
        elif isinstance(d, float):
            d = f'{d:g}'
        rng = ''
        if s.choices:
            rng = ' \\| '.join(s.choices)
        elif s.lo is not None or s.hi is not None:
            lo = '' if s.lo is None else f'{s.lo:g}'
            hi = '' if s.hi is None else f'{s.hi:g}'
            rng = f'[{lo}, {hi}]'
        rows.append(f'| `{s.name}` | {s.kind} | {d} | {rng} | {s.unit} | '
                    f'{"no" if s.read_only else "yes"} | {s.description} |')
    return '\n'.join(rows)


#: the sensor calibration's estimates (issue 25), and what each learns
CALIBRATION_ESTIMATES = (('estimate_sensor_frame', 'the sensor frame'),
                         ('estimate_stamp_error', 'the stamp error'))


def add_estimate_flags(parser, learner: str) -> None:
    """Add --[no-]estimate-sensor-frame and --[no-]estimate-stamp-error to an argparse parser.

    Each is None unless given (the parameter file's value); ``learner`` begins the help.
    """
    import argparse
    for name, what in CALIBRATION_ESTIMATES:
        parser.add_argument('--' + name.replace('_', '-'),
                            action=argparse.BooleanOptionalAction, default=None,
                            help=f"{learner} learns {what} ({name}; default the file's)")


def estimate_flags(args) -> dict:
    """Return the estimates add_estimate_flags' flags named, {parameter: on}."""
    return {name: getattr(args, name) for name, _ in CALIBRATION_ESTIMATES
            if getattr(args, name) is not None}


def write_readme(path) -> bool:
    """Replace each node's table in ``path``'s "## Parameters" section; True if it changed."""
    import pathlib
    path = pathlib.Path(path)
    text = path.read_text()
    start = text.index('\n## Parameters')
    end = text.find('\n## ', start + 1)
    end = len(text) if end < 0 else end
    section = text[start:end]
    for node, table in TABLES.items():
        head = section.index(f'\n### `{node}`\n')      # a note may come before the table
        i = section.index('\n|', head) + 1
        j = i
        while section.startswith('|', j):
            j = section.index('\n', j) + 1
        section = section[:i] + markdown_table(table) + '\n' + section[j:]
    new = text[:start] + section + text[end:]
    if new != text:
        path.write_text(new)
    return new != text


def main(argv=None) -> int:
    """Print the README's parameter tables, or (``--write-readme [FILE]``) write them."""
    import argparse
    ap = argparse.ArgumentParser(prog='python -m adaptive_tracker.core.params',
                                 description=main.__doc__)
    ap.add_argument('--write-readme', nargs='?', const='README.md', default=None,
                    metavar='FILE', help='replace the tables in FILE (default README.md)')
    args = ap.parse_args(argv)
    if args.write_readme:
        changed = write_readme(args.write_readme)
        print(f'{args.write_readme}: {"tables written" if changed else "already up to date"}')
        return 0
    for node, table in TABLES.items():
        print(f'### `{node}`\n\n{markdown_table(table)}\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
