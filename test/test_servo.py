"""Issue 17: the law against a first-order joint velocity loop (offline servo model).

The plant is q_ddot = 2 pi f (u - q_dot), stepped exactly (core.plant.servo_step); the paper's
setup at 500 Hz, smooth start off. Bounds are the issue's: max |e| in the 3rd period and
|a_hat - a| at 3T. ``pytest -s`` prints each figure.
"""

import math

import numpy as np
import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.kinematics import PlanarArm
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig, LawError
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.core.plant import servo_step, servo_time_constant
from adaptive_tracker.sim import simulate
from adaptive_tracker.sim.batch import monte_carlo
from adaptive_tracker.sim.simulate import Faults, servo_case

PATHS = ('circle', 'cardioid')


def test_servo_step_is_the_exact_solution_of_the_first_order_loop():
    T, dt = servo_time_constant(20.0), 2e-3
    q, v, u = [0.1, -0.2], [0.5, 0.0], [-1.0, 2.0]
    q_fine, v_fine = list(q), list(v)
    n = 20000
    for _ in range(n):             # RK2 at dt / n: error ~ (dt / n)^2
        a = [(ui - vi) / T for ui, vi in zip(u, v_fine)]
        v_half = [vi + 0.5 * dt / n * ai for vi, ai in zip(v_fine, a)]
        q_fine = [qi + dt / n * vh for qi, vh in zip(q_fine, v_half)]
        v_fine = [vi + dt / n * (ui - vh) / T for vi, ui, vh in zip(v_fine, u, v_half)]
    q1, v1 = servo_step(q, v, u, dt, T)
    assert q1 == pytest.approx(q_fine, abs=1e-10)
    assert v1 == pytest.approx(v_fine, abs=1e-9)
    assert servo_step(q, v, u, dt, 0.0) == ([qi + ui * dt for qi, ui in zip(q, u)], u)
    with pytest.raises(ValueError, match='servo bandwidth'):
        servo_time_constant(-1.0)


def test_actuator_time_constant_is_validated_by_the_table():
    with pytest.raises(LawError, match='actuator_time_constant must be >= 0'):
        LawConfig(actuator_time_constant=-1e-3)
    with pytest.raises(LawError, match='actuator_time_constant must be <= 1'):
        LawConfig(actuator_time_constant=2.0)
    assert LawConfig(actuator_time_constant=0).actuator_time_constant == 0.0   # int accepted


@pytest.mark.parametrize('path', PATHS)
@pytest.mark.parametrize('f, e_max, a_max', [(50.0, 0.05e-3, 2e-3), (20.0, 0.2e-3, 5e-3),
                                             (10.0, 1e-3, 10e-3)])
def test_known_lag_meets_the_bounds(path, f, e_max, a_max):
    m = servo_case(path, f, 'known')
    print(f'\n{path} known lag {f:g} Hz: 3rd period {m["peaks"][2] * 1e3:.4f} mm, '
          f'|a_hat - a| {m["a_err"] * 1e3:.2f} mm')
    assert m['finite']
    assert m['peaks'][2] <= e_max
    assert m['a_err'] <= a_max


@pytest.mark.parametrize('path', PATHS)
def test_unknown_lag_at_50_hz_neither_diverges_nor_drifts(path):
    m = servo_case(path, 50.0, 'unknown', periods=8)
    print(f'\n{path} unknown lag 50 Hz, per period (mm):',
          ' '.join(f'{v * 1e3:.4f}' for v in m['peaks']), f'|a_hat - a| {m["a_err"]:.2e} m')
    assert m['finite']
    assert max(m['peaks'][2:]) <= 0.5e-3
    assert m['peaks'][-1] <= 1.1 * m['peaks'][2] + 1e-6    # no drift over 8 periods
    assert m['a_err'] <= 2e-3


@pytest.mark.parametrize('path', PATHS)
def test_unknown_lag_at_20_hz_is_bounded(path):
    m = servo_case(path, 20.0, 'unknown', periods=5)
    print(f'\n{path} unknown lag 20 Hz: max |e| in periods 3-5 '
          f'{max(m["peaks"][2:]) * 1e3:.4f} mm')
    assert m['finite'] and max(m['peaks'][2:]) <= 0.5e-3


@pytest.mark.parametrize('path', PATHS)
def test_without_the_estimate_the_lag_biases_a_hat_but_stays_bounded(path):
    """Today's law (no lag model): the 50 Hz floor and the 20 Hz collapse of the issue."""
    m50 = servo_case(path, 50.0, 'today')
    m20 = servo_case(path, 20.0, 'today', periods=5)
    print(f'\n{path} today: 50 Hz {m50["peaks"][2] * 1e3:.3f} mm, a err '
          f'{m50["a_err"] * 1e3:.1f} mm; 20 Hz {max(m20["peaks"][2:]) * 1e3:.2f} mm')
    assert m20['finite']
    assert 0.2e-3 < m50['peaks'][2] < 1e-3 and m50['a_err'] > 10e-3
    assert 2e-3 < max(m20['peaks'][2:]) < 30e-3


def _law(**changes):
    return AdaptiveLaw(PlanarArm(4), make_path('circle'), params.PAPER_A_NOMINAL,
                       params.PAPER_Q_INI, LawConfig.paper(**changes), 500.0)


def _closed_loop(law, servo_hz, ticks, delay_ticks=0):
    """Run ``law`` against the servo with the measurement ``delay_ticks`` old (stamped)."""
    T, h = servo_time_constant(servo_hz), law.h
    arm = law.model
    q, v = list(params.PAPER_Q_INI), [0.0] * 4
    past = []
    errs = []
    for k in range(ticks):
        t = k * h
        past.append((t, list(q), list(v)))
        tm, qm, vm = past[max(0, len(past) - 1 - delay_ticks)]
        res = law.step(t, qm, vm, arm.fk(qm, params.PAPER_A_TRUE), t_q=tm, t_x=tm)
        errs.append(math.dist(arm.fk(q, params.PAPER_A_TRUE), res.x_d))
        q, v = servo_step(q, v, res.qdot_cmd, h, T)
    return errs


def test_the_estimate_finds_the_time_constant_and_is_zero_on_the_ideal_plant():
    for f in (50.0, 10.0):
        law = _law()
        _closed_loop(law, f, 500)
        assert law.actuator_lag_estimate == pytest.approx(servo_time_constant(f), rel=1e-6)
        assert law.actuator_lag == law.actuator_lag_estimate
    law = _law()
    _closed_loop(law, 0.0, 500)
    assert law.actuator_lag_estimate < 1e-6 and law.actuator_lag == 0.0


def test_the_estimate_changes_nothing_on_the_ideal_plant():
    kw = dict(rate_hz=500.0, periods=1, faults=Faults(noise_joint_std=1e-4, noise_ee_std=1e-4,
                                                       delay=4e-3, dropout=0.1))
    on = simulate.run('cardioid', config=LawConfig(estimate_actuator_lag=True), **kw)
    off = simulate.run('cardioid', config=LawConfig(estimate_actuator_lag=False), **kw)
    assert on.u == off.u and on.a_hat == off.a_hat


def test_a_stamped_measurement_is_moved_through_the_servo_model():
    """4 ms old samples with a known 20 Hz servo: as good as the ideal plant with that delay."""
    T = servo_time_constant(20.0)
    ideal = _closed_loop(_law(), 0.0, 3 * 1571, delay_ticks=2)
    late = _closed_loop(_law(actuator_time_constant=T), 20.0, 3 * 1571, delay_ticks=2)
    third = slice(2 * 1571, None)
    print(f'\n4 ms old samples, 3rd period: ideal plant {max(ideal[third]) * 1e3:.4f} mm, '
          f'known 20 Hz servo {max(late[third]) * 1e3:.4f} mm')
    assert max(late[third]) <= 1.1 * max(ideal[third])


def test_known_lag_over_uncertain_lengths_is_as_good_as_the_ideal_plant():
    """100 draws of the true lengths within +-10 % (batch), 3rd period: a 20 Hz servo with the
    lag known against the ideal plant, the same draws (which adapt slowly for some lengths)."""
    kw = dict(spread=0.1, seed=4, periods=3, settle=2 * math.pi, rate_hz=500.0)
    ideal = monte_carlo(100, config=LawConfig.paper(), **kw)
    servo = monte_carlo(100, servo_hz=20.0, config=LawConfig.paper(
        actuator_time_constant=servo_time_constant(20.0)), **kw)
    for name, r in (('ideal plant', ideal), ('known 20 Hz lag', servo)):
        print(f'\n100 length draws, {name}: 3rd period max |e| median '
              f'{np.median(r.max_e_after) * 1e3:.4f} mm, worst {r.max_e_after.max() * 1e3:.4f} '
              f'mm; |a_hat - a| worst {r.a_err.max() * 1e3:.2f} mm', end='')
    assert servo.finite.all()
    assert np.median(servo.max_e_after) <= 1.1 * np.median(ideal.max_e_after)
    assert servo.max_e_after.max() <= 1.1 * ideal.max_e_after.max()
    assert servo.a_err.max() <= 1.1 * ideal.a_err.max()
