"""The freeze metrics of tools/observer.py on hand-made records: no ROS needed."""

import pytest

from adaptive_tracker.tools.observer import (
    errors_at_equal_stamps,
    longest_hold,
    Record,
    velocity_changes,
)

MS = 1_000_000
U, V, Z = (0.7, -0.2), (0.72, -0.2), (0.0, 0.0)


def test_errors_pair_desired_and_measured_poses_by_stamp():
    rec = Record(desired=[(1, (0.0, 0.0)), (2, (1.0, 1.0)), (3, (0.0, 0.0))],
                 pose={1: (0.003, 0.004), 3: (0.0, 0.001)})
    assert errors_at_equal_stamps(rec) == pytest.approx([0.005, 0.001])
    assert errors_at_equal_stamps(rec, 1) == pytest.approx([0.001])


W = (0.69, -0.2)


def changes(s):
    return velocity_changes(s, 0.002, 0.05)


def test_a_change_counts_over_the_time_the_old_command_was_applied():
    # the old value first seen at 1 ms (it arrived after the sample at 0), the new at 5 ms
    s = [(0, W), (1 * MS, U), (3 * MS, U), (5 * MS, V)]
    assert changes(s)[1:] == [(3, pytest.approx(0.02), pytest.approx(0.005))]


def test_a_stop_is_not_listed_and_the_restart_is_judged_as_from_rest():
    s = [(0, U), (1 * MS, U), (30 * MS, Z), (40 * MS, Z), (41 * MS, (0.01, 0.0))]
    assert changes(s) == [(4, pytest.approx(0.01), pytest.approx(0.003))]
    # the plant itself stood still longer than its timeout: the stop happened unseen
    s = [(0, U), (1 * MS, U), (70 * MS, (0.01, 0.0))]
    assert changes(s) == [(2, pytest.approx(0.01), pytest.approx(0.071))]


def test_a_zero_shorter_than_a_period_is_the_timeout_racing_a_late_command():
    s = [(0, U), (1 * MS, U), (30 * MS, U), (30 * MS + 900_000, Z), (31 * MS, V)]
    assert changes(s) == [(4, pytest.approx(0.02), pytest.approx(0.031))]


def test_the_longest_hold_leaves_out_the_freeze_and_the_stops():
    s = [(0, U), (2 * MS, V), (4 * MS, W), (34 * MS, U), (36 * MS, Z), (90 * MS, V),
         (92 * MS, U)]
    assert longest_hold(s) == pytest.approx(0.030)             # W held from 4 to 34 ms
    assert longest_hold(s, skip=(10 * MS, 20 * MS)) == pytest.approx(0.002)


def test_a_command_from_before_a_freeze_applied_late_is_told_from_the_re_prime():
    """tools/freeze.moved_again: stopped at its timeout, the arm moves again on the last
    command sent before the freeze (the middleware delivered it late): that attempt is not
    a measure of the controller; the controller's own first command after it is."""
    from adaptive_tracker.tools.freeze import moved_again
    u, z, ms = (0.5, -0.2), (0.0, 0.0), 1_000_000
    before = [(k * ms, u) for k in range(10)] + [(k * ms, z) for k in range(60, 200)]
    assert moved_again(before + [(200 * ms, u), (201 * ms, u)], u, 10 * ms)
    assert not moved_again(before + [(200 * ms, (0.01, 0.0))], u, 10 * ms)
    assert not moved_again([(k * ms, u) for k in range(300)], u, 10 * ms)    # never stopped


def test_the_plants_burst_after_its_freeze_is_timed_from_the_freeze():
    """tools/freeze.resumed_over_freeze: a plant stopped 30 ms (SIGSTOP at 10 ms) takes the
    commands queued meanwhile in a burst, two old ones at 41 and 42 ms and the newest at 43:
    that change took the freeze's time, not the burst's 2 ms; the changes before and after
    keep theirs."""
    from adaptive_tracker.tools.freeze import resumed_over_freeze
    from adaptive_tracker.tools.observer import velocity_changes
    ms = 1_000_000
    applied = [(0, (0.100,)), (2 * ms, (0.101,)), (4 * ms, (0.102,)), (8 * ms, (0.103,)),
               (41 * ms, (0.104,)), (42 * ms, (0.110,)), (43 * ms, (0.128,)),
               (45 * ms, (0.128,)), (47 * ms, (0.129,))]
    raw = velocity_changes(applied, 0.002, 0.05)
    assert max(du / dt for _, du, dt in raw) == pytest.approx(0.018 / 0.002)   # the burst
    changes = resumed_over_freeze(raw, applied, 10 * ms, 40 * ms, 0.002)
    resumed = [c for c in changes if 40 * ms < applied[c[0]][0] <= 45 * ms]
    assert len(resumed) == 1 and applied[resumed[0][0]][0] == 43 * ms
    assert resumed[0][1] == pytest.approx(0.025) and resumed[0][2] == pytest.approx(0.035)
    later = [c for c in raw if applied[c[0]][0] > 45 * ms]
    assert later and [c for c in changes if applied[c[0]][0] > 45 * ms] == later
    assert [c for c in changes if applied[c[0]][0] < 10 * ms] == \
        [c for c in raw if applied[c[0]][0] < 10 * ms]
