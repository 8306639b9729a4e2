"""core/trajectory.py: the C2 interpolant of a timed trajectory, its replacement and rejections."""

import math

import numpy as np
import pytest

from adaptive_tracker.core.trajectory import (
    _poly,
    clamped_spline,
    estimate_accels,
    Kind,
    Knots,
    quintic_coeffs,
    TrajectoryReference,
    TrajectoryRejected,
)

R, W, C = 0.2, 2.0, (0.4, 0.3)      # the paper's circle


def circle(t):
    t = np.asarray(t, dtype=float)
    P = np.c_[C[0] + R * np.cos(W * t), C[1] + R * np.sin(W * t)]
    V = np.c_[-R * W * np.sin(W * t), R * W * np.cos(W * t)]
    A = np.c_[-R * W * W * np.cos(W * t), -R * W * W * np.sin(W * t)]
    return P, V, A


def started(x0=(0.0, 0.0), speed=1.0, accel=2.0, jump=1.0):
    ref = TrajectoryReference(2, speed, accel, jump)
    ref.restart(x0, (0.0, 0.0), 0.0)
    return ref


def test_quintic_meets_its_end_values():
    rng = np.random.default_rng(1)
    for _ in range(20):
        h = rng.uniform(0.01, 2.0)
        ends = rng.normal(size=(6, 3))
        c = quintic_coeffs(h, *ends)
        for s, (p, v, a) in ((0.0, ends[:3]), (h, ends[3:])):
            got = _poly(c, s)
            np.testing.assert_allclose(got[0], p, atol=1e-9)
            np.testing.assert_allclose(got[1], v, atol=1e-8)
            np.testing.assert_allclose(got[2], a, atol=1e-7)


def _interpolants():
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.05, 0.3, 12))      # uneven spacing
    P = rng.normal(scale=0.05, size=(12, 2))
    V = rng.normal(scale=0.1, size=(12, 2))
    A = rng.normal(scale=0.5, size=(12, 2))
    Vs, As = clamped_spline(t, P)
    return {'pva': Knots(t, P, V, A), 'pv': Knots(t, P, V, estimate_accels(t, P, V)),
            'p': Knots(t, P, Vs, As)}


@pytest.mark.parametrize('case', ['pva', 'pv', 'p'])
def test_interpolant_is_c2_at_the_knots(case):
    k = _interpolants()[case]
    for j in range(len(k.C) - 1):
        h = k.t[j + 1] - k.t[j]
        left, right = _poly(k.C[j], h), _poly(k.C[j + 1], 0.0)
        for order in range(3):
            np.testing.assert_allclose(left[order], right[order], atol=1e-7 * 10 ** order,
                                       err_msg=f'{case}: derivative {order} at knot {j + 1}')


@pytest.mark.parametrize('case', ['pva', 'pv', 'p'])
def test_derivatives_are_the_polynomials_not_differences(case):
    k = _interpolants()[case]
    d = 1e-5
    for t in np.linspace(k.t[0] + 0.01, k.t[-1] - 0.01, 57):
        p, v, a = (np.array(x) for x in k.evaluate(t))
        vm, vp = (np.array(k.evaluate(t + s)[1]) for s in (-d, d))
        pm, pp = (np.array(k.position(t + s)) for s in (-d, d))
        np.testing.assert_allclose(p, k.position(t), atol=1e-15)
        np.testing.assert_allclose(v, (pp - pm) / (2 * d), atol=1e-5)
        np.testing.assert_allclose(a, (vp - vm) / (2 * d), atol=1e-3)


def test_positions_only_is_the_clamped_cubic_spline():
    t = np.array([0.0, 0.4, 1.0, 1.3, 2.0])
    P = np.array([[0.0], [0.1], [0.05], [0.2], [0.3]])
    V, A = clamped_spline(t, P)
    assert V[0] == V[-1] == 0.0          # at rest at both ends
    k = Knots(t, P, V, A)
    for c in k.C:                        # each segment is a cubic
        np.testing.assert_allclose(c[4:], 0.0, atol=1e-9)


def test_velocity_only_accelerations_are_exact_for_quintics_and_close_on_the_circle():
    t = np.array([0.0, 0.3, 0.5, 1.1, 1.4])
    coeff = [0.1, -0.4, 0.7, 0.2, -0.3, 0.05]
    poly = np.polynomial.Polynomial(coeff)
    P, V, A = poly(t)[:, None], poly.deriv()(t)[:, None], poly.deriv(2)(t)[:, None]
    np.testing.assert_allclose(estimate_accels(t, P, V), A, atol=1e-9)
    ts = np.arange(0.0, 3.0, 0.05)                 # 20 Hz
    P, V, A = circle(ts)
    assert np.max(np.abs(estimate_accels(ts, P, V) - A)) < 1e-4 * R * W * W


def test_velocities_alone_follow_the_circle_sampled_at_20_hz():
    ts = np.arange(0.0, 6.0, 0.05)
    P, V, A = circle(ts)
    for kw in (dict(velocities=V), dict(velocities=V, accelerations=A)):
        ref = started(tuple(P[0]))
        ref.replace(0.0, ts, P, **kw)
        # from rest at the first point: the blend to the moving circle is over in T_b
        for s in np.linspace(2.0, 5.5, 301):
            exact = circle([s])[0][0]
            assert math.dist(ref.knots.position(s), exact) < 1e-6


def test_before_any_trajectory_the_reference_holds_the_arm():
    ref = TrajectoryReference(2, 0.2, 1.0)
    ref.restart((0.3, 0.1), (0.0, 0.0), 5.0)
    for tau in (0.0, 0.5, 10.0):
        p, v, a = ref.evaluate(tau)
        assert p == (0.3, 0.1) and v == (0.0, 0.0) and a == (0.0, 0.0)
    ref.restart((0.3, 0.1), (0.1, 0.0), 5.0)       # moving: a stop within the limits
    vp, ap = ref.knots.peaks()
    assert ap <= 1.0 * (1 + 1e-6) and vp <= 0.1 + 1e-12
    p, v, a = ref.evaluate(10.0)
    assert v == (0.0, 0.0) and a == (0.0, 0.0) and p[0] > 0.3


def test_after_the_last_point_it_holds_it_and_a_moving_end_comes_to_rest():
    ref = started()
    ref.replace(0.0, [0.5, 1.0, 2.0], [(0.0, 0.0), (0.01, 0.0), (0.05, 0.02)],
                velocities=[(0, 0)] * 3, accelerations=[(0, 0)] * 3)
    assert ref.end == 2.0
    for t in (2.0, 2.5, 100.0):
        p, v, a = ref.evaluate(t)
        np.testing.assert_allclose(p, (0.05, 0.02), atol=1e-15)
        assert v == (0.0, 0.0) and a == (0.0, 0.0)
    # positions only: at rest at the end, its acceleration brought to 0 by a short return
    ref = started()
    ref.replace(0.0, [0.5, 1.0, 2.0], [(0.0, 0.0), (0.01, 0.0), (0.05, 0.02)])
    hold = ref.evaluate(ref.end)
    assert hold[1:] == ((0.0, 0.0), (0.0, 0.0)) and ref.evaluate(100.0) == hold
    np.testing.assert_allclose(hold[0], (0.05, 0.02), atol=1e-15)
    ref = started()
    ref.replace(0.0, [0.0, 1.0], [(0.0, 0.0), (0.05, 0.0)], velocities=[(0, 0), (0.1, 0)])
    assert ref.end > 1.0
    p, v, a = ref.evaluate(ref.end + 1.0)
    assert p[0] > 0.05 and v == (0.0, 0.0) and a == (0.0, 0.0)
    _, ap = ref.knots.peaks(after=1.0)
    assert ap <= 2.0 * (1 + 1e-6)


def _one_sided(ref, t, d=1e-7):
    return [tuple(np.array(x) for x in ref.knots.evaluate(s)) for s in (t - d, t + d)]


@pytest.mark.parametrize('first_at', [0.0, 1.8])     # a blend; a lead-in to a later point
def test_a_replacement_keeps_x_d_c2_and_the_past(first_at):
    ts = np.arange(0.0, 3.0, 0.05)
    P, V, A = circle(ts)
    ref = started(tuple(P[0]))
    ref.replace(0.0, ts, P, velocities=V, accelerations=A)
    ref.evaluate(1.5)                                      # the law has looked up to 1.5 s
    before = np.array([ref.knots.evaluate(s) for s in np.linspace(0.0, 1.5, 31)])
    # a new trajectory from first_at: the circle 5 mm higher, then at rest
    times = np.arange(first_at, 4.0, 0.05)
    P2, V2, _ = circle(times)
    t_r = ref.replace(1.0, times, P2 + (0.0, 0.005), velocities=V2)
    assert t_r == pytest.approx(1.5)
    after = np.array([ref.knots.evaluate(s) for s in np.linspace(0.0, 1.5, 31)])
    np.testing.assert_allclose(after, before, atol=1e-12)      # the past is kept
    k = ref.knots
    assert t_r in k.t
    for j in range(len(k.C) - 1):         # C2 at every knot, t_r among them: exact sides
        h = k.t[j + 1] - k.t[j]
        left, right = _poly(k.C[j], h), _poly(k.C[j + 1], 0.0)
        for order in range(3):
            np.testing.assert_allclose(left[order], right[order], atol=1e-9 * 100 ** order)
    (p0, v0, _), (p1, v1, _) = _one_sided(ref, t_r)      # and seen from outside: C1
    np.testing.assert_allclose(p0, p1, atol=1e-6)
    np.testing.assert_allclose(v0, v1, atol=1e-5)
    # the new trajectory once the join is over
    s = 3.5
    assert math.dist(ref.knots.position(s), circle([s])[0][0] + (0.0, 0.005)) < 1e-6


def test_restart_joins_the_rest_of_the_trajectory_from_the_arm():
    ref = started()
    ref.replace(0.0, [0.0, 2.0], [(0.0, 0.0), (0.05, 0.0)])
    end = ref.knots.evaluate(20.0)
    ref.restart((0.01, 0.004), (0.0, 0.0), 1.0)       # the arm re-primes off the reference
    assert ref.evaluate(0.0)[0] == pytest.approx((0.01, 0.004))
    assert ref.evaluate(19.0) == end
    vp, ap = ref.knots.peaks(after=1.0)
    assert vp <= 1.0 and ap <= 2.0


def _rejected(ref, *args, **kw):
    with pytest.raises(TrajectoryRejected) as info:
        ref.replace(*args, **kw)
    return info.value


def test_every_bad_trajectory_is_rejected_with_its_kind_and_the_reference_kept():
    ref = started()
    good = ([0.0, 1.0], [(0.0, 0.0), (0.02, 0.0)])
    ref.replace(0.0, *good)
    knots = ref.knots
    cases = {
        Kind.EMPTY: ((0.0, [], []), {}),
        Kind.WRONG_JOINT_COUNT: ((0.0, [0.0, 1.0], [(0.0, 0.0, 0.0), (0.0, 0.0, 0.1)]), {}),
        Kind.NON_FINITE: ((0.0, [0.0, 1.0], [(0.0, 0.0), (math.nan, 0.0)]), {}),
        Kind.TIMES_NOT_INCREASING: ((0.0, [0.0, 1.0, 1.0], [(0, 0), (0.01, 0), (0.02, 0)]),
                                    {}),
        Kind.OVER_LIMITS: ((0.0, [0.0, 0.1], [(0.0, 0.0), (0.05, 0.0)]), {}),
        Kind.JUMP: ((0.0, [0.0, 1.0], [(1.5, 0.0), (1.5, 0.01)]), {}),
    }
    for kind, (args, kw) in cases.items():
        err = _rejected(ref, *args, **kw)
        assert err.kind is kind, (kind, err)
        assert str(err)
        assert ref.knots is knots
    # a non-finite velocity, times going back, too fast a velocity, a lead-in too sharp
    assert _rejected(ref, 0.0, *good, velocities=[(0, 0), (math.inf, 0)]).kind \
        is Kind.NON_FINITE
    assert _rejected(ref, 0.0, [1.0, 0.5], good[1]).kind is Kind.TIMES_NOT_INCREASING
    assert _rejected(ref, 0.0, *good, velocities=[(0, 0), (3.0, 0)]).kind is Kind.OVER_LIMITS
    err = _rejected(ref, 0.0, [0.05, 1.0], [(0.3, 0.0), (0.3, 0.0)])
    assert err.kind is Kind.OVER_LIMITS and 'lead-in' in str(err)
    assert ref.knots is knots


# --------------------------------------------------------------------- in the closed loop
def test_the_law_follows_the_20_hz_circle_like_the_path_within_the_joint_limits():
    from adaptive_tracker.sim.references import trajectory_rows
    path, *rows = trajectory_rows(periods=3)
    for r in rows:
        assert r['x_d_err'] < 1e-9, r             # the interpolant is the circle to 1e-9 m
        assert r['after_T'] < 2.0 * path['after_T'] + 2e-5, (r, path)
        assert r['true_after_T'] < 1e-4 and r['after_replace'] < 1e-4 and r['hold'] < 1e-5
        assert r['peak_speed'] <= r['vmax'] and r['peak_change'] <= r['dmax'], r


def test_start_lead_in_blend_and_hold_keep_every_command_within_the_joint_limits():
    from adaptive_tracker.core.params import PAPER_A_TRUE, PAPER_Q_INI
    from adaptive_tracker.sim.references import paper_law, run_loop
    ref = TrajectoryReference(2, 0.2, 1.0, 0.1)
    law = paper_law(ref, 500.0)
    x0 = np.array(law.model.fk(PAPER_Q_INI, PAPER_A_TRUE))
    goal = x0 + (0.0, 0.05)

    def lead_in(law, q):       # 5 cm away, to be reached 1 s from now: the lead-in
        ref.replace(0.5, [1.5, 2.0], [goal, goal + (0.01, 0.0)])

    def blend(law, q):        # from now, a point 2 cm off that started in the past: a blend
        ref.replace(2.5, [2.0, 3.0], [goal + (0.02, 0.0), goal + (0.02, 0.02)],
                    velocities=[(0.0, 0.02), (0.0, 0.0)])
    events = {250: lead_in, 1250: blend}
    run = run_loop(law, PAPER_Q_INI, 6.0, events=events)
    c = law.config
    assert run.peak_speed() <= c.max_joint_velocity
    assert run.peak_change() <= c.max_joint_acceleration * law.h
    assert max(run.e[:250]) < 1e-9                 # before any trajectory: the arm held
    x_end = law.model.fk(run.q[-1], PAPER_A_TRUE)
    assert math.dist(x_end, goal + (0.02, 0.02)) < 1e-4     # holding the last point
    # x_d (the law's reference) is C1 through it all: no step in its differences
    xd = np.array(run.x_d)
    dv = np.abs(np.diff(xd, 2, axis=0)) / law.h ** 2
    assert np.max(dv) < 1.0 * 1.5          # |x_d''| within reference_max_accel (+ margin)


def test_a_re_prime_from_rest_away_from_q_ini_ramps_the_null_space_term_in():
    """k_null (Eq. 26c's K for a streamed reference) starts from 0 at each re-prime.

    The arm stops 2.2 s into the 20 Hz circle (a stall past the driver's timeout), its
    joints 0.05-0.74 rad from q_ini; at full K the restart from rest stepped the command by
    3.2 times the acceleration limit (the live reference test failed on it in CI).
    """
    from adaptive_tracker.core.params import PAPER_Q_INI
    from adaptive_tracker.core.paths import make_path
    from adaptive_tracker.sim.references import paper_law, run_loop, sampled_path
    path = make_path('circle')
    ref = TrajectoryReference(2, 0.5, 2.0, 0.1)
    law = paper_law(ref, 500.0)
    ref.replace(0.0, *sampled_path(path, law.config.smooth_start_duration, 20.0,
                                   2 * path.period, 'pv'))

    def stop(law, q):            # the arm stood still: the node holds the law
        law.hold()
        return [0.0] * law.model.n
    k = 1100
    run = run_loop(law, PAPER_Q_INI, k * law.h + 1.0, events={k: stop})
    assert max(abs(a - b) for a, b in zip(run.q[k], PAPER_Q_INI)) > 0.5   # far from home
    u = np.array(run.u[k:])
    changes = np.r_[np.max(np.abs(u[0])), np.max(np.abs(np.diff(u, axis=0)), axis=1)]
    assert np.max(changes) <= 0.5 * law.config.max_joint_acceleration * law.h, np.max(changes)
    assert law._K == law.config.k_null       # and at full gain after the ramp
