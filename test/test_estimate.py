"""The estimate file (core/estimate.py, parameter estimate_file): atomic, strict, never half-read.

The disk-full cases use a 64 kB tmpfs when this session is root (mounted here, unmounted in
teardown), else an injected writer that raises ENOSPC; both are what a full disk does to
``write``/``fsync``.
"""

import errno
import json
import math
import os
from pathlib import Path
import subprocess
import threading

import pytest
from rclpy.parameter import Parameter

from adaptive_tracker.core import estimate
from adaptive_tracker.core.law import AdaptiveLaw, LawConfig
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.core.robots import load_robot

FP = estimate.robot_fingerprint({'robot': 'planar4', 'a_nominal': [0.25, 0.25, 0.12, 0.18]})
A = [0.29, 0.31, 0.1, 0.21]


def test_round_trip_and_no_file_is_none(tmp_path):
    path = tmp_path / 'a_hat.json'
    assert estimate.read_estimate(path, FP, 4) is None
    estimate.write_estimate(path, A, FP)
    assert estimate.read_estimate(path, FP, 4) == A
    assert [p.name for p in tmp_path.iterdir()] == ['a_hat.json']      # no temporary left


def test_fingerprint_changes_with_any_model_field():
    base = {'robot': 'planar4', 'a_nominal': [0.25, 0.25, 0.12, 0.18]}
    assert estimate.robot_fingerprint(dict(base)) == FP
    assert estimate.robot_fingerprint({**base, 'a_nominal': [0.25, 0.25, 0.12, 0.19]}) != FP
    assert estimate.robot_fingerprint({**base, 'robot': 'panda'}) != FP


@pytest.mark.parametrize('damage, reason', [
    (lambda b: b[:len(b) // 2], 'not valid JSON'),                     # a torn write
    (lambda b: b'', 'not valid JSON'),
    (lambda b: b'\xff\xfe garbage', 'not valid JSON'),
    (lambda b: b.replace(b'0.31', b'0.41'), 'checksum mismatch'),     # a flipped digit
    (lambda b: json.dumps({'a_hat': A}).encode(), 'missing'),
    (lambda b: b'[1, 2]', 'not a JSON object'),
])
def test_a_corrupt_file_is_refused_whole(tmp_path, damage, reason):
    path = tmp_path / 'a_hat.json'
    estimate.write_estimate(path, A, FP)
    path.write_bytes(damage(path.read_bytes()))
    with pytest.raises(estimate.EstimateRefused, match=reason):
        estimate.read_estimate(path, FP, 4)


def test_another_robot_or_length_is_refused(tmp_path):
    path = tmp_path / 'a_hat.json'
    estimate.write_estimate(path, A, FP)
    with pytest.raises(estimate.EstimateRefused, match='another robot model'):
        estimate.read_estimate(path, 'f' * 64, 4)
    with pytest.raises(estimate.EstimateRefused, match='has 4 entries, the robot has 7'):
        estimate.read_estimate(path, FP, 7)


def test_non_finite_estimate_is_never_written(tmp_path):
    with pytest.raises(ValueError, match='finite'):
        estimate.write_estimate(tmp_path / 'x.json', [0.3, math.nan], FP)
    assert not list(tmp_path.iterdir())


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / 'a_hat.json'
    estimate.write_estimate(path, A, FP)

    def full(fd):
        raise OSError(errno.ENOSPC, 'No space left on device')
    monkeypatch.setattr(estimate.os, 'fsync', full)
    with pytest.raises(OSError, match='No space'):
        estimate.write_estimate(path, [0.3] * 4, FP)
    monkeypatch.undo()
    assert estimate.read_estimate(path, FP, 4) == A
    assert [p.name for p in tmp_path.iterdir()] == ['a_hat.json']


def test_writer_stops_at_the_first_failure_and_says_why(tmp_path):
    calls, done = [], threading.Event()

    def flaky(path, a, fp):
        calls.append(list(a))
        done.set()
        raise OSError(errno.ENOSPC, 'No space left on device')
    w = estimate.EstimateWriter(tmp_path / 'x.json', FP, write=flaky)
    w.submit(A)
    assert done.wait(10.0)
    w.close(last=[0.3] * 4)
    assert calls == [A]                     # nothing after the failure, not even the last
    assert 'No space left on device' in w.error and 'stopped writing' in w.error
    w.submit(A)                             # no-op after close
    assert calls == [A]


@pytest.fixture
def tiny_disk(tmp_path):
    """A 64 kB tmpfs (root only); skipped with the reason otherwise."""
    if os.geteuid() != 0:
        pytest.skip('mounting a tmpfs needs root; the injected-writer tests cover ENOSPC')
    mnt = tmp_path / 'tiny'
    mnt.mkdir()
    r = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=64k', 'tmpfs', str(mnt)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f'mount -t tmpfs failed: {r.stderr.strip()}')
    try:
        yield mnt
    finally:
        subprocess.run(['umount', str(mnt)], check=False)


def test_on_a_full_disk_the_write_fails_cleanly_and_the_old_file_survives(tiny_disk):
    path = tiny_disk / 'a_hat.json'
    estimate.write_estimate(path, A, FP)
    filler = tiny_disk / 'filler'
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT)       # fill the disk to the last byte
    try:
        for size in (4096, 1):
            try:
                while True:
                    os.write(fd, b'\0' * size)
            except OSError as err:
                assert err.errno == errno.ENOSPC
    finally:
        os.close(fd)
    w = estimate.EstimateWriter(path, FP)
    w.close(last=[0.3] * 4)
    assert w.error and 'No space left' in w.error, w.error
    assert estimate.read_estimate(path, FP, 4) == A       # the old file, whole
    assert sorted(p.name for p in tiny_disk.iterdir()) == ['a_hat.json', 'filler']


def test_law_set_a_hat_projects_into_the_box():
    robot = load_robot('planar4')
    law = AdaptiveLaw(robot.arm, make_path('circle'), robot.nominal, robot.q_ini, LawConfig(),
                      500.0)
    law.set_a_hat(A)
    assert law.a_hat == pytest.approx(A)
    law.set_a_hat([10.0, 0.25, 0.12, 0.18])              # far outside: a_bound_ratio 0.5
    assert law.a_hat[0] == pytest.approx(0.25 * 1.5)
    law.reset()
    assert law.a_hat == pytest.approx(robot.nominal)


# ------------------------------------------------------------------- the node
def _controller(ctx, path: Path, **over):
    from adaptive_tracker.nodes.controller import ControllerNode

    return ControllerNode(context=ctx, parameter_overrides=[
        Parameter('estimate_file', value=str(path)),
        *(Parameter(k, value=v) for k, v in over.items())])


def test_controller_starts_from_a_matching_file_and_writes_it_on_shutdown(ctx, tmp_path):
    path = tmp_path / 'a_hat.json'
    node = _controller(ctx, path)
    try:
        assert node.law.a_hat == pytest.approx(node.law.a_nominal)    # no file yet
        node._last = object()                                # as if it had tracked
        node.law.set_a_hat(A)
        node.on_shutdown()
    finally:
        node.destroy_node()
    again = _controller(ctx, path)
    try:
        assert again.law.a_hat == pytest.approx(A)
    finally:
        again._estimate.close()
        again.destroy_node()


def test_controller_refuses_a_file_of_another_robot_model_and_starts_nominal(ctx, tmp_path):
    path = tmp_path / 'a_hat.json'
    estimate.write_estimate(path, A, FP)             # another fingerprint
    node = _controller(ctx, path)
    try:
        assert node.law.a_hat == pytest.approx(node.law.a_nominal)
    finally:
        node._estimate.close()
        node.destroy_node()
    node = _controller(ctx, path, a_nominal=[0.26, 0.25, 0.12, 0.18])
    try:
        assert node.law.a_hat == pytest.approx([0.26, 0.25, 0.12, 0.18])
    finally:
        node._estimate.close()
        node.destroy_node()


def test_controller_reports_a_failed_write_at_error_and_keeps_ticking(ctx, tmp_path):
    from diagnostic_msgs.msg import DiagnosticStatus

    node = _controller(ctx, tmp_path / 'missing_dir' / 'a_hat.json')
    try:
        node._estimate.close(last=A)                 # the directory does not exist
        st = node.diagnostic_status()
        assert st.level == DiagnosticStatus.ERROR
        assert 'estimate_file' in st.message and 'stopped writing' in st.message
    finally:
        node.destroy_node()


def test_recorder_on_a_full_disk_reports_error_and_stops_writing(ctx, tiny_disk):
    """The MCAP recorder (tools/recorder.py) on a 64 kB disk: ERROR, no crash, no more writes."""
    from diagnostic_msgs.msg import DiagnosticStatus

    from adaptive_tracker.tools.recorder import events_executor, RecorderNode

    node = RecorderNode(context=ctx, parameter_overrides=[
        Parameter('output', value=str(tiny_disk / 'run.mcap')),
        Parameter('compression', value='none'),
        Parameter('topics', value=['joint_states'])])
    try:
        write = node._writer_for('/joint_states')
        data = os.urandom(2048)
        for k in range(200):                       # 400 kB into 64 kB, a flush every 5
            if events_executor():
                write(data)
            else:
                write(data, {'source_timestamp': k, 'publication_sequence_number': k})
            if k % 5 == 4:
                node._flush()
            if node.error:
                break
        assert 'No space left on device' in node.error, node.error
        st = node.diagnostic_status()
        assert st.level == DiagnosticStatus.ERROR and 'stopped recording' in st.message
        n = node.counts['/joint_states']
        write(data, {'source_timestamp': 0, 'publication_sequence_number': 0}) \
            if not events_executor() else write(data)
        node._flush()
        assert node.counts['/joint_states'] == n           # nothing written after the failure
    finally:
        node.destroy_node()                                  # closes without raising
