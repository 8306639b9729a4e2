"""The real executables as two processes on the default Fast DDS, in this session's domain.

The ``plant`` and ``controller`` installed by colcon (what ``ros2 run`` starts), each in a
process group of its own, with ``config/paper_setup.yaml``. A recorder node in the test
process measures the loop from the plant's ``ee_pose`` and the controller's
``desired_pose`` (same stamps). Exit within 10 s is asserted; the measured time is printed
(the issue asks for 2 s). The freezes (issue 15) are those of ``tools/freeze.py``.
"""

import contextlib
import io
import math
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import textwrap

import pytest

from adaptive_tracker.core import params
from adaptive_tracker.core.law import LawConfig
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.sim.simulate import smooth_start_acceleration
from adaptive_tracker.tools import analyze, demo, freeze, intrusion, observer
from rosutil import install_differences

REPO = Path(__file__).resolve().parents[1]
PKG = 'adaptive_tracker'
CIRCLE = make_path('circle')
EXIT_BOUND = 10.0
#: ADAPTIVE_TRACKER_LONG_TESTS=1: the freeze test's long version (every case of
#: tools/freeze.py); CI runs the short one, with the same bounds.
LONG_TESTS = os.environ.get('ADAPTIVE_TRACKER_LONG_TESTS', '') not in ('', '0')
#: The controller of a test that is not about the one-commander rule commands once enabled:
#: its session's domain holds no other commander (the live pass runs one test at a time), so
#: command_claim_wait (4 s after configure in paper_setup.yaml) would only delay its first
#: command (by 1.7 s after the loop came up). The rule's tests keep the file's wait.
NO_CLAIM = ('-p', 'command_claim_wait:=0.0')


def _no_claim_overlay(tmp_path):
    """A controller overlay for the demo (its --params): NO_CLAIM as a parameter file."""
    overlay = tmp_path / 'no_claim_wait.yaml'
    overlay.write_text('adaptive_tracker:\n  ros__parameters:\n    command_claim_wait: 0.0\n')
    return overlay


def _installed_root():
    from ament_index_python.packages import get_package_prefix
    return Path(get_package_prefix(PKG))


def _stale_files(prefix):
    return install_differences(REPO, prefix, PKG)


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
                        procs, exclusive=False, namespace=namespace, controller_args=NO_CLAIM)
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
    assert rec.spin_until(lambda: any(rec.record.command or ()), 30.0)
    _stop(procs['controller'], signal.SIGTERM)
    assert rec.spin_until(lambda: not any(rec.record.command), 10.0), rec.record.command
    _stop(procs['plant'], signal.SIGTERM)


def test_a_tool_killed_with_sigterm_stops_its_nodes_frozen_ones_too(installed, tmp_path):
    """A live tool's nodes run in process groups of their own: SIGTERM to the tool (a CI
    runner's cancel, ``kill``) used to end it at once and leave them running, one frozen by
    the freeze tool for good. Now its finally blocks stop them."""
    script = tmp_path / 'tool.py'
    script.write_text(textwrap.dedent(f"""
        import signal, sys, time
        from pathlib import Path
        from adaptive_tracker.tools import demo
        procs = [demo.start_node('plant', demo.find_params_file('paper_setup.yaml'),
                                 {int(os.environ['ROS_DOMAIN_ID'])}, Path({str(tmp_path)!r}))]
        try:
            procs[0].send(signal.SIGSTOP)          # as the freeze tool holds a node
            print(procs[0].popen.pid, flush=True)
            time.sleep(120)
        finally:
            demo.stop_nodes(procs)
            print('stopped', flush=True)
    """))
    tool = subprocess.Popen([sys.executable, str(script)], cwd=REPO, stdout=subprocess.PIPE,
                            text=True)
    node = None
    try:
        node = int(tool.stdout.readline())
        os.kill(node, 0)                            # the node runs (frozen)
        tool.send_signal(signal.SIGTERM)
        assert tool.wait(60) == 128 + signal.SIGTERM
        assert tool.stdout.read().strip() == 'stopped'
        with pytest.raises(ProcessLookupError):     # gone (and reaped by the tool)
            os.kill(node, 0)
    finally:
        if tool.poll() is None:
            tool.kill()
        with contextlib.suppress(ProcessLookupError, TypeError):   # (a failed run's node)
            os.killpg(node, signal.SIGKILL)


def test_main_job_live_loop_agrees_with_offline_simulator(installed, tmp_path):
    out = io.StringIO()
    code = demo.run_demo('circle', 3, int(os.environ['ROS_DOMAIN_ID']), tmp_path, 120.0,
                         out=out, exclusive=False)
    print(out.getvalue())
    assert code == 0, out.getvalue()
    assert 'Live loop (two processes over DDS) vs offline simulator' in out.getvalue()


def test_a_30_hz_camera_with_30_ms_latency_closes_the_loop(installed, tmp_path):
    """Issue 24: the plant's ee_pose from the camera preset; the true tip within 1 mm after T.

    Before the tip filter the same run ended 268 mm off the path, or stopped commanding while
    saying 'tracking'. The demo checks its own criteria (code 0) and judges the true tip
    (ee_pose_true), never the camera's noisy pose.
    """
    out = io.StringIO()
    code = demo.run_demo('circle', 3, int(os.environ['ROS_DOMAIN_ID']), tmp_path, 120.0,
                         out=out, exclusive=False, sensor='camera',
                         overlay=_no_claim_overlay(tmp_path))
    text = out.getvalue()
    print(text)
    assert code == 0, text
    assert 'sensor camera: the true tip against x_d' in text
    assert 'controller diagnostics: tracking' in text


def _first_column(text):
    """{row label: first value} of a table printed by demo.format_table."""
    labels = {f'{label} [{unit}]' for _, label, unit, _ in demo.ROWS} | {
        f'|q({n}T) - q_ini| [rad]' for n in (1, 2, 3)} | {'|a_hat - a| [m]'}
    return {line[:22].strip(): float(line[22:].split()[0]) for line in text.splitlines()
            if line[:22].strip() in labels}


def test_main_job_records_the_run_and_analyze_prints_its_table(installed, tmp_path):
    """Two periods with --record: the recorder process, then analyze on its file."""
    out = io.StringIO()
    demo.run_demo('circle', 2, int(os.environ['ROS_DOMAIN_ID']), tmp_path, 120.0, out=out,
                  exclusive=False, record_dir=tmp_path / 'rec',
                  overlay=_no_claim_overlay(tmp_path))
    text = out.getvalue()
    print(text)        # tracking is not asserted here: the test above does, without recorder
    assert '[ok] recorder exits with code 0 on SIGINT and finishes' in text
    assert (tmp_path / 'run.png').stat().st_size > 10_000
    recording, = (tmp_path / 'rec').glob('*.mcap')
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert analyze.main([str(recording), '--periods', '2']) == 0
    print(printed.getvalue())
    live, recorded = _first_column(text), _first_column(printed.getvalue())
    assert len(live) == 9 and set(live) == set(recorded)
    assert recording.with_suffix('.png').stat().st_size > 10_000
    # Both tables come from the samples their subscriber received. The plant publishes
    # reliable keep-last-1, so a subscriber stalled for n ms misses about n poses: on loaded
    # machines the demo's observer once matched 2474 samples and the recorder 2967, and the
    # recorder once 2857 of the demo's 3224 (CI, stop 33). The tables can only agree when the
    # data do (analyze itself is checked exactly in-process); otherwise the recording must
    # still hold most of the run: a recorder that keeps up with nothing fails here.
    n_live, n_rec = (int(re.search(r'(\d+) controller steps matched', t).group(1))
                     for t in (text, printed.getvalue()))
    if abs(n_live - n_rec) > 0.02 * n_live:
        print(f'tables not compared: the demo matched {n_live} samples, the recording {n_rec}')
        assert n_rec >= 0.5 * n_live
        return
    for label, v in live.items():
        if math.isnan(v):                   # |q(3T) - q_ini| of two periods
            assert math.isnan(recorded[label]), label
        else:
            assert abs(recorded[label] - v) <= 0.05 * abs(v), (label, v, recorded[label])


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


# ------------------------------------------------------------------ one commander
VMAX = (5.0,) * 4          # the intruder's max-velocity command: max_joint_velocity, all joints
NOISE_FLOOR = 25e-6        # m: median |e| of the live loop undisturbed, at most (see below)
STALLED = 0.02             # s: a gap between error samples this long is a stall of the loop


def test_a_second_commander_is_ignored_named_and_gets_the_arm_only_by_the_rule(
        installed, tmp_path):
    """Issue 18: a third process sends 5 rad/s on every joint at 200 Hz for 2 s, then random
    commands for 1.15 s (together one period of the circle), then 5 rad/s until the end;
    then the real controller is killed."""
    from diagnostic_msgs.msg import DiagnosticStatus

    run = intrusion.Intrusion(int(os.environ['ROS_DOMAIN_ID']), tmp_path,
                              [('max', 2.0), ('random', 1.15), ('max', 0.0)])
    try:
        run.start(exclusive=False)
        windows = run.intrude(2 * CIRCLE.period)
        print(intrusion.format_windows(windows))
        rec, r = run.rec, run.rec.record
        foreign = run.intruder_commands()
        t_from = windows[0].spans[0][0]
        # Nothing the intruder sent ever moved the arm: no applied velocity is one of its.
        assert not any(v in foreign for t, v in r.velocities if t >= t_from)
        for w in windows:
            # the 170 mm case: <= 1 mm; a stall of the machine in the window (the
            # arm coasts, its command lapses, it restarts: 0.15-2 mm, tools/stalls.py) is
            # allowed 5 mm, still far from what the intruder's commands would do
            stalled = w.max_gap > STALLED
            assert w.max_e < (5e-3 if stalled else 1e-3), w
        # Tracking against the undisturbed period before, over the same path phases (all of
        # them: the phases together last one period), by the median: single late ticks of a
        # loaded machine set the max, and they are not the intruder's doing (see above).
        # Within 1.1x, or at the noise floor: the median of an undisturbed period is 3-25 um
        # on the 2-vCPU VM and varied up to 2x between periods and runs with no intruder
        # (README, Deployment and security), so 1.1x of it alone would test the machine.
        together = windows[-1]
        assert together.name == 'all phases'
        assert together.median_e <= max(1.1 * together.earlier_median_e, NOISE_FLOOR), together
        assert rec.spin_until(lambda: any(
            level == DiagnosticStatus.ERROR and 'from untagged /intruder' in message
            for level, message, _ in run.plant_status), 10.0), run.plant_status
        counted = [int(v['not_commander.untagged /intruder']) for _, _, v in run.plant_status
                   if 'not_commander.untagged /intruder' in v]
        assert counted and counted[-1] > 0
        assert not any(v.get('commander', '').startswith('untagged') for _, _, v in
                       run.plant_status)                # the controller kept the arm

        # Kill the real controller (no last command): the arm stops within command_timeout,
        # stands still, and only then does the intruder get it.
        n = len(r.velocities)
        run.procs['controller'].send(signal.SIGKILL)
        assert rec.spin_until(lambda: any(v == VMAX for _, v in r.velocities[n:]),
                              30.0), 'the intruder never got the arm'
        vel = dict(r.velocities)
        stamps = sorted(vel)
        h = next(t for t in stamps[n:] if vel[t] == VMAX)          # handover
        c = max(t for t in stamps if t < h and any(vel[t]))        # last command
        rest = [t for t in stamps if c < t < h]
        assert rest and all(not any(vel[t]) for t in rest)          # stood still
        assert all(r.joints[t] == r.joints[rest[0]] for t in rest)
        v_c = vel[c]
        assert v_c not in foreign                              # the controller's last command
        f = c                      # first sample of the run the last command drove
        while stamps.index(f) > 0 and vel[stamps[stamps.index(f) - 1]] == v_c:
            f = stamps[stamps.index(f) - 1]
        # Exact whatever the machine's load: q_dot = u, so distance / speed is how long the
        # last command acted from its first sample on (the plant cuts it at the timeout).
        acted = math.dist(r.joints[rest[0]], r.joints[f]) / math.hypot(*v_c)
        timeout = params.spec(params.PLANT_PARAMS, 'command_timeout').default
        print(f'killed controller: its last command acted {acted * 1e3:.2f} ms from its first '
              f'sample (command_timeout {timeout * 1e3:g} ms); the arm stood still for '
              f'{len(rest)} samples ({(h - rest[0]) * 1e-6:.1f} ms of stamps), then the '
              'intruder had it')
        assert acted <= timeout * (1 + 1e-6)
        silence = params.spec(params.PLANT_PARAMS, 'handover_silence').default
        assert (h - c) * 1e-9 >= silence - timeout     # the last command came <= timeout
        #                                               before c: silent >= handover_silence
        assert rec.spin_until(lambda: run.plant_status and run.plant_status[-1][2].get(
            'handovers') == '1', 10.0)
        assert run.plant_status[-1][2]['commander'].startswith('untagged /intruder')
    finally:
        run.close()


@pytest.mark.parametrize('mode, gate, reason', [('copy', False, 'bad_mac'),
                                                 ('replay', True, 'replay')])
def test_signed_commands_defeat_a_copied_layout_and_a_replay(installed, tmp_path, mode, gate,
                                                            reason):
    """Issue 30, live: 2 s at 200 Hz of commands with the genuine layout copied onto 5 rad/s
    (key on controller and plant), or of the genuine commands of the second before replayed
    (through command_gate in front of a driver stand-in). Unsigned, the same gave 574 and
    64 mm here (``tools/intrusion --mode copy``, ``--mode replay``)."""
    from diagnostic_msgs.msg import DiagnosticStatus

    run = intrusion.Intrusion(int(os.environ['ROS_DOMAIN_ID']), tmp_path, [('max', 2.0)],
                              mode=mode, key=True, gate=gate)
    try:
        run.start(exclusive=False)
        windows = run.intrude(2 * CIRCLE.period)
        print(intrusion.format_windows(windows))
        # Every message of the intruder's counted, by the node that verifies.
        assert run.rec.spin_until(lambda: run.sent() is not None and run.rejections().get(
            f'rejected.command.{reason}') == run.sent(), 10.0), (run.sent(), run.rejections())
        print(f'intruder sent {run.sent()}; rejected: {run.rejections()}')
        assert run.sent() > 300
        assert sum(run.rejections().values()) == run.sent()
        # None of them moved the arm (exact: the arm's applied velocities against the data
        # the intruder sent), and the loop tracked as before.
        assert run.applied_foreign(windows[0].spans[0][0]) == []
        for w in windows:
            stalled = w.max_gap > STALLED          # see the one-commander test above
            assert w.max_e < (5e-3 if stalled else 1e-3), w
        statuses = run.gate_status if gate else run.plant_status
        assert any(level == DiagnosticStatus.ERROR and f'({reason})' in message and
                   'sent by /intruder' in message for level, message, _ in statuses), \
            statuses[-3:]
        assert all(v.get('handovers') == '0' for _, _, v in statuses)
    finally:
        run.close()


def test_a_second_controller_beside_a_running_one_sends_nothing_and_says_why(loop, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    from adaptive_tracker.nodes.command_gate import sender_of

    rec, procs = loop
    statuses, senders = [], set()
    rec.node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: statuses.extend((s.level, s.message, {kv.key: kv.value for kv in s.values})
                                  for s in m.status if s.name.startswith('adaptive_tracker')),
        100)
    rec.node.create_subscription(Float64MultiArray, 'joint_velocity_commands',
                                 lambda m: senders.add(sender_of(m)),
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    assert rec.call_enable(True, 30.0)
    assert rec.spin_until(lambda: senders and statuses, 30.0)
    first, = senders
    second = demo.start_node('controller', demo.find_params_file('paper_setup.yaml'),
                             int(os.environ['ROS_DOMAIN_ID']), tmp_path, label='controller2')
    try:
        def stood_down():
            return [(level, message) for level, message, v in statuses
                    if v.get('state') == 'stood_down' and v.get('command_gid') != first]
        assert rec.spin_until(stood_down, 60.0), statuses[-3:]
        level, message = stood_down()[0]
        print(f'second controller: level {level}, "{message}"')
        assert level == DiagnosticStatus.ERROR and f'(gid {first}) already publishes' in message
        # Past its watch period too, nothing came from it: every command is the first one's.
        assert rec.spin_until(lambda: 'Stop the other node' in second.tail(), 30.0)
        wait = params.spec(params.CONTROLLER_PARAMS, 'command_claim_wait').default
        assert rec.spin_until(lambda: len(stood_down()) > wait + 1, 30.0)   # > wait s old
        assert senders == {first}
        code, _ = second.stop(signal.SIGINT, EXIT_BOUND)
        assert code == 0 and 'sent nothing' in second.tail()
    finally:
        second.kill()


class Lifecycle:
    """``ros2 lifecycle``'s protocol from the recorder's node: change_state, get_state."""

    def __init__(self, rec, node='/adaptive_tracker'):
        from lifecycle_msgs.srv import ChangeState, GetState
        self.rec = rec
        self.change_client = rec.node.create_client(ChangeState, f'{node}/change_state')
        self.get_client = rec.node.create_client(GetState, f'{node}/get_state')
        self.ChangeState, self.GetState = ChangeState, GetState

    def state(self) -> str:
        """Return the state label (get_state is idempotent: asked again until answered)."""
        assert self.get_client.wait_for_service(timeout_sec=60.0), 'no get_state'
        future = self.rec._call_retrying(
            lambda: self.get_client.call_async(self.GetState.Request()),
            self.get_client.remove_pending_request, 60.0)
        assert future is not None, 'get_state did not answer'
        return future.result().current_state.label

    def change(self, transition: int, expect: str) -> bool:
        """Take ``transition``; return its success once the node is in ``expect`` (or not)."""
        assert self.change_client.wait_for_service(timeout_sec=60.0), 'no change_state'
        req = self.ChangeState.Request()
        req.transition.id = transition
        future = self.change_client.call_async(req)
        self.rec.spin_until(future.done, 30.0)    # an answer lost by DDS: get_state tells
        ok = future.result().success if future.done() else None
        label = self.state()
        return (ok is not False) and label == expect


def test_managed_bring_up_through_the_lifecycle_services(installed, tmp_path):
    """Issue 27.6 on the executables: ``-p autostart:=false``, then the lifecycle services.

    Unconfigured and configured: nothing commanded. Active: tracks. Deactivate: a zero
    command, the arm stops, the controller sends nothing. Activate: resumes from rest,
    through the approach. SIGINT: exit 0, a zero last command.
    """
    from lifecycle_msgs.msg import Transition

    domain = int(os.environ['ROS_DOMAIN_ID'])
    rec = observer.Recorder.standalone(domain, name='lifecycle_test_recorder')
    rec.timer = observer.PathTimer(CIRCLE)
    r = rec.record
    config = demo.find_params_file('paper_setup.yaml')
    procs = []
    try:
        procs.append(demo.start_node('controller', config, domain, tmp_path,
                                     ('-p', 'autostart:=false', '-p', 'monitor_rate_hz:=0.0',
                                      *NO_CLAIM)))
        procs.append(demo.start_node('plant', config, domain, tmp_path))
        life = Lifecycle(rec)
        assert life.state() == 'unconfigured', procs[0].tail()
        assert rec.spin_until(lambda: r.pose and r.joints, 60.0), procs[1].tail()
        assert life.change(Transition.TRANSITION_CONFIGURE, 'inactive'), procs[0].tail()
        assert rec.spin_until(lambda: rec.command_publishers() > 0, 30.0)
        rec.spin_until(lambda: False, 0.5)
        assert r.n_commands == 0 and not r.desired      # configured: nothing commanded

        assert life.change(Transition.TRANSITION_ACTIVATE, 'active'), procs[0].tail()
        assert rec.spin_until(lambda: rec.path_time() >= 1.0, 60.0), procs[0].tail()
        assert any(r.command)

        assert life.change(Transition.TRANSITION_DEACTIVATE, 'inactive'), procs[0].tail()
        assert rec.spin_until(lambda: not any(r.command), 10.0), r.command
        assert rec.spin_until(lambda: r.joint_velocity is not None
                              and not any(r.joint_velocity), 10.0), r.joint_velocity
        n = r.n_commands
        rec.spin_until(lambda: False, 1.0)
        assert r.n_commands == n, 'an inactive controller sent commands'
        said = re.findall(r'deactivated: sent a zero command \(.*?\)', procs[0].tail())
        print(f'controller: {said}')
        assert said and 'not acknowledged' not in said[0]
        s_held = rec.path_time()

        assert life.change(Transition.TRANSITION_ACTIVATE, 'active'), procs[0].tail()
        assert rec.spin_until(lambda: r.n_commands > n + 100, 30.0), procs[0].tail()
        resumed = [c for _, c in r.commands[-(r.n_commands - n):]]
        step = max(max(abs(a - b) for a, b in zip(u, v)) for u, v in zip(resumed, resumed[1:]))
        print(f'after activate: first command {max(map(abs, resumed[0])):.4f} rad/s, largest '
              f'change {step:.4f} rad/s; path time held at {s_held:.3f} s')
        assert max(map(abs, resumed[0])) < 0.05        # from rest, where the arm is
        assert step < 0.5
        assert rec.spin_until(lambda: rec.path_time() > s_held + 0.5, 30.0)
        _stop(procs[0], signal.SIGINT)
        assert rec.spin_until(lambda: not any(r.command), 10.0), r.command
        assert 'sent a zero command' in procs[0].tail()
        _stop(procs[1], signal.SIGINT)
    finally:
        for p in procs:
            p.stop(signal.SIGINT, EXIT_BOUND)
            p.kill()
        rec.close()


#: The freezes of the CI run, one a period: every duration of the controller (the target of
#: most of the lurches found: 100, 200 and 400 ms), and for the plant and both the shortest
#: (below command_timeout: stepped through) and the longest, with both's 200 ms (a 6.9 mm
#: lurch once, README). ADAPTIVE_TRACKER_LONG_TESTS=1 runs all 15 of ``freeze.cases()``,
#: as ``python -m adaptive_tracker.tools.freeze`` does.
CI_FREEZES = [('controller', d) for d in freeze.DURATIONS] + [
    ('plant', 0.03), ('plant', 0.4), ('both', 0.03), ('both', 0.2), ('both', 0.4)]


def test_frozen_controller_plant_or_both_do_not_lurch(private_loop):
    """Issue 15: SIGSTOP for 30-400 ms of the controller, the plant, and both, while tracking.

    One freeze a period, at 0.3 T (tools/freeze.py says why), measured over 0.6 s of path
    time after it: |ee_pose - desired_pose| at equal stamps <= 1 mm, no applied velocity or
    command above max_joint_velocity, and no change of the applied velocity larger than the
    smooth start's acceleration allows over the time it took. Waits are on the path time;
    nothing asserts wall-clock time. The cases: CI_FREEZES (all with LONG_TESTS).
    """
    rec, procs = private_loop
    rec.timer = observer.PathTimer(CIRCLE)
    assert rec.call_enable(True, 30.0, f'{rec.node.get_namespace()}/adaptive_tracker')
    assert rec.spin_until(lambda: rec.path_time() > 0.0, 60.0), procs['controller'].tail()
    vmax = LawConfig().max_joint_velocity
    a_max = smooth_start_acceleration(config=LawConfig(), rate_hz=500.0)
    todo = freeze.cases() if LONG_TESTS else CI_FREEZES
    results = freeze.run_freezes(rec, procs, todo, a_max, 1.0 / 500.0)
    rec.spin_until(lambda: False, 1.2)                    # one more diagnostics message
    print(freeze.format_results(results, a_max, 1.0 / 500.0))
    print(freeze.diagnostics_line(rec))
    measured = {}
    for r in results:                                     # the last attempt of each case
        measured[r.target, r.seconds] = r
    assert set(measured) == set(todo)
    for r in measured.values():
        case = f'{r.target} frozen {r.frozen * 1e3:.0f} ms'
        assert not r.disturbed, f'{case}: the machine stalled the loop in every attempt too'
        assert r.samples > 50, case
        assert r.max_error <= 1e-3, case
        assert max(r.max_applied, r.max_command) <= vmax, case
        assert r.accel_ratio < 1.0, case
    assert all(p.popen.poll() is None for p in procs.values())



@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_command_gate_sends_the_driver_a_zero_when_stopped(installed, tmp_path, sig):
    """A JointGroupVelocityController holds its last command: the gate's last one is zero,
    also when it is stopped while the commander still sends (issue 30)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray
    from test_command_gate import _every

    from adaptive_tracker.core import signing
    from adaptive_tracker.nodes.command_gate import create_own_publisher, sender_layout
    from rosutil import spin_until

    key_file = tmp_path / 'command.key'
    key = signing.write_key(key_file)
    context = rclpy.Context()
    rclpy.init(context=context)
    gate = None
    try:
        node = rclpy.create_node('gate_process_probe', context=context)
        got = []
        node.create_subscription(Float64MultiArray, '/forward_velocity_controller/commands',
                                 lambda m: got.append(tuple(m.data)), 100)
        pub, gid = create_own_publisher(node, Float64MultiArray, 'joint_velocity_commands', 10)
        signer = signing.Signer(key, gid, pub.topic_name)
        layout = sender_layout(gid, 4, signed=True)
        u = (0.1, 0.2, 0.3, 0.4)

        def send():
            msg = Float64MultiArray(data=list(u))
            counter, tag = signer.sign(msg.data)
            layout.dim[1].label = signing.COUNTER + str(counter)
            layout.dim[2].label = signing.MAC + tag
            msg.layout = layout
            pub.publish(msg)
        paced = _every(send)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        gate = demo.start_node('command_gate', demo.find_params_file('paper_setup.yaml'),
                               int(os.environ['ROS_DOMAIN_ID']), tmp_path,
                               ['-p', f'command_key_file:={key_file}'])
        assert spin_until(executor, lambda: paced() or got.count(u) > 20, 60.0), gate.tail()
        gate.send(sig)
        assert spin_until(executor, lambda: paced() or gate.popen.poll() is not None,
                          EXIT_BOUND), gate.tail()
        assert gate.popen.returncode == 0, gate.tail()
        assert spin_until(executor, lambda: paced() or got[-1] == (0.0,) * 4, 10.0), got[-5:]
        assert 'stopped: sent a zero command to /forward_velocity_controller/commands ' \
            '(acknowledged' in gate.tail(), gate.tail()
        print(f'command_gate: {signal.Signals(sig).name}: {gate.tail(1)}')
        node.destroy_node()
    finally:
        if gate is not None:
            gate.kill()
        rclpy.try_shutdown(context=context)
