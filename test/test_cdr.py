"""The run's messages as CDR bytes (``io.cdr``) against rclpy's own serialization."""

import random

from preisach_ff.io import cdr
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

NAMES = [['actuator'], ['a', 'bb', 'ccc', 'dddd', 'eeeee'], [],
         ['x/command', 'x/model_output', 'x/error']]
STAMPS = [1, 999_999_999, 1_765_000_000_123_456_789]


def _joint_state(names, stamp, positions, frame_id=''):
    msg = JointState(name=names, position=positions)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10 ** 9)
    msg.header.frame_id = frame_id
    return msg


@pytest.mark.parametrize('names', NAMES)
@pytest.mark.parametrize('stamp', STAMPS)
def test_joint_state_bytes_are_what_rclpy_reads_and_writes(names, stamp):
    codec = cdr.JointStateCodec(names)
    positions = [random.uniform(-1e3, 1e3) for _ in names]
    assert deserialize_message(codec.encode(stamp, positions), JointState) == \
        _joint_state(names, stamp, positions)
    message = serialize_message(_joint_state(names, stamp, positions))
    decoded_stamp, decoded = codec.decode(message)
    assert decoded_stamp == stamp and decoded.tolist() == positions


@pytest.mark.parametrize('msg', [
    _joint_state(['actuator'], 5, [0.5], frame_id='base'),       # a frame id
    _joint_state(['other'], 5, [0.5]),                           # another name
    _joint_state(['actuato'], 5, [0.5]),                         # a shorter one
    _joint_state(['actuator', 'x'], 5, [0.5, 1.0]),              # one more channel
    _joint_state(['actuator'], 5, []),                           # no position
    _joint_state([], 5, [0.5]),                                  # no name
])
def test_any_other_joint_state_is_left_to_the_general_path(msg):
    assert cdr.JointStateCodec(['actuator']).decode(serialize_message(msg)) is None


def test_padding_may_be_any_byte_but_a_name_byte_may_not():
    names = ['a', 'bb', 'ccc', 'dddd', 'eeeee']
    codec = cdr.JointStateCodec(names)
    message = bytearray(serialize_message(_joint_state(names, 7, [1.0] * 5)))
    expect, mask = codec.template()
    padding = [k for k in range(4, len(mask)) if not mask[k] and k >= 12]
    assert padding                          # these names are padded
    for k in padding:
        message[k] = 0xA5                   # a serializer may leave garbage there
    assert codec.decode(bytes(message))[1].tolist() == [1.0] * 5
    named = [k for k in range(12, len(mask)) if mask[k]]
    for k in named:
        damaged = bytearray(message)
        damaged[k] ^= 0x01
        assert codec.decode(bytes(damaged)) is None, k


@pytest.mark.parametrize('values', [[], [0.5], [1.0, -2.0, 3.5]])
@pytest.mark.parametrize('stamp', STAMPS)
def test_command_bytes_are_what_rclpy_reads_and_writes(values, stamp):
    msg = Float64MultiArray(data=values, layout=MultiArrayLayout(dim=[MultiArrayDimension(
        label=f'stamp_ns={stamp}', size=len(values), stride=len(values))]))
    assert deserialize_message(cdr.encode_commands(stamp, values), Float64MultiArray) == msg
    decoded_stamp, decoded = cdr.decode_commands(serialize_message(msg))
    assert decoded_stamp == stamp and decoded.tolist() == values


def test_commands_of_other_publishers_decode_without_a_stamp():
    plain = serialize_message(Float64MultiArray(data=[0.25, 0.5]))
    assert cdr.decode_commands(plain)[0] is None
    assert cdr.decode_commands(plain)[1].tolist() == [0.25, 0.5]
    two = Float64MultiArray(data=[1.0], layout=MultiArrayLayout(dim=[
        MultiArrayDimension(label='rows', size=1, stride=1),
        MultiArrayDimension(label='stamp_ns=42', size=1, stride=1)], data_offset=0))
    assert cdr.command_stamp_ns(serialize_message(two)) == 42


def test_malformed_bytes_are_refused():
    data = cdr.encode_commands(7, [1.0, 2.0])
    with pytest.raises(cdr.CdrError):
        cdr.decode_commands(data[:-3])
    with pytest.raises(cdr.CdrError):
        cdr.decode_commands(b'\x00\x00\x00\x00' + data[4:])    # big endian header
    assert cdr.command_stamp_ns(data[:10]) is None


def test_command_stamp_of_damaged_bytes_is_the_full_decoders():
    """The one-dim shortcut of ``command_stamp_ns`` answers as ``decode_commands`` does."""
    rng = random.Random(24)
    good = [cdr.encode_commands(rng.randrange(10**18), [rng.random()] * n)
            for n in (0, 1, 3, 10)]
    good.append(serialize_message(Float64MultiArray(data=[1.0], layout=MultiArrayLayout(
        dim=[MultiArrayDimension(label='stamp_ns=5', size=1, stride=1)]))))

    def decoded(data):
        try:
            return cdr.decode_commands(data)[0]
        except cdr.CdrError:
            return None
    stamps = set()
    for _ in range(20000):
        data = bytearray(rng.choice(good))
        change = rng.randrange(4)
        if change == 0:
            data = data[:rng.randrange(len(data))]
        elif change == 1:
            for _ in range(rng.randrange(1, 4)):
                data[rng.randrange(len(data))] = rng.randrange(256)
        elif change == 2:
            data += bytes(rng.randrange(9))
        else:
            data[8:12] = rng.randrange(60).to_bytes(4, 'little')   # the label's length
        stamp = cdr.command_stamp_ns(bytes(data))
        assert stamp == decoded(bytes(data)), bytes(data)
        stamps.add(stamp)
    assert None in stamps and len(stamps) > 20    # refused ones and read ones both seen


def test_header_stamp_ns():
    stamped = JointState(name=['a'], position=[1.0])
    cdr.set_stamp(stamped.header.stamp, 12 * 10**9 + 34)
    assert cdr.stamp_ns(stamped.header.stamp) == 12 * 10**9 + 34
    assert cdr.header_stamp_ns(serialize_message(stamped)) == 12 * 10**9 + 34
    big_endian = b'\x00\x00\x00\x00' + (5).to_bytes(4, 'big') + (6).to_bytes(4, 'big')
    assert cdr.header_stamp_ns(big_endian) == 5 * 10**9 + 6
    assert cdr.header_stamp_ns(b'\x00\x01\x00\x00') is None


@pytest.mark.parametrize('codec_bytes', [True, False])
def test_names_once_drops_the_names_after_the_first(codec_bytes):
    """The bytes without names are what rclpy reads: stamp and positions kept, name[] empty."""
    names = [f'act{k:03d}' for k in range(7)]
    once, unnamed = cdr.NamesOnce(), cdr.JointStateCodec(names, named=False)

    def message(k, which=names, frame_id='', **fields):
        msg = JointState(name=which, position=[k + 0.25 * i for i in range(len(which))],
                         **fields)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000 + k, 1000 * k
        msg.header.frame_id = frame_id
        return (cdr.JointStateCodec(which).encode(cdr.stamp_ns(msg.header.stamp),
                                                  msg.position)
                if codec_bytes and which == names and not fields and not frame_id
                else serialize_message(msg))
    first = message(0)
    assert once(first) == first
    for k in range(1, 4):
        data = once(message(k))
        msg = deserialize_message(data, JointState)
        assert (list(msg.name), list(msg.position)) == ([], [k + 0.25 * i for i in range(7)])
        assert cdr.stamp_ns(msg.header.stamp) == (1_700_000_000 + k) * 10 ** 9 + 1000 * k
        assert unnamed.decode(data)[0] == cdr.stamp_ns(msg.header.stamp)
        assert unnamed.encode(cdr.stamp_ns(msg.header.stamp), msg.position) == data
    # any other message as it is: other names or order, a frame_id, velocities
    for other in (message(5, names[::-1]), message(6, names[:3]),
                  message(7, velocity=[1.0] * 7), message(8, frame_id='base')):
        assert once(other) == other
    unnamed_first = cdr.NamesOnce()   # a first message without names: nothing dropped
    empty = serialize_message(JointState(position=[1.0]))
    assert unnamed_first(empty) == empty and once(b'\x00\x01') == b'\x00\x01'
