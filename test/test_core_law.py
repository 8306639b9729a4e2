"""The discrete law: its pieces against maths, and the paper's accuracy claims."""

import math

import numpy as np
import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.filters import PositionHighPass
from adaptive_tracker.core.kinematics import panda, PANDA_READY, PlanarArm
from adaptive_tracker.core.law import AdaptiveLaw, ErrorModel, LawConfig, LawError, Status
from adaptive_tracker.core.paths import make_path, TiltedCircle
from adaptive_tracker.sim.continuous import ContinuousLaw, simulate_rk4
from adaptive_tracker.sim.reference import ReferenceLaw
from adaptive_tracker.sim.simulate import metrics, run, run_case

A_TRUE, A_NOM, Q_INI = params.PAPER_A_TRUE, params.PAPER_A_NOMINAL, params.PAPER_Q_INI


def expm(M):
    """Scaling and squaring of a Taylor series: an independent matrix exponential."""
    k = max(0, int(np.ceil(np.log2(max(np.abs(M).sum(), 1e-16)))) + 4)
    A = M / 2 ** k
    E, term = np.eye(len(M)), np.eye(len(M))
    for i in range(1, 30):
        term = term @ A / i
        E = E + term
    for _ in range(k):
        E = E @ E
    return E


@pytest.mark.parametrize('k1, k2, k3', [(50, 10, 50), (3, 1, 0.25), (1, 1, 5), (2, 2, 0)])
@pytest.mark.parametrize('h', [1e-3, 4e-3, 0.05])
def test_error_model_is_the_exact_matrix_exponential(k1, k2, k3, h):
    c0, c1 = k1 * k2 + k3, k1 + k2       # over-, critically (1, 1, 0.25 -> c1^2 = 4 c0 = 16?)
    A = np.array([[0.0, 1.0], [-c0, -c1]])
    aug = np.zeros((4, 4))
    aug[:2, :2], aug[:2, 2:] = A, np.eye(2)
    E = expm(aug * h)
    e21, e22, i21, i22 = ErrorModel(c0, c1).coeffs(h)
    np.testing.assert_allclose([e21, e22, i21, i22], [E[1, 0], E[1, 1], E[1, 2], E[1, 3]],
                               rtol=1e-9, atol=1e-13)


def test_error_model_repeated_root():
    # c1^2 = 4 c0: critically damped
    e = ErrorModel(100.0, 20.0).coeffs(0.01)
    A = np.array([[0.0, 1.0], [-100.0, -20.0]])
    aug = np.zeros((4, 4))
    aug[:2, :2], aug[:2, 2:] = A, np.eye(2)
    E = expm(aug * 0.01)
    np.testing.assert_allclose(e, [E[1, 0], E[1, 1], E[1, 2], E[1, 3]], rtol=1e-6)


def test_filters_keep_W_a_equal_y_without_differentiating_x():
    rng = np.random.default_rng(1)
    arm, a = PlanarArm(4), np.array(A_TRUE)
    offset = np.array([0.05, -0.02])        # a base offset cancels too
    q = np.array(Q_INI)
    phi0 = np.array(arm.param_matrix(q)).ravel()
    fZ = PositionHighPass(40.0, list(phi0))
    fz = PositionHighPass(40.0, list(arm.fk(q, a) + offset))
    for _ in range(500):
        h = 1e-3 * rng.uniform(0.5, 3.0)
        q = q + h * rng.normal(size=4)
        W = np.array(fZ.update(list(np.array(arm.param_matrix(q)).ravel()), h)).reshape(2, 4)
        y = np.array(fz.update(list(np.array(arm.fk(q, a)) + offset), h))
        np.testing.assert_allclose(W @ a, y, atol=1e-12)
    assert np.abs(y).max() > 1e-3           # not trivially zero


def test_v_is_non_increasing_along_a_finely_stepped_continuous_run():
    law = ContinuousLaw(make_path('circle'), A_TRUE, A_NOM, Q_INI,
                        LawConfig.paper(repeatability=False))
    _, e, V, _, _ = simulate_rk4(law, 0.6, 2e-4)
    dV = np.diff(V)
    print(f'V: {V[0]:.4g} -> {V[-1]:.4g}; largest increase {dV.max():.3g}')
    assert len(V) == 3001
    assert V[-1] < 0.5 * V[0]
    assert dV.max() <= 1e-9 * V[0]


@pytest.mark.parametrize('path', ['circle', 'cardioid'])
def test_v_of_the_discrete_law_never_increases_at_1_khz(path):
    """The law's own V (lyapunov with a_true) along its closed loop, repeatability off.

    The analysis assumes J_hat J_hat^+ = I and no null-space motion; at 1 kHz the discrete
    law keeps V non-increasing like the continuous one.
    """
    tr = run(path, repeat=False, periods=1)
    V = np.array(tr.V)
    print(f'{path}: V {V[0]:.4g} -> {V[-1]:.4g}, largest step change {np.diff(V).max():.3g}')
    assert len(V) > 3000
    assert V[-1] < 1e-2 * V[0]
    assert np.diff(V).max() <= 1e-9 * V[0]


def test_paper_appendix_jdot_without_a_hat_dot_lets_v_grow():
    # The q-only dJ_hat/dt of the paper's Appendix breaks the cancellation in V_dot.
    law = ContinuousLaw(make_path('circle'), A_TRUE, A_NOM, Q_INI,
                        LawConfig.paper(repeatability=False), jdot='q')
    _, _, V, _, _ = simulate_rk4(law, 0.6, 2e-4)
    assert np.diff(V).max() > 1e-6


def test_total_jdot_matches_finite_difference_of_j_hat_qdot_j():
    law = ContinuousLaw(make_path('circle'), A_TRUE, A_NOM, Q_INI, LawConfig.paper())
    # d/dt (J_hat q_dot_j) = (Jdot_q + dJ_hat/da a_hat_dot) q_dot_j + J_hat q_ddot_j
    X = law.initial()
    dt = 1e-4
    for _ in range(500):
        k1, _ = law.rhs(0.0, X)
        X = X + dt * k1
    arm = law.model
    qv, qj, ah = (v.copy() for v in law.unpack(X)[:3])
    dX, (_, _, _, u) = law.rhs(0.05, X)
    ad = law.unpack(dX)[2]
    eps = 1e-7
    Jp = np.array(arm.jacobian(qv + eps * u, ah + eps * ad))
    Jm = np.array(arm.jacobian(qv - eps * u, ah - eps * ad))
    fd = (Jp - Jm) / (2 * eps) @ qj
    formula = np.array(arm.jacobian_dot(qv, u, ah)) @ qj + np.array(arm.regressor(qv, qj)) @ ad
    np.testing.assert_allclose(formula, fd, rtol=1e-6, atol=1e-9)
    assert np.abs(np.array(arm.regressor(qv, qj)) @ ad).max() > 1e-4   # the a_hat part matters


CASES = {}


def case(path, adapt, repeat, rate):
    key = (path, adapt, repeat, rate)
    if key not in CASES:
        CASES[key] = run_case(path, adapt=adapt, repeat=repeat, rate_hz=rate)
    return CASES[key]


@pytest.mark.parametrize('rate', [1000.0, 250.0])
@pytest.mark.parametrize('path', ['circle', 'cardioid'])
def test_without_adaptation_the_error_stays_at_millimetres(path, rate):
    m = case(path, False, False, rate)
    assert m['max_e_after'] > 2e-3
    assert m['max_e'] < 0.05


@pytest.mark.parametrize('rate', [1000.0, 250.0])
@pytest.mark.parametrize('path, bound', [('circle', 1e-3), ('cardioid', 0.5e-3)])
@pytest.mark.parametrize('repeat', [False, True])
def test_with_adaptation_error_after_first_period_beats_the_paper(path, bound, rate, repeat):
    m = case(path, True, repeat, rate)
    assert m['max_e_after'] < bound
    assert m['a_err'] < 0.01                 # a_hat moved to the true lengths


@pytest.mark.parametrize('rate', [1000.0, 250.0])
@pytest.mark.parametrize('path', ['circle', 'cardioid'])
def test_repeatability_returns_joints_home_each_period(path, rate):
    on, off = case(path, True, True, rate), case(path, True, False, rate)
    assert len(on['q_err_NT']) == 3
    for n_on, n_off in zip(on['q_err_NT'], off['q_err_NT']):
        assert n_on < 2e-3
        assert n_on * 20 < n_off


@pytest.mark.parametrize('path', ['circle', 'cardioid'])
def test_repeatability_leaves_the_tracking_error_unchanged(path):
    a, b = run(path, repeat=False), run(path, repeat=True)
    n = min(len(a.e), len(b.e))
    diff = np.abs(np.array(a.e[:n]) - np.array(b.e[:n])).max()
    print(f'{path}: max |e_on - e_off| {diff * 1e3:.4f} mm')
    assert diff < 0.1e-3


def test_stable_at_100_hz():
    m = run_case('circle', rate_hz=100.0)
    assert m['max_e_after'] < 0.2e-3


def test_smooth_start_lowers_the_whole_run_peak():
    paper, smooth = run_case('circle', smooth_start=False), run_case('circle', smooth_start=True)
    assert smooth['max_e'] < 0.5 * paper['max_e']


def make_law(**cfg):
    return AdaptiveLaw(PlanarArm(4), make_path('circle'), A_NOM, Q_INI, LawConfig(**cfg), 500.0)


def test_unstable_configuration_is_refused_naming_the_stable_range():
    law = make_law()
    with pytest.raises(LawError, match=r'stable for rate_hz >= '):
        law.set_config(LawConfig(k_max=1000.0))
    assert law.config.k_max == 10.0                 # unchanged
    with pytest.raises(LawError, match=r'unstable at rate_hz=10'):
        AdaptiveLaw(PlanarArm(4), make_path('circle'), A_NOM, Q_INI,
                    LawConfig(k1=2000.0, k2=2000.0), 10.0)


@pytest.mark.parametrize('kw, match', [
    (dict(k1=-1.0), 'k1 must be >= '), (dict(lam=math.nan), 'lam must be finite'),
    (dict(adaptation=1), 'adaptation must be a bool'),
])
def test_bad_config_raises(kw, match):
    with pytest.raises(LawError, match=match):
        LawConfig(**kw)


def test_integer_gain_is_accepted_as_double():
    assert LawConfig(k1=2).k1 == 2.0 and isinstance(LawConfig(k1=2).k1, float)


@pytest.mark.parametrize('args, match', [
    ((0.0, [0.0] * 3, [0.0] * 4, (0.6, 0.3)), 'q must have 4 entries'),
    ((0.0, Q_INI, [0.0, math.nan, 0, 0], (0.6, 0.3)), 'qdot must be finite'),
    ((0.0, Q_INI, [0.0] * 4, (0.6, math.inf)), 'x must be finite'),
    ((math.nan, Q_INI, [0.0] * 4, (0.6, 0.3)), 't must be finite'),
])
def test_bad_step_inputs_raise(args, match):
    with pytest.raises(LawError, match=match):
        make_law().step(*args)


def test_bad_constructor_arguments_raise():
    with pytest.raises(LawError, match='a_nominal must have 4 entries'):
        AdaptiveLaw(PlanarArm(4), make_path('circle'), [0.3] * 3, Q_INI, LawConfig(), 500.0)
    with pytest.raises(LawError, match='a_nominal must be > 0'):
        AdaptiveLaw(PlanarArm(4), make_path('circle'), [0.3, 0, 0.1, 0.1], Q_INI,
                    LawConfig(), 500.0)
    with pytest.raises(LawError, match='rate_hz must be'):
        AdaptiveLaw(PlanarArm(4), make_path('circle'), A_NOM, Q_INI, LawConfig(), 0.0)


def test_first_command_starts_from_rest_and_hold_reprimes():
    law = make_law()
    res = law.step(0.0, Q_INI, [0.0] * 4, (0.6, 0.3))
    assert max(abs(u) for u in res.qdot_cmd) < 1e-3      # smooth start: no jump
    assert res.status is Status.TRACKING
    law.hold()
    assert law.status is Status.WAITING


def test_saturation_scales_the_whole_vector():
    law = make_law(max_joint_velocity=0.05, smooth_start=False)
    q, u, t = list(Q_INI), [0.0] * 4, 0.0
    for _ in range(50):
        res = law.step(t, q, u, PlanarArm(4).fk(q, A_TRUE))
        u = list(res.qdot_cmd)
        q = [qi + ui * 0.002 for qi, ui in zip(q, u)]
        t += 0.002
    assert res.saturated
    assert max(abs(v) for v in res.qdot_cmd) == pytest.approx(0.05)


def test_measurement_delay_is_compensated_by_the_stamps():
    from adaptive_tracker.sim.simulate import Faults
    f = Faults(delay=5e-3)
    blind = run_case('circle', smooth_start=True, faults=f, compensate=False)
    aware = run_case('circle', smooth_start=True, faults=f)
    assert blind['max_e_after'] > 1e-3                 # a 5 ms-old x against x_d(now)
    assert aware['max_e_after'] < 0.1e-3


@pytest.mark.parametrize('path', ['circle', 'cardioid'])
def test_noise_delay_and_dropout_together_stay_bounded(path):
    from adaptive_tracker.sim.simulate import Faults
    m = run_case(path, smooth_start=True, config=LawConfig(),
                 faults=Faults(noise_joint_std=1e-4, noise_ee_std=1e-4, delay=5e-3, dropout=0.1))
    assert m['max_e'] < 2e-3 and m['max_e_after'] < 0.5e-3
    assert m['a_err'] < 0.01


@pytest.mark.parametrize('arm', [PlanarArm(2), PlanarArm(4), PlanarArm(7), PlanarArm(20),
                                 panda()], ids=['planar2', 'planar4', 'planar7', 'planar20',
                                                'panda7'])
def test_law_equals_the_numpy_oracle_with_every_branch_active(arm):
    """The compiled law and ReferenceLaw: same command to 1e-12, with saturation and projection.

    Noisy x, a late tick, measurements 4 ms old on two ticks in three (the stamps), a_hat
    pressed against its box; the run must show the saturated and the projected branches.
    """
    rng = np.random.default_rng(arm.n + arm.m)
    n, m = arm.n, arm.m
    a_true = rng.uniform(0.05, 0.3, arm.l)
    a_nom = a_true * rng.uniform(0.8, 1.2, arm.l)
    q0 = rng.uniform(-1, 1, n) if m == 2 else np.array(PANDA_READY) + rng.normal(0, 0.1, n)
    x0 = np.array(arm.fk(q0, a_true))
    path = (make_path('circle', center=tuple(x0 - [0.05, 0.0]), size=0.05, omega=2.0)
            if m == 2 else TiltedCircle.through(x0, radius=0.05, omega=2.0, tilt=0.7))
    # the oracle is the law of sections 1-10: on the raw samples (the tip filter has its own tests)
    cfg = LawConfig(max_joint_velocity=0.3 / n, a_bound_ratio=0.1, smooth_start=False,
                    sensor_fusion=False)
    law = AdaptiveLaw(arm, path, a_nom, q0, cfg, 500.0)
    oracle = ReferenceLaw(arm, path, a_nom, q0, cfg, 500.0)
    q, u, t = q0.copy(), np.zeros(n), 0.0
    saturated = projected = 0
    for k in range(400):
        dt = 0.002 * (3.0 if k == 200 else rng.uniform(0.8, 1.2))    # a late tick at k = 200
        x = np.array(arm.fk(q, a_true)) + rng.normal(0, 1e-4, m)
        age = 0.004 if k % 3 else 0.0
        res = law.step(t, list(q), list(u), list(x), t - age, t - age)
        ref = oracle.step(t, q, u, x, t - age, t - age)
        for name in ('qdot_cmd', 'a_hat', 'e', 'dx_hat'):
            np.testing.assert_allclose(getattr(res, name), getattr(ref, name), rtol=1e-12,
                                       atol=1e-12, err_msg=name)
        assert res.V == pytest.approx(ref.V, rel=1e-11, abs=1e-15)   # as test_reference
        saturated += res.saturated
        projected += any(abs(a - lo) < 1e-15 or abs(a - hi) < 1e-15 for a, lo, hi in
                         zip(res.a_hat, a_nom * 0.9, a_nom * 1.1))
        u = np.array(res.qdot_cmd)
        q = q + u * dt
        t += dt
    print(f'{n} joints: {saturated} saturated and {projected} projected steps of 400')
    assert saturated > 40 and projected > 40


def spatial_run(adapt, repeat=True, periods=3):
    """The Panda-like arm on a circle in a plane tilted by 0.5 rad, nominal lengths 10-20 % off."""
    arm = panda()
    a_nom = tuple(np.array(arm.lengths) * (1.1, 0.9, 1.15, 0.85, 1.1, 0.9, 1.2))
    path = TiltedCircle.through(arm.fk(PANDA_READY, arm.lengths), radius=0.1, omega=2.0,
                                tilt=0.5)
    tr = run(path=path, model=arm, a_true=arm.lengths, a_nominal=a_nom, q_ini=PANDA_READY,
             adapt=adapt, repeat=repeat, periods=periods)
    return tr, metrics(tr, path.period, PANDA_READY, arm.lengths)


def test_seven_joint_spatial_arm_converges():
    _, off = spatial_run(adapt=False)
    _, on = spatial_run(adapt=True)
    print(f'max |e| after T: {off["max_e_after"] * 1e3:.4f} mm without adaptation, '
          f'{on["max_e_after"] * 1e3:.4f} mm with')
    assert off['max_e_after'] > 2e-3                     # a wrong J_hat: millimetres
    assert on['max_e_after'] < 0.1 * off['max_e_after']
    assert max(on['q_err_NT']) < 5e-3                    # repeatability holds in 3-D too


def test_v_of_the_seven_joint_arm_never_increases():
    tr, _ = spatial_run(adapt=True, repeat=False, periods=1)
    V = np.array(tr.V)
    print(f'V {V[0]:.4g} -> {V[-1]:.4g}, largest step change {np.diff(V).max():.3g}')
    assert len(V) > 3000 and V[-1] < 0.1 * V[0]
    assert np.diff(V).max() <= 1e-9 * V[0]
