"""The vectorised batch simulator against the scalar closed loop, run by run."""

from dataclasses import replace

import numpy as np
import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.law import LawConfig, LawError
from adaptive_tracker.core.plant import servo_time_constant
from adaptive_tracker.sim.batch import draw_lengths, monte_carlo, paper_arm, run_batch, summary
from adaptive_tracker.sim.simulate import run

FIELDS = ('e', 'q', 'u', 'a_hat', 'dx_hat', 'V')
# the batch is the law of sections 1-10 on exact samples: the scalar law without the tip
# filter (which changes an ideal sensor's run by about 1e-8 m, test_fusion.py)
RAW = LawConfig.paper(sensor_fusion=False)


def assert_same_as_scalar(res, a_true, path='circle', **kw):
    kw['config'] = replace(kw.get('config') or RAW, sensor_fusion=False)
    for i, a in enumerate(a_true):
        tr = run(path, a_true=tuple(a), **kw)
        assert len(tr.t) == len(res.t)
        np.testing.assert_allclose(res.t, tr.t, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.s, tr.s, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(res.trace['K'], tr.K)
        for name in FIELDS:
            np.testing.assert_allclose(res.trace[name][:, i], np.array(getattr(tr, name)),
                                       rtol=1e-9, atol=1e-9, err_msg=f'run {i}: {name}')


@pytest.mark.parametrize('path, kw', [
    ('circle', dict()),
    ('cardioid', dict(smooth_start=True)),
    ('circle', dict(repeat=False)),
    ('circle', dict(adapt=False)),
    ('circle', dict(rate_hz=250.0, config=LawConfig.paper(gamma=0.0))),
    ('circle', dict(rate_hz=500.0, servo_hz=20.0,
                    config=LawConfig.paper(actuator_time_constant=servo_time_constant(20.0)))),
    ('cardioid', dict(rate_hz=500.0, servo_hz=50.0,
                      config=LawConfig.paper(estimate_actuator_lag=False))),
])
def test_batch_equals_scalar_runs(path, kw):
    a_true = draw_lengths(3, 0.1, seed=len(kw))
    res = run_batch(a_true, path, periods=0.4, record=True, **kw)
    assert_same_as_scalar(res, a_true, path, periods=0.4, **kw)


def test_batch_equals_scalar_with_saturation_and_projection():
    cfg = LawConfig.paper(max_joint_velocity=0.5, a_bound_ratio=0.05, singular_threshold=0.5,
                          damping=0.05)
    a_true = draw_lengths(2, 0.1, seed=5)
    res = run_batch(a_true, periods=0.2, record=True, config=cfg)
    assert (res.n_saturated > 0).all()
    lo = np.array(params.PAPER_A_NOMINAL) * 0.95
    hi = np.array(params.PAPER_A_NOMINAL) * 1.05
    assert np.isclose(res.trace['a_hat'], lo).any() or np.isclose(res.trace['a_hat'], hi).any()
    assert_same_as_scalar(res, a_true, periods=0.2, config=cfg)


def test_batch_of_a_seven_link_arm_equals_scalar():
    a_true, a_nom, q_ini = paper_arm(7)
    runs = np.array(a_true) * draw_lengths(2, 0.05, seed=1, center=[1.0] * 7)
    res = run_batch(runs, periods=0.2, record=True, a_nominal=a_nom, q_ini=q_ini)
    assert_same_as_scalar(res, runs, periods=0.2, a_nominal=a_nom, q_ini=q_ini,
                          model=PlanarArm(7))


def test_paper_arm_starts_at_the_papers_pose():
    for n in (4, 7, 20):
        a_true, a_nom, q_ini = paper_arm(n)
        assert len(a_true) == len(a_nom) == len(q_ini) == n
        np.testing.assert_allclose(PlanarArm(n).fk(q_ini, a_true), (0.6, 0.3), atol=1e-12)
        np.testing.assert_allclose(sum(a_nom), sum(params.PAPER_A_NOMINAL), atol=1e-12)


def test_monte_carlo_reports_per_run_errors():
    res = monte_carlo(40, spread=0.1, seed=3, periods=1)
    assert res.max_e.shape == res.max_e_after.shape == (40,)
    assert res.finite.all()
    assert (res.max_e_after <= res.max_e).all()
    # with +-10 % lengths the start error is centimetres; half a period later, millimetres
    assert np.median(res.max_e) > 5e-3
    assert np.median(res.max_e_after) < 3e-3
    assert res.trace is None
    assert 'max |e|' in summary(res)
    # one of the draws, run alone: the same per-run metric
    tr = run('circle', a_true=tuple(draw_lengths(40, 0.1, 3)[17]), periods=1, config=RAW)
    after = [np.hypot(*e) for e, s in zip(tr.e, tr.s) if s >= res.settle - 1e-9]
    assert res.max_e_after[17] == pytest.approx(max(after), rel=1e-9)


def test_batch_refuses_mismatched_shapes_and_unstable_gains():
    with pytest.raises(LawError, match='must have 4 entries'):
        run_batch(np.ones((2, 4)), a_nominal=(0.3, 0.3, 0.3))
    with pytest.raises(LawError, match='unstable'):
        run_batch(np.ones((2, 4)), rate_hz=10.0, config=LawConfig.paper(k1=2000.0, k2=2000.0))


def test_batch_with_a_nominal_per_run_equals_scalar_runs():
    a_true = np.tile(params.PAPER_A_TRUE, (3, 1))
    noms = draw_lengths(3, 0.15, seed=7, center=params.PAPER_A_NOMINAL)
    res = run_batch(a_true, periods=0.3, record=True, a_nominal=noms)
    for i, nom in enumerate(noms):
        tr = run('circle', a_nominal=tuple(nom), periods=0.3, config=RAW)
        np.testing.assert_allclose(res.trace['a_hat'][:, i], np.array(tr.a_hat), atol=1e-9)
        np.testing.assert_allclose(res.trace['e'][:, i], np.array(tr.e), atol=1e-9)


def test_batch_reports_command_change_and_joint_return_at_period_ends():
    a_true = np.tile(params.PAPER_A_TRUE, (2, 1))
    noms = draw_lengths(2, 0.1, seed=2, center=params.PAPER_A_NOMINAL)
    res = run_batch(a_true, periods=2, record=True, smooth_start=True, a_nominal=noms)
    u = res.trace['u']
    steps = np.abs(np.diff(np.concatenate([np.zeros((1, *u.shape[1:])), u]), axis=0))
    np.testing.assert_allclose(res.max_du, steps.max(axis=(0, 2)), rtol=1e-12)
    ends = [np.argmax(res.s >= k * np.pi - 1e-9) for k in (1, 2)]
    q0 = np.array(params.PAPER_Q_INI)
    want = np.max([np.linalg.norm(res.trace['q'][k] - q0, axis=1) for k in ends], axis=0)
    np.testing.assert_allclose(res.q_return, want, rtol=1e-12)
    assert (res.q_return > 0).all() and (res.q_return < 5e-3).all()   # Eq. (27) at work


def test_batch_measurement_noise_is_seeded_and_errors_stay_true():
    a_true = np.tile(params.PAPER_A_TRUE, (4, 1))      # the model is exact: only noise is left
    kw = dict(periods=0.5, a_nominal=params.PAPER_A_TRUE)
    quiet = run_batch(a_true, **kw)
    a = run_batch(a_true, noise_x_std=1e-4, noise_q_std=1e-4, seed=1, **kw)
    b = run_batch(a_true, noise_x_std=1e-4, noise_q_std=1e-4, seed=1, **kw)
    c = run_batch(a_true, noise_x_std=1e-4, noise_q_std=1e-4, seed=2, **kw)
    np.testing.assert_array_equal(a.max_e_after, b.max_e_after)
    assert not np.array_equal(a.max_e_after, c.max_e_after)
    assert (a.max_e_after > quiet.max_e_after).all()     # noise costs accuracy, is not hidden
    with pytest.raises(LawError, match='noise'):
        run_batch(a_true, noise_x_std=-1.0)


def test_batch_refuses_to_guess_an_unknown_lag():
    with pytest.raises(LawError, match='does not estimate the servo time constant'):
        run_batch(draw_lengths(1), periods=0.1, servo_hz=20.0, config=LawConfig.paper())
