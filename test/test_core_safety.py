"""Safety of the core law: singular poses, timing faults, projection, arbitrary inputs."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig, LawError
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.sim.simulate import run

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
    arm, cfg = PlanarArm(4), LawConfig(a_bound_ratio=0.3, smooth_start=False)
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
