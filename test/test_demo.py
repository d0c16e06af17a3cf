"""End-to-end ``preisach-ff demo``: processes, metrics.json, counts, its MCAP recording."""

import json
import os
import re
import subprocess
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest

KEYS = ('config', 'density', 'mode', 'method', 'gain', 'mesh', 'max_step',
        'reference_rate_hz', 'wall_time_s', 'reference_messages', 'command_messages',
        'output_messages', 'samples', 'max_abs_error', 'rms_error', 'model_max_abs_error',
        'model_rms_error', 'band_edges_hz', 'band_max_abs_error')


def cli(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, '-m', 'preisach_ff.app.cli', *args], env=env,
                          cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.mark.ros
def test_demo_metrics_recording_and_analysis_agree(ros_env, tmp_path):
    out = tmp_path / 'demo'
    proc = cli('demo', '--out', str(out), env=ros_env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    missing = [k for k in KEYS if k not in metrics]
    assert not missing, metrics
    samples = round(3.0 * 1000.0) + 1     # config/demo.yaml: 3 s at 1 kHz
    assert metrics['reference_messages'] == metrics['command_messages'] == \
        metrics['output_messages'] == metrics['samples'] == samples
    assert metrics['problems'] == []
    assert metrics['config'].endswith(os.path.join('config', 'demo.yaml'))
    assert metrics['method'] == 'implicit' and metrics['mesh'] == 400
    assert metrics['model_max_abs_error'] < 0.02
    assert any(name.endswith('.png') for name in os.listdir(out))

    # the run was recorded, one .mcap in --out, and the demo says where
    match = re.search(r'recording (\S+\.mcap)', proc.stdout)
    assert match, proc.stdout
    path = match.group(1)
    assert os.path.dirname(path) == str(out)
    assert [n for n in os.listdir(out) if n.endswith('.mcap')] == [os.path.basename(path)]
    with open(path, 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        counts = reader.get_summary().statistics.channel_message_counts
        topics = {c.id: c.topic for c in reader.get_summary().channels.values()}
        by_topic = {topics[k]: v for k, v in counts.items()}
        assert by_topic['/reference'] == by_topic['/commands'] == samples
        assert by_topic['/output'] == by_topic['/compensator/state'] == samples
        assert by_topic.get('/diagnostics', 0) >= 1
        decoded = {}
        for item in reader.iter_decoded_messages():
            decoded.setdefault(item.channel.topic, []).append(item.decoded_message)
    # field by field, the recording holds what the demo's monitor received on the wire
    wire = np.load(out / 'samples.npz')
    stamp = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in decoded['/reference']]
    assert np.array_equal(stamp, wire['stamp_ns'])
    assert all(list(m.name) == ['actuator'] for m in decoded['/reference'])
    assert np.array_equal([list(m.position) for m in decoded['/reference']], wire['r'])
    assert np.array_equal([list(m.data) for m in decoded['/commands']], wire['u'])
    assert np.array_equal([[m.position[1]] for m in decoded['/compensator/state']],
                          wire['y_model'])
    assert np.array_equal([list(m.position) for m in decoded['/output']], wire['y'])
    state_stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                    for m in decoded['/compensator/state']]
    assert state_stamps == stamp

    # analyze on the live recording gives the live demo's metrics
    analyzed = tmp_path / 'analysis'
    proc = cli('analyze', path, '--out', str(analyzed))
    assert proc.returncode == 0, proc.stderr
    again = json.loads((analyzed / 'metrics.json').read_text())
    for key in ('density', 'mode', 'method', 'gain', 'mesh', 'samples', 'band_edges_hz'):
        assert again[key] == metrics[key], key
    for key in ('max_abs_error', 'rms_error', 'model_max_abs_error', 'model_rms_error'):
        assert again[key] == pytest.approx(metrics[key], rel=1e-9), key
    for got, want in zip(again['band_max_abs_error'], metrics['band_max_abs_error']):
        assert (got is None and want is None) or got == pytest.approx(want, rel=1e-9)
