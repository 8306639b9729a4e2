"""Issue 11 over real topics: a live path change, a pose target, a trajectory; bad input."""

import math

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import PoseStamped, Transform, Twist
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import Float64MultiArray
from test_nodes import controller, DEADLINE, finite_and_bounded, plant, running, set_params
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from adaptive_tracker.core.law import Status
from adaptive_tracker.core.paths import make_path, PathClock, PlanePath
from adaptive_tracker.nodes.controller import NodeState
from adaptive_tracker.nodes.conversions import set_stamp
from adaptive_tracker.sim.references import sampled_path


def record_steps(law, seen=None):
    """Wrap ``law.step`` to record (t, measured q_dot, command, primed) of every tick.

    ``seen``: a list that gets (t, measured x, |e| of the step) of every tick too.
    """
    steps, step = [], law.step

    def wrapped(t, q, qdot, x, **kw):
        prime = law.status is not Status.TRACKING
        res = step(t, q, qdot, x, **kw)
        steps.append((t, tuple(qdot), res.qdot_cmd, prime))
        if seen is not None:
            seen.append((t, tuple(x), math.hypot(*res.e)))
        return res
    law.step = wrapped
    return steps


class Ratio(float):
    """A float that shows the ticks around the worst one in an assertion's message."""

    def __repr__(self):
        return f'{float(self):.4g} at tick {self.at}: {self.around}'


#: After a stall stepped through (a tick this many periods late, the arm executing the held
#: command) the feedback answers the path's curvature over the stall, ~|x_d''| d^2 / 2 (0.8
#: mm for 45 ms), at its gain, not within the acceleration limit: the next as many ticks
#: are not judged. A re-primed tick always is.
STALL_PERIODS = 10


def worst_acceleration_ratio(steps, amax, period):
    """Largest |u_k - u_(k-1)| / (amax max(dt, h)) over the ticks; a re-primed tick against
    the measured q_dot (the arm's velocity then: it may have stopped during a stall)."""
    worst, at, prev, t_stall = 0.0, 0, None, -math.inf
    for k, (t, qdot, u, prime) in enumerate(steps):
        if prev is not None and t - prev[0] > STALL_PERIODS * period:
            t_stall = t
        if prime or prev is None:
            ref, dt = qdot, period
        elif t - t_stall <= STALL_PERIODS * period:
            prev = (t, qdot, u)
            continue
        else:
            ref, dt = prev[2], max(t - prev[0], period)
        r = max(abs(a - b) for a, b in zip(u, ref)) / (amax * dt)
        if r > worst:
            worst, at = r, k
        prev = (t, qdot, u)
    ratio = Ratio(worst)
    ratio.at = at
    ratio.around = [(round(t, 4), [round(v, 3) for v in qd], [round(v, 3) for v in u], p)
                    for t, qd, u, p in steps[max(at - 3, 0):at + 3]]
    return ratio


def test_live_path_change_approaches_and_tracks_and_bad_shapes_change_nothing(h):
    ctrl = controller(h)
    plant(h)
    seen = []
    steps = record_steps(ctrl.law, seen)
    running(h, ctrl, path_time=1.0)
    law = ctrl.law
    client = AsyncParameterClient(h.probe, 'adaptive_tracker')
    assert client.wait_for_services(timeout_sec=DEADLINE)

    # a bad shape: refused with the reason, the law keeps its path
    before = law.path
    bad, = set_params(h, client, [Parameter('path', value='lissajous'),
                                  Parameter('path_ratio', value=[2.0, 4.0])], atomically=True)
    assert not bad.successful and 'coprime' in bad.reason
    assert law.path is before
    bad, = set_params(h, client, [Parameter('path_waypoints', value=[0.1, 0.2, 0.3])])
    assert not bad.successful and 'even count' in bad.reason
    assert law.path is before and ctrl.get_parameter('path').value == 'circle'

    # `ros2 param set /adaptive_tracker path figure_eight`
    n0, n_steps = len(h.commands), len(steps)
    ok, = set_params(h, client, [Parameter('path', value='figure_eight')])
    assert ok.successful, ok.reason
    chosen = getattr(law.path, 'inner', law.path)   # the sensor frame's wrapper (issue 25)
    assert isinstance(chosen, PlanePath) and chosen.name == 'figure_eight'
    assert h.until(lambda: law.approach is not None), 'no approach started'
    approach = law.approach
    assert approach.length > 0.05
    # through the approach and 1.5 s of the figure eight
    ok = h.until(lambda: ctrl.last_step is not None and ctrl.last_step.path_time > 1.5,
                 DEADLINE)
    assert ok, (f'did not reach the path: {ctrl.state()}, {ctrl.last_step}, '
                f'{law.approach is approach}, {vars(law.approach or approach)}')
    cmds = h.commands[n0:]
    vmax, amax = law.config.max_joint_velocity, law.config.max_joint_acceleration
    assert max(abs(v) for c in cmds for v in c) <= vmax
    # from the switch on, each command changes within the acceleration limit (x2 margin: the
    # feedback answers the disturbances of a loaded machine too; offline it is 0.16 of it)
    assert worst_acceleration_ratio(steps[n_steps:], amax, law.h) <= 2.0
    print(f'\nlive: circle -> figure_eight: approach {approach.length * 1e3:.1f} mm; max |e| '
          f'against the approach and the path {max(e for _, _, e in seen[n_steps:]) * 1e3:.4f}'
          f' mm; peak |u| {max(abs(v) for c in cmds for v in c):.3f} rad/s; largest change '
          f'{worst_acceleration_ratio(steps[n_steps:], amax, law.h):.3f} of the acceleration '
          f'limit')
    step = ctrl.last_step
    assert math.dist(step.x_d, law.path.position(step.path_time)) < 1e-9
    assert max(abs(v) for v in step.e) < 1e-3


def _target(node, x, frame='base_link', stamp_ns=None):
    msg = PoseStamped()
    msg.header.frame_id = frame
    set_stamp(msg.header.stamp, stamp_ns if stamp_ns is not None
              else node.get_clock().now().nanoseconds)
    msg.pose.position.x, msg.pose.position.y = x
    msg.pose.orientation.w = 1.0
    return msg


def test_pose_reference_follows_targets_and_drops_bad_ones(h):
    ctrl = controller(h, reference='pose')
    plant(h)
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING and ctrl.last_step is not None)
    law = ctrl.law
    x0 = ctrl._pose.x
    pub = h.probe.create_publisher(PoseStamped, 'reference_pose', 10)
    assert h.until(lambda: pub.get_subscription_count() > 0)
    goal = (x0[0], x0[1] + 0.03)           # a 3 cm step of the target
    pub.publish(_target(h.probe, goal))
    assert h.until(lambda: law.path.target == goal), 'target not taken'
    assert h.until(lambda: math.dist(ctrl._pose.x, goal) < 2e-4, DEADLINE), \
        f'arm did not reach the target: {ctrl._pose.x}'
    # bad targets: dropped, counted, the target stays
    for msg in (_target(h.probe, (math.nan, 0.3)), _target(h.probe, goal, frame='world'),
                _target(h.probe, (goal[0] + 0.5, goal[1])),
                _target(h.probe, goal, stamp_ns=1)):
        pub.publish(msg)
    keys = ('non_finite', 'wrong_frame', 'jump', 'old_stamp')
    assert h.until(lambda: all(ctrl._counts[f'reference_pose.{k}'] == 1 for k in keys)), \
        {k: ctrl._counts[f'reference_pose.{k}'] for k in keys}
    assert law.path.target == goal
    assert h.until(lambda: any(kv.key == 'rejected.reference_pose.jump' and kv.value == '1'
                               for s in h.diag for kv in s.values), DEADLINE)
    assert finite_and_bounded(h.commands)


def test_pose_reference_holds_the_arm_until_the_first_target_judged_against_the_arm(h):  # noqa: E501
    """Issue 27 (1): no made-up target at the base origin before the first one arrives."""
    ctrl = controller(h, reference='pose')
    pub = h.probe.create_publisher(PoseStamped, 'reference_pose', 10)
    assert h.until(lambda: pub.get_subscription_count() > 0)
    # before any ee_pose there is no arm to judge a target against: dropped, said so
    pub.publish(_target(h.probe, (0.55, 0.38)))
    assert h.until(lambda: ctrl._counts['reference_pose.no_pose'] == 1), ctrl.counts()
    plant(h)
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING and ctrl.last_step is not None)
    law = ctrl.law
    x_start = ctrl._pose.x
    assert math.hypot(*x_start) > 0.5          # far from the base origin
    # a second of tracking without a target: the arm holds still where it was
    running(h, ctrl, path_time=1.0)
    assert law.path.target is None
    held = max(math.dist(ctrl._pose.x, x_start), math.dist(ctrl.last_step.x_d, x_start))
    print(f'\nlive reference: pose, no target for 1 s from {math.hypot(*x_start):.3f} m off '
          f'the origin: moved {held * 1e3:.4f} mm')
    assert held < 5e-4, (x_start, ctrl._pose.x, ctrl.last_step.x_d)
    # a first target 40 cm away is judged against the arm (not the origin): dropped
    far = (x_start[0] - 0.4, x_start[1])
    pub.publish(_target(h.probe, far))
    assert h.until(lambda: ctrl._counts['reference_pose.jump'] == 1), ctrl.counts()
    assert law.path.target is None
    # one 3 cm from the arm: taken and reached
    goal = (x_start[0] + 0.03, x_start[1])
    pub.publish(_target(h.probe, goal))
    assert h.until(lambda: law.path.target == goal), ctrl.counts()
    assert h.until(lambda: math.dist(ctrl._pose.x, goal) < 2e-4, DEADLINE), ctrl._pose.x
    # `reference` cannot be switched live: refused, the arm keeps holding the target
    client = AsyncParameterClient(h.probe, 'adaptive_tracker')
    assert client.wait_for_services(timeout_sec=DEADLINE)
    for other in ('path', 'trajectory'):
        res, = set_params(h, client, [Parameter('reference', value=other)])
        assert not res.successful and 'read-only' in res.reason.lower(), res.reason
    assert ctrl.get_parameter('reference').value == 'pose' and law.path.target == goal
    h.spin_for(0.3)
    assert math.dist(ctrl._pose.x, goal) < 2e-4
    assert finite_and_bounded(h.commands)


def test_trajectory_reference_holds_the_arm_and_judges_the_first_against_it(h):
    """Issue 27 (1) for ``reference: trajectory``: before the first, the arm is held."""
    ctrl = controller(h, reference='trajectory')
    pub = h.probe.create_publisher(MultiDOFJointTrajectory, 'reference_trajectory', 10)
    assert h.until(lambda: pub.get_subscription_count() > 0)
    pub.publish(_trajectory(h.probe, [(0.0, (0.55, 0.38), None, None),
                                      (1.0, (0.55, 0.39), None, None)]))
    assert h.until(lambda: ctrl._counts['reference_trajectory.no_pose'] == 1), ctrl.counts()
    assert ctrl.law.path.end == -math.inf
    plant(h)
    running(h, ctrl, path_time=1.0)
    ref = ctrl.law.path
    x = ctrl._pose.x
    # 40 cm from the arm: a jump; 1 cm from it: taken and reached
    pub.publish(_trajectory(h.probe, [(0.0, (x[0] - 0.4, x[1]), None, None),
                                      (1.0, (x[0] - 0.4, x[1]), None, None)]))
    assert h.until(lambda: ctrl._counts['reference_trajectory.jump'] == 1), ctrl.counts()
    assert ref.end == -math.inf
    goal = (x[0], x[1] + 0.01)
    pub.publish(_trajectory(h.probe, [(0.0, x, None, None), (1.0, goal, None, None)]))
    assert h.until(lambda: ref.end > -math.inf), ctrl.counts()
    assert h.until(lambda: math.dist(ctrl._pose.x, goal) < 2e-4, DEADLINE), ctrl._pose.x
    client = AsyncParameterClient(h.probe, 'adaptive_tracker')
    assert client.wait_for_services(timeout_sec=DEADLINE)
    res, = set_params(h, client, [Parameter('reference', value='pose')])
    assert not res.successful and 'read-only' in res.reason.lower(), res.reason
    assert finite_and_bounded(h.commands)


# ---------------------------------------------------------------- reference: trajectory
def _trajectory(node, points, frame='base_link', stamp_ns=0):
    """A MultiDOFJointTrajectory of the tip: points (t, p, v or None, a or None)."""
    msg = MultiDOFJointTrajectory()
    msg.header.frame_id = frame
    set_stamp(msg.header.stamp, stamp_ns)
    msg.joint_names = ['tip']
    for t, p, v, a in points:
        pt = MultiDOFJointTrajectoryPoint()
        tr = Transform()
        tr.translation.x, tr.translation.y = float(p[0]), float(p[1])
        tr.rotation.w = 1.0
        pt.transforms = [tr]
        if v is not None:
            tw = Twist()
            tw.linear.x, tw.linear.y = float(v[0]), float(v[1])
            pt.velocities = [tw]
        if a is not None:
            tw = Twist()
            tw.linear.x, tw.linear.y = float(a[0]), float(a[1])
            pt.accelerations = [tw]
        pt.time_from_start = Duration(sec=int(t // 1), nanosec=int(round((t % 1) * 1e9)))
        msg.points.append(pt)
    return msg


def test_trajectory_reference_follows_the_20_hz_circle_and_drops_bad_ones(h):
    ctrl = controller(h, reference='trajectory', reference_max_speed=0.5,
                      reference_max_accel=2.0)
    plant(h)
    steps = record_steps(ctrl.law)
    errors = []          # (node time s, |e|) of tracking_error: the pose against x_d
    desired = []         # (stamp ns, x_d) of desired_pose
    h.probe.create_subscription(Float64MultiArray, 'tracking_error', lambda m: errors.append(
        (h.probe.get_clock().now().nanoseconds, math.hypot(*m.data))), 100)
    h.probe.create_subscription(PoseStamped, 'desired_pose', lambda m: desired.append(
        (m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec,
         (m.pose.position.x, m.pose.position.y))), 100)
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING and ctrl.last_step is not None)
    law, ref = ctrl.law, ctrl.law.path
    assert ref.started
    pub = h.probe.create_publisher(MultiDOFJointTrajectory, 'reference_trajectory', 10)
    assert h.until(lambda: pub.get_subscription_count() > 0)
    # before any trajectory the reference holds the arm where it is
    x0 = ctrl._pose.x
    assert ref.end == -math.inf and math.dist(ctrl.last_step.x_d, x0) < 2e-4
    # the paper circle through the arm's position, with its smooth start, at 20 Hz
    circle = make_path('circle', center=(x0[0] - 0.2, x0[1]))
    ramp = law.config.smooth_start_duration
    periods = 1.6
    times, P, V, A = sampled_path(circle, ramp, 20.0, periods * circle.period + ramp)
    t0_ns = h.probe.get_clock().now().nanoseconds + 200_000_000      # from 0.2 s on
    n0, n_steps = len(h.commands), len(steps)
    pub.publish(_trajectory(h.probe, list(zip(times, P, V, [None] * len(P))),
                            stamp_ns=t0_ns))
    assert h.until(lambda: ref.end > -math.inf), 'trajectory not taken'
    p_end = tuple(ref.knots.P[-1])
    T = circle.period
    t_end_ns = t0_ns + int(times[-1] * 1e9)       # the last point (then it stops, holds)
    assert h.until(lambda: h.probe.get_clock().now().nanoseconds > t_end_ns + 5e8,
                   DEADLINE), 'the trajectory did not run'
    after = t0_ns + int((T + 0.5 * ramp) * 1e9)
    window = [e for t, e in errors if after <= t <= t_end_ns]
    # tracking_error at monitor_rate_hz: the window's nominal count, less what late ticks on a
    # loaded machine delay past its end (each publication waits for the first tick after)
    nominal = (t_end_ns - after) * 1e-9 * ctrl._values['monitor_rate_hz']
    assert len(window) > 0.8 * nominal, (len(window), nominal, len(errors), ctrl.state(),
                                         ctrl.counts())
    clock = PathClock(circle, ramp)
    off = [math.dist(x, clock.position((s - t0_ns) * 1e-9)[1]) for s, x in desired
           if after <= s <= t_end_ns]
    print(f'\nlive: the paper circle as reference_trajectory at 20 Hz (velocities): max|e| '
          f'after T {max(window) * 1e3:.4f} mm against x_d (the interpolant) over '
          f'{len(window)} samples; x_d off the analytic circle by at most '
          f'{max(off) * 1e3:.2g} mm; re-primes {sum(s[3] for s in steps[n_steps:])}; '
          f'{ {k: v for k, v in ctrl.counts().items() if not k.startswith("rejected")} }')
    assert max(window) < 1e-3          # < 1 mm after T, as the path case over topics
    # x_d is the interpolant, on the circle to < 1 um. A re-prime (a stall of a loaded
    # machine that stopped the arm) joins the rest of the trajectory from the arm by a blend
    # within reference_max_speed/accel: behind it by what the stream ran on, tens of mm after
    # a 50 ms stall; 2 s after the last one x_d is on the circle again.
    primes = [t - law.h for t, _, _, p in steps[n_steps:] if p]
    on = [math.dist(x, clock.position((s - t0_ns) * 1e-9)[1]) for s, x in desired
          if after <= s <= t_end_ns and not (primes and primes[0] <= (s - ctrl._epoch_ns)
                                             * 1e-9 + ctrl._latency <= primes[-1] + 2.0)]
    assert max(on, default=0.0) < 1e-6, (max(on), len(primes), ctrl.counts())
    cmds = h.commands[n0:]
    vmax, amax = law.config.max_joint_velocity, law.config.max_joint_acceleration
    assert max(abs(v) for c in cmds for v in c) <= vmax
    assert worst_acceleration_ratio(steps[n_steps:], amax, law.h) <= 2.0
    # holding the last point (where the trajectory's stop ends: a re-prime after the end
    # rejoins it, and keeps only the knots of the last 4 s)
    assert h.until(lambda: math.dist(ctrl._pose.x, p_end) < 2e-4, DEADLINE), (
        math.dist(ctrl._pose.x, p_end), ctrl.last_step and ctrl.last_step.x_d, p_end,
        ref.knots.P[-1], ctrl.state(), ctrl.counts())

    # bad trajectories: dropped, counted, the reference kept
    end = ref.end
    x = ctrl._pose.x
    good = [(0.0, x, None, None), (1.0, (x[0], x[1] + 0.01), None, None)]
    far = [(0.0, (x[0] + 0.5, x[1]), None, None), (1.0, (x[0] + 0.5, x[1]), None, None)]
    fast = [(0.0, x, None, None), (0.05, (x[0], x[1] + 0.05), None, None)]
    same = [(0.0, x, None, None), (0.0, (x[0], x[1] + 0.01), None, None)]
    two = _trajectory(h.probe, good)
    two.points[1].transforms.append(Transform())
    bad = {'non_finite': _trajectory(h.probe, [(0.0, (math.nan, x[1]), None, None)]),
           'wrong_frame': _trajectory(h.probe, good, frame='world'),
           'times_not_increasing': _trajectory(h.probe, same),
           'over_limits': _trajectory(h.probe, fast),
           'jump': _trajectory(h.probe, far),
           'empty': _trajectory(h.probe, []),
           'wrong_joint_count': two}
    for msg in bad.values():
        pub.publish(msg)
    keys = tuple(bad)
    assert h.until(lambda: all(ctrl._counts[f'reference_trajectory.{k}'] == 1 for k in keys)), \
        {k: ctrl._counts[f'reference_trajectory.{k}'] for k in keys}
    assert ref.end == end and math.dist(ref.knots.P[-1], p_end) < 1e-12   # (re-primes rejoin it)
    assert h.until(lambda: all(any(kv.key == f'rejected.reference_trajectory.{k}'
                                   and kv.value == '1' for s in h.diag for kv in s.values)
                               for k in keys), DEADLINE)
    assert finite_and_bounded(h.commands)


def _fill(msg, values):
    """Set ``msg`` from a dict the way `ros2 topic pub` does (nested messages and lists)."""
    import importlib
    types = msg.get_fields_and_field_types()
    for key, value in values.items():
        kind = types[key]
        if kind.startswith('sequence<') and '/' in kind:
            pkg, name = kind[len('sequence<'):-1].split('/')
            cls = getattr(importlib.import_module(f'{pkg}.msg'), name)
            items = []
            for v in value:
                item = cls()
                _fill(item, v)
                items.append(item)
            setattr(msg, key, items)
        elif isinstance(value, dict):
            _fill(getattr(msg, key), value)
        else:
            setattr(msg, key, type(getattr(msg, key))(value) if not isinstance(
                getattr(msg, key), (list, tuple)) else value)


def test_the_readme_trajectory_example_is_a_valid_trajectory():
    from pathlib import Path
    import re

    import yaml

    from adaptive_tracker.core.kinematics import PlanarArm
    from adaptive_tracker.core.params import CONTROLLER_PARAMS, PAPER_A_TRUE, PAPER_Q_INI
    from adaptive_tracker.core.trajectory import TrajectoryReference
    from adaptive_tracker.nodes.conversions import read_trajectory
    readme = (Path(__file__).parents[1] / 'README.md').read_text()
    text, = re.findall(r'ros2 topic pub --once /reference_trajectory \S+ \\\n\s*"(.*?)"\n',
                       readme, re.S)
    msg = MultiDOFJointTrajectory()
    _fill(msg, yaml.safe_load(text))
    stamp, offsets, pos, vel, acc = read_trajectory(msg, 'base_link', 2)
    assert stamp == 0 and offsets == [0.0, 1.0, 2.0] and vel is None
    table = {p.name: p.default for p in CONTROLLER_PARAMS}
    ref = TrajectoryReference(2, table['reference_max_speed'], table['reference_max_accel'],
                              table['reference_max_jump'])
    ref.restart(PlanarArm(4).fk(PAPER_Q_INI, PAPER_A_TRUE), (0.0, 0.0), 0.0)
    ref.replace(0.0, offsets, pos)          # accepted with the default limits
    assert ref.evaluate(5.0)[0] == pytest.approx((0.57, 0.33))
