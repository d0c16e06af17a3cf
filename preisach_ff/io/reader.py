"""
Read recordings as ROS users make them: an ``.mcap`` file or a rosbag2 bag directory.

A bag directory (what ``ros2 bag record -s mcap`` writes) holds ``metadata.yaml``
and one or more split ``.mcap`` files; they are read in the order
``metadata.yaml`` lists them (``relative_file_paths``), or by name when it lists
none.  Only the topics asked for are decoded (with ``mcap_ros2``); every other
topic, service events included, is skipped and reported in
:attr:`Recording.skipped`.  Nothing here imports ``rclpy``.
"""

import os
from dataclasses import dataclass, field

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
    the topics a :func:`read_messages` call did not decode.
    """

    path: str
    files: list
    topics: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    skipped: list = field(default_factory=list)

    def describe(self):
        """Return ``'topic (type): count, ...'`` for error messages."""
        return ', '.join(f'{t} ({self.topics[t]}): {self.counts.get(t, 0)}'
                         for t in sorted(self.topics)) or 'no topics'


def recording_files(path):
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


def _damaged(path, err):
    """Return the error for a damaged file, with what a streaming reader gets out of it."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader
    topics, counts = {}, {}
    try:
        with open(path, 'rb') as f:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = topics.get(record.channel_id, '?')
                    counts[topic] = counts.get(topic, 0) + 1
    except Exception:   # stop at the damage; report what came before it
        pass
    read = ', '.join(f'{t}: {n}' for t, n in sorted(counts.items())) or 'no messages'
    return RecordingError(f'{path}: recording is truncated or corrupt ({err}); read {read}')


def _summary(path, recording):
    """Add the topics, counts and metadata of one file to ``recording``."""
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            raise RecordingError(f'{path}: recording has no summary section')
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for cid, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            recording.topics[channel.topic] = schema.name if schema else ''
            recording.counts[channel.topic] = (recording.counts.get(channel.topic, 0)
                                               + counts.get(cid, 0))
        for record in reader.iter_metadata():
            recording.metadata.setdefault(record.name, dict(record.metadata))


def open_recording(path):
    """Return the :class:`Recording` summary of a file or bag directory."""
    recording = Recording(os.fspath(path), recording_files(path))
    for file in recording.files:
        try:
            _summary(file, recording)
        except OSError as err:
            raise RecordingError(f'cannot read recording {file}: {err}') from None
        except RecordingError:
            raise
        except Exception as err:   # the mcap readers raise several types on damage
            raise _damaged(file, err) from None
    return recording


def read_messages(path, topics):
    """
    Decode the messages of ``topics`` from a file or bag directory.

    Returns ``(recording, messages)``: the :class:`Recording` summary and
    ``{topic: [(log_time_ns, message), ...]}`` in log-time order per file, files
    in order.  Raises :class:`RecordingError` listing the topics present when one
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
    messages = {t: [] for t in topics}
    for file in recording.files:
        try:
            with open(file, 'rb') as f:
                reader = make_reader(f, validate_crcs=True,
                                     decoder_factories=[DecoderFactory()])
                for _, channel, message, decoded in reader.iter_decoded_messages(
                        topics=topics, log_time_order=True):
                    messages[channel.topic].append((message.log_time, decoded))
        except OSError as err:
            raise RecordingError(f'cannot read recording {file}: {err}') from None
        except Exception as err:   # the mcap readers raise several types on damage
            raise _damaged(file, err) from None
    return recording, messages
