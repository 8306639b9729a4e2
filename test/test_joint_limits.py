"""Joint position limits (issue 26): the command stage's hard bound, its avoidance term and
the path check's position verdict."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from adaptive_tracker.core import joint_limits
from adaptive_tracker.core.joint_limits import LimitStage, stop_speed
from adaptive_tracker.core.joint_speeds import check_path_speeds, robot_law_options
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig, LawError
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.core.reference import PoseReference
from adaptive_tracker.core.robots import load_robot

PANDA = load_robot('panda')
UR5 = load_robot('ur5')
H = 1.0 / 500.0
MARGIN = 0.05


def violations(q, u, lower, upper, margin, h, eps=1e-9):
    """Joints whose command drives them into the margin (or further out from inside it)."""
    bad = []
    for j, (qj, uj, lo, hi) in enumerate(zip(q, u, lower, upper)):
        lo, hi = lo + margin, hi - margin
        if lo <= qj <= hi:
            if not lo - eps <= qj + uj * h <= hi + eps:
                bad.append(j)
        elif (qj > hi and uj > eps) or (qj < lo and uj < -eps):
            bad.append(j)
    return bad


@st.composite
def tick(draw, robot):
    """A tick anywhere: joints inside the band, in the margin or past the limits."""
    q = []
    for lo, hi in zip(robot.q_min, robot.q_max):
        where = draw(st.sampled_from(('inside', 'near', 'beyond')))
        if where == 'inside':
            q.append(draw(st.floats(lo + MARGIN, hi - MARGIN)))
        elif where == 'near':    # within 0.3 rad of an edge, either side of the margin
            side = draw(st.booleans())
            d = draw(st.floats(-0.02, 0.3))
            q.append(hi - d if side else lo + d)
        else:
            side = draw(st.booleans())
            d = draw(st.floats(0.0, 0.5))
            q.append(hi + d if side else lo - d)
    n = robot.n
    u_prev = draw(st.lists(st.floats(-2.0, 2.0), min_size=n, max_size=n))
    u = draw(st.lists(st.floats(-3.0, 3.0), min_size=n, max_size=n))
    v = draw(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3))
    K = draw(st.floats(0.0, 20.0))
    return q, u_prev, u, v, K


@pytest.mark.parametrize('robot', [PANDA, UR5], ids=['panda', 'ur5'])
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_no_command_enters_the_margin(robot, data):
    q, u_prev, u, v, K = data.draw(tick(robot))
    gain = data.draw(st.sampled_from((0.0, 5.0, 50.0)))
    stage = LimitStage(robot.q_min, robot.q_max, MARGIN, 20.0, gain, 0.15)
    prm = stage.prm(H, 2.175, 0.01, 0.05)
    u_arr = np.array(u)
    stage.apply(robot.arm.chain, np.array(robot.nominal), np.array(q), np.array(u_prev),
                u_arr, np.array(v), K, np.array(robot.q_ini), prm)
    assert violations(q, u_arr, robot.q_min, robot.q_max, MARGIN, H) == []
    # and within the braking bound: the stop at 20 rad/s^2 after one more period fits
    for qj, uj, lo, hi in zip(q, u_arr, robot.q_min, robot.q_max):
        assert uj <= stop_speed(hi - MARGIN - qj, 20.0, H) + 1e-9
        assert -uj <= stop_speed(qj - lo - MARGIN, 20.0, H) + 1e-9
        assert abs(uj) <= 2.175 + 1e-9


def test_stop_speed_fits_the_room():
    for d in (1e-6, 1e-3, 0.01, 0.05, 0.5):
        v = stop_speed(d, 20.0, H)
        assert v * H + v * v / 40.0 == pytest.approx(d)
    assert stop_speed(0.0, 20.0, H) == 0.0
    assert stop_speed(-0.1, 20.0, H) == 0.0


def test_far_from_limits_the_law_is_unchanged():
    """Every joint far from its zone: the commands are bit-identical to a law without limits."""
    path = make_path('circle', center=(0.0, 0.0, 0.0), size=0.05, omega=2.0,
                     rpy=(0.5, 0.0, 0.3), start='current')
    options = robot_law_options(PANDA, 0.3)
    plain = dict(options)
    plain.pop('joint_limits')
    laws = [AdaptiveLaw(PANDA.arm, path, PANDA.nominal, PANDA.q_ini, LawConfig(), 500.0, **o)
            for o in (options, plain)]
    q = [list(PANDA.q_ini), list(PANDA.q_ini)]
    u = [[0.0] * 7, [0.0] * 7]
    for k in range(600):
        for i, law in enumerate(laws):
            res = law.step(k * H, q[i], u[i], PANDA.fk(q[i]))
            u[i] = list(res.qdot_cmd)
            q[i] = [a + b * H for a, b in zip(q[i], u[i])]
        assert u[0] == u[1]
    assert laws[0].limit_report.code == 0


def _run(robot, law, q, theta, arm, steps, target=None):
    """Step ``law`` on a kinematic plant; return the worst violations seen and q."""
    u = [0.0] * robot.n
    bad = []
    for k in range(steps):
        if target is not None:
            law.path.set_target(target(k * H))
        res = law.step(k * H, q, u, arm.fk(q, theta))
        u = list(res.qdot_cmd)
        bad += violations(q, u, robot.q_min, robot.q_max, MARGIN, H)
        q = [a + b * H for a, b in zip(q, u)]
    return bad, q


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), servo=st.sampled_from((0.0, 0.02)))
def test_pose_reference_into_a_limit_stops_short(seed, servo):
    """A streamed target that pulls the arm through its limits: no command enters a margin,
    with an ideal arm or with a planned servo lag (the lead's command is clamped too)."""
    rng = np.random.default_rng(seed)
    robot = PANDA
    arm, theta = robot.true_arm(None, 0.1)
    q0 = [float(rng.uniform(lo + MARGIN, hi - MARGIN))
          for lo, hi in zip(robot.q_min, robot.q_max)]
    x0 = np.array(arm.fk(q0, theta))
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    cfg = LawConfig(max_joint_velocity=2.175, actuator_time_constant=servo,
                    estimate_actuator_lag=False)
    law = AdaptiveLaw(robot.arm, PoseReference(3, 0.3, 1.0), robot.nominal, q0, cfg, 500.0,
                      **robot_law_options(robot, 0.3))
    bad, _ = _run(robot, law, q0, theta, arm, 1500,
                  target=lambda t: (x0 + direction * min(t, 1.5) * 0.4).tolist())
    assert bad == []


def test_started_beyond_the_margin_only_moves_back():
    """Joint 4 starts 0.02 rad from its upper limit (inside the margin): it never goes up."""
    robot = PANDA
    q0 = list(robot.q_ini)
    q0[3] = robot.q_max[3] - 0.02
    path = make_path('circle', center=(0.0, 0.0, 0.0), size=0.1, omega=2.0,
                     rpy=(0.0, 0.0, 0.0), start='current')
    law = AdaptiveLaw(robot.arm, path, robot.nominal, q0, LawConfig(max_joint_velocity=2.175),
                      500.0, **robot_law_options(robot, 0.3))
    q, u = list(q0), [0.0] * 7
    highest = q0[3]
    for k in range(1500):
        res = law.step(k * H, q, u, robot.fk(q))
        u = list(res.qdot_cmd)
        assert not violations(q, u, robot.q_min, robot.q_max, MARGIN, H)
        q = [a + b * H for a, b in zip(q, u)]
        assert q[3] <= highest + 1e-12
        highest = max(highest, q[3]) if q[3] > robot.q_max[3] - MARGIN else highest


def test_sns_keeps_the_task_with_the_redundancy():
    """A joint held at its bound: the other six still give the task velocity (Panda, m = 3)."""
    robot = PANDA
    q = np.array(robot.q_ini)
    q[3] = robot.q_max[3] - MARGIN - 1e-4        # joint 4 at its band edge
    stage = LimitStage(robot.q_min, robot.q_max, MARGIN, 20.0, 0.0, 0.15)
    a = np.array(robot.nominal)
    J = np.array(robot.arm.jacobian(q.tolist(), robot.nominal))
    u = np.linalg.pinv(J) @ np.array([0.05, 0.0, 0.05])
    u[3] = abs(u[3]) + 0.5                       # the law's command drives joint 4 up
    v = J @ u
    stage.apply(robot.arm.chain, a, q, np.zeros(7), u, v, 0.0, np.array(robot.q_ini),
                stage.prm(H, 2.175, 0.01, 0.05))
    assert stage.code & joint_limits.BOUNDED
    assert not stage.code & joint_limits.TASK_CUT
    assert u[3] <= stop_speed(1e-4, 20.0, H) + 1e-12
    np.testing.assert_allclose(J @ u, v, atol=1e-6)
    assert stage.report().bounded == (3,)


def test_the_laws_own_velocity_saturation_is_no_limit():
    """A command the law scaled to max_joint_velocity (its fastest joint one rounding above
    it), every joint far from its zone: the stage leaves it alone (no bound, no cut: a cut
    would hold the adaptation, LIMIT_ADAPT_HOLD, for a saturation)."""
    robot = PANDA
    stage = LimitStage(robot.q_min, robot.q_max, MARGIN, 20.0, 120.0, 0.05)
    vmax = 0.4
    q = np.array(robot.q_ini)
    J = np.array(robot.arm.jacobian(q.tolist(), robot.nominal))
    u = np.linalg.pinv(J) @ np.array([0.3, -0.1, 0.2])
    u *= vmax / np.max(np.abs(u))
    u[np.argmax(np.abs(u))] = np.nextafter(vmax, np.inf) * np.sign(u[np.argmax(np.abs(u))])
    before = u.copy()
    code = stage.apply(robot.arm.chain, np.array(robot.nominal), q, np.zeros(7), u, J @ u,
                       0.0, q.copy(), stage.prm(H, vmax, 0.01, 0.05))
    assert code == 0 and stage.report().bounded == ()
    np.testing.assert_array_equal(u, before)


def test_a_saturated_law_far_from_its_limits_cuts_nothing():
    """The Panda on a circle too fast for max_joint_velocity 0.4 rad/s, 0.5 rad or more from
    every limit: most ticks saturated, none counted as held or cut by a limit."""
    arm, theta = PANDA.true_arm(None, 0.1)
    q0 = list(PANDA.q_ini)
    path = make_path('circle', center=(0.0, 0.0, 0.0), size=0.15, omega=2.0 * math.pi / 1.5,
                     rpy=(0.3, 0.2, 0.1), start='current').anchor(arm.fk(q0, theta))
    law = AdaptiveLaw(PANDA.arm, path, PANDA.nominal, q0, LawConfig(max_joint_velocity=0.4),
                      500.0, **robot_law_options(PANDA, 0.3))
    q, u = np.array(q0), np.zeros(7)
    saturated, limited = 0, 0
    lo, hi = np.array(PANDA.q_min), np.array(PANDA.q_max)
    for k in range(750):
        res = law.step(k * H, q.tolist(), u.tolist(), arm.fk(q.tolist(), theta))
        u = np.array(res.qdot_cmd)
        saturated += bool(res.saturated)
        limited += bool(law.limit_code & (joint_limits.BOUNDED | joint_limits.TASK_CUT))
        assert np.min(np.minimum(q - lo, hi - q)) > 0.3
        q = q + u * H
    assert saturated > 500
    assert limited == 0


def test_avoidance_pushes_away_inside_its_zone_only():
    robot = PANDA
    stage = LimitStage(robot.q_min, robot.q_max, MARGIN, 20.0, 5.0, 0.15)
    q = np.array(robot.q_ini)
    prm = stage.prm(H, 2.175, 0.01, 0.05)
    u = np.zeros(7)
    args = (robot.arm.chain, np.array(robot.nominal))
    stage.apply(*args, q, np.zeros(7), u, np.zeros(3), 0.0, q.copy(), prm)
    assert stage.code == 0 and not np.any(stage.push)
    q[5] = robot.q_min[5] + MARGIN + 0.05        # joint 6 inside its zone, near its lower edge
    stage.apply(*args, q, np.zeros(7), u, np.zeros(3), 0.0, q.copy(), prm)
    assert stage.code & joint_limits.AVOIDING
    assert stage.push[5] == pytest.approx(5.0 * 0.1 ** 2 / 0.15)
    assert np.count_nonzero(stage.push) == 1
    assert u[5] > 0.0                            # away from the lower limit
    J = np.array(robot.arm.jacobian(q.tolist(), robot.nominal))
    np.testing.assert_allclose(J @ u, 0.0, atol=1e-4)   # in the null space (damped)


def test_margin_leaving_no_room_is_refused():
    with pytest.raises(LawError, match='no room'):
        AdaptiveLaw(PANDA.arm, make_path('circle', center=(0.0, 0.0, 0.0), size=0.1,
                                         rpy=(0.0, 0.0, 0.0), start='current'),
                    PANDA.nominal, PANDA.q_ini, LawConfig(), 500.0,
                    joint_limits=([q - 0.04 for q in PANDA.q_ini],
                                  [q + 0.04 for q in PANDA.q_ini]))
    with pytest.raises(LawError, match='joint_limits'):
        AdaptiveLaw(PANDA.arm, make_path('circle', center=(0.0, 0.0, 0.0), size=0.1,
                                         rpy=(0.0, 0.0, 0.0), start='current'),
                    PANDA.nominal, PANDA.q_ini, LawConfig(), 500.0,
                    joint_limits=([0.0] * 3, [1.0] * 3))


ROWS = {1: ([0, 0.3, 0, -0.25, 0, 0.6, 0.785], (0.0, 0.0, 0.0)),
        2: ([0, -0.3, 0, -2.0, 0, 0.1, 0.785], (math.pi / 2, 0.0, 0.0))}


@pytest.mark.parametrize('row', [1, 2])
def test_issue_rows_refused_or_tracked_without_a_margin(row):
    """Issue 26's first two rows: refused at start, or tracked without reaching a margin."""
    from adaptive_tracker.sim import limits
    q0, rpy = ROWS[row]
    case = {'q0': q0, 'shape': 'circle', 'rpy': list(rpy), 'size': 0.12, 'period': math.pi}
    out = limits.run_case(PANDA, case, limits.law_config(PANDA, True))
    assert out['margin_commands'] == 0 and not out['passed_limit']
    if not out['refused']:
        assert not out['reached_margin'] and out['max_e_after_T_mm'] <= 0.5
    else:
        assert 'panda_joint' in out['refused'] and 'path time' in out['refused']


def test_check_names_joint_time_and_distance():
    q0, rpy = ROWS[1]
    path = make_path('circle', center=(0.0, 0.0, 0.0), size=0.12, omega=2.0, rpy=rpy,
                     start='current')
    cfg = LawConfig(max_joint_velocity=2.175)
    check = check_path_speeds(PANDA.arm, PANDA.nominal, path, q0, cfg, 500.0,
                              [2.175] * 7, PANDA.joint_names,
                              law_options=robot_law_options(PANDA, 0.3))
    assert check.refused and 'limit margin' in check.refused
    assert PANDA.joint_names[check.limit.joint] in check.refused
    assert 'path time' in check.refused and 'rad from its' in check.refused


def test_benchmark_short_run_keeps_every_command_outside_the_margins(capsys):
    """CI's short version of `python -m adaptive_tracker.sim.limits` (docs/results.md: 200)."""
    import json

    from adaptive_tracker.sim import limits
    assert limits.main(['--robot', 'panda', '--cases', '2', '--seed', '3', '--json',
                        '--quiet']) == 0
    rep = json.loads(capsys.readouterr().out)
    for mode in ('without_avoidance', 'with_avoidance'):
        assert rep[mode]['margin_commands'] == 0 and rep[mode]['pass_limit'] == 0
        assert rep[mode]['refused'] + rep[mode]['accepted'] == 2
    assert len(rep['per_case']) == 2


def test_a_cut_task_leaves_delta_x_hat_the_realised_one(monkeypatch):
    """Anti-windup (docs/derivation.md, section 12): on a tick whose task a limit cuts, the
    reference model's Delta x_hat is set back to what the bounded command realises,
    i21 e + i22 Delta x_hat = J_hat(q_mid) u h - (x_d(t + h) - x_d(t)); while the arm is held,
    Delta x_hat stays the arm's own, not the quasi-steady -(c0 / c1) e of Eq. (17')."""
    from adaptive_tracker.core import law as law_module
    from adaptive_tracker.core.kinematics import PlanarArm
    from adaptive_tracker.core.reference import PoseReference
    monkeypatch.setattr(law_module, 'LIMIT_ANTI_WINDUP', True)
    arm, a_true, a_nom, q0 = PlanarArm(2), (0.5, 0.4), (0.45, 0.44), (0.3, 1.2)
    cfg = LawConfig(max_joint_velocity=3.0)
    law = AdaptiveLaw(arm, PoseReference(2, 0.3, 1.0), a_nom, q0, cfg, 500.0,
                      joint_limits=([-3.0, 0.9], [3.0, 1.6]))
    x0 = np.array(arm.fk(q0, a_true))
    q, u = np.array(q0), np.zeros(2)
    _, _, i21, i22 = law._nominal
    cuts, gap, wound = 0, 0.0, 0.0
    for k in range(1250):      # the target 0.1 m outwards from 0.5 s: joint 2 is held
        t = k * H
        law.path.set_target((x0 * (1.0 + 0.1 / np.linalg.norm(x0) * (t >= 0.5))).tolist())
        u_prev = u
        res = law.step(t, q.tolist(), u.tolist(), arm.fk(q.tolist(), a_true))
        u = np.array(res.qdot_cmd)
        if law.limit_code & joint_limits.TASK_CUT:
            cuts += 1
            q_mid = q + 0.5 * H * u_prev          # J_hat where the law takes it
            J = np.array(arm.jacobian(q_mid.tolist(), res.a_hat))
            x_d_next = np.array(law._path_clock.position(t + H)[1])
            moved = i21 * np.array(res.e) + i22 * np.array(res.dx_hat)
            gap = max(gap, float(np.max(np.abs(moved - (J @ u * H - (x_d_next -
                                                                     np.array(res.x_d)))))))
            if t > 2.0:                # the reference at rest at the target, the arm held
                assert np.linalg.norm(res.e) > 0.01
                wound = max(wound, np.linalg.norm(res.dx_hat) / np.linalg.norm(res.e))
        q = q + u * H
    assert cuts > 100
    assert gap < 1e-9
    # Eq. (17') alone settles at |Delta x_hat| = c0 / c1 |e| = 9.2 |e| while the arm is held
    assert wound < 0.25 * (cfg.k1 * cfg.k2 + cfg.k3) / (cfg.k1 + cfg.k2), wound


def test_push_looks_ahead_along_the_command():
    """The push is judged where the law's command takes the joint a look-ahead on: a joint
    outside its zone moving fast towards its limit is pushed, one moving away is not."""
    robot = PANDA
    stage = LimitStage(robot.q_min, robot.q_max, MARGIN, 20.0, 5.0, 0.05, lookahead=0.1)
    prm = stage.prm(H, 2.175, 0.01, 0.05)
    args = (robot.arm.chain, np.array(robot.nominal))
    q = np.array(robot.q_ini)
    q[5] = robot.q_min[5] + MARGIN + 0.08        # 0.08 rad from its band: outside the zone
    for speed, pushed in ((-1.0, True), (-0.2, False), (1.0, False)):
        u = np.zeros(7)
        u[5] = speed                             # 0.1 s on: 0.08 + 0.1 speed from the band
        stage.apply(*args, q, np.zeros(7), u, np.zeros(3), 0.0, q.copy(), prm)
        assert bool(stage.code & joint_limits.AVOIDING) == pushed, speed
        if pushed:
            assert stage.push[5] == pytest.approx(5.0 * (0.05 + 0.02) ** 2 / 0.05)
