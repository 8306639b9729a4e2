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
U = (0.6, -0.4, 0.2, 0.0)     # the held command, rad/s (the one before is the same)
ZERO = (0.0,) * 4
T0 = 10.0                     # when the held command was sent
CURRENT = 0.001               # a current sample's age, s


def monitor(u=U, u_prev=U, timeout=TIMEOUT):
    m = StallMonitor(timeout, H, MAX_GAP)
    m.sent(T0 - H, u_prev)
    m.sent(T0, u)
    return m


def judge(m, gap, coast, age=CURRENT, u=U):
    """Judge at T0 + gap a sample ``age`` old of an arm that executes u for ``coast`` s."""
    t_m = T0 + gap - age
    return m.judge(T0 + gap, t_m, u if t_m - T0 < coast else ZERO)


def test_an_on_time_tick_is_not_judged():
    m = monitor()
    assert not m.late(T0 + 1.4 * H)
    assert m.late(T0 + 1.6 * H)
    assert not StallMonitor(TIMEOUT, H, MAX_GAP).late(1e9)      # nothing sent yet


@pytest.mark.parametrize('gap', [0.004, 0.03, 0.049])
def test_a_stall_the_arm_executes_through_is_stepped(gap):
    assert judge(monitor(), gap, coast=TIMEOUT) is Verdict.STEP
    # an older sample: the parameter says the arm still executes
    assert judge(monitor(), gap, coast=TIMEOUT, age=gap / 2) is Verdict.STEP


@pytest.mark.parametrize('gap', [0.06, 0.1, 0.2, 0.4])
def test_a_stall_longer_than_the_arm_executes_re_primes(gap):
    assert judge(monitor(), gap, coast=TIMEOUT) is Verdict.STOPPED
    # a sample that shows the stop is enough, however old: the arm stays where it stopped
    assert judge(monitor(), gap, coast=TIMEOUT, age=gap - 0.055) is Verdict.STOPPED


@pytest.mark.parametrize('gap', [0.06, 0.1, 0.2, 0.4])
def test_a_sample_that_cannot_tell_yet_waits(gap):
    m = monitor()
    assert m.judge(T0 + gap, T0 - 0.0005, U) is Verdict.WAIT          # from before T0
    # taken while the arm still moved, and the parameter says it may have stopped since:
    # re-primed from that motion, the law would drive an arm at rest
    assert judge(m, gap, coast=TIMEOUT, age=gap - 0.04) is Verdict.WAIT


def test_a_driver_that_holds_longer_than_the_parameter_is_stepped():
    assert judge(monitor(), 0.1, coast=math.inf) is Verdict.STEP
    assert judge(monitor(), 0.3, coast=math.inf) is Verdict.STOPPED   # beyond MAX_GAP
    assert judge(monitor(), 0.3, coast=math.inf, age=0.1) is Verdict.WAIT


def test_a_driver_that_stops_sooner_than_the_parameter_re_primes():
    assert judge(monitor(), 0.04, coast=0.02) is Verdict.STOPPED


def test_a_braking_driver_re_primes_and_a_command_not_yet_arrived_does_not():
    m = monitor()
    braking = tuple(0.4 * v for v in U)
    assert m.judge(T0 + 0.06, T0 + 0.059, braking) is Verdict.STOPPED
    # a ramp: the held command is twice the one before, which the sample still shows
    m = monitor(u=U, u_prev=tuple(0.5 * v for v in U))
    assert m.judge(T0 + 0.004, T0 + 0.003, tuple(0.5 * v for v in U)) is Verdict.STEP


def test_a_slow_arm_is_judged_by_the_parameter():
    slow = tuple(0.9 * stall.SPEED_FLOOR * v / max(map(abs, U)) for v in U)
    m = monitor(u=slow, u_prev=slow)
    assert judge(m, 0.04, coast=0.0, u=slow) is Verdict.STEP
    assert judge(m, 0.06, coast=math.inf, u=slow) is Verdict.STOPPED
    assert judge(m, 0.06, coast=math.inf, u=slow, age=0.02) is Verdict.WAIT
    m.arm_command_timeout = 0.1                                       # a live parameter
    assert judge(m, 0.06, coast=math.inf, u=slow) is Verdict.STEP


@pytest.mark.parametrize('kw, name', [(dict(arm_command_timeout=0.0), 'arm_command_timeout'),
                                      (dict(period=math.nan), 'period'),
                                      (dict(max_gap=-1.0), 'max_gap')])
def test_bad_settings_are_refused_by_name(kw, name):
    args = dict(arm_command_timeout=TIMEOUT, period=H, max_gap=MAX_GAP)
    args.update(kw)
    with pytest.raises(StallError, match=name):
        StallMonitor(**args)


@settings(max_examples=1000, deadline=None)
@given(coast=st.floats(0.0, 0.5), gap=st.floats(0.004, 0.5), age=st.floats(0.0, 0.1),
       timeout=st.floats(0.01, 0.2), scale=st.floats(0.1, 5.0))
def test_never_a_step_over_a_stop_and_never_a_re_prime_from_stale_motion(
        coast, gap, age, timeout, scale):
    """Whatever the driver's real timeout (``coast``), the parameter and the sample's age."""
    u = tuple(scale * v for v in U)
    m = monitor(u=u, u_prev=u, timeout=timeout)
    age = min(age, gap - 1e-6)                    # taken after T0
    verdict = judge(m, gap, coast, age, u)
    shows_stop = (T0 + gap - age) - T0 >= coast      # as judge() computes it
    current = age <= stall.LATE_PERIODS * H
    if shows_stop:
        assert verdict is Verdict.STOPPED         # a stop the sample shows is never stepped
    elif verdict is Verdict.STOPPED:
        assert current                            # primed from motion only if it is now's
    held = (T0 + gap) - T0                         # the gap as the monitor sees it, rounded
    if verdict is Verdict.STEP:
        assert held <= MAX_GAP and (held <= timeout or current)
    if not shows_stop and gap < min(timeout, coast) - 1e-9:
        assert verdict is Verdict.STEP            # within the parameter: today's step-through


@pytest.mark.parametrize('gap', [0.15, 0.2])
def test_an_arm_that_stopped_and_moved_again_re_primes(gap):
    """The held command reached a stopped driver again after the stall (the middleware held
    it): the newest sample shows the arm moving, but it made a fraction of u's displacement.
    Stepping through would chase a path time that ran ahead: the node zeroes the command
    and re-primes from rest."""
    m = monitor()
    now = T0 + gap
    executed = (TIMEOUT + 0.02) / gap          # coasted to the timeout, then 20 ms again
    assert m.judge(now, now - CURRENT, U, executed) is Verdict.RESTARTED
    assert m.judge(now, now - 0.02, U, executed) is Verdict.RESTARTED
    assert m.judge(now, now - CURRENT, ZERO, executed) is Verdict.STOPPED   # at rest again
    assert m.judge(now, now - CURRENT, U, 0.97) is Verdict.STEP     # executed throughout
    assert m.judge(now, now - CURRENT, U, None) is Verdict.STEP     # the joints cannot tell
    assert m.command == U

