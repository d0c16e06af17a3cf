"""End-to-end ``preisach-ff demo``: processes, metrics.json, message counts."""

import json
import os
import subprocess
import sys

from helpers.ros_harness import REPO_ROOT
import pytest

KEYS = ('config', 'density', 'mode', 'method', 'gain', 'mesh', 'max_step',
        'reference_rate_hz', 'wall_time_s', 'reference_messages', 'command_messages',
        'output_messages', 'samples', 'max_abs_error', 'rms_error', 'model_max_abs_error',
        'model_rms_error', 'band_edges_hz', 'band_max_abs_error')
CLI = os.path.join(os.path.dirname(sys.executable), 'preisach-ff')
RUN_DEMO = ('import sys, argparse; from preisach_ff import demo; '
            'sys.exit(demo.run(argparse.Namespace(config=None, out=sys.argv[1])))')


@pytest.mark.ros
def test_demo_writes_metrics(ros_env, tmp_path):
    out = tmp_path / 'demo'
    if os.path.exists(CLI) and os.path.exists(os.path.join(REPO_ROOT, 'preisach_ff', 'cli.py')):
        argv = [CLI, 'demo', '--out', str(out)]
    else:  # the CLI is not there yet
        argv = [sys.executable, '-c', RUN_DEMO, str(out)]
    proc = subprocess.run(argv, env=ros_env, cwd=tmp_path, capture_output=True, text=True,
                          timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with open(out / 'metrics.json') as f:
        metrics = json.load(f)
    missing = [k for k in KEYS if k not in metrics]
    assert not missing, metrics
    samples = round(3.0 * 1000.0) + 1     # config/demo.yaml: 3 s at 1 kHz
    assert metrics['reference_messages'] == metrics['command_messages'] == \
        metrics['output_messages'] == metrics['samples'] == samples
    assert metrics['problems'] == []
    assert metrics['config'].endswith(os.path.join('config', 'demo.yaml'))
    assert metrics['method'] == 'implicit' and metrics['mesh'] == 400
    assert metrics['model_max_abs_error'] < 0.02
    assert os.path.isdir(out / 'logs')
    assert any(name.endswith('.png') for name in os.listdir(out))
    if 'recording ' in proc.stdout:
        path = proc.stdout.split('recording ', 1)[1].split()[0]
        assert path.endswith('.mcap') and os.path.isfile(path), proc.stdout
