"""
Tests of ``preisach-ff analyze`` on real recordings from ``simulate``.

The single MCAP file ``simulate`` writes, and the same messages as every kind of
rosbag2 bag ``rosbags`` writes (mcap and sqlite3 storage, split, file and
message compression; ``helpers/bags.py``): each analyzes to the same result.
"""

import json
import os
import subprocess
import sys

from helpers import bags, commands, independent
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
import numpy as np
from preisach_ff.core import metrics
from preisach_ff.app import cli as ff_cli
from preisach_ff.experiment import build, params_file, schema, simulation
from preisach_ff.experiment.contract import TOPICS
from preisach_ff.io import recording
from preisach_ff.io.recording import McapWriter
import pytest
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cli(*args):
    """Run ``preisach-ff`` in a child (simulate's recording, analyze's reproduction of it)."""
    return subprocess.run([sys.executable, '-m', 'preisach_ff.app.cli', *args],
                          capture_output=True, text=True, timeout=600)


#: One xdist worker takes the whole module (make test: --dist loadgroup): the simulated recording,
#: module-scoped, is made once.
pytestmark = pytest.mark.xdist_group('analysis')


@pytest.fixture(scope='module')
def simulated(tmp_path_factory):
    """Simulate config/demo.yaml (a 3 s chirp) once, with its recording."""
    out = tmp_path_factory.mktemp('sim')
    proc = cli('simulate', os.path.join(REPO, 'config', 'demo.yaml'), '--out', str(out),
               '--quiet', '--mesh', '100', '--figures', 'none')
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
            McapWriter(tmp_path / 'no_output.mcap') as rec:
        reader = make_reader(f)
        for msg_schema, channel, message in reader.iter_messages():
            if channel.topic == '/output':
                continue
            rec.add_channel(channel.topic, msg_schema.name)
            rec.write(channel.topic, message.data, message.log_time, message.publish_time)
    proc = commands.in_process('analyze', str(tmp_path / 'no_output.mcap'))
    assert proc.returncode == 1
    # what test_bench --no-plant records when no driver publishes /output: said so
    assert 'lacks /output: the run recorded no /output (' in proc.stderr
    assert "the actuator's driver must publish it" in proc.stderr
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
    # (figures of a recording: test_analyze_reproduces_simulate_metrics)
    proc = commands.in_process('analyze', str(path), '--out', str(tmp_path / 'a'),
                               '--figures', 'none')
    assert proc.returncode == 0, proc.stderr
    assert f'TRUNCATED recording: {path} read up to its last complete message' in proc.stdout
    metrics = json.loads((tmp_path / 'a' / 'metrics.json').read_text())
    assert metrics['truncated'] == [str(path)] and metrics['references'] == references
    proc = commands.in_process('analyze', str(path), '--out', str(tmp_path / 'b'), '--strict')
    assert proc.returncode == 1
    assert 'recording truncated (--strict)' in proc.stderr


def test_unreadable_recording(tmp_path):
    proc = commands.in_process('analyze', str(tmp_path / 'none.mcap'))
    assert proc.returncode == 1 and 'cannot read recording' in proc.stderr


def test_recording_round_trips_the_run(simulated):
    """Plumbing: the arrays of the run that simulate wrote come back bit for bit."""
    params = params_file.load_config(os.path.join(REPO, 'config', 'demo.yaml'))
    run = simulation.simulate(simulation.apply_overrides(params, mesh=100))
    back = recording.read_run(simulated / 'run.mcap')
    for name in ('r', 'u', 'y_model', 'y'):
        assert np.array_equal(getattr(back, name), getattr(run, name)), name
    assert np.allclose(back.t, run.t, atol=1e-9)


SERVICE_EVENT = '/compensator/reset/_service_event'


def copy_recording(source, dest, keep=lambda topic, index: True, extra=False, rename=None):
    """
    Copy an MCAP recording message by message with the mcap Writer; return its path.

    ``keep(topic, index)`` drops messages (``index`` counts per topic); ``extra`` adds an
    unrelated ``/chatter`` topic and a service event topic whose schema (a ``.srv`` text,
    as rosbag2 records service events) the ros2msg decoder cannot parse; ``rename`` maps
    topics to new names.
    """
    with open(source, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
        messages = list(reader.iter_messages(log_time_order=True))
    writers = []
    for path in [dest]:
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
        for record in metadata:
            writer.add_metadata(record.name, record.metadata)
        writers.append((writer, ids))
    index = {}
    for msg_schema, channel, message in messages:
        k = index[channel.topic] = index.get(channel.topic, -1) + 1
        if not keep(channel.topic, k):
            continue
        writer, ids = writers[0]
        writer.add_message(ids[channel.id], message.log_time, message.data,
                           message.publish_time)
        if extra and k % 500 == 0 and channel.topic == '/reference':
            writer.add_message(ids['chatter'], message.log_time, b'\x00\x01\x00\x00\x01\x00'
                               b'\x00\x00\x00\x00', message.log_time)
            writer.add_message(ids['event'], message.log_time, b'\x00\x01\x00\x00\x01',
                               message.log_time)
    for writer, _ in writers:
        writer.finish()
    return dest


def _analyze(path, out):
    """Run ``preisach-ff analyze`` in this process; return its metrics.json."""
    assert ff_cli.main(['analyze', str(path), '--out', str(out), '--figures', 'none',
                        '--strict']) == 0
    return json.loads((out / 'metrics.json').read_text())


@pytest.fixture(scope='module')
def plain_metrics(simulated, tmp_path_factory):
    return _analyze(simulated / 'run.mcap', tmp_path_factory.mktemp('plain'))


@pytest.mark.parametrize('storage', bags.STORAGES)
@pytest.mark.parametrize('layout', bags.LAYOUTS)
def test_every_rosbag2_bag_analyzes_like_the_plain_recording(simulated, plain_metrics,
                                                             tmp_path, storage, layout):
    bag = bags.write_bag(tmp_path / 'bag', bags.messages_of(simulated / 'run.mcap'),
                         storage, layout)
    summary = recording.open_bag(bag)
    assert summary.storage == storage
    assert len(summary.files) == (2 if layout == 'split' else 1)
    assert summary.counts == {t.recorded: 3001 for t in TOPICS.values()}
    got = _analyze(bag, tmp_path / 'out')
    # the run's parameters file is a metadata record of the files simulate writes only
    unknown = {'recording', 'config', 'density', 'mode', 'method', 'gain', 'mesh', 'max_step'}
    assert {k: got[k] for k in set(got) - unknown} == \
        {k: plain_metrics[k] for k in set(plain_metrics) - unknown}
    assert got['samples'] == 3001 and got['missing_outputs'] == 0


@pytest.mark.parametrize('storage', bags.STORAGES)
@pytest.mark.parametrize('version', [4, 5, 6, 7, 8, 9])
def test_a_bag_of_every_metadata_version_analyzes_like_the_plain_recording(
        simulated, plain_metrics, tmp_path, storage, version):
    # the metadata.yaml of each rosbag2 release: its keys, and QoS text that is not the
    # files' (rmw enum numbers before version 9, '' in a rewritten one of version 9)
    bag = bags.as_release(bags.write_bag(tmp_path / 'bag', bags.messages_of(
        simulated / 'run.mcap'), storage, 'split'), version)
    summary = recording.open_bag(bag)
    assert (summary.version, summary.storage) == (version, storage)
    assert summary.counts == {t.recorded: 3001 for t in TOPICS.values()}
    got = _analyze(bag, tmp_path / 'out')
    unknown = {'recording', 'config', 'density', 'mode', 'method', 'gain', 'mesh', 'max_step'}
    assert {k: got[k] for k in set(got) - unknown} == \
        {k: plain_metrics[k] for k in set(plain_metrics) - unknown}
    assert got['references'] == 3001 and got['missing_outputs'] == 0


def test_a_short_read_names_both_counts_and_never_says_no_messages(simulated, tmp_path,
                                                                   capsys):
    bag = bags.write_bag(tmp_path / 'bag', bags.messages_of(simulated / 'run.mcap'))
    meta = tmp_path / 'bag' / 'metadata.yaml'
    doc = yaml.safe_load(meta.read_text())
    for topic in doc['rosbag2_bagfile_information']['topics_with_message_count']:
        if topic['topic_metadata']['name'] == '/output':
            topic['message_count'] = 3005
    meta.write_text(yaml.safe_dump(doc))
    assert ff_cli.main(['analyze', bag, '--out', str(tmp_path / 'out')]) == 1
    err = capsys.readouterr().err
    assert '/output (sensor_msgs/msg/JointState): the bag lists 3005 messages, 3001 were ' \
        'read' in err
    assert 'has no messages' not in err


def test_other_topics_are_skipped_and_listed(simulated, tmp_path):
    path = copy_recording(simulated / 'run.mcap', str(tmp_path / 'extra.mcap'), extra=True)
    # (the service event's schema, a .srv text, does not parse as ros2msg: the
    # reader must count that channel without decoding it)
    summary, messages = recording.read_messages(path, ['/reference'])
    assert len(messages['/reference']) == 3001
    assert summary.counts[SERVICE_EVENT] == summary.counts['/chatter'] == 7
    got = _analyze(path, tmp_path / 'out')
    assert got['skipped_topics'] == ['/chatter', '/commands', SERVICE_EVENT]


def test_topic_names_are_settable_and_a_missing_one_lists_the_topics(simulated, tmp_path):
    names = {'/reference': '/ref_in', '/compensator/state': '/comp', '/output': '/plant_y'}
    path = copy_recording(simulated / 'run.mcap', str(tmp_path / 'renamed.mcap'),
                          rename=names)
    # (the figures of these samples: test_analyze_reproduces_simulate_metrics)
    proc = commands.in_process('analyze', path, '--out', str(tmp_path / 'a'), '--reference',
                               'ref_in', '--state', '/comp', '--output', '/plant_y',
                               '--figures', 'none')
    assert proc.returncode == 0, proc.stderr
    got = json.loads((tmp_path / 'a' / 'metrics.json').read_text())
    assert got['topics'] == {'reference': '/ref_in', 'state': '/comp', 'output': '/plant_y'}
    want = json.loads((simulated / 'metrics.json').read_text())
    assert got['samples'] == 3001
    assert got['max_abs_error'] == pytest.approx(want['max_abs_error'], rel=1e-12)
    proc = commands.in_process('analyze', path, '--reference', 'ref_in', '--state', '/comp')
    assert proc.returncode == 1
    assert 'lacks /output: the run recorded no /output' in proc.stderr
    assert 'it has /commands (std_msgs/msg/Float64MultiArray): 3001, ' \
        '/comp (sensor_msgs/msg/JointState): 3001' in proc.stderr
    # a topic of the wrong layout is named, not a traceback
    proc = commands.in_process('analyze', path, '--reference', 'ref_in', '--state', '/comp',
                               '--output', '/comp')
    assert proc.returncode == 1 and "has no value 'actuator'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


# Dropped on purpose, by message index per topic (the run has 3001 samples).
DROPPED = {'/reference': {100, 101, 102, 2000},        # holes in the reference grid
           '/compensator/state': {200, 201},           # references without a command
           '/output': {300, 900, 901, 902, 903}}       # commands without an output


def test_dropped_samples_are_counted_exactly(simulated, tmp_path):
    path = copy_recording(simulated / 'run.mcap', str(tmp_path / 'lossy.mcap'),
                          keep=lambda topic, k: k not in DROPPED.get(topic, ()))
    proc = commands.in_process('analyze', path, '--out', str(tmp_path / 'lossy'),
                               '--figures', 'none')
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
    strict = commands.in_process('analyze', path, '--out', str(tmp_path / 'strict'), '--strict')
    assert strict.returncode == 1
    assert '11 samples missing (--strict)' in strict.stderr
    # the complete samples are exactly the original ones
    full = recording.read_run(simulated / 'run.mcap')
    lossy = recording.read_run(path)
    lost = {100, 101, 102, 2000, 200, 201, 300, 900, 901, 902, 903}
    keep = [k for k in range(3001) if k not in lost]
    assert np.array_equal(lossy.y, full.y[keep])
    assert np.array_equal(lossy.u, full.u[keep])


def test_bag_directory_errors(simulated, tmp_path):
    bag = tmp_path / 'bag'
    bag.mkdir()
    with pytest.raises(recording.RecordingError, match='no metadata.yaml and no .mcap'):
        recording.open_bag(bag)
    bags.write_bag(tmp_path / 'good', bags.messages_of(simulated / 'run.mcap'), 'sqlite3')
    meta = yaml.safe_load((tmp_path / 'good' / 'metadata.yaml').read_text())
    meta['rosbag2_bagfile_information']['relative_file_paths'].append('good_1.db3')
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    with pytest.raises(recording.RecordingError, match=r"lists missing files \[.*good_1.db3'\]"):
        recording.open_bag(bag)
    (tmp_path / 'broken.db3').write_text('not a database')
    proc = commands.in_process('analyze', str(tmp_path / 'broken.db3'))
    assert proc.returncode == 1 and 'broken.db3: recording is corrupt' in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    (tmp_path / 'notes.txt').write_text('no recording')
    with pytest.raises(recording.RecordingError, match='not a recording'):
        recording.open_bag(tmp_path / 'notes.txt')


def test_the_per_model_table_and_the_summary_leave_out_the_same_transient(tmp_path, capsys):
    """One rule: the run's first 10 ms (metrics.SETTLE_S) count in neither."""
    from preisach_ff.experiment import contract
    from preisach_ff.experiment.run import Run
    t = np.arange(1000) * 1e-3
    r = 0.3 * np.sin(2 * np.pi * t)
    e = np.where(t < 0.5, 0.01, 0.004)
    e[:5] = 0.31                          # the loop's start-up transient
    y = r - e
    since = int(round(0.4995 * 1e9))      # model 1 answers the samples after t = 0.4995 s
    models = [contract.model_event(0, None, {'a': {'digest': 'd0'}}),
              contract.model_event(1, since, {'a': {'digest': 'd1'}})]
    run = Run(['a'], t, r[:, None], r[:, None], y[:, None], y[:, None], models=models)
    spans = run.per_model()
    assert [(s['first'], s['end'], s['samples'], s['scored']) for s in spans] == \
        [(0, 500, 500, 490), (500, 1000, 500, 500)]
    # the oracle: the errors computed here with the 10 ms rule
    assert spans[0]['channels']['a']['max_abs_error'] == pytest.approx(0.01, abs=1e-15)
    assert spans[1]['channels']['a']['max_abs_error'] == pytest.approx(0.004, abs=1e-15)
    summary = run.metrics('a')
    assert summary['max_abs_error'] == max(s['channels']['a']['max_abs_error'] for s in spans)
    # the command prints the table of the same numbers, saying which samples each answered
    path = recording.write_run(tmp_path / 'swapped.mcap', run)
    assert ff_cli.main(['analyze', str(path), '--out', str(tmp_path / 'a'),
                        '--figures', 'none']) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.split()[:1] in (['0'], ['1'])]
    assert [row[1] for row in rows] == ['0-499', '500-999']
    assert [row[4] for row in rows] == ['490', '500']
    assert [float(row[6]) for row in rows] == pytest.approx([0.01, 0.004], rel=1e-3)
    assert 'errors after the first 10 ms of the run, as in the summary' in out
