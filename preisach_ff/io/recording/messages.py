"""
Messages: the bytes of a recording's topics (:mod:`.storage`) decoded, or refused with a reason.

:func:`read_messages` decodes the topics asked for: the run's messages by the
nodes' own codec (:mod:`preisach_ff.io.cdr`, in place), any other by
``rosbags``' type system; :func:`read_samples` reads JointState and
Float64MultiArray topics as samples ``(stamp_ns, names, values)``.  A type is
taken from the Jazzy type store, else from the definition the recording stores
(MCAP schemas, sqlite3 bags from metadata version 8), else from the installed
``.msg``/``.srv`` files; a type with no fields decodes (its definition is
empty), and so does a service-event topic (``pkg/srv/Name_Event``, built from
the service's definition as rosidl builds it: ``service_msgs/ServiceEventInfo
info``, at most one request, at most one response).  A topic whose type has no
definition anywhere is refused with the reason (:attr:`.storage.Bag.refused`:
``no definition of test_msgs/msg/BasicTypes: not installed and not stored in
this sqlite3 bag``) and never stops the topics that decode.  A topic that
reads fewer (or more) messages than the bag lists is an error naming both
numbers: a short read is never silent.
"""

import functools
import os
import re
import struct
from typing import Any, Callable, Iterable, Mapping

from ...experiment import contract
from ..cdr import CdrError, decode_commands, JointStateCodec, stamp_ns
from .mcap_writer import _share_prefixes, DefinitionNotFoundError, message_definition
from .storage import Bag, canonical_type, Opened, RecordingError

__all__ = ['Decoder', 'read_messages', 'read_samples', 'last_diagnostics']

#: Separator line that rosbag2 puts before each dependency definition.
_SEPARATOR = re.compile(r'^={80}$', re.MULTILINE)


class _Undecodable(Exception):
    """A type that cannot be decoded; the message says why."""


@functools.lru_cache(maxsize=1)
def _jazzy():
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


def _installed_service(package, name):
    """Return the text of an installed ``share/<package>/srv/<name>.srv``, or None."""
    for prefix in _share_prefixes():
        path = os.path.join(prefix, 'share', package, 'srv', name + '.srv')
        if os.path.isfile(path):
            with open(path, encoding='utf-8') as f:
                return f.read()
    return None


def _service_event_types(package, service, text):
    """
    Return ``(types, name)`` of the event type ``<package>/srv/<service>_Event``.

    ``text`` is the service's definition (request ``---`` response, then its
    dependencies after separator lines, as rosbag2 stores it); the event is
    ``service_msgs/ServiceEventInfo info``, ``<service>_Request[<=1] request``,
    ``<service>_Response[<=1] response`` (rosidl's ``_Event`` message).
    """
    from rosbags.typesys import get_types_from_msg
    found = _SEPARATOR.search(text)
    main, deps = (text[:found.start()], text[found.start():]) if found else (text, '')
    parts = re.split(r'^---\s*$', main, maxsplit=1, flags=re.MULTILINE)
    if len(parts) != 2:
        raise _Undecodable(f'the stored definition of {package}/srv/{service}_Event is not '
                           "a service's (request --- response)")
    base = f'{package}/srv/{service}'
    types = {}
    types.update(get_types_from_msg(parts[0] + ('\n' + deps if deps else ''),
                                    base + '_Request'))
    types.update(get_types_from_msg(parts[1] + ('\n' + deps if deps else ''),
                                    base + '_Response'))
    event = get_types_from_msg(f'service_msgs/msg/ServiceEventInfo info\n'
                               f'{base}_Request[<=1] request\n'
                               f'{base}_Response[<=1] response\n', base + '_Event')
    types.update(event)
    return types, next(iter(event))


class _Types:
    """The message types of one read: the Jazzy store's and those the recording defines."""

    def __init__(self, storage):
        self.storage = storage
        self._store = None
        self._decoders = {}     # (type, (format, definition)) -> decoder or reason

    def decoder(self, type_name, definition):
        """Return the deserializer of a type (see :func:`_deserializer`), or the reason not."""
        key = (type_name, definition)
        found = self._decoders.get(key)
        if found is None:
            try:
                found = self._decoder(canonical_type(type_name), definition)
            except _Undecodable as err:
                found = str(err)
            self._decoders[key] = found
        return found

    def _missing(self, name):
        return _Undecodable(f'no definition of {name}: not installed and not stored in this '
                            f'{self.storage} bag')

    def _decoder(self, name, definition):
        from rosbags.typesys import get_types_from_idl, get_types_from_msg, TypesysError
        store = _jazzy()
        if name not in store.fielddefs:
            if self._store is None:     # a store of this read's own: types differ by bag
                from rosbags.typesys import get_typestore, Stores
                self._store = get_typestore(Stores.ROS2_JAZZY)
            store = self._store
        if name not in store.fielddefs:
            fmt, text = definition
            event = re.fullmatch(r'([^/]+)/srv/(\w+)_Event', name)
            try:
                if event:
                    text = text or _installed_service(*event.groups())
                    if not text:
                        raise self._missing(name)
                    types, name = _service_event_types(*event.groups(), text)
                elif fmt == 'idl':
                    types = get_types_from_idl(text)
                elif fmt == 'msg':      # stored: an empty one is a type with no fields
                    types = get_types_from_msg(text, name)
                else:
                    try:
                        types = get_types_from_msg(message_definition(name), name)
                    except (DefinitionNotFoundError, ValueError):
                        raise self._missing(name) from None
                store.register(types)
            except TypesysError as err:
                raise _Undecodable(f'cannot decode {name}: {err}') from None
        return _deserializer(store, name)


def _deserializer(store, type_name):
    """
    Return the deserializer of ``type_name`` by ``rosbags``' type system.

    Bytes after the message are ignored, as rmw ignores them:
    ``rclpy.serialization.serialize_message`` leaves up to 8 bytes of its buffer
    beyond the message, which ``Typestore.deserialize_cdr`` refuses (it allows
    3 of padding), so the message's own deserializer is called.
    """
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

    Returns ``(bag, messages)``: the :class:`~.storage.Bag` and ``{topic:
    [(log_time_ns, message), ...]}`` in log-time order per file, files in
    order.  ``decoders`` maps a topic to a :data:`Decoder` (e.g. read in
    place); other topics give message objects.  A topic that cannot be decoded
    has no messages and its reason in ``bag.refused``.  Raises
    :class:`~.storage.RecordingError` listing the topics present when one of
    ``topics`` is not recorded, for a message that does not decode, and for a
    topic read short of the count the bag lists.
    """
    from rosbags.rosbag2 import ReaderError
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError
    topics = list(topics)
    with Opened(path) as opened:
        bag = opened.bag
        missing = [t for t in topics if t not in bag.topics]
        if missing:
            raise RecordingError(f'{bag.path}: recording lacks {", ".join(missing)}; '
                                 f'it has {bag.describe()}')
        bag.skipped = sorted(set(bag.topics) - set(topics))
        messages: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
        types, own = _Types(bag.storage), decoders or {}
        wanted = {t: bag.topics[t] for t in topics if t not in bag.refused}
        for source in opened.sources:
            try:
                for topic, type_name, definition, log_time, data in source.messages_of(wanted):
                    decode = types.decoder(type_name, definition)
                    if isinstance(decode, str):
                        bag.refused[topic] = decode
                        continue
                    mine = own.get(topic)
                    messages[topic].append(
                        (log_time, decode(data) if mine is None else mine(data, decode)))
            except (ReaderError, SerdeError, TypesysError, CdrError, ValueError, KeyError,
                    IndexError, struct.error, UnicodeDecodeError) as err:
                raise RecordingError(f'{source.path}: recording is corrupt ({err})') from None
            except OSError as err:
                raise RecordingError(f'cannot read recording {source.path}: {err}') from None
    for topic in topics:
        if topic in bag.refused:
            messages[topic] = []
        elif not bag.truncated and len(messages[topic]) != bag.counts.get(topic, 0):
            raise RecordingError(
                f'{bag.path}: {topic} ({bag.topics[topic]}): the bag lists '
                f'{bag.counts.get(topic, 0)} messages, {len(messages[topic])} were read')
    return bag, messages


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


def read_samples(path: str | os.PathLike[str], topics: Iterable[str], kinds: Iterable[str],
                 bag: Bag | None = None) -> tuple[Bag, dict[str, list[tuple[int, Any]]]]:
    """
    Read ``topics`` as samples ``(stamp_ns, names or None, values)``: ``(bag, messages)``.

    Each topic must be of a type in ``kinds`` (JointState or Float64MultiArray)
    and hold a message; :class:`~.storage.RecordingError` says which does not.
    ``bag`` is the recording's :func:`~.storage.open_bag`, if known.
    """
    from .storage import open_bag
    topics, kinds = list(topics), tuple(kinds)
    bag = bag or open_bag(path)
    for topic in topics:
        kind = bag.topics.get(topic)
        if kind is not None and canonical_type(kind) not in kinds:
            raise RecordingError(f'{path}: {topic} is {kind}, not {" or ".join(kinds)}; '
                                 f'it has {bag.describe()}')
    once = bag.metadata.get(contract.NAMES_METADATA, {})
    decoders = {t: _SAMPLE_DECODERS[canonical_type(bag.topics[t])](once.get(t) == 'first')
                for t in topics if t in bag.topics}
    bag, messages = read_messages(path, topics, decoders)
    refused = [f'{t} ({bag.refused[t]})' for t in topics if t in bag.refused]
    if refused:
        raise RecordingError(f'{path}: cannot read {"; ".join(refused)}')
    empty = [t for t in topics if not messages[t]]
    if empty:
        raise RecordingError(f'{path}: recording has no messages on {", ".join(empty)}; '
                             f'it has {bag.describe()}')
    return bag, messages


def last_diagnostics(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """Return ``{hardware_id: {key: value}}``, each node's last recorded ``/diagnostics``."""
    last: dict[str, dict[str, str]] = {}
    topic = contract.DIAGNOSTICS
    for _, msg in read_messages(path, [topic])[1][topic]:
        for status in msg.status:
            last[status.hardware_id] = {kv.key: kv.value for kv in status.values}
    return last
