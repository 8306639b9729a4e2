"""The ``recorder`` node: a live loop into MCAP, read back with mcap-ros2-support.

In-process: plant, controller, recorder and a probe that counts every message it receives,
in one executor, for 1.25 circle periods (about 4 s of wall time); ``analyze`` on the file
gives the observer's figures. As processes: the
installed ``recorder`` executable stopped by SIGTERM or SIGKILL while the test
publishes. The files are read with ``mcap_ros2.reader.read_ros2_messages``, not with the
package's own reader.
"""

import contextlib
import io
import os
from pathlib import Path
import signal
import subprocess
import warnings

from mcap.reader import NonSeekingReader
from mcap_ros2.decoder import DecoderFactory
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from adaptive_tracker.core import params
from adaptive_tracker.core.paths import make_path
from adaptive_tracker.nodes.controller import ControllerNode
from adaptive_tracker.nodes.kinematic_plant import PlantNode
from adaptive_tracker.nodes.support import ConfigError, make_executor
from adaptive_tracker.tools import analyze, recording
from adaptive_tracker.tools.observer import live_metrics, PathTimer, Recorder
from adaptive_tracker.tools.recorder import KNOWN_TYPES, RecorderNode
from rosutil import spin_until

with warnings.catch_warnings():          # the module warns that it is deprecated, on import
    warnings.simplefilter('ignore', DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages

CIRCLE = make_path('circle')
PARAMS = Path(__file__).resolve().parents[1] / 'config' / 'paper_setup.yaml'
KEYS = ('max_ex', 'max_ey', 'max_e', 'max_e_after', 'rms_e', 'a_err')
DEADLINE = 60.0
DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
SCHEMAS = {f'/{t.lstrip("/")}': KNOWN_TYPES[t.lstrip('/')] for t in params.LOOP_TOPICS}
STAMPED = ('/joint_states', '/ee_pose', '/desired_pose')


def within(a, b, rel=0.05):
    """Counts agree within ``rel`` (and within one message for the 1 Hz diagnostics)."""
    return abs(a - b) <= max(1, rel * max(a, b))


@pytest.fixture
def loop(ctx, tmp_path):
    """Plant, controller, recorder and a probe in one executor; yields a namespace of them."""
    executor = make_executor(ctx)
    nodes = []

    def add(node):
        nodes.append(node)
        executor.add_node(node)
        return node

    class Loop:
        pass

    lp = Loop()
    lp.executor, lp.path = executor, tmp_path / 'run.mcap'
    lp.recorder = add(RecorderNode(context=ctx, parameter_overrides=[
        Parameter('output', value=str(lp.path)), Parameter('flush_period', value=0.5),
        Parameter('params_file', value=str(PARAMS))]))
    probe = add(rclpy.create_node('count_probe', context=ctx))
    lp.counts = {t: 0 for t in SCHEMAS}
    for topic, type_name in SCHEMAS.items():
        cls = recording_class(type_name)
        probe.create_subscription(cls, topic, counter(lp.counts, topic), DEEP, raw=True)
    lp.observer = Recorder(probe, executor)
    lp.observer.timer = PathTimer(CIRCLE)
    lp.plant = add(PlantNode(context=ctx))
    # every tick's monitor topics, as the demo records them (monitor_rate_hz 0); the only
    # commander: command_claim_wait 0 (the default's 4 s watch would only delay the loop)
    lp.controller = add(ControllerNode(context=ctx, parameter_overrides=[
        Parameter('monitor_rate_hz', value=0.0), Parameter('command_claim_wait', value=0.0)]))
    try:
        yield lp
    finally:
        for node in reversed(nodes):
            node.destroy_node()
        executor.shutdown()


def recording_class(type_name):
    from adaptive_tracker.tools.recorder import message_class
    return message_class(type_name)


def counter(counts, topic):
    def count(_):
        counts[topic] += 1
    return count


def stop_publishers(lp, quiet=0.3):
    """Stop plant and controller; spin until the probe's counts stay put for ``quiet`` s."""
    for node in (lp.controller, lp.plant):
        lp.executor.remove_node(node)          # their timers no longer run: nothing new
    before = None
    while before != lp.counts:
        before = dict(lp.counts)
        spin_until(lp.executor, lambda: False, quiet)


def test_live_loop_recording_reads_back_with_every_topic_schema_count_and_stamp(loop):
    lp = loop
    assert spin_until(lp.executor, lambda: lp.observer.path_time() >= 1.25 * CIRCLE.period,
                      DEADLINE), 'the loop did not run'
    stop_publishers(lp)
    lp.recorder.close()
    assert lp.recorder.files == [lp.path]

    by_topic = {}
    for m in read_ros2_messages(str(lp.path)):
        by_topic.setdefault(m.channel.topic, []).append(m)
    assert set(by_topic) == set(SCHEMAS) - {'/ee_pose_true'}   # an ideal sensor: no truth
    for topic, msgs in by_topic.items():
        assert {m.schema.name for m in msgs} == {SCHEMAS[topic]}, topic
        assert {m.channel.message_encoding for m in msgs} == {'cdr'}
        assert {m.schema.encoding for m in msgs} == {'ros2msg'}
        assert 'reliability: reliable' in msgs[0].channel.metadata['offered_qos_profiles']
        n, want = len(msgs), lp.counts[topic]
        print(f'{topic}: recorded {n}, probe received {want}')
        assert within(n, want), (topic, n, want)
        log = [m.log_time_ns for m in msgs]
        assert log == sorted(log), topic
        pub = [m.publish_time_ns for m in msgs]
        assert pub == sorted(pub) and pub[0] > 0, topic
        if topic in STAMPED:
            stamps = [m.ros_msg.header.stamp.sec * 10**9 + m.ros_msg.header.stamp.nanosec
                      for m in msgs]
            strictly = topic != '/desired_pose'    # ticks without a new pose repeat its stamp
            assert all(b > a if strictly else b >= a for a, b in zip(stamps, stamps[1:]))
    # (how many there are depends on the load: the one executor serves all four nodes)
    assert min(len(v) for k, v in by_topic.items() if k != '/diagnostics') > 500

    # analyze: the figures of the live observer, from the file, over the first period
    live = live_metrics(lp.observer.record, CIRCLE, params.PAPER_Q_INI, params.PAPER_A_TRUE, 1,
                        end=CIRCLE.period)
    got, _, info = analyze.analyze([lp.path], periods=1)
    assert info['params_from'] == 'the attached params.yaml'
    assert info['a_true'] == params.PAPER_A_TRUE
    for key in KEYS + ('q_err_NT',):
        a, b = (live[key], got[key]) if key != 'q_err_NT' else (live[key][0], got[key][0])
        print(f'{key}: live {a:.6g}, analyze {b:.6g}')
        assert abs(a - b) <= 0.05 * abs(a), key

    # a cut copy: a warning first, then the figures of what is complete
    data = lp.path.read_bytes()
    cut = lp.path.with_name('cut.mcap')
    cut.write_bytes(data[:int(0.8 * len(data))])
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = analyze.main([str(cut), '--periods', '1', '--out', str(lp.path.parent)])
    text = out.getvalue()
    assert code == 0, err.getvalue()
    assert text.startswith('analyze: WARNING: ') and 'was not finished' in text.splitlines()[0]
    assert 'max |e| after T [mm]' in text and (lp.path.parent / 'cut.png').is_file()


# ---------------------------------------------------------------------- processes
@pytest.fixture(scope='module')
def recorder_exe():
    from ament_index_python.packages import get_package_prefix

    exe = Path(get_package_prefix('adaptive_tracker')) / 'lib' / 'adaptive_tracker' / 'recorder'
    assert exe.is_file(), 'run scripts/bootstrap: the recorder executable is not installed'
    return exe


# SIGINT: the demo stops its recorder so (test_processes.py, record test)
@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGKILL])
def test_recorder_process_stopped_by_a_signal_leaves_a_readable_file(
        ctx, tmp_path, recorder_exe, sig):
    out = tmp_path / 'proc.mcap'
    log = open(tmp_path / 'recorder.log', 'wb')
    proc = subprocess.Popen(
        [str(recorder_exe), '--ros-args', '-p', f'output:={out}', '-p', 'flush_period:=0.2',
         '-p', 'topics:=[joint_states]'],
        stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=dict(os.environ))
    log.close()
    node = rclpy.create_node('signal_probe', context=ctx)
    executor = make_executor(ctx)
    executor.add_node(node)
    pub = node.create_publisher(JointState, 'joint_states', DEEP)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, DEADLINE), \
            (tmp_path / 'recorder.log').read_text()
        for sent in range(1, 301):            # depth 1000, reliable: none is dropped
            msg = JointState(name=['a'], position=[float(sent - 1)])
            msg.header.stamp = node.get_clock().now().to_msg()
            pub.publish(msg)
        assert pub.wait_for_all_acked(rclpy.duration.Duration(seconds=DEADLINE))
        # the periodic flush (0.2 s) puts them into the file, where a reader finds them
        assert spin_until(executor, lambda: len(recording.read_recording([out]).messages)
                          == sent, DEADLINE)
        os.killpg(proc.pid, sig)
        code = proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
        node.destroy_node()
        executor.shutdown()
    text = (tmp_path / 'recorder.log').read_text()
    if sig == signal.SIGKILL:
        assert code == -signal.SIGKILL
        with open(out, 'rb') as f:                # no footer: stream it from the start
            got = []
            try:
                reader = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
                for m in read_ros2_messages(reader, log_time_order=False):
                    got.append(m.ros_msg.position[0])
            except recording.TRUNCATED:
                pass                              # the cut record at the end
        assert 0 < len(got) <= sent     # what the last flush wrote; the rest died with it
        assert got == [float(k) for k in range(len(got))]      # a prefix, in order
        rec = recording.read_recording([out])
        assert len(rec.messages) == len(got) and 'was not finished' in rec.unfinished[0]
    else:
        assert code == 0, text
        assert 'closed' in text
        got = [m.ros_msg.position[0] for m in read_ros2_messages(str(out))]   # via the index
        assert got == [float(k) for k in range(sent)]


@pytest.mark.parametrize('overrides, match', [
    ({'topics': ['chatter:no_such_msgs/msg/Thing']}, "topics: unknown message type .*no "
     "package 'no_such_msgs'"),
    ({'topics': ['joint_states:sensor_msgs/msg/Nope']}, 'topics: unknown message type'),
    ({'topics': ['joint_states:']}, 'is not NAME or NAME:pkg/msg/Type'),
    ({'topics': ['joint_states', '/joint_states']}, 'listed already'),
    ({'output': '/nonexistent_dir_xyz/run.mcap'}, 'output: directory /nonexistent_dir_xyz '
     'does not exist'),
    ({'compression': 'gzip'}, 'compression must be one of zstd, lz4, none'),
    ({'params_file': '/nonexistent.yaml'}, 'params_file: cannot read'),
])
def test_bad_configuration_refuses_the_start_naming_the_parameter(ctx, tmp_path, overrides,
                                                                  match):
    overrides.setdefault('output', str(tmp_path))
    with pytest.raises(ConfigError, match=match):
        RecorderNode(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])


def test_an_existing_file_is_never_overwritten(ctx, tmp_path):
    (tmp_path / 'x.mcap').write_bytes(b'keep')
    with pytest.raises(ConfigError, match='exists; the recorder never overwrites'):
        RecorderNode(context=ctx, parameter_overrides=[
            Parameter('output', value=str(tmp_path / 'x.mcap'))])
    assert (tmp_path / 'x.mcap').read_bytes() == b'keep'


def test_a_topic_outside_the_loop_is_recorded_once_the_graph_shows_its_type(ctx, tmp_path):
    from std_msgs.msg import String

    executor = make_executor(ctx)
    rec = RecorderNode(context=ctx, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'g.mcap')),
        Parameter('topics', value=['joint_states', 'reference_chatter'])])
    node = rclpy.create_node('chatter', context=ctx)
    for n in (rec, node):
        executor.add_node(n)
    pub = node.create_publisher(String, 'reference_chatter', DEEP)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, DEADLINE)
        for k in range(20):
            pub.publish(String(data=f'm{k}'))
        assert spin_until(executor, lambda: rec.counts.get('/reference_chatter') == 20,
                          DEADLINE)
    finally:
        for n in (node, rec):
            n.destroy_node()          # the recorder finishes its file here
        executor.shutdown()
    got = [(m.schema.name, m.ros_msg.data) for m in read_ros2_messages(str(tmp_path / 'g.mcap'))]
    assert got == [('std_msgs/msg/String', f'm{k}') for k in range(20)]
