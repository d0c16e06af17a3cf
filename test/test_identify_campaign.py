"""
Identification on a sparse, quasi-static campaign (issue 25): runs as folds, standard errors.

The campaign (:func:`preisach_ff.experiment.synthetic.campaign`): a
magnet-like plant (90 % of the output range reversible, a narrow loop) read at
a few hundred settled setpoints in six runs of major and minor loops (steps of
1-3 % of the range), with noise.  The oracle is the synthetic plant itself,
never the identification's own problem: the chosen model, run as the nodes
build it, against the noise-free output of the true model on the two held-out
runs and on 20 fresh runs of another seed's path, in units of the noise std,
over several seeds and both plant families.
"""

import json
import os

import numpy as np
from preisach_ff.app import cli
from preisach_ff.core import identification
from preisach_ff.core.identification import design, reversible_columns, selection
from preisach_ff.core.identification.problem import Problem
from preisach_ff.experiment import synthetic
import pytest


#: One xdist worker takes the whole module (make test: --dist loadgroup): the campaign,
#: module-scoped, is made once.
pytestmark = pytest.mark.xdist_group('identify_campaign')

#: The chosen model's RMS against the noise-free plant on 20 fresh runs, at most this many
#: noise stds (seeds 0-5: at most 1.6 magnet, 2.3 actuator).
ON_FRESH_RUNS = {'magnet': 2.0, 'actuator': 2.5}
#: The same on the two held-out runs: their minor loops lie at levels no fitted run
#: reversed at, which the actuator family's wide loop extrapolates worst (seeds 0-5: at
#: most 1.7 magnet, 6.1 actuator, seed 5; docs/identification.md, the weak spot).
ON_HELD_OUT_RUNS = {'magnet': 2.0, 'actuator': 8.0}


@pytest.fixture(scope='module')
def campaign():
    plant, u, y, firsts = synthetic.campaign(seed=3)
    start = identification.memory_start(u)
    holdout = (len(u) - firsts[-2]) / (len(u) - start)      # the last two runs
    return plant, u, y, firsts, holdout


@pytest.fixture(scope='module')
def fits(campaign):
    """Return ``{given: identify of the campaign}``: its runs given (True) or found (False)."""
    _, u, y, firsts, holdout = campaign
    runs = np.searchsorted(firsts, np.arange(len(u)), side='right')
    return {given: identification.identify(u, y, holdout=holdout, runs=runs if given else None)
            for given in (True, False)}


def _rms(e):
    return float(np.sqrt(np.mean(np.square(e))))


def _against_the_truth(plant, u, y, fit, family, seed):
    """
    Check ``fit`` against the noise-free plant: held-out runs, fresh runs, a straight line.

    The truth is the plant's own model (the density it was built from), run from
    negative saturation over the campaign's input and over 20 fresh runs of
    another seed; the fit as the nodes build it (:meth:`~.Model.preisach_model`).
    """
    noise = synthetic.FAMILIES[family][3]
    fresh = synthetic.campaign(seed + 1000, runs=20, family=family)[1]
    truth = plant.model
    truth.reset()
    y_true = truth.run(u)
    truth.reset()
    y_fresh = truth.run(fresh)
    assert _rms(y - y_true) == pytest.approx(noise, rel=0.3)     # the noise is what it says
    model = fit.preisach_model()
    held = _rms(model.run(u)[fit.split:] - y_true[fit.split:])
    model.reset()
    on_fresh = _rms(model.run(fresh) - y_fresh)
    assert held <= ON_HELD_OUT_RUNS[family] * noise and \
        on_fresh <= ON_FRESH_RUNS[family] * noise, (family, seed, held / noise, on_fresh / noise)
    line = np.polyfit(u[fit.start:fit.split], y[fit.start:fit.split], 1)
    assert _rms(np.polyval(line, fresh) - y_fresh) >= 20.0 * on_fresh
    return held, on_fresh


@pytest.mark.parametrize('given', [True, False], ids=['runs-given', 'cycles-found'])
def test_campaign_fits_the_true_plant_within_the_noise(campaign, fits, given):
    plant, u, y, firsts, holdout = campaign
    fit = fits[given]
    m = fit.metrics
    assert fit.split == firsts[-2]
    folds = m['folds']
    assert folds['kind'] == ('runs' if given else 'cycles')
    assert folds['rule'] == selection.RULE and folds['why']
    assert folds['standard_errors'] == selection.STANDARD_ERRORS
    # the folds are the four fitted runs, found from the input alike (within a sample:
    # a run ends where the next starts, at the lowest current)
    assert len(folds['blocks']) == 4 and m['selection'] == f'leave one of 4 {folds["kind"]} out'
    for (lo, _), first in zip(folds['blocks'][1:], firsts[1:4]):
        assert abs(lo - first) <= 1
    # the reported held-out error is the model's on the held-out runs, run as the nodes do
    model = fit.preisach_model()
    assert _rms(y[fit.split:] - model.run(u)[fit.split:]) == pytest.approx(
        m['validation_rms'], rel=1e-9)
    _against_the_truth(plant, u, y, fit, 'magnet', 3)


@pytest.mark.slow
@pytest.mark.parametrize('family', ['magnet', 'actuator'])
def test_campaigns_of_six_seeds_fit_the_true_plant_within_the_noise(family):
    """Seeds 1, 2, 4, 5 of each family (0 and 3 above), the last two runs held out."""
    for seed in (1, 2, 4, 5):
        plant, u, y, firsts = synthetic.campaign(seed, family=family)
        start = identification.memory_start(u)
        fit = identification.identify(u, y, holdout=(len(u) - firsts[-2]) / (len(u) - start))
        assert fit.split == firsts[-2]
        _against_the_truth(plant, u, y, fit, family, seed)


def test_the_simplest_within_the_standard_errors_is_chosen():
    def c(mesh, rel, rev, rms, folds):
        return {'mesh': mesh, 'regularization_relative': rel, 'reversible': rev,
                'validation_rms': rms, 'fold_rms': folds}
    best = c(40, 1e-4, 1e-2, 1.0, [1.0, 1.2, 0.8, 1.0])
    # fold by fold 0.2 worse or better: the standard error of the differences is 0.12
    near = [c(20, 1e-2, 'linear', 1.09, [1.2, 1.0, 1.0, 1.2]),
            c(20, 1e-3, 'linear', 1.05, [1.2, 1.0, 1.0, 1.0]),
            c(20, 1e-2, 1.0, 1.02, [1.2, 1.0, 0.8, 1.0])]
    # 0.1 worse on every fold: no spread of the differences, so not within
    far = [c(10, 1.0, 'linear', 1.1, [1.1, 1.3, 0.9, 1.1]), c(5, 1.0, 'linear', 3.0, [3.0] * 4)]
    # within one: mesh 20; of those linear; of those the larger penalty
    assert selection.choose_simplest([best] + near + far, 1.0) is near[0]
    assert selection.choose_simplest([best, near[2]], 1.0) is near[2]
    assert selection.choose_simplest([best] + far, 1.0) is best
    # within a quarter (the default): 0.02 worse, a quarter of its 0.082 is 0.0204; the
    # linear ones 0.09 (of 0.12 / 4) and 0.05 (of 0.096 / 4) worse are not within it
    assert selection.STANDARD_ERRORS == 0.25
    assert selection.choose_simplest([best] + near + far) is near[2]
    assert selection.choose_simplest([best] + near[:2] + far) is best


def test_cycles_are_the_returns_to_the_lower_extreme():
    x = np.array([-1, 0, 1, 0, -0.9, -1, -0.5, 0.5, 1, -0.2, -0.8, -0.7, -0.9, 0.0, 0.9, -1.0])
    assert selection.cycles(x, 0, len(x)) == [0, 5, 12, 15]
    assert selection.cycles(x, 2, 10) == [2, 5]
    # a stream that never leaves the middle third has one cycle
    assert selection.cycles(np.array([-0.2, 0.2, -0.2, 0.2]), 0, 4) == [0]


def test_few_runs_fall_back_to_interleaved_blocks_and_say_why():
    x = np.linspace(-1, 1, 300)
    x = np.r_[x, x[::-1]]
    blocks, folds, how, info = selection.validation_folds(x, 0, len(x), len(x), runs=[0, 300])
    assert info['kind'] == 'interleaved' and 'too few' in info['why']
    assert len(folds) == selection.FOLDS and 'interleaved' in how
    blocks, folds, how, info = selection.validation_folds(x, 0, 500, len(x),
                                                          runs=[0, 150, 300, 450])
    assert info['kind'] == 'runs' and len(folds) == 3 and blocks[-1] == (500, len(x))
    # the run the held-out end cuts (50 samples, less than half the median) joins its neighbour
    assert info['blocks'] == [[0, 150], [150, 300], [300, 500]]


def _write_runs(tmp_path, u, y, firsts):
    """Write one CSV per run and one CSV with a run column; return their paths."""
    edges = list(firsts) + [len(u)]
    files = []
    for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        files.append(str(tmp_path / f'run{k}.csv'))
        np.savetxt(files[-1], np.c_[u[lo:hi], y[lo:hi]], delimiter=',', header='u,y',
                   comments='')
    labels = np.searchsorted(firsts, np.arange(len(u)), side='right') * 10 + 3
    column = str(tmp_path / 'all.csv')
    np.savetxt(column, np.c_[labels, u, y], delimiter=',', header='run,u,y', comments='')
    return files, column


def test_one_file_per_run_is_the_run_column(tmp_path, campaign, fits):
    _, u, y, firsts, holdout = campaign
    files, column = _write_runs(tmp_path, u, y, firsts)
    written = []
    for k, recording in enumerate((files, [column])):
        out = str(tmp_path / f'out{k}')
        assert cli.main(['identify', *recording, '--out', out, '--no-figures', '--holdout',
                         str(holdout)]) == 0
        m = json.load(open(os.path.join(out, 'metrics.json')))
        assert m['folds']['kind'] == 'runs' and m['samples_validation'] == len(u) - firsts[-2]
        assert m['recording'] == ([os.path.abspath(f) for f in files] if k == 0
                                  else os.path.abspath(column))
        written.append(np.load(os.path.join(out, 'density.npy')))
    assert np.max(np.abs(written[0] - written[1])) < 1e-12
    # the identify call on the same samples with the same runs fits the same
    assert np.max(np.abs(fits[True].weights - written[0])) < 1e-12


def test_wiped_memory_fits_runs_that_start_from_unrecorded_saturation():
    """
    Each run starts at 60 % of the range after a saturation at the top that is not recorded.

    A minor loop there (steps of 2 % of the range), then down to the bottom, up
    to the top and down again, and up to 60 %: carried on, the memory at the
    next run's start would be that of the rise.
    """
    model = synthetic.campaign(seed=1)[0].model
    lo, hi = synthetic.CAMPAIGN_INPUT
    level = lo + 0.6 * (hi - lo)
    rng = np.random.default_rng(3)
    u, y, starts = [], [], []
    for k in range(6):
        run = np.r_[level - 0.02 * (hi - lo) * np.array([0, 1, 2, 1]),
                    np.linspace(level, lo, 8), np.linspace(lo, hi, 11)[1:],
                    np.linspace(hi, lo, 11)[1:], np.linspace(lo, level, 8 + k)[1:]]
        model.run(np.array([hi]))                   # not recorded: the nearer saturation
        starts.append(len(u))
        u += run.tolist()
        y += (model.run(run) + rng.normal(0.0, synthetic.CAMPAIGN_NOISE, len(run))).tolist()
    u, y = np.array(u), np.array(y)
    runs = np.searchsorted(starts, np.arange(len(u)), side='right')
    holdout = (len(u) - starts[-2]) / len(u)
    wiped = identification.identify(u, y, holdout=holdout, runs=runs, between_runs='wiped')
    start = identification.memory_start(u)
    carried = identification.identify(u, y, holdout=(len(u) - starts[-2]) / (len(u) - start),
                                      runs=runs)
    assert wiped.start == 0 and any('memory wiped' in n for n in wiped.notes)
    assert wiped.split == starts[-2] == carried.split

    def first_samples(fit):     # of each held-out run, before it reaches an extreme
        at = np.array([k for s in starts if s >= fit.split for k in range(s, s + 5)])
        e = y[at] - fit.prediction[at - fit.start]
        return float(np.sqrt(np.mean(e * e)))
    assert first_samples(wiped) < 2.5 * synthetic.CAMPAIGN_NOISE
    assert first_samples(carried) > 3.0 * first_samples(wiped)
    assert wiped.metrics['validation_rms'] < 2.5 * synthetic.CAMPAIGN_NOISE


def test_design_wipes_are_a_saturation_sample_before(campaign):
    rng = np.random.default_rng(0)
    x = np.clip(rng.normal(0.0, 0.5, 200).cumsum() * 0.1, -1.0, 1.0)
    wipes = [0, 40, 41, 120]
    full, kept = [], []
    for k, xk in enumerate(x):
        if k in wipes:
            full.append(1.0 if xk >= 0.0 else -1.0)
        kept.append(len(full))
        full.append(xk)
    g = identification.cumulate(rng.random(10 * 11 // 2), 10)
    for mode in ('continuous', 'discrete'):
        with_wipes = design(x, 10, mode, wipes).predict(g, 0, len(x))
        inserted = design(np.array(full), 10, mode).predict(g, 0, len(full))[kept]
        assert np.max(np.abs(with_wipes - inserted)) < 1e-12


def test_bad_run_columns_and_channels_get_one_line(tmp_path, capsys):
    bad = tmp_path / 'bad.csv'
    bad.write_text('run,u,y\n' + ''.join(f'{"x" if k == 5 else k // 20},{np.sin(k / 5)},'
                                         f'{np.sin(k / 5)}\n' for k in range(60)))
    assert cli.main(['identify', str(bad), '--out', str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and 'run column must hold a number' in err
    with pytest.raises(SystemExit) as exit:
        cli.main(['identify', str(bad), '--out', str(tmp_path / 'o'), '--between-runs',
                  'sometimes'])
    assert exit.value.code == 2


def test_holdout_on_runs_starts_at_the_nearest_run(tmp_path, capsys, campaign):
    """``--holdout`` on a six-run record holds out whole runs: the nearest run start."""
    _, u, y, firsts, _ = campaign
    files, _ = _write_runs(tmp_path, u, y, firsts)
    start = identification.memory_start(u)
    # a fraction whose sample lies a third of the way into run 4 (of 0-5)
    asked = firsts[4] + (firsts[5] - firsts[4]) // 3
    holdout = (len(u) - asked) / (len(u) - start)
    requested = start + int(round((len(u) - start) * (1.0 - holdout)))
    assert requested != firsts[4] and abs(requested - firsts[4]) < abs(requested - firsts[5])
    out = str(tmp_path / 'out')
    assert cli.main(['identify', *files, '--out', out, '--no-figures', '--holdout',
                     str(holdout)]) == 0
    m = json.load(open(os.path.join(out, 'metrics.json')))
    assert m['samples_validation'] == len(u) - firsts[4]
    assert m['holdout']['run_boundary'] and m['holdout']['split'] == firsts[4]
    assert m['holdout']['requested_split'] == requested and m['holdout']['requested'] == holdout
    assert f'held out from sample {firsts[4]}, the start of run 5 of 6' in capsys.readouterr().out
    # the held-out error is that of the model on the last two runs, run as the nodes do
    weights = np.load(os.path.join(out, 'density.npy'))
    runs = np.searchsorted(firsts, np.arange(len(u)), side='right')
    fit = identification.identify(u, y, holdout=holdout, runs=runs)
    assert fit.split == firsts[4] and np.max(np.abs(fit.weights - weights)) < 1e-12
    model = fit.preisach_model()
    e = y[firsts[4]:] - model.run(u)[firsts[4]:]
    assert abs(float(np.sqrt(np.mean(e * e))) - m['validation_rms']) < 1e-9
    # without runs the fraction is taken as asked
    fit = identification.identify(u, y, holdout=holdout)
    assert fit.split == requested and not fit.metrics['holdout']['run_boundary']


def test_penalty_zero_only_where_the_folds_determine_the_fit(fits):
    """Without a penalty a mesh with more unknowns than a fold's samples is not tried."""
    fit = fits[False]          # identify(u, y, holdout=holdout): the folds found as cycles
    blocks = fit.metrics['folds']['blocks']
    fitted = sum(hi - lo for lo, hi in blocks)
    least = fitted - max(hi - lo for lo, hi in blocks)       # leave one out: the smallest fit
    tried = {}
    for c in fit.metrics['search']:
        tried.setdefault(c['mesh'], set()).add(c['regularization_relative'])
    undetermined = [m for m in tried if m * (m + 1) // 2 + m >= least]
    assert undetermined and all(0.0 not in tried[m] for m in undetermined)
    assert all(m * (m + 1) // 2 + m < least for m in tried if 0.0 in tried[m])


def test_a_second_plant_family_fits_the_true_plant_within_the_noise():
    """An actuator-like plant (half reversible, a wide loop, 2.5 times the noise), seed 0."""
    plant, u, y, firsts = synthetic.campaign(0, family='actuator')
    start = identification.memory_start(u)
    fit = identification.identify(u, y, holdout=(len(u) - firsts[-2]) / (len(u) - start))
    assert fit.split == firsts[-2] and fit.metrics['folds']['kind'] == 'cycles'
    _against_the_truth(plant, u, y, fit, 'actuator', 0)
    assert fit.metrics['baseline_rms'] >= 5.0 * fit.metrics['validation_rms']


def test_a_fold_fits_its_training_blocks_only():
    """
    A fold's fit sees its training blocks, not the left-out run nor the held-out end.

    The oracle: the same fit on a problem that holds only the training blocks
    (its normal equations the sum of theirs, no other block to subtract).
    With more training blocks than others the fold's equations are the whole
    record's less the others: each of those must be taken out, not added.
    """
    rng = np.random.default_rng(5)
    k = np.arange(300)
    x = np.r_[-1.0, np.sin(0.3 * k[1:]) * (0.6 + 0.4 * np.cos(0.05 * k[1:]))]
    y = np.tanh(2.0 * x) + rng.normal(0.0, 1e-2, len(x))
    ranges = [(0, 60), (60, 120), (120, 180), (180, 240), (240, 300)]
    everything = Problem(design(x, 5), reversible_columns(x, 5), y, ranges, None)
    for train in ([1, 2, 3], [0, 1, 2, 3], [0, 2, 4], [1, 2]):
        alone = Problem(design(x, 5), reversible_columns(x, 5), y,
                        [ranges[i] for i in train], None)
        assert everything._normal(train).count == sum(ranges[i][1] - ranges[i][0]
                                                      for i in train)
        np.testing.assert_allclose(everything._normal(train).H,
                                   alone._normal(range(len(train))).H, atol=1e-8)
        for rev in (None, 1e-2):
            mine = everything.solve(train, 1e-3, rev)
            theirs = alone.solve(list(range(len(train))), 1e-3, rev)
            for a, b in zip(mine, theirs):
                np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9)
