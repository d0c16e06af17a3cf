"""
Storage: every rosbag2 bag and ``.mcap``/``.db3`` file opened, its messages' bytes read.

A recording is a rosbag2 bag directory (mcap or sqlite3 storage, metadata
versions 4 to 9 as rosbag2 wrote them, split into several files, with file or
message compression), or one ``.mcap`` or ``.db3`` file.  :func:`open_bag`
returns what it holds (a :class:`Bag`); :mod:`.messages` decodes the bytes.

The storage files are read through ``rosbags``' storage layer
(``rosbags.rosbag2.storage_mcap.McapReader``, ``storage_sqlite3.Sqlite3Reader``),
the bag directory through this module, not ``rosbags.rosbag2.Reader``: that
reader pairs a bag's topics with its files' channels by topic, type *and* QoS
text, so a bag whose ``metadata.yaml`` spells the offered QoS otherwise than its
files (older rosbag2 releases, ``ros2 bag convert``/``reindex``, a rewritten
``metadata.yaml``) read 0 messages of those topics without an error (a quarter
of the topics of rosbag2's own test bags), and it refuses a whole bag for one
topic that is not CDR.  Here a topic of a bag is its files' channels of the same
name and type (``pkg/Type`` and ``pkg/msg/Type`` alike), as rosbag2 matches them:
QoS text is metadata, not identity.  A topic whose serialization format is not
``cdr`` is refused by name (:attr:`Bag.refused`), the others read.  Files
compressed by rosbag2 (``compression_mode: file``/``message``, zstd) are
decompressed with ``zstandard``.

Two things ``rosbags`` does not do are done with the ``mcap`` library: the
metadata records of MCAP files (the run's parameters file, record
``preisach_ff``), and files without their summary (a recorder killed mid-run),
read up to their last complete message and listed in :attr:`Bag.truncated`
instead of failing.  ``rosbags`` costs nothing: reading the three topics
``analyze`` decodes from a 60 s, 1 kHz run (240 004 messages, zstd chunks) into
the codec takes 2.2 s through ``rosbags`` and 9.0 s through ``mcap.reader``
(``scripts/benchmark_reading.py``, best of 3, on the shared 2-core machine at
load 12).  Nothing here prints; every failure is a :class:`RecordingError` that
says what is wrong.
"""

from dataclasses import dataclass, field
import os
import shutil
import tempfile
from typing import Any, Iterator

import yaml

__all__ = ['RecordingError', 'Bag', 'open_bag', 'canonical_type']


class RecordingError(ValueError):
    """A recording that cannot be read: says what is wrong and what it holds."""


#: Storage of a recording's files, by file name ending.
_STORAGES = {'.mcap': 'mcap', '.db3': 'sqlite3'}

#: Definition formats of a stored message type, as ``rosbags`` names them.
_NO_DEFINITION = ('', '')


def canonical_type(type_name: str) -> str:
    """Return ``'pkg/msg/Type'`` for ``'pkg/Type'`` (old rosbag2 bags); others unchanged."""
    parts = type_name.split('/')
    return f'{parts[0]}/msg/{parts[1]}' if len(parts) == 2 else type_name


@dataclass
class Bag:
    """
    What a recording holds.

    ``files`` are its storage files in reading order, ``storage`` their kind
    (``mcap`` or ``sqlite3``), ``version`` the bag's metadata version (None for
    a file); ``topics`` maps each topic to its message type, ``counts`` to the
    number of messages the bag lists (its ``metadata.yaml``, else its files'
    statistics); ``metadata`` maps the MCAP metadata record names to their
    dicts; ``refused`` maps a topic that cannot be decoded to the reason (its
    serialization format, here; no definition of its type, once read);
    ``skipped`` lists the topics a read did not decode; ``truncated`` the
    ``(file, reason)`` of each file read only up to its damage.
    """

    path: str
    files: list
    storage: str = 'mcap'
    version: int | None = None
    topics: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    refused: dict = field(default_factory=dict)
    skipped: list = field(default_factory=list)
    truncated: list = field(default_factory=list)

    def describe(self) -> str:
        """Return ``'topic (type): count, ...'`` for error messages."""
        return ', '.join(f'{t} ({self.topics[t]}): {self.counts.get(t, 0)}'
                         + (f' [refused: {self.refused[t]}]' if t in self.refused else '')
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

    def _type(self, channel):
        schema_record = self.schemas.get(channel.schema_id)
        return schema_record.name if schema_record else ''

    def summarize(self, bag, listed):
        for channel in self.channels.values():
            if not listed:
                bag.topics[channel.topic] = self._type(channel)
                bag.counts.setdefault(channel.topic, 0)
                _refuse_format(bag, channel.topic, channel.message_encoding)
        if not listed:
            for message in self.messages:
                bag.counts[self.channels[message.channel_id].topic] += 1
        for record in self.metadata:
            bag.metadata.setdefault(record.name, dict(record.metadata))
        bag.truncated.append((self.path, self.reason))

    def messages_of(self, wanted):
        """Yield ``(topic, type, (format, definition), log_time, data)``, log time order."""
        found = []
        for record in self.messages:
            channel = self.channels[record.channel_id]
            if _wanted(wanted, channel.topic, self._type(channel)):
                found.append((record.log_time, channel, record.data))
        for log_time, channel, data in sorted(found, key=lambda item: item[0]):
            schema_record = self.schemas.get(channel.schema_id)
            definition = ((_FORMATS.get(schema_record.encoding, schema_record.encoding),
                           schema_record.data.decode()) if schema_record else _NO_DEFINITION)
            yield channel.topic, self._type(channel), definition, log_time, data


#: ``rosbags``' and MCAP's names of a definition's format -> this module's.
_FORMATS = {'ros2msg': 'msg', 'ros2idl': 'idl', 'omgidl': 'idl', 'MSG': 'msg', 'IDL': 'idl',
            'NONE': '', '': ''}


def _wanted(wanted, topic, type_name):
    """Return whether a file's channel is a topic of ``wanted`` (``{topic: type}``)."""
    if topic not in wanted:
        return False
    listed = wanted[topic]
    return not listed or canonical_type(listed) == canonical_type(type_name)


def _refuse_format(bag, topic, serialization):
    if serialization and serialization != 'cdr':
        bag.refused[topic] = (f'serialization format {serialization} of '
                              f'{bag.topics.get(topic) or "its type"}, not cdr')


class _Storage:
    """One storage file read through ``rosbags``' storage layer (mcap or sqlite3)."""

    def __init__(self, path, storage, stack_close, compressed=False, shown=None):
        from rosbags.rosbag2.storage_mcap import McapReader
        from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader
        from pathlib import Path
        self.path, self.storage, self.compressed = shown or path, storage, compressed
        self.file = path
        self.reader = (McapReader if storage == 'mcap' else Sqlite3Reader)(Path(path))
        self.reader.open()
        stack_close.append(self.reader.close)

    def summarize(self, bag, listed):
        if not listed:
            for c in self.reader.connections:
                bag.topics.setdefault(c.topic, c.msgtype or '')
                bag.counts[c.topic] = bag.counts.get(c.topic, 0) + c.msgcount
                _refuse_format(bag, c.topic, getattr(c.ext, 'serialization_format', 'cdr'))
        if self.storage == 'mcap':
            for name, data in _mcap_metadata(self.file):
                bag.metadata.setdefault(name, data)

    def messages_of(self, wanted):
        """Yield ``(topic, type, (format, definition), log_time, data)``, log time order."""
        connections = [c for c in self.reader.connections
                       if _wanted(wanted, c.topic, c.msgtype)]
        if not connections:
            return
        decompressor = None
        if self.compressed:
            import zstandard
            decompressor = zstandard.ZstdDecompressor()
        for c, log_time, data in self.reader.messages(connections):
            definition = (_FORMATS.get(c.msgdef.format.name, ''), c.msgdef.data)
            if decompressor is not None:
                data = decompressor.decompressobj().decompress(data)
            yield c.topic, c.msgtype, definition, log_time, data


def _mcap_metadata(path):
    """Return the ``(name, {key: value})`` metadata records of an MCAP file."""
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        return [(record.name, dict(record.metadata))
                for record in make_reader(f).iter_metadata()]


def _storage_of(path):
    storage = _STORAGES.get(os.path.splitext(path)[1])
    if storage is None:
        raise RecordingError(f'{path}: not a recording (an .mcap or .db3 file, or a rosbag2 '
                             'bag directory)')
    return storage


def _open_file(path, storage, closers, compressed=False, shown=None):
    """Return the source of one storage file: ``rosbags``, or the stream of a damaged MCAP."""
    from rosbags.rosbag2 import ReaderError
    try:
        return _Storage(path, storage, closers, compressed, shown)
    except ReaderError as err:
        if storage != 'mcap':
            raise RecordingError(f'{shown or path}: recording is corrupt ({err})') from None
        return _Damaged(path, err)
    except OSError as err:
        raise RecordingError(f'cannot read recording {shown or path}: {err}') from None


def _listing(path):
    """Return the parsed ``metadata.yaml`` of a bag directory, None without one."""
    meta = os.path.join(path, 'metadata.yaml')
    if not os.path.isfile(meta):
        return None
    try:
        with open(meta) as f:
            doc = yaml.safe_load(f) or {}
        info = doc['rosbag2_bagfile_information']
        files = [os.path.join(path, os.path.basename(p)) for p in info['relative_file_paths']]
        topics = [(t['topic_metadata']['name'], t['topic_metadata']['type'],
                   str(t['topic_metadata'].get('serialization_format', 'cdr')),
                   int(t.get('message_count', 0)))
                  for t in info.get('topics_with_message_count') or []]
        listing = {'files': files, 'storage': str(info.get('storage_identifier', '')),
                   'version': int(info.get('version', 0)), 'topics': topics,
                   'mode': str(info.get('compression_mode') or '').lower(),
                   'format': str(info.get('compression_format') or '').lower()}
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as err:
        raise RecordingError(f'{meta}: cannot read bag metadata: {err!r}') from None
    absent = [p for p in files if not os.path.isfile(p)]
    if absent:
        raise RecordingError(f'{path}: metadata.yaml lists missing files {absent}')
    if listing['storage'] not in _STORAGES.values():
        raise RecordingError(f'{meta}: storage {listing["storage"]!r} is not mcap or sqlite3')
    if listing['mode'] in ('file', 'message') and listing['format'] != 'zstd':
        raise RecordingError(f'{meta}: compression {listing["format"]!r} is not zstd')
    return listing


def _decompressed(path, scratch):
    """Return a zstd-compressed storage file (``compression_mode: file``) decompressed."""
    import zstandard
    target = os.path.join(scratch, os.path.splitext(os.path.basename(path))[0])
    try:
        with open(path, 'rb') as source, open(target, 'wb') as out:
            zstandard.ZstdDecompressor().copy_stream(source, out)
    except zstandard.ZstdError as err:
        raise RecordingError(f'{path}: recording is corrupt ({err})') from None
    return target


class Opened:
    """A recording opened: its :class:`Bag` and its sources, closed by :meth:`close`."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self._closers: list = []
        try:
            self.bag, self.sources = self._open(os.fspath(path))
        except BaseException:
            self.close()
            raise

    def _open(self, path):
        if not os.path.exists(path):
            raise RecordingError(f'cannot read recording {path}: no such file or directory')
        if not os.path.isdir(path):
            storage = _storage_of(path)
            bag = Bag(path, [path], storage)
            sources = [_open_file(path, storage, self._closers)]
            for source in sources:
                source.summarize(bag, False)
            return bag, sources
        listing = _listing(path)
        if listing is None:      # no metadata.yaml (a bag whose recorder was killed)
            files = sorted(os.path.join(path, n) for n in os.listdir(path)
                           if os.path.splitext(n)[1] in _STORAGES)
            if not files:
                raise RecordingError(f'{path}: a directory with no metadata.yaml and no '
                                     '.mcap or .db3 files')
            bag = Bag(path, files, _storage_of(files[0]))
            sources = [_open_file(f, _storage_of(f), self._closers) for f in files]
            for source in sources:
                source.summarize(bag, False)
            return bag, sources
        if not listing['files']:
            raise RecordingError(f'{path}: the bag lists no storage files')
        bag = Bag(path, listing['files'], listing['storage'], listing['version'])
        for topic, type_name, serialization, count in listing['topics']:
            bag.topics.setdefault(topic, type_name)
            bag.counts[topic] = bag.counts.get(topic, 0) + count
            _refuse_format(bag, topic, serialization)
        files = listing['files']
        if listing['mode'] == 'file':
            scratch = tempfile.mkdtemp(prefix='preisach_ff_bag_')
            self._closers.append(lambda: shutil.rmtree(scratch, ignore_errors=True))
            files = [_decompressed(f, scratch) for f in files]
        sources = [_open_file(f, listing['storage'], self._closers,
                              listing['mode'] == 'message', shown)
                   for f, shown in zip(files, listing['files'])]
        for source in sources:
            source.summarize(bag, True)
        return bag, sources

    def messages_of(self, topics: list[str]
                    ) -> Iterator[tuple[str, str, tuple[str, str], int, bytes]]:
        """Yield ``(topic, type, (format, definition), log_time, data)`` file by file."""
        wanted = {t: self.bag.topics.get(t, '') for t in topics}
        for source in self.sources:
            yield from source.messages_of(wanted)

    def close(self) -> None:
        """Close every storage file and remove the decompressed copies."""
        closers, self._closers = self._closers, []
        for close in reversed(closers):
            close()

    def __enter__(self) -> 'Opened':
        """Return the opened recording."""
        return self

    def __exit__(self, *exc_info: Any) -> None:
        """Close it."""
        self.close()


def open_bag(path: str | os.PathLike[str]) -> Bag:
    """Return what a file or bag directory holds: its :class:`Bag`."""
    with Opened(path) as opened:
        return opened.bag
