"""The fast law (law.AdaptiveLaw) against its plain numpy transcription (reference.ReferenceLaw).

Both are driven with the same measurements; every step must give the same command, a_hat,
e and Delta x_hat to 1e-12, through priming, late ticks, re-priming after a gap, a hold,
saturation, projection and damping, for planar arms of 4, 7 and 20 joints (m = 2) and the
7-joint Panda-like DH arm along a circle in a tilted plane (m = 3).
"""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from adaptive_tracker.core.kinematics import panda, PANDA_READY, PlanarArm
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig, LawError
from adaptive_tracker.core.paths import make_path, TiltedCircle
from adaptive_tracker.sim.batch import paper_arm
from adaptive_tracker.sim.reference import planar_jacobian, ReferenceLaw

TOL = 1e-12
HYPOTHESIS_TOL = 1e-9
SIZES = (4, 7, 20)
ARMS = [('planar', n) for n in SIZES] + [('panda', 7)]
ARM_IDS = [f'{kind}{n}' for kind, n in ARMS]

# Settings that make each special branch of the law active most of the time.
SCENARIOS = {
    'paper': dict(),
    'defaults': dict(smooth_start=True, k_max=10.0),
    # the start transient (no approach) saturates and projects most of the time
    'saturating': dict(max_joint_velocity=0.2, approach_distance=10.0),
    'projecting': dict(a_bound_ratio=0.02, approach_distance=10.0),
    'approaching': dict(smooth_start=True, approach_distance=0.001, approach_speed=0.5),
    'damped': dict(singular_threshold=1.0, damping=0.05),
    'no_filter_term': dict(gamma=0.0),
    'no_adaptation': dict(adaptation=False, repeatability=False),
}


class Stats:
    """What the branches did over a run, so a test can check it exercised them."""

    def __init__(self):
        self.saturated = self.projected = self.damped = self.primes = self.steps = 0
        self.worst = 0.0


def compare(a, b, stats, scale=1.0, tol=TOL):
    """Assert that two StepResults agree; accumulate what happened."""
    for name in ('qdot_cmd', 'a_hat', 'e', 'dx_hat', 'x_d'):
        x, y = np.array(getattr(a, name)), np.array(getattr(b, name))
        np.testing.assert_allclose(x, y, rtol=tol, atol=tol * scale, err_msg=name)
        stats.worst = max(stats.worst, float(np.abs(x - y).max()))
    assert a.saturated == b.saturated
    assert a.status is b.status
    assert math.isclose(a.K, b.K, rel_tol=1e-12, abs_tol=1e-12)
    assert math.isclose(a.path_time, b.path_time, rel_tol=1e-12, abs_tol=1e-12)
    # V and sigma_min come from the quantities compared at tol above: a closed loop that lets
    # them drift apart at tol (HYPOTHESIS_TOL) lets these too (seed 273, a 20-link arm on the
    # cardioid at 1 kHz with delay: V 5e-11 apart relative)
    assert math.isclose(a.V, b.V, rel_tol=max(1e-11, tol), abs_tol=TOL)
    assert math.isclose(a.sigma_min, b.sigma_min, rel_tol=max(1e-10, tol), abs_tol=1e-12)
    stats.steps += 1
    stats.saturated += a.saturated


def make_pair(n, scenario='paper', rng=None, path='circle', rate=1000.0, kind='planar'):
    """Return (fast, reference, a_true): the same law twice and the true lengths.

    ``kind`` 'planar': the paper's path for an n-link arm.  'panda': the Panda-like arm on a
    circle that starts where the arm is at its home pose, in a plane tilted by 0.5 rad
    (``path`` 'circle') or 1.2 rad ('cardioid').
    """
    if kind == 'planar':
        arm, (a_true, a_nom, q_ini) = PlanarArm(n), paper_arm(n)
    else:
        arm = panda()
        a_true = a_nom = arm.lengths
        q_ini = PANDA_READY
    if rng is not None:                      # perturb the nominal lengths and the home pose
        a_nom = tuple(np.array(a_nom) * rng.uniform(0.8, 1.2, arm.l))
        q_ini = tuple(np.array(q_ini) + rng.normal(0.0, 0.1, arm.n))
    if kind == 'planar':
        reference = make_path(path)
    else:
        reference = TiltedCircle.through(arm.fk(q_ini, a_true), radius=0.1, omega=2.0,
                                         tilt=0.5 if path == 'circle' else 1.2)
    # the oracle is the law of sections 1-10, on the raw samples: the tip filter in front of
    # it (core/fusion.py) has its own tests
    cfg = LawConfig.paper(sensor_fusion=False, **SCENARIOS[scenario])
    args = (arm, reference, a_nom, q_ini, cfg, rate)
    return AdaptiveLaw(*args), ReferenceLaw(*args), a_true


def closed_loop(fast, ref, a_true, rng, steps=300, gaps=True, delay=False, tol=TOL):
    """Drive both laws with the plant of the fast one's commands; compare every step.

    The period jitters by +-20 %; with ``gaps``, one tick is 3 periods late (an inexact
    step of the error model), hold() is called once (re-priming with the path time held),
    and the clock jumps 0.3 s forward and 0.05 s back once each (the law re-bases its
    times).  With ``delay``, q and x are 0-3 ticks old, x from a sensor at half the rate
    (often the same sample twice), passed as t_q, t_x.
    """
    arm, h = fast.model, fast.h
    q = np.array(fast.q_ini) + rng.normal(0.0, 0.02, arm.n)
    u, t = np.zeros(arm.n), 0.0
    past = []                                            # (t, q, qdot, x) at every tick
    stats = Stats()
    for k in range(steps):
        x = np.array(arm.fk(list(q), a_true)) + rng.normal(0.0, 1e-4, arm.m)   # sensor noise
        past.append((t, q, u, x))
        if delay:
            tq, qm, um, _ = past[max(0, len(past) - 1 - rng.integers(0, 4))]
            tx, _, _, xm = past[max(0, len(past) - 1 - rng.integers(0, 4)) // 2 * 2]
            a = fast.step(t, list(qm), list(um), list(xm), t_q=tq, t_x=tx)
            b = ref.step(t, qm, um, xm, t_q=tq, t_x=tx)
        else:
            a = fast.step(t, list(q), list(u), list(x))
            b = ref.step(t, q, u, x)
        compare(a, b, stats, scale=max(1.0, float(np.abs(b.qdot_cmd).max())), tol=tol)
        stats.primes += ref.clock.t0 == t          # the reference restarts its ramp here
        lo, hi = ref.a_lo, ref.a_hi
        stats.projected += bool(np.any(np.isclose(a.a_hat, lo, rtol=0, atol=1e-15)
                                       | np.isclose(a.a_hat, hi, rtol=0, atol=1e-15)))
        stats.damped += a.sigma_min < fast.config.singular_threshold
        if gaps and k == steps // 2:
            fast.hold()
            ref.hold()
        dt = h * rng.uniform(0.8, 1.2)
        if gaps and k == steps // 3:
            dt = 3.0 * h
        u = np.array(a.qdot_cmd)
        q = q + u * dt
        t += dt
        if gaps and k == 2 * steps // 3:
            t += 0.3                                     # clock jumps, the arm does not
        if gaps and k == 5 * steps // 6:
            t -= 0.05
    return stats


@pytest.mark.parametrize('scenario', sorted(SCENARIOS))
@pytest.mark.parametrize('kind, n', ARMS, ids=ARM_IDS)
@pytest.mark.parametrize('delay', [False, True], ids=['fresh', 'delayed'])
def test_fast_law_equals_reference_in_closed_loop(kind, n, scenario, delay):
    rng = np.random.default_rng(1000 * n + len(scenario) + delay + len(kind))
    fast, ref, a_true = make_pair(n, scenario, rng, kind=kind)
    stats = closed_loop(fast, ref, a_true, rng, delay=delay)
    assert stats.primes == 2                 # at the start and after hold()
    if scenario == 'saturating':
        assert stats.saturated > stats.steps // 4
    if scenario == 'projecting':
        assert stats.projected > stats.steps // 2
    if scenario == 'damped':
        assert stats.damped == stats.steps


@pytest.mark.parametrize('kind, n', ARMS, ids=ARM_IDS)
def test_fast_law_equals_reference_for_random_states(kind, n):
    """Unrelated random measurements (not from a plant), at a 250 Hz law with late ticks."""
    rng = np.random.default_rng(n + len(kind))
    for trial in range(5):
        fast, ref, _ = make_pair(n, ('paper', 'damped', 'saturating')[trial % 3], rng,
                                 path=('circle', 'cardioid')[trial % 2], rate=250.0,
                                 kind=kind)
        stats, t = Stats(), rng.uniform(0.0, 10.0)
        centre = np.array(fast.path.position(0.0))
        for _ in range(20):
            q = rng.uniform(-math.pi, math.pi, n)
            qdot = rng.normal(0.0, 1.0, n)
            x = rng.uniform(-0.5, 0.5, len(centre)) + centre
            a, b = fast.step(t, list(q), list(qdot), list(x)), ref.step(t, q, qdot, x)
            compare(a, b, stats, scale=max(1.0, float(np.abs(b.qdot_cmd).max())))
            t += rng.choice([1.0, 0.5, 2.5]) / 250.0
        assert stats.steps == 20


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), arm=st.sampled_from(ARMS),
       scenario=st.sampled_from(sorted(SCENARIOS)), path=st.sampled_from(['circle', 'cardioid']),
       rate=st.sampled_from([100.0, 500.0, 1000.0]), delay=st.booleans())
def test_fast_law_equals_reference_hypothesis(seed, arm, scenario, path, rate, delay):
    rng = np.random.default_rng(seed)
    fast, ref, a_true = make_pair(arm[1], scenario, rng, path=path, rate=rate, kind=arm[0])
    # Random draws reach ill-conditioned poses (damped pseudo-inverse, 3x-late ticks) where
    # rounding differences between the compiled and the numpy arithmetic grow to 1e-10 over
    # 60 closed-loop steps (seeds 704, 3338, 54856 gave 6e-12 to 7e-11); a wrong term is
    # orders of magnitude larger.
    stats = closed_loop(fast, ref, a_true, rng, steps=60, delay=delay, tol=HYPOTHESIS_TOL)
    assert stats.steps == 60 and stats.primes == 2


def test_reference_configuration_change_reprojects_a_hat_like_the_fast_law():
    rng = np.random.default_rng(7)
    fast, ref, a_true = make_pair(4, 'paper', rng)
    closed_loop(fast, ref, a_true, rng, steps=50, gaps=False)
    cfg = LawConfig.paper(a_bound_ratio=0.01, sensor_fusion=False)
    fast.set_config(cfg)
    ref.set_config(cfg)
    np.testing.assert_allclose(fast.a_hat, ref.a_hat, rtol=0, atol=TOL)


def test_reference_refuses_what_the_fast_law_refuses():
    fast, ref, _ = make_pair(4, rate=100.0)
    for law in (fast, ref):
        with pytest.raises(LawError):
            law.step(0.0, [0.0] * 3, [0.0] * 4, [0.6, 0.3])
        with pytest.raises(LawError):
            law.step(math.nan, [0.0] * 4, [0.0] * 4, [0.6, 0.3])
        with pytest.raises(LawError, match='stable for rate_hz'):
            law.set_config(LawConfig(k_max=900.0, sensor_fusion=False))   # k_max h > 2


def test_planar_jacobian_matches_the_model():
    rng = np.random.default_rng(3)
    for n in SIZES:
        q, a = rng.uniform(-3, 3, n), rng.uniform(0.1, 1.0, n)
        np.testing.assert_allclose(planar_jacobian(q, a), PlanarArm(n).jacobian(list(q), list(a)),
                                   rtol=0, atol=1e-14)
