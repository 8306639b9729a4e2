"""An uncalibrated sensor (issue 25): its stamp error and its frame, in the sensor model, the
tip filter (core/fusion.py, docs/derivation.md section 13) and the closed loop offline."""

import json
import math

import numpy as np
import pytest

from adaptive_tracker.core.fusion import (
    frame_matrix,
    matrix_rpy,
    rotation_angle,
    rpy_matrix,
    SensorFramePath,
    TipFilter,
    W_PRIOR,
)
from adaptive_tracker.core.law import LawConfig, LawError
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.core.sensor import Sensor, SensorFrame, SensorSpec
from adaptive_tracker.sim import simulate
from adaptive_tracker.sim.calibration import OFF

YAW3 = math.radians(3.0)


def test_rpy_matrix_is_urdf_fixed_axes_and_round_trips():
    r, p, y = 0.3, -0.2, 1.1
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    assert np.allclose(rpy_matrix((r, p, y)), Rz @ Ry @ Rx)
    assert np.allclose(matrix_rpy(rpy_matrix((r, p, y))), (r, p, y))
    assert rotation_angle(rpy_matrix((0, 0, 0.1)), rpy_matrix((0, 0, 0.13))) == \
        pytest.approx(0.03)
    assert np.allclose(frame_matrix(2, (0, 0, 0.5)), rpy_matrix((0, 0, 0.5))[:2, :2])
    with pytest.raises(ValueError, match='about z only'):
        frame_matrix(2, (0.1, 0.0, 0.0))


def test_sensor_frame_reports_the_base_position_in_its_frame_and_stamps_off_by_its_error():
    frame = SensorFrame(-0.01, (0.1, -0.2, 0.3), (0.2, -0.1, 0.4))
    s = Sensor(SensorSpec(rate_hz=0.0, latency=0.005), frame=frame)
    x = (0.5, 0.1, 0.7)
    s.push(1.0, x)
    assert s.due(1.004) == []                  # released by the true instant + latency
    (stamp, xs, _, tag), = s.due(1.005)
    assert stamp == pytest.approx(0.99) and tag == 1.0
    R = rpy_matrix(frame.rpy)                  # the frame's pose in the base: x = R xs + p
    assert np.allclose(R @ np.array(xs) + np.array(frame.xyz), x)
    assert SensorFrame().exact and not frame.exact


def test_filter_without_calibration_runs_the_linear_filter_of_issue_24():
    f = TipFilter(2, 3)
    assert not f.calibrating
    f.configure(estimate_stamp=True)
    assert f.calibrating and f._n == 3 + 2 + 2
    with pytest.raises(LawError, match='about z only'):
        LawConfig(sensor_frame_rpy=(0.1, 0.0, 0.0), estimate_sensor_frame=True) and \
            simulate.run('circle', rate_hz=500, periods=1,
                         config=LawConfig(sensor_frame_rpy=(0.1, 0.0, 0.0)))


def test_sensor_frame_path_turns_the_path_and_anchors_where_the_arm_is():
    M = frame_matrix(3, (0.1, 0.2, 0.3))
    path = make_path('circle', center=(0.4, 0.1, 0.5), size=0.1)
    framed = SensorFramePath(path, lambda: M)
    assert np.allclose(framed.position(0.7), M.T @ np.array(path.position(0.7)))
    assert framed.period == path.period
    assert np.allclose(framed.sensor_position(0.7), path.position(0.7))
    assert SensorFramePath(path, lambda: None).position(0.7) == path.position(0.7)


def _planar(frame, **changes):
    periods = 4
    tr = simulate.run('circle', rate_hz=500.0, config=LawConfig(**{**OFF, **changes}),
                      smooth_start=True, periods=periods, sensor_frame=frame)
    T = simulate.make_path('circle').period
    last = [math.hypot(*e) for e, s in zip(tr.e, tr.s) if s >= (periods - 1) * T - 1e-9]
    return tr, max(last)


def test_a_calibrated_sensor_with_estimation_off_is_the_law_of_issue_24():
    base, e0 = _planar(None)
    tr, e1 = _planar(SensorFrame())
    assert e1 == e0 and tr.a_hat[-1] == base.a_hat[-1]


def test_stamp_error_is_learnt_and_the_tip_tracked():
    """Paper planar arm, circle, 500 Hz, stamps 10 ms early: 87 mm unknown, tracked once
    estimated (ideal sensor otherwise)."""
    frame = SensorFrame(-0.01)
    _, off = _planar(frame)
    tr, on = _planar(frame, estimate_stamp_error=True)
    assert off > 1e-3
    assert on < 0.1e-3
    assert tr.calibration.stamp_error == pytest.approx(-0.01, abs=1e-3)
    assert tr.calibration.learnt[-1]


def test_a_stamp_in_the_future_is_learnt_as_well():
    tr, on = _planar(SensorFrame(0.02), estimate_stamp_error=True)
    assert on < 0.05e-3
    assert tr.calibration.stamp_error == pytest.approx(0.02, abs=1e-3)


def test_a_sample_stamped_after_the_newest_joints_is_fused_once():
    """A stamp in the future of the joints (stamps late by more than the latency) clamps the
    sample's time to the newest joint state, which grows every tick: the sample was fused
    again at each tick until the next one (the mocap preset 20 ms late: each 4 times)."""
    from adaptive_tracker.core import params
    from adaptive_tracker.core.kinematics import PlanarArm
    from adaptive_tracker.core.law import AdaptiveLaw
    model = PlanarArm(4)
    law = AdaptiveLaw(model, make_path('circle'), params.PAPER_A_NOMINAL, params.PAPER_Q_INI,
                      LawConfig(estimate_stamp_error=True), 500.0)
    calls = []
    update = law.fusion.update
    law.fusion.update = lambda *a, **k: calls.append(a[0]) or update(*a, **k)
    q = list(params.PAPER_Q_INI)
    x = model.fk(q, params.PAPER_A_TRUE)
    for k in range(4):                     # one sample stamped 15 ms ahead, seen at 4 ticks
        t = 0.002 * k
        law.step(t, q, [0.0] * 4, x, t_q=t, t_x=0.015)
    assert len(calls) == 1
    law.step(0.008, q, [0.0] * 4, x, t_q=0.008, t_x=0.0233)     # the next sample
    assert len(calls) == 2


def test_stamps_later_than_the_latency_are_learnt_with_a_sensor_of_its_own_rate():
    """The mocap preset (120 Hz, 5 ms, 0.1 mm), stamps 20 ms late: 15 ms after the sample
    arrives. Before the sample was fused once per tick: 444 mm, the estimate stuck at
    10.9 ms."""
    from adaptive_tracker.core.sensor import PRESETS
    periods = 4
    tr = simulate.run('circle', rate_hz=500.0, config=LawConfig(estimate_stamp_error=True),
                      smooth_start=True, periods=periods, sensor_frame=SensorFrame(0.02),
                      sensor=PRESETS['mocap'])
    assert _per_period(tr, periods)[-1] < 0.1e-3
    assert tr.calibration.stamp_error == pytest.approx(0.02, abs=1e-3)


def test_sensor_frame_rotation_is_learnt_and_the_path_tracked_in_it():
    """Sensor frame turned 3 deg about z and shifted 5 cm: the path is given in it."""
    frame = SensorFrame(0.0, (0.05, 0.0), (0.0, 0.0, YAW3))
    _, off = _planar(frame)
    tr, on = _planar(frame, estimate_sensor_frame=True)
    assert off > 1e-3
    assert on < 0.2e-3
    angle = rotation_angle(tr.calibration.rotation, frame_matrix(2, frame.rpy))
    assert math.degrees(angle) < 0.05


def test_a_calibrated_sensor_costs_nothing_with_the_calibration_estimated():
    """Issue 25: a calibrated sensor with estimation on, no worse than with it off (the
    frame's wander within its sigma is not handed to the law: TipFilter._hold)."""
    _, off = _planar(SensorFrame())
    _, frame = _planar(SensorFrame(), estimate_sensor_frame=True)
    tr, both = _planar(SensorFrame(), estimate_sensor_frame=True, estimate_stamp_error=True)
    assert frame <= 1.02 * off
    assert both <= 1.02 * off
    assert abs(tr.calibration.stamp_error) < 1e-3
    assert math.degrees(rotation_angle(tr.calibration.rotation, np.eye(2))) < 0.05


@pytest.mark.parametrize('changes', [{'estimate_stamp_error': True},
                                     {**OFF, 'estimate_sensor_frame': True,
                                      'estimate_stamp_error': True}], ids=['stamp', 'both'])
def test_noisy_joints_leave_an_exact_sensors_calibration_at_its_truth(changes):
    """0.1 mrad of joint noise, an exact sensor every tick (the paper's cardioid, 1 kHz).

    Before, the start's replay took Phi_dot from the slope of two measured Phi, the noise
    over a tick that the sample's residual shares (both: 1.2 mm, delta_hat 1.3 ms); and the
    lengths were fitted on the joints' noise before the arm moved (the stamp alone: a_theta
    to 0.04 m, delta_hat to the bound, the arm 1.2 m off)."""
    T = make_path('cardioid').period
    tr = simulate.run('cardioid', smooth_start=True, config=LawConfig(**{**OFF, **changes}),
                      faults=simulate.Faults(noise_joint_std=1e-4))
    after = max(math.hypot(*e) for e, t in zip(tr.e, tr.t) if t >= T)
    assert after < 0.3e-3
    assert abs(tr.calibration.stamp_error) < 0.1e-3
    assert rotation_angle(tr.calibration.rotation, np.eye(2)) < math.radians(0.01)


def test_a_start_never_trusted_starts_the_calibration_over():
    """The open waypoint path: 4 s of motion, then at rest, a calibrated ideal sensor, both
    estimated. The linearisation was never trusted within REPLAY_SPAN, and the EKF's own frame
    (1.64 deg off at 0.086 deg sigma) was handed to the law at 10 s: the tip 17 mm off, at
    rest. Now the filter starts over, the law held at the nominal (TipFilter._reopen)."""
    from adaptive_tracker.core.params import PAPER_Q_INI
    from adaptive_tracker.sim import references
    path = make_path('waypoints', center=(0.0, 0.0), start='current', duration=4.0,
                     closed=False)
    law = references.paper_law(path, 500.0)
    run = references.run_loop(law, PAPER_Q_INI, 12.0)
    assert max(e for e, t in zip(run.e, run.t) if t > 6.0) < 0.01e-3
    cal = law.fusion.calibration()
    assert rotation_angle(cal.rotation, np.eye(2)) < math.radians(0.01)
    assert abs(cal.stamp_error) < 0.1e-3


def test_frame_and_stamp_learnt_together_on_the_circle():
    """Both estimated (the smooth start tells the turn from the stamp error): 3 deg and
    5 cm, and -10 ms, each within the issue's 0.05 mm, 0.05 deg and 1 ms."""
    frame = SensorFrame(0.0, (0.05, 0.0), (0.0, 0.0, YAW3))
    tr, on = _planar(frame, estimate_sensor_frame=True, estimate_stamp_error=True)
    assert on < 0.05e-3
    assert math.degrees(rotation_angle(tr.calibration.rotation, frame_matrix(2, frame.rpy))) \
        < 0.05
    assert abs(tr.calibration.stamp_error) < 1e-3
    tr, on = _planar(SensorFrame(-0.01), estimate_sensor_frame=True, estimate_stamp_error=True)
    assert on < 0.05e-3
    assert tr.calibration.stamp_error == pytest.approx(-0.01, abs=1e-3)


def test_a_hat_takes_the_tip_filters_lengths_where_they_are_significant(monkeypatch):
    """Both estimated, stamps 10 ms early: while the calibration is unknown (the start, the
    law at the nominal) the tracking error holds its share too, and (26d) bent a_hat by it
    (7.6 mm off at the end, 0.097 mm in the 4th period; 20 ms late bent it by 1.8 mm until
    the start's blend took the sample where the law with the estimation off does, 0.49 mm
    since). The filter fits its lengths with the calibration; where they are learnt and
    a_hat is significantly off them, a_hat takes them (AdaptiveLaw._pull_a)."""
    from adaptive_tracker.core import law, params
    tr, on = _planar(SensorFrame(-0.01), estimate_sensor_frame=True, estimate_stamp_error=True)
    assert on < 0.01e-3
    assert math.dist(tr.a_hat[-1], params.PAPER_A_TRUE) < 0.2e-3        # 0.039 mm
    monkeypatch.setattr(law, 'PULL_LEARNT', 0.0)           # no direction counts as learnt
    tr, _ = _planar(SensorFrame(-0.01), estimate_sensor_frame=True, estimate_stamp_error=True)
    assert math.dist(tr.a_hat[-1], params.PAPER_A_TRUE) > 1e-3          # 7.6 mm


@pytest.mark.parametrize('robot, rpy, stamp', [
    ('panda', (0.0302, 0.0302, 0.0302), 0.0), ('ur5', (0.0302, -0.0302, 0.0302), -0.01)])
def test_a_spatial_arm_learns_a_tilted_frame_and_a_stamp_error_without_a_lurch(
        robot, rpy, stamp, capsys):
    """Issue 25's spatial targets: the circle at 500 Hz, the frame turned 3 deg about a tilted
    axis and shifted 5 cm, both estimated: 0.05 mm in the 4th period, the turn within 0.05
    deg, the stamp within 1 ms. A new estimate of the frame is a change of the law's
    coordinates, not a motion (AdaptiveLaw._follow_frame): before, the EKF's frame moved up to
    0.2 deg a tick on the Panda, (26d) read it as a tip velocity and the command accelerated at
    2175 rad/s^2; the replay's 3 deg step, with x_d of the old frame, put 20 mm into e for a
    tick (915 rad/s^2). The UR5's start EKF locked its turn 7.6 deg off and gated every sample
    after (17 mm): 8 gated in a row now reopen the calibration's prior (KEEP_OUTLIERS)."""
    simulate.main(['--robot', robot, '--path', 'circle', '--rate', '500', '--periods', '4',
                   '--sensor-frame-rpy', *map(str, rpy), '--sensor-frame-xyz', '0.05', '0', '0',
                   '--sensor-stamp-error', str(stamp), '--estimate-sensor-frame',
                   '--estimate-stamp-error', '--json'])
    row, = [r for r in map(json.loads, capsys.readouterr().out.splitlines()) if r['adaptation']]
    assert row['max_e_last_period_mm'] < 0.05
    assert row['sensor_frame_error_deg'] < 0.05
    assert abs(row['stamp_error_estimate_ms'] - 1e3 * stamp) < 1.0
    assert row['peak_command_acceleration_rad_s2'] < 50.0     # the stamp alone, Panda: 8


def test_the_start_splits_the_turn_from_the_stamp_error_with_a_noisy_sensor():
    """Both estimated on the circle, the mocap preset, stamps 10 ms early: at constant speed
    a turn and a stamp error are the same residual, and only the start tells them apart.
    While the lengths were uncertain the EKF learnt little from it (the linearisation's
    error swamps 0.1 mm of noise), and later data split it: -6.5 ms and a 0.40 deg turn,
    1.55 mm. The start's samples are now fitted again once the linearisation is trusted,
    paired with the joints of their stamp less the new delta (TipFilter._replay)."""
    from adaptive_tracker.core.fusion import REPLAY_CHUNK
    from adaptive_tracker.core.law import AdaptiveLaw
    from adaptive_tracker.core.sensor import PRESETS
    per_step = []

    class Counted(AdaptiveLaw):     # the replay is spread over the ticks, a few samples each
        def step(self, *args, **kw):
            per_step.append(0)
            return super().step(*args, **kw)

        def _repair(self, stamp, delta):
            per_step[-1] += 1
            return super()._repair(stamp, delta)
    periods = 4
    tr = simulate.run('circle', rate_hz=500.0,
                      config=LawConfig(estimate_stamp_error=True, estimate_sensor_frame=True),
                      smooth_start=True, periods=periods, sensor_frame=SensorFrame(-0.01),
                      sensor=PRESETS['mocap'], law_class=Counted)
    assert sum(per_step) > 0 and max(per_step) <= REPLAY_CHUNK
    assert _per_period(tr, periods)[-1] < 0.3e-3
    assert tr.calibration.stamp_error == pytest.approx(-0.01, abs=0.5e-3)
    assert math.degrees(rotation_angle(tr.calibration.rotation, np.eye(2))) < 0.05


def test_what_the_data_do_not_single_out_is_held_at_the_nominal():
    """TipFilter._hold: in the calibration's covariance eigenvectors, a change from the
    nominal within 3 sigmas is held (the law gets the nominal there), a larger one kept;
    while the start is kept for its replay, all of it is held."""
    f = TipFilter(2, 2, estimate_frame=True, estimate_stamp=True)
    scale = np.array([W_PRIOR, 0.5 * f.max_stamp_error])
    v1, v2 = np.array([1.0, 1.0]) / math.sqrt(2.0), np.array([1.0, -1.0]) / math.sqrt(2.0)
    Pc = 1e-6 * np.outer(v1, v1) + 1e-2 * np.outer(v2, v2)      # sigmas 1e-3 and 0.1
    f.theta, f.P = np.zeros(6), np.diag([1e-6] * 4 + [0.0, 0.0])
    f.P[4:, 4:] = Pc * np.outer(scale, scale)

    def used(d):                    # d: the change from the nominal, in prior units
        w, delta = d * scale
        f.M = frame_matrix(2, (0.0, 0.0, w))
        f.theta[-1] = delta
        f._hold()
        return np.array([math.atan2(f.frame[1, 0], f.frame[0, 0]), f.theta_used[0]])

    assert f.replaying                       # the start is kept: everything is held
    assert np.allclose(used(10e-3 * v1 + 0.1 * v2), 0.0)
    f.drop_replay()                          # the start is over
    got = used(10e-3 * v1 + 0.1 * v2)        # 10 sigmas along v1, 1 sigma along v2
    assert got[0] == pytest.approx(10e-3 / math.sqrt(2.0) * W_PRIOR, rel=1e-6)
    assert got[1] == 0.0                     # no correlation with the lengths: untouched
    assert np.allclose(used(2e-3 * v1)[0], 0.0)                  # 2 sigmas: held
    assert used(0.5 * v2)[0] == pytest.approx(0.5 / math.sqrt(2.0) * W_PRIOR, rel=1e-6)
    f.P[0, 4] = f.P[4, 0] = 0.5 * math.sqrt(1e-6 * f.P[4, 4])   # a length follows w's hold
    f.M, f.theta[-1] = np.eye(2), 0.0
    got = used(2e-3 * v1)
    assert got[0] == pytest.approx(0.0, abs=1e-15) and got[1] != 0.0
    f.estimate_frame = f.estimate_stamp = False
    f._hold()
    assert f.frame is f.M and np.array_equal(f.theta_used, f.theta[:4])


def _per_period(tr, periods):
    T = simulate.make_path('circle').period
    return [max(math.hypot(*e) for e, s in zip(tr.e, tr.s) if max(k * T, 1e-9) <= s < (k + 1) * T)
            for k in range(periods)]


@pytest.mark.parametrize('frame, changes', [
    (SensorFrame(-0.01), dict(estimate_stamp_error=True, estimate_sensor_frame=False)),
    (SensorFrame(0.0, (0.05, 0.0), (0.0, 0.0, YAW3)),
     dict(estimate_sensor_frame=True, estimate_stamp_error=True))])
def test_a_restart_from_the_estimate_file_starts_calibrated(frame, changes, tmp_path):
    """Issue 25's estimate_file target: a restart's first period within 1.2x the converged
    error. The file keeps a_hat and the calibration (core/estimate.py); the restarted
    filter starts from them (TipFilter.seed). With a_hat alone the filter learns the
    calibration again: 7.9 mm in the first period of the second case. Converged: the
    restarted loop's own third period, or the first run's fourth where that is larger; at
    the 0.2 um these runs reach, the restarted filter's lengths, fitted again from its prior,
    put the restarted loop's level a little above the first run's (second case: 0.18 um in
    the first run's 4th period, 0.23 um in each period of the restart)."""
    from adaptive_tracker.core import estimate
    from adaptive_tracker.core.law import AdaptiveLaw
    cfg = LawConfig(sensor_fusion=True, **changes)
    first = simulate.run('circle', rate_hz=500.0, config=cfg, smooth_start=True, periods=4,
                         sensor_frame=frame)
    converged = _per_period(first, 4)[-1]
    cal = first.calibration
    data = estimate.encode_estimate(first.a_hat[-1], 'robot', calibration=estimate.Calibration(
        tuple(map(tuple, cal.rotation.tolist())), cal.stamp_error))
    path = tmp_path / 'estimate.json'
    path.write_bytes(data)
    a_hat, stored = estimate.read_estimate_file(path, 'robot', len(first.a_hat[-1]))

    class Restarted(AdaptiveLaw):      # what the controller does with the file at start-up
        def __init__(self, *args, **kw):
            super().__init__(*args, **kw)
            self.set_a_hat(a_hat)
            self.fusion.seed(stored.rotation, stored.stamp_error)
    again = simulate.run('circle', rate_hz=500.0, config=cfg, smooth_start=True, periods=3,
                         sensor_frame=frame, law_class=Restarted)
    first_period, _, settled = _per_period(again, 3)
    print(f'\nconverged {converged * 1e3:.5f} mm; restarted, first period '
          f'{first_period * 1e3:.5f} mm, third {settled * 1e3:.5f} mm')
    assert first_period <= 1.2 * max(converged, settled)


def test_a_seed_must_be_a_rotation_and_a_stamp_error_within_the_bound():
    f = TipFilter(2, 4)
    f.configure(estimate_frame=True, estimate_stamp=True, max_stamp_error=0.05)
    R = frame_matrix(2, (0.0, 0.0, YAW3)).T
    with pytest.raises(ValueError, match='orthonormal'):
        f.seed(2.0 * R, 0.0)
    with pytest.raises(ValueError, match='orthonormal'):
        f.seed(np.eye(3), 0.0)
    with pytest.raises(ValueError, match='within'):
        f.seed(R, 0.06)
    f.seed(R, -0.01)
    assert np.allclose(f.calibration().rotation, R) and f.stamp_error == -0.01
    f.configure(estimate_frame=True, estimate_stamp=True, max_stamp_error=0.05)
    assert f.stamp_error == -0.01          # the same parameters: the seed stays
    f.configure(estimate_frame=True, estimate_stamp=False, max_stamp_error=0.05)
    assert f.stamp_error == 0.0 and np.allclose(f.calibration().rotation, np.eye(2))


def test_the_estimate_file_keeps_the_calibration_and_refuses_a_bad_one(tmp_path):
    from adaptive_tracker.core import estimate
    R = frame_matrix(3, (0.1, -0.2, 0.3)).T
    cal = estimate.Calibration(tuple(map(tuple, R.tolist())), -0.012)
    path = tmp_path / 'estimate.json'
    estimate.write_estimate(path, [0.3, 0.3], 'robot', calibration=cal)
    a, back = estimate.read_estimate_file(path, 'robot', 2)
    assert a == [0.3, 0.3] and np.allclose(back.rotation, R) and back.stamp_error == -0.012
    estimate.write_estimate(path, [0.3, 0.3], 'robot')     # an arm without a sensor model
    assert estimate.read_estimate_file(path, 'robot', 2) == ([0.3, 0.3], None)
    bad = json.loads(estimate.encode_estimate([0.3, 0.3], 'robot', calibration=cal))
    bad['calibration']['rotation'][0][0] = -bad['calibration']['rotation'][0][0]
    del bad['sha256']
    bad['sha256'] = estimate._checksum(bad)
    path.write_text(json.dumps(bad))
    with pytest.raises(estimate.EstimateRefused, match='orthonormal'):
        estimate.read_estimate_file(path, 'robot', 2)
    with pytest.raises(ValueError, match='reflection'):
        estimate.encode_estimate([0.3], 'robot', calibration=estimate.Calibration(
            ((1.0, 0.0), (0.0, -1.0)), 0.0))


def test_a_stamp_error_and_a_servo_lag_are_told_apart():
    """Issue 25, item 5: a stamp error and an actuator lag can look alike, but the law learns
    them from different data: the servo's time constant from the joints' velocity against
    the commands sent (estimate_actuator_lag), the stamp error from the pose against the
    joints. A 10 Hz servo (T = 15.92 ms) and stamps 10 ms early, both estimated: each estimate
    is its own truth (python -m adaptive_tracker.sim.calibration --lag, every combination of
    0/10/20 Hz and 0/-10/+20 ms). With the lag not estimated the stamp is still learnt; only
    the tracking pays for the unplanned lag."""
    from adaptive_tracker.sim.calibration import lag_case
    r = lag_case(10.0, -0.01)
    assert abs(r['stamp'] + 0.01) < 1e-4
    assert r['lag'] == pytest.approx(1.0 / (2 * math.pi * 10.0), rel=0.02)
    assert r['max'] < 0.05e-3
    assert abs(lag_case(10.0, 0.0)['stamp']) < 1e-4          # a servo is no stamp error
    assert lag_case(0.0, -0.01)['lag'] == 0.0                # nor a stamp error a servo
    tr = simulate.run('circle', rate_hz=500.0, config=LawConfig(
        estimate_sensor_frame=True, estimate_stamp_error=True, estimate_actuator_lag=False),
        smooth_start=True, periods=4, sensor_frame=SensorFrame(-0.01), servo_hz=10.0)
    assert abs(tr.calibration.stamp_error + 0.01) < 1e-4


def test_a_run_is_judged_against_the_path_as_given_whatever_frame_the_law_believes():
    # The law is told a sensor frame turned 2.9 deg about z; the sensor's frame is the base.
    # Its x_d is M^T p, the path in the base axes of what it believes: the judge must take
    # the true tip against p itself (the Panda's eight, both estimated, read 20 mm).
    from adaptive_tracker.core import params
    from adaptive_tracker.core.kinematics import chain_param_matrix
    from adaptive_tracker.core.law import AdaptiveLaw

    laws, seen = [], []

    class Recording(AdaptiveLaw):
        def __init__(self, *args, **kw):
            super().__init__(*args, **kw)
            laws.append(self)

        def step(self, *args, **kw):
            res = super().step(*args, **kw)
            seen.append((self.path.sensor_position(res.path_time), res.x_d))
            return res

    tr = simulate.run('circle', rate_hz=500.0, config=LawConfig(sensor_frame_rpy=(0, 0, 0.05)),
                      smooth_start=True, periods=1, law_class=Recording)
    chain = laws[0].model.chain
    phi = np.empty((2, len(params.PAPER_A_TRUE)))
    worst = believed = 0.0
    for e, q, (p, x_d) in zip(tr.e, tr.q, seen):
        chain_param_matrix(chain, np.array(q, dtype=float), phi)
        x = phi @ np.array(params.PAPER_A_TRUE)
        worst = max(worst, float(np.linalg.norm(np.array(e) - (x - np.array(p)))))
        believed = max(believed, math.dist(p, x_d))
    assert believed > 0.02                   # the law's path is turned in its base axes
    assert worst < 1e-12


@pytest.mark.parametrize('robot, path, rate', [
    ('panda', 'circle', 500.0), ('ur5', 'circle', 250.0), ('panda', 'eight', 1000.0)])
def test_both_estimated_keep_issue_7s_targets_with_the_unknown_tool(robot, path, rate):
    # An exact sensor, both estimated, the scenario's unknown 0.10 m tool; test_scenario's
    # targets after the first period and for the peak. Each case pins one defect:
    # - the Panda circle, the lengths' prior: from a_bound_ratio alone the tool was 4.4
    #   sigma off, and the start's EKF took it for a 23 ms stamp error and a 4 deg turn
    #   (peak 6.0 mm);
    # - the UR5 circle, the start's blend at the joints the law with the estimation off
    #   pairs: at the EKF's wandering delta_hat, 0.66 mm after the first period;
    # - the Panda's eight at 1 kHz, REPLAY_MAX: 4000 samples cut the start at 4 s and kept
    #   the EKF's turn, 2.3 deg off (0.36 mm).
    from test_scenario import TARGETS

    from adaptive_tracker.sim import scenario
    from adaptive_tracker.sim.calibration import BOTH
    from adaptive_tracker.sim.simulate import run_scenario

    (after, _, peak), _, _ = TARGETS[(robot, path)]
    sc = scenario.Scenario.load(scenario.config_file(robot, path))
    r = run_scenario(sc, rate, periods=2, calibration=BOTH)
    assert r['peak_e_mm'] <= peak and r['max_e_after_T_mm'] <= after
    # the issue's 1 ms (the UR5's circle: 0.67 ms and 0.072 deg after 2 periods, 0.06 ms and
    # 0.007 deg after 3; at the stop's start the Panda circle at 250 Hz settled 1.14 ms off)
    assert abs(r['stamp_error_estimate_ms']) < 1.0
