"""End-to-end tests of ``preisach-ff simulate`` and ``preisach-ff figures`` (real files)."""

import json
import os
import subprocess
import sys

from helpers import commands, independent
import numpy as np
from preisach_ff.core.density import uniform
import pytest
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
METRIC_KEYS = {'config', 'density', 'mode', 'method', 'gain', 'mesh', 'max_step',
               'reference_rate_hz', 'band_edges_hz', 'band_max_abs_error', 'max_abs_error',
               'rms_error', 'model_band_max_abs_error', 'model_max_abs_error', 'samples',
               'wall_time_s'}


def cli(*args, cwd=None):
    """Run ``preisach-ff`` in a child process: its real exit status and output."""
    return subprocess.run([sys.executable, '-m', 'preisach_ff.app.cli', *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def short_config(tmp_path, **changes):
    """Write a 2 s, n = 80 variant of the paper's uniform chirp; return its path."""
    with open(os.path.join(REPO, 'config', 'paper_uniform_chirp.yaml')) as f:
        doc = yaml.safe_load(f)
    doc['/**']['ros__parameters']['mesh'] = 80
    doc['reference_generator']['ros__parameters'].update(duration=2.0, f1=2.0)
    for section, values in changes.items():
        doc[section]['ros__parameters'].update(values)
    path = tmp_path / 'short.yaml'
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.fixture
def drawn(monkeypatch):
    """Return ``{file name: matplotlib Figure}`` of every figure the package saves (as PNG)."""
    from preisach_ff.app import plots
    figures, save = {}, plots.save

    def keep(fig, path):
        figures[os.path.basename(path)] = fig
        return save(fig, path)
    monkeypatch.setattr(plots, 'save', keep)
    return figures


def assert_png(path, figure):
    """Assert that the file decodes as an image with drawn (not blank) content."""
    from matplotlib.image import imread
    pixels = imread(path)
    assert pixels.ndim == 3 and pixels.shape[0] > 200 and pixels.shape[1] > 300, path
    # the distinct colours: a PNG's 8-bit channels packed into one integer per pixel
    # (np.unique(axis=0) over the rows of channels sorted them as records: 1-2 s a figure)
    channels = np.round(pixels * 255).astype(np.uint32)
    packed = sum(channels[..., k] << (8 * k) for k in range(pixels.shape[2]))
    assert len(np.unique(packed)) > 20, path
    assert figure.axes, path


def test_simulate_writes_metrics_and_figures(tmp_path, drawn):
    from preisach_ff.app import cli as ff_cli
    out = tmp_path / 'out'
    # plant noise: the plant's output y differs from the model's y*
    config = short_config(tmp_path, plant_simulator={'noise_std': 1e-4})
    assert ff_cli.main(['simulate', str(config), '--out', str(out), '--quiet',
                        '--mode', 'continuous', '--method', 'implicit']) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert METRIC_KEYS <= set(metrics)
    assert metrics['mode'] == 'continuous' and metrics['method'] == 'implicit'
    assert metrics['mesh'] == 80 and metrics['samples'] == 2001
    assert metrics['band_edges_hz'] == [0.1, 0.2, 0.5, 1, 2, 5, 10]
    # a 2 s chirp to 2 Hz: the 5-10 Hz band is empty
    assert metrics['band_max_abs_error'][5] is None
    assert all(v > 0 for v in metrics['band_max_abs_error'][:5])
    assert 0 < metrics['max_abs_error'] < 0.05
    assert sorted(drawn) == ['error_vs_frequency.png', 'loops.png', 'time_series.png']
    for name, figure in drawn.items():
        assert_png(out / name, figure)
    # the figures draw the recorded run (decoded here), and section IV's bound
    run = independent.decode_run(out / 'run.mcap')
    stamps = sorted(run['/reference'])
    r = np.array([run['/reference'][s] for s in stamps])
    u = np.array([run['/compensator/state'][s][0] for s in stamps])
    y = np.array([run['/output'][s] for s in stamps])
    (ru,), (ry, _) = (ax.lines for ax in drawn['loops.png'].axes)
    assert np.array_equal(ru.get_xdata(), r) and np.array_equal(ru.get_ydata(), u)
    assert np.array_equal(ry.get_xdata(), r) and np.array_equal(ry.get_ydata(), y)
    assert not np.array_equal(y, [run['/compensator/state'][s][1] for s in stamps])
    errors = drawn['time_series.png'].axes[2].lines[0]
    assert np.allclose(errors.get_ydata(), r - y, rtol=0, atol=1e-15)
    ax = drawn['error_vs_frequency.png'].axes[0]
    bound = next(line for line in ax.lines if line.get_label().startswith('bound'))
    nu = np.asarray(bound.get_xdata())
    w = 2 * np.pi * nu
    assert np.allclose(bound.get_ydata(), 0.9 * w / np.hypot(w, metrics['gain']), rtol=1e-12)
    assert (ax.get_xscale(), ax.get_yscale()) == ('log', 'log')


def test_simulate_metrics_are_those_of_its_recording(tmp_path):
    """
    metrics.json against values computed here from the decoded run.mcap.

    The plant (an identical discrete model, lag and noise 0) is checked against the
    brute-force relays of eq. (3) driven by the recorded commands; the errors are
    recomputed from the recorded samples (helpers/independent.py).
    """
    path = short_config(tmp_path)
    out = tmp_path / 'out'
    # (this file's figures: test_simulate_writes_metrics_and_figures checks them)
    assert commands.in_process('simulate', path, '--out', out, '--quiet',
                               '--figures', 'none').returncode == 0
    got = json.loads((out / 'metrics.json').read_text())
    run = independent.decode_run(out / 'run.mcap')
    stamps = sorted(run['/reference'])
    assert len(stamps) == got['samples'] == 2001
    u = np.array([run['/compensator/state'][s][0] for s in stamps])
    y = np.array([run['/output'][s] for s in stamps])
    assert np.max(np.abs(y - independent.brute_force(uniform(80), u))) <= 1e-12
    want = independent.run_metrics(out / 'run.mcap', chirp=(0.1, 2.0, 2.0))
    for key in ('max_abs_error', 'rms_error', 'model_max_abs_error'):
        assert got[key] == pytest.approx(want[key], rel=1e-12, abs=0), key
    assert got['band_max_abs_error'][5] is want['band_max_abs_error'][5] is None
    assert got['band_max_abs_error'][:5] == pytest.approx(
        want['band_max_abs_error'][:5], rel=1e-12, abs=0)


def test_zigzag_has_no_band_entries(tmp_path):
    path = short_config(tmp_path, reference_generator={'signal': 'zigzag'})
    out = tmp_path / 'out'
    assert commands.in_process('simulate', path, '--out', out, '--quiet').returncode == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert 'band_max_abs_error' not in metrics
    assert not (out / 'error_vs_frequency.png').exists()


@pytest.mark.parametrize('section, values, key', [
    ('compensator', {'gain': -5.0}, 'compensator.gain'),
    ('compensator', {'gain': 6000}, 'compensator.gain'),
    ('compensator', {'method': 'rk4'}, 'compensator.method'),
    ('compensator', {'max_step': 0.01}, 'compensator.max_step'),
    ('compensator', {'command_limits': [1.0, -1.0]}, 'compensator.command_limits'),
    ('compensator', {'bogus': 1.0}, 'compensator.bogus'),
    ('plant_simulator', {'density': 'missing.npy'}, 'plant_simulator.density'),
    ('plant_simulator', {'density': 'gaussian', 'density_cov': [1.0, 2.0, 2.0, 1.0]},
     'plant_simulator.density_cov'),
    ('reference_generator', {'signal': 'square'}, 'reference_generator.signal'),
])
def test_bad_config_gives_one_clear_line_and_status_2(tmp_path, section, values, key):
    # in this process (test_unstable_explicit_names_the_largest_stable_step: a real one)
    proc = commands.in_process('simulate', short_config(tmp_path, **{section: values}),
                               '--out', tmp_path / 'out', '--quiet')
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0], proc.stderr
    assert not (tmp_path / 'out').exists()


def test_unstable_explicit_names_the_largest_stable_step(tmp_path):
    proc = cli('simulate', str(short_config(tmp_path)), '--max-step', '0.001', '--quiet')
    assert proc.returncode == 2
    assert 'unstable' in proc.stderr and 'largest stable step' in proc.stderr


@pytest.mark.slow
def test_figures_quick(tmp_path, drawn):
    from preisach_ff.app import figures
    paths = figures.generate(str(tmp_path), quick=True)
    names = sorted(os.listdir(tmp_path))
    assert names == sorted(os.path.basename(p) for p in paths) == sorted(drawn) == sorted([
        'fig2_hysteresis_examples.png', 'fig4_error_linear.png', 'fig5_error_hysteresis.png',
        'fig6_densities.png', 'fig7_zigzag.png', 'fig8_chirp.png',
        'beyond_discrete_vs_continuous.png', 'beyond_error_vs_gain.png'])
    for name, figure in drawn.items():
        assert_png(tmp_path / name, figure)
        assert any(ax.lines or ax.images or ax.collections for ax in figure.axes), name
    # Fig. 4: |E_l(j w)| of eq. (8), K = 1000, A = 0.1, 1, 10, computed here
    lines = drawn['fig4_error_linear.png'].axes[0].lines
    assert len(lines) == 3
    for line, slope in zip(lines, (0.1, 1.0, 10.0)):
        w = np.asarray(line.get_xdata())
        want = 20 * np.log10(w / np.hypot(w, 1000.0 * slope))
        assert np.allclose(line.get_ydata(), want, rtol=0, atol=1e-9)
    # Fig. 5: |E_h| = |j w / (j w + K A F)| with the lag F of eq. (9), delta = 2.5
    top, bottom = drawn['fig5_error_hysteresis.png'].axes
    magnitudes = [line for line in top.lines if len(line.get_xdata()) > 2]
    assert len(magnitudes) == len(bottom.lines) == 3
    for line, phase, w0 in zip(magnitudes, bottom.lines, (0.1, 1.0, 10.0)):
        w = np.asarray(line.get_xdata())
        lag = (1j * w / (2.5 * w0) + 1) / (1j * w * 2.5 / w0 + 1)
        want = 20 * np.log10(np.abs(1j * w / (1j * w + 1000.0 * lag)))
        assert np.allclose(line.get_ydata(), want, rtol=0, atol=1e-9)
        assert np.allclose(phase.get_ydata(), np.degrees(np.angle(lag)), rtol=0, atol=1e-9)
    # Fig. 6: the two densities, weights summing to one on alpha >= beta, none above
    images = [ax.images[0].get_array() for ax in drawn['fig6_densities.png'].axes
              if ax.images]
    assert len(images) == 2
    for image in images:
        values = np.ma.filled(np.ma.masked_invalid(image), np.nan)
        upper, lower = np.triu_indices(len(values), 1), np.tril_indices(len(values))
        assert np.all(np.isnan(values[upper])) and np.all(values[lower] >= 0)
        assert np.sum(values[lower]) == pytest.approx(1.0, abs=1e-9)
