"""The stall judgement alone: each rule of core/stall.py on a plant that executes then stops."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest

from adaptive_tracker.core import stall
from adaptive_tracker.core.stall import StallError, StallMonitor, Verdict

H = 0.002                     # control period, s
TIMEOUT = 0.05                # arm_command_timeout, s
MAX_GAP = 0.25
U = (0.6, -0.4, 0.2, 0.0)     # the held command, rad/s
Q0 = (0.1, 0.2, 1.5, 0.0)


def monitor(timeout=TIMEOUT):
    m = StallMonitor(timeout, H, MAX_GAP)
    m.sent(10.0, U)
    return m


def arm(coast, t_m, u=U, t_start=10.0):
    """A plant that executes u from t_start for ``coast`` s and then stands: (q, qdot) at t_m."""
    moved = min(max(t_m - t_start, 0.0), coast)
    q = tuple(q + v * moved for q, v in zip(Q0, u))
    qdot = u if t_m - t_start < coast else (0.0,) * len(u)
    return q, qdot


def judge(m, now, t_m, coast, u=U):
    q, qdot = arm(coast, t_m, u)
    return m.judge(now, t_m, q, qdot, Q0)


def test_an_on_time_tick_is_not_judged():
    m = monitor()
    assert not m.late(10.0 + 1.4 * H)
    assert m.late(10.0 + 1.6 * H)
    assert not StallMonitor(TIMEOUT, H, MAX_GAP).late(1e9)      # nothing held yet


@pytest.mark.parametrize('gap', [0.004, 0.03, 0.049])
def test_a_stall_the_arm_executes_through_is_stepped(gap):
    m = monitor()
    assert judge(m, 10.0 + gap, 10.0 + gap - 0.001, coast=math.inf) is Verdict.STEP


@pytest.mark.parametrize('gap', [0.06, 0.1, 0.2, 0.4])
def test_a_stall_longer_than_the_arm_executes_re_primes(gap):
    m = monitor()
    assert judge(m, 10.0 + gap, 10.0 + gap - 0.001, coast=TIMEOUT) is Verdict.STOPPED


def test_a_driver_that_holds_longer_than_the_parameter_is_stepped():
    m = monitor()
    assert judge(m, 10.1, 10.099, coast=math.inf) is Verdict.STEP
    assert judge(m, 10.3, 10.299, coast=math.inf) is Verdict.STOPPED   # beyond MAX_GAP


def test_a_driver_that_stops_sooner_than_the_parameter_re_primes():
    m = monitor()
    assert judge(m, 10.04, 10.039, coast=0.02) is Verdict.STOPPED


def test_a_sample_from_before_the_command_or_too_old_to_tell_waits():
    m = monitor()
    assert judge(m, 10.1, 9.999, coast=TIMEOUT) is Verdict.WAIT       # before t_start
    assert judge(m, 10.1, 10.001, coast=TIMEOUT) is Verdict.WAIT      # still moving then
    assert judge(m, 10.4, 10.001, coast=TIMEOUT) is Verdict.WAIT
    # a sample that already shows the stop is enough, however old: the arm stays there
    assert judge(m, 10.4, 10.06, coast=TIMEOUT) is Verdict.STOPPED


def test_a_braking_driver_or_one_that_echoes_the_command_re_primes():
    m = monitor()
    q, _ = arm(TIMEOUT, 10.059)
    braking = tuple(0.4 * v for v in U)
    assert m.judge(10.06, 10.059, q, braking, Q0) is Verdict.STOPPED
    assert m.judge(10.06, 10.059, q, U, Q0) is Verdict.STOPPED        # q says it stood
    assert m.judge(10.06, 10.059, arm(math.inf, 10.059)[0], braking, Q0) is Verdict.STOPPED


def test_a_slow_arm_is_judged_by_the_parameter():
    slow = tuple(0.9 * stall.SPEED_FLOOR * v / max(map(abs, U)) for v in U)
    m = StallMonitor(TIMEOUT, H, MAX_GAP)
    m.sent(10.0, slow)
    assert judge(m, 10.04, 10.001, coast=0.0, u=slow) is Verdict.STEP
    assert judge(m, 10.06, 10.059, coast=math.inf, u=slow) is Verdict.STOPPED
    m.arm_command_timeout = 0.1                                       # a live parameter
    assert judge(m, 10.06, 10.059, coast=math.inf, u=slow) is Verdict.STEP


@pytest.mark.parametrize('kw, name', [(dict(arm_command_timeout=0.0), 'arm_command_timeout'),
                                      (dict(period=math.nan), 'period'),
                                      (dict(max_gap=-1.0), 'max_gap')])
def test_bad_settings_are_refused_by_name(kw, name):
    args = dict(arm_command_timeout=TIMEOUT, period=H, max_gap=MAX_GAP)
    args.update(kw)
    with pytest.raises(StallError, match=name):
        StallMonitor(**args)


@settings(max_examples=500, deadline=None)
@given(coast=st.floats(0.0, 0.5), gap=st.floats(0.004, 0.5), age=st.floats(0.0, 0.004),
       timeout=st.floats(0.01, 0.2), scale=st.floats(0.1, 5.0))
def test_never_a_step_through_a_stop_and_never_a_re_prime_from_stale_motion(
        coast, gap, age, timeout, scale):
    """Whatever the driver's real timeout (``coast``) and the parameter (``timeout``)."""
    u = tuple(scale * v for v in U)
    m = StallMonitor(timeout, H, MAX_GAP)
    m.sent(10.0, u)
    now = 10.0 + gap
    t_m = max(now - age, 10.0 + 1e-6)
    verdict = judge(m, now, t_m, coast, u)
    stood = (t_m - 10.0) - coast               # how long the sample shows the arm standing
    tolerance = max(stall.SHORTFALL_PERIODS * H, stall.SHORTFALL_FRACTION * (t_m - 10.0))
    if stood > tolerance:
        assert verdict is Verdict.STOPPED      # a stop the sample shows is never stepped over
    if verdict is Verdict.STEP:
        assert gap <= MAX_GAP and now - t_m <= stall.LATE_PERIODS * H
    if verdict is Verdict.STOPPED and stood <= 0.0:
        assert now - t_m <= stall.LATE_PERIODS * H    # primed from motion: only if current
