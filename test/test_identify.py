"""Tests of the identification: the fit, the input forms, the CLI, the identification run."""

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
import time

from helpers import bags
import numpy as np
from preisach_ff.app import cli, identify, launch_support
from preisach_ff.app.launch_support import LaunchError
from preisach_ff.core import density, identification, signals
from preisach_ff.core.preisach import PreisachModel
from preisach_ff.experiment import build, params_file, schema, synthetic
from preisach_ff.io import cdr
from preisach_ff.io.recording import McapWriter
import pytest
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'identify_forc.yaml')


def _forc_data(n, mode, rng, u_range=(-2.0, 3.0), y_range=(0.5, 4.0)):
    """Return ``(weights, u, y)`` of a FORC whose reversal corners lie on the mesh-n grid."""
    w = density.validate(rng.random((n, n)) + 0.2)
    half = 0.5 * (u_range[1] - u_range[0])
    dt, per_cell = 1e-3, 12
    forc = signals.Forc(levels=n, amplitude=half, offset=u_range[0] + half,
                        ramp_rate=2 * half / (n * per_cell * dt))
    u = forc(np.arange(int(round(forc.duration / dt)) + 1) * dt)
    y = PreisachModel(w, mode=mode, u_range=u_range, y_range=y_range).run(u)
    return w, u, y


@pytest.mark.parametrize('mode', ['continuous', 'discrete'])
def test_design_rows_reproduce_the_model_output(mode):
    # The memory walk and the Everett terms are written twice (identification.design,
    # vectorized rows of the unknown table; core.kernels, the compiled operator): the rows
    # times the weights are the kernels' output on random paths, with relay ties and with
    # deeply nested reversals (decaying random extrema, below the continuous stack cap).
    rng = np.random.default_rng(5)
    for n in (1, 3, 9, 20):
        w = density.validate(rng.random((n, n)))
        x = np.clip(np.cumsum(rng.normal(0.0, 0.2, 1500)), -1.2, 1.2)
        x[::23] = density.centers(n)[rng.integers(0, n, len(x[::23]))]   # relay ties
        nested = signals.Excitation(extrema=40, amplitude=1.0, seed=n, duration=2.0)(
            np.arange(2001) * 1e-3)
        x = np.r_[x, nested]
        d = identification.design(x, n, mode)
        y = -1.0 + 2.0 * d.predict(identification.cumulate(w[np.tril_indices(n)], n),
                                   0, len(x))
        assert np.max(np.abs(y - PreisachModel(w, mode=mode).run(x))) < 1e-12


@pytest.mark.parametrize('mode', ['continuous', 'discrete'])
def test_noise_free_forc_recovers_the_density(mode):
    w, u, y = _forc_data(8, mode, np.random.default_rng(1))
    # Without a holdout the penalty is chosen on 5 folds of interleaved blocks.
    fit = identification.identify(u, y, mesh=8, mode=mode, holdout=0.0)
    assert fit.metrics['unexcited_fraction'] == 0.0
    assert fit.metrics['selection'].startswith('5-fold')
    # discrete: the last block alone toggles one cell's relay, so its fold (fitted to
    # the other blocks only) scores every small penalty alike (5e-3) and the search
    # stops at 1e-4, 1e-4 off; continuous: no penalty, exact
    tol = 1e-5 if mode == 'continuous' else 5e-4
    assert np.max(np.abs(fit.weights - w)) < tol
    assert fit.metrics['reversible_share'] < tol       # the truth has none
    assert fit.input_range == (-2.0, 3.0)
    assert np.allclose(fit.output_range, (0.5, 4.0), atol=tol)
    assert fit.metrics['fit_max_abs'] < 2 * tol
    assert any('left out the first' in note for note in fit.notes)
    fixed = identification.identify(u, y, mesh=8, mode=mode, holdout=0.0,
                                    output_range=(0.5, 4.0))
    assert fixed.output_range == (0.5, 4.0) and np.max(np.abs(fixed.weights - w)) < 1e-5


def test_noisy_prediction_error_is_the_noise_level():
    # Validation rms^2 ~ sigma^2 (1 + p / n_fit) for an unbiased fit of p weights
    # (+ offset), within the sampling spread of an rms over n_val samples.
    rng = np.random.default_rng(2)
    n, sigma = 8, 1e-3
    w = density.validate(rng.random((n, n)) + 0.2)
    exc = signals.Excitation(extrema=150, seed=4, duration=15.0)
    u = exc(np.arange(15001) * 1e-3)
    y = PreisachModel(w, mode='continuous').run(u) + rng.normal(0.0, sigma, len(u))
    fit = identification.identify(u, y, mesh=n)
    m = fit.metrics
    p = n * (n + 1) // 2 + 1
    spread = 4.0 / np.sqrt(2.0 * m['samples_validation'])
    assert m['validation_rms'] <= sigma * np.sqrt(1 + p / m['samples_fit']) * (1 + spread)
    assert m['validation_rms'] >= sigma * (1 - spread)     # the noise is not predicted


def test_resampled_density_keeps_each_region_weight():
    rng = np.random.default_rng(3)
    w = density.validate(rng.random((6, 6)))
    x = np.clip(np.cumsum(rng.normal(0.0, 0.2, 1000)), -1.0, 1.0)
    for n in (12, 18):    # multiples: the same continuous model
        r = density.resample(w, n)
        assert r.shape == (n, n) and np.allclose(np.triu(r, 1), 0.0)
        a = PreisachModel(w, mode='continuous').run(x)
        assert np.max(np.abs(PreisachModel(r, mode='continuous').run(x) - a)) < 1e-12
    coarse = density.resample(w, 4)
    assert coarse.sum() == pytest.approx(1.0)
    # the region alpha >= 1/3 (the top 2 of 6 rows = a third of 4 cells...) keeps its weight
    assert density.resample(w, 3)[2].sum() == pytest.approx(w[4:].sum())


def test_factor_without_some_variables_is_the_factor_of_the_rest():
    from scipy import linalg
    rng = np.random.default_rng(9)
    X = rng.normal(size=(40, 30))
    A = X.T @ X
    L = linalg.cholesky(A, lower=True)
    for gone in ([0], [29], [7], [3, 4, 5], [0, 11, 12, 20, 29], list(range(1, 30, 2))):
        keep = np.setdiff1d(np.arange(30), gone)
        expected = linalg.cholesky(A[np.ix_(keep, keep)], lower=True)
        got = identification.nnls._factor_delete(L, np.array(gone))
        assert np.max(np.abs(got - expected)) < 1e-12 * np.abs(expected).max()


def test_nnls_on_the_gram_matrix_equals_scipy_nnls():
    from scipy import optimize
    rng = np.random.default_rng(8)
    # Random designs; then correlated ones of low rank (cumulative columns, fewer rows
    # than unknowns), where exchanging every infeasible variable at once can cycle.
    cases = [(rng.normal(size=(rows, size)), rng) for size, rows in
             ((5, 9), (60, 100), (150, 120))]
    cases += [(np.cumsum(r.normal(size=(rows, size)), axis=1), r) for r, size, rows in
              ((np.random.default_rng(17), 15, 12), (np.random.default_rng(19), 8, 6))]
    for X, rng in cases:
        rows, size = X.shape
        y = X @ np.maximum(rng.normal(size=size), 0.0) + rng.normal(size=rows)
        A, b = X.T @ X + 1e-6 * np.eye(size), X.T @ y
        ref, _ = optimize.nnls(np.vstack([X, 1e-3 * np.eye(size)]), np.r_[y, np.zeros(size)],
                               maxiter=50 * size)
        cold, free = identification.nnls_gram(A, b)
        warm, _ = identification.nnls_gram(A, b, rng.random(size) < 0.5)   # a wrong start
        for x in (cold, warm):
            assert np.max(np.abs(x - ref)) < 1e-8 * (1 + np.abs(ref).max())
        assert np.array_equal(free, cold > 0.0)


def test_a_large_mesh_walks_from_the_penalties_of_half_the_mesh():
    rng = np.random.default_rng(10)
    w = density.validate(rng.random((6, 6)) + 0.2)
    u = signals.Excitation(extrema=60, amplitude=1.0, seed=5, duration=6.0)(
        np.arange(6001) * 1e-3)
    truth = PreisachModel(w, mode='continuous', reversible=[0.1, 0.2])
    y = truth.run(u) + rng.normal(0.0, 1e-3, len(u))
    mesh = identification.LARGE_MESH + 2
    fit = identification.identify(u, y, mesh=mesh)
    m = fit.metrics
    # the oracle, the true plant: on a fresh excitation the fit is within the noise std of
    # its noise-free output (a uniform density: 2.5e-2), its density on the truth's mesh
    # within 0.1 of the truth's (sum of abs differences; uniform 0.35), R's share 0.3
    fresh = signals.Excitation(extrema=60, amplitude=1.0, seed=6, duration=6.0)(
        np.arange(6001) * 1e-3)
    truth.reset()
    e = fit.preisach_model().run(fresh) - truth.run(fresh)
    assert float(np.sqrt(np.mean(e * e))) < 1.5e-3
    assert float(np.abs(density.resample(fit.weights, 6) - w).sum()) < 0.1
    assert abs(m['reversible_share'] - 0.3) < 0.02
    assert m['selection'] == 'holdout' and fit.mesh == mesh
    half = [c for c in m['search'] if c['mesh'] == mesh // 2]
    own = [c for c in m['search'] if c['mesh'] == mesh]
    assert len(half) >= 5 and len(half) + len(own) == len(m['search'])
    assert any(f'searched on mesh {mesh // 2}' in note for note in fit.notes)
    # the walk starts at the best pair of half the mesh
    start = min(half, key=lambda c: c['validation_rms'])
    assert (own[0]['regularization_relative'], own[0]['reversible']) == pytest.approx(
        (start['regularization_relative'], start['reversible']))
    # and ends at the best of its own mesh, what the fit reports, with its neighbours on
    # the penalty grid and the other reversible variants tried and no better
    chosen = min(own, key=lambda c: c['validation_rms'])
    assert m['validation_rms'] == pytest.approx(chosen['validation_rms'], rel=1e-9)
    rel, rev = chosen['regularization_relative'], chosen['reversible']
    assert m['regularization_relative'] == rel
    assert m['reversible'] == ('linear' if rev == 'linear' else 'piecewise')
    grid = sorted(identification.LAMBDA_GRID, reverse=True)
    k = grid.index(rel)
    neighbours = [(grid[j], rev) for j in (k - 1, k + 1) if 0 <= j < len(grid)]
    variants = [(rel, 'linear' if v is None else v) for v in identification.REVERSIBLE_GRID]
    scores = {(c['regularization_relative'], c['reversible']): c['validation_rms'] for c in own}
    for pair in neighbours + variants:
        assert scores[pair] >= chosen['validation_rms']


def test_nearly_linear_magnet_is_a_line_plus_a_thin_plane():
    truth, u, y = synthetic.magnet(seed=4)
    fit = identification.identify(u, y, holdout=0.107)
    m = fit.metrics
    noise = synthetic.MAGNET_NOISE
    assert m['selection'] == 'leave one of 5 cycles out' and m['samples_fit'] < 2000
    assert m['validation_rms'] <= 2.0 * noise           # the mark
    assert m['validation_max_abs'] <= 2.5e-3
    assert m['baseline_rms'] >= 5.0 * m['validation_rms']
    assert abs(m['reversible_share'] - truth.reversible_share) < 0.05
    assert len(m['search']) > 5 and m['folds']['rule'] == identification.selection.RULE
    assert any(c['mesh'] == fit.mesh and c['regularization_relative'] ==
               m['regularization_relative'] for c in m['search'])
    # the identified model, built as the nodes build it, predicts what the fit reported
    model = fit.preisach_model()
    start = fit.start
    model.run(u[:start])
    assert np.max(np.abs(model.run(u[start:]) - fit.prediction)) < 1e-9
    assert not any('straight line' in note for note in fit.notes)


def test_a_model_that_does_not_beat_the_line_says_so():
    # A falling line plus a loop: the weights are >= 0, so the line wins.
    u = signals.Excitation(extrema=30, amplitude=1.0, seed=2, duration=3.0)(
        np.arange(3001) * 1e-3)
    y = -u + 0.3 * PreisachModel(density.uniform(10), mode='continuous').run(u)
    fit = identification.identify(u, y, mesh=10)
    assert fit.metrics['validation_rms'] > fit.metrics['baseline_rms']
    assert any(note.startswith('warning: the model does not beat a straight line')
               for note in fit.notes)


def test_identified_file_carries_the_reversible_part(tmp_path):
    _, u, y = synthetic.magnet(seed=1)
    csv = tmp_path / 'magnet.csv'
    np.savetxt(csv, np.column_stack([u, y]), delimiter=',', header='u,y', comments='')
    out = tmp_path / 'id'
    assert cli.main(['identify', str(csv), '--out', str(out), '--holdout', '0.107']) == 0
    m = json.load(open(out / 'metrics.json'))
    for key in ('baseline_rms', 'reversible_share', 'search', 'selection'):
        assert key in m, key
    assert (out / 'density.png').is_file()
    params = params_file.load_config(out / 'identified.yaml')
    pieces = params['compensator']['reversible']
    assert len(pieces) == m['mesh'] and sum(pieces) == pytest.approx(m['reversible_share'])
    plant = build.build_plants(params['plant_simulator'])['actuator']
    assert plant.model.reversible_share == pytest.approx(m['reversible_share'])
    assert build.build_bank(params['compensator']).channels['actuator'].model.max_slope() \
        == pytest.approx(plant.model.max_slope())


# ---------------------------------------------------------------------------- input forms
def _args(**kw):
    parser = cli.build_parser()
    argv = ['identify', kw.pop('recording'), '--out', kw.pop('out'), '--no-figures']
    for key, value in kw.items():
        argv += [f'--{key.replace("_", "-")}'] + ([] if value is True else [str(value)])
    return parser.parse_args(argv)


def _write_mcap(path, u, y, names=('actuator',), stamps=None, metadata=None,
                chunk_size=1024 * 1024):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    stamps = np.arange(len(u)) * 1_000_000 if stamps is None else stamps
    with McapWriter(path, chunk_size=chunk_size) as rec:
        rec.add_channel('/commands', 'std_msgs/msg/Float64MultiArray')
        rec.add_channel('/output', 'sensor_msgs/msg/JointState')
        if metadata:
            rec.add_metadata('preisach_ff', metadata)
        for s, uk, yk in zip(stamps.tolist(), u.tolist(), y.tolist()):
            rec.write('/commands', serialize_message(
                Float64MultiArray(data=[uk] * len(names))), s)
            rec.write('/output', serialize_message(
                JointState(name=list(names), position=[yk] * len(names))), s)
    return path


def _exc_data(seed=0):
    rng = np.random.default_rng(seed)
    w = density.gaussian(24, (0.2, -0.3), ((0.08, 0.02), (0.02, 0.08)))
    u = signals.Excitation(extrema=40, amplitude=1.5, seed=seed, duration=4.0)(
        np.arange(4001) * 1e-3)
    y = PreisachModel(w, mode='continuous', u_range=(-1.5, 1.5), y_range=(-1.0, 2.0)).run(u)
    return u, y + rng.normal(0.0, 1e-3, len(y))


def test_every_input_form_gives_the_same_fit(tmp_path):
    u, y = _exc_data()
    t = np.arange(len(u)) * 1e-3
    mcap = _write_mcap(str(tmp_path / 'run.mcap'), u, y)
    bag = bags.write_bag(tmp_path / 'bag', bags.messages_of(mcap), 'sqlite3', 'split')
    with_t, without_t = tmp_path / 'tuy.csv', tmp_path / 'uy.csv'
    np.savetxt(with_t, np.c_[t, u, y], delimiter=',', header='t,u,y', comments='')
    np.savetxt(without_t, np.c_[y, u], delimiter=',', header='y,u', comments='')
    fits = []
    for k, rec in enumerate((mcap, bag, str(with_t), str(without_t))):
        out = str(tmp_path / f'out{k}')
        assert identify.run(_args(recording=rec, out=out, mesh=12)) == 0
        fits.append(np.load(os.path.join(out, 'density.npy')))
        m = json.load(open(os.path.join(out, 'metrics.json')))
        assert m['samples_fit'] + m['samples_validation'] + m['samples_left_out'] == len(u)
    for other in fits[1:]:
        assert np.max(np.abs(other - fits[0])) < 1e-12


@pytest.mark.parametrize('storage', bags.STORAGES)
@pytest.mark.parametrize('layout', bags.LAYOUTS)
def test_every_rosbag2_bag_gives_the_pairs_of_the_plain_recording(tmp_path, storage, layout):
    u, y = _exc_data(2)
    mcap = _write_mcap(str(tmp_path / 'run.mcap'), u, y)
    bag = bags.write_bag(tmp_path / 'bag', bags.messages_of(mcap), storage, layout)
    args = _args(recording=bag, out='.')
    (pairs,) = identify.read_pairs(bag, args).values()
    t, uu, yy = pairs.t, pairs.u, pairs.y
    assert np.array_equal(uu, u) and np.array_equal(yy, y)
    assert np.allclose(t, np.arange(len(u)) * 1e-3, atol=1e-12, rtol=0)


def test_channel_selection_and_delay(tmp_path):
    u, y = _exc_data(1)
    lag = 5
    yy = np.r_[np.full(lag, y[0]), y[:-lag]]       # the sensor answers 5 ms late
    config = yaml.safe_dump({'reference_generator': {'ros__parameters': {
        'channels': ['x', 'z']}}})
    path = _write_mcap(str(tmp_path / 'two.mcap'), u, yy, names=('x', 'z'),
                       metadata={'config_yaml': config})
    pairs = identify.read_pairs(path, _args(recording=path, out='.', channel='z'))
    assert list(pairs) == ['z'] and np.array_equal(pairs['z'].y, yy)
    delayed = identify.read_pairs(path, _args(recording=path, out='.', channel=1,
                                              delay=0.005))['z']
    uu, yd = delayed.u, delayed.y
    assert len(yd) == len(u) - lag
    assert np.array_equal(uu, u[:-lag]) and np.max(np.abs(yd - y[:-lag])) < 1e-9
    out = str(tmp_path / 'both')
    assert identify.run(_args(recording=path, out=out, mesh=8)) == 0
    doc = yaml.safe_load(open(os.path.join(out, 'identified.yaml')))
    comp = doc['compensator']['ros__parameters']
    assert comp['channels'] == ['x', 'z'] and comp['z']['mesh'] == 8
    params = params_file.load_config(os.path.join(out, 'identified.yaml'))
    assert schema.channel_values(params['compensator'], 'z')['density'] == \
        os.path.join(out, 'z', 'density.npy')


# ---------------------------------------------------------------------------- bad input
def _csv(path, rows, header='t,u,y'):
    np.savetxt(path, rows, delimiter=',', header=header, comments='')
    return str(path)


def _fails(capsys, argv, *words):
    assert cli.main(['identify'] + argv + ['--no-figures']) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for word in words:
        assert word in err, err
    return err


def test_bad_inputs_get_one_line_and_status_2(tmp_path, capsys):
    u, y = _exc_data(2)
    t = np.arange(len(u)) * 1e-3
    out = ['--out', str(tmp_path / 'o')]
    _fails(capsys, [_csv(tmp_path / 'few.csv', np.c_[t, u, y][:10])] + out, 'too few samples')
    _fails(capsys, [_csv(tmp_path / 'cols.csv', np.c_[t, u], 't,u')] + out, 'u,y or t,u,y')
    _fails(capsys, [_csv(tmp_path / 'nodelay.csv', np.c_[u, y], 'u,y'), '--delay', '0.01']
           + out, 'needs a time column')
    bad = np.c_[t, u, y]
    bad[::50, 2] = np.nan
    _fails(capsys, [_csv(tmp_path / 'nan.csv', bad)] + out, '81 of 4001 rows', 'NaN/Inf')
    _fails(capsys, [_csv(tmp_path / 'mono.csv', np.c_[t, t, t])] + out, 'never reverses')
    _fails(capsys, [_csv(tmp_path / 'ok.csv', np.c_[t, u, y]), '--input-range', '-10', '10']
           + out, 'unexcited_fraction')
    _fails(capsys, [_csv(tmp_path / 'neg.csv', np.c_[t, u, -y])] + out, 'singular fit')
    mcap = _write_mcap(str(tmp_path / 'r.mcap'), u, y)
    _fails(capsys, [mcap, '--output-topic', '/y'] + out, 'lacks /y', '/commands', '/output')
    _fails(capsys, [mcap, '--channel', 'nope'] + out, "no channel 'nope'", 'actuator')
    _fails(capsys, [str(tmp_path / 'absent.mcap')] + out, 'no such file')
    few = bad.copy()
    few[::1000, 1] = np.inf            # 5 of 4001: dropped, counted
    assert cli.main(['identify', _csv(tmp_path / 'some.csv', few), '--out',
                     str(tmp_path / 'some'), '--no-figures', '--mesh', '8']) == 2
    capsys.readouterr()
    few[::50, 2] = y[::50]
    assert cli.main(['identify', _csv(tmp_path / 'some.csv', few), '--out',
                     str(tmp_path / 'some'), '--no-figures', '--mesh', '8']) == 0
    assert 'dropped 5 of 4001 rows' in capsys.readouterr().out


# ---------------------------------------------------------------------------- the workflow
def _env():
    return dict(os.environ, PYTHONPATH=ROOT)


@pytest.mark.slow
def test_offline_identification_run_compensates_an_unknown_plant(tmp_path):
    """Simulate (publish_as: command), identify, compensate with identified.yaml elsewhere."""
    run = tmp_path / 'run'
    assert cli.main(['simulate', CONFIG, '--out', str(run), '--quiet']) == 0
    out = tmp_path / 'identified'
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert cli.main(['identify', str(run / 'run.mcap'), '--out', str(out)]) == 0
    # it says which file to hand where: live, the compensator's model by model:=
    assert 'ros2 launch preisach_ff closed_loop.launch.py model:=' \
        f'{out / "identified.yaml"} config:=' in printed.getvalue(), printed.getvalue()
    for name in ('density.npy', 'identified.yaml', 'metrics.json', 'density.png',
                 'validation.png', 'loops.png'):
        assert (out / name).is_file(), name
    m = json.load(open(out / 'metrics.json'))
    for key in ('samples_fit', 'samples_validation', 'mesh', 'mode', 'regularization',
                'fit_rms', 'fit_max_abs', 'validation_rms', 'validation_max_abs',
                'input_range', 'output_range', 'unexcited_fraction', 'wall_time_s'):
        assert key in m, key
    assert m['mesh'] in identification.MESHES and m['fit_rms'] < 1.5e-3   # noise 1e-3
    assert {c['mesh'] for c in m['search']} == set(identification.MESHES)
    assert m['validation_max_abs'] < 2e-2     # the top level of the FORCs is held out
    assert m['baseline_rms'] > 20 * m['validation_rms']
    # The identified model (plane and R, as the nodes build it) against the true plant
    # and the built-ins on an input of its own: the paper's chirp, open loop.
    params = params_file.load_config(out / 'identified.yaml')['plant_simulator']
    found = build.build_model(params, node='plant_simulator')
    u = signals.Chirp(offset=0.1)(np.arange(10001) * 1e-3)
    truth = PreisachModel(np.load(os.path.join(ROOT, 'config', 'identify_plant.npy')),
                          'continuous', y_range=(-0.8, 1.2))
    y_true = truth.run(u)
    error = np.max(np.abs(found.run(u) - y_true))
    assert error < 2e-2
    for other in (density.uniform(40), density.gaussian(40, (0.2, -0.2),
                                                        ((0.15, 0.05), (0.05, 0.15)))):
        model = PreisachModel(other, 'continuous', y_range=(-0.8, 1.2))
        assert np.max(np.abs(model.run(u) - y_true)) > 5 * error
    assert np.allclose(m['output_range'], (-0.8, 1.2), atol=2e-2)
    # Judged as the README says, from another working directory: identified.yaml, then
    # config/identify_check.yaml (the true actuator as the plant, the paper's chirp).
    elsewhere = tmp_path / 'elsewhere'
    elsewhere.mkdir()
    done = subprocess.run([sys.executable, '-m', 'preisach_ff.app.cli', 'simulate',
                           str(out / 'identified.yaml'),
                           os.path.join(ROOT, 'config', 'identify_check.yaml'),
                           '--out', str(tmp_path / 'loop'), '--quiet', '--figures', 'none'],
                          cwd=elsewhere, env=_env(), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    merged = params_file.load_config(tmp_path / 'loop' / 'parameters.yaml')
    assert merged['compensator']['density'] == str(out / 'density.npy')
    assert merged['compensator']['method'] == 'implicit'
    assert merged['plant_simulator']['density'] == os.path.join(ROOT, 'config',
                                                                'identify_plant.npy')
    result = json.load(open(tmp_path / 'loop' / 'metrics.json'))
    assert result['max_abs_error'] < 0.03      # a uniform model leaves about 0.4


def test_identification_launch_plan(tmp_path):
    scratch = launch_support.Scratch()
    plan = launch_support.identify_plan(CONFIG, 'true', str(tmp_path), scratch)
    assert [name for name, _ in plan] == ['plant_simulator', 'recorder', 'reference_generator']
    # the nodes take the file itself: they resolve its relative density path as simulate does
    assert plan[0][1] == [CONFIG] and plan[2][1][0] == CONFIG
    recorder, = plan[1][1]
    generator = plan[2][1][1]          # the generator's wait_for, no file path
    assert scratch.paths == [recorder, generator]
    assert yaml.safe_load(open(recorder))['recorder']['ros__parameters'] == {
        'output': str(tmp_path), 'experiment': CONFIG, 'topics': launch_support.IDENTIFY_TOPICS}
    assert list(yaml.safe_load(open(generator))['reference_generator']['ros__parameters']) \
        == ['wait_for']
    scratch.remove()          # what the launch file does on OnShutdown
    assert not any(os.path.exists(p) for p in (recorder, generator)) and scratch.paths == []
    assert [name for name, _ in launch_support.identify_plan(CONFIG, 'false', str(tmp_path))] == \
        ['recorder', 'reference_generator']
    closed = os.path.join(ROOT, 'config', 'demo.yaml')
    with pytest.raises(LaunchError, match='publish_as must be command'):
        launch_support.identify_plan(closed, 'true', str(tmp_path))
    with pytest.raises(LaunchError, match='plant'):
        launch_support.identify_plan(CONFIG, 'maybe', str(tmp_path))


def test_signal_too_long_for_duration_is_refused():
    values = schema.validate('reference_generator', {'signal': 'forc', 'ramp_rate': 1.0,
                                                     'duration': 1.0})
    with pytest.raises(schema.ConfigError, match='duration'):
        build.build_signal(values)


@pytest.mark.ros
def test_ros_identification_run_is_identified(ros_env, ros_process, tmp_path):
    """reference_generator publish_as:=command -> plant_simulator -> recorder -> identify."""
    config = tmp_path / 'id.yaml'
    doc = yaml.safe_load(open(CONFIG))      # density: identify_plant.npy, beside the file
    shutil.copy(os.path.join(ROOT, 'config', 'identify_plant.npy'), tmp_path)
    doc['reference_generator']['ros__parameters'].update(forc_levels=6, duration=3.0,
                                                         rate=500.0)
    assert doc['reference_generator']['ros__parameters']['min_subscribers'] == 2
    config.write_text(yaml.safe_dump(doc))
    plan = launch_support.identify_plan(str(config), 'true', str(tmp_path / 'run.mcap'))
    assert plan[0][1] == [str(config)]    # the nodes resolve the density beside the file
    from helpers.ros_harness import Harness
    samples = 1501                       # 3 s at 500 Hz

    def reached(d):
        return all(int(d.get(f'recorded./{t}', 0)) + int(d.get(f'lost./{t}', 0))
                   >= samples for t in ('commands', 'output'))
    harness = Harness(ros_env['ROS_DOMAIN_ID'])
    try:
        harness.watch_diagnostics()
        procs = {}
        for name, parameters in plan:
            argv = [sys.executable, '-m', f'preisach_ff.ros.{name}_node', '--ros-args']
            for p in parameters:
                if isinstance(p, dict):
                    for key, value in p.items():
                        value = '[' + ','.join(value) + ']' if isinstance(value, list) \
                            else value
                        argv += ['-p', f'{key}:={value}']
                else:
                    argv += ['--params-file', p]
            procs[name] = ros_process(argv, name=name)
        # The generator starts once plant and recorder are matched (min_subscribers: 2).
        # The recorder is stopped once its own report has every sample of both topics
        # recorded or counted lost (every queue holds 2 s of the run: a loss would take
        # a stall that long).
        assert harness.spin_until(lambda: procs['reference_generator'].poll() is not None,
                                  120) and procs['reference_generator'].returncode == 0
        report = harness.first_report('/recorder', reached, timeout=60)
    finally:
        harness.close()
    assert report is not None, (tmp_path / 'recorder.log').read_text()
    assert (report['recorded./commands'], report['recorded./output'],
            report['lost./commands'], report['lost./output']) == \
        (str(samples), str(samples), '0', '0'), report
    from preisach_ff.app import processes
    assert processes.stop(procs['recorder']) == 0
    # The same run offline: the plant answers the same commands in the same order.
    offline = tmp_path / 'offline'
    assert cli.main(['simulate', str(config), '--out', str(offline), '--quiet']) == 0
    fits = []
    for k, rec in enumerate((tmp_path / 'run.mcap', offline / 'run.mcap')):
        out = tmp_path / f'identified{k}'
        assert cli.main(['identify', str(rec), '--out', str(out), '--mesh', '12',
                         '--no-figures']) == 0
        m = json.load(open(out / 'metrics.json'))
        assert m['samples_fit'] + m['samples_validation'] + m['samples_left_out'] == samples
        fits.append(np.load(out / 'density.npy'))
    assert np.max(np.abs(fits[0] - fits[1])) < 1e-12


@pytest.mark.ros
def test_node_loads_identified_yaml_from_another_directory(ros_env, tmp_path):
    """``ros2 run ... --params-file identified.yaml`` works wherever the user stands."""
    u, y = _exc_data(3)
    csv = _csv(tmp_path / 'm.csv', np.c_[np.arange(len(u)) * 1e-3, u, y])
    out = tmp_path / 'identified'
    assert cli.main(['identify', csv, '--out', str(out), '--mesh', '10', '--no-figures']) == 0
    elsewhere = tmp_path / 'elsewhere'
    elsewhere.mkdir()
    log = tmp_path / 'compensator.log'
    from preisach_ff.app import processes
    with open(log, 'wb') as f:
        proc = subprocess.Popen([sys.executable, '-m', 'preisach_ff.ros.compensator_node',
                                 '--ros-args', '--params-file', str(out / 'identified.yaml')],
                                cwd=elsewhere, env=ros_env, stdout=f, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        for _ in range(600):
            text = log.read_text()
            if 'compensating' in text or proc.poll() is not None:
                break
            time.sleep(0.1)
        assert 'compensating' in text and 'mesh 10' in text, text
        assert str(out / 'density.npy') in text
    finally:
        processes.stop(proc)


def test_commands_pair_with_outputs_of_their_stamp_when_one_is_lost(tmp_path):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout
    u, y = _exc_data(4)
    path = str(tmp_path / 'lost.mcap')
    with McapWriter(path) as rec:
        rec.add_channel('/commands', 'std_msgs/msg/Float64MultiArray')
        rec.add_channel('/output', 'sensor_msgs/msg/JointState')
        for k, (uk, yk) in enumerate(zip(u.tolist(), y.tolist())):
            stamp = 5_000_000_000 + k * 1_000_000
            rec.write('/commands', serialize_message(Float64MultiArray(
                data=[uk], layout=MultiArrayLayout(dim=[MultiArrayDimension(
                    label=cdr.command_label(stamp), size=1, stride=1)]))), stamp)
            if k != 1234:            # this output never arrives
                out = JointState(name=['actuator'], position=[yk])
                cdr.set_stamp(out.header.stamp, stamp)
                rec.write('/output', serialize_message(out), stamp + 300_000)
    pairs = identify.read_pairs(path, _args(recording=path, out='.'))['actuator']
    uu, yy = pairs.u, pairs.y
    keep = np.arange(len(u)) != 1234
    assert np.array_equal(uu, u[keep]) and np.array_equal(yy, y[keep])


def test_a_truncated_recording_is_fitted_up_to_its_damage_and_said(tmp_path, capsys):
    u, y = _exc_data()
    path = tmp_path / 'run.mcap'
    _write_mcap(str(path), u, y, chunk_size=16384)
    cut = tmp_path / 'cut.mcap'
    data = path.read_bytes()
    cut.write_bytes(data[:len(data) * 2 // 3])      # the recorder stopped mid-run
    out = str(tmp_path / 'out')
    assert identify.run(_args(recording=str(cut), out=out, mesh=12)) == 0
    assert f'TRUNCATED recording {cut}' in capsys.readouterr().err
    m = json.load(open(os.path.join(out, 'metrics.json')))
    used = m['samples_fit'] + m['samples_validation'] + m['samples_left_out']
    assert len(u) // 2 < used < len(u)


def test_the_solves_run_on_one_blas_thread_in_a_fresh_process():
    """
    Every BLAS the solves use is limited to one thread, also one first loaded by the fit.

    In a fresh process (as ``preisach-ff identify`` is) scipy's LAPACK is not yet
    loaded when the fit starts; a limit set before it loaded would not hold for
    it, and its threads waiting for a shared core made each factorization 100
    times slower.  Read by ``threadpoolctl`` between the meshes of the search.
    """
    code = '''
import json, threadpoolctl, numpy as np
from preisach_ff.core import identification
seen = []
def progress(meshes, total):
    for m in meshes:
        seen.append([(i['filepath'], i['num_threads'])
                     for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas'])
        yield m
u = np.sin(np.linspace(0.0, 12.0 * np.pi, 240)) * np.linspace(1.0, 0.3, 240)
identification.identify(u, np.tanh(2.0 * u) + 0.01 * np.cos(7.0 * u), progress=progress)
print(json.dumps(seen))
'''
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          check=True)
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    libraries = {path for found in seen[1:] for path, _ in found}
    assert len(seen) == len(identification.MESHES) and libraries
    assert all(threads == 1 for found in seen[1:] for _, threads in found), seen
