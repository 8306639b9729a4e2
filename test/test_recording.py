"""MCAP writing and reading (tools/recording.py) without a running node: real CDR bytes."""

from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
import yaml

from adaptive_tracker.tools.recording import (
    DELIMITER,
    McapSink,
    read_recording,
    RecordingError,
    schema_text,
)

LOOP_TYPES = ['sensor_msgs/msg/JointState', 'geometry_msgs/msg/PoseStamped',
              'std_msgs/msg/Float64MultiArray', 'diagnostic_msgs/msg/DiagnosticArray',
              'visualization_msgs/msg/MarkerArray']
QOS = yaml.safe_dump([{'history': 'unknown', 'depth': 0, 'reliability': 'reliable'}])


@pytest.mark.parametrize('type_name', LOOP_TYPES)
def test_schema_text_is_the_msg_file_then_each_nested_type_once(type_name):
    from ament_index_python.packages import get_package_share_directory
    from mcap_ros2._dynamic import generate_dynamic

    pkg, _, name = type_name.split('/')
    own = (Path(get_package_share_directory(pkg)) / 'msg' / f'{name}.msg').read_text()
    text = schema_text(type_name)
    assert text.startswith(own)
    nested = [line[5:] for line in text.splitlines() if line.startswith('MSG: ')]
    assert len(nested) == len(set(nested)) and text.count(DELIMITER) == len(nested)
    assert type_name in generate_dynamic(type_name, text)    # mcap-ros2-support parses it


@pytest.mark.parametrize('bad, match', [
    ('no_such_msgs/msg/Thing', "no package 'no_such_msgs'"),
    ('sensor_msgs/msg/NoSuchThing', 'NoSuchThing.msg does not exist'),
    ('JointState', 'not a message type name'),
])
def test_unknown_types_are_refused_by_name(bad, match):
    with pytest.raises(RecordingError, match=match):
        schema_text(bad)


def _messages(n):
    """n ticks of the loop's types as (topic, type, ROS message, log time ns)."""
    out = []
    for k in range(n):
        t = 1_000_000_000 + k * 1_000_000
        js = JointState(name=['j1', 'j2'], position=[0.1 * k, -0.2], velocity=[1.0, 2.0])
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(t, 10**9)
        pose = PoseStamped()
        pose.header = js.header
        pose.pose.position.x = 0.001 * k
        out += [('/joint_states', 'sensor_msgs/msg/JointState', js, t),
                ('/ee_pose', 'geometry_msgs/msg/PoseStamped', pose, t + 1),
                ('/link_length_estimate', 'std_msgs/msg/Float64MultiArray',
                 Float64MultiArray(data=[0.25 + 1e-5 * k] * 4), t + 2)]
        if k % 100 == 0:
            out.append(('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', DiagnosticArray(
                status=[DiagnosticStatus(name='x', values=[KeyValue(key='k', value=str(k))])]),
                t + 3))
    return out


def _write(path, messages, flush_every=0, **kw):
    sink = McapSink(path, attachments={'params.yaml': b'a: 1\n'}, **kw)
    for topic, type_name, _, _ in messages:
        if topic not in sink._channels:
            sink.add_channel(topic, type_name, QOS)
    for i, (topic, _, msg, t) in enumerate(messages):
        sink.write(topic, serialize_message(msg), t, t - 500, sequence=i)
        if flush_every and i % flush_every == flush_every - 1:
            sink.flush()
    return sink


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_round_trip_keeps_bytes_times_schemas_and_rosbag2_metadata(tmp_path, compression):
    msgs = _messages(300)
    sink = _write(tmp_path / 'a.mcap', msgs, flush_every=200, compression=compression)
    sink.close()
    sink.close()                                                   # idempotent
    with open(tmp_path / 'a.mcap', 'rb') as f:                     # the library's indexed view
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(msgs)
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {c.compression for c in summary.chunk_indexes} == \
            {'' if compression == 'none' else compression}
        assert len(summary.chunk_indexes) >= 4
        assert reader.get_header().profile == 'ros2'
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta['rosbag2'] == {'ROS_DISTRO': 'jazzy'}
        for c in summary.channels.values():
            assert yaml.safe_load(c.metadata['offered_qos_profiles'])[0]['reliability'] == \
                'reliable'
            assert c.metadata['topic_type_hash'].startswith('RIHS01_')
    rec = read_recording([tmp_path / 'a.mcap'])
    assert not rec.unfinished
    assert rec.attachments == {'params.yaml': b'a: 1\n'}
    assert [(m.topic, m.type_name, m.log_time, m.publish_time) for m in rec.messages] == \
        [(t, ty, lt, lt - 500) for t, ty, _, lt in msgs]
    js = [m.msg for m in rec.messages if m.topic == '/joint_states']
    assert [list(m.position) for m in js] == [[0.1 * k, -0.2] for k in range(300)]
    assert rec.messages[-1].msg.data == [0.25 + 1e-5 * 299] * 4


def test_rotation_makes_complete_files_that_read_back_in_order(tmp_path):
    msgs = _messages(600)
    sink = _write(tmp_path / 'r.mcap', msgs, flush_every=150, max_bytes=4000)
    sink.close()
    assert [p.name for p in sink.files[:3]] == ['r.mcap', 'r_1.mcap', 'r_2.mcap']
    assert len(sink.files) >= 4
    rec = read_recording(sink.files)
    assert not rec.unfinished and len(rec.messages) == len(msgs)
    assert [m.log_time for m in rec.messages] == [m[3] for m in msgs]
    assert all(read_recording([p]).attachments for p in sink.files)   # each file on its own


def test_a_cut_file_reads_up_to_its_last_complete_chunk_and_says_so(tmp_path):
    msgs = _messages(200)
    sink = _write(tmp_path / 'full.mcap', msgs, flush_every=60)
    sink.close()
    data = (tmp_path / 'full.mcap').read_bytes()
    full = read_recording([tmp_path / 'full.mcap']).messages
    cut = tmp_path / 'cut.mcap'
    counts = []
    tail = list(range(len(data) - 8, len(data)))          # inside the closing magic
    for n in list(range(0, 64, 7)) + list(range(64, len(data), max(1, len(data) // 80))) + tail:
        cut.write_bytes(data[:n])
        rec = read_recording([cut])
        assert len(rec.unfinished) == 1 and 'was not finished' in rec.unfinished[0]
        k = len(rec.messages)
        assert [m.log_time for m in rec.messages] == [m.log_time for m in full[:k]]
        counts.append(k)
    assert counts == sorted(counts) and counts[0] == 0
    assert counts[-1] == len(full)           # only the summary was missing
    assert len(set(counts)) >= 4             # one step per chunk flushed


def test_bad_paths_and_files_are_refused_with_the_reason(tmp_path):
    (tmp_path / 'exists.mcap').write_bytes(b'')
    with pytest.raises(RecordingError, match='cannot create .*exists.mcap: File exists'):
        McapSink(tmp_path / 'exists.mcap')
    with pytest.raises(RecordingError, match='No such file or directory'):
        McapSink(tmp_path / 'missing' / 'a.mcap')
    with pytest.raises(RecordingError, match='compression must be one of zstd, lz4, none'):
        McapSink(tmp_path / 'b.mcap', compression='gzip')
    (tmp_path / 'text.mcap').write_text('hello, not an MCAP file')
    with pytest.raises(RecordingError, match='is not an MCAP file'):
        read_recording([tmp_path / 'text.mcap'])
    with pytest.raises(RecordingError, match='cannot read .*nothing.mcap'):
        read_recording([tmp_path / 'nothing.mcap'])


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_a_damaged_file_is_refused_with_the_reason_not_a_traceback(tmp_path, compression):
    _write(tmp_path / 'f.mcap', _messages(200), flush_every=100, compression=compression).close()
    data = (tmp_path / 'f.mcap').read_bytes()
    bad = tmp_path / 'bad.mcap'
    refused = 0
    for n in range(8, len(data), max(1, len(data) // 60)):
        bad.write_bytes(data[:n] + bytes([data[n] ^ 0x55]) + data[n + 1:])
        try:
            read_recording([bad])            # a flip in the index or a string may go unseen
        except RecordingError as err:
            assert 'is damaged' in str(err) or 'not an MCAP file' in str(err)
            refused += 1
    assert refused > 10
