"""
The run's messages as CDR bytes, and every stamp of the run, without building message objects.

A node at 1 kHz spends most of its time turning Python message objects into
bytes and back; the loop's messages have a fixed shape, so they are encoded
and decoded here directly (XCDR1 little endian, as rmw_fastrtps serializes;
``rclpy`` publishes and takes such ``bytes`` as they are).  Two types:

``sensor_msgs/JointState`` (references, the compensator's state, outputs)
    :class:`JointStateCodec` for a fixed list of names: the bytes up to the
    positions are a template, so encoding is one ``struct.pack`` and decoding
    of a message with exactly these names (in this order, empty ``frame_id``
    or not) is a comparison and a ``numpy.frombuffer``.  Any other message
    decodes to None: the caller deserializes it the general way and says why
    it is refused.  :class:`NamesOnce` drops the names of a topic's messages
    after its first (the recorder's ``names: first``), ``named=False`` reads
    those.
``std_msgs/Float64MultiArray`` (commands)
    :func:`encode_commands` writes the one-dimension layout whose label is the
    reference stamp (:func:`command_label`);
    :func:`decode_commands` reads any layout.

Stamps (integer nanoseconds everywhere) are read and written here and nowhere
else: :func:`stamp_ns` and :func:`set_stamp` for a ``builtin_interfaces/Time``,
:func:`header_stamp_ns` for the ``std_msgs/Header`` at the start of CDR bytes,
:func:`command_label` and :func:`command_stamp_ns` for the reference stamp a
command carries in its layout label (of CDR bytes or of a message object).

Nothing here imports ``rclpy``; ``test/test_cdr.py`` checks every byte
against ``rclpy.serialization``.
"""

import struct
from typing import Any, Iterable, Sequence

import numpy as np
from numpy.typing import NDArray

from ..experiment.contract import COMMAND_STAMP_PREFIX

__all__ = ['CdrError', 'JointStateCodec', 'NamesOnce', 'joint_state_names',
           'encode_commands', 'decode_commands',
           'stamp_ns', 'set_stamp', 'header_stamp_ns', 'command_label', 'label_stamp_ns',
           'command_stamp_ns', 'encode_string', 'decode_string']

#: Encapsulation header of little-endian plain CDR (``CDR_LE``).
ENCAPSULATION = b'\x00\x01\x00\x00'
_HEAD = len(ENCAPSULATION)


class CdrError(ValueError):
    """Bytes that are not a well-formed message of the expected type."""


def _pad(offset, alignment):
    """Return the padding that aligns body ``offset`` (after the header) to ``alignment``."""
    return -offset % alignment


class _Writer:
    """Append CDR fields to a body (alignment relative to the body start)."""

    def __init__(self):
        self.parts, self.mask, self.size = [], [], 0

    def _append(self, data, pad=0):
        self.parts.append(b'\x00' * pad + data)
        self.mask.append(b'\x00' * pad + b'\xff' * len(data))   # padding may be any byte
        self.size += pad + len(data)

    def uint32(self, value):
        self._append(struct.pack('<I', value), _pad(self.size, 4))

    def string(self, text):
        raw = text.encode() + b'\x00'
        self.uint32(len(raw))
        self._append(raw)

    def align(self, alignment):
        self._append(b'', _pad(self.size, alignment))

    def bytes(self):
        return ENCAPSULATION + b''.join(self.parts)


class _Reader:
    """Read CDR fields of a little-endian body; :class:`CdrError` when it runs short."""

    def __init__(self, data):
        if len(data) < _HEAD or data[1] != 1:
            raise CdrError('not little-endian CDR')
        self.data, self.pos = data, _HEAD

    def _get(self, alignment, fmt):
        self.pos += _pad(self.pos - _HEAD, alignment)
        try:
            values = struct.unpack_from('<' + fmt, self.data, self.pos)
        except struct.error:
            raise CdrError('message ends early') from None
        self.pos += struct.calcsize('<' + fmt)
        return values

    def uint32(self):
        return self._get(4, 'I')[0]

    def string(self):
        size = self.uint32()
        end = self.pos + size
        if size < 1 or end > len(self.data):
            raise CdrError('bad string length')
        text = bytes(self.data[self.pos:end - 1]).decode(errors='replace')
        self.pos = end
        return text

    def float64s(self):
        count = self.uint32()
        if count:
            self.pos += _pad(self.pos - _HEAD, 8)
        end = self.pos + 8 * count
        if end > len(self.data):
            raise CdrError('float64 sequence ends early')
        values = np.frombuffer(self.data, '<f8', count, self.pos)
        self.pos = end
        return values


class JointStateCodec:
    """
    ``sensor_msgs/JointState`` with fixed ``names``: stamp and positions in, bytes out.

    Encoded messages have an empty ``frame_id``, velocity and effort.

    Parameters
    ----------
    names : sequence of str
        The ``name[]`` of every message (e.g. the channels).
    named : bool
        False: the messages' ``name[]`` is empty, their positions those of
        ``names`` in order (as the recorder's ``names: first`` records all but a
        topic's first message, :class:`NamesOnce`).

    """

    def __init__(self, names: Iterable[str], named: bool = True) -> None:
        self.names, self.named = list(names), named
        n = len(self.names)
        w = _Writer()
        w.uint32(0)                    # stamp.sec, stamp.nanosec: patched per message
        w.uint32(0)
        w.string('')
        w.uint32(n if named else 0)
        for name in self.names if named else ():
            w.string(name)
        w.uint32(n)                    # position count
        if n:
            w.align(8)
        body = b''.join(w.parts)[8:]   # from the end of the stamp to the first position
        self._prefix = body
        self._positions_at = _HEAD + 8 + len(body)
        #: The (start, bytes) runs of ``body`` that are not padding, as offsets in a message.
        self._runs = _runs(body, b''.join(w.mask)[8:], _HEAD + 8)
        self._format = f'<4siI{len(body)}s{n}dII'

    def encode(self, stamp_ns: int, positions: Iterable[float]) -> bytes:
        """Return the message stamped ``stamp_ns`` (int ns) with ``positions`` as bytes."""
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return struct.pack(self._format, ENCAPSULATION, sec, nanosec, self._prefix,
                           *positions, 0, 0)

    def template(self) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """
        Return ``(expect, mask)``: the bytes before the positions and where they must match.

        ``mask`` is 1 on the encapsulation header, names and counts, 0 on the
        stamp and on padding (the bytes :meth:`decode` compares).
        """
        at = self._positions_at
        expect, mask = np.zeros(at, dtype=np.uint8), np.zeros(at, dtype=np.uint8)
        expect[:_HEAD], mask[:_HEAD] = np.frombuffer(ENCAPSULATION, np.uint8), 1
        for start, run in self._runs:
            expect[start:start + len(run)] = np.frombuffer(run, np.uint8)
            mask[start:start + len(run)] = 1
        return expect, mask

    def decode(self, data: bytes) -> tuple[int, NDArray[np.float64]] | None:
        """
        Return ``(stamp_ns, positions)`` of a message with exactly these names, else None.

        ``positions`` is a read-only float array of one value per name.  None
        for any other message (other names or order, a ``frame_id``, fewer
        positions than names): decode it the general way to say why.
        """
        n, at = len(self.names), self._positions_at
        if len(data) < at + 8 * n or data[:4] != ENCAPSULATION:
            return None
        if data[_HEAD + 8:at] != self._prefix:      # one compare when the padding is zero
            for start, run in self._runs:
                if data[start:start + len(run)] != run:
                    return None
        sec, nanosec = struct.unpack_from('<iI', data, _HEAD)
        return sec * 1_000_000_000 + nanosec, np.frombuffer(data, '<f8', n, at)


#: Empty velocity and effort sequences: the end of a JointState of positions only.
_NO_VELOCITY_EFFORT = bytes(8)


def joint_state_names(data: bytes) -> list[str]:
    """Return the ``name[]`` of a JointState's CDR bytes (:class:`CdrError`: none such)."""
    r = _Reader(data)
    r.uint32(), r.uint32(), r.string()      # stamp, frame_id
    count = r.uint32()
    if count > len(data):
        raise CdrError('bad name count')
    return [r.string() for _ in range(count)]


class NamesOnce:
    """
    A topic's JointState bytes, the names dropped after its first message.

    Called with every message of one topic in order: the first is returned as it
    is, and its names (if any) are the topic's; a later message with exactly those
    names in order, an empty ``frame_id``, velocity and effort comes back with an
    empty ``name[]`` (stamp and positions byte for byte, padding zero, bytes after
    the message dropped), any other as it is.  Read
    back, an unnamed message takes the names of the topic's first
    (:class:`JointStateCodec` ``named=False``).  What 1000 channels save: their
    names in every message (some 12 bytes a name).
    """

    def __init__(self) -> None:
        self._first = True
        self._named = self._unnamed = b''
        self._at = self._size = 0      # 0: nothing to drop

    def __call__(self, data: bytes) -> bytes:
        """Return ``data``, without its names when they are the first message's."""
        if self._size == 0:
            if self._first:
                self._first = False
                self._start(data)
            return data
        at, end = self._at, self._size
        if len(data) < end or data[end - 8:end] != _NO_VELOCITY_EFFORT:
            return data
        # one comparison of everything between the stamp and the positions, padding
        # too (the loop's nodes pad with zeros); else the names and counts alone
        if data[_HEAD + 8:at] != self._named:
            body = np.frombuffer(data, np.uint8, at - _HEAD - 8, _HEAD + 8)
            if not np.array_equal(body & self._mask, self._expect):
                return data
        return b''.join((data[:_HEAD + 8], self._unnamed, data[at:end]))

    def _start(self, data):
        try:
            names = joint_state_names(data)
        except CdrError:
            return
        if names:
            named = JointStateCodec(names)
            self._named, self._at = named._prefix, named._positions_at
            expect, mask = (array[_HEAD + 8:] for array in named.template())
            self._mask = mask * np.uint8(0xFF)
            self._expect = expect & self._mask
            self._unnamed = JointStateCodec(names, named=False)._prefix
            self._size = self._at + 8 * len(names) + 8


def _runs(body, mask, offset):
    """Return the ``(offset + start, bytes)`` runs of ``body`` where ``mask`` is not 0."""
    runs, start = [], None
    for k, m in enumerate(mask + b'\x00'):
        if m and start is None:
            start = k
        elif not m and start is not None:
            runs.append((offset + start, body[start:k]))
            start = None
    return runs


def encode_commands(stamp_ns: int, values: Sequence[float]) -> bytes:
    """
    Return a ``std_msgs/Float64MultiArray`` command answering reference ``stamp_ns``.

    One ``layout.dim``: label :func:`command_label`,
    size and stride the number of values; ``data_offset`` 0.
    """
    n = len(values)
    w = _Writer()
    w.uint32(1)
    w.string(command_label(stamp_ns))
    w.uint32(n)
    w.uint32(n)
    w.uint32(0)                       # data_offset
    w.uint32(n)
    if n:
        w.align(8)
    return w.bytes() + struct.pack(f'<{n}d', *values)


def encode_string(text: str) -> bytes:
    """Return a ``std_msgs/String`` holding ``text``."""
    w = _Writer()
    w.string(text)
    return w.bytes()


def decode_string(data: bytes) -> str:
    """Return the text of a ``std_msgs/String`` (:class:`CdrError` if malformed)."""
    return _Reader(data).string()


def decode_commands(data: bytes | bytearray | memoryview) -> tuple[int | None,
                                                                   NDArray[np.float64]]:
    """
    Return ``(stamp_ns, values)`` of a ``std_msgs/Float64MultiArray`` in CDR bytes.

    ``stamp_ns`` is that of the first layout label made by ``command_label`` (None
    without one); ``values`` a read-only float array.  Raises :class:`CdrError`
    for bytes that are not such a message.
    """
    r = _Reader(data)
    stamp = None
    for _ in range(r.uint32()):
        label = r.string()
        r.uint32()
        r.uint32()
        if stamp is None:
            stamp = label_stamp_ns(label)
    r.uint32()                        # data_offset
    return stamp, r.float64s()


def stamp_ns(stamp: Any) -> int:
    """Return a ``builtin_interfaces/Time`` (``sec``, ``nanosec``) as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def set_stamp(stamp: Any, nanoseconds: int) -> Any:
    """Fill a ``builtin_interfaces/Time`` from integer nanoseconds; return it."""
    stamp.sec, stamp.nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return stamp


def header_stamp_ns(data: bytes) -> int | None:
    """
    Return the ``std_msgs/Header`` stamp at the start of CDR bytes (ns), or None.

    For a type whose first field is a header (4-byte encapsulation header, then
    ``int32 sec``, ``uint32 nanosec``, either endianness); None if ``data`` is
    too short or the stamp is not positive.
    """
    if len(data) < 12:
        return None
    sec, nanosec = struct.unpack_from('<iI' if data[1] & 1 else '>iI', data, _HEAD)
    stamp = sec * 1_000_000_000 + nanosec
    return stamp if stamp > 0 else None


#: The first bytes of a little-endian command with one ``layout.dim`` (as the nodes write).
_ONE_DIM = ENCAPSULATION + struct.pack('<I', 1)


def _one_label(data):
    """
    Return the label of a well-formed command of one ``layout.dim`` (``_ONE_DIM``), else None.

    The checks of :func:`decode_commands` on that layout, without its reader: the
    string, then the dim's size and stride, ``data_offset`` and the values fit.
    """
    size = int.from_bytes(data[8:12], 'little')
    at = 12 + size                     # after the label's NUL, a body offset of at - 4
    if size < 1 or at > len(data):
        return None
    at += _pad(at - _HEAD, 4) + 12     # size, stride, data_offset
    if at + 4 > len(data):
        return None
    count = int.from_bytes(data[at:at + 4], 'little')
    at += 4
    if count:
        at += _pad(at - _HEAD, 8)
    if at + 8 * count > len(data):
        return None
    return bytes(data[12:12 + size - 1]).decode(errors='replace')


def command_label(nanoseconds: int) -> str:
    """Return the layout label of a command answering the reference stamped ``nanoseconds``."""
    return f'{COMMAND_STAMP_PREFIX}{int(nanoseconds)}'


def label_stamp_ns(label: str) -> int | None:
    """Return the stamp (integer ns) in a :func:`command_label`, or None if it has none."""
    if not label.startswith(COMMAND_STAMP_PREFIX):
        return None
    try:
        return int(label[len(COMMAND_STAMP_PREFIX):])
    except ValueError:
        return None


def command_stamp_ns(command: bytes | Any) -> int | None:
    """
    Return the reference stamp (integer ns) a ``Float64MultiArray`` command answers.

    ``command`` is CDR bytes or a message object: the first ``layout.dim``
    label made by :func:`command_label`; None for a command without one (e.g.
    from another publisher) and for malformed bytes.
    """
    if isinstance(command, (bytes, bytearray, memoryview)):
        if len(command) >= 12 and command[:8] == _ONE_DIM:
            label = _one_label(command)
            if label is not None:
                return label_stamp_ns(label)
        try:
            return decode_commands(command)[0]
        except CdrError:
            return None
    for dim in command.layout.dim:
        stamp = label_stamp_ns(dim.label)
        if stamp is not None:
            return stamp
    return None
