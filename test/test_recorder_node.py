"""
End-to-end tests of the ``recorder`` node: real processes, real DDS on localhost.

The recorder starts first; ``helpers/publish_burst.py`` waits until it has subscribed,
publishes deterministic messages and exits once they are acknowledged.
"""

import collections
import io
import os
import signal
import sys
import time

from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
from preisach_ff.app import processes
import pytest
from rclpy.serialization import serialize_message

HELPERS = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'helpers')
sys.path.insert(0, HELPERS)

from helpers.messages import assert_same  # noqa: E402
from helpers.ros_harness import Harness  # noqa: E402
import publish_burst  # noqa: E402

pytestmark = pytest.mark.ros

TIMEOUT = 30.0
MAKERS = {'/reference': publish_burst.make_reference, '/commands': publish_burst.make_command,
          '/diagnostics': publish_burst.make_diagnostics}
TYPES = {'/reference': 'sensor_msgs/msg/JointState',
         '/commands': 'std_msgs/msg/Float64MultiArray',
         '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}


def recorder_argv(output, *params):
    """Return the command line of a recorder writing to ``output``."""
    argv = [sys.executable, '-m', 'preisach_ff.ros.recorder_node', '--ros-args',
            '-p', f'output:={output}']
    for param in params:
        argv += ['-p', param]
    return argv


def wait_for(predicate, timeout=TIMEOUT, what='condition'):
    """Poll ``predicate`` every 0.05 s until it is true; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f'timed out waiting for {what}')
        time.sleep(0.05)


def run_burst(ros_env, tmp_path, count, diagnostics=5, skip=()):
    """Run the publisher to completion; return its exit status."""
    proc = processes.start(
        [sys.executable, os.path.join(HELPERS, 'publish_burst.py'), '--count', str(count),
         '--diagnostics', str(diagnostics), '--rate', '500', '--timeout', str(TIMEOUT),
         '--skip', *map(str, skip)],
        ros_env, tmp_path / 'publisher.log')
    try:
        return proc.wait(timeout=2 * TIMEOUT + count / 500)
    finally:
        processes.stop(proc)


def log_text(tmp_path, name):
    """Return the text of a process log written by the ``ros_process`` fixture."""
    return (tmp_path / f'{name}.log').read_text(errors='replace')


def expected_count(topic, count, diagnostics):
    """Return how many messages ``publish_burst`` sends on ``topic``."""
    return diagnostics if topic == '/diagnostics' else count


def test_records_everything_until_sigint(ros_env, ros_process, tmp_path):
    count, diagnostics = 300, 5
    output = tmp_path / 'out.mcap'
    recorder = ros_process(recorder_argv(output, 'chunk_size:=8192'), name='recorder')
    assert run_burst(ros_env, tmp_path, count, diagnostics) == 0, \
        (tmp_path / 'publisher.log').read_text()
    # The recorder's own report, once it has taken every message: exact counts.
    harness = Harness(ros_env['ROS_DOMAIN_ID'])
    try:
        harness.watch_diagnostics()
        report = harness.fresh_diagnostics('/recorder', timeout=TIMEOUT, check=lambda d: min(
            int(d.get(f'recorded./{t}', 0)) for t in ('reference', 'commands')) >= count)
    finally:
        harness.close()
    assert report is not None, log_text(tmp_path, 'recorder')
    assert (report['recorded./reference'], report['recorded./commands'],
            report['lost./reference'], report['lost./commands']) == \
        (str(count), str(count), '0', '0'), report
    assert processes.stop(recorder, timeout=TIMEOUT) == 0
    log = log_text(tmp_path, 'recorder')
    assert f'recording to {output}' in log

    with open(output, 'rb') as stream:
        reader = make_reader(stream, validate_crcs=True, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(TYPES)
        for topic, channel in channels.items():
            assert summary.schemas[channel.schema_id].name == TYPES[topic]
            assert summary.schemas[channel.schema_id].encoding == 'ros2msg'
            assert channel.message_encoding == 'cdr'
            assert 'reliability: reliable' in channel.metadata['offered_qos_profiles']
            assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
        counts = {t: summary.statistics.channel_message_counts[c.id]
                  for t, c in channels.items()}
        seen = collections.Counter()
        own = []  # the recorder's own diagnostics
        for _, channel, message, decoded in reader.iter_decoded_messages(
                log_time_order=False):
            if channel.topic == '/diagnostics' and decoded.status[0].name != 'burst':
                own.append({kv.key: kv.value for kv in decoded.status[0].values})
                continue
            i = seen[channel.topic]
            seen[channel.topic] += 1
            want = MAKERS[channel.topic](i)
            assert_same(decoded, want, f'{channel.topic}[{i}]')
            if channel.topic == '/commands':
                assert message.publish_time == message.log_time
            else:
                assert message.publish_time == publish_burst.stamp_ns(i)
    assert dict(seen) == {t: expected_count(t, count, diagnostics) for t in TYPES}
    assert counts['/diagnostics'] == diagnostics + len(own)
    # Each of the recorder's reports in the file counts what it had recorded by then:
    # never less than the report before it, never more than was sent.
    recorded = [int(d.get('recorded./reference', 0)) for d in own]
    assert recorded == sorted(recorded) and recorded[-1] <= count, recorded
    assert all(d.get('lost./reference', '0') == '0' for d in own), own
    log = log_text(tmp_path, 'recorder')
    assert f'/reference: {count}' in log and 'lost./reference 0' in log, log


def test_counts_references_missing_from_the_stamp_grid(ros_env, ros_process, tmp_path):
    """References left out of the 2 ms grid are counted lost exactly, in the final log."""
    count, skip = 200, (50, 100, 101, 102)
    recorder = ros_process(
        recorder_argv(tmp_path / 'out.mcap', "topics:=['reference', 'commands']"),
        name='recorder')
    assert run_burst(ros_env, tmp_path, count, diagnostics=0, skip=skip) == 0
    assert processes.stop(recorder, timeout=TIMEOUT) == 0
    log = log_text(tmp_path, 'recorder')
    assert f'/reference: {count - len(skip)}, /commands: {count}; ' \
        f'lost./reference {len(skip)}, lost./commands 0)' in log, log


def read_prefix(path):
    """Decode an unfinished MCAP file with StreamReader up to where it breaks off."""
    schemas, channels = {}, {}
    messages = collections.defaultdict(list)
    factory = DecoderFactory()
    try:
        for record in StreamReader(io.BytesIO(path.read_bytes()), validate_crcs=True).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = (record.topic, schemas[record.schema_id])
            elif isinstance(record, Message):
                topic, schema = channels[record.channel_id]
                messages[topic].append(factory.decoder_for('cdr', schema)(record.data))
    except EndOfFile:  # the chunk that was being written when the recorder died
        pass
    return messages


def test_sigkill_loses_at_most_one_chunk(ros_env, ros_process, tmp_path):
    count, chunk_size = 400, 4096
    topics = ('/reference', '/commands')
    output = tmp_path / 'killed.mcap'
    recorder = ros_process(
        recorder_argv(output, f'chunk_size:={chunk_size}', 'compression:=none',
                      "topics:=['reference', 'commands']"),
        name='recorder')
    assert run_burst(ros_env, tmp_path, count, diagnostics=0) == 0
    smallest = min(len(serialize_message(MAKERS[t](0))) for t in topics)
    per_chunk = chunk_size // (smallest + 31) + 1  # message record: 31 bytes + data

    def readable():
        return sum(len(m) for m in read_prefix(output).values()) if output.exists() else 0

    # Everything but the open chunk reaches the file as soon as the recorder catches up.
    wait_for(lambda: readable() >= 2 * count - per_chunk, what='the chunks on disk')
    os.killpg(recorder.pid, signal.SIGKILL)
    recorder.wait(timeout=TIMEOUT)

    messages = read_prefix(output)
    recovered = sum(len(m) for m in messages.values())
    assert 2 * count - per_chunk <= recovered <= 2 * count   # the flush may have written all
    for topic in topics:
        for i, decoded in enumerate(messages[topic]):  # an exact prefix of what was sent
            assert_same(decoded, MAKERS[topic](i), f'{topic}[{i}]')


@pytest.mark.parametrize('param', ['output:=/proc/no_such_dir/run.mcap',
                                   'compression:=gzip'])
def test_bad_output_or_parameter_exits_1(ros_process, tmp_path, param):
    argv = [sys.executable, '-m', 'preisach_ff.ros.recorder_node', '--ros-args', '-p', param]
    proc = ros_process(argv, name='recorder')
    assert proc.wait(timeout=TIMEOUT) == 1
    errors = [line for line in log_text(tmp_path, 'recorder').splitlines() if 'ERROR' in line]
    assert len(errors) == 1, errors
    assert param.split(':=')[1] in errors[0]


def test_names_first_records_the_arrays_and_reads_back_with_the_names(
        ros_env, ros_process, tmp_path):
    """
    ``names: first``: each run topic's names in its first message only; read back whole.

    20 channels, 30 samples of /reference, /compensator/state and /output published as
    message objects (rclpy's bytes, padding not zero); one reference of other names in
    the middle is recorded as received.  Oracles: what was published, read back by
    ``read_run`` (the package), by ``mcap_ros2`` (the names in the first message, the
    later ones of an empty ``name[]``) and by ``rosbags`` (``read_messages``).
    """
    from preisach_ff.experiment import contract
    from preisach_ff.io import recording
    from sensor_msgs.msg import JointState
    channels = [f'act{k:02d}' for k in range(20)]
    names = {'/reference': channels, '/output': channels,
             '/compensator/state': contract.state_names(channels)}
    t0 = time.time_ns() + 3600 * 10 ** 9

    def sample(topic, k, which=None):
        width = len(names[topic])
        msg = JointState(name=which or names[topic],
                         position=[0.001 * k + 0.01 * i + len(topic) for i in range(width)])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t0 + k * 10 ** 6, 10 ** 9)
        return msg

    output = tmp_path / 'names.mcap'
    recorder = ros_process(recorder_argv(
        output, 'names:=first', 'topics:=[reference, compensator/state, output]'),
        name='recorder')
    harness = Harness(ros_env['ROS_DOMAIN_ID'])
    try:
        pubs = {topic: harness.node.create_publisher(JointState, topic, 1000)
                for topic in names}
        harness.watch_diagnostics()
        assert harness.spin_until(lambda: all(p.get_subscription_count() for p in
                                              pubs.values()), TIMEOUT), log_text(tmp_path,
                                                                                 'recorder')
        published = {topic: [] for topic in names}
        for k in range(30):
            for topic, pub in pubs.items():
                msg = sample(topic, k)
                if topic == '/reference' and k == 15:   # other names: recorded as they are
                    msg = sample(topic, k, list(reversed(channels)))
                pub.publish(msg)
                published[topic].append(msg)
            harness.spin_for(0.002)
        report = harness.fresh_diagnostics('/recorder', timeout=TIMEOUT, check=lambda d: all(
            d.get(f'recorded.{t}') == '30' for t in names))
        assert report is not None, harness.diagnostics
        assert all(report[f'lost.{t}'] == '0' for t in names), report
    finally:
        harness.close()
    assert processes.stop(recorder, timeout=TIMEOUT) == 0

    # an independent reader: valid JointStates, the names in each topic's first only
    with open(output, 'rb') as stream:
        reader = make_reader(stream, validate_crcs=True, decoder_factories=[DecoderFactory()])
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert metadata[contract.NAMES_METADATA] == dict.fromkeys(names, 'first')
        seen = collections.Counter()
        sizes = collections.defaultdict(list)
        for _, channel, message, decoded in reader.iter_decoded_messages():
            topic, i = channel.topic, seen[channel.topic]
            seen[topic] += 1
            want = published[topic][i]
            named = i == 0 or (topic == '/reference' and i == 15)
            assert list(decoded.name) == (list(want.name) if named else []), (topic, i)
            assert list(decoded.position) == list(want.position), (topic, i)
            assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == \
                (want.header.stamp.sec, want.header.stamp.nanosec)
            assert message.publish_time == t0 + i * 10 ** 6
            sizes[topic].append(len(message.data))
    assert dict(seen) == dict.fromkeys(names, 30)
    for topic, size in sizes.items():   # CDR header, stamp, frame_id, counts,
        # positions, no velocity, no effort
        assert size[1] == 4 + 8 + 8 + 4 + 4 + 8 * len(names[topic]) + 8, (topic, size[:2])
    # the package's readers give every message its names
    run = recording.read_run(output)
    assert run.channels == channels
    by_stamp = {m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec: m
                for m in published['/reference']}
    for k, stamp in enumerate(run.stamp0_ns + np.round(run.t * 1e9).astype(np.int64)):
        ref = by_stamp[int(stamp)]
        assert run.r[k].tolist() == [dict(zip(ref.name, ref.position))[c] for c in channels]
    assert len(run.t) == 30
    np.testing.assert_array_equal(run.y, [m.position for m in published['/output']])
    np.testing.assert_array_equal(run.u, [m.position[0::3] for m in
                                          published['/compensator/state']])
    _, messages = recording.read_messages(output, ['/output'])   # rosbags, no decoder
    assert [list(m.name) for _, m in messages['/output']] == [channels] + [[]] * 29
    # identify's reader: the reference as the commands, by name (k = 15's names reversed)
    pairs, _ = recording.read_pairs(output, '/reference', '/output', channel='act03')
    u, y = pairs['act03'].u, pairs['act03'].y
    assert u.tolist() == [dict(zip(m.name, m.position))['act03']
                          for m in published['/reference']]
    assert y.tolist() == [m.position[3] for m in published['/output']]
