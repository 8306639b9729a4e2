"""Issue 14 (tracker): the soak, plant restarts (tools/soak.py, tools/restarts.py).

The live tests run the installed executables as in test_processes.py, each loop in a
namespace of its own. Their waits are on conditions with generous deadlines; the bounds are
the tools' own (stated in their docstrings and docs/reliability.md).
"""

import math
import os
import subprocess
import sys
import threading
import time
import warnings

import pytest
from test_processes import installed  # noqa: F401  (fixture: install/ up to date)

from adaptive_tracker.core.law import LawConfig
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.sim.simulate import smooth_start_acceleration
from adaptive_tracker.tools import demo, observer, restarts, soak, storm


# ----------------------------------------------------------------------- offline
def test_fit_slope_recovers_a_line_and_needs_two_points():
    ts = [0.0, 10.0, 20.0, 30.0]
    assert soak.fit_slope(ts, [1.0 + 0.5 * t for t in ts]) == pytest.approx(0.5)
    assert math.isnan(soak.fit_slope([1.0], [2.0]))


def test_proc_sample_reads_this_process_and_none_for_a_gone_one():
    s = soak.proc_sample(os.getpid())
    assert s['rss_mb'] > 1.0 and s['fds'] >= 3
    assert soak.proc_sample(2 ** 22 + 12345) is None


def _rows(p95s, late=0, gap=0.0):
    return [{'period': k + 1, 'max_e': 2 * v, 'p95_e': v, 'samples': 1600, 'max_u': 1.0,
             'max_du': 0.01, 'late_ticks': late, 'stale_events': 0, 'max_gap_ms': gap,
             'stalled_stale': 0} for k, v in enumerate(p95s)]


def _samples(growth_mb_per_s, fds=(18, 18)):
    return [{'t': t, 'plant': {'rss_mb': 100.0 + growth_mb_per_s * t,
                               'fds': fds[0] if t < 30 else fds[1]}}
            for t in range(0, 61, 5)]


def test_judge_passes_a_flat_loop_and_fails_growth_fds_and_error():
    T = 3.0
    ok = soak.judge(_rows([1e-3, 5e-4] + [1e-4] * 10), _samples(0.0), T, 6.0, ['plant'])
    assert all(c for c, _ in ok['checks']), ok['checks']
    assert ok['first_period'] == 3        # the first whole period after a 6 s warm-up
    leak = soak.judge(_rows([1e-4] * 12), _samples(0.1), T, 6.0, ['plant'])   # 360 MB/h
    assert not leak['checks'][0][0] and 'MB/h' in leak['checks'][0][1]
    fds = soak.judge(_rows([1e-4] * 12), _samples(0.0, (18, 19)), T, 6.0, ['plant'])
    assert not fds['checks'][1][0]
    worse = soak.judge(_rows([1e-4] * 8 + [1.6e-4] + [1e-4] * 3), _samples(0.0), T, 6.0,
                       ['plant'])
    assert not worse['checks'][2][0] and 'worst 0.1600 mm' in worse['checks'][2][1]
    # at micrometres the ratio applies to the live loop's noise floor, not to the noise
    fine = soak.judge(_rows([1e-3] + [6e-6] * 7 + [1.2e-5] + [6e-6] * 3), _samples(0.0), T,
                      6.0, ['plant'])
    assert fine['checks'][2][0], fine['checks'][2]
    drift = soak.judge(_rows([1e-3] + [6e-6] * 7 + [6e-5] + [6e-6] * 3), _samples(0.0), T,
                       6.0, ['plant'])
    assert not drift['checks'][2][0]


def test_judge_sets_disturbed_periods_aside_but_not_most_of_them():
    T = 3.0
    rows = _rows([1e-4] * 12)
    rows[5].update(p95_e=1e-3, max_gap_ms=45.0)          # a machine stall: set aside
    res = soak.judge(rows, _samples(0.0), T, 6.0, ['plant'])
    # with the RECOVERY_PERIODS after it
    assert all(c for c, _ in res['checks']) and res['periods_calm'] == 9 - soak.RECOVERY_PERIODS
    busy = soak.judge(_rows([1e-4] * 12, late=500), _samples(0.0), T, 6.0, ['plant'])
    assert not all(c for c, _ in busy['checks'])


def test_a_plant_stall_disturbs_a_period_and_stale_events_need_a_measured_cause():
    T = 3.0
    rows = _rows([1e-4] * 30)
    rows[16].update(p95_e=1e-3, plant_gap_ms=60.0)        # the plant stood still
    rows[2].update(p95_e=1e-3, window_gap_ms=40.0)        # reported in the next period
    res = soak.judge(rows, _samples(0.0), T, 6.0, ['plant'])
    assert rows[2]['disturbed'] and rows[16]['disturbed'] and not rows[29]['disturbed']
    assert res['periods_calm'] == 28 - 2 - 2 * soak.RECOVERY_PERIODS
    assert all(c for c, _ in res['checks'])
    counted = {'stale_events': 5, 'stale_during_stalls': 3, 'stale_while_starved': 2}
    ok, text = soak.stale_check(counted)
    assert ok and '0 unexplained' in text
    ok, text = soak.stale_check({**counted, 'stale_events': 6})
    assert not ok and '1 unexplained' in text


def test_on_a_fast_path_a_shorter_gap_disturbs_a_period(tmp_path):
    # the paper's circle: 0.2 m at 2 rad/s, |x_d''| = 0.8 m/s^2; a coast of delta leaves
    # about 0.4 delta^2, the bound's floor (0.045 mm) at 10.6 ms
    accel = soak.path_acceleration(make_path('circle'))
    assert accel == pytest.approx(0.8, rel=1e-6)
    # a run's own copy of its parameters, namespaced, gives the same (soak --judge of an
    # older soak.json); a faster circle a higher one
    config = demo.find_params_file(soak.PARAMS_FILE)
    assert soak.params_file_acceleration(config) == accel
    text = config.read_text().replace('\nadaptive_tracker:', '\n/soak_1/adaptive_tracker:')
    text = text.replace('path_omega: 2.0', 'path_omega: 3.0')
    assert '/soak_1/adaptive_tracker:' in text and 'path_omega: 3.0' in text
    copy = tmp_path / soak.PARAMS_FILE
    copy.write_text(text)
    assert soak.params_file_acceleration(copy) == pytest.approx(0.2 * 3.0 ** 2, rel=1e-6)
    gap = soak.disturbing_gap_ms(accel)
    assert 0.5 * accel * (gap * 1e-3) ** 2 == pytest.approx(soak.ERROR_RATIO * soak.ERROR_FLOOR)
    assert soak.disturbing_gap_ms(None) == soak.disturbing_gap_ms(1e-3) == soak.DISTURBED_GAP_MS
    rows = _rows([1e-5] * 12)
    rows[7].update(p95_e=4.6e-5, window_gap_ms=14.8)     # the 30-minute run's period 77
    res = soak.judge([dict(r) for r in rows], _samples(0.0), 3.0, 6.0, ['plant'], None, accel)
    assert all(c for c, _ in res['checks']) and res['rows'][7]['disturbed']
    slow = soak.judge([dict(r) for r in rows], _samples(0.0), 3.0, 6.0, ['plant'])
    assert not slow['rows'][7]['disturbed'] and not slow['checks'][2][0]


def test_the_transient_after_a_disturbance_is_set_aside_for_a_stated_window_only():
    T, w = 3.0, soak.RECOVERY_PERIODS
    rows = _rows([1e-4] * (12 + w))
    rows[4].update(stops=1)          # the controller stopped and re-primed the arm
    for r in rows[5:5 + w]:
        r['p95_e'] = 4e-4            # its transient, decaying within the window
    res = soak.judge(rows, _samples(0.0), T, 6.0, ['plant'])
    assert rows[4]['disturbed'] and all(r['recovering'] for r in rows[5:5 + w])
    assert all(c for c, _ in res['checks']), res['checks']
    assert f'{w} of them above the bound, at most {w} in a row' in res['recovery']
    rows[5 + w]['p95_e'] = 4e-4      # one period longer: judged, and failed
    res = soak.judge(rows, _samples(0.0), T, 6.0, ['plant'])
    assert not rows[5 + w]['recovering'] and not res['checks'][2][0]


def test_stalls_measures_the_error_the_command_change_and_the_arms_step_after_a_stall():
    from adaptive_tracker.tools import stalls
    from adaptive_tracker.tools.observer import Record
    ms = 1_000_000
    r = Record()
    for k in range(10):                       # x_d and the pose, 1 mm apart at stamp 5
        r.desired.append((k * 2 * ms, (0.0, 0.0, 0.0)))
        r.pose[k * 2 * ms] = (0.001 if k == 5 else 0.0, 0.0, 0.0)
    r.commands = [(1, (0.5, 0.0)), (2, (0.6, 0.0)), (3, (0.0, 0.0)), (4, (0.7, 0.1))]
    r.velocities = [(0, (0.5, 0.0)), (ms, (0.0, 0.0)), (2 * ms, (0.74, 0.0))]
    out = stalls.measure(r, 0)
    assert out['max_e_mm'] == pytest.approx(1.0)
    # the stop is not a change; the step back from it is
    assert out['max_command_change'] == pytest.approx(0.7)
    assert out['max_arm_step'] == pytest.approx(0.74)
    assert 'worst' in stalls.format_results([{'held_ms': 40.0, **out}])


def test_thread_waits_are_the_kernels_run_queue_times_of_each_thread():
    before = soak.thread_waits(os.getpid())
    assert threading.get_native_id() in before and all(w >= 0 for w in before.values())
    sum(range(10 ** 6))                                   # run a little: waits only grow
    after = soak.thread_waits(os.getpid())
    assert soak.longest_wait_ms(before, after) >= 0.0
    assert soak.thread_waits(2 ** 22 + 12345) == {}


def test_set_realtime_priority_sets_every_thread_or_none():
    from adaptive_tracker.nodes.support import set_realtime_priority
    child = subprocess.Popen([sys.executable, '-c', 'import threading, time; '
                              'threading.Thread(target=time.sleep, args=(60,)).start(); '
                              'time.sleep(60)'])
    try:
        deadline = time.monotonic() + 30.0
        while len(os.listdir(f'/proc/{child.pid}/task')) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        tids = [int(t) for t in os.listdir(f'/proc/{child.pid}/task')]
        with pytest.raises(OSError):            # out of range: refused, nothing left changed
            set_realtime_priority(100, child.pid)
        assert {os.sched_getscheduler(t) for t in tids} == {os.SCHED_OTHER}
        try:
            n = set_realtime_priority(10, child.pid)
        except PermissionError:
            pytest.skip('no CAP_SYS_NICE here: SCHED_FIFO is refused (the nodes warn)')
        assert n == len(tids)
        assert {os.sched_getscheduler(t) for t in tids} == {os.SCHED_FIFO}
        assert {os.sched_getparam(t).sched_priority for t in tids} == {10}
    finally:
        child.kill()
        child.wait()


def test_a_refused_realtime_priority_warns_how_to_fix_it_and_keeps_the_normal_scheduler():
    from types import SimpleNamespace

    from adaptive_tracker.nodes.support import apply_realtime_priority
    said = []
    logger = SimpleNamespace(warning=said.append, info=said.append)

    def node(priority):
        return SimpleNamespace(has_parameter=lambda name: True, get_logger=lambda: logger,
                               get_parameter=lambda name: SimpleNamespace(value=priority))
    assert apply_realtime_priority(node(0)) == 'SCHED_OTHER' and not said
    # 100 is refused by the kernel as EPERM would be (the table stops it at 99)
    assert apply_realtime_priority(node(100)) == 'SCHED_OTHER (realtime_priority refused)'
    assert 'rtprio' in said[-1] and 'realtime_priority 0' in said[-1]
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_run_tool_returns_the_body_code_and_reports_a_loop_error(capfd):
    domain = int(os.environ['ROS_DOMAIN_ID'])
    seen = []

    def ok(rec, procs, domain, namespace, log_dir):
        seen.append((namespace, log_dir.is_dir(), procs))
        return 3
    assert demo.run_tool('probe', domain, ok) == 3
    assert seen == [(f'/probe_{os.getpid()}', True, [])]

    def fails(rec, procs, domain, namespace, log_dir):
        raise demo.LoopError('the loop did not start')
    assert demo.run_tool('probe', domain, fails) == 1
    assert 'probe: the loop did not start' in capfd.readouterr().err


# -------------------------------------------------------------------------- live
def test_soak_60_s_memory_fds_error_and_stale_bounds(installed, tmp_path):  # noqa: F811
    """The CI version of ``soak --minutes 30``: 60 s of tracking, the same criteria.

    The error criterion alone gets one more run: before the gap threshold came from the
    path, 1-4 calm periods of 425-524 in the 30-minute runs went over the bound (stalls of
    10-20 ms, docs/reliability.md), a 1-in-20 event for this run's ~14; a drift of a_hat
    fails both runs. A run the machine disturbed in more than half its periods cannot judge
    the error: then it warns, having asserted everything else.
    """
    domain = int(os.environ['ROS_DOMAIN_ID'])
    for attempt in range(2):
        out = tmp_path / f'run{attempt}'
        result = soak.run_soak(60.0, domain, out, sample_every=5.0, say=print)
        print(soak.format_table(result))
        assert (out / 'soak.png').stat().st_size > 10_000
        failed = [text for ok, text in result['checks'] if not ok]
        # the error's two checks; the others (memory, fds, stale events, exits) must pass
        error = [text for text in failed if 'p95 |e|' in text or 'too loaded' in text]
        assert len(error) == len(failed), failed
        if not error:
            break
        print(f'soak attempt {attempt + 1}: the error criterion failed ({error}); once more')
    n, calm = result['periods_after_warmup'], result['periods_calm']
    if calm < 0.5 * n:
        warnings.warn(f'the machine disturbed {n - calm} of {n} periods in both runs (late '
                      f'ticks, stalls; load {result["load_average"]}): too loaded to judge '
                      'the error; memory, fds, stale events and exits were judged', stacklevel=1)
    else:
        assert not error, error
    # both nodes took realtime_priority (as root; otherwise they warned and kept SCHED_OTHER)
    fifo = f'SCHED_FIFO {soak.REALTIME_PRIORITY}'
    sched = result['scheduler']
    assert sched['controller'] == sched['plant'] and sched['plant'] in (
        (fifo,) if os.geteuid() == 0 else (fifo, 'SCHED_OTHER (realtime_priority refused)'))
    assert 0.0 < result['max_step'] < 5.0     # the plant reported the arm's velocity steps


def test_plant_killed_three_times_controller_stops_and_resumes_within_limits(
        installed, tmp_path):  # noqa: F811
    """SIGKILL the plant 3 times (the last restart from q0 moved 0.1 rad a joint).

    The controller must send zeros and count a stale event, resume on the new plant with
    no call, never command above max_joint_velocity, and change the applied velocity by no
    more per tick than a smooth start's peak acceleration allows (what freeze judges), also
    from the moved q: the approach (issue 11) takes the arm back to the path.
    """
    domain = int(os.environ['ROS_DOMAIN_ID'])
    namespace = f'/restarts_{os.getpid()}'
    rec = observer.Recorder.standalone(domain, name='restart_test', namespace=namespace)
    procs = []
    a_max = smooth_start_acceleration(config=LawConfig(), rate_hz=500.0)
    limit = LawConfig().max_joint_velocity
    try:
        pf = restarts.start(rec, domain, tmp_path, procs, namespace)
        results = restarts.run_restarts(rec, procs, pf, domain, tmp_path, namespace, a_max,
                                        kills=3)
    except demo.LoopError as err:
        pytest.fail(f'{err}\n{demo.node_tails(procs)}')
    finally:
        demo.stop_nodes(procs)
        rec.close()
    print(restarts.format_results(results, a_max, limit))
    assert len(results) == 3
    for x in results:
        assert x.zeros_after_kill and x.stale_counted, x
        assert x.max_command <= limit + 1e-9, x
    for x in results[:2]:                 # the driver comes back where the arm stands
        assert x.accel_ratio <= 1.0, x
        assert x.final_error < 1e-3, x
    moved = results[2]                    # the arm moved 0.1 rad a joint meanwhile
    assert moved.final_error < 5e-3, moved
    assert moved.accel_ratio <= 1.0, moved   # approached (issue 11), not jumped to


def test_parameter_storm_refuses_every_invalid_value_and_keeps_tracking(
        installed, tmp_path):  # noqa: F811
    """The CI version of ``storm --seconds 60``: 8 s at 50 Hz, seed 1."""
    domain = int(os.environ['ROS_DOMAIN_ID'])
    namespace = f'/storm_{os.getpid()}'
    rec = observer.Recorder.standalone(domain, name='storm_test', namespace=namespace)
    procs = []
    try:
        restarts.start(rec, domain, tmp_path, procs, namespace)
        res = storm.run_storm(rec, f'{namespace}/adaptive_tracker', 8.0, 50.0, seed=1)
    except demo.LoopError as err:
        pytest.fail(f'{err}\n{demo.node_tails(procs)}')
    finally:
        demo.stop_nodes(procs)
        rec.close()
    print(storm.format_result(res))
    results = storm.checks(res, LawConfig().max_joint_velocity)
    for ok, text in results:
        print(f'[{"ok" if ok else "FAIL"}] {text}')
    assert res.sent >= 300 and res.accepted > 50 and res.refused > 150
    assert all(ok for ok, _ in results), [t for ok, t in results if not ok]


def test_storm_expectations_follow_the_table_and_the_stability_check():
    accepted = {'k1': 50.0, 'k2': 10.0, 'k3': 50.0, 'gamma': 10.0, 'k_max': 10.0, 'lam': 40.0}
    assert storm.expected('k1', 60, accepted) is None                  # an integer is fine
    assert 'finite' in storm.expected('k1', math.nan, accepted)
    assert storm.expected('k1', 'x', accepted)
    assert storm.expected('k1', True, accepted)
    assert storm.expected('lam', -1.0, accepted)
    assert 'unstable' in storm.expected('k_max', 1000.0, accepted)     # K_max h = 2
    assert storm.expected('k_max', 990.0, accepted) is None
