"""
On what ``identify`` chooses the mesh and penalties (core/identification/selection.py's claim).

Penalized least squares fit their own samples the better the smaller the
penalty (the training residual never falls as the penalty grows), so a choice
scored on the fitted samples would always take the smallest penalty tried.
Scored on samples the fits did not see, noisy data on a fine mesh want smoothing.
"""

import numpy as np
from preisach_ff.core import density, identification, signals
from preisach_ff.core.preisach import PreisachModel
import pytest


#: One xdist worker takes the whole module (make test: --dist loadgroup): the noisy run,
#: module-scoped, is made once.
pytestmark = pytest.mark.xdist_group('identification_selection')


@pytest.fixture(scope='module')
def noisy():
    w = density.gaussian(24, (0.2, -0.3), ((0.08, 0.02), (0.02, 0.08)))
    u = signals.Excitation(extrema=40, amplitude=1.5, seed=0, duration=4.0)(
        np.arange(4001) * 1e-3)
    y = PreisachModel(w, mode='continuous', u_range=(-1.5, 1.5), y_range=(-1.0, 2.0)).run(u)
    return u, y + np.random.default_rng(0).normal(0.0, 1e-2, len(y))


def test_without_a_held_out_end_the_folds_choose_not_the_fit_data(noisy):
    fit = identification.identify(*noisy, mesh=30, holdout=0.0)
    m = fit.metrics
    assert m['samples_validation'] == 0 and 'fold' in m['selection']
    smallest = min(c['regularization_relative'] for c in m['search'])
    assert m['regularization_relative'] > smallest   # the fit data would choose that


def test_a_held_out_end_chooses_and_reports_the_winner_s_own_score(noisy):
    fit = identification.identify(*noisy, mesh=30, holdout=0.2)
    m = fit.metrics
    smallest = min(c['regularization_relative'] for c in m['search'])
    assert m['selection'] == 'holdout' and m['regularization_relative'] > smallest
    best = min(c['validation_rms'] for c in m['search'])
    assert m['validation_rms'] == pytest.approx(best, rel=1e-6)
