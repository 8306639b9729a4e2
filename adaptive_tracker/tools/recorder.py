"""Node ``recorder`` (executable ``recorder``): the loop's topics into an MCAP file.

Each topic of ``topics`` is subscribed raw: the callback gets the CDR bytes as they came off
the wire, which go to :class:`~adaptive_tracker.tools.recording.McapSink` unchanged with the
log time (receipt, system clock). Like tf2's listener, the callbacks only move data; the sink
does the format. Publish time: the publisher's source timestamp from the message info under
the SingleThreadedExecutor (``ADAPTIVE_TRACKER_EXECUTOR=single``); rclpy's EventsExecutor,
the default, cannot pass the message info, so there it is the log time, as the MCAP
specification asks when it is unknown. The EventsExecutor is worth it: recording the live
loop (about 4000 messages/s) took 21-28 % of a core with it and 33-54 % without
(``bench`` section (e), 2-vCPU VM).

Types: ``name:pkg/msg/Type`` sets one; the loop's own topics are known (:data:`KNOWN_TYPES`);
any other topic is looked up in the graph every second until a publisher appears (so a topic
added to the loop later is recorded once it exists). An unknown type, a bad output path or a
file that exists already refuse the start naming the parameter.

QoS: reliable, volatile, keep last 1000 (the recorder's own queue drops nothing; what a
keep-last-N writer replaced before the recorder took it is gone, e.g. plant samples during a
stall of the recorder), or best effort when a publisher offers only that at subscription
time (a reliable reader would receive nothing from it). The channel's
``offered_qos_profiles`` are the publishers' QoS as the graph reports them when the first
message arrives.

SIGINT/SIGTERM (:func:`adaptive_tracker.nodes.support.run_node`): the spin ends, the file gets
its summary and footer, exit code 0. A recorder killed with SIGKILL leaves a file without a
footer, readable up to the last chunk written by the periodic flush (``flush_period``).
"""

import importlib
import os
from pathlib import Path
import time
from typing import Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
import yaml

from adaptive_tracker.core.params import RECORDER_PARAMS
from adaptive_tracker.nodes.support import (
    check_parameters,
    coerce_parameters,
    ConfigError,
    declare_table,
    events_executor,
    run_node,
)
from adaptive_tracker.tools.recording import McapSink, RecordingError, schema_text, split_type

#: The loop's topics and their types, by name relative to the namespace.
KNOWN_TYPES = {
    'joint_states': 'sensor_msgs/msg/JointState',
    'ee_pose': 'geometry_msgs/msg/PoseStamped',
    'ee_pose_true': 'geometry_msgs/msg/PoseStamped',   # a simulated sensor's plant: the truth
    'joint_velocity_commands': 'std_msgs/msg/Float64MultiArray',
    'link_length_estimate': 'std_msgs/msg/Float64MultiArray',
    'tracking_error': 'std_msgs/msg/Float64MultiArray',
    'desired_pose': 'geometry_msgs/msg/PoseStamped',
    'diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    'adaptive_tracker/markers': 'visualization_msgs/msg/MarkerArray',
}
DEPTH = 1000


def parse_topics(entries) -> List[Tuple[str, Optional[str]]]:
    """Return [(name, type or None)] from ``topics`` entries ``name`` or ``name:pkg/msg/Type``."""
    out = []
    for entry in entries:
        name, _, type_name = entry.partition(':')
        if not name or (_ and not type_name):
            raise ConfigError(f'topics: {entry!r} is not NAME or NAME:pkg/msg/Type')
        out.append((name, type_name or KNOWN_TYPES.get(name.lstrip('/'))))
    return out


def message_class(type_name: str):
    """Return the Python class of ``pkg/msg/Type``; ConfigError if it is not installed."""
    try:
        pkg, name = split_type(type_name)
        schema_text(type_name)          # the .msg files the schema needs must exist too
    except RecordingError as err:
        raise ConfigError(f'topics: {err}') from None
    try:
        cls = getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError):
        raise ConfigError(f'topics: unknown message type {type_name!r}: no Python class '
                          f'{pkg}.msg.{name}') from None
    return cls


def output_path(output: str) -> Path:
    """Return the file to create: ``output`` if it ends in .mcap, else a new name inside it."""
    path = Path(os.path.expanduser(output))
    if path.suffix == '.mcap':
        if not path.parent.is_dir():
            raise ConfigError(f'output: directory {path.parent} does not exist')
        if path.exists():
            raise ConfigError(f'output: {path} exists; the recorder never overwrites')
        return path
    if path.exists() and not path.is_dir():
        raise ConfigError(f'output: {path} is a file not ending in .mcap')
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f'output: cannot create directory {path}: {err.strerror}') from None
    stem = time.strftime('recorder_%Y%m%d-%H%M%S')
    candidate, k = path / f'{stem}.mcap', 1
    while candidate.exists():           # two recorders started within the same second
        candidate, k = path / f'{stem}-{k}.mcap', k + 1
    return candidate


def _duration(d) -> Dict[str, int]:
    ns = d.nanoseconds
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_yaml(profiles) -> str:
    """Return rosbag2's ``offered_qos_profiles`` YAML (policy names as strings) of QoS profiles."""
    return yaml.safe_dump([{
        'history': p.history.name.lower(), 'depth': p.depth,
        'reliability': p.reliability.name.lower(), 'durability': p.durability.name.lower(),
        'deadline': _duration(p.deadline), 'lifespan': _duration(p.lifespan),
        'liveliness': p.liveliness.name.lower(),
        'liveliness_lease_duration': _duration(p.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': p.avoid_ros_namespace_conventions,
    } for p in profiles], sort_keys=False)


class RecorderNode(Node):
    """The recorder; parameters from ``params.RECORDER_PARAMS``."""

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        table = {s.name: s for s in RECORDER_PARAMS}
        self._sink: Optional[McapSink] = None
        self._error = ''      # the first write failure (a full disk): nothing written after
        self.add_pre_set_parameters_callback(coerce_parameters(table))
        self.add_on_set_parameters_callback(lambda ps: _result(check_parameters(table, ps)))
        # refuses a bad value at declaration too, e.g. a compression not in its choices
        v = declare_table(self, RECORDER_PARAMS)
        topics = parse_topics(v['topics'])
        classes = {t: message_class(t) for _, t in topics if t}
        attachments = {}
        if v['params_file']:
            try:
                attachments['params.yaml'] = Path(v['params_file']).read_bytes()
            except OSError as err:
                raise ConfigError(f'params_file: cannot read {v["params_file"]}: '
                                  f'{err.strerror}') from None
        try:
            self._sink = McapSink(output_path(v['output']), v['compression'],
                                  int(v['max_file_size_mb'] * 1e6), attachments)
        except RecordingError as err:
            raise ConfigError(f'output: {err}') from None
        self._types: Dict[str, str] = {}        # resolved topic name -> type
        self._registered = set()
        self._warned = set()                    # topics whose type mismatch was reported
        self._pending = [name for name, t in topics if t is None]
        for name, type_name in topics:
            if type_name:
                self._subscribe(name, type_name, classes[type_name])
        self.create_timer(v['flush_period'], self._flush)
        self.create_timer(1.0, self._look_up_graph)
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(1.0, self._on_diagnostics)
        self.get_logger().info(
            f'recording {len(topics)} topics to {self._sink.files[0]} ({v["compression"]})'
            + (f'; waiting for a publisher of {", ".join(self._pending)}'
               if self._pending else ''))

    # ------------------------------------------------------------- subscriptions
    def _subscribe(self, name: str, type_name: str, cls) -> None:
        topic = self.resolve_topic_name(name)
        if topic in self._types:
            raise ConfigError(f'topics: {name} is {topic}, which is listed already')
        best_effort = any(o.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                          for o in self.get_publishers_info_by_topic(topic))
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                         reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
                         else ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self._types[topic] = type_name
        self._sink.add_channel(topic, type_name)
        self.create_subscription(cls, name, self._writer_for(topic), qos, raw=True)

    def _writer_for(self, topic: str):
        write, now = self._sink.write, time.time_ns

        def with_info(data: bytes, info) -> None:
            if self._error:
                return
            try:
                if topic not in self._registered:   # the publishers exist now: their QoS
                    self._register(topic)
                write(topic, data, now(), info['source_timestamp'],
                      info['publication_sequence_number'] or 0)
            except OSError as err:
                self._fail(err)

        def without_info(data: bytes) -> None:
            if self._error:
                return
            try:
                if topic not in self._registered:
                    self._register(topic)
                t = now()
                write(topic, data, t, t)       # MCAP: publish time unknown -> the log time
            except OSError as err:
                self._fail(err)
        # rclpy's EventsExecutor (7.1) fails on callbacks that take the message info
        return without_info if events_executor() else with_info

    def _register(self, topic: str) -> None:
        offers = self.get_publishers_info_by_topic(topic)
        self._sink.add_channel(topic, self._types[topic],
                               qos_yaml([o.qos_profile for o in offers]))
        self._registered.add(topic)

    def _look_up_graph(self) -> None:
        """Subscribe to pending topics once they have a publisher; warn on a type mismatch."""
        graph = dict(self.get_topic_names_and_types())
        for name in list(self._pending):
            types = graph.get(self.resolve_topic_name(name))
            if not types:
                continue
            self._pending.remove(name)
            try:
                self._subscribe(name, types[0], message_class(types[0]))
            except ConfigError as err:
                self.get_logger().error(f'not recording {name}: {err}')
                continue
            self.get_logger().info(f'recording {name} ({types[0]}), found in the graph')
        for topic, type_name in self._types.items():
            offered = graph.get(topic, [type_name])
            if type_name not in offered and topic not in self._warned:
                self._warned.add(topic)
                self.get_logger().warning(
                    f'{topic} is published as {offered[0]}, recorded as {type_name}: nothing '
                    f'will arrive; give topics "{topic}:{offered[0]}"')

    # -------------------------------------------------------------------- files
    def _fail(self, err: OSError) -> None:
        """Stop writing at the first failure (ENOSPC: a full disk); say so at ERROR."""
        if not self._error:
            self._error = (f'writing {self._sink.files[-1]} failed: {err.strerror or err}; '
                           'stopped recording (the file is cut short: its last chunks and '
                           'summary are missing)')
            self.get_logger().error(self._error)

    @property
    def error(self) -> str:
        """Return the write failure that stopped the recording ('' while it records)."""
        return self._error

    def diagnostic_status(self) -> DiagnosticStatus:
        """Return the recorder's status: OK while it records, ERROR after a write failure."""
        total = sum(self._sink.counts.values()) if self._sink else 0
        files = ', '.join(map(str, self.files))
        return DiagnosticStatus(
            level=DiagnosticStatus.ERROR if self._error else DiagnosticStatus.OK,
            name=f'{self.get_name()}: MCAP recorder', hardware_id=self.get_fully_qualified_name(),
            message=self._error or f'recording to {files}',
            values=[KeyValue(key='files', value=files), KeyValue(key='messages', value=str(total)),
                    KeyValue(key='error', value=self._error)])

    def _on_diagnostics(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [self.diagnostic_status()]
        self._pub_diag.publish(msg)

    def _flush(self) -> None:
        if self._error:
            return
        n = len(self._sink.files)
        try:
            self._sink.flush()
        except OSError as err:
            self._fail(err)
            return
        if len(self._sink.files) > n:
            self.get_logger().info(f'continuing in {self._sink.files[-1]}')

    @property
    def files(self) -> List[Path]:
        """Return the files written so far."""
        return list(self._sink.files) if self._sink else []

    @property
    def counts(self) -> Dict[str, int]:
        """Return {topic: messages recorded}."""
        return dict(self._sink.counts) if self._sink else {}

    def close(self) -> None:
        """Finish the file (summary, footer); later messages are not recorded."""
        if self._sink is not None and self._error:
            self._sink.abandon()
            return
        if self._sink is not None and not self._sink.closed:
            try:
                self._sink.close()
            except OSError as err:
                self._fail(err)
                self._sink.abandon()
                return
            total = sum(self._sink.counts.values())
            self.get_logger().info(
                f'closed {", ".join(map(str, self._sink.files))}: {total} messages, '
                + ', '.join(f'{t} {n}' for t, n in sorted(self._sink.counts.items())))

    def on_shutdown(self) -> None:
        """Finish the file (run_node calls this after the last spin)."""
        self.close()

    def destroy_node(self) -> None:
        """Finish the file, then destroy the node (also when rclpy shut down first)."""
        self.close()
        super().destroy_node()


def _result(why: Optional[str]) -> SetParametersResult:
    return SetParametersResult(successful=why is None, reason=why or '')


def main(args=None) -> int:
    """Entry point of the ``recorder`` executable."""
    return run_node(RecorderNode, args, logger_name='recorder')


if __name__ == '__main__':
    import sys
    sys.exit(main())
