"""
The MCAP writer, as rosbag2's Jazzy MCAP storage plugin writes: message definitions and QoS.

The recorder node and ``simulate`` (:mod:`.writing`) write single MCAP files
with :class:`McapWriter`: profile ``ros2``, one ``ros2msg`` schema per type (the
installed ``.msg`` text, then every dependency after a line of 80 ``=`` and
``MSG: pkg/Type``; fields parsed by ``rosidl_adapter``), one ``cdr`` channel per
topic with the ``offered_qos_profiles`` rosbag2 writes, chunks with CRCs,
message indexes, statistics and a summary.  Every finished chunk goes straight
to the operating system (the file is unbuffered), and :meth:`McapWriter.flush`
finishes the open chunk early (the recorder calls it every second), so a
SIGKILL loses at most the open chunk.  ``rosbags``' writer is not used there
although it costs a little less (11.1 against 13.7 us per message,
``scripts/benchmark_reading.py``): it writes bag directories whose
``metadata.yaml`` appears only at close (a killed recorder would leave no
readable bag, where the recorder's single file reads back up to its last
flush), and it cannot flush a chunk.  With mcap 1.6.0 (pinned)
:meth:`McapWriter.write` appends the Message record, statistics and message
index itself, as ``Writer.add_message`` does, in fewer interpreter steps: 5.0 ->
1.7 us per message, four messages a 1 kHz sample, about 1.3 % of a core of the
recorder (``scripts/profile_callback.py --node bench``, under load); any other
mcap version takes ``add_message`` itself, and ``test/test_recording.py``
compares the two files byte for byte.  Nothing here imports ``rclpy``; a
failure is ``OSError`` or ``ValueError`` (:class:`DefinitionNotFoundError` for
a type whose ``.msg`` files are not installed) that says what is wrong.
"""

import datetime
import errno
import functools
import importlib.metadata
import os
import struct
import sys
from typing import Any, BinaryIO, Callable, Mapping

from ... import __version__
from ...experiment import schema
from ..cdr import header_stamp_ns

__all__ = ['COMPRESSIONS', 'DefinitionNotFoundError', 'message_definition', 'resolve_output',
           'McapWriter']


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


def message_definition(type_name: str) -> str:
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
    path : str, os.PathLike or binary file
        Output file, or a directory for a new ``run-<UTC time>.mcap``
        (see :func:`resolve_output`; missing parent directories are created), or
        a file open for binary writing, which :meth:`close` leaves open (e.g.
        :func:`~preisach_ff.experiment.params_file.write_atomic`'s).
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

    def __init__(self, path: str | os.PathLike[str] | BinaryIO, chunk_size: int = 1024 * 1024,
                 compression: str = 'zstd', library: str | None = None) -> None:
        from mcap.writer import CompressionType, Writer
        if compression not in COMPRESSIONS:
            raise ValueError(f'compression must be one of {sorted(COMPRESSIONS)}, '
                             f'not {compression!r}')
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise ValueError(f'chunk_size must be a positive int, not {chunk_size!r}')
        self._owned = not hasattr(path, 'write')
        if self._owned:
            resolved = resolve_output(path)        # type: ignore[arg-type]
            exclusive = resolved != os.path.expanduser(os.fspath(path))   # type: ignore
            self.path, raw = _open_output(resolved, exclusive)
        else:
            self.path, raw = str(getattr(path, 'name', '<stream>')), path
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
            data = message_definition(type_name).encode('utf-8')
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
        summary, see :class:`.storage.Bag`).  Smaller chunks compress less well.
        """
        self._check_open()
        self._writer.flush()

    def close(self) -> None:
        """Write the last chunk, the summary and the footer, and close the file (if opened)."""
        if self._closed:
            return
        self._closed = True
        if not self._owned:
            self._writer.finish()
            return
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
