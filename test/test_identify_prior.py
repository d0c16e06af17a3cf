"""
Identification from an ordinary compensated run, with a prior model (``identify --prior``).

Each run is a real closed loop (``preisach-ff simulate``: the compensator with the
prior's model, a plant of another density, a 10 s chirp), recorded as MCAP and read
back for the oracle by ``mcap_ros2`` (``helpers/independent.py``), not by
``preisach_ff.io``.  The identified and the prior models are judged by running them
as the nodes build them (``experiment.build``, the compiled kernels) on the recorded
commands, against the recorded outputs.
"""

import json
import os

import numpy as np
from preisach_ff.app import cli
from preisach_ff.core import density, identification
from preisach_ff.core.identification import IdentificationError, Prior
from preisach_ff.core.preisach import PreisachModel
from preisach_ff.experiment import build, params_file
import pytest

from helpers.independent import decode_run

MESH = 20
#: The plant (truth) and a prior of another density, both continuous on [-1, 1] -> [-1, 1].
TRUTH = density.gaussian(80, (0.35, -0.05), ((0.04, 0.01), (0.01, 0.04)))
OTHER = density.gaussian(MESH, (0.2, -0.2), ((0.15, 0.05), (0.05, 0.15)))

MODEL = """    mesh: {mesh}
    mode: continuous
    density: {density}
    reversible: {reversible}
    input_range: [-1.0, 1.0]
    output_range: [-1.0, 1.0]
"""


def _prior_file(where, weights, reversible='[0.0]'):
    """Write an ``identified.yaml`` like identify's, its density path relative."""
    os.makedirs(where, exist_ok=True)
    np.save(os.path.join(where, 'density.npy'), weights)
    path = os.path.join(where, 'identified.yaml')
    with open(path, 'w') as f:
        f.write('compensator:\n  ros__parameters:\n    channels: [actuator]\n'
                + MODEL.format(mesh=len(weights), density='density.npy',
                               reversible=reversible))
    return path


def _closed_loop(tmp, prior_weights, plant_weights, amplitude, reversible='[0.0]'):
    """
    Run the compensated chirp offline; return ``(run.mcap, prior identified.yaml)``.

    The compensator has the prior's model, the plant ``plant_weights``; both the
    reversible part ``reversible``.
    """
    prior = _prior_file(os.path.join(tmp, 'prior'), prior_weights, reversible)
    np.save(os.path.join(tmp, 'plant.npy'), plant_weights)
    config = os.path.join(tmp, 'run.yaml')
    with open(config, 'w') as f:
        f.write('/**:\n  ros__parameters:\n    channels: [actuator]\n'
                'compensator:\n  ros__parameters:\n'
                + MODEL.format(mesh=len(prior_weights), density='prior/density.npy',
                               reversible=reversible)
                + '    gain: 6000.0\n    method: implicit\n'
                'plant_simulator:\n  ros__parameters:\n'
                + MODEL.format(mesh=len(plant_weights), density='plant.npy',
                               reversible=reversible)
                + '    noise_std: 0.001\n'
                'reference_generator:\n  ros__parameters:\n    signal: chirp\n'
                f'    amplitude: {amplitude}\n    duration: 10.0\n    rate: 1000.0\n')
    assert cli.main(['simulate', config, '--out', os.path.join(tmp, 'sim'), '--quiet',
                     '--figures', 'none']) == 0
    return os.path.join(tmp, 'sim', 'run.mcap'), prior


def _recorded(path):
    """Return the recorded ``(u, y)``, commands and outputs paired by stamp."""
    run = decode_run(path)
    stamps = sorted(set(run['/compensator/state']) & set(run['/output']))
    return (np.array([run['/compensator/state'][s][0] for s in stamps]),
            np.array([run['/output'][s] for s in stamps]))


def _identify(recording, prior, out, *extra):
    assert cli.main(['identify', recording, '--prior', prior, '--out', out,
                     '--no-figures', *extra]) == 0
    return json.load(open(os.path.join(out, 'metrics.json')))


def _held_out_rms(yaml_path, u, y, count):
    """Return the RMS of a parameters file's compensator model on the last ``count`` samples."""
    model = build.build_model(params_file.load_config(yaml_path)['compensator'])
    e = (y - model.run(u))[len(u) - count:]
    return float(np.sqrt(np.mean(e * e)))


def _cell_weights(yaml_path):
    """Return a file's cell weights in output units (``weights * (1 - rho) * span``)."""
    values = params_file.load_config(yaml_path)['compensator']
    rho = float(np.sum(values['reversible']))
    span = values['output_range'][1] - values['output_range'][0]
    return build.build_weights(values) * (1.0 - rho) * span


#: One xdist worker takes the whole module (make test: --dist loadgroup): the prior run,
#: module-scoped, is made once.
pytestmark = pytest.mark.xdist_group('identify_prior')


@pytest.fixture(scope='module')
def other_prior_run(tmp_path_factory):
    """Return the compensated chirp (amplitude 0.9) with a prior of another density."""
    tmp = str(tmp_path_factory.mktemp('other'))
    return (tmp,) + _closed_loop(tmp, OTHER, TRUTH, 0.9)


def test_a_compensated_chirp_corrects_a_prior_of_another_density(other_prior_run, tmp_path,
                                                                 monkeypatch, capsys):
    tmp, recording, prior = other_prior_run
    elsewhere = tmp_path / 'elsewhere'     # the prior's density path is relative to its file
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    m = _identify(recording, prior, str(tmp_path / 'out'))
    out = capsys.readouterr().out
    assert 'fitted toward the prior' in out and 'informed share' in out
    assert m['prior'] and not m['kept_prior'] and m['mesh'] == MESH
    assert m['prior_file'] == os.path.abspath(prior)
    u, y = _recorded(recording)
    assert m['samples_left_out'] + m['samples_fit'] + m['samples_validation'] == len(u)
    count = m['samples_validation']
    found = _held_out_rms(str(tmp_path / 'out' / 'identified.yaml'), u, y, count)
    before = _held_out_rms(prior, u, y, count)
    assert found < 0.05 * before                  # the prior's error is the tracking error
    assert found == pytest.approx(m['validation_rms'], rel=1e-6)
    assert before == pytest.approx(m['prior_validation_rms'], rel=1e-6)
    assert found < 3e-3                           # the noise std is 1e-3


def test_with_the_true_model_as_prior_no_worse_than_the_prior(tmp_path):
    # The target: a compensated 10 s chirp, the true model as prior.
    truth = density.resample(TRUTH, MESH)
    recording, prior = _closed_loop(str(tmp_path), truth, truth, 0.9)
    m = _identify(recording, prior, str(tmp_path / 'out'))
    u, y = _recorded(recording)
    count = m['samples_validation']
    found = _held_out_rms(str(tmp_path / 'out' / 'identified.yaml'), u, y, count)
    before = _held_out_rms(prior, u, y, count)
    assert found <= before * (1 + 1e-9)
    assert before < 1.2e-3                        # the prior is the truth: noise only


def test_a_run_over_part_of_the_plane_keeps_the_rest_at_the_prior(tmp_path):
    recording, prior = _closed_loop(str(tmp_path), OTHER, TRUTH, 0.4)
    u, y = _recorded(recording)
    with pytest.raises(IdentificationError, match='unexcited_fraction'):
        identification.identify(u, y, mesh=MESH, input_range=(-1.0, 1.0))   # no prior: refused
    m = _identify(recording, prior, str(tmp_path / 'out'))
    assert m['informed_share'] < 0.5 and not m['kept_prior']
    # Cells wholly above the run's largest input or below its smallest keep the prior's
    # weight exactly; the truth differs there, so keeping it is the prior's doing.
    start = m['samples_left_out']
    lo, hi = u[start:].min(), u[start:].max()
    i, j = np.tril_indices(MESH)
    e = density.edges(MESH)
    outside = (e[i] > hi) | (e[j + 1] < lo)
    assert outside.sum() > MESH * (MESH + 1) // 4
    found = _cell_weights(str(tmp_path / 'out' / 'identified.yaml'))[i, j]
    kept = _cell_weights(prior)[i, j]
    truth = 2.0 * density.resample(TRUTH, MESH)[i, j]
    scale = kept.max()
    assert np.max(np.abs(found - kept)[outside]) < 1e-6 * scale
    assert np.max(np.abs(truth - kept)[outside]) > 0.1 * scale
    # and the held-out part is predicted better than by the prior
    count = m['samples_validation']
    assert _held_out_rms(str(tmp_path / 'out' / 'identified.yaml'), u, y, count) < \
        0.2 * _held_out_rms(prior, u, y, count)
    # informed_share is the geometry: the triangle beta >= min u, alpha <= max u of the
    # plane alpha >= beta on [-1, 1] (side 2), within a cell of the mesh
    geometric = (hi - lo) ** 2 / 4.0
    assert m['informed_share'] == pytest.approx(geometric, abs=(hi - lo) * 2.0 / MESH)


def test_a_far_prior_is_corrected_where_the_run_informs(tmp_path):
    recording, prior = _closed_loop(str(tmp_path), density.uniform(MESH), TRUTH, 0.9)
    m = _identify(recording, prior, str(tmp_path / 'out'))
    u, y = _recorded(recording)
    start = m['samples_left_out']
    lo, hi = u[start:].min(), u[start:].max()
    # What a chirp of constant amplitude determines is its loop between its extremes
    # (the Everett function of its branches, eq. (5), and R beside it), not each cell:
    # compare the models, as the nodes build them, on that loop traced slowly.
    loop = np.interp(np.linspace(0.0, 4.0, 4001), [0, 1, 2, 3, 4], [0.0, hi, lo, hi, lo])

    def trace(path):
        return build.build_model(params_file.load_config(path)['compensator']).run(loop)
    truth = trace(_prior_file(str(tmp_path / 'truth'), TRUTH))
    found = trace(str(tmp_path / 'out' / 'identified.yaml'))
    far = trace(prior)
    assert np.max(np.abs(found - truth)) < 0.02 * np.max(np.abs(far - truth))


def test_a_fit_worse_than_the_prior_is_refused_and_the_prior_kept(tmp_path, capsys):
    truth = density.resample(TRUTH, MESH)
    recording, prior = _closed_loop(str(tmp_path), truth, truth, 0.9, reversible='[0.1]')
    u, y = _recorded(recording)
    # The fitted part's outputs carry a bias the held-out part has not (a sensor that
    # drifted back): the free offset learns it, the prior (the truth) does not.
    y = y.copy()
    y[:int(0.8 * len(y))] += 0.05
    csv = tmp_path / 'rec.csv'
    np.savetxt(csv, np.column_stack([u, y]), delimiter=',', header='u,y', comments='')
    m = _identify(str(csv), prior, str(tmp_path / 'out'))
    out = capsys.readouterr().out
    assert m['kept_prior'] and 'kept the prior: the fit predicts' in out
    assert m['candidate_validation_rms'] > m['prior_validation_rms']
    written = params_file.load_config(tmp_path / 'out' / 'identified.yaml')['compensator']
    assert np.allclose(np.load(written['density']), truth, atol=1e-15)
    assert written['output_range'] == [-1.0, 1.0] and written['reversible'] == [0.1]
    count = m['samples_validation']
    assert _held_out_rms(str(tmp_path / 'out' / 'identified.yaml'), u, y, count) == \
        pytest.approx(m['prior_validation_rms'], rel=1e-6)


def test_a_warm_start_walks_from_the_previous_fit(other_prior_run):
    _, recording, prior_path = other_prior_run
    u, y = _recorded(recording)
    values = params_file.load_config(prior_path)['compensator']
    prior = Prior.from_model(dict(values, density=np.load(values['density'])))
    cold = identification.identify(u, y, prior=prior)
    warm = identification.identify(u, y, prior=prior, warm_start=cold)
    # the result is the next window's prior, as an online identifier would chain them
    assert np.array_equal(Prior.of(warm).weights, warm.weights)
    assert len(warm.metrics['search']) < len(cold.metrics['search'])
    assert warm.metrics['regularization_relative'] == cold.metrics['regularization_relative']
    assert np.max(np.abs(warm.weights - cold.weights)) < 1e-9
    assert warm.metrics['informed_share'] == cold.metrics['informed_share']


def test_a_prior_from_model_keys_is_resampled_and_checked():
    keys = {'density': density.uniform(10), 'mesh': 20, 'mode': 'continuous',
            'reversible': [0.1, 0.1], 'input_range': [-2.0, 2.0], 'output_range': [0.0, 5.0]}
    prior = Prior.from_model(keys)
    assert prior.weights.shape == (20, 20) and prior.weights.sum() == pytest.approx(1.0)
    v0, r0, y0 = prior.unknowns()
    # the prior's unknowns are its model: at positive saturation all of the output range
    assert v0.sum() + r0.sum() == pytest.approx(5.0) and y0 == 0.0
    assert r0.sum() == pytest.approx(0.2 * 5.0) and len(r0) == 20
    for bad, match in ((dict(keys, reversible=[-0.1]), 'decreases'),
                       (dict(keys, mode='linear'), 'mode'),
                       (dict(keys, output_range=[1.0, 1.0]), 'output_range'),
                       ({k: v for k, v in keys.items() if k != 'mesh'}, 'lacks mesh')):
        with pytest.raises(IdentificationError, match=match):
            Prior.from_model(bad)
    u = np.sin(np.linspace(0, 20, 2000))
    with pytest.raises(IdentificationError, match="not the prior's mesh"):
        identification.identify(u, u, mesh=10, prior=prior)


def test_a_window_of_a_running_loop_takes_the_memory_it_continues():
    # A history that leaves relays outside the window up (beta < 0.2, alpha in (0.5,
    # 0.95], a fifth of the weight), then a window of small loops in [0.2, 0.5]: those
    # relays are constant in the window, one unknown with the offset unless the memory
    # says they are up.
    truth = density.resample(TRUTH, MESH)
    plant = PreisachModel(truth, 'continuous')
    history = np.interp(np.linspace(0, 2, 2001), [0, 1, 2], [-1.0, 0.95, 0.2])
    plant.run(history)
    memory = [u for u, _ in plant.reversals] + [plant.input]
    t = np.arange(12000) * 1e-3
    u = 0.35 + 0.15 * np.cos(2 * np.pi * (0.5 + 0.2 * t) * t)
    rng = np.random.default_rng(3)
    y = plant.run(u) + rng.normal(0.0, 1e-3, len(u))
    prior = Prior(truth, None, MESH, 'continuous', (-1.0, 1.0), (-1.0, 1.0))
    errors = {}
    for label, given in (('memory', memory), ('none', None)):
        fit = identification.identify(u, y, prior=prior, memory=given)
        # the model as the compensator runs it: the same history, then the window
        model = fit.preisach_model()
        model.run(history)
        e = model.run(u) - y
        errors[label] = float(np.sqrt(np.mean(e[fit.start:] ** 2)))
        if given is not None:
            assert fit.start == 0 and fit.metrics['samples_left_out'] == 0
            assert np.allclose(fit.output_range, (-1.0, 1.0), atol=2e-3)
    assert errors['memory'] < 2e-3                 # the noise std is 1e-3
    assert errors['none'] > 10 * errors['memory']  # the far relays counted twice


def test_a_bad_prior_gets_one_line_and_status_2(other_prior_run, tmp_path, capsys):
    _, recording, prior = other_prior_run
    for extra, message in ((['--prior', str(tmp_path / 'none.yaml')], 'cannot read'),
                           (['--prior', prior, '--mesh', '10'], "not the prior's mesh"),
                           (['--prior', prior, '--channel', '0', '--input-range', '-2', '2'],
                            "not the prior's")):
        assert cli.main(['identify', recording, '--out', str(tmp_path / 'out'),
                         '--no-figures', *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err


def test_without_a_held_out_end_the_prior_is_judged_on_the_folds(other_prior_run):
    _, recording, prior_path = other_prior_run
    u, y = _recorded(recording)
    values = params_file.load_config(prior_path)['compensator']
    prior = Prior.from_model(dict(values, density=np.load(values['density'])))
    fit = identification.identify(u, y, prior=prior, holdout=0.0)
    m = fit.metrics
    assert m['selection'].startswith('5-fold') and m['samples_validation'] == 0
    e = (y - build.build_model(values).run(u))[fit.start:]
    assert m['prior_validation_rms'] == pytest.approx(np.sqrt(np.mean(e * e)), rel=1e-6)
    assert m['candidate_validation_rms'] == min(c['validation_rms'] for c in m['search'])
    assert not m['kept_prior'] and m['candidate_validation_rms'] < 0.05 * e.std()


def test_a_model_converts_itself_to_the_operator_and_to_its_parameters(tmp_path):
    """
    ``Model.preisach_model`` is eq. (3) plus ``R``; ``Model.model_keys`` a compensator's keys.

    The oracle for the operator: every relay of a discrete model summed by hand
    (``helpers.independent.brute_force``) and ``R`` interpolated by hand
    (``helpers.independent.reversible_by_hand``); for the keys: the schema validates them
    and ``Prior.from_model`` reads them back to the same model.
    """
    from preisach_ff.core.options import MODEL_KEYS
    from preisach_ff.experiment import schema
    from helpers.independent import brute_force, reversible_by_hand
    rng = np.random.default_rng(8)
    pieces = [0.1, 0.3, 0.05, 0.2]
    model = identification.Model(density.validate(rng.random((12, 12))), np.array(pieces), 12,
                                 'discrete', (0.0, 2.0), (-3.0, 5.0))
    u = np.cumsum(rng.normal(0.0, 0.12, 600)) % 2.4 - 0.2
    x = np.clip(u - 1.0, -1.0, 1.0)
    expect = 1.0 + 4.0 * (1.0 - sum(pieces)) * brute_force(model.weights, x) + \
        reversible_by_hand(u, pieces, (0.0, 2.0), (-3.0, 5.0))
    assert np.max(np.abs(model.preisach_model().run(u) - expect)) < 1e-12
    path = str(tmp_path / 'density.npy')
    np.save(path, model.weights)
    keys = model.model_keys(path)
    assert tuple(keys) == MODEL_KEYS
    assert keys == {'density': path, 'mesh': 12, 'mode': 'discrete', 'reversible': pieces,
                    'input_range': [0.0, 2.0], 'output_range': [-3.0, 5.0]}
    assert set(MODEL_KEYS) <= set(schema.LIVE_MODEL_KEYS) <= set(
        schema.CHANNEL_KEYS['compensator'])
    values = schema.validate('compensator', dict(keys, channels=['actuator']))
    assert all(values[k] == keys[k] for k in MODEL_KEYS)
    again = Prior.from_model(dict(keys, density=np.load(path)))
    assert np.array_equal(again.weights, model.weights) and again.mesh == 12
    assert (again.mode, again.input_range, again.output_range) == (
        'discrete', (0.0, 2.0), (-3.0, 5.0))
    assert again.reversible.tolist() == pieces
    none = identification.Model(model.weights, None, 12, 'continuous', (-1.0, 1.0), (-1.0, 1.0))
    assert none.model_keys(path)['reversible'] == [0.0]
    assert none.preisach_model().reversible_share == 0.0
