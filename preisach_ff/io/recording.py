"""
Recordings: every rosbag2 bag and ``.mcap`` file read, and the run's MCAP files written.

**Reading** (:func:`open_recording`, :func:`read_messages`, and on top of them
:func:`read_run`, :func:`read_recording`, :func:`read_open_loop`,
:func:`last_diagnostics`).  A recording is a rosbag2 bag directory (mcap or
sqlite3 storage, split into several files, with file or message compression),
or one ``.mcap`` or ``.db3`` file.  ``rosbags`` is the storage layer: it finds
the files, decompresses and yields the CDR bytes of the topics asked for, in log
time order per file, files in the bag's order.  The bytes are decoded by the
nodes' own codec (:mod:`preisach_ff.io.cdr`), in place; any other message by
``rosbags``' type system.  Two things ``rosbags`` does not do are done here with
the ``mcap`` library: the metadata records of MCAP files (the run's parameters
file, record ``preisach_ff``), and files without their summary (a recorder
killed mid-run), read up to their last complete message and listed in
:attr:`Recording.truncated` instead of failing.  Every other topic is skipped
(:attr:`Recording.skipped`).  ``rosbags`` costs nothing: reading the three
topics ``analyze`` decodes from a 60 s, 1 kHz run (240 004 messages, zstd
chunks) into the codec takes 2.2 s through ``rosbags`` and 9.0 s through
``mcap.reader`` (``scripts/benchmark_reading.py``, best of 3, on the shared
2-core machine at load 12).

**Pairing** is :mod:`preisach_ff.experiment.pairing`, the one policy (by stamp,
else by order) of :func:`read_run` (``analyze``, the soak) and
:func:`read_open_loop` (``identify``).

**Writing** (:class:`McapWriter`, :func:`write_recording`,
:func:`write_open_loop`).  The recorder node and ``simulate`` write single MCAP
files as rosbag2's Jazzy MCAP storage plugin does: profile ``ros2``, one
``ros2msg`` schema per type (the installed ``.msg`` text, then every dependency
after a line of 80 ``=`` and ``MSG: pkg/Type``; fields parsed by
``rosidl_adapter``), one ``cdr`` channel per topic with the
``offered_qos_profiles`` rosbag2 writes, chunks with CRCs, message indexes,
statistics and a summary.  Every finished chunk goes straight to the operating
system (the file is unbuffered), and :meth:`McapWriter.flush` finishes the open
chunk early (the recorder calls it every second), so a SIGKILL loses at most
the open chunk.  ``rosbags``' writer is not used there although it costs a
little less (11.1 against 13.7 us per message, same benchmark): it writes bag
directories whose ``metadata.yaml`` appears only at close (a killed recorder
would leave no readable bag, where the recorder's single file reads back up to
its last flush), and it cannot flush a chunk.  With mcap 1.6.0 (pinned)
:meth:`McapWriter.write` appends the Message record, statistics and message index
itself, as ``Writer.add_message`` does, in fewer interpreter steps: 5.0 -> 1.7 us
per message, four messages a 1 kHz sample, about 1.3 % of a core of the recorder
(``scripts/profile_callback.py --node bench``, under load); any other mcap version
takes ``add_message`` itself, and ``test/test_recording.py`` compares the two
files byte for byte.

Offline use (no ROS process; ``rclpy`` only serializes)::

    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from preisach_ff.io.recording import McapWriter

    with McapWriter('run.mcap') as writer:
        writer.add_channel('/reference', 'sensor_msgs/msg/JointState')
        msg = JointState(name=['j0'], position=[0.25])
        msg.header.stamp.sec = 12
        writer.write('/reference', serialize_message(msg), log_time_ns=12_000_000_000)

``publish_time`` defaults to the ``std_msgs/Header`` stamp of the message (if its
type starts with one), otherwise to ``log_time``.  Nothing here imports
``rclpy`` or prints; every failure is a :class:`RecordingError` (or, writing,
``OSError``/``ValueError``) that says what is wrong.
"""

import contextlib
import datetime
import errno
import functools
import importlib.metadata
import json
import os
import struct
import sys
import tempfile
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
import yaml

from .. import __version__
from ..core.metrics import chirp_frequency
from ..experiment import contract, params_file, schema
from ..experiment.pairing import match, pair, Pairing
from ..experiment.run import Run, run_info
from .cdr import (CdrError, decode_commands, decode_string, encode_commands, encode_string,
                  header_stamp_ns, JointStateCodec, stamp_ns)

__all__ = ['RecordingError', 'Recording', 'open_recording', 'read_messages', 'ROLES',
           'RecordedRun', 'resolve_topics', 'read_run', 'read_recording', 'read_open_loop',
           'read_runs', 'RUN_COLUMNS', 'COMMAND_TYPES', 'last_diagnostics',
           'experiment_metadata', 'COMPRESSIONS',
           'DefinitionNotFoundError', 'resolve_output', 'McapWriter', 'write_recording',
           'write_open_loop']


# ============================================================================ reading
class RecordingError(ValueError):
    """A recording that cannot be read: says what is wrong and what it holds."""


#: Storage of a recording's files, by file name ending.
_STORAGES = {'.mcap': 'mcap', '.db3': 'sqlite3'}


@dataclass
class Recording:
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
        recording = Recording(path, [path], _storage_of(path))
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
        recording = Recording(path, files, storage)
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


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Return the :class:`Recording` summary of a file or bag directory."""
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
                  ) -> tuple[Recording, dict[str, list[tuple[int, Any]]]]:
    """
    Decode the messages of ``topics`` from a file or bag directory.

    Returns ``(recording, messages)``: the :class:`Recording` summary and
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


def _read_samples(path, topics, kinds):
    """Read ``topics`` as samples (types in ``kinds``); return ``(recording, messages)``."""
    recording = open_recording(path)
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


#: The recorded topics of a closed-loop run, by role.
ROLES = ('reference', 'state', 'output')


@dataclass
class RecordedRun:
    """
    A recorded closed-loop run: the paired samples, what is missing, and what was read.

    ``run`` holds the complete samples; ``pairing`` the
    :class:`~preisach_ff.experiment.pairing.Pairing` with the loss counts;
    ``topics`` the recorded topic of each role; ``recording`` the
    :class:`Recording` (``skipped`` lists the topics not decoded).
    """

    run: Run
    pairing: Pairing
    topics: dict
    recording: Recording

    @property
    def complete(self) -> bool:
        """Return whether no sample is missing and no file was truncated."""
        return self.pairing.missing == 0 and not self.recording.truncated

    def describe(self) -> list[str]:
        """Return the loss accounting as summary lines."""
        lines = self.pairing.describe().splitlines()
        topics = ', '.join(f'{role} {name}' for role, name in self.topics.items())
        lines.append(f'topics: {topics}; skipped: {", ".join(self.recording.skipped) or "none"}')
        lines += [f'TRUNCATED recording: {path} {reason}'
                  for path, reason in self.recording.truncated]
        return lines

    def report(self) -> dict[str, Any]:
        """Return the loss counts and topics for metrics.json."""
        return {**self.pairing.counts(), 'topics': dict(self.topics),
                'skipped_topics': list(self.recording.skipped),
                'truncated': [path for path, _ in self.recording.truncated]}


def _match_role(recording_topics, role):
    """Return the recorded topic of ``role`` (its name, possibly under a namespace)."""
    suffix = contract.TOPICS[role].recorded.strip('/')
    for topic in sorted(recording_topics):
        name = topic.strip('/')
        if name == suffix or name.endswith('/' + suffix):
            return topic
    return contract.TOPICS[role].recorded


def resolve_topics(recording_topics: Iterable[str],
                   topics: Mapping[str, str | None] | None = None) -> dict[str, str]:
    """
    Return ``{role: recorded topic}`` for :data:`ROLES`.

    ``topics`` maps roles to names given by the user (used as they are, with a
    leading ``/`` added); the others are the contract's names, also found under
    a namespace (``/robot/reference``).
    """
    given = {role: name for role, name in (topics or {}).items() if name}
    return {role: '/' + given[role].lstrip('/') if role in given
            else _match_role(recording_topics, role) for role in ROLES}


def _in_order(messages):
    return [sample for _, sample in sorted(messages, key=lambda item: item[0])]


def read_run(path: str | os.PathLike[str], topics: Mapping[str, str | None] | None = None,
             chirp: bool | None = None, reference_timeout: float | None = None
             ) -> RecordedRun:
    """
    Read and pair a recorded closed-loop run (``preisach-ff analyze``).

    Parameters
    ----------
    path : str
        A rosbag2 bag directory, or an ``.mcap`` or ``.db3`` file.
    topics : dict, optional
        Recorded topic names by role (``reference``, ``state``, ``output``) for
        recordings made by other setups; default the contract's names.
    chirp : bool, optional
        Force (True) or forbid (False) the chirp frequency axis; default: detect.
    reference_timeout : float, optional
        A reference stamp step longer than this (s) is a pause, not a loss;
        default the compensator's default ``reference_timeout``.

    Returns
    -------
    RecordedRun

    Raises
    ------
    RecordingError
        When a needed topic is missing (the message lists the topics present),
        or no sample is complete.  A truncated file is read up to its last
        complete message (``recording.truncated`` says so).

    """
    present = open_recording(path).topics
    names = resolve_topics(present, topics)
    wanted = list(dict.fromkeys(names.values()))
    recording, messages = _read_samples(path, wanted, ('sensor_msgs/msg/JointState',))
    models = _model_announcements(path, present)
    refs, states, outputs = (_in_order(messages[names[role]]) for role in ROLES)
    if reference_timeout is None:
        reference_timeout = schema.defaults('compensator')['reference_timeout']
    channels = refs[0][1]
    try:
        paired = pair(refs, states, outputs, channels, gap_ns=reference_timeout * 1e9)
    except ValueError as err:
        raise RecordingError(f'{path}: {err}; topics {names}') from None
    if len(paired.stamps_ns) < 1:
        raise RecordingError(
            f'{path}: no reference has both a compensator state and an output '
            f'({paired.missing_commands} of {len(refs)} references lack a state, '
            f'{paired.missing_outputs} states lack an output; read {recording.describe()})')
    metadata = recording.metadata.get(contract.METADATA_NAME, {})
    stamps = paired.stamps_ns
    t = (stamps - stamps[0]) * 1e-9
    info = json.loads(metadata.get('info', '{}'))
    info = {key: info.get(key) for key in contract.INFO_KEYS + ('amplitude',)}
    info['config_path'] = metadata.get('config_path')
    if metadata.get('model_path'):     # a launch's model:= (recorder experiment_files)
        info['model_path'] = metadata['model_path']
    if len(t) > 1:
        info['reference_rate_hz'] = round(float(1.0 / np.median(np.diff(t))), 6)
    freq = chirp_frequency(t, paired.r[:, 0]) if chirp is not False else None
    if chirp and freq is None:
        raise RecordingError(f'{path}: the reference is not a linear chirp')
    if freq is not None and info['amplitude'] is None:
        info['amplitude'] = float(np.max(np.abs(paired.r[:, 0])))
    run = Run(channels, t, paired.r, paired.u, paired.y_model, paired.y, freq, info,
              models=models, stamp0_ns=int(stamps[0]))
    return RecordedRun(run, paired, names, recording)


def _model_announcements(path, present):
    """
    Return the compensator's model announcements in a recording, in order, each once.

    :data:`~preisach_ff.experiment.contract.MODEL_TOPIC` (also under a
    namespace); none when it was not recorded.  A late subscriber of the
    transient-local topic may have recorded one twice.
    """
    suffix = contract.MODEL_TOPIC.recorded.strip('/')
    topic = next((t for t in sorted(present) if t.strip('/') == suffix
                  or t.strip('/').endswith('/' + suffix)), None)
    if topic is None:
        return []
    _, messages = read_messages(path, [topic], {topic: lambda data, general: decode_string(
        data)})
    out: list[str] = []
    for _, text in sorted(messages[topic], key=lambda item: item[0]):
        if text not in out:
            out.append(text)
    return out


def read_recording(path: str | os.PathLike[str], chirp: bool | None = None,
                   topics: Mapping[str, str | None] | None = None) -> Run:
    """Return the :class:`~preisach_ff.experiment.run.Run` of a recording (:func:`read_run`)."""
    return read_run(path, topics=topics, chirp=chirp).run


#: Message types read as commands (and, in the other order of preference, as outputs).
COMMAND_TYPES = ('std_msgs/msg/Float64MultiArray', 'sensor_msgs/msg/JointState')

#: One channel's samples of an open-loop run: the times (None without), commands, outputs.
OpenLoopPairs = tuple[NDArray[np.floating] | None, NDArray[np.floating], NDArray[np.floating]]


def read_open_loop(path: str | os.PathLike[str],
                   command_topic: str = contract.TOPICS['commands'].recorded,
                   output_topic: str = contract.TOPICS['output'].recorded,
                   channel: str | int | None = None, delay: float | None = None
                   ) -> tuple[dict[str, OpenLoopPairs], list[str]]:
    """
    Return ``({channel: (t or None, u, y)}, notes)``: an actuator's commands and outputs.

    The input of ``preisach-ff identify``: a recording (commands
    ``std_msgs/Float64MultiArray``, one value per channel in the ``channels``
    order of the recording's ``preisach_ff`` metadata, or ``sensor_msgs/JointState``;
    outputs ``JointState`` or ``Float64MultiArray``) or a CSV file whose header
    names the columns ``u,y`` or ``t,u,y`` (rows in time order; a ``run`` or
    ``segment`` column is read by :func:`read_runs`).  Without
    ``delay`` a command pairs with its output by
    :func:`~preisach_ff.experiment.pairing.match` (the output of its stamp, else
    the k-th output with the k-th command); with ``delay`` every command at log
    time ``t`` takes the output interpolated at ``t + delay``.  ``channel`` is a
    channel name or element index (default every channel; for a CSV file the
    name of its one channel, default ``actuator``); ``t`` are seconds from the
    first command (None for a CSV file without ``t``).  ``notes`` say what was
    paired by order, missing, or truncated.  Raises :class:`RecordingError`
    naming what is missing or mismatched.
    """
    path = os.fspath(path)
    if os.path.isfile(path) and path.lower().endswith('.csv'):
        return _csv(path, delay, channel), []
    return _open_loop(path, command_topic, output_topic, channel, delay)


def _csv_table(path):
    """Return ``(header, rows)`` of a CSV file with the columns u and y."""
    try:
        with open(path) as f:
            header = [h.strip().lower() for h in f.readline().split(',')]
        if 'u' not in header or 'y' not in header:
            raise RecordingError(f'{path}: the CSV header must name the columns u,y or '
                                 f't,u,y (got {",".join(header)})')
        data = np.genfromtxt(path, delimiter=',', skip_header=1, ndmin=2)
    except (OSError, ValueError) as err:
        raise RecordingError(f'cannot read {path}: {err}') from None
    if data.size == 0:
        raise RecordingError(f'{path}: no data rows')
    if data.shape[1] != len(header):
        raise RecordingError(f'{path}: {data.shape[1]} columns in the rows but '
                             f'{len(header)} in the header')
    return header, data


#: Names of a CSV file's run column (a label per row, each change starting a run).
RUN_COLUMNS = ('run', 'segment')


def read_runs(path: str | os.PathLike[str],
              t: NDArray[np.floating] | None = None) -> NDArray[np.floating] | None:
    """
    Return the run labels of a CSV file's pairs (its ``run``/``segment`` column), or None.

    None for a recording or a CSV file without such a column; ``t`` are the
    times of the pairs (:func:`read_open_loop`: with ``delay`` fewer rows,
    found by their time).  A label that is not a number is refused.
    """
    path = os.fspath(path)
    if not (os.path.isfile(path) and path.lower().endswith('.csv')):
        return None
    header, data = _csv_table(path)
    name = next((c for c in RUN_COLUMNS if c in header), None)
    if name is None:
        return None
    runs = data[:, header.index(name)]
    if not np.all(np.isfinite(runs)):
        raise RecordingError(f'{path}: the {name} column must hold a number in every row')
    if t is not None and len(t) != len(runs):
        runs = runs[np.searchsorted(data[:, header.index('t')], t)]
    return runs


def _csv(path, delay, channel):
    header, data = _csv_table(path)
    u, y = data[:, header.index('u')], data[:, header.index('y')]
    if 't' not in header:
        if delay:
            raise RecordingError(f'{path}: --delay needs a time column t')
        return {channel or 'actuator': (None, u, y)}
    t = data[:, header.index('t')]
    if delay:
        u, y, t = _shift(t, u, t, y, delay)
    return {channel or 'actuator': (t, u, y)}


def _shift(t_u, u, t_y, y, delay):
    """Pair each command at ``t`` with the output interpolated at ``t + delay``."""
    ok = np.isfinite(t_y) & np.isfinite(y)
    t_y, y = t_y[ok], y[ok]
    when = t_u + (delay or 0.0)
    inside = (when >= t_y[0]) & (when <= t_y[-1])
    return u[inside], np.interp(when[inside], t_y, y), t_u[inside]


def _recorded_channels(metadata):
    """Return the channels of the run's parameters file in the metadata record, or None."""
    text = metadata.get(contract.METADATA_NAME, {}).get('config_yaml')
    if not text:
        return None
    try:
        return list(params_file.load_text(text)['reference_generator']['channels'])
    except schema.ConfigError:
        return None


def _columns(messages, names):
    """Return ``(log_times_ns, stamps_ns, {name: values})`` of samples (NaN where absent)."""
    times = np.array([t for t, _ in messages], dtype=np.int64)
    stamps, out = [], {name: [] for name in names}
    for _, (stamp, keys, values) in messages:
        row = dict(zip(names if keys is None else keys, values))
        stamps.append(stamp)
        for name in names:
            out[name].append(row.get(name, np.nan))
    return times, stamps, {k: np.asarray(v, dtype=float) for k, v in out.items()}


def _open_loop(path, command_topic, output_topic, channel, delay):
    topics = (command_topic, output_topic)
    recording, messages = _read_samples(path, topics, COMMAND_TYPES)
    notes = [f'TRUNCATED recording {file}: {reason}; fitting what it holds'
             for file, reason in recording.truncated]
    commands, outputs = (messages[t] for t in topics)
    first = commands[0][1]
    if first[1] is not None:
        every = list(first[1])
    else:   # element names: the recorded channels, else the output's joint names
        width = len(first[2])
        every = next((names for names in (_recorded_channels(recording.metadata),
                                          outputs[0][1][1])
                      if names and len(names) == width), [str(k) for k in range(width)])
    names = every
    if channel is not None:
        channel = str(channel)
        if channel in every:
            names = [channel]
        elif channel.isdigit() and int(channel) < len(every):
            names = [every[int(channel)]]
        else:
            raise RecordingError(f'{path}: no channel {channel!r}; the commands '
                                 f'have {", ".join(every)}')
    t_u, s_u, u = _columns(commands, every)
    t_y, s_y, y = _columns(outputs, every)
    missing = [n for n in names if np.all(np.isnan(y[n]))]
    if missing:
        raise RecordingError(f'{path}: {output_topic} has no {", ".join(missing)}; '
                             f'it has {recording.describe()}')
    t0 = t_u[0]
    tu, ty = (t_u - t0) * 1e-9, (t_y - t0) * 1e-9
    if delay is not None:
        pairs = {}
        for name in names:
            uu, yy, tt = _shift(tu, u[name], ty, y[name], delay)
            pairs[name] = (tt, uu, yy)
        return pairs, notes
    found = match(s_u, s_y)
    i, j = found.samples, found.outputs
    if found.order_paired:
        notes.append(f'{found.order_paired} outputs paired by order (their stamps match no '
                     'command)')
    if len(i) < len(commands):
        notes.append(f'{len(commands) - len(i)} of {len(commands)} commands have no output')
    return {name: (tu[i], u[name][i], y[name][j]) for name in names}, notes


def last_diagnostics(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """Return ``{hardware_id: {key: value}}``, each node's last recorded ``/diagnostics``."""
    last: dict[str, dict[str, str]] = {}
    topic = contract.DIAGNOSTICS
    for _, msg in read_messages(path, [topic])[1][topic]:
        for status in msg.status:
            last[status.hardware_id] = {kv.key: kv.value for kv in status.values}
    return last


# ============================================================================ writing
#: Compression names accepted by :class:`McapWriter` (the recorder's ``compression``).
COMPRESSIONS: tuple[str, ...] = next(p.choices for p in schema.SCHEMAS['recorder']
                                     if p.name == 'compression') or ()

#: Separator line that rosbag2 puts before each dependency definition.
_DEFINITION_SEPARATOR = '=' * 80

# rmw's enum values (as in rmw/types.h) and the names rosbag2 Jazzy writes for them
# (rmw_qos_*_policy_to_str; 'unknown' for the UNKNOWN values).
_QOS_ENUMS = {
    'history': {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'},
    'reliability': {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                    4: 'best_available'},
    'durability': {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
                   4: 'best_available'},
    'liveliness': {0: 'system_default', 1: 'automatic', 3: 'manual_by_topic', 4: 'unknown',
                   5: 'best_available'},
}
_QOS_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')
_QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
             'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions')

#: Profile assumed when the offered QoS is unknown: rclcpp's default publisher profile.
_DEFAULT_QOS = {
    'history': 'keep_last', 'depth': 10, 'reliability': 'reliable',
    'durability': 'volatile', 'deadline': 0, 'lifespan': 0,
    'liveliness': 'system_default', 'liveliness_lease_duration': 0,
    'avoid_ros_namespace_conventions': False,
}


class DefinitionNotFoundError(LookupError):
    """No ``.msg`` file was found for a message type."""


def _split_type_name(type_name):
    """Split ``'pkg/msg/Type'`` or ``'pkg/Type'`` into ``(pkg, Type)``; ValueError if neither."""
    parts = type_name.split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        parts = [parts[0], parts[2]]
    if len(parts) != 2 or not all(p.isidentifier() and p.isascii() for p in parts):
        raise ValueError(f"not a message type name: '{type_name}' (want 'pkg/msg/Type')")
    return parts[0], parts[1]


def _share_prefixes():
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for prefix in (sys.prefix, sys.base_prefix):
        if prefix not in prefixes:
            prefixes.append(prefix)
    return tuple(prefixes)


@functools.lru_cache(maxsize=None)
def _msg_spec(package, name, prefixes):
    """Return ``(text, MessageSpecification)`` of an installed ``.msg`` file."""
    from rosidl_adapter.parser import parse_message_string  # type: ignore[import-untyped]
    for prefix in prefixes:
        path = os.path.join(prefix, 'share', package, 'msg', name + '.msg')
        if os.path.isfile(path):
            with open(path, encoding='utf-8') as stream:
                text = stream.read()
            return text, parse_message_string(package, name, text)
    raise DefinitionNotFoundError(
        f'no definition {package}/msg/{name}.msg under share/ of {list(prefixes)}')


def _field_types(spec):
    """Return the ``'pkg/Type'`` of each field of a message (None for primitive ones)."""
    return [None if f.type.is_primitive_type() else f'{f.type.pkg_name}/{f.type.type}'
            for f in spec.fields]


def _message_definition(type_name):
    """
    Return the ``ros2msg`` schema text of a message type, as rosbag2 Jazzy writes it.

    The ``.msg`` text, then for each dependency (recursively, each once, sorted
    per level) an empty line, a line of 80 ``=``, a line ``MSG: pkg/Type`` and
    the dependency's ``.msg`` text.  Raises :class:`DefinitionNotFoundError` if
    a ``.msg`` file is missing, ValueError for a name that is not a message type.
    """
    prefixes = _share_prefixes()
    seen = set()

    def append(package, name, depth):
        if depth > 50:
            raise ValueError(f'message definition of {type_name} is too deeply nested')
        text, spec = _msg_spec(package, name, prefixes)
        result = text
        for dep in sorted({t for t in _field_types(spec) if t is not None}):
            if dep not in seen:
                seen.add(dep)
                result += f'\n{_DEFINITION_SEPARATOR}\nMSG: {dep}\n'
                result += append(*dep.split('/'), depth + 1)
        return result

    return append(*_split_type_name(type_name), 0)


def _has_header(type_name):
    """Return whether the first field of a message type is a ``std_msgs/Header``."""
    package, name = _split_type_name(type_name)
    types = _field_types(_msg_spec(package, name, _share_prefixes())[1])
    return bool(types) and types[0] == 'std_msgs/Header'


def _qos_enum(key, value):
    names = _QOS_ENUMS[key]
    if isinstance(value, str):
        name = value.lower()
        if name not in names.values():
            raise ValueError(f'unknown QoS {key} {value!r}; one of {sorted(names.values())}')
        return name
    try:
        return names[int(value)]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f'unknown QoS {key} {value!r}') from None


def _qos_duration(key, value):
    if value is None:
        return 0, 0
    if isinstance(value, dict):
        return int(value['sec']), int(value['nsec'])
    nanoseconds = getattr(value, 'nanoseconds', value)
    if not isinstance(nanoseconds, int) or nanoseconds < 0:
        raise ValueError(f'QoS {key} must be nanoseconds >= 0 or {{sec, nsec}}, not {value!r}')
    return divmod(nanoseconds, 1_000_000_000)


def _qos_profile(profile):
    if not isinstance(profile, dict):  # e.g. rclpy.qos.QoSProfile
        profile = {key: getattr(profile, key) for key in _QOS_KEYS}
    unknown = set(profile) - set(_QOS_KEYS)
    if unknown:
        raise ValueError(f'unknown QoS keys {sorted(unknown)}; known: {list(_QOS_KEYS)}')
    profile = {**_DEFAULT_QOS, **profile}
    lines = []
    for key in _QOS_KEYS:
        value = profile[key]
        if key in _QOS_ENUMS:
            lines.append(f'{key}: {_qos_enum(key, value)}')
        elif key in _QOS_DURATIONS:
            sec, nsec = _qos_duration(key, value)
            lines += [f'{key}:', f'  sec: {sec}', f'  nsec: {nsec}']
        elif key == 'depth':
            lines.append(f'depth: {int(value)}')
        else:
            lines.append(f'{key}: {"true" if value else "false"}')
    return '- ' + '\n  '.join(lines)


def _qos_metadata(profiles=None):
    r"""
    Serialize offered QoS profiles as rosbag2 Jazzy does (``offered_qos_profiles``).

    ``profiles`` is one profile or a list (one per publisher): a dict with keys
    of :data:`_QOS_KEYS` (missing ones: :data:`_DEFAULT_QOS`), or an object with
    these attributes such as ``rclpy.qos.QoSProfile``; policies are names
    (``'reliable'``) or rmw enum values, durations nanoseconds, objects with
    ``nanoseconds`` or ``{'sec', 'nsec'}``; None is ``[_DEFAULT_QOS]``.  Returns
    YAML as yaml-cpp emits it for metadata version 9
    (``'- history: keep_last\n  depth: 10\n  ...'``), ``'[]'`` for an empty list.
    """
    if profiles is None:
        profiles = [_DEFAULT_QOS]
    elif isinstance(profiles, dict) or not isinstance(profiles, (list, tuple)):
        profiles = [profiles]
    if not profiles:
        return '[]'
    return '\n'.join(_qos_profile(p) for p in profiles)


def resolve_output(path: str | os.PathLike[str],
                   now: datetime.datetime | None = None) -> str:
    """
    Return the MCAP file path for ``path``: a file, or ``run-<UTC>.mcap`` in a directory.

    ``path`` is a file path, or an existing directory (or one ending with ``/``,
    created later by :class:`McapWriter`); ``now`` the time for the file name
    (default the current UTC time).  Returns ``path`` itself, or
    ``<path>/run-YYYYmmddTHHMMSSZ.mcap``.
    """
    path = os.path.expanduser(os.fspath(path))
    if not path:
        raise ValueError('empty MCAP output path')
    if os.path.isdir(path) or path.endswith(os.sep):
        now = now or datetime.datetime.now(datetime.timezone.utc)
        if now.tzinfo is not None:
            now = now.astimezone(datetime.timezone.utc)
        return os.path.join(path, now.strftime('run-%Y%m%dT%H%M%SZ.mcap'))
    return path


class _UnbufferedFile:
    """Write-through file: the mcap writer's records reach the OS at once."""

    def __init__(self, raw):
        self._raw = raw

    def write(self, data):
        view = memoryview(data)
        while view:
            view = view[self._raw.write(view):]
        return len(data)

    def tell(self):
        return self._raw.tell()

    def flush(self):
        pass

    def fileno(self):
        return self._raw.fileno()

    def close(self):
        self._raw.close()


def _open_output(path, exclusive):
    directory = os.path.dirname(path)
    try:
        if directory:
            os.makedirs(directory, exist_ok=True)
        if not exclusive:
            return path, open(path, 'wb', buffering=0)
        stem, ext = os.path.splitext(path)
        for index in range(1000):
            candidate = path if index == 0 else f'{stem}-{index}{ext}'
            try:
                return candidate, open(candidate, 'xb', buffering=0)
            except FileExistsError:
                continue
        raise OSError(errno.EEXIST, 'too many files with this name')
    except OSError as err:
        raise OSError(err.errno, f"cannot open MCAP output '{path}' for writing: "
                                 f'{err.strerror or err}') from err


#: The mcap package's version (the writer's shortcut is that of this one's internals).
_MCAP_VERSION = importlib.metadata.version('mcap')
#: An MCAP Message record up to its data: opcode, record length, channel id, sequence,
#: log time, publish time.
_MESSAGE_HEAD = struct.Struct('<BQHIQQ').pack
_OPCODE_MESSAGE = 0x05


class McapWriter:
    """
    Write ROS 2 CDR messages to an MCAP file with the rosbag2 ``ros2`` profile.

    Parameters
    ----------
    path : str or os.PathLike
        Output file, or a directory for a new ``run-<UTC time>.mcap``
        (see :func:`resolve_output`).  Missing parent directories are created.
    chunk_size : int
        Uncompressed chunk size in bytes; a chunk is written once it is full.
    compression : {'zstd', 'lz4', 'none'}
        Chunk compression.
    library : str, optional
        Writer name in the MCAP header; default ``'preisach_ff <version>'``.

    Raises
    ------
    ValueError
        For a bad ``compression`` or ``chunk_size``.
    OSError
        If the file cannot be created; the message names the path.

    Notes
    -----
    Not thread-safe.  Use as a context manager or call :meth:`close`: only a closed file
    has its summary (statistics, indexes).

    """

    def __init__(self, path: str | os.PathLike[str], chunk_size: int = 1024 * 1024,
                 compression: str = 'zstd', library: str | None = None) -> None:
        from mcap.writer import CompressionType, Writer
        if compression not in COMPRESSIONS:
            raise ValueError(f'compression must be one of {sorted(COMPRESSIONS)}, '
                             f'not {compression!r}')
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise ValueError(f'chunk_size must be a positive int, not {chunk_size!r}')
        resolved = resolve_output(path)
        exclusive = resolved != os.path.expanduser(os.fspath(path))
        self.path, raw = _open_output(resolved, exclusive)
        self._stream = _UnbufferedFile(raw)
        self._writer = Writer(self._stream, chunk_size=chunk_size,
                              compression=CompressionType[compression.upper()])
        self._writer.start(profile='ros2', library=library or f'preisach_ff {__version__}')
        self._chunk_size = chunk_size
        self._add_message = self._message_adder()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._header: dict[str, bool] = {}
        self._counts: dict[str, int] = {}
        self._closed = False

    @property
    def counts(self) -> dict[str, int]:
        """Return the number of messages written per topic (a new dict)."""
        return dict(self._counts)

    @property
    def closed(self) -> bool:
        """Return whether :meth:`close` was called."""
        return self._closed

    def add_channel(self, topic: str, type_name: str, qos: Any = None,
                    type_hash: str | None = None) -> int:
        """
        Register a topic; return its channel id (the same id again for a known topic).

        Parameters
        ----------
        topic : str
            Topic name as recorded (rosbag2 records fully qualified names: ``'/reference'``).
        type_name : str
            Message type, ``'pkg/msg/Type'``.
        qos : dict, object, list or None
            Offered QoS profile(s) of the publishers (a dict of rosbag2's keys, an
            ``rclpy.qos.QoSProfile``, a list of those; default rclcpp's default profile).
        type_hash : str, optional
            ``'RIHS01_...'`` type hash, stored as channel metadata ``topic_type_hash``.

        Raises
        ------
        ValueError
            If ``topic`` is known with another type, or ``type_name`` is malformed.
        DefinitionNotFoundError
            If the ``.msg`` files of the type are not installed.

        """
        self._check_open()
        type_name = '%s/msg/%s' % _split_type_name(type_name)
        if topic in self._channels:
            channel_id, known_type = self._channels[topic]
            if known_type != type_name:
                raise ValueError(f'topic {topic} is already recorded as {known_type}')
            return channel_id
        metadata = {'offered_qos_profiles': _qos_metadata(qos)}
        if type_hash:
            metadata['topic_type_hash'] = str(type_hash)
        if type_name not in self._schemas:
            data = _message_definition(type_name).encode('utf-8')
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding='ros2msg', data=data)
            self._header[type_name] = _has_header(type_name)
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[type_name],
            metadata=metadata)
        self._channels[topic] = (channel_id, type_name)
        self._counts[topic] = 0
        return channel_id

    def write(self, topic: str, cdr_bytes: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """
        Append one serialized message.

        Parameters
        ----------
        topic : str
            A topic registered with :meth:`add_channel`.
        cdr_bytes : bytes
            The CDR-serialized message (``rclpy.serialization.serialize_message`` or a
            raw subscription).
        log_time_ns : int
            Receive time in nanoseconds since the epoch.
        publish_time_ns : int, optional
            Publish time; default the header stamp (types starting with a
            ``std_msgs/Header``, stamp > 0), else ``log_time_ns``.

        """
        self._check_open()
        try:
            channel_id, type_name = self._channels[topic]
        except KeyError:
            raise ValueError(f'unknown topic {topic}: call add_channel() first') from None
        if not isinstance(cdr_bytes, bytes):
            cdr_bytes = bytes(cdr_bytes)
        if publish_time_ns is None:
            publish_time_ns = (self._header[type_name] and header_stamp_ns(cdr_bytes)) \
                or log_time_ns
        sequence = self._counts[topic]
        self._add_message(channel_id, log_time_ns, cdr_bytes, publish_time_ns,
                          sequence & 0xFFFFFFFF)
        self._counts[topic] = sequence + 1

    def _message_adder(self) -> Callable[[int, int, bytes, int, int], None]:
        """
        Return ``add(channel_id, log_time, data, publish_time, sequence)``.

        ``mcap.writer.Writer.add_message`` (mcap 1.6.0, pinned) in fewer interpreter
        steps -- a recorder at 1 kHz writes four messages a sample: the same Message
        record appended to the open chunk, the same statistics, chunk times and
        message index entries, the chunk finished once it exceeds ``chunk_size``
        (``test/test_recording.py`` compares the files byte for byte).  Writers of
        another mcap version, without those members, take ``add_message`` itself.
        """
        writer = self._writer
        stats = getattr(writer, '_Writer__statistics', None)
        chunk = getattr(writer, '_Writer__chunk_builder', None)
        finish = getattr(writer, '_Writer__finalize_chunk', None)
        if (_MCAP_VERSION != '1.6.0' or stats is None or chunk is None or finish is None
                or not hasattr(chunk, 'record_writer')):
            def through_writer(channel_id, log_time, data, publish_time, sequence):
                writer.add_message(channel_id=channel_id, log_time=log_time, data=data,
                                   publish_time=publish_time, sequence=sequence)
            return through_writer
        from mcap.records import MessageIndex
        head, chunk_size = _MESSAGE_HEAD, self._chunk_size
        counts, indices = stats.channel_message_counts, chunk.message_indices

        def add_message(channel_id, log_time, data, publish_time, sequence):
            if not stats.message_count or log_time < stats.message_start_time:
                stats.message_start_time = log_time
            if log_time > stats.message_end_time:
                stats.message_end_time = log_time
            counts[channel_id] += 1
            stats.message_count += 1
            if not chunk.num_messages or log_time < chunk.message_start_time:
                chunk.message_start_time = log_time
            if log_time > chunk.message_end_time:
                chunk.message_end_time = log_time
            index = indices.get(channel_id)
            if index is None:
                index = indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
            buffer = chunk.record_writer._buffer
            index.records.append((log_time, buffer.tell()))
            chunk.num_messages += 1
            buffer.write(head(_OPCODE_MESSAGE, 22 + len(data), channel_id, sequence, log_time,
                              publish_time))
            buffer.write(data)
            if buffer.tell() > chunk_size:
                finish()
        return add_message

    def add_metadata(self, name: str, data: Mapping[Any, Any]) -> None:
        """Add a metadata record ``name`` with a ``{str: str}`` mapping."""
        self._check_open()
        self._writer.add_metadata(name=name, data={str(k): str(v) for k, v in data.items()})

    def flush(self) -> None:
        """
        Write the open chunk now: every message written so far survives a SIGKILL.

        ``mcap.writer.Writer.flush`` (mcap 1.6.0): the chunk in progress, if it
        holds a message, is finished and written with its message indexes; a
        file that is not closed afterwards reads back up to here (without a
        summary, see :class:`Recording`).  Smaller chunks compress less well.
        """
        self._check_open()
        self._writer.flush()

    def close(self) -> None:
        """Write the last chunk, the summary and the footer, and close the file."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            os.fsync(self._stream.fileno())
        finally:
            self._stream.close()

    def _check_open(self):
        if self._closed:
            raise ValueError(f'MCAP file {self.path} is closed')

    def __enter__(self) -> 'McapWriter':
        """Return the writer."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close the writer."""
        self.close()


def experiment_metadata(config_path: str | os.PathLike[str], info: Mapping[str, Any] | None = None
                        ) -> dict[str, str]:
    """
    Return the ``preisach_ff`` metadata record of a run: its parameters file and keys.

    ``info`` (the experiment keys of metrics.json) defaults to those the file gives.
    """
    with open(config_path) as f:
        text = f.read()
    if info is None:
        info = run_info(params_file.load_config(config_path))
    return {'config_path': os.path.abspath(config_path), 'config_yaml': text,
            'info': json.dumps(info)}


def write_recording(path: str | os.PathLike[str], run: Run,
                    metadata: Mapping[str, Any] | None = None, compression: str = 'zstd'
                    ) -> str:
    """
    Record an offline closed-loop run (a :class:`~preisach_ff.experiment.run.Run`).

    Each reference sample ``t_k`` gives a ``/reference``, a ``/commands``, a
    ``/compensator/state`` and an ``/output`` message as the nodes publish them,
    all stamped (and logged) at ``t_k``; ``metadata`` goes into a ``preisach_ff``
    metadata record; a run with live model swaps (``run.models``) also gets the
    model announcements on ``/compensator/model``.  Written to a temporary file
    renamed to ``path`` when complete.  Returns the path.
    """
    names = list(run.channels)
    joints = JointStateCodec(names)
    state = JointStateCodec(contract.state_names(names))

    def messages(k, stamp):
        r, u, y_model = run.r[k], run.u[k], run.y_model[k]
        return (joints.encode(stamp, r), encode_commands(stamp, u),
                state.encode(stamp, contract.state_values(u, y_model, r - y_model)),
                joints.encode(stamp, run.y[k]))
    # the announcements only with a swap: a run of one model records as it always did
    models = [(json.loads(text)['since_ns'], text) for text in run.models] \
        if len(run.models) > 1 else []
    return _write(path, ('reference', 'commands', 'state', 'output'), run.t, messages,
                  metadata, compression, models)


def write_open_loop(path: str | os.PathLike[str], channels: Sequence[str], t: ArrayLike,
                    u: NDArray[np.floating], y: NDArray[np.floating],
                    metadata: Mapping[str, Any] | None = None, compression: str = 'zstd'
                    ) -> str:
    """
    Record an offline open-loop run (:func:`~preisach_ff.experiment.simulation.open_loop`).

    Each sample ``t_k`` gives a ``/commands`` (``u[k]``) and an ``/output``
    (``y[k]``) message, stamped (and logged) at ``t_k``, as
    ``launch/identify.launch.py`` records them (:func:`read_open_loop` reads
    them back).  Returns the path.
    """
    joints = JointStateCodec(channels)

    def messages(k, stamp):
        return encode_commands(stamp, u[k]), joints.encode(stamp, y[k])
    return _write(path, ('commands', 'output'), np.asarray(t), messages, metadata, compression)


def _write(path, roles, t, messages, metadata, compression, models=()):
    """
    Write ``messages(k, stamp_ns)`` (CDR bytes of the ``roles``) for every sample time.

    ``models`` are ``(since_ns, text)`` model announcements
    (:func:`~preisach_ff.experiment.contract.model_event`), each written on
    :data:`~preisach_ff.experiment.contract.MODEL_TOPIC` right after the sample
    stamped ``since_ns`` (the first before any sample), as the compensator
    publishes them.
    """
    path = os.fspath(path)
    pending = sorted(((-1 if since is None else since), text) for since, text in models)
    model = contract.MODEL_TOPIC.recorded
    topics = [contract.TOPICS[role] for role in roles]
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, partial = tempfile.mkstemp(prefix='.' + os.path.basename(path), suffix='.part',
                                   dir=directory)
    os.close(fd)
    try:
        with McapWriter(partial, compression=compression) as writer:
            for topic in topics:
                writer.add_channel(topic.recorded, topic.type_name)
            if pending:
                writer.add_channel(model, contract.MODEL_TOPIC.type_name)
            if metadata:
                writer.add_metadata(contract.METADATA_NAME, metadata)
            stamp = 0
            for k, seconds in enumerate(t.tolist()):
                stamp = int(round(seconds * 1e9))
                while pending and pending[0][0] < stamp:
                    at = max(stamp - 1, 0)
                    writer.write(model, encode_string(pending.pop(0)[1]), at, at)
                for topic, data in zip(topics, messages(k, stamp)):
                    writer.write(topic.recorded, data, stamp, stamp)
            for _, text in pending:
                writer.write(model, encode_string(text), stamp, stamp)
        os.replace(partial, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(partial)
        raise
    return path
