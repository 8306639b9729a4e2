"""Issue 28: the tool's orientation (core/orientation.py) and the combined law (task: pose).

Maths against maths (the angular Jacobian against finite differences of R(q), log against
exp, the error's rate against its closed form), R(q) against an FK not the project's
(yourdfpy on the shipped URDF), then the issue's offline targets, judged by that FK.
"""

from dataclasses import replace
import math

import numpy as np
import pytest

from adaptive_tracker.core import orientation as o
from adaptive_tracker.core.joint_speeds import robot_law_options
from adaptive_tracker.core.kinematics import DHArm, PANDA_DH, PlanarArm
from adaptive_tracker.core.law import (
    AdaptiveLaw,
    LawConfig,
    LawError,
    repeat_weight,
    RETURN_STEP,
    return_weight,
)
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.core.reference import PoseReference
from adaptive_tracker.core.robots import load_robot
from adaptive_tracker.sim import scenario
from adaptive_tracker.sim.simulate import run_scenario, scenario_trace
from adaptive_tracker.sim.tool_orientation import UrdfOrientation

ROBOTS = ('panda', 'ur5')


def _random_rotations(rng, k, max_angle=math.pi):
    out = []
    for _ in range(k):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        out.append(o.exp(axis * rng.uniform(0.0, max_angle)))
    return out


@pytest.mark.parametrize('name', ROBOTS)
def test_angular_jacobian_is_the_finite_difference_of_the_rotation(name):
    arm = load_robot(name).arm
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-2.5, 2.5, arm.n)
        Jo = o.angular_jacobian(arm, q)
        eps = 1e-6
        for j in range(arm.n):
            dq = np.zeros(arm.n)
            dq[j] = eps
            # omega_j = d R / dq_j R^T as a vector: log(R(q + dq) R(q - dq)^T) / (2 eps)
            num = o.log(o.rotation(arm, q + dq) @ o.rotation(arm, q - dq).T) / (2 * eps)
            np.testing.assert_allclose(Jo[:, j], num, rtol=0, atol=1e-8)
        R = o.rotation(arm, q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


@pytest.mark.parametrize('name', ROBOTS)
def test_rotation_matches_yourdfpy_on_the_shipped_urdf(name):
    """R(q) of the chain against the URDF's own product and yourdfpy's scene graph."""
    robot = load_robot(name)
    checker = UrdfOrientation.of_robot(robot)
    rng = np.random.default_rng(4)
    for k in range(10):
        q = rng.uniform(-2.5, 2.5, robot.n)
        R = o.rotation(robot.arm, q)
        np.testing.assert_allclose(checker.rotation(q), R, rtol=0, atol=1e-12)
        if k < 3:     # the product of the URDF's joints against yourdfpy's scene graph
            np.testing.assert_allclose(checker.reference_rotation(q), R, rtol=0, atol=1e-12)


def test_rotation_and_its_jacobian_do_not_depend_on_the_lengths_or_the_tool():
    """The claim of section 14: other lengths, a 0.25 m tool: the same R(q) and J_o(q)."""
    nominal = DHArm(**PANDA_DH)
    dh = dict(PANDA_DH)
    dh['a'] = tuple(1.3 * v for v in dh['a'])
    dh['d'] = tuple(0.7 * v for v in dh['d'])
    dh['flange'] = dh['flange'] + 0.25
    other = DHArm(**dh)
    rng = np.random.default_rng(8)
    for _ in range(10):
        q = rng.uniform(-2.5, 2.5, 7)
        assert not np.allclose(nominal.fk(q, nominal.lengths), other.fk(q, other.lengths))
        np.testing.assert_allclose(o.rotation(other, q), o.rotation(nominal, q), rtol=0,
                                   atol=1e-15)
        np.testing.assert_allclose(o.angular_jacobian(other, q),
                                   o.angular_jacobian(nominal, q), rtol=0, atol=1e-15)


def test_log_and_exp_are_inverse_without_a_singularity_below_pi():
    rng = np.random.default_rng(5)
    for _ in range(200):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        for angle in (1e-12, 1e-7, 1e-3, rng.uniform(0.0, math.pi), math.pi - 1e-6):
            phi = angle * axis
            R = o.exp(phi)
            np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=1e-14)
            np.testing.assert_allclose(o.log(R), phi, rtol=0, atol=1e-9 if angle > 3 else 1e-13)
            np.testing.assert_allclose(o.log(R.T), -phi, rtol=0, atol=1e-9 if angle > 3 else 1e-13)
            assert o.angle_between(R, np.eye(3)) == pytest.approx(angle, abs=1e-9)
    # the quaternion (geometry_msgs order) and back
    for R in _random_rotations(rng, 50):
        qx = o.quaternion(R)
        assert qx[3] >= 0.0 and math.fsum(v * v for v in qx) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(o.quaternion_matrix(qx), R, rtol=0, atol=1e-13)
    with pytest.raises(o.OrientationError, match='non-zero'):
        o.quaternion_matrix((0.0, 0.0, 0.0, 0.0))


def test_rpy_matrix_is_urdf_fixed_axes():
    r, p, y = 0.3, -0.4, 1.1
    Rx = o.exp((r, 0.0, 0.0))
    Ry = o.exp((0.0, p, 0.0))
    Rz = o.exp((0.0, 0.0, y))
    np.testing.assert_allclose(o.rpy_matrix((r, p, y)), Rz @ Ry @ Rx, rtol=0, atol=1e-15)


def test_one_period_takes_the_error_to_alpha_phi_exactly():
    """The discrete law: holding omega over h leaves log(R_d(t+h) R(t+h)^T) = alpha phi."""
    rng = np.random.default_rng(6)
    h, alpha = 0.002, math.exp(-20.0 * 0.002)
    for R, R_d, turn in zip(_random_rotations(rng, 30), _random_rotations(rng, 30, 3.0),
                            _random_rotations(rng, 30, 0.01)):
        R_d_next = turn @ R_d
        phi, omega = np.empty(3), np.empty(3)
        o.orientation_rate(R, R_d, R_d_next, alpha, h, phi, omega)
        np.testing.assert_allclose(phi, o.log(R_d @ R.T), rtol=0, atol=1e-12)
        R_next = o.exp(omega * h) @ R       # a constant spatial angular velocity
        np.testing.assert_allclose(o.log(R_d_next @ R_next.T), alpha * phi, rtol=0,
                                   atol=1e-9)


def test_continuous_law_gives_phi_dot_minus_k_phi():
    """omega = R R_d^T omega_d + k phi makes d phi/dt = -k phi (docs/derivation.md, 14.2)."""
    rng = np.random.default_rng(7)
    k, dt = 5.0, 1e-6
    for R, R_d in zip(_random_rotations(rng, 20), _random_rotations(rng, 20, 2.5)):
        omega_d = rng.normal(size=3)
        phi = o.log(R_d @ R.T)
        omega = R @ R_d.T @ omega_d + k * phi
        R1, R_d1 = o.exp(omega * dt) @ R, o.exp(omega_d * dt) @ R_d
        rate = (o.log(R_d1 @ R1.T) - phi) / dt
        np.testing.assert_allclose(rate, -k * phi, rtol=0, atol=1e-4 * (1 + k))


def test_reference_turns_within_its_speed_rest_to_rest():
    ref = o.OrientationReference(0.5)
    R0 = o.rpy_matrix((0.1, 0.2, 0.3))
    goal = o.rpy_matrix((0.1, 0.2, 0.3 + math.radians(20.0)))
    duration = ref.set_goal(goal, 1.0, start=R0)
    assert duration == pytest.approx(1.875 * math.radians(20.0) / 0.5)
    np.testing.assert_allclose(ref.at(1.0), R0, atol=1e-15)
    np.testing.assert_allclose(ref.at(1.0 + duration), goal, atol=1e-15)
    dt = 1e-3
    speeds = [o.angle_between(ref.at(t + dt), ref.at(t)) / dt
              for t in np.arange(1.0, 1.0 + duration, dt)]
    assert max(speeds) <= 0.5 * (1 + 1e-6) and max(speeds) > 0.49
    assert speeds[0] < 1e-3 and speeds[-1] < 1e-2


def test_task_pose_is_refused_for_a_planar_arm_and_path_for_a_streamed_reference():
    arm = PlanarArm(4)
    from adaptive_tracker.core import params
    with pytest.raises(LawError, match='spatial arm'):
        AdaptiveLaw(arm, make_path('circle'), params.PAPER_A_NOMINAL, params.PAPER_Q_INI,
                    LawConfig(task='pose'), 500.0)
    robot = load_robot('panda')
    ref = PoseReference(3, 0.2, 1.0)
    with pytest.raises(LawError, match='path in a plane'):
        AdaptiveLaw(robot.arm, ref, robot.nominal, robot.q_ini,
                    LawConfig(task='pose', orientation_reference='path'), 500.0)
    with pytest.raises(LawError, match='task must be one of'):
        LawConfig(task='orientation')


def test_task_position_reports_no_orientation():
    robot = load_robot('panda')
    sc = scenario.Scenario.load(scenario.config_file('panda', 'circle'))
    law = AdaptiveLaw(robot.arm, sc.path(), robot.nominal, robot.q_ini, sc.config(), 500.0,
                      **sc.law_options())
    res = law.step(0.0, robot.q_ini, [0.0] * 7, sc.truth[0].fk(robot.q_ini, sc.truth[1]))
    assert res.e_o == () and res.q_d == () and law.orientation_reference is None


# (orientation after T, in the 3rd period) mrad; position after T mm (the issue's targets)
POSE_TARGETS = {
    ('panda', 'circle'): (0.5, 0.1, 0.15),
    ('panda', 'eight'): (0.5, 0.1, 0.15),
    ('ur5', 'circle'): (1.0, 1.0, 0.35),
    ('ur5', 'eight'): (1.0, 1.0, 0.35),
}


@pytest.mark.parametrize('key', list(POSE_TARGETS))
def test_task_pose_meets_the_issue_targets_offline(key):
    after, last, position = POSE_TARGETS[key]
    sc = scenario.Scenario.load(scenario.config_file(*key))
    r = run_scenario(sc, 500.0, task={'task': 'pose'})
    print(key, {k: r[k] for k in ('max_e_after_T_mm', 'max_orientation_error_mrad',
                                  'max_orientation_error_last_period_mrad',
                                  'q_return_each_period_rad', 'joint_limit_ticks')})
    assert r['task'] == 'pose' and r['orientation_reference'] == 'hold'
    assert r['max_orientation_error_mrad'] <= after
    assert r['max_orientation_error_last_period_mrad'] <= last
    assert r['max_e_after_T_mm'] <= position
    assert r['max_tool_rotation_from_start_deg'] < 0.1
    assert r['repeatability_term'] is (key[0] == 'panda')
    assert all(v <= lim for v, lim in zip(r['peak_joint_speed_rad_s'],
                                          r['joint_speed_limit_rad_s']))
    if key[0] == 'panda':       # the issue's return target (the UR5's is reported only)
        assert max(r['q_return_each_period_rad']) <= 2e-3


def test_return_weight_is_continuous_and_takes_the_self_motion_to_zero_at_t():
    """ds/dt = -K s + f with K of Eq. (27) plus the time-to-go part (derivation 14.5)."""
    T, k_max, c = math.pi, 10.0, 2.0
    assert return_weight(0.3 * T, T, c) == 0.0 and return_weight(0.5 * T, T, c) == 0.0
    assert return_weight(0.5 * T + 1e-9, T, c) < 1e-7           # continuous at T/2
    assert return_weight(T - 0.01, T, c) == pytest.approx(c / 0.01 - 2 * c / T)
    assert return_weight(2 * T - 0.01, T, c) == return_weight(T - 0.01, T, c)
    assert return_weight(0.9 * T, T, 0.0) == 0.0

    def end(c, h=1e-5):           # from s = 0.5 at 0.6 T, a forcing that ends with the task
        s, t = 0.5, 0.6 * T
        while t < T - 0.5 * h:
            tm = t + 0.5 * h
            K = repeat_weight(tm, T, k_max) + min(return_weight(tm, T, c), RETURN_STEP / h)
            s += h * (-K * s + 0.3 * (T - tm))
            t += h
        return abs(s)
    # Eq. (27) alone: exponential decay, never zero at T; with c: (T - t)^c, and the forcing's
    # share F (T - t) / (c - 1) goes to zero with it
    assert end(0.0) > 1e-3
    assert end(2.0) < 1e-8


def test_the_self_motion_eq_27_leaves_on_the_panda_circle():
    """derivation 14.5's figures: s = n(q)^T (q - q_ini) along the stacked J's null vector."""
    sc = scenario.Scenario.load(scenario.config_file('panda', 'circle'))
    tr, _ = scenario_trace(sc, 500.0, periods=1, task={'task': 'pose', 'k_return': 0.0})
    robot = sc.robot
    T, q_ini = sc.path().period, np.array(robot.q_ini)

    def s_at(frac):
        k = next(i for i, s in enumerate(tr.s) if s >= frac * T - 1e-9)
        q = np.array(tr.q[k])
        J = np.vstack([robot.arm.jacobian(q, tr.a_hat[k]), 0.1 * o.angular_jacobian(robot.arm, q)])
        n = np.linalg.svd(J)[2][-1]
        return abs(n @ (q - q_ini)), np.linalg.norm(q - q_ini)
    (s_half, _), (s_peak, _), (s_end, d_end) = s_at(0.5), s_at(0.625), s_at(1.0 - 1e-6)
    print('s at T/2 %.3f, 0.625 T %.3f, T %.2e of |q - q_ini| %.2e' % (s_half, s_peak, s_end,
                                                                     d_end))
    assert 0.25 < s_half < s_peak and s_peak > 0.4
    assert s_end > 0.95 * d_end > 2e-3            # what is left at T is the self-motion


def test_time_to_go_return_closes_the_period_where_eq_27_alone_does_not():
    """Panda circle, task pose, hold: the return at T, 2T and the command's step at T."""
    sc = scenario.Scenario.load(scenario.config_file('panda', 'circle'))
    old = run_scenario(sc, 500.0, periods=2, task={'task': 'pose', 'k_return': 0.0})
    new = run_scenario(sc, 500.0, periods=2, task={'task': 'pose'})
    print('return', old['q_return_each_period_rad'], new['q_return_each_period_rad'],
          'command step', old['peak_command_acceleration_rad_s2'],
          new['peak_command_acceleration_rad_s2'])
    assert min(old['q_return_each_period_rad']) > 3e-3           # Eq. (27) alone: 3.2e-3
    assert max(new['q_return_each_period_rad']) < 1e-4
    # Eq. (27)'s K drops from K_max to 0 at NT with the self-motion not yet home: a step of
    # the command (11.6 rad/s^2); with the return the self-motion's velocity is ~0 there
    assert old['peak_command_acceleration_rad_s2'] > 10.0
    assert new['peak_command_acceleration_rad_s2'] < 3.0
    assert new['max_e_after_T_mm'] <= 0.15 and new['max_orientation_error_mrad'] <= 0.5


def test_task_position_keeps_todays_figures_and_the_tool_turns():
    """docs/results.md's Panda circle row at 500 Hz, and the issue's 22.1 deg."""
    sc = scenario.Scenario.load(scenario.config_file('panda', 'circle'))
    r = run_scenario(sc, 500.0)
    assert r['task'] == 'position' and r['max_orientation_error_mrad'] is None
    assert round(r['max_e_after_T_mm'], 4) == 0.0949
    assert round(r['max_e_last_period_mm'], 4) == 0.0030
    assert f'{r["q_return_rad"]:.2e}' == '2.30e-03'
    assert r['max_tool_rotation_from_start_deg'] == pytest.approx(22.1, abs=0.05)


def test_time_to_go_return_keeps_with_late_ticks():
    """30 % of the ticks 2-4 periods long (a loaded machine): the return is still made."""
    sc = scenario.Scenario.load(scenario.config_file('panda', 'circle'))
    robot = sc.robot
    arm, theta = sc.truth
    law = AdaptiveLaw(robot.arm, sc.path(), robot.nominal, robot.q_ini,
                      replace(sc.config(), task='pose'), 500.0, **sc.law_options())
    h, T = 1.0 / 500.0, sc.path().period
    rng = np.random.default_rng(1)
    q, u, t, hist = list(robot.q_ini), [0.0] * robot.n, 0.0, []
    while not hist or hist[-1][0] < 2 * T + 0.05:
        res = law.step(t, q, u, arm.fk(q, theta))
        u = list(res.qdot_cmd)
        hist.append((res.path_time, list(q)))
        dt = h * (1 + (rng.random() < 0.3) * rng.integers(1, 4))
        q = [a + b * dt for a, b in zip(q, u)]
        t += dt
    back = []
    for n in (1, 2):        # q at the path time nT, between the ticks around it
        k = next(i for i, (s, _) in enumerate(hist) if s >= n * T)
        (s0, q0), (s1, q1) = hist[k - 1], hist[k]
        w = (n * T - s0) / (s1 - s0)
        back.append(math.dist([a + w * (b - a) for a, b in zip(q0, q1)], robot.q_ini))
    print('return with late ticks', back)
    assert max(back) < 5e-4                 # Eq. (27) alone: 3e-3 here


def _loop(robot_name, path_name, cfg, seconds, change=None, tool_rotation=None):
    """A closed loop on the scenario's true arm; ``change(t, law)`` may reconfigure it.

    Returns per tick (t, |e| true, orientation error vs R_d by yourdfpy's product, max |u|).
    ``tool_rotation``: a turn of the tool against the flange the model does not know; the
    law is given the measured orientation (R(q) R_tool) as ee_pose would carry it.
    """
    sc = scenario.Scenario.load(scenario.config_file(robot_name, path_name))
    robot = sc.robot
    arm, theta = sc.truth
    checker = UrdfOrientation.of_robot(robot)
    law = AdaptiveLaw(robot.arm, sc.path(), robot.nominal, robot.q_ini,
                      replace(sc.config(), **cfg), 500.0, **sc.law_options())
    h = 1.0 / 500.0
    q, u, t, out = list(robot.q_ini), [0.0] * robot.n, 0.0, []
    R_tool = np.eye(3) if tool_rotation is None else tool_rotation
    while t < seconds:
        x = arm.fk(q, theta)
        R_true = checker.rotation(q) @ R_tool
        if change:
            change(t, law)
        res = law.step(t, q, u, x, orientation=o.quaternion(R_true))
        u = list(res.qdot_cmd)
        err = math.dist(x, res.x_d)
        out.append((t, err, o.angle_between(R_true, o.quaternion_matrix(res.q_d)),
                    max(map(abs, u)), R_true, u))
        q = [a + b * h for a, b in zip(q, u)]
        t += h
    return out, law


def test_a_20_degree_step_of_orientation_rpy_while_tracking():
    """The issue's last target: reached within the limits, the tip within 1 mm."""
    robot = load_robot('panda')
    R0 = o.rotation(robot.arm, robot.q_ini)
    rpy0 = _rpy(R0)
    step = np.array(rpy0) + np.array((0.0, math.radians(20.0), 0.0))
    goal = o.rpy_matrix(step)
    assert o.angle_between(goal, R0) > math.radians(19.0)

    def change(t, law):            # at 4 s, in the path's second period
        if t >= 4.0 and law.config.orientation_rpy != tuple(step):
            law.set_config(replace(law.config, orientation_rpy=tuple(step)))
    out, law = _loop('panda', 'circle', dict(task='pose', orientation_reference='fixed',
                                             orientation_rpy=tuple(rpy0)), 8.0, change)
    vmax = law.config.max_joint_velocity
    after = [r for r in out if r[0] >= 1.0]
    print('step: max |e| %.4f mm, max |u| %.3f rad/s, final %.4f mrad' % (
        max(r[1] for r in after) * 1e3, max(r[3] for r in out), out[-1][2] * 1e3))
    assert max(r[3] for r in out) <= vmax
    accel = max(max(abs(a - b) for a, b in zip(r0[5], r1[5])) / (r1[0] - r0[0])
                for r0, r1 in zip(out, out[1:]))
    print('step: the command changes by at most %.2f rad/s^2' % accel)
    assert accel <= law.config.max_joint_acceleration
    # the default reference_max_angular_speed (0.2 rad/s): the tool's length, unobservable
    # while the orientation was held, shows while it turns (0.5 rad/s: 1.3 mm)
    assert max(r[1] for r in after) < 1e-3
    before = [r for r in out if r[0] < 4.0][-1]
    assert o.angle_between(before[4], goal) > math.radians(19.0)
    assert o.angle_between(out[-1][4], goal) < 1e-3     # reached (yourdfpy's R)
    turn = 1.875 * o.angle_between(goal, R0) / law.config.reference_max_angular_speed
    assert turn < 3.5                                   # min-jerk: 1.875 x the mean speed
    assert max(r[2] for r in out) < 1e-3                # R_d followed all along


def _rpy(R):
    """URDF rpy of R (pitch inside +-pi/2)."""
    return (math.atan2(R[2, 1], R[2, 2]), -math.asin(R[2, 0]), math.atan2(R[1, 0], R[0, 0]))


def test_orientation_source_measured_reaches_a_fixed_target_with_an_unknown_tool_rotation():
    """The model's R(q) is the flange's: with a turned tool only ee_pose's orientation helps."""
    robot = load_robot('panda')
    R_tool = o.exp((0.0, 0.2, 0.0))                 # 11.5 deg the model does not know
    target = o.rpy_matrix(_rpy(o.rotation(robot.arm, robot.q_ini) @ o.exp((0.1, 0, 0))))
    cfg = dict(task='pose', orientation_reference='fixed', orientation_rpy=_rpy(target))
    out, _ = _loop('panda', 'circle', dict(cfg, orientation_source='measured'), 3.5,
                   tool_rotation=R_tool)
    assert o.angle_between(out[-1][4], target) < 1e-3
    out, _ = _loop('panda', 'circle', dict(cfg, orientation_source='model'), 3.5,
                   tool_rotation=R_tool)
    # the model's flange is on target; the tool is off by R_tool, as section 14 says
    assert o.angle_between(out[-1][4], target) == pytest.approx(0.2, abs=1e-3)


def test_a_streamed_pose_target_carries_its_orientation():
    """reference: pose with task pose: the target's quaternion is the tool's goal."""
    robot = load_robot('panda')
    arm, theta = robot.true_arm([0.31788, 0.2965, 0.09394, -0.06301, 0.37088, 0.07377,
                                 0.12528], 0.1)
    ref = PoseReference(3, 0.2, 1.0)
    law = AdaptiveLaw(robot.arm, ref, robot.nominal, robot.q_ini, LawConfig(task='pose'),
                      500.0, **robot_law_options(robot, 0.3))
    with pytest.raises(LawError, match='finite and non-zero'):
        law.set_orientation_goal((0.0, 0.0, 0.0, 0.0))
    R0 = o.rotation(robot.arm, robot.q_ini)
    goal = o.exp((0.0, 0.15, 0.0)) @ R0
    q, u, t, h = list(robot.q_ini), [0.0] * 7, 0.0, 0.002
    x0 = arm.fk(q, theta)
    while t < 4.0:
        if abs(t - 0.2) < 1e-6:
            ref.set_target([x0[0] + 0.03, x0[1], x0[2] - 0.02])
            law.set_orientation_goal(o.quaternion(goal))
        res = law.step(t, q, u, arm.fk(q, theta))
        u = list(res.qdot_cmd)
        q = [a + b * h for a, b in zip(q, u)]
        t += h
    x = arm.fk(q, theta)
    assert math.dist(x, (x0[0] + 0.03, x0[1], x0[2] - 0.02)) < 1e-4
    assert o.angle_between(o.rotation(arm, q), goal) < 1e-4


def test_orientation_check_on_a_synthetic_recording_with_known_figures(tmp_path):
    """tools.orientation_check: joint 1 (about the base z) off by 2 mrad, then 1 mrad after T."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from adaptive_tracker.tools import orientation_check
    from adaptive_tracker.tools.recording import McapSink

    robot = load_robot('panda')
    R0 = o.rotation(robot.arm, robot.q_ini)
    path = tmp_path / 'pose.mcap'
    sink = McapSink(path, attachments={})
    for topic, kind in (('/joint_states', 'sensor_msgs/msg/JointState'),
                        ('/ee_pose', 'geometry_msgs/msg/PoseStamped'),
                        ('/desired_pose', 'geometry_msgs/msg/PoseStamped')):
        sink.add_channel(topic, kind)
    t0 = 1_700_000_000 * 10**9
    for k in range(221):                       # 2.2 periods of 1 s at 100 Hz
        t = t0 + k * 10_000_000
        q = list(robot.q_ini)
        q[0] += 2e-3 if k < 100 else 1e-3
        x = robot.fk(q)
        js = JointState(name=list(robot.joint_names), position=q, velocity=[0.0] * 7)
        pose, desired = PoseStamped(), PoseStamped()
        for m in (js, pose, desired):
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(t, 10**9)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x
        desired.pose.position.x = x[0] + 1e-4
        desired.pose.position.y, desired.pose.position.z = x[1], x[2]
        qd = desired.pose.orientation
        qd.x, qd.y, qd.z, qd.w = o.quaternion(R0)
        for i, (topic, msg) in enumerate((('/joint_states', js), ('/ee_pose', pose),
                                          ('/desired_pose', desired))):
            sink.write(topic, serialize_message(msg), t + 1000 + i, t + 1000 + i)
    sink.close()
    assert orientation_check.is_pose_run([path])      # analyze then prints the figures
    out = orientation_check.check([path], 'panda', 1.0, ramp=0.0, periods=2)
    assert out['matched'] == 201 and out['tip_from'] == 'ee_pose'
    assert out['max_orientation_error_mrad'] == pytest.approx(1.0, abs=1e-9)
    assert out['max_orientation_error_last_period_mrad'] == pytest.approx(1.0, abs=1e-9)
    assert out['peak_orientation_error_mrad'] == pytest.approx(2.0, abs=1e-9)
    assert out['max_e_after_T_mm'] == pytest.approx(0.1, abs=1e-9)


# ---------------------------------------------------------------- reference_trajectory
def test_orientation_trajectory_passes_its_points_within_the_speed_and_joins_c1():
    """C2 spline of log(R_0^T R_k): through each point, from R_d's own rate, at rest at the end."""
    from adaptive_tracker.core.trajectory import TrajectoryRejected
    rng = np.random.default_rng(5)
    R0 = _random_rotations(rng, 1)[0]
    w0 = np.array((0.05, -0.02, 0.03))
    times = [1.5, 2.5, 4.0]
    Rs = [R0 @ o.exp(v) for v in ((0.1, 0.0, 0.05), (0.2, -0.1, 0.1), (0.25, -0.15, 0.3))]
    traj = o.OrientationTrajectory(1.0, R0, w0, [0.5] + times, [R0] + Rs, 0.5)  # 0.5: before t0
    for tk, Rk in zip(times, Rs):
        assert o.angle_between(traj.at(tk), Rk) < 1e-12
    assert o.angle_between(traj.at(1.0), R0) < 1e-12 and o.angle_between(traj.at(0.2), R0) == 0
    assert o.angle_between(traj.at(9.0), Rs[-1]) < 1e-12
    assert o.angle_between(traj.last, Rs[-1]) < 1e-12

    def rate(t, d=1e-5):
        return o.log(traj.at(t + d) @ traj.at(t - d).T) / (2 * d)
    assert np.allclose(rate(1.0 + 2e-6, 1e-6), w0, atol=1e-5)   # joins with R_d's rate
    assert np.linalg.norm(rate(4.0 - 1e-4)) < 1e-3               # at rest at the last point
    speeds = [np.linalg.norm(rate(t)) for t in np.linspace(1.0 + 1e-4, 4.0 - 1e-4, 400)]
    assert max(speeds) <= traj.peak * (1 + 1e-6) and traj.peak <= 0.5
    with pytest.raises(TrajectoryRejected) as err:               # too fast for 0.1 rad/s
        o.OrientationTrajectory(1.0, R0, w0, times, Rs, 0.1)
    assert err.value.kind.value == 'over_limits'
    with pytest.raises(TrajectoryRejected) as err:     # 180 deg from R_0: which way round?
        o.OrientationTrajectory(1.0, R0, w0, [2.0, 30.0], [R0 @ o.exp((2.0, 0, 0)),
                                                          R0 @ o.exp((0, 0, math.pi))], 10.0)
    assert err.value.kind.value == 'bad_orientation'
    with pytest.raises(TrajectoryRejected) as err:               # nothing after t0
        o.OrientationTrajectory(5.0, R0, w0, times, Rs, 0.5)
    assert err.value.kind.value == 'empty'


def test_a_trajectory_carries_its_orientations_through_the_law():
    """reference: trajectory with task pose: R_d passes each point's orientation at its time.

    The Panda with its true offsets and the unknown tool; the tip moves 4 cm while the tool
    turns 0.3 rad over 3 s; the tool (yourdfpy's FK) follows R_d, the tip x_d.
    """
    from adaptive_tracker.core.trajectory import TrajectoryReference, TrajectoryRejected
    robot = load_robot('panda')
    arm, theta = robot.true_arm([0.31788, 0.2965, 0.09394, -0.06301, 0.37088, 0.07377,
                                 0.12528], 0.1)
    checker = UrdfOrientation.of_robot(robot)
    ref = TrajectoryReference(3, 0.2, 1.0, 0.1)
    law = AdaptiveLaw(robot.arm, ref, robot.nominal, robot.q_ini, LawConfig(task='pose'),
                      500.0, **robot_law_options(robot, 0.3))
    R0 = o.rotation(robot.arm, robot.q_ini)
    q, u, t, h = list(robot.q_ini), [0.0] * 7, 0.0, 0.002
    x0 = np.array(arm.fk(q, theta))
    times = [1.0, 2.0, 3.5]
    pts = [x0 + d for d in ((0.01, 0.0, 0.0), (0.03, 0.01, -0.01), (0.03, 0.02, -0.02))]
    Rs = [o.exp(v) @ R0 for v in ((0.05, 0.0, 0.0), (0.15, 0.1, 0.0), (0.2, 0.2, 0.1))]
    seen, worst = {}, 0.0
    while t < 5.0:
        if abs(t - 0.4) < 1e-6:
            with pytest.raises(TrajectoryRejected):      # 0.3 rad in 0.1 s: over 0.2 rad/s
                law.orientation_trajectory(t, [0.5, 0.6], [o.quaternion(R0),
                                                           o.quaternion(Rs[-1])])
            planned = law.orientation_trajectory(t, times, [o.quaternion(R) for R in Rs])
            ref.replace(t, times, pts)
            law.follow_orientation(planned)
        res = law.step(t, q, u, arm.fk(q, theta))
        R_d = o.quaternion_matrix(res.q_d)
        for tk, Rk in zip(times, Rs):
            if abs(t - tk) < 1e-6:
                seen[tk] = o.angle_between(R_d, Rk)
        if t > 0.4:
            worst = max(worst, o.angle_between(checker.rotation(q), R_d))
        u = list(res.qdot_cmd)
        q = [a + b * h for a, b in zip(q, u)]
        t += h
    print('R_d at the points', seen, 'tool against R_d %.3g mrad' % (worst * 1e3))
    assert len(seen) == 3 and max(seen.values()) < 1e-9
    assert worst < 1e-3                                     # the tool follows within 1 mrad
    assert o.angle_between(checker.rotation(q), Rs[-1]) < 1e-4
    assert math.dist(arm.fk(q, theta), pts[-1]) < 1e-4


def test_the_joint_limit_stage_keeps_the_orientation_rows():
    """Panda circle, task pose, joint 3's lower limit moved into the path (-0.40 rad).

    The stage re-solves the stacked task with the bounded joint fixed (derivation 14.6):
    the joint stops at its band, the tool stays on R_d (the position-only re-solve lost
    264 mrad here), the tip within the issue's live bound.
    """
    sc = scenario.Scenario.load(scenario.config_file('panda', 'circle'))
    robot = sc.robot
    arm, theta = sc.truth
    opts = sc.law_options()
    lo, hi = (list(v) for v in opts['joint_limits'])
    lo[2] = -0.40
    opts['joint_limits'] = (tuple(lo), tuple(hi))
    law = AdaptiveLaw(robot.arm, sc.path(), robot.nominal, robot.q_ini,
                      replace(sc.config(), task='pose'), 500.0, **opts)
    checker = UrdfOrientation.of_robot(robot)
    h, T = 0.002, sc.path().period
    q, u, t = list(robot.q_ini), [0.0] * 7, 0.0
    acted, worst_o, worst_e, q3 = 0, 0.0, 0.0, math.inf
    while t < 2 * T:
        x = arm.fk(q, theta)
        res = law.step(t, q, u, x)
        u = list(res.qdot_cmd)
        acted += bool(law.limit_code)
        worst_o = max(worst_o, o.angle_between(checker.rotation(q), o.quaternion_matrix(res.q_d)))
        if res.path_time >= T:
            worst_e = max(worst_e, math.dist(x, res.x_d))
        q3 = min(q3, q[2])
        q = [a + b * h for a, b in zip(q, u)]
        t += h
    band = lo[2] + law.config.joint_limit_margin
    print('limit stage on %d ticks; orientation <= %.4f mrad; position after T %.4f mm; '
          'q3 >= %.5f (band %.3f)' % (acted, worst_o * 1e3, worst_e * 1e3, q3, band))
    assert acted > 100
    assert q3 >= band - 1e-9
    assert worst_o < 2e-3
    assert worst_e < 5e-4


def test_the_home_follows_a_turn_of_the_reference():
    """orientation_reference path turns the tool 30 deg: q_ini is out of reach; Eq. (23)'s
    home becomes the pose at the first period start after the turn, and the joints return
    to it each period (derivation 14.6)."""
    sc = scenario.Scenario.load(scenario.config_file('panda', 'circle'))
    r = run_scenario(sc, 500.0, periods=4, task={'task': 'pose', 'orientation_reference': 'path'})
    q_ini, home = r['q_return_each_period_rad'], r['q_return_home_each_period_rad']
    print('against q_ini', q_ini, 'against the home', home)
    assert min(q_ini[1:]) > 0.4                    # the turned tool: not back at q_ini
    assert home[0] == q_ini[0] and home[1] == q_ini[1]     # the turn (4.9 s) is not over
    assert max(home[2:]) < 5e-4                    # moved at 2T: back to it at 3T, 4T
