"""MCAP recordings in rosbag2's conventions, written and read with the ``mcap`` libraries.

Writing, :class:`McapSink` (the ``recorder`` node hands it every message):

* profile ``ros2``; one Schema per message type, named like ``sensor_msgs/msg/JointState``,
  encoding ``ros2msg``, whose text is the type's ``.msg`` file followed by each type it uses,
  every one after a line of 80 ``=`` and ``MSG: pkg/Type``: the concatenated definition that
  rosbag2's MCAP plugin writes and mcap-ros2-support parses (:func:`schema_text`, read from
  ``share/<pkg>/msg/`` of the installed message packages through ament_index);
* Channels with message encoding ``cdr`` and rosbag2's metadata ``offered_qos_profiles`` (the
  publishers' QoS as YAML) and ``topic_type_hash`` (``RIHS01_...`` from ``share/<pkg>/msg/
  <Type>.json``); a ``rosbag2`` Metadata record with ``ROS_DISTRO``;
* Messages as the CDR bytes received (no re-serialisation), with the log and publish times
  the recorder gives (ns);
* chunks compressed with zstd or lz4 (both come with ``mcap``); :meth:`McapSink.flush` closes
  the chunk in progress and hands it to the OS, so a killed recorder loses only what came
  after the last flush; :meth:`McapSink.close` writes the summary and footer. With
  ``max_bytes`` a new file (``<stem>_1.mcap``, ``_2`` ...) starts at the first flush after
  the size is reached, each file complete on its own.

Reading, :func:`read_recording`: every file is streamed from its start and decoded by
mcap-ros2-support, in file order (the recorder's receipt order); a file without a footer
(the recorder was killed) is read up to its last complete chunk and the result says so.
"""

from dataclasses import dataclass, field
import json
import os
from pathlib import Path
import re
import struct
import time
from typing import Any, Callable, Dict, Iterable, List, Optional, Tuple

from mcap.exceptions import EndOfFile, InvalidMagic
from mcap.records import Attachment, Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

PROFILE = 'ros2'
ROS_DISTRO = 'jazzy'            # the rosbag2 metadata record: tells readers the QoS format
COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
               'none': CompressionType.NONE}
DELIMITER = '=' * 80
PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
              'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
#: A type name: ``pkg/msg/Type`` or ``pkg/Type``.
TYPE_NAME = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:msg/)?([a-zA-Z][a-zA-Z0-9_]*)$')
#: The field types of a .msg text (the first word of each line that is not a comment),
#: as rosbag2's message definition cache finds them.
FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')


class RecordingError(ValueError):
    """A recording cannot be written or read as asked; the message says why."""


# ------------------------------------------------------------------------- schemas
def split_type(type_name: str) -> Tuple[str, str]:
    """Return (package, type) of ``pkg/msg/Type`` or ``pkg/Type``; RecordingError otherwise."""
    m = TYPE_NAME.match(type_name)
    if not m:
        raise RecordingError(f'{type_name!r} is not a message type name like '
                             'sensor_msgs/msg/JointState')
    return m.group(1), m.group(2)


def _share_file(type_name: str, suffix: str) -> Path:
    from ament_index_python.packages import get_package_share_directory, PackageNotFoundError

    pkg, name = split_type(type_name)
    try:
        share = Path(get_package_share_directory(pkg))
    except (PackageNotFoundError, ValueError):
        raise RecordingError(
            f'unknown message type {type_name!r}: no package {pkg!r} under AMENT_PREFIX_PATH='
            f'{os.environ.get("AMENT_PREFIX_PATH", "")}') from None
    path = share / 'msg' / f'{name}{suffix}'
    if not path.is_file():
        raise RecordingError(f'unknown message type {type_name!r}: {path} does not exist')
    return path


def schema_text(type_name: str) -> str:
    """Return the full ros2msg definition of ``type_name``: its .msg and every nested one.

    Each nested type follows once, depth first in sorted order, after a newline, 80 ``=``
    and a line ``MSG: pkg/Type``: rosbag2's layout (rosbag2_storage_mcap's message
    definition cache), which Foxglove and mcap-ros2-support parse.
    """
    seen = set()

    def text_of(name: str) -> str:
        pkg, _ = split_type(name)
        text = _share_file(name, '.msg').read_text()
        deps = set()
        for t in FIELD_TYPE.findall(text):
            if t not in PRIMITIVES:
                deps.add(t if '/' in t else f'{pkg}/{t}')
        out = text
        for dep in sorted(deps):
            if dep not in seen:
                seen.add(dep)
                out += f'\n{DELIMITER}\nMSG: {dep}\n' + text_of(dep)
        return out

    return text_of(type_name)


def type_hash(type_name: str) -> str:
    """Return the type's RIHS01 hash from its generated .json description ('' if absent)."""
    pkg, name = split_type(type_name)
    try:
        data = json.loads(_share_file(type_name, '.json').read_text())
    except (RecordingError, ValueError):
        return ''
    full = f'{pkg}/msg/{name}'
    return next((h['hash_string'] for h in data.get('type_hashes', ())
                 if h.get('type_name') == full), '')


# -------------------------------------------------------------------------- writing
@dataclass
class ChannelInfo:
    """What a channel needs: the type and the publishers' QoS (rosbag2's YAML)."""

    type_name: str
    qos_yaml: str = ''


class McapSink:
    """An MCAP file (or a series, with ``max_bytes``) that takes raw CDR messages.

    ``attachments`` ({name: bytes}) go into every file, e.g. the parameter file of the run.
    """

    def __init__(self, path: Path, compression: str = 'zstd', max_bytes: int = 0,
                 attachments: Optional[Dict[str, bytes]] = None):
        if compression not in COMPRESSION:
            raise RecordingError(f'compression must be one of {", ".join(COMPRESSION)}, '
                                 f'got {compression!r}')
        self.base = Path(path)
        self.compression = compression
        self.max_bytes = int(max_bytes)
        self.attachments = dict(attachments or {})
        self.files: List[Path] = []
        self.counts: Dict[str, int] = {}
        self._channels: Dict[str, ChannelInfo] = {}
        self._schemas: Dict[str, bytes] = {}      # type -> full text, read once
        self._writer: Optional[Writer] = None
        self._stream = None
        self._open()

    def _open(self) -> None:
        n = len(self.files)
        path = self.base if n == 0 else self.base.with_name(f'{self.base.stem}_{n}.mcap')
        try:
            # 'x': never overwrite a recording
            self._stream = open(path, 'xb')
        except OSError as err:
            raise RecordingError(f'cannot create {path}: {err.strerror}') from None
        self.files.append(path)
        w = self._writer = Writer(self._stream, compression=COMPRESSION[self.compression])
        w.start(profile=PROFILE, library='adaptive_tracker recorder')
        w.add_metadata('rosbag2', {'ROS_DISTRO': ROS_DISTRO})
        now = time.time_ns()
        for name, data in self.attachments.items():
            w.add_attachment(create_time=now, log_time=now, name=name,
                             media_type='application/yaml', data=data)
        w.flush()      # the header on disk now: a file killed before its first chunk still opens
        self._schema_ids: Dict[str, int] = {}
        self._channel_ids: Dict[str, int] = {}

    def add_channel(self, topic: str, type_name: str, qos_yaml: str = '') -> None:
        """Declare ``topic`` (its schema text is read now, so a bad type fails here)."""
        if type_name not in self._schemas:
            self._schemas[type_name] = schema_text(type_name).encode()
        self._channels[topic] = ChannelInfo(type_name, qos_yaml)

    def _channel_id(self, topic: str) -> int:
        info = self._channels[topic]
        w = self._writer
        sid = self._schema_ids.get(info.type_name)
        if sid is None:
            name = '{}/msg/{}'.format(*split_type(info.type_name))
            sid = self._schema_ids[info.type_name] = w.register_schema(
                name, 'ros2msg', self._schemas[info.type_name])
        cid = self._channel_ids[topic] = w.register_channel(
            topic, 'cdr', sid, {'offered_qos_profiles': info.qos_yaml,
                                'topic_type_hash': type_hash(info.type_name)})
        return cid

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int,
              sequence: int = 0) -> None:
        """Add one CDR message of a declared topic (times in ns); dropped once closed."""
        if self._writer is None:
            return
        cid = self._channel_ids.get(topic)
        if cid is None:
            cid = self._channel_id(topic)
        self._writer.add_message(cid, log_time, data, publish_time, sequence & 0xFFFFFFFF)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def flush(self) -> None:
        """Write the chunk in progress to the file; start the next file if this one is full."""
        if self._writer is None:
            return
        self._writer.flush()
        if self.max_bytes and self._stream.tell() >= self.max_bytes:
            self._finish()
            self._open()

    def _finish(self) -> None:
        self._writer.finish()
        self._stream.close()
        self._writer = None

    @property
    def closed(self) -> bool:
        """Return True once :meth:`close` finished the last file."""
        return self._writer is None

    def close(self) -> None:
        """Write summary and footer and close the file (idempotent)."""
        if self._writer is not None:
            self._finish()

    def abandon(self) -> None:
        """Close the file writing nothing more (after a failed write): it stays cut short."""
        self._writer = None
        if self._stream is not None:
            try:
                self._stream.close()
            except OSError:       # the buffered rest cannot be written either (a full disk)
                pass


# -------------------------------------------------------------------------- reading
#: What the mcap stream reader raises where a file ends inside a record (checked at every
#: cut of a test file, for zstd, lz4 and uncompressed chunks): a short read of a field or of
#: the padding. A cut chunk is never decompressed, so it costs no more than its messages.
TRUNCATED = (EndOfFile, struct.error)


@dataclass
class RecordedMessage:
    """One decoded message: topic, schema name, log and publish time (ns), the message."""

    topic: str
    type_name: str
    log_time: int
    publish_time: int
    msg: Any


@dataclass
class Recording:
    """The messages of one or more files, in file order, and what could not be read."""

    files: List[Path]
    messages: List[RecordedMessage] = field(default_factory=list)
    attachments: Dict[str, bytes] = field(default_factory=dict)
    channels: Dict[str, Channel] = field(default_factory=dict)
    schemas: Dict[str, Schema] = field(default_factory=dict)
    unfinished: List[str] = field(default_factory=list)   # one note per unfinished file


def _read_one(path: Path, rec: Recording, keep: Callable[[str], bool]) -> None:
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    schemas: Dict[int, Schema] = {}
    channels: Dict[int, Channel] = {}
    decoders: Dict[int, Callable[[bytes], Any]] = {}
    n0 = len(rec.messages)
    done = False
    try:
        f = open(path, 'rb')
    except OSError as err:
        raise RecordingError(f'cannot read {path}: {err.strerror}') from None
    with f:
        records = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                r = next(records)
            except StopIteration:
                break
            except InvalidMagic:
                raise RecordingError(f'{path} is not an MCAP file') from None
            except TRUNCATED:
                # The file ends inside a record, or inside the magic after the footer: keep
                # what came before, and call it unfinished either way.
                done = False
                break
            except Exception as err:
                # Anything else from the library means damaged bytes: flipped bytes in a test
                # file gave a chunk CRC mismatch, zstd and lz4 frame errors, a huge length.
                raise RecordingError(f'{path} is damaged: {err}') from None
            if isinstance(r, Message):
                ch = channels.get(r.channel_id)
                if ch is None or ch.schema_id not in schemas:
                    raise RecordingError(f'{path} is damaged: a message of an unknown channel')
                if keep(ch.topic):
                    rec.messages.append(RecordedMessage(
                        ch.topic, schemas[ch.schema_id].name, r.log_time, r.publish_time,
                        _decode(path, factory, decoders, ch, schemas, r)))
            elif isinstance(r, Schema):
                schemas[r.id] = rec.schemas[r.name] = r
            elif isinstance(r, Channel):
                channels[r.id] = rec.channels[r.topic] = r
            elif isinstance(r, Attachment):
                rec.attachments[r.name] = r.data
            elif isinstance(r, Footer):
                done = True
    if not done:
        rec.unfinished.append(
            f'{path} was not finished (recorder killed, or disk full): read '
            f'{len(rec.messages) - n0} messages, up to its last complete chunk')


def _decode(path, factory, decoders, channel: Channel, schemas, message: Message) -> Any:
    dec = decoders.get(channel.id)
    if dec is None:
        schema = schemas.get(channel.schema_id)
        dec = decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
        if dec is None:
            raise RecordingError(f'{path}: topic {channel.topic} is not ROS 2 CDR with a '
                                 f'ros2msg schema ({channel.message_encoding})')
    try:
        return dec(message.data)
    except Exception as err:   # the generated decoders raise many kinds; all mean: bad data
        raise RecordingError(f'{path}: a {channel.topic} message does not decode with its '
                             f'schema: {err}') from None


def read_recording(paths: Iterable[Path], topics: Optional[Iterable[str]] = None) -> Recording:
    """Read and decode ``paths`` in the order given; only ``topics`` if given."""
    paths = [Path(p) for p in paths]
    wanted = None if topics is None else set(topics)
    rec = Recording(paths)
    for path in paths:
        _read_one(path, rec, (lambda t: True) if wanted is None else wanted.__contains__)
    return rec
