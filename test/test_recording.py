"""Tests of the MCAP writer of preisach_ff.io.recording (no ROS process; rclpy only serializes)."""

import datetime
import io
import os
import re
import shutil
import struct

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from helpers.messages import assert_same
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import breakup_chunk, StreamReader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
from preisach_ff.io import recording
from preisach_ff.io.recording import mcap_writer, McapWriter
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
import yaml

SEPARATOR = '=' * 80
TYPES = {
    '/reference': 'sensor_msgs/msg/JointState',
    '/commands': 'std_msgs/msg/Float64MultiArray',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
T0 = 1_700_000_000 * 10**9


def joint_state(i):
    """Return the i-th JointState of the tests (stamp T0 + i ms)."""
    msg = JointState(name=['a', 'b'], position=[0.5 * i, -1.0], velocity=[1e-3 * i, 0.0],
                     effort=[float(i)] if i % 2 else [])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T0 + i * 10**6, 10**9)
    msg.header.frame_id = f'frame{i}'
    return msg


def command(i):
    """Return the i-th Float64MultiArray of the tests."""
    msg = Float64MultiArray(data=[float(i), -2.0 * i])
    msg.layout.dim = [MultiArrayDimension(label='x', size=2, stride=2)]
    msg.layout.data_offset = i
    return msg


def diagnostics(i):
    """Return the i-th DiagnosticArray of the tests (stamp T0 + i ms)."""
    msg = DiagnosticArray(status=[DiagnosticStatus(
        level=DiagnosticStatus.ERROR, name='n', message=f'm{i}', hardware_id='h',
        values=[KeyValue(key='k', value=str(i)), KeyValue(key='z', value='')])])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T0 + i * 10**6, 10**9)
    return msg


MAKERS = {'/reference': joint_state, '/commands': command, '/diagnostics': diagnostics}


def write_file(path, count=20, **kwargs):
    """
    Write ``count`` messages on each test topic.

    Returns ``(topic, cdr, msg)`` triples.  The CDR bytes are kept because rclpy leaves
    alignment padding uninitialized: serializing again may give other padding bytes.
    """
    written = []
    with McapWriter(path, **kwargs) as recorder:
        for topic, type_name in TYPES.items():
            recorder.add_channel(topic, type_name)
        for i in range(count):
            for topic, make in MAKERS.items():
                msg = make(i)
                data = serialize_message(msg)
                recorder.write(topic, data, log_time_ns=T0 + i * 10**6 + 5)
                written.append((topic, data, msg))
        assert recorder.counts == {topic: count for topic in TYPES}
    return written


#: The dependencies of the recorded types, depth first, each once, sorted per level
#: (read off their ``.msg`` files by hand), as rosbag2 Jazzy concatenates them.
DEPENDENCIES = {
    'sensor_msgs/msg/JointState': ['std_msgs/Header', 'builtin_interfaces/Time'],
    'std_msgs/msg/Float64MultiArray': ['std_msgs/MultiArrayLayout',
                                       'std_msgs/MultiArrayDimension'],
    'diagnostic_msgs/msg/DiagnosticArray': ['diagnostic_msgs/DiagnosticStatus',
                                            'diagnostic_msgs/KeyValue', 'std_msgs/Header',
                                            'builtin_interfaces/Time'],
}


def installed_msg(type_name):
    """Return the ``.msg`` text of ``pkg/Type`` or ``pkg/msg/Type`` as its package installs."""
    from ament_index_python.packages import get_package_share_directory
    package, name = type_name.split('/')[0], type_name.split('/')[-1]
    with open(os.path.join(get_package_share_directory(package), 'msg', name + '.msg')) as f:
        return f.read()


def installed_definition(type_name):
    """Return the schema rosbag2 writes for ``type_name``, from the installed ``.msg`` files."""
    return installed_msg(type_name) + ''.join(
        f'\n{SEPARATOR}\nMSG: {dep}\n{installed_msg(dep)}' for dep in DEPENDENCIES[type_name])


def test_message_definition_like_rosbag2():
    for type_name in DEPENDENCIES:
        text = mcap_writer.message_definition(type_name)
        assert text == installed_definition(type_name), type_name
    assert mcap_writer.message_definition('sensor_msgs/JointState') == \
        installed_definition('sensor_msgs/msg/JointState')


def test_message_definition_errors():
    with pytest.raises(recording.DefinitionNotFoundError):
        mcap_writer.message_definition('no_such_pkg/msg/Nothing')
    with pytest.raises(ValueError):
        mcap_writer.message_definition('std_msgs/srv/Empty')
    assert mcap_writer._has_header('sensor_msgs/msg/JointState')
    assert not mcap_writer._has_header('std_msgs/msg/Float64MultiArray')


def test_qos_metadata_yaml():
    text = mcap_writer._qos_metadata()
    assert text == (
        '- history: keep_last\n  depth: 10\n  reliability: reliable\n'
        '  durability: volatile\n  deadline:\n    sec: 0\n    nsec: 0\n'
        '  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: system_default\n'
        '  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n'
        '  avoid_ros_namespace_conventions: false')
    profiles = yaml.safe_load(mcap_writer._qos_metadata([
        {'reliability': 2, 'durability': 'TRANSIENT_LOCAL', 'depth': 1000,
         'deadline': 2**63 - 1, 'lifespan': {'sec': 1, 'nsec': 5}},
        QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT),
    ]))
    assert profiles[0]['reliability'] == 'best_effort'
    assert profiles[0]['durability'] == 'transient_local'
    assert profiles[0]['depth'] == 1000
    assert profiles[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert profiles[0]['lifespan'] == {'sec': 1, 'nsec': 5}
    assert profiles[1]['depth'] == 7 and profiles[1]['reliability'] == 'best_effort'
    assert profiles[1]['history'] == 'keep_last'
    assert mcap_writer._qos_metadata([]) == '[]'
    with pytest.raises(ValueError):
        mcap_writer._qos_metadata({'reliability': 'sometimes'})
    with pytest.raises(ValueError):
        mcap_writer._qos_metadata({'colour': 'red'})


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_round_trip(tmp_path, compression):
    path = tmp_path / 'run.mcap'
    written = write_file(path, count=30, compression=compression, chunk_size=4096)
    with open(path, 'rb') as stream:
        reader = make_reader(stream, validate_crcs=True, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == 'ros2'
        assert header.library.startswith('preisach_ff ')
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == set(TYPES.values())
        for schema in schemas.values():
            assert schema.encoding == 'ros2msg'
            assert schema.data.decode() == installed_definition(schema.name)
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(TYPES)
        for topic, channel in channels.items():
            assert channel.message_encoding == 'cdr'
            assert summary.schemas[channel.schema_id].name == TYPES[topic]
            qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
            assert qos[0]['reliability'] == 'reliable'
        stats = summary.statistics
        assert stats.message_count == len(written)
        assert {channels[t].id: 30 for t in TYPES} == dict(stats.channel_message_counts)
        assert stats.chunk_count > 1
        compressions = {c.compression for c in summary.chunk_indexes}
        assert compressions == {'' if compression == 'none' else compression}

        decoded = list(reader.iter_decoded_messages(log_time_order=False))
    assert len(decoded) == len(written)
    for k, ((_, channel, message, got), (topic, data, want)) in enumerate(zip(decoded, written)):
        i = k // len(TYPES)
        assert channel.topic == topic
        assert message.data == data
        assert message.log_time == T0 + i * 10**6 + 5
        stamped = topic != '/commands'
        assert message.publish_time == (T0 + i * 10**6 if stamped else message.log_time)
        assert_same(got, want, topic)


@pytest.mark.parametrize('compression', ['zstd', 'none'])
def test_the_writers_shortcut_writes_the_bytes_of_mcaps_add_message(tmp_path, compression):
    """``McapWriter.write`` against ``mcap.writer.Writer.add_message``: the same file."""
    rng = np.random.default_rng(24)
    topics = list(TYPES)
    messages = [(topics[rng.integers(len(topics))], rng.bytes(int(rng.integers(8, 300))),
                 int(T0 + rng.integers(-10**6, 10**9)), int(T0 + rng.integers(10**9)))
                for _ in range(3000)]   # log times out of order too, many chunks
    paths = tmp_path / 'shortcut.mcap', tmp_path / 'add_message.mcap'
    for path in paths:
        with McapWriter(path, chunk_size=8192, compression=compression,
                        library='test') as writer:
            ids = {topic: writer.add_channel(topic, TYPES[topic]) for topic in topics}
            sequence = dict.fromkeys(topics, 0)
            for topic, data, log_time, publish_time in messages:
                if path.name == 'shortcut.mcap':
                    writer.write(topic, data, log_time, publish_time)
                    continue
                writer._writer.add_message(channel_id=ids[topic], log_time=log_time,
                                           data=data, publish_time=publish_time,
                                           sequence=sequence[topic])
                sequence[topic] += 1
            if path.name == 'shortcut.mcap':
                assert writer.counts == {t: sum(m[0] == t for m in messages) for t in topics}
    assert paths[0].read_bytes() == paths[1].read_bytes()
    with open(paths[0], 'rb') as stream:
        assert make_reader(stream).get_summary().statistics.chunk_count > 10


def test_explicit_publish_time_and_channel_errors(tmp_path):
    with McapWriter(tmp_path / 'x.mcap', compression='none') as recorder:
        first = recorder.add_channel('/reference', 'sensor_msgs/msg/JointState',
                                     qos={'depth': 3}, type_hash='RIHS01_00')
        assert recorder.add_channel('/reference', 'sensor_msgs/JointState') == first
        with pytest.raises(ValueError):
            recorder.add_channel('/reference', 'std_msgs/msg/Float64MultiArray')
        with pytest.raises(ValueError):
            recorder.write('/unknown', b'\x00\x01\x00\x00', 1)
        recorder.write('/reference', serialize_message(joint_state(1)), 10, publish_time_ns=7)
        recorder.write('/reference', serialize_message(JointState()), 11)  # zero stamp
    with pytest.raises(ValueError):
        recorder.write('/reference', b'', 12)
    recorder.close()  # idempotent
    with open(recorder.path, 'rb') as stream:
        reader = make_reader(stream, validate_crcs=True)
        channel = next(iter(reader.get_summary().channels.values()))
        assert channel.metadata['topic_type_hash'] == 'RIHS01_00'
        assert yaml.safe_load(channel.metadata['offered_qos_profiles'])[0]['depth'] == 3
        times = [(m.log_time, m.publish_time) for _, _, m in reader.iter_messages()]
    assert times == [(10, 7), (11, 11)]


def test_invalid_arguments(tmp_path):
    with pytest.raises(ValueError, match='compression'):
        McapWriter(tmp_path / 'x.mcap', compression='gzip')
    with pytest.raises(ValueError, match='chunk_size'):
        McapWriter(tmp_path / 'x.mcap', chunk_size=0)


@pytest.mark.parametrize('kind', ['proc', 'under_file'])
def test_unwritable_path(tmp_path, kind):
    if kind == 'proc':
        path = '/proc/no_such_dir/run.mcap'
    else:
        (tmp_path / 'plain').write_text('not a directory')
        path = str(tmp_path / 'plain' / 'run.mcap')
    with pytest.raises(OSError) as info:
        McapWriter(path)
    assert path in str(info.value)


def test_directory_output(tmp_path):
    now = datetime.datetime(2024, 5, 6, 7, 8, 9, tzinfo=datetime.timezone.utc)
    assert recording.resolve_output(tmp_path, now) == str(tmp_path / 'run-20240506T070809Z.mcap')
    assert recording.resolve_output(tmp_path / 'f.mcap') == str(tmp_path / 'f.mcap')
    paths = []
    for k in range(2):
        with McapWriter(tmp_path) as recorder:
            recorder.add_channel('/commands', 'std_msgs/msg/Float64MultiArray')
            recorder.write('/commands', serialize_message(command(k + 1)), 1)
        paths.append(recorder.path)
    assert os.path.dirname(paths[0]) == str(tmp_path)
    assert re.fullmatch(r'run-\d{8}T\d{6}Z(-1)?\.mcap', os.path.basename(paths[0]))
    assert paths[0] != paths[1]
    for k, path in enumerate(paths):    # each file its own message, read back by mcap
        with open(path, 'rb') as f:
            found = [(channel.topic, list(decoded.data), message.log_time)
                     for _, channel, message, decoded in make_reader(
                         f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
        assert found == [('/commands', [float(k + 1), -2.0 * (k + 1)], 1)]
    nested = tmp_path / 'new' / 'dir'
    with McapWriter(str(nested) + os.sep) as recorder:
        pass
    assert os.path.dirname(recorder.path) == str(nested)


def read_prefix(data):
    """Read messages with StreamReader until the data ends; return (topic, message) pairs."""
    channels, messages = {}, []
    try:
        for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message):
                messages.append((channels[record.channel_id], record))
    except (EndOfFile, struct.error):  # truncated record: the end of what survived
        pass
    return messages


def max_lost(written, chunk_size):
    """Return how many messages one open chunk can hold at most."""
    smallest = min(len(data) for _, data, _ in written) + 31  # + message record header
    return chunk_size // smallest + 1


def check_prefix(messages, written):
    """Assert that ``messages`` are exactly the first ones of ``written``."""
    for (topic, record), (want_topic, data, _) in zip(messages, written):
        assert topic == want_topic
        assert record.data == data


def test_truncated_file_loses_one_chunk(tmp_path):
    path = tmp_path / 'full.mcap'
    written = write_file(path, count=300, compression='zstd', chunk_size=2048)
    data = path.read_bytes()
    with open(path, 'rb') as stream:
        chunk_indexes = make_reader(stream).get_summary().chunk_indexes
    chunks = [r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records
              if isinstance(r, Chunk)]
    per_chunk = [sum(isinstance(r, Message) for r in breakup_chunk(c)) for c in chunks]
    assert len(chunks) == len(chunk_indexes) > 10
    assert sum(per_chunk) == len(written)
    assert max(per_chunk) <= max_lost(written, 2048)

    cut = len(data) // 2
    complete = sum(n for n, c in zip(per_chunk, chunk_indexes)
                   if c.chunk_start_offset + c.chunk_length <= cut)
    truncated = tmp_path / 'truncated.mcap'
    truncated.write_bytes(data[:cut])
    messages = read_prefix(truncated.read_bytes())
    check_prefix(messages, written)
    # Everything before the chunk that the cut goes through is read; that chunk is lost.
    assert len(messages) == complete
    assert 0 < len(written[:len(messages)]) < len(written)


def test_unclosed_file_loses_only_the_open_chunk(tmp_path):
    path = tmp_path / 'open.mcap'
    recorder = McapWriter(path, compression='lz4', chunk_size=2048)
    written = []
    for topic, type_name in TYPES.items():
        recorder.add_channel(topic, type_name)
    for i in range(200):
        for topic, make in MAKERS.items():
            data = serialize_message(make(i))
            recorder.write(topic, data, T0 + i)
            written.append((topic, data, None))
    copy = tmp_path / 'copy.mcap'
    shutil.copyfile(path, copy)  # what a SIGKILL now would leave
    recorder.close()
    messages = read_prefix(copy.read_bytes())
    check_prefix(messages, written)
    assert 0 < len(written) - len(messages) <= max_lost(written, 2048)


def test_docstring_example_runs(tmp_path, monkeypatch):
    example = recording.__doc__.split('::', 1)[1].split('``publish_time``')[0]
    monkeypatch.chdir(tmp_path)
    exec(compile('\n'.join(line[4:] for line in example.splitlines()), 'example', 'exec'), {})
    with open(tmp_path / 'run.mcap', 'rb') as stream:
        reader = make_reader(stream, validate_crcs=True, decoder_factories=[DecoderFactory()])
        (_, channel, message, decoded), = reader.iter_decoded_messages()
    assert channel.topic == '/reference' and decoded.position == [0.25]
    assert message.publish_time == 12 * 10**9
