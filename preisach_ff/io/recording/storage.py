"""
Storage: every rosbag2 bag and ``.mcap``/``.db3`` file opened, and its messages decoded.

A recording is a rosbag2 bag directory (mcap or sqlite3 storage, split into
several files, with file or message compression), or one ``.mcap`` or ``.db3``
file.  :func:`open_bag` returns what it holds (a :class:`Bag`),
:func:`read_messages` decodes the topics asked for, :func:`read_samples` reads
them as samples ``(stamp_ns, names, values)``.  ``rosbags`` is the storage
layer: it finds the files, decompresses and yields the CDR bytes of the topics
asked for, in log time order per file, files in the bag's order.  The bytes are
decoded by the nodes' own codec (:mod:`preisach_ff.io.cdr`), in place; any
other message by ``rosbags``' type system.  Two things ``rosbags`` does not do
are done here with the ``mcap`` library: the metadata records of MCAP files
(the run's parameters file, record ``preisach_ff``), and files without their
summary (a recorder killed mid-run), read up to their last complete message and
listed in :attr:`Bag.truncated` instead of failing.  Every other topic is
skipped (:attr:`Bag.skipped`).  ``rosbags`` costs nothing: reading the three
topics ``analyze`` decodes from a 60 s, 1 kHz run (240 004 messages, zstd
chunks) into the codec takes 2.2 s through ``rosbags`` and 9.0 s through
``mcap.reader`` (``scripts/benchmark_reading.py``, best of 3, on the shared
2-core machine at load 12).  Nothing here prints; every failure is a
:class:`RecordingError` that says what is wrong.
"""

import contextlib
from dataclasses import dataclass, field
import functools
import os
import struct
from typing import Any, Callable, Iterable, Mapping

import yaml

from ...experiment import contract
from ..cdr import CdrError, decode_commands, JointStateCodec, stamp_ns

__all__ = ['RecordingError', 'Bag', 'open_bag', 'read_messages', 'Decoder', 'read_samples',
           'last_diagnostics']


class RecordingError(ValueError):
    """A recording that cannot be read: says what is wrong and what it holds."""


#: Storage of a recording's files, by file name ending.
_STORAGES = {'.mcap': 'mcap', '.db3': 'sqlite3'}


@dataclass
class Bag:
    """
    What a recording holds.

    ``files`` are its storage files in reading order, ``storage`` their kind
    (``mcap`` or ``sqlite3``); ``topics`` maps each topic to its message type,
    ``counts`` to its number of messages; ``metadata`` maps the MCAP metadata
    record names to their dicts; ``skipped`` lists the topics a
    :func:`read_messages` call did not decode; ``truncated`` the ``(file,
    reason)`` of each file read only up to its damage.
    """

    path: str
    files: list
    storage: str = 'mcap'
    topics: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    skipped: list = field(default_factory=list)
    truncated: list = field(default_factory=list)

    def describe(self) -> str:
        """Return ``'topic (type): count, ...'`` for error messages."""
        return ', '.join(f'{t} ({self.topics[t]}): {self.counts.get(t, 0)}'
                         for t in sorted(self.topics)) or 'no topics'


class _Damaged:
    """The complete records of an MCAP file without its summary, read as a stream."""

    def __init__(self, path, err):
        from mcap.records import Channel, Message, Metadata, Schema
        from mcap.stream_reader import StreamReader
        self.path, self.schemas, self.channels, self.metadata = path, {}, {}, []
        self.messages = []
        try:
            with open(path, 'rb') as f:
                for record in StreamReader(f, skip_magic=False).records:
                    if isinstance(record, Schema):
                        self.schemas[record.id] = record
                    elif isinstance(record, Channel):
                        self.channels[record.id] = record
                    elif isinstance(record, Metadata):
                        self.metadata.append(record)
                    elif isinstance(record, Message):
                        self.messages.append(record)
        except Exception:   # noqa: B902  (stop at the damage; keep what came before it)
            pass
        if not self.channels:
            raise RecordingError(f'{path}: recording is corrupt ({err}); no complete message')
        self.reason = (f'read up to its last complete message, {len(self.messages)} '
                       f'messages ({err})')

    def summarize(self, recording):
        for channel in self.channels.values():
            schema_record = self.schemas.get(channel.schema_id)
            recording.topics[channel.topic] = schema_record.name if schema_record else ''
            recording.counts.setdefault(channel.topic, 0)
        for message in self.messages:
            recording.counts[self.channels[message.channel_id].topic] += 1
        for record in self.metadata:
            recording.metadata.setdefault(record.name, dict(record.metadata))
        recording.truncated.append((self.path, self.reason))

    def messages_of(self, topics):
        """Yield ``(topic, type, definition, log_time, data)`` in log time order."""
        found = []
        for record in self.messages:
            channel = self.channels[record.channel_id]
            if channel.topic in topics:
                found.append((record.log_time, channel, record.data))
        for log_time, channel, data in sorted(found, key=lambda item: item[0]):
            schema_record = self.schemas.get(channel.schema_id)
            yield (channel.topic, schema_record.name if schema_record else '',
                   schema_record.data.decode() if schema_record else '', log_time, data)


class _Bag:
    """A storage file or a bag directory opened with ``rosbags``."""

    def __init__(self, path, stack):
        from rosbags.rosbag2 import Reader
        self.path = path
        self.reader = Reader(path)
        self.reader.open()
        stack.callback(self.reader.close)

    def _storages(self):
        storage = self.reader.storage
        return getattr(storage, 'storages', [storage])

    def summarize(self, recording):
        for topic, info in self.reader.topics.items():
            recording.topics[topic] = info.msgtype or ''
            recording.counts[topic] = recording.counts.get(topic, 0) + info.msgcount
        from rosbags.rosbag2.storage_mcap import McapReader
        for storage in self._storages():
            if isinstance(storage, McapReader):
                for name, data in _mcap_metadata(storage.path):
                    recording.metadata.setdefault(name, data)

    def messages_of(self, topics):
        """Yield ``(topic, type, definition, log_time, data)``, log time order per file."""
        connections = [c for c in self.reader.connections if c.topic in topics]
        if not connections:
            return
        for connection, log_time, data in self.reader.messages(connections):
            yield (connection.topic, connection.msgtype, connection.msgdef.data, log_time,
                   data)


def _mcap_metadata(path):
    """Return the ``(name, {key: value})`` metadata records of an MCAP file."""
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        return [(record.name, dict(record.metadata))
                for record in make_reader(f).iter_metadata()]


def _listed_files(path):
    """Return ``(files, storage)`` of a bag directory's ``metadata.yaml``, None without one."""
    meta = os.path.join(path, 'metadata.yaml')
    if not os.path.isfile(meta):
        return None
    try:
        with open(meta) as f:
            doc = yaml.safe_load(f) or {}
        info = doc['rosbag2_bagfile_information']
        files = [os.path.join(path, os.path.basename(p)) for p in info['relative_file_paths']]
        storage = str(info.get('storage_identifier', ''))
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        raise RecordingError(f'{meta}: cannot read bag metadata: {err!r}') from None
    absent = [p for p in files if not os.path.isfile(p)]
    if absent:
        raise RecordingError(f'{path}: metadata.yaml lists missing files {absent}')
    return files, storage


def _storage_of(path):
    storage = _STORAGES.get(os.path.splitext(path)[1])
    if storage is None:
        raise RecordingError(f'{path}: not a recording (an .mcap or .db3 file, or a rosbag2 '
                             'bag directory)')
    return storage


def _open_file(path, stack):
    """Return the source of one storage file: ``rosbags``, or the stream of a damaged MCAP."""
    from rosbags.rosbag2 import ReaderError
    storage = _storage_of(path)
    try:
        return _Bag(path, stack)
    except ReaderError as err:
        if storage != 'mcap':
            raise RecordingError(f'{path}: recording is corrupt ({err})') from None
        return _Damaged(path, err)
    except OSError as err:
        raise RecordingError(f'cannot read recording {path}: {err}') from None


def _open(path, stack):
    """Return ``(recording, sources)`` of a file or bag directory."""
    from rosbags.rosbag2 import ReaderError
    path = os.fspath(path)
    if not os.path.exists(path):
        raise RecordingError(f'cannot read recording {path}: no such file or directory')
    if not os.path.isdir(path):
        recording = Bag(path, [path], _storage_of(path))
        sources = [_open_file(path, stack)]
    else:
        listed = _listed_files(path)
        if listed is None:      # no metadata.yaml (a bag whose recorder was killed)
            files = sorted(os.path.join(path, n) for n in os.listdir(path)
                           if os.path.splitext(n)[1] in _STORAGES)
            if not files:
                raise RecordingError(f'{path}: a directory with no metadata.yaml and no '
                                     '.mcap or .db3 files')
            listed = files, _storage_of(files[0])
        files, storage = listed
        if not files:
            raise RecordingError(f'{path}: the bag lists no storage files')
        recording = Bag(path, files, storage)
        try:
            sources = [_Bag(path, stack)]
        except ReaderError as err:
            if not all(f.endswith('.mcap') for f in files):
                raise RecordingError(f'{path}: {err}') from None
            sources = [_open_file(f, stack) for f in files]   # e.g. one file damaged
        except OSError as err:
            raise RecordingError(f'cannot read recording {path}: {err}') from None
    for source in sources:
        source.summarize(recording)
    return recording, sources


def open_bag(path: str | os.PathLike[str]) -> Bag:
    """Return what a file or bag directory holds: its :class:`Bag`."""
    with contextlib.ExitStack() as stack:
        return _open(path, stack)[0]


@functools.lru_cache(maxsize=1)
def _typestore():
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


def _general_decoder(type_name, definition):
    """
    Return the deserializer of ``type_name`` by ``rosbags``' type system.

    The type is registered from the recording's definition if the Jazzy store
    lacks it.  Bytes after the message are ignored, as rmw ignores them:
    ``rclpy.serialization.serialize_message`` leaves up to 8 bytes of its buffer
    beyond the message, which ``Typestore.deserialize_cdr`` refuses (it allows
    3 of padding), so the message's own deserializer is called.
    """
    store = _typestore()
    if type_name not in store.fielddefs and definition:
        from rosbags.typesys import get_types_from_msg
        store.register(get_types_from_msg(definition, type_name))
    msgdef = store.get_msgdef(type_name)

    def decode(data):
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise CdrError('not plain CDR')
        read = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
        return read(data[4:], 0, msgdef.cls, store)[0]
    return decode


#: A decoder of a topic's messages: ``decode(data, general)`` -> the message in a form
#: of its own; ``general(data)`` is the message object (``rosbags``).
Decoder = Callable[[bytes, Callable[[bytes], Any]], Any]


def read_messages(path: str | os.PathLike[str], topics: Iterable[str],
                  decoders: Mapping[str, Decoder] | None = None
                  ) -> tuple[Bag, dict[str, list[tuple[int, Any]]]]:
    """
    Decode the messages of ``topics`` from a file or bag directory.

    Returns ``(bag, messages)``: the :class:`Bag` and
    ``{topic: [(log_time_ns, message), ...]}`` in log-time order per file, files
    in order.  ``decoders`` maps a topic to a :data:`Decoder` (e.g. read in
    place); other topics give message objects.  Raises :class:`RecordingError`
    listing the topics present when one of ``topics`` is not recorded, and for a
    message that does not decode.
    """
    from rosbags.rosbag2 import ReaderError
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError
    topics = list(topics)
    with contextlib.ExitStack() as stack:
        recording, sources = _open(path, stack)
        missing = [t for t in topics if t not in recording.topics]
        if missing:
            raise RecordingError(f'{recording.path}: recording lacks {", ".join(missing)}; '
                                 f'it has {recording.describe()}')
        recording.skipped = sorted(set(recording.topics) - set(topics))
        messages: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
        general: dict[tuple[str, str], Callable[[bytes], Any]] = {}
        own = decoders or {}
        for source in sources:
            try:
                for topic, type_name, definition, log_time, data in source.messages_of(topics):
                    decode = general.get((topic, type_name))
                    if decode is None:
                        decode = general[topic, type_name] = _general_decoder(type_name,
                                                                              definition)
                    mine = own.get(topic)
                    messages[topic].append(
                        (log_time, decode(data) if mine is None else mine(data, decode)))
            except (ReaderError, SerdeError, TypesysError, CdrError, ValueError, KeyError,
                    struct.error, UnicodeDecodeError) as err:
                raise RecordingError(f'{source.path}: recording is corrupt ({err})') from None
            except OSError as err:
                raise RecordingError(f'cannot read recording {source.path}: {err}') from None
    return recording, messages


class _JointStates:
    """
    Decode one topic's JointState bytes to ``(stamp_ns, names, positions)``.

    In place (:class:`~preisach_ff.io.cdr.JointStateCodec`) while the layout is
    that of the message before, which a run's messages are; any other message
    the general way, whose layout the next ones are then read against.  With
    ``once`` (the topic in the metadata record ``preisach_ff_names``, a recorder
    with ``names: first``): a message with an empty ``name[]`` and as many
    positions as the topic's first message has names has those names.
    """

    def __init__(self, once=False):
        self._codec = None
        self._first = None if once else []

    def __call__(self, data, general):
        fast = self._codec.decode(data) if self._codec is not None else None
        if fast is not None:
            return fast[0], self._codec.names, fast[1].tolist()
        msg = general(data)
        names, named = list(msg.name), True
        if self._first is None:
            self._first = names
        elif not names and self._first and len(msg.position) == len(self._first):
            names, named = self._first, False
        if self._codec is None or names != self._codec.names or named != self._codec.named:
            self._codec = JointStateCodec(names, named)
        return stamp_ns(msg.header.stamp), names, list(msg.position)


def _commands(data, general):
    """Decode Float64MultiArray bytes to ``(stamp_ns or None, None, values)``."""
    stamp, values = decode_commands(data)
    return stamp, None, values.tolist()


#: Message types read as samples ``(stamp_ns, names or None, values)``, and their decoders
#: (of ``once``: whether the topic's names are in its first message only).
_SAMPLE_DECODERS = {'sensor_msgs/msg/JointState': _JointStates,
                    'std_msgs/msg/Float64MultiArray': lambda once: _commands}


def read_samples(path: str | os.PathLike[str], topics: Iterable[str], kinds: Iterable[str]
                 ) -> tuple[Bag, dict[str, list[tuple[int, Any]]]]:
    """
    Read ``topics`` as samples ``(stamp_ns, names or None, values)``: ``(bag, messages)``.

    Each topic must be of a type in ``kinds`` (JointState or Float64MultiArray)
    and hold a message; :class:`RecordingError` says which does not.
    """
    topics, kinds = list(topics), tuple(kinds)
    recording = open_bag(path)
    for topic in topics:
        kind = recording.topics.get(topic)
        if kind is not None and kind not in kinds:
            raise RecordingError(f'{path}: {topic} is {kind}, not {" or ".join(kinds)}; '
                                 f'it has {recording.describe()}')
    once = recording.metadata.get(contract.NAMES_METADATA, {})
    decoders = {t: _SAMPLE_DECODERS[recording.topics[t]](once.get(t) == 'first')
                for t in topics if t in recording.topics}
    recording, messages = read_messages(path, topics, decoders)
    empty = [t for t in topics if not messages[t]]
    if empty:
        raise RecordingError(f'{path}: recording has no messages on {", ".join(empty)}; '
                             f'it has {recording.describe()}')
    return recording, messages


def last_diagnostics(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """Return ``{hardware_id: {key: value}}``, each node's last recorded ``/diagnostics``."""
    last: dict[str, dict[str, str]] = {}
    topic = contract.DIAGNOSTICS
    for _, msg in read_messages(path, [topic])[1][topic]:
        for status in msg.status:
            last[status.hardware_id] = {kv.key: kv.value for kv in status.values}
    return last
