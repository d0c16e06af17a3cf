"""
A reference per channel: ``signal: csv`` with a header row naming the channels.

Oracle: the CSV file itself.  Its rows are at the generator's sample times
``k / rate``, so every channel's reference at sample ``k`` is the cell of its
column in row ``k`` exactly; offline the recording is read back by the
independent reader (``helpers.independent``, mcap_ros2), live the messages of a
generator process are received over DDS by the test's own node.
"""

from helpers import independent
from helpers.commands import in_process
from helpers.ros_harness import node_argv
import numpy as np
from preisach_ff.app import report  # noqa: F401  (print_summary's default stdout: pytest's)
from preisach_ff.core import signals
from preisach_ff.experiment import build, params_file
import pytest
import yaml

RATE, SAMPLES = 1000.0, 401
CHANNELS = ['left', 'right', 'tip']


def _columns():
    """Return the sample times and three references that differ (a ramp, a sine, a step)."""
    t = np.arange(SAMPLES) / RATE
    return t, {'left': 0.8 * t / t[-1] - 0.4,
               'right': 0.5 * np.sin(2 * np.pi * 5.0 * t),
               'tip': np.where(t < 0.2, -0.3, 0.6)}


def _write_csv(path, header, rows):
    with open(path, 'w') as f:
        f.write('# a reference per channel\n')
        if header is not None:
            f.write(','.join(header) + '\n')
        for row in rows:
            f.write(','.join(row if isinstance(row[0], str) else (repr(float(v)) for v in row))
                    + '\n')
    return str(path)


def _per_channel_csv(path, order=('tip', 'left', 'right')):
    """Write the three columns in ``order`` (not the channels'): the header maps them."""
    t, cols = _columns()
    return _write_csv(path, ['t', *order], np.column_stack([t] + [cols[c] for c in order]))


def _config(path, csv, channels=CHANNELS, publish_as='reference'):
    doc = {'/**': {'ros__parameters': {'channels': list(channels)}},
           'compensator': {'ros__parameters': {'mesh': 20, 'gain': 6000.0,
                                               'method': 'implicit'}},
           'plant_simulator': {'ros__parameters': {'mesh': 20}},
           'reference_generator': {'ros__parameters': {
               'signal': 'csv', 'csv_path': csv, 'rate': RATE,
               'duration': (SAMPLES - 1) / RATE, 'start_delay': 0.2,
               'publish_as': publish_as}}}
    with open(path, 'w') as f:
        yaml.safe_dump(doc, f)
    return str(path)


def test_header_maps_columns_to_channels_by_name(tmp_path):
    t, cols = _columns()
    play = signals.CsvPlayback(_per_channel_csv(tmp_path / 'r.csv'), CHANNELS)
    assert play.channels == CHANNELS
    r = build.reference(play, t, len(CHANNELS))
    assert r.shape == (SAMPLES, 3)
    for k, name in enumerate(CHANNELS):
        assert np.array_equal(r[:, k], cols[name])
    # between rows: linear; outside: held
    assert play(0.5e-3)[0] == pytest.approx(0.5 * (cols['left'][0] + cols['left'][1]))
    assert np.array_equal(play(10.0), [cols[c][-1] for c in CHANNELS])


@pytest.mark.parametrize('header', [None, ['t', 'r']])
def test_one_column_drives_every_channel(tmp_path, header):
    t, cols = _columns()
    path = _write_csv(tmp_path / 'one.csv', header, np.column_stack([t, cols['right']]))
    play = signals.CsvPlayback(path, CHANNELS)
    assert play.channels is None
    r = build.reference(play, t, len(CHANNELS))
    assert all(np.array_equal(r[:, k], cols['right']) for k in range(3))


def _bad(tmp_path, name, header, rows):
    return _write_csv(tmp_path / name, header, rows)


def test_bad_csv_files_are_refused_with_the_reason(tmp_path):
    t, cols = _columns()
    good = np.column_stack([t, cols['left'], cols['right'], cols['tip']])
    cases = {
        'unknown': (['t', 'left', 'right', 'nose'], good, 'names nose, not a channel'),
        'missing': (['t', 'left', 'right'], good[:, :3], 'has no column tip'),
        'no header': (None, good, '4 columns but no header row naming the channels'),
        'not t': (['time', 'left', 'right', 'tip'], good, 'a header row is t,<channel>'),
        'twice': (['t', 'left', 'left', 'tip'], good, 'distinct channel names'),
        'short row': (['t', *CHANNELS], [[repr(float(v)) for v in row] for row in good[:3]]
                      + [['0.004', '0.1', '0.2']], 'column'),
        'header width': (['t', *CHANNELS], good[:, :3], 'the header has 4 columns, the rows 3'),
        'text': (['t', *CHANNELS], [[repr(float(v)) for v in row] for row in good[:3]]
                 + [['0.004', '0.1', 'high', '0.2']], 'high'),
        'nan': (['t', *CHANNELS], np.where(np.arange(SAMPLES)[:, None] == 7,
                                           [[0.007, 0.0, np.nan, 0.0]], good),
                'data row 8, column right: nan (the values must be finite)'),
        'time': (['t', *CHANNELS], good[::-1], 'increasing t'),
    }
    for name, (header, rows, words) in cases.items():
        path = _bad(tmp_path, name.replace(' ', '_') + '.csv', header, rows)
        with pytest.raises(ValueError, match='reference CSV') as err:
            signals.CsvPlayback(path, CHANNELS)
        assert words in str(err.value), (name, str(err.value))


def test_simulate_refuses_a_bad_csv_before_it_starts(tmp_path):
    t, cols = _columns()
    csv = _write_csv(tmp_path / 'r.csv', ['t', 'left', 'right'],
                     np.column_stack([t, cols['left'], cols['right']]))
    out = tmp_path / 'out'
    done = in_process('simulate', _config(tmp_path / 'c.yaml', csv), '--out', out, '--quiet')
    assert done.returncode == 2, done
    err = done.stderr
    assert 'csv_path' in err and 'has no column tip' in err, err
    assert not out.exists()          # nothing written


@pytest.mark.parametrize('publish_as', ['reference', 'command'])
def test_offline_run_records_each_channel_its_column(tmp_path, publish_as):
    t, cols = _columns()
    csv = _per_channel_csv(tmp_path / 'r.csv')
    out = tmp_path / 'out'
    figures = ['--figures', 'none'] if publish_as == 'reference' else []
    done = in_process('simulate', _config(tmp_path / 'c.yaml', csv, publish_as=publish_as),
                      '--out', out, '--quiet', *figures)
    assert done.returncode == 0, done
    if publish_as == 'command':      # the commands are the columns
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
        with open(out / 'run.mcap', 'rb') as f:
            data = [list(m.data) for *_, m in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                    topics=['/commands'])]
        assert np.array_equal(np.array(data), np.column_stack([cols[c] for c in CHANNELS]))
        return
    for name in CHANNELS:
        refs = independent.decode_run(str(out / 'run.mcap'), name)['/reference']
        stamps = sorted(refs)
        assert len(stamps) == SAMPLES
        assert np.array_equal([refs[s] for s in stamps], cols[name]), name


@pytest.mark.ros
def test_live_generator_publishes_each_channel_its_column(harness, ros_process, tmp_path):
    from sensor_msgs.msg import JointState
    t, cols = _columns()
    params = _config(tmp_path / 'c.yaml', _per_channel_csv(tmp_path / 'r.csv'))
    assert params_file.load_config(params)['reference_generator']['signal'] == 'csv'
    refs = harness.collect(JointState, 'reference')
    gen = ros_process(node_argv('reference_generator_node', params), name='generator')
    harness.spin_until(lambda: gen.poll() is not None, 90)
    log = (tmp_path / 'generator.log').read_text()
    assert gen.returncode == 0, log
    assert f'reference complete: {SAMPLES} samples' in log, log
    harness.spin_until(lambda: len(refs) >= SAMPLES, 30)
    assert len(refs) == SAMPLES
    for msg in refs:
        assert list(msg.name) == CHANNELS
    got = np.array([list(msg.position) for msg in refs])
    assert np.array_equal(got, np.column_stack([cols[c] for c in CHANNELS]))


@pytest.mark.ros
def test_live_generator_refuses_a_bad_csv_and_publishes_nothing(harness, ros_process, tmp_path):
    from sensor_msgs.msg import JointState
    t, cols = _columns()
    csv = _write_csv(tmp_path / 'r.csv', ['t', 'left', 'right', 'nose'],
                     np.column_stack([t, cols['left'], cols['right'], cols['tip']]))
    params = _config(tmp_path / 'c.yaml', csv)
    refs = harness.collect(JointState, 'reference')
    gen = ros_process(node_argv('reference_generator_node', params), name='generator')
    harness.spin_until(lambda: gen.poll() is not None, 60)
    log = (tmp_path / 'generator.log').read_text()
    assert gen.returncode == 2, log
    assert 'names nose, not a channel' in log, log
    harness.spin_for(0.5)
    assert refs == []
