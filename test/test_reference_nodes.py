"""Issue 11 over real topics: a live path change approaches the new path; bad shapes refused."""

import math

from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from test_nodes import controller, DEADLINE, finite_and_bounded, h, plant, running, set_params  # noqa: F401

from adaptive_tracker.core.law import Status
from adaptive_tracker.core.paths import PlanePath
from adaptive_tracker.nodes.controller import NodeState
from adaptive_tracker.nodes.conversions import set_stamp


def record_steps(law):
    """Wrap ``law.step`` to record (t, measured q_dot, command, primed) of every tick."""
    steps, step = [], law.step

    def wrapped(t, q, qdot, x, **kw):
        prime = law.status is not Status.TRACKING
        res = step(t, q, qdot, x, **kw)
        steps.append((t, tuple(qdot), res.qdot_cmd, prime))
        return res
    law.step = wrapped
    return steps


def worst_acceleration_ratio(steps, amax, period):
    """Largest |u_k - u_(k-1)| / (amax max(dt, h)) over the ticks; a re-primed tick against
    the measured q_dot (the arm's velocity then: it may have stopped during a stall)."""
    worst, prev = 0.0, None
    for t, qdot, u, prime in steps:
        if prime or prev is None:
            ref, dt = qdot, period
        else:
            ref, dt = prev[2], max(t - prev[0], period)
        worst = max(worst, max(abs(a - b) for a, b in zip(u, ref)) / (amax * dt))
        prev = (t, qdot, u)
    return worst


def test_live_path_change_approaches_and_tracks_and_bad_shapes_change_nothing(h):  # noqa: F811
    ctrl = controller(h)
    plant(h)
    steps = record_steps(ctrl.law)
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
    assert isinstance(law.path, PlanePath) and law.path.name == 'figure_eight'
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


def test_pose_reference_follows_targets_and_drops_bad_ones(h):  # noqa: F811
    ctrl = controller(h, reference='pose')
    plant(h)
    assert h.until(lambda: ctrl.state() is NodeState.RUNNING and ctrl.last_step is not None)
    law = ctrl.law
    x0 = tuple(law.path.target)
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
