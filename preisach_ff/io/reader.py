"""
Read recordings as ROS users make them: an ``.mcap`` file or a rosbag2 bag directory.

A bag directory (what ``ros2 bag record -s mcap`` writes) holds ``metadata.yaml``
and one or more split ``.mcap`` files; they are read in the order
``metadata.yaml`` lists them (``relative_file_paths``), or by name when it lists
none.  Only the topics asked for are decoded (with ``mcap_ros2``, or a decoder
the caller gives, see :func:`read_messages`); every other
topic, service events included, is skipped and reported in
:attr:`Recording.skipped`.  A file without its summary (a recorder killed or
stopped mid-run) is read up to its last complete message and listed in
:attr:`Recording.truncated` instead of failing.  Nothing here imports ``rclpy``.
"""

import os
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import yaml

__all__ = ['RecordingError', 'Recording', 'recording_files', 'open_recording', 'read_messages']


class RecordingError(ValueError):
    """A recording that cannot be read: says what is wrong and what it holds."""


@dataclass
class Recording:
    """
    What a recording holds, from its summary sections.

    ``files`` are the ``.mcap`` files in reading order; ``topics`` maps each
    topic to its message type, ``counts`` to its number of messages;
    ``metadata`` maps metadata record names to their dicts; ``skipped`` lists
    the topics a :func:`read_messages` call did not decode; ``truncated`` the
    ``(file, reason)`` of each file read only up to its damage.
    """

    path: str
    files: list
    topics: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    skipped: list = field(default_factory=list)
    truncated: list = field(default_factory=list)

    def describe(self) -> str:
        """Return ``'topic (type): count, ...'`` for error messages."""
        return ', '.join(f'{t} ({self.topics[t]}): {self.counts.get(t, 0)}'
                         for t in sorted(self.topics)) or 'no topics'


def recording_files(path: str | os.PathLike[str]) -> list[str]:
    """Return the ``.mcap`` files of ``path`` (a file or a bag directory) in order."""
    path = os.fspath(path)
    if os.path.isfile(path):
        return [path]
    if not os.path.isdir(path):
        raise RecordingError(f'cannot read recording {path}: no such file or directory')
    listed = []
    meta = os.path.join(path, 'metadata.yaml')
    if os.path.isfile(meta):
        try:
            with open(meta) as f:
                doc = yaml.safe_load(f) or {}
        except (OSError, yaml.YAMLError) as err:
            raise RecordingError(f'{meta}: cannot read bag metadata: {err}') from None
        info = doc.get('rosbag2_bagfile_information', {}) if isinstance(doc, dict) else {}
        listed = [os.path.join(path, p) for p in info.get('relative_file_paths') or []]
        absent = [p for p in listed if not os.path.isfile(p)]
        if absent:
            raise RecordingError(f'{path}: metadata.yaml lists missing files {absent}')
    files = listed or sorted(os.path.join(path, n) for n in os.listdir(path)
                             if n.endswith('.mcap'))
    if not files:
        raise RecordingError(f'{path}: a bag directory with no .mcap files')
    unsupported = [p for p in files if not p.endswith('.mcap')]
    if unsupported:
        raise RecordingError(f'{path}: only MCAP storage is supported, got {unsupported}')
    return files


def _stream(path):
    """
    Return the complete records of a damaged file: ``(schemas, channels, metadata, messages)``.

    A streaming read up to the first incomplete or corrupt record (a chunk that
    was being written when the recorder stopped is lost); ``schemas`` and
    ``channels`` map ids to records, ``messages`` are in file order.
    """
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    schemas, channels, metadata, messages = {}, {}, [], []
    try:
        with open(path, 'rb') as f:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    metadata.append(record)
                elif isinstance(record, Message):
                    messages.append(record)
    except Exception:   # noqa: B902  (stop at the damage; keep what came before it)
        pass
    return schemas, channels, metadata, messages


def _truncated_summary(path, recording, err):
    """Add what the complete records of a damaged file hold to ``recording``."""
    schemas, channels, metadata, messages = _stream(path)
    if not channels:
        raise RecordingError(f'{path}: recording is corrupt ({err}); no complete message')
    for channel in channels.values():
        schema = schemas.get(channel.schema_id)
        recording.topics[channel.topic] = schema.name if schema else ''
        recording.counts.setdefault(channel.topic, 0)
    for message in messages:
        topic = channels[message.channel_id].topic
        recording.counts[topic] += 1
    for record in metadata:
        recording.metadata.setdefault(record.name, dict(record.metadata))
    recording.truncated.append((path, f'read up to its last complete message, '
                                      f'{len(messages)} messages ({err})'))


def _summary(path, recording):
    """Add the topics, counts and metadata of one file to ``recording``."""
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError('no summary section')
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for cid, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            recording.topics[channel.topic] = schema.name if schema else ''
            recording.counts[channel.topic] = (recording.counts.get(channel.topic, 0)
                                               + counts.get(cid, 0))
        for record in reader.iter_metadata():
            recording.metadata.setdefault(record.name, dict(record.metadata))


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Return the :class:`Recording` summary of a file or bag directory."""
    recording = Recording(os.fspath(path), recording_files(path))
    for file in recording.files:
        try:
            _summary(file, recording)
        except OSError as err:
            raise RecordingError(f'cannot read recording {file}: {err}') from None
        except Exception as err:   # noqa: B902  (the mcap readers raise several types)
            _truncated_summary(file, recording, err)
    return recording


def read_messages(path: str | os.PathLike[str], topics: Iterable[str],
                  decoders: Mapping[str, Callable[[bytes, Callable[[bytes], Any]], Any]]
                  | None = None) -> tuple[Recording, dict[str, list[tuple[int, Any]]]]:
    """
    Decode the messages of ``topics`` from a file or bag directory.

    Returns ``(recording, messages)``: the :class:`Recording` summary and
    ``{topic: [(log_time_ns, message), ...]}`` in log-time order per file, files
    in order.  ``decoders`` maps a topic to ``decode(data, general)``, which
    returns the message of the CDR bytes ``data`` in a form of its own (e.g.
    read in place) or calls ``general(data)``, the ``mcap_ros2`` decoder of the
    channel.  Raises :class:`RecordingError` listing the topics present when one
    of ``topics`` is not recorded.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    recording = open_recording(path)
    topics = list(topics)
    missing = [t for t in topics if t not in recording.topics]
    if missing:
        raise RecordingError(f'{recording.path}: recording lacks {", ".join(missing)}; '
                             f'it has {recording.describe()}')
    recording.skipped = sorted(set(recording.topics) - set(topics))
    messages: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
    decode = _Decoders(DecoderFactory(), decoders or {})
    damaged = {path for path, _ in recording.truncated}
    for file in recording.files:
        if file in damaged:
            _decode_stream(file, topics, messages, decode)
            continue
        try:
            with open(file, 'rb') as f:
                reader = make_reader(f, validate_crcs=True)
                for schema, channel, message in reader.iter_messages(topics=topics,
                                                                     log_time_order=True):
                    messages[channel.topic].append(
                        (message.log_time, decode(channel, schema, message.data)))
        except OSError as err:
            raise RecordingError(f'cannot read recording {file}: {err}') from None
        except Exception as err:   # noqa: B902  (the mcap readers raise several types)
            raise RecordingError(f'{file}: recording is corrupt ({err})') from None
    return recording, messages


class _Decoders:
    """Decode a message of a channel: the topic's own decoder, else ``mcap_ros2``'s."""

    def __init__(self, factory, own):
        self._factory, self._own, self._general = factory, own, {}

    def __call__(self, channel, schema, data):
        general = self._general.get(channel.id)
        if general is None:
            general = self._general[channel.id] = self._factory.decoder_for(
                channel.message_encoding, schema)
        own = self._own.get(channel.topic)
        return general(data) if own is None else own(data, general)


def _decode_stream(path, topics, messages, decode):
    """Decode the complete messages of ``topics`` in a damaged file into ``messages``."""
    schemas, channels, _, records = _stream(path)
    found = []
    for record in records:
        channel = channels[record.channel_id]
        if channel.topic not in messages:
            continue
        found.append((record.log_time, channel.topic,
                      decode(channel, schemas.get(channel.schema_id), record.data)))
    for log_time, topic, decoded in sorted(found, key=lambda item: item[0]):
        messages[topic].append((log_time, decoded))
