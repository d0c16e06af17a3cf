"""
ROS-free MCAP writer that produces files like rosbag2's Jazzy MCAP storage plugin.

Files use the ``ros2`` profile: one ``ros2msg`` schema per message type (the ``.msg``
text followed by every dependency, each after a line of 80 ``=`` and ``MSG: pkg/Type``),
one ``cdr`` channel per topic with the ``offered_qos_profiles`` metadata rosbag2 writes,
chunked records with CRCs, message indexes, statistics and a summary.  Nothing here
imports ``rclpy``; the ``.msg`` files are read from ``<prefix>/share/<pkg>/msg`` for the
prefixes in ``AMENT_PREFIX_PATH`` and the running interpreter's prefix (the venv).

Every finished chunk goes straight to the operating system (the file is unbuffered), so
a process killed with SIGKILL loses only the chunk still being filled;
:class:`mcap.stream_reader.StreamReader` (and :mod:`preisach_ff.io.reader`) reads the
rest.  :meth:`McapRecorder.flush` finishes that chunk early: the recorder node calls it
every second, so a killed recorder loses at most the last second.

Offline use (no ROS process; ``rclpy`` only serializes)::

    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from preisach_ff.io.mcap_writer import McapRecorder

    with McapRecorder('run.mcap') as recorder:
        recorder.add_channel('/reference', 'sensor_msgs/msg/JointState')
        msg = JointState(name=['j0'], position=[0.25])
        msg.header.stamp.sec = 12
        recorder.write('/reference', serialize_message(msg), log_time_ns=12_000_000_000)

``publish_time`` defaults to the ``std_msgs/Header`` stamp of the message (if its type
starts with one), otherwise to ``log_time``.
"""

import datetime
import errno
import functools
import os
import re
import struct
import sys
from typing import Any, Mapping

from mcap.writer import CompressionType, Writer

from .. import __version__

#: Compression names accepted by :class:`McapRecorder`.
COMPRESSIONS = {
    'zstd': CompressionType.ZSTD,
    'lz4': CompressionType.LZ4,
    'none': CompressionType.NONE,
}

#: Separator line that rosbag2 puts before each dependency definition.
DEFINITION_SEPARATOR = '=' * 80

_PRIMITIVE_TYPES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'))

_NAME = r'[A-Za-z][A-Za-z0-9_]*'
_TYPE_RE = re.compile(r'^(%s)/(?:(%s)/)?(%s)$' % (_NAME, _NAME, _NAME))
_CONSTANT_RE = re.compile(r'^\S+\s+[A-Za-z0-9_]+\s*=')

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
DEFAULT_QOS = {
    'history': 'keep_last', 'depth': 10, 'reliability': 'reliable',
    'durability': 'volatile', 'deadline': 0, 'lifespan': 0,
    'liveliness': 'system_default', 'liveliness_lease_duration': 0,
    'avoid_ros_namespace_conventions': False,
}


class DefinitionNotFoundError(LookupError):
    """No ``.msg`` file was found for a message type."""


def split_type_name(type_name: str) -> tuple[str, str]:
    """
    Split ``'pkg/msg/Type'`` or ``'pkg/Type'`` into ``(pkg, Type)``.

    Raises
    ------
    ValueError
        If ``type_name`` is not a message type name.

    """
    match = _TYPE_RE.match(type_name)
    if match is None or match.group(2) not in (None, 'msg'):
        raise ValueError(f"not a message type name: '{type_name}' (want 'pkg/msg/Type')")
    return match.group(1), match.group(3)


def _share_prefixes():
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for prefix in (sys.prefix, sys.base_prefix):
        if prefix not in prefixes:
            prefixes.append(prefix)
    return tuple(prefixes)


@functools.lru_cache(maxsize=None)
def _msg_text(package, name, prefixes):
    for prefix in prefixes:
        path = os.path.join(prefix, 'share', package, 'msg', name + '.msg')
        if os.path.isfile(path):
            with open(path, encoding='utf-8') as stream:
                return stream.read()
    raise DefinitionNotFoundError(
        f'no definition {package}/msg/{name}.msg under share/ of {list(prefixes)}')


def _field_types(text, package):
    """Yield the non-primitive field types of a ``.msg`` text as ``'pkg/Type'``."""
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith('#'):
            continue
        if _CONSTANT_RE.match(line):
            continue
        field_type = line.split()[0]
        field_type = re.sub(r'\[[^\]]*\]$', '', field_type)  # arrays and sequences
        field_type = re.sub(r'<=\d+$', '', field_type)  # bounded strings
        if field_type in _PRIMITIVE_TYPES:
            yield None
            continue
        if '/' not in field_type:
            field_type = 'std_msgs/Header' if field_type == 'Header' \
                else f'{package}/{field_type}'
        yield '%s/%s' % split_type_name(field_type)


def message_definition(type_name: str) -> str:
    """
    Return the ``ros2msg`` schema text for a message type, as rosbag2 Jazzy writes it.

    Parameters
    ----------
    type_name : str
        Message type such as ``'sensor_msgs/msg/JointState'`` (``'pkg/Type'`` also works).

    Returns
    -------
    str
        The ``.msg`` text, then for each dependency (recursively, each once, sorted per
        level) an empty line, a line of 80 ``=``, a line ``MSG: pkg/Type`` and the
        dependency's ``.msg`` text.

    Raises
    ------
    DefinitionNotFoundError
        If a ``.msg`` file is missing.

    """
    prefixes = _share_prefixes()
    seen = set()

    def append(package, name, depth):
        if depth > 50:
            raise ValueError(f'message definition of {type_name} is too deeply nested')
        text = _msg_text(package, name, prefixes)
        result = text
        deps = sorted({t for t in _field_types(text, package) if t is not None})
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                dep_package, dep_name = dep.split('/')
                result += f'\n{DEFINITION_SEPARATOR}\nMSG: {dep}\n'
                result += append(dep_package, dep_name, depth + 1)
        return result

    return append(*split_type_name(type_name), 0)


def has_header(type_name: str) -> bool:
    """Return whether the first field of a message type is a ``std_msgs/Header``."""
    package, name = split_type_name(type_name)
    for field_type in _field_types(_msg_text(package, name, _share_prefixes()), package):
        return field_type == 'std_msgs/Header'
    return False


def header_stamp_ns(cdr: bytes) -> int | None:
    """
    Return the ``std_msgs/Header`` stamp at the start of a CDR message, in nanoseconds.

    Parameters
    ----------
    cdr : bytes
        Serialized message (4-byte encapsulation header, then ``int32 sec``,
        ``uint32 nanosec``), of a type whose first field is a header.

    Returns
    -------
    int or None
        ``sec * 10**9 + nanosec``; ``None`` if ``cdr`` is too short or the stamp is not
        positive.

    """
    if len(cdr) < 12:
        return None
    sec, nanosec = struct.unpack_from('<iI' if cdr[1] & 1 else '>iI', cdr, 4)
    stamp = sec * 1_000_000_000 + nanosec
    return stamp if stamp > 0 else None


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
    profile = {**DEFAULT_QOS, **profile}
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


def qos_metadata(profiles: Any = None) -> str:
    r"""
    Serialize offered QoS profiles as rosbag2 Jazzy does (``offered_qos_profiles``).

    Parameters
    ----------
    profiles : dict, object, list of those, or None
        One profile or a list (one per publisher).  A profile is a dict with keys
        ``history``, ``depth``, ``reliability``, ``durability``, ``deadline``,
        ``lifespan``, ``liveliness``, ``liveliness_lease_duration``,
        ``avoid_ros_namespace_conventions`` (missing keys: :data:`DEFAULT_QOS`), or an
        object with these attributes such as ``rclpy.qos.QoSProfile``.  Policies are
        names (``'reliable'``) or rmw enum values; durations are nanoseconds, objects
        with ``nanoseconds`` or ``{'sec', 'nsec'}``.  ``None``: ``[DEFAULT_QOS]``.

    Returns
    -------
    str
        YAML as yaml-cpp emits it for metadata version 9, e.g.
        ``'- history: keep_last\n  depth: 10\n  reliability: reliable\n  ...'``;
        ``'[]'`` for an empty list.

    """
    if profiles is None:
        profiles = [DEFAULT_QOS]
    elif isinstance(profiles, dict) or not isinstance(profiles, (list, tuple)):
        profiles = [profiles]
    if not profiles:
        return '[]'
    return '\n'.join(_qos_profile(p) for p in profiles)


def resolve_output(path: str | os.PathLike[str],
                   now: datetime.datetime | None = None) -> str:
    """
    Return the MCAP file path for ``path``: a file, or ``run-<UTC>.mcap`` in a directory.

    Parameters
    ----------
    path : str or os.PathLike
        A file path, or an existing directory (or one ending with ``/``, created later
        by :class:`McapRecorder`).
    now : datetime.datetime, optional
        Time for the file name; default the current UTC time.

    Returns
    -------
    str
        ``path`` itself, or ``<path>/run-YYYYmmddTHHMMSSZ.mcap``.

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


class McapRecorder:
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
                              compression=COMPRESSIONS[compression])
        self._writer.start(profile='ros2', library=library or f'preisach_ff {__version__}')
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
            Offered QoS profile(s) of the publishers, see :func:`qos_metadata`.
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
        type_name = '%s/msg/%s' % split_type_name(type_name)
        if topic in self._channels:
            channel_id, known_type = self._channels[topic]
            if known_type != type_name:
                raise ValueError(f'topic {topic} is already recorded as {known_type}')
            return channel_id
        metadata = {'offered_qos_profiles': qos_metadata(qos)}
        if type_hash:
            metadata['topic_type_hash'] = str(type_hash)
        if type_name not in self._schemas:
            data = message_definition(type_name).encode('utf-8')
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding='ros2msg', data=data)
            self._header[type_name] = has_header(type_name)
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
        self._writer.add_message(channel_id=channel_id, log_time=log_time_ns,
                                 data=cdr_bytes, publish_time=publish_time_ns,
                                 sequence=sequence & 0xFFFFFFFF)
        self._counts[topic] = sequence + 1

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
        summary, see :mod:`preisach_ff.io.reader`).  Smaller chunks compress
        less well.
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

    def __enter__(self) -> 'McapRecorder':
        """Return the recorder."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close the recorder."""
        self.close()
