"""Safety of the core law: singular poses, timing faults, projection, arbitrary inputs."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig, LawError
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.sim.simulate import run, smooth_start_acceleration

A_TRUE, A_NOM, Q_INI = params.PAPER_A_TRUE, params.PAPER_A_NOMINAL, params.PAPER_Q_INI


def max_jump(tr):
    return max(max(abs(a - b) for a, b in zip(u1, u0)) for u0, u1 in zip(tr.u, tr.u[1:]))


def test_path_through_a_singular_pose_keeps_the_command_bounded_and_smooth():
    # The circle touches the edge of the workspace: the arm starts fully stretched
    # (q = 0, rank-deficient J) and comes back there after one period.
    path = make_path('circle', center=(0.5, 0.0), size=0.4, omega=1.0)
    cfg = LawConfig()
    tr = run(path=path, adapt=False, repeat=False, smooth_start=True, config=cfg, periods=1,
             q_ini=(0.0, 0.0, 0.0, 0.0), a_nominal=A_TRUE)
    peak = max(max(map(abs, u)) for u in tr.u)
    print(f'max |u| {peak:.3f} rad/s, max |du| per tick {max_jump(tr):.4f} rad/s')
    assert peak <= cfg.max_joint_velocity + 1e-12
    assert max_jump(tr) < 0.1
    assert math.hypot(*tr.e[-1]) < 1e-3
    undamped = LawConfig(damping=0.0)
    with pytest.raises(LawError, match='singular'):
        run(path=path, adapt=False, repeat=False, smooth_start=True, config=undamped,
            periods=1, q_ini=(0.0, 0.0, 0.0, 0.0), a_nominal=A_TRUE)


@pytest.mark.parametrize('fault', [dict(stall=(1.5, 0.005)), dict(stall=(1.5, 0.05)),
                                   dict(clock_jump=(1.5, -0.5)), dict(clock_jump=(1.5, 5.0))])
def test_timing_faults_cause_no_command_spike(fault):
    base = run('circle', smooth_start=True, config=LawConfig(), periods=1)
    tr = run('circle', smooth_start=True, config=LawConfig(), periods=1, **fault)
    after = max(math.hypot(*e) for e, t in zip(tr.e, tr.t) if t > 1.5)
    print(f'{fault}: max |du| {max_jump(tr):.4f} (normal {max_jump(base):.4f}) rad/s, '
          f'max |e| after {after * 1e3:.4f} mm')
    assert max_jump(tr) < 5 * max_jump(base) + 0.01
    assert after < 0.5e-3


def test_projection_keeps_a_hat_in_its_bounds_under_an_adversarial_measurement():
    # no approach: the adversarial camera puts the arm a metre off, and the law must pull hard
    arm = PlanarArm(4)
    cfg = LawConfig(a_bound_ratio=0.3, smooth_start=False, approach_distance=10.0)
    law = AdaptiveLaw(arm, make_path('circle'), A_NOM, Q_INI, cfg, 500.0)
    lo = [a * 0.7 for a in A_NOM]
    hi = [a * 1.3 for a in A_NOM]
    q, u, t = list(Q_INI), [0.0] * 4, 0.0
    for _ in range(3000):
        # the camera reports an arm three times as long, swinging by 5 cm
        x = [3.0 * v + 0.05 * math.sin(37.0 * t) for v in arm.fk(q, A_TRUE)]
        res = law.step(t, q, u, x)
        assert all(lo_i - 1e-15 <= a <= hi_i + 1e-15 for a, lo_i, hi_i in zip(res.a_hat, lo, hi))
        assert max(map(abs, res.qdot_cmd)) <= cfg.max_joint_velocity + 1e-12
        u = list(res.qdot_cmd)
        q = [qi + ui * 0.002 for qi, ui in zip(q, u)]
        t += 0.002
    assert any(abs(a - b) < 1e-12 for a, b in zip(res.a_hat, hi + lo))   # it was pushed


numbers = st.one_of(st.floats(-1e3, 1e3), st.sampled_from([math.nan, math.inf, -math.inf]),
                    st.floats(allow_nan=True, allow_infinity=True))
vec = lambda n: st.lists(numbers, min_size=n - 1, max_size=n + 1)  # noqa: E731
good = lambda n: st.lists(st.floats(-1e3, 1e3), min_size=n, max_size=n)  # noqa: E731
# Half the measurements are well formed (any size of value), half are anything at all.
measurement = st.one_of(st.tuples(good(4), good(4), good(2)), st.tuples(vec(4), vec(4), vec(2)))


def test_random_measurements_never_produce_a_bad_command():
    """Arbitrary steps: each is refused with a LawError or gives a finite, limited command."""
    cfg = LawConfig()
    counts = {'accepted': 0, 'refused': 0}

    @settings(max_examples=300, deadline=None)
    @given(st.lists(st.tuples(st.floats(0.0001, 0.05), measurement), min_size=1, max_size=8))
    def check(steps):
        law = AdaptiveLaw(PlanarArm(4), make_path('cardioid'), A_NOM, Q_INI, cfg, 500.0)
        t = 0.0
        for dt, (q, qdot, x) in steps:
            t += dt
            try:
                res = law.step(t, q, qdot, x)
            except LawError:
                counts['refused'] += 1
                continue
            counts['accepted'] += 1
            assert len(res.qdot_cmd) == 4
            assert all(math.isfinite(u) and abs(u) <= cfg.max_joint_velocity + 1e-12
                       for u in res.qdot_cmd)

    check()
    print(counts)
    assert counts['accepted'] > 0.25 * (counts['accepted'] + counts['refused'])
    assert counts['refused'] > 0.25 * (counts['accepted'] + counts['refused'])


def resume_after_coast(coast):
    """Hold at t = 1.5 s; the plant coasts ``coast`` s on the last command, then rests."""
    arm, cfg = PlanarArm(4), LawConfig()
    law = AdaptiveLaw(arm, make_path('circle'), A_NOM, Q_INI, cfg, 500.0)
    q, u, t, h = list(Q_INI), [0.0] * 4, 0.0, 0.002
    errs, held = [], False
    while t < 3.0:
        if 1.5 <= t < 1.6:                      # stale: the node sends zeros and holds
            if not held:
                law.hold()
                held = True
            v = u if t < 1.5 + coast else [0.0] * 4
            q = [qi + vi * h for qi, vi in zip(q, v)]
            t += h
            continue
        res = law.step(t, q, [0.0] * 4 if held and t < 1.6 + h else u, arm.fk(q, A_TRUE))
        errs.append((t, math.hypot(*res.e), max(map(abs, res.qdot_cmd))))
        u = list(res.qdot_cmd)
        q = [qi + ui * h for qi, ui in zip(q, u)]
        t += h
    return max(e for t, e, _ in errs if t > 1.6), law


@pytest.mark.parametrize('coast', [0.0, 0.02, 0.05])
def test_resume_after_a_stop_starts_where_the_arm_is(coast):
    worst, law = resume_after_coast(coast)
    print(f'coast {coast * 1e3:.0f} ms: max |e| after resume {worst * 1e3:.3f} mm')
    assert worst < 1e-3


# ------------------------------------------------------------- stalls the arm stops in
H500 = 0.002
A_MAX = smooth_start_acceleration(config=LawConfig(), rate_hz=500.0)
CIRCLE = make_path('circle')


def stall_run(phase, extra, **kw):
    """500 Hz, one stall at ``phase`` of the second period, the plant stops after 50 ms."""
    t0 = 0.25 + (1.0 + phase) * CIRCLE.period      # path time lags by D/2 after the ramp
    tr = run('circle', smooth_start=True, config=LawConfig(), periods=2, rate_hz=500.0,
             stall=(t0, extra), **{'plant_timeout': 0.05, **kw})
    k = next(i for i, t in enumerate(tr.t) if t > t0)
    return tr, k


def after_stall(tr, k, plant_timeout=0.05, window=1.0):
    """Largest |e| (m) and |du| / (A_MAX dt) from the resume tick k on, and the coast drift.

    The plant applied the previous command until the tick, or nothing if it timed out: a
    command after a stop is judged over one period, as a start from rest.
    """
    ratio, end = 0.0, tr.t[k] + window
    for i in range(k, len(tr.t)):
        if tr.t[i] > end:
            break
        dt = tr.t[i] - tr.t[i - 1]
        stopped = plant_timeout is not None and dt > plant_timeout
        prev = [0.0] * 4 if stopped else tr.u[i - 1]
        du = max(abs(a - b) for a, b in zip(tr.u[i], prev))
        ratio = max(ratio, du / (A_MAX * (H500 if stopped else dt)))
    x = PlanarArm(4).fk(tr.q[k], A_TRUE)               # where the coast left the arm
    drift = abs(math.dist(x, CIRCLE.center) - CIRCLE.size)
    err = max(math.hypot(*e) for e, t in zip(tr.e[k:], tr.t[k:]) if t <= end)
    return err, ratio, drift


@pytest.mark.parametrize('extra', [0.03, 0.06, 0.1, 0.2, 0.4])
def test_a_stall_the_arm_stops_in_gives_no_lurch(extra):
    """Issue 15 offline: the law alone chases the path that ran on, with the monitor not."""
    tr, k = stall_run(0.3, extra, arm_command_timeout=0.05)
    err0, ratio0, _ = after_stall(*stall_run(0.3, extra))
    err, ratio, drift = after_stall(tr, k)
    print(f'stall {extra * 1e3:.0f} ms at 0.3 T, plant stops after 50 ms: law alone max|e| '
          f'{err0 * 1e3:.3f} mm, |du|/(a_max dt) {ratio0:.2f}; with the monitor '
          f'{err * 1e3:.3f} mm, {ratio:.2f} (coast drift {drift * 1e3:.3f} mm)')
    if extra > 0.05:
        assert err0 > 3e-3 and ratio0 > 10.0           # the lurch of the issue
    assert err < 0.5e-3 and ratio < 1.0
    assert max(max(map(abs, u)) for u in tr.u) <= LawConfig().max_joint_velocity


@pytest.mark.parametrize('phase', [k / 12 for k in range(12)])
def test_after_a_stop_the_error_is_the_coast_and_the_restart_a_smooth_start(phase):
    """Anywhere on the path: the error is where the 50 ms coast left the arm, and no more.

    The restart stays within the smooth start's acceleration also where the repeatability
    weight K is on (the law ramps K with the path speed after a re-prime).
    """
    err, ratio, drift = after_stall(*stall_run(phase, 0.1, arm_command_timeout=0.05))
    print(f'phase {phase:.3f} T: coast drift {drift * 1e3:.3f} mm, max|e| after '
          f'{err * 1e3:.3f} mm, |du|/(a_max dt) {ratio:.2f}')
    assert err < drift + 0.1e-3
    assert ratio < 1.0


@pytest.mark.parametrize('plant_timeout, extra, re_primes', [
    (0.02, 0.04, True),      # the driver stops sooner than arm_command_timeout says
    (None, 0.1, False),      # it holds the command for ever: the arm kept moving
    (0.2, 0.1, False)])
def test_the_arm_decides_not_the_parameter(plant_timeout, extra, re_primes):
    """A driver that holds longer is stepped through as by the law alone; one that stops
    sooner re-primes. Held for 100 ms, the arm's straight drive in joint space leaves the
    circle by what the figures show: no controller can undo that after the fact."""
    tr, k = stall_run(0.3, extra, plant_timeout=plant_timeout, arm_command_timeout=0.05)
    alone, _ = stall_run(0.3, extra, plant_timeout=plant_timeout)
    err, ratio, drift = after_stall(tr, k, plant_timeout)
    print(f'driver timeout {plant_timeout}, stall {extra * 1e3:.0f} ms: max|e| '
          f'{err * 1e3:.3f} mm, |du|/(a_max dt) {ratio:.2f}, drift {drift * 1e3:.3f} mm')
    assert (tr.u != alone.u) is re_primes
    if re_primes:
        assert err < drift + 0.1e-3 and ratio < 1.0
