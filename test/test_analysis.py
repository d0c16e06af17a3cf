"""Tests of ``preisach-ff analyze`` on real MCAP files written by ``simulate``."""

import json
import os
import subprocess
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
from preisach_ff.core import metrics
from preisach_ff.experiment import build, schema, simulation
from preisach_ff.experiment.contract import TOPICS
from preisach_ff.io import run_reader
from preisach_ff.io.mcap_writer import McapRecorder
import pytest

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
    for key in ('max_abs_error', 'rms_error', 'model_max_abs_error'):
        assert got[key] == pytest.approx(want[key], rel=1e-12)
    for key in ('band_max_abs_error', 'model_band_max_abs_error'):
        assert np.allclose([v or 0 for v in got[key]], [v or 0 for v in want[key]],
                           rtol=1e-9)
    assert got['config'].endswith('demo.yaml')
    for name in ('loops.png', 'time_series.png', 'error_vs_frequency.png'):
        assert (tmp_path / name).exists()


def test_chirp_frequency_is_recovered_from_the_reference():
    t = np.arange(0, 10001) / 1000.0
    chirp = build.build_signal(schema.validate('reference_generator', {}))
    freq = metrics.chirp_frequency(t, chirp(t))
    assert np.max(np.abs(freq - chirp.frequency(t))) < 1e-3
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


def test_truncated_recording_is_reported(tmp_path, simulated):
    data = (simulated / 'run.mcap').read_bytes()
    path = tmp_path / 'cut.mcap'
    path.write_bytes(data[:len(data) // 2])
    proc = cli('analyze', str(path))
    assert proc.returncode == 1
    line = proc.stderr.strip()
    assert 'truncated' in line and len(line.splitlines()) == 1


def test_unreadable_recording(tmp_path):
    proc = cli('analyze', str(tmp_path / 'none.mcap'))
    assert proc.returncode == 1 and 'cannot read recording' in proc.stderr


def test_recording_round_trips_the_run(simulated):
    params = schema.load_file(os.path.join(REPO, 'config', 'demo.yaml'))
    run = simulation.simulate(simulation.apply_overrides(params, mesh=100))
    back = run_reader.load(simulated / 'run.mcap')
    for name in ('r', 'u', 'y_model', 'y'):
        assert np.array_equal(getattr(back, name), getattr(run, name)), name
    assert np.allclose(back.t, run.t, atol=1e-9)
