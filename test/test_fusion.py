"""The task-space sensor model (core/sensor.py) and the tip filter (core/fusion.py), issue 24."""

import math
import random

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.fusion import TipFilter
from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.law import LawConfig, LINEAR_FILTER
from adaptive_tracker.core.sensor import PRESETS, resolve, Sensor, SensorSpec
from adaptive_tracker.sim import simulate


def test_sensor_samples_at_its_rate_stamps_the_sampling_instant_and_releases_after_latency():
    s = Sensor(SensorSpec(rate_hz=30.0, latency=0.03))
    out = []
    for k in range(1000):                      # 1 kHz plant ticks for 1 s
        t = k * 1e-3
        s.push(t, (t, 0.0))
        out += [(t, stamp, x) for stamp, x, _, _ in s.due(t)]
    assert 29 <= len(out) <= 30
    for now, stamp, x in out:
        assert x[0] == stamp                   # the value of its stamp's instant
        assert now - stamp == pytest.approx(0.03, abs=1.01e-3)
    gaps = np.diff([stamp for _, stamp, _ in out])
    assert np.all(np.abs(gaps - 1 / 30) < 1.01e-3)


def test_sensor_noise_and_outliers_have_the_asked_size_and_are_counted():
    s = Sensor(SensorSpec(noise_std=2e-4, outlier_rate=0.05, outlier_size=0.03),
               random.Random(3))
    errs, wrong = [], 0
    for k in range(20000):
        s.push(k * 1e-3, (0.0, 0.0, 0.0))
        for _, x, outlier, _ in s.due(k * 1e-3):
            if outlier:
                wrong += 1
                assert 0.015 - 1e-3 <= math.dist(x, (0, 0, 0)) <= 0.045 + 1e-3   # + noise
            else:
                errs.append(x)
    assert wrong == s.n_outliers and 800 < wrong < 1200
    assert np.std(np.array(errs)) == pytest.approx(2e-4, rel=0.05)


def test_presets_and_overrides():
    assert resolve('camera', {}) == PRESETS['camera']
    assert resolve('camera', {'sensor_rate_hz': 60.0, 'noise_ee_std': None}).rate_hz == 60.0
    with pytest.raises(ValueError, match='unknown sensor preset'):
        resolve('webcam', {})
    with pytest.raises(ValueError, match='outlier_rate'):
        resolve('ideal', {'outlier_rate': 2.0})


def _moving_arm(n=600, noise=2e-4, rng=None, outliers=()):
    """Samples of the paper's arm moving along a slow joint-space curve: (z, phi, x_true)."""
    arm = PlanarArm(4)
    rng = rng or np.random.default_rng(0)
    out = []
    for k in range(n):
        t = k / 30.0
        q = np.array(params.PAPER_Q_INI) + 0.4 * np.sin([0.5 * t, 0.7 * t, 0.3 * t, 0.9 * t])
        x = np.array(arm.fk(q, params.PAPER_A_TRUE))
        z = x + rng.normal(0.0, noise, 2)
        if k in outliers:
            z = x + np.array([0.03, -0.02])
        phi = np.empty((2, 4))
        from adaptive_tracker.core.kinematics import chain_param_matrix
        chain_param_matrix(arm.chain, q, phi)
        out.append((t, z, phi, x))
    return out


def test_filter_tracks_better_than_the_sensor_and_learns_its_noise():
    f = TipFilter(2, 4)
    errs = []
    for k, (t, z, phi, x) in enumerate(_moving_arm()):
        assert f.update(t, z, phi, params.PAPER_A_NOMINAL, [0.03] * 4).accepted
        if k > 300:
            errs.append(np.linalg.norm(f.estimate(phi) - x))
    rms = math.sqrt(np.mean(np.square(errs)))
    assert rms < 0.3 * 2e-4 * math.sqrt(2)      # better than the sensor by 3x and more
    assert f.noise_estimate == pytest.approx(2e-4, rel=0.25)
    assert np.linalg.norm(f.a - params.PAPER_A_TRUE) < 3e-3   # the lengths, from 76 mm off


def test_filter_drops_outliers_counts_them_and_keeps_its_estimate():
    f = TipFilter(2, 4)
    bad = {200, 350, 351}
    dropped = []
    for k, (t, z, phi, x) in enumerate(_moving_arm(outliers=bad)):
        upd = f.update(t, z, phi, params.PAPER_A_NOMINAL, [0.03] * 4)
        if not upd.accepted:
            dropped.append(k)
            assert np.linalg.norm(f.estimate(phi) - x) < 1e-3
    assert dropped == sorted(bad)
    assert f.consecutive_outliers == 0


def test_filter_is_the_sample_itself_with_an_ideal_sensor():
    f = TipFilter(2, 4)
    for t, _z, phi, x in _moving_arm(noise=0.0, n=100):
        f.update(t, x, phi, params.PAPER_A_NOMINAL, [0.03] * 4)
        assert np.linalg.norm(f.estimate(phi) - x) < 1e-5     # R_FLOOR: 1 um


def _third_period(tr, T):
    en = [math.hypot(*e) for e, s in zip(tr.e, tr.s) if s >= 2 * T - 1e-9]
    return max(en), math.sqrt(sum(v * v for v in en) / len(en))


@pytest.mark.parametrize('preset,bound', [('mocap', (0.08e-3, 0.03e-3)),
                                          ('camera', (0.2e-3, 0.07e-3))])
def test_the_arm_moves_better_than_the_sensor_sees(preset, bound):
    """Issue 24's planar targets, offline at 500 Hz: the true tip against x_d, 3rd period."""
    T = simulate.make_path('circle').period
    fused = simulate.run('circle', rate_hz=500, config=LawConfig(), smooth_start=True,
                         sensor=PRESETS[preset])
    raw = simulate.run('circle', rate_hz=500, config=LawConfig(sensor_fusion=False),
                       smooth_start=True, sensor=PRESETS[preset])
    peak, rms = _third_period(fused, T)
    assert peak <= bound[0] and rms <= bound[1]
    assert rms < 0.3 * _third_period(raw, T)[1]


def test_fusion_changes_nothing_with_an_ideal_sensor():
    """The linear filter (issue 24) is the raw samples' law; the calibrating one (issue 25's
    defaults) is no worse: it also learns the tool's lengths (0.0006 against 0.011 mm)."""
    T = simulate.make_path('circle').period
    on = simulate.run('circle', rate_hz=500, config=LawConfig(**LINEAR_FILTER),
                      smooth_start=True)
    off = simulate.run('circle', rate_hz=500, config=LawConfig(sensor_fusion=False),
                       smooth_start=True)
    assert _third_period(on, T) == pytest.approx(_third_period(off, T), rel=0.02)
    cal = simulate.run('circle', rate_hz=500, config=LawConfig(), smooth_start=True)
    assert _third_period(cal, T)[0] <= 1.02 * _third_period(off, T)[0]


@pytest.mark.parametrize('calibration', [LINEAR_FILTER, {}], ids=['linear', 'calibrating'])
def test_every_outlier_is_counted_offline(calibration):
    """The calibrating filter's start: its S holds the linearisation's variance, and 3 of 25
    wrong detections got through it, the first period 22.8 mm against 2.2 (linear); the
    linear filter's gate beside it (TipFilter._gate_start) drops them: 5.3 mm."""
    spec = PRESETS['camera']._replace(outlier_rate=0.05, outlier_size=0.03)
    tr = simulate.run('circle', rate_hz=500, config=LawConfig(**calibration),
                      smooth_start=True, sensor=spec)
    assert tr.sensor_outliers > 5 and tr.outliers == tr.sensor_outliers
    T = simulate.make_path('circle').period
    assert max(math.hypot(*e) for e, s in zip(tr.e, tr.s) if s < T) < 6e-3


@pytest.mark.parametrize('path,rms', [('circle', 1.2), ('cardioid', 1.4)])
def test_noisy_joints_never_make_an_exact_sensor_worse(path, rms):
    """0.1 mrad of joint noise, an exact pose every tick: the sample wins at its instant.

    The cardioid: before the fit waited for the arm to move (fusion.MOTION_OVER_NOISE), the
    start's joint noise pulled the lengths to 0 and the loop ran 0.75 m off. Its RMS keeps a
    share of the joints' noise, 0.0040 against 0.0030 mm (the peak 0.0145 against 0.0124)."""
    from adaptive_tracker.sim.simulate import Faults
    T = simulate.make_path(path).period
    f = Faults(noise_joint_std=1e-4)
    on = simulate.run(path, config=LawConfig(**LINEAR_FILTER), smooth_start=True, faults=f)
    off = simulate.run(path, config=LawConfig(sensor_fusion=False), smooth_start=True,
                       faults=f)
    (p_on, r_on), (p_off, r_off) = _third_period(on, T), _third_period(off, T)
    assert p_on < 1.2 * p_off and r_on < rms * r_off


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 8), st.integers(-10, 0), st.integers(0, 2**32 - 1))
def test_the_kernels_eigh_and_solve_agree_with_numpy(n, scale, seed):
    """The calibrating filter's compiled eigh (cyclic Jacobi) and solve (LU with partial
    pivoting), written out because numba's np.linalg needs SciPy: against numpy on symmetric
    matrices of the sizes and the scales its covariances have (1e-10 to 1)."""
    from adaptive_tracker.core.fusion import _eigh, _lu_solve
    rng = np.random.default_rng(seed)
    B = rng.uniform(-1.0, 1.0, (n, n)) * 10.0 ** scale
    A = B @ B.T + 1e-3 * 10.0 ** (2 * scale) * np.eye(n)      # a covariance: SPD
    lam, V = _eigh(A)
    assert np.allclose(lam, np.linalg.eigvalsh(A), rtol=1e-9, atol=1e-12 * np.abs(lam).max())
    assert np.allclose(V.T @ V, np.eye(n), atol=1e-12)
    assert np.allclose(V @ np.diag(lam) @ V.T, A, rtol=0.0, atol=1e-12 * np.abs(A).max())
    b = rng.uniform(-1.0, 1.0, n)
    x, ok = _lu_solve(A, b)
    assert ok and np.allclose(x, np.linalg.solve(A, b), rtol=1e-7, atol=0.0)
    A[:, 0] = 0.0                                                 # singular: reported
    assert not _lu_solve(A, b)[1]
