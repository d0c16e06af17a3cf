"""End-to-end ``preisach-ff demo``: processes, strict accounting, its MCAP recording."""

import json
import os
import subprocess
import sys
import types

from mcap.reader import make_reader
from preisach_ff.app import demo
from preisach_ff.experiment import build, params_file
from preisach_ff.io import recording
from preisach_ff.io.recording import McapWriter
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
KEYS = ('config', 'density', 'mode', 'method', 'gain', 'mesh', 'max_step',
        'reference_rate_hz', 'wall_time_s', 'reference_messages', 'commands_messages',
        'state_messages', 'output_messages', 'samples', 'references',
        'missing_references', 'missing_commands', 'missing_outputs', 'longest_miss_run',
        'max_abs_error', 'rms_error', 'model_max_abs_error', 'model_rms_error',
        'band_edges_hz', 'band_max_abs_error')


def cli(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, '-m', 'preisach_ff.app.cli', *args], env=env,
                          cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.mark.ros
def test_demo_counts_every_sample_and_analyze_agrees(demo_run, tmp_path):
    """
    The demo loses no sample (README: "0 lost") and accounts for every one.

    Every sample of the 3 s at 1 kHz is paired (exit status 0, 0 missing): a loss
    fails this test (its message and exit status 1 are held by
    ``test_missing_samples_fail_the_demo_with_the_counts``); on a machine loaded beyond its
    cores that may be the load, not the loop (re-run it quiet, and say so).
    """
    out, proc = demo_run.out, demo_run.proc        # conftest: the run test_layouts reads
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert not [k for k in KEYS if k not in metrics], metrics
    expected = round(3.0 * 1000.0) + 1     # config/demo.yaml: 3 s at 1 kHz
    assert metrics['reference_samples'] == expected
    assert metrics['references'] == metrics['reference_messages'] == expected
    assert (metrics['missing_references'], metrics['missing_commands'],
            metrics['missing_outputs'], metrics['longest_miss_run']) == (0, 0, 0, 0), metrics
    assert metrics['samples'] == expected
    assert metrics['state_messages'] == metrics['output_messages'] == expected
    assert 'missing: 0 references, 0 commands, 0 outputs' in proc.stdout
    assert metrics['exit_codes'] == {name: 0 for name in demo.STOP_ORDER}
    # the bench started once the whole loop was matched at both ends (issue 26)
    assert 'loop connected: /reference, /commands, /compensator/state, /output (/output ' \
        'inside this process)' in (out / 'logs' / 'test_bench.log').read_text()
    assert metrics['config'] == os.path.join(REPO, 'config', 'demo.yaml')
    assert metrics['method'] == 'implicit' and metrics['mesh'] == 400
    assert metrics['model_max_abs_error'] < 0.02
    assert any(name.endswith('.png') for name in os.listdir(out))

    # the run was recorded where the demo said, one finalized .mcap in --out
    path = str(out / 'demo.mcap')
    assert f'recording {path}' in proc.stdout
    assert [n for n in os.listdir(out) if n.endswith('.mcap')] == ['demo.mcap']
    with open(path, 'rb') as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    counts = {summary.channels[k].topic: v
              for k, v in summary.statistics.channel_message_counts.items()}
    assert counts['/diagnostics'] >= 1
    assert counts['/reference'] == metrics['reference_messages']

    # the recording ends with reports that count the whole run: the compensator's last
    # one (another process) came in after the last output (test_bench.REPORT_WAIT_S)
    last = recording.last_diagnostics(path)
    comp, plant = ({k: int(float(last[node][k])) for k in ('handled', 'rejected', 'lost')}
                   for node in ('/compensator', '/plant_simulator'))
    assert comp['rejected'] == plant['rejected'] == 0, (comp, plant)
    # what the graph cannot show, /diagnostics says: the bench's recorder takes the run's
    # topics in the process (no subscription of it on the graph), and the plant says so
    assert last['/recorder']['recorded_in_process'] == '/reference, /commands, /output', last
    assert (last['/plant_simulator']['subscribers./output'],
            last['/plant_simulator']['subscribers_in_process./output']) == ('0', '1'), last
    # published == recorded: nothing was missing
    assert comp['handled'] == plant['handled'] == expected, (comp, plant)
    assert metrics['commands_messages'] == metrics['output_messages'] == expected, metrics
    assert comp['lost'] == plant['lost'] == 0, (comp, plant)

    # analyze on the live recording gives the live demo's metrics (--strict: no loss)
    proc = cli('analyze', path, '--out', str(tmp_path / 'analysis'), '--strict')
    assert proc.returncode == 0, proc.stderr
    again = json.loads((tmp_path / 'analysis' / 'metrics.json').read_text())
    for key in KEYS:
        if key in again and key not in ('config', 'wall_time_s'):
            assert again[key] == metrics[key], key


@pytest.mark.slow
def test_missing_samples_fail_the_demo_with_the_counts(tmp_path, capsys):
    params = params_file.load_config(os.path.join(REPO, 'config', 'demo.yaml'))
    proc = cli('simulate', os.path.join(REPO, 'config', 'demo.yaml'), '--out',
               str(tmp_path / 'sim'), '--quiet', '--mesh', '50', '--figures', 'none')
    assert proc.returncode == 0, proc.stderr
    drop = {'/reference': {3000}, '/compensator/state': {10, 11}, '/output': {20}}
    lossy = tmp_path / 'lossy.mcap'
    with open(tmp_path / 'sim' / 'run.mcap', 'rb') as f, McapWriter(lossy) as rec:
        reader = make_reader(f)
        for record in reader.iter_metadata():
            rec.add_metadata(record.name, record.metadata)
        index = {}
        for msg_schema, channel, message in reader.iter_messages():
            k = index[channel.topic] = index.get(channel.topic, -1) + 1
            rec.add_channel(channel.topic, msg_schema.name)
            if k not in drop.get(channel.topic, ()):
                rec.write(channel.topic, message.data, message.log_time, message.publish_time)
    loop = types.SimpleNamespace(
        recording=str(lossy), out_dir=str(tmp_path / 'out'), wall_time_s=3.5,
        expected=build.sample_count(params['reference_generator']),
        domain=0, exit_codes={})
    assert demo.report(loop, 'demo.yaml') == 1
    err = capsys.readouterr().err
    # the last reference never arrived: no later stamp shows the hole, the count does
    assert ('4 of 3001 samples missing (references 1, commands 2, outputs 1; longest run '
            'of misses 2)') in err
    metrics = json.loads((tmp_path / 'out' / 'metrics.json').read_text())
    assert metrics['samples'] == 3001 - 4 and metrics['missing_commands'] == 2
