"""Tests of ``preisach-ff analyze`` on real MCAP files and bag directories from ``simulate``."""

import json
import os
import subprocess
import sys

from helpers import independent
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
import numpy as np
from preisach_ff.core import metrics
from preisach_ff.experiment import build, contract, params_file, schema, simulation
from preisach_ff.experiment.contract import TOPICS
from preisach_ff.io import reader, run_reader
from preisach_ff.io.mcap_writer import McapRecorder
import pytest
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cli(*args):
    return subprocess.run([sys.executable, '-m', 'preisach_ff.app.cli', *args],
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope='module')
def simulated(tmp_path_factory):
    """Simulate config/demo.yaml (a 3 s chirp) once, with its recording."""
    out = tmp_path_factory.mktemp('sim')
    proc = cli('simulate', os.path.join(REPO, 'config', 'demo.yaml'), '--out', str(out),
               '--quiet', '--mesh', '100')
    assert proc.returncode == 0, proc.stderr
    return out


def test_simulate_recording_is_a_ros2_mcap(simulated):
    with open(simulated / 'run.mcap', 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert topics == {t.recorded for t in TOPICS.values()}
        assert all(s.encoding == 'ros2msg' for s in summary.schemas.values())
        assert set(summary.statistics.channel_message_counts.values()) == {3001}
        first = next(reader.iter_decoded_messages(topics=['/compensator/state']))
        assert list(first.decoded_message.name) == [
            'actuator/command', 'actuator/model_output', 'actuator/error']


def test_analyze_reproduces_simulate_metrics(simulated, tmp_path):
    proc = cli('analyze', str(simulated / 'run.mcap'), '--out', str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    want = json.loads((simulated / 'metrics.json').read_text())
    got = json.loads((tmp_path / 'metrics.json').read_text())
    for key in ('density', 'mode', 'method', 'gain', 'mesh', 'max_step', 'samples',
                'band_edges_hz', 'channel'):
        assert got[key] == want[key], key
    assert got['reference_rate_hz'] == pytest.approx(1000.0)
    # The errors, computed here from the decoded messages (helpers/independent.py):
    # config/demo.yaml's chirp runs from 0.1 to 3 Hz in 3 s.
    expected = independent.run_metrics(simulated / 'run.mcap', chirp=(0.1, 3.0, 3.0))
    assert got['samples'] == expected['samples'] == 3001
    for key in ('max_abs_error', 'rms_error', 'model_max_abs_error'):
        assert got[key] == pytest.approx(expected[key], rel=1e-12, abs=0), key
        assert want[key] == pytest.approx(expected[key], rel=1e-12, abs=0), key
    for key in ('band_max_abs_error', 'model_band_max_abs_error'):
        for metrics_json in (got, want):
            assert [v is None for v in metrics_json[key]] == \
                [v is None for v in expected[key]], key
            assert np.allclose([v or 0 for v in metrics_json[key]],
                               [v or 0 for v in expected[key]], rtol=1e-12, atol=0), key
    assert got['config'].endswith('demo.yaml')
    for name in ('loops.png', 'time_series.png', 'error_vs_frequency.png'):
        assert (tmp_path / name).exists()


def test_chirp_frequency_is_recovered_from_the_reference():
    t = np.arange(0, 10001) / 1000.0
    chirp = build.build_signal(schema.validate('reference_generator', {}))
    freq = metrics.chirp_frequency(t, chirp(t))
    assert np.max(np.abs(freq - (0.1 + 0.99 * t))) < 1e-3     # the default: 0.1 to 10 Hz in 10 s
    assert metrics.chirp_frequency(t, np.sin(2 * np.pi * t)) is None


def test_missing_topic_is_named(tmp_path, simulated):
    # copy the recording without the plant output
    with open(simulated / 'run.mcap', 'rb') as f, \
            McapRecorder(tmp_path / 'no_output.mcap') as rec:
        reader = make_reader(f)
        for msg_schema, channel, message in reader.iter_messages():
            if channel.topic == '/output':
                continue
            rec.add_channel(channel.topic, msg_schema.name)
            rec.write(channel.topic, message.data, message.log_time, message.publish_time)
    proc = cli('analyze', str(tmp_path / 'no_output.mcap'))
    assert proc.returncode == 1
    assert 'lacks /output' in proc.stderr
    assert '/reference (sensor_msgs/msg/JointState): 3001' in proc.stderr


def test_truncated_recording_is_read_to_its_damage_and_reported(tmp_path, simulated):
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader
    data = (simulated / 'run.mcap').read_bytes()
    path = tmp_path / 'cut.mcap'
    path.write_bytes(data[:len(data) // 2])
    # what an independent streaming read finds complete before the cut
    topics, references = {}, 0
    with open(path, 'rb') as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    references += topics[record.channel_id] == '/reference'
        except Exception:   # noqa: B902  (the cut)
            pass
    assert 0 < references < 3001
    proc = cli('analyze', str(path), '--out', str(tmp_path / 'a'))
    assert proc.returncode == 0, proc.stderr
    assert f'TRUNCATED recording: {path} read up to its last complete message' in proc.stdout
    metrics = json.loads((tmp_path / 'a' / 'metrics.json').read_text())
    assert metrics['truncated'] == [str(path)] and metrics['references'] == references
    proc = cli('analyze', str(path), '--out', str(tmp_path / 'b'), '--strict')
    assert proc.returncode == 1
    assert 'recording truncated (--strict)' in proc.stderr


def test_unreadable_recording(tmp_path):
    proc = cli('analyze', str(tmp_path / 'none.mcap'))
    assert proc.returncode == 1 and 'cannot read recording' in proc.stderr


def test_recording_round_trips_the_run(simulated):
    """Plumbing: the arrays of the run that simulate wrote come back bit for bit."""
    params = params_file.load_file(os.path.join(REPO, 'config', 'demo.yaml'))
    run = simulation.simulate(simulation.apply_overrides(params, mesh=100))
    back = run_reader.load(simulated / 'run.mcap')
    for name in ('r', 'u', 'y_model', 'y'):
        assert np.array_equal(getattr(back, name), getattr(run, name)), name
    assert np.allclose(back.t, run.t, atol=1e-9)


SERVICE_EVENT = '/compensator/reset/_service_event'


def copy_recording(source, dest, keep=lambda topic, index: True, extra=False, split=None,
                   rename=None):
    """
    Copy an MCAP recording message by message with the mcap Writer; return the paths.

    ``keep(topic, index)`` drops messages (``index`` counts per topic); ``extra`` adds an
    unrelated ``/chatter`` topic and a service event topic whose schema (a ``.srv`` text,
    as rosbag2 records service events) the ros2msg decoder cannot parse; ``split`` (a log
    time) writes the messages before and after it into two files; ``rename`` maps topics
    to new names.
    """
    with open(source, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
        messages = list(reader.iter_messages(log_time_order=True))
    paths = [dest] if split is None else [os.path.join(dest, f'{name}.mcap')
                                          for name in ('part_b', 'part_a')]
    if split is not None:
        os.makedirs(dest)
    writers = []
    for path in paths:
        writer = Writer(open(path, 'wb'))
        writer.start(profile='ros2', library='test')
        ids = {}
        for cid, channel in summary.channels.items():
            msg_schema = summary.schemas[channel.schema_id]
            sid = writer.register_schema(msg_schema.name, msg_schema.encoding, msg_schema.data)
            topic = (rename or {}).get(channel.topic, channel.topic)
            ids[cid] = writer.register_channel(topic, channel.message_encoding, sid,
                                               channel.metadata)
        if extra:
            sid = writer.register_schema('std_msgs/msg/String', 'ros2msg', b'string data\n')
            ids['chatter'] = writer.register_channel('/chatter', 'cdr', sid)
            sid = writer.register_schema('std_srvs/srv/Trigger_Event', 'ros2msg',
                                         b'---\nbool success\nstring message\n')
            ids['event'] = writer.register_channel(SERVICE_EVENT, 'cdr', sid)
        if path == paths[0]:
            for record in metadata:
                writer.add_metadata(record.name, record.metadata)
        writers.append((writer, ids))
    index = {}
    for msg_schema, channel, message in messages:
        k = index[channel.topic] = index.get(channel.topic, -1) + 1
        if not keep(channel.topic, k):
            continue
        writer, ids = writers[0 if split is None or message.log_time < split else 1]
        writer.add_message(ids[channel.id], message.log_time, message.data,
                           message.publish_time)
        if extra and k % 500 == 0 and channel.topic == '/reference':
            writer.add_message(ids['chatter'], message.log_time, b'\x00\x01\x00\x00\x01\x00'
                               b'\x00\x00\x00\x00', message.log_time)
            writer.add_message(ids['event'], message.log_time, b'\x00\x01\x00\x00\x01',
                               message.log_time)
    for writer, _ in writers:
        writer.finish()
    return paths


def test_bag_directory_of_split_files_analyzes_like_the_single_file(simulated, tmp_path):
    with open(simulated / 'run.mcap', 'rb') as f:
        summary = make_reader(f).get_summary()
    middle = (summary.statistics.message_start_time + summary.statistics.message_end_time) // 2
    bag = tmp_path / 'bag'
    first, second = copy_recording(simulated / 'run.mcap', str(bag), extra=True, split=middle)
    # metadata.yaml lists the files in reading order (not their name order), as rosbag2 does
    (bag / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': {
        'version': 9, 'storage_identifier': 'mcap',
        'relative_file_paths': [os.path.basename(first), os.path.basename(second)]}}))
    # (the service event's schema, a .srv text, does not parse as ros2msg: the
    # readers below must count that channel without decoding it)
    recording, messages = reader.read_messages(bag, ['/reference'])
    assert recording.files == [first, second]
    times = [t for t, _ in messages['/reference']]
    assert len(times) == 3001 and times == sorted(times)
    assert recording.counts[SERVICE_EVENT] == recording.counts['/chatter'] == 7

    proc = cli('analyze', str(bag), '--strict')
    assert proc.returncode == 0, proc.stderr
    assert f'skipped: /chatter, /commands, {SERVICE_EVENT}' in proc.stdout
    got = json.loads((bag / 'analysis' / 'metrics.json').read_text())
    proc = cli('analyze', str(simulated / 'run.mcap'), '--out', str(tmp_path / 'single'))
    assert proc.returncode == 0, proc.stderr
    want = json.loads((tmp_path / 'single' / 'metrics.json').read_text())
    assert got['skipped_topics'] == ['/chatter', '/commands', SERVICE_EVENT]
    assert want['skipped_topics'] == ['/commands']
    for key in ('recording', 'skipped_topics'):
        del got[key], want[key]
    assert got == want
    assert got['samples'] == 3001 and got['missing_commands'] == 0


def test_topic_names_are_settable_and_a_missing_one_lists_the_topics(simulated, tmp_path):
    names = {'/reference': '/ref_in', '/compensator/state': '/comp', '/output': '/plant_y'}
    path, = copy_recording(simulated / 'run.mcap', str(tmp_path / 'renamed.mcap'),
                           rename=names)
    proc = cli('analyze', path, '--out', str(tmp_path / 'a'), '--reference', 'ref_in',
               '--state', '/comp', '--output', '/plant_y')
    assert proc.returncode == 0, proc.stderr
    got = json.loads((tmp_path / 'a' / 'metrics.json').read_text())
    assert got['topics'] == {'reference': '/ref_in', 'state': '/comp', 'output': '/plant_y'}
    want = json.loads((simulated / 'metrics.json').read_text())
    assert got['samples'] == 3001
    assert got['max_abs_error'] == pytest.approx(want['max_abs_error'], rel=1e-12)
    proc = cli('analyze', path, '--reference', 'ref_in', '--state', '/comp')
    assert proc.returncode == 1
    assert 'lacks /output; it has /commands (std_msgs/msg/Float64MultiArray): 3001, ' \
        '/comp (sensor_msgs/msg/JointState): 3001' in proc.stderr
    # a topic of the wrong layout is named, not a traceback
    proc = cli('analyze', path, '--reference', 'ref_in', '--state', '/comp',
               '--output', '/comp')
    assert proc.returncode == 1 and "has no value 'actuator'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


# Dropped on purpose, by message index per topic (the run has 3001 samples).
DROPPED = {'/reference': {100, 101, 102, 2000},        # holes in the reference grid
           '/compensator/state': {200, 201},           # references without a command
           '/output': {300, 900, 901, 902, 903}}       # commands without an output


def test_dropped_samples_are_counted_exactly(simulated, tmp_path):
    path, = copy_recording(simulated / 'run.mcap', str(tmp_path / 'lossy.mcap'),
                           keep=lambda topic, k: k not in DROPPED.get(topic, ()))
    proc = cli('analyze', path, '--out', str(tmp_path / 'lossy'))
    assert proc.returncode == 0, proc.stderr
    got = json.loads((tmp_path / 'lossy' / 'metrics.json').read_text())
    assert got['references'] == 3001 - 4
    assert got['missing_references'] == 4
    assert got['missing_commands'] == 2
    assert got['missing_outputs'] == 5
    assert got['longest_miss_run'] == 4
    assert got['order_paired'] == 0
    assert got['samples'] == 3001 - 4 - 2 - 5
    assert ('missing: 4 references, 2 commands, 5 outputs; longest run of misses 4'
            in proc.stdout)
    strict = cli('analyze', path, '--out', str(tmp_path / 'strict'), '--strict')
    assert strict.returncode == 1
    assert '11 samples missing (--strict)' in strict.stderr
    # the complete samples are exactly the original ones
    full = run_reader.load(simulated / 'run.mcap')
    lossy = run_reader.replay(path)
    lost = {100, 101, 102, 2000, 200, 201, 300, 900, 901, 902, 903}
    keep = [k for k in range(3001) if k not in lost]
    assert np.array_equal(lossy.run.y, full.y[keep])
    assert np.array_equal(lossy.run.u, full.u[keep])


def test_outputs_without_the_reference_stamp_pair_by_order():
    refs = [(1000 * k, ['a'], [0.1 * k]) for k in range(10)]
    states = [(1000 * k, ['a/command', 'a/model_output', 'a/error'], [k, k, 0.0])
              for k in range(10) if k != 4]
    # a plant stamping the receive time: no output stamp matches a reference
    outputs = [(1000 * k + 7, ['a'], [float(k)]) for k in range(10) if k not in (4, 6)]
    paired = contract.pair(refs, states, outputs, ['a'])
    assert paired.missing_commands == 1 and paired.missing_outputs == 1
    assert paired.order_paired == 8 and paired.longest_miss_run == 1
    # the k-th answered reference takes the k-th output: the lost one shows at the end
    assert paired.y[:, 0].tolist() == [0, 1, 2, 3, 5, 7, 8, 9]
    assert paired.stamps_ns.tolist() == [0, 1000, 2000, 3000, 5000, 6000, 7000, 8000]
    # a pause longer than gap_ns is not a loss; a shorter hole is
    stamps = [0, 1000, 2000, 3000, 11000, 12000, 14000, 15000]
    refs = [(k, ['a'], [0.0]) for k in stamps]
    states = [(k, ['a/command', 'a/model_output', 'a/error'], [0.0] * 3) for k in stamps]
    outputs = [(k, ['a'], [0.0]) for k in stamps]
    paired = contract.pair(refs, states, outputs, ['a'], gap_ns=5000)
    assert paired.missing_references == 1 and paired.longest_miss_run == 1
    assert paired.order_paired == 0 and paired.stamps_ns.tolist() == stamps
    assert contract.pair(refs, states, outputs, ['a']).missing_references == 8


def test_bag_directory_errors_and_order(simulated, tmp_path):
    bag = tmp_path / 'bag'
    bag.mkdir()
    with pytest.raises(reader.RecordingError, match='no .mcap files'):
        reader.recording_files(bag)
    for name in ('b_1.mcap', 'a_0.mcap'):
        (bag / name).write_bytes((simulated / 'run.mcap').read_bytes())
    assert reader.recording_files(bag) == [str(bag / 'a_0.mcap'), str(bag / 'b_1.mcap')]
    (bag / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': {
        'relative_file_paths': ['b_1.mcap', 'c_2.mcap']}}))
    with pytest.raises(reader.RecordingError, match=r"lists missing files \[.*c_2.mcap'\]"):
        reader.recording_files(bag)
    (bag / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': {
        'relative_file_paths': ['b_1.db3']}}))
    (bag / 'b_1.db3').write_text('sqlite')
    proc = cli('analyze', str(bag))
    assert proc.returncode == 1 and 'only MCAP storage is supported' in proc.stderr
