"""The real executables as two processes on the default Fast DDS, in this session's domain.

The ``plant`` and ``controller`` installed by colcon (what ``ros2 run`` starts), each in a
process group of its own, with ``config/paper_setup.yaml``. A recorder node in the test
process measures the loop from the plant's ``ee_pose`` and the controller's
``desired_pose`` (same stamps). Exit within 10 s is asserted; the measured time is printed
(the issue asks for 2 s). The freezes (issue 15) are those of ``tools/freeze.py``.
"""

import io
import math
import os
from pathlib import Path
import signal
import subprocess
import sys

import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.law import LawConfig
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.sim.simulate import smooth_start_acceleration
from adaptive_tracker.tools import demo, freeze, observer

REPO = Path(__file__).resolve().parents[1]
PKG = 'adaptive_tracker'
CIRCLE = make_path('circle')
EXIT_BOUND = 10.0


def _installed_root():
    from ament_index_python.packages import get_package_prefix
    return Path(get_package_prefix(PKG))


def _stale_files(prefix):
    site = prefix / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}' / \
        'site-packages' / PKG
    pairs = [(src, site / src.relative_to(REPO / PKG)) for src in (REPO / PKG).rglob('*.py')]
    pairs += [(src, prefix / 'share' / PKG / 'config' / src.name)
              for src in (REPO / 'config').glob('*.yaml')]
    return [str(src.relative_to(REPO)) for src, dst in pairs
            if not dst.is_file() or dst.read_bytes() != src.read_bytes()]


@pytest.fixture(scope='module')
def installed():
    """The installed package, rebuilt by scripts/bootstrap if it is older than the tree."""
    try:
        prefix = _installed_root()
    except Exception as err:   # not on AMENT_PREFIX_PATH: env.sh not sourced
        pytest.fail(f'adaptive_tracker is not installed ({err}); run `bash scripts/bootstrap` '
                    'and `source scripts/env.sh`')
    stale = _stale_files(prefix)
    if stale:
        print(f'installed package older than the tree ({", ".join(stale)}): bootstrapping')
        proc = subprocess.run(['bash', str(REPO / 'scripts' / 'bootstrap')], cwd=REPO,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        stale = _stale_files(prefix)
    assert not stale, f'install/ still differs from the tree: {stale}'
    for exe in ('plant', 'controller'):
        cmd = demo.node_command(exe)
        assert cmd == [str(prefix / 'lib' / PKG / exe)], cmd
    return prefix


def _loop(tmp_path, namespace=''):
    domain = int(os.environ['ROS_DOMAIN_ID'])
    rec = observer.Recorder.standalone(domain, name='process_test_recorder',
                                       namespace=namespace)
    procs = []
    try:
        demo.start_loop(rec, demo.find_params_file('paper_setup.yaml'), domain, tmp_path,
                        procs, exclusive=False, namespace=namespace)
        yield rec, {p.name: p for p in procs}
    except demo.LoopError as err:
        pytest.fail(f'{err}\n' + '\n'.join(f'--- {p.name} ---\n{p.tail()}' for p in procs))
    finally:
        for p in procs:
            p.stop(signal.SIGINT, EXIT_BOUND)
            p.kill()
        rec.close()


@pytest.fixture
def loop(installed, tmp_path):
    """Controller (disabled) and plant running; yields (recorder, {name: process})."""
    yield from _loop(tmp_path)


@pytest.fixture
def private_loop(installed, tmp_path):
    """As ``loop``, in a namespace of its own: over a minute of tracking, another session's
    loop that happens to share the ROS domain must not cross-talk with this one."""
    yield from _loop(tmp_path, f'/freeze_{os.getpid()}')


def _stop(proc, sig):
    code, seconds = proc.stop(sig, EXIT_BOUND)
    print(f'{proc.name}: {signal.Signals(sig).name} -> exit {code} in {seconds:.3f} s')
    assert code == 0, f'{proc.name} exit code {code}\n{proc.tail()}'
    assert seconds < EXIT_BOUND


def test_processes_track_below_1mm_and_stop_on_sigint(loop):
    rec, procs = loop
    rec.timer = observer.PathTimer(CIRCLE)
    assert rec.call_enable(True, 30.0)
    assert rec.spin_until(lambda: rec.path_time() >= 1.25 * CIRCLE.period, 60.0), \
        procs['controller'].tail()
    m = observer.live_metrics(rec.record, CIRCLE, params.PAPER_Q_INI, params.PAPER_A_TRUE, 1)
    print(f'two processes: max |e| {m["max_e"] * 1e3:.3f} mm, after T '
          f'{m["max_e_after"] * 1e3:.3f} mm, RMS {m["rms_e"] * 1e3:.3f} mm over '
          f'{m["samples"]} steps; |a_hat - a| {m["a_err"]:.4f} m')
    for name, (_, message, values) in rec.record.diagnostics.items():
        print(f'  {name}: {message}; ' + ', '.join(
            f'{k}={v}' for k, v in values.items() if not k.startswith(('rejected', 'ignored'))))
    assert m['max_e_after'] < 1e-3
    assert m['samples'] > 0.5 * 500 * 1.25 * CIRCLE.period     # most steps were seen
    assert any(rec.record.command)
    _stop(procs['controller'], signal.SIGINT)
    assert rec.spin_until(lambda: not any(rec.record.command), 10.0), rec.record.command
    _stop(procs['plant'], signal.SIGINT)
    assert 'sent a zero command' in procs['controller'].tail()


def test_processes_stop_on_sigterm(loop):
    rec, procs = loop
    assert rec.call_enable(True, 30.0)
    assert rec.spin_until(lambda: any(rec.record.command), 30.0)
    _stop(procs['controller'], signal.SIGTERM)
    assert rec.spin_until(lambda: not any(rec.record.command), 10.0), rec.record.command
    _stop(procs['plant'], signal.SIGTERM)


def test_main_job_live_loop_agrees_with_offline_simulator(installed, tmp_path):
    out = io.StringIO()
    code = demo.run_demo('circle', 3, int(os.environ['ROS_DOMAIN_ID']), tmp_path, 120.0,
                         out=out, exclusive=False)
    print(out.getvalue())
    assert code == 0, out.getvalue()
    assert 'Live loop (two processes over DDS) vs offline simulator' in out.getvalue()


def test_killed_controller_stops_the_plant(loop):
    """SIGKILL: no zero command is sent; the plant's command timeout stops the arm."""
    rec, procs = loop
    assert rec.call_enable(True, 30.0)
    r = rec.record
    rec.timer = observer.PathTimer(CIRCLE)
    assert rec.spin_until(lambda: rec.path_time() > 1.0, 30.0)
    assert any(r.joint_velocity)
    procs['controller'].send(signal.SIGKILL)
    assert rec.spin_until(lambda: r.joint_velocity == (0.0,) * 4, 10.0), r.joint_velocity
    q_stopped = r.joints[max(r.joints)]
    n = len(r.joints)
    assert rec.spin_until(lambda: len(r.joints) > n + 100, 10.0)
    assert r.joints[max(r.joints)] == q_stopped                  # the arm stands still
    assert math.dist(q_stopped, params.PAPER_Q_INI) > 0.1         # it had moved
    _stop(procs['plant'], signal.SIGINT)


def test_frozen_controller_plant_or_both_do_not_lurch(private_loop):
    """Issue 15: SIGSTOP for 30-400 ms of the controller, the plant, and both, while tracking.

    One freeze a period, at 0.3 T (tools/freeze.py says why), measured over 0.75 s of path
    time after it: |ee_pose - desired_pose| at equal stamps <= 1 mm, no applied velocity or
    command above max_joint_velocity, and no change of the applied velocity larger than the
    smooth start's acceleration allows over the time it took. Waits are on the path time;
    nothing asserts wall-clock time.
    """
    rec, procs = private_loop
    rec.timer = observer.PathTimer(CIRCLE)
    assert rec.call_enable(True, 30.0, f'{rec.node.get_namespace()}/adaptive_tracker')
    assert rec.spin_until(lambda: rec.path_time() > 0.0, 60.0), procs['controller'].tail()
    vmax = LawConfig().max_joint_velocity
    a_max = smooth_start_acceleration(config=LawConfig(), rate_hz=500.0)
    results = freeze.run_freezes(rec, procs, freeze.cases(), a_max, 1.0 / 500.0)
    rec.spin_until(lambda: False, 1.2)                    # one more diagnostics message
    print(freeze.format_results(results, a_max, 1.0 / 500.0))
    print(freeze.diagnostics_line(rec))
    measured = {}
    for r in results:                                     # the last attempt of each case
        measured[r.target, r.seconds] = r
    for r in measured.values():
        case = f'{r.target} frozen {r.frozen * 1e3:.0f} ms'
        assert not r.disturbed, f'{case}: the machine stalled the loop in every attempt too'
        assert r.samples > 50, case
        assert r.max_error <= 1e-3, case
        assert max(r.max_applied, r.max_command) <= vmax, case
        assert r.accel_ratio < 1.0, case
    assert all(p.popen.poll() is None for p in procs.values())

