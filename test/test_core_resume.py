"""core/resume.py: after a re-prime, does the arm execute the commands (tracker issue 14)."""

from adaptive_tracker.core.resume import Obeyed, ResumeWatch


def _watch(commands, t0=0.0):
    w = ResumeWatch()
    w.start(t0)
    for t, u in commands:
        w.sent(t, u)
    return w


def test_an_arm_that_moves_with_the_commands_is_obeying_and_ends_the_watch():
    w = _watch([(0.002 * k, (0.01 * k, 0.0)) for k in range(20)])
    assert w.judge(0.01, (0.0, 0.0)) is Obeyed.UNKNOWN       # nothing due yet (DELAY)
    assert w.judge(0.03, (0.05, 0.0)) is Obeyed.YES
    assert not w.watching
    assert w.judge(0.04, (0.0, 0.0)) is Obeyed.UNKNOWN       # the watch is over


def test_an_arm_at_rest_under_due_commands_is_not_obeying():
    w = _watch([(0.002 * k, (0.0, -0.01 * k)) for k in range(20)])
    assert w.judge(0.035, (0.0, 0.0)) is Obeyed.NO
    assert not w.watching


def test_a_lagging_servo_that_follows_within_delay_is_obeying():
    # a first-order 10 Hz loop (tau 16 ms) under a ramp: q_dot(t) ~ u(t - tau)
    w = _watch([(0.002 * k, (0.01 * k,)) for k in range(30)])
    t = 0.05
    assert w.judge(t, (0.01 * (t - 0.016) / 0.002,)) is Obeyed.YES


def test_zero_commands_tell_nothing_and_the_window_ends_the_watch():
    w = _watch([(0.002 * k, (0.0, 0.0)) for k in range(20)])
    assert w.judge(0.1, (0.0, 0.0)) is Obeyed.UNKNOWN and w.watching
    assert w.judge(ResumeWatch.WINDOW + 0.01, (0.0, 0.0)) is Obeyed.UNKNOWN
    assert not w.watching


def test_nothing_is_judged_before_a_start():
    w = ResumeWatch()
    w.sent(0.0, (1.0,))
    assert w.judge(1.0, (0.0,)) is Obeyed.UNKNOWN
