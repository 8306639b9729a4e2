"""Issue 11 in the core: the new path shapes, the approach, a path change, a resume."""

import math

import numpy as np
import pytest
from test_core_kinematics import assert_derivatives_match_differences

from adaptive_tracker.core.joint_speeds import check_path_speeds
from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.law import LawConfig
from adaptive_tracker.core.params import PAPER_A_NOMINAL, PAPER_Q_INI
from adaptive_tracker.core.paths import make_path, path_from_params, PathError, waypoint_pairs
from adaptive_tracker.core.reference import Approach, PoseReference
from adaptive_tracker.sim.references import approach_rows, paper_law, run_loop, switch_rows

RPY3 = (math.radians(30.0), 0.0, math.radians(20.0))
NEW = [('ellipse', dict(size=0.2, size2=0.1, omega=1.5)),
       ('lissajous', dict(size=0.1, size2=0.07, omega=1.0, ratio=(3, 2), phase=0.4)),
       ('waypoints', dict(duration=3.0)),
       ('waypoints', dict(duration=3.0, closed=False,
                          points=((0.0, 0.0), (0.1, 0.05), (0.05, 0.15), (-0.1, 0.1))))]


@pytest.mark.parametrize('name, kw', NEW, ids=['ellipse', 'lissajous', 'closed', 'open'])
@pytest.mark.parametrize('center, rpy', [((0.4, 0.3), (0.0, 0.0, 0.3)),
                                         ((0.3, -0.1, 0.5), RPY3)])
def test_new_shapes_have_exact_derivatives_and_their_period(name, kw, center, rpy):
    p = make_path(name, center=center, rpy=rpy, **kw)
    T = p.period
    # avoid the knots of a spline (there p'' is continuous but the differences straddle)
    for s in np.linspace(0.013, T - 0.017, 23):
        x0 = assert_derivatives_match_differences(p, s, 1e-7, 2e-5)
        if kw.get('closed', True):
            np.testing.assert_allclose(p.evaluate(s + T)[0], x0, atol=1e-12)


def test_ellipse_and_lissajous_formulas():
    e = make_path('ellipse', center=(0.0, 0.0), size=0.3, size2=0.1, omega=2.0)
    np.testing.assert_allclose(e.position(0.0), (0.3, 0.0), atol=1e-15)
    np.testing.assert_allclose(e.position(math.pi / 4), (0.0, 0.1), atol=1e-15)
    assert e.period == pytest.approx(math.pi)
    li = make_path('lissajous', center=(0.0, 0.0), size=0.1, size2=0.2, omega=1.0,
                   ratio=(3, 2), phase=0.5)
    t = 0.7
    np.testing.assert_allclose(li.position(t), (0.1 * math.sin(3 * t + 0.5),
                                                0.2 * math.sin(2 * t)), atol=1e-15)
    assert li.period == pytest.approx(2 * math.pi)


@pytest.mark.parametrize('closed', [True, False])
def test_waypoint_spline_passes_its_points_and_is_c2(closed):
    pts = ((0.1, 0.0), (0.0, 0.1), (-0.1, 0.02), (0.0, -0.1), (0.05, -0.05))
    p = make_path('waypoints', center=(0.0, 0.0), points=pts, duration=2.0, closed=closed)
    knots = p._knots
    for k, pt in enumerate(pts):
        np.testing.assert_allclose(p.position(knots[k]), pt, atol=1e-14)
    for k in knots[1:-1]:               # C2 at the inner knots
        lo, hi = p.evaluate(k - 1e-9), p.evaluate(k + 1e-9)
        np.testing.assert_allclose(lo[1], hi[1], atol=1e-6)
        np.testing.assert_allclose(lo[2], hi[2], atol=1e-6)
    if closed:                           # C2 across the seam of the period
        lo, hi = p.evaluate(2.0 - 1e-9), p.evaluate(2.0 + 1e-9)
        for a, b in zip(lo, hi):
            np.testing.assert_allclose(a, b, atol=1e-6)
    else:                                # clamped: at rest at both ends, then holds
        assert p.evaluate(0.0)[1] == (0.0, 0.0)
        np.testing.assert_allclose(p.evaluate(2.0 - 1e-9)[1], (0.0, 0.0), atol=1e-6)
        assert p.evaluate(5.0) == ((0.05, -0.05), (0.0, 0.0), (0.0, 0.0))


def test_bad_shapes_are_refused_with_reasons():
    with pytest.raises(PathError, match='second radius'):
        make_path('ellipse', size2=0.0)
    with pytest.raises(PathError, match='> 0'):
        make_path('ellipse', size=-0.1)
    with pytest.raises(PathError, match='coprime'):
        make_path('lissajous', ratio=(2, 4))
    with pytest.raises(PathError, match='coprime'):
        make_path('lissajous', ratio=(1.5, 2))
    with pytest.raises(PathError, match='even count'):
        waypoint_pairs([0.1, 0.2, 0.3])
    with pytest.raises(PathError, match='at least 3 points'):
        make_path('waypoints', points=((0, 0), (0.1, 0)))
    with pytest.raises(PathError, match='coincide'):
        make_path('waypoints', points=((0, 0), (0, 0), (0.1, 0)))
    with pytest.raises(PathError, match='path_duration'):
        make_path('waypoints', duration=0.0)
    values = {'path': 'waypoints', 'path_center': (0.4, 0.3), 'path_size': 0.2,
              'path_omega': 2.0, 'path_waypoints': (0.1, 0.1, 0.2), 'path_duration': 4.0}
    with pytest.raises(PathError, match='even count'):
        path_from_params(values, 2)


def test_a_shape_too_fast_for_the_joints_is_refused():
    arm = PlanarArm(4)
    cfg = LawConfig()
    slow = make_path('ellipse', center=(0.45, 0.3), size=0.15, size2=0.1, omega=1.0)
    fast = make_path('ellipse', center=(0.45, 0.3), size=0.15, size2=0.1, omega=12.0)
    limits = [3.0] * 4
    names = ['j1', 'j2', 'j3', 'j4']
    assert check_path_speeds(arm, PAPER_A_NOMINAL, slow, PAPER_Q_INI, cfg, 200.0, limits,
                             names).refused is None
    why = check_path_speeds(arm, PAPER_A_NOMINAL, fast, PAPER_Q_INI, cfg, 200.0, limits,
                            names).refused
    assert why and 'rad/s of joint' in why


def test_approach_reference_is_smooth_and_joins_the_path_at_rest():
    path = make_path('circle')
    ap = Approach(path, (0.2, 0.5), (0.05, -0.02), 0.0, 2.0, 0.5)
    assert ap.evaluate(0.0) == ((0.2, 0.5), (0.05, -0.02), (0.0, 0.0))
    for s in np.linspace(0.01, 3.5, 40):
        assert_derivatives_match_differences(ap, s, 1e-7, 1e-5)
    end = ap.evaluate(2.0)
    np.testing.assert_allclose(end[0], path.position(0.0), atol=1e-15)
    np.testing.assert_allclose(end[1], (0.0, 0.0), atol=1e-15)
    assert ap.cycle(1.0) == (0.0, 0.0)                 # no null-space return while on it
    tau, rate = ap.cycle(2.0 + 0.5 + 1.0)              # after the ramp: the path's own time
    assert tau == pytest.approx(1.0 + 0.25) and rate == 1.0


def test_start_away_approaches_within_the_joint_limits():
    app, today = approach_rows(500.0, distance=0.3)
    assert app['approach_s'] > 1.0
    assert app['peak_speed'] <= app['vmax']
    assert app['peak_change'] <= app['dmax']         # the whole run, approach and after
    assert app['saturated_ticks'] == 0
    assert app['after_T'] < 1e-4
    # the law of before: a lurch at the velocity limit
    assert today['peak_speed'] == pytest.approx(today['vmax'])
    assert today['peak_change'] > 10 * today['dmax']


def test_path_change_at_run_time_stays_within_the_limits():
    r, = switch_rows(500.0)
    assert r['approach_s'] > 0.5
    assert r['peak_speed'] <= r['vmax'] and r['peak_change'] <= r['dmax']
    assert r['after'] < 1e-3 and r['after_T'] < 1e-4


def test_resume_after_the_arm_was_moved_approaches_again():
    law = paper_law(make_path('circle'), 500.0)
    moved = {}

    def push(law_, q):           # the driver was down: the arm was moved 5 cm, then stands
        law_.hold()
        q[0] += 0.1
        moved['x'] = law_.model.fk(q, PAPER_A_NOMINAL)
        return [0.0] * 4

    run = run_loop(law, PAPER_Q_INI, 6.0, events={1500: push})
    assert law.approach is not None and law.approach.length > 0.03
    assert max(map(abs, (v for u in run.u for v in u))) <= law.config.max_joint_velocity
    d = np.abs(np.diff(np.array(run.u[1500:]), axis=0)).max()
    assert d <= law.config.max_joint_acceleration * law.h
    assert max(run.e[1500:]) < 1e-3


def test_reset_restores_the_configured_home():
    law = paper_law(make_path('circle', center=(0.3, 0.5)), 500.0)
    run_loop(law, PAPER_Q_INI, 6.0)
    assert law.approach is not None and law.approach.duration < 5.0
    assert not np.allclose(law._q_home, PAPER_Q_INI)     # the pose at the path's start
    law.reset()
    np.testing.assert_array_equal(law._q_home, PAPER_Q_INI)


def test_pose_filter_respects_its_limits_and_does_not_overshoot():
    ref = PoseReference(2, 0.2, 1.0)
    ref.restart((0.6, 0.3), (0.0, 0.0))
    ref.set_target((0.6, 0.5))
    ts = np.arange(0.0, 3.0, 0.002)
    out = [ref.evaluate(t) for t in ts]
    speed = [math.hypot(*v) for _, v, _ in out]
    accel = [math.hypot(*a) for _, _, a in out]
    assert max(speed) <= 0.2 + 1e-12 and max(accel) <= 1.0 + 1e-9
    assert max(p[1] for p, _, _ in out) <= 0.5 + 1e-9            # no overshoot
    assert math.dist(out[-1][0], (0.6, 0.5)) < 1e-4
    # read back the past: the stored states, interpolated, agree with the integration
    back = ref.evaluate(ts[-1] - 0.01)
    np.testing.assert_allclose(back[0], out[-6][0], atol=1e-9)
    # a still target: x_d holds it
    assert ref.evaluate(10.0)[1] == pytest.approx((0.0, 0.0), abs=1e-6)


def test_pose_filter_without_a_target_holds_where_it_restarted():
    """Issue 27 (1): no target is made up (it was the origin, and the arm drove there)."""
    ref = PoseReference(2, 0.2, 1.0)
    assert ref.target is None
    ref.restart((0.6, 0.3), (0.0, 0.0))
    for tau in (0.0, 1.0, 10.0):
        p, v, a = ref.evaluate(tau)
        assert p == pytest.approx((0.6, 0.3), abs=1e-12) and v == pytest.approx((0, 0))
    ref = PoseReference(2, 0.2, 1.0)
    ref.restart((0.6, 0.3), (0.05, 0.0))          # moving: brought to rest near x0
    p, v, _ = ref.evaluate(10.0)
    assert ref.target is None and v == pytest.approx((0.0, 0.0), abs=1e-9)
    assert 0.6 < p[0] < 0.6 + 0.05 ** 2 / 1.0 and p[1] == pytest.approx(0.3)


def test_pose_reference_law_steps_smoothly_with_a_constant_null_space_gain():
    from adaptive_tracker.sim.references import pose_circle_row, pose_step_row
    r = pose_step_row(500.0)
    assert r['peak_change'] <= 20.0 / 500.0 and r['overshoot'] < 1e-6
    assert 0.3 < r['settle_s'] < 3.0
    held = pose_circle_row(500.0, k_null=1.0, periods=5)
    free = pose_circle_row(500.0, k_null=0.0, periods=5)
    assert held['drift'][-1] < 0.5 * free['drift'][-1]     # k_null holds the joints back
