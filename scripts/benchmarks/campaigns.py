"""
The sparse campaigns' oracle: every candidate of a search refitted and scored on unseen runs.

A campaign of :func:`preisach_ff.experiment.synthetic.campaign` is identified with its
last two runs held out (:func:`held_out`); :func:`refitted` fits each candidate the
search tried to the fitted runs and returns its residuals on the held-out runs and
against the noise-free plant on fresh runs of another seed's path: the best of those
is what the search's choice is held against.
"""

import numpy as np

from preisach_ff.core import identification
from preisach_ff.core.identification import design, reversible_columns
from preisach_ff.core.identification.problem import Problem
from preisach_ff.experiment.synthetic import campaign


def held_out(seed, family='magnet'):
    """
    Return ``(plant, u, y, firsts, fresh, truth, holdout)`` of one campaign.

    ``fresh``: the inputs of 20 fresh runs (seed ``seed + 1000``), ``truth`` the
    noise-free plant's output on them (from negative saturation); ``holdout`` the
    ``--holdout`` fraction that holds out the last two runs.
    """
    plant, u, y, firsts = campaign(seed, family=family)
    fresh = campaign(seed + 1000, runs=20, family=family)[1]
    plant.model.reset()
    truth = plant.model.run(fresh)
    start = identification.memory_start(u)
    return plant, u, y, firsts, fresh, truth, (len(u) - firsts[-2]) / (len(u) - start)


def refitted(fit, u, y, fresh, truth, meshes=None):
    """
    Yield ``(candidate, held-out residuals, residuals on the fresh runs)`` of ``fit``'s search.

    Each candidate of ``fit.metrics['search']`` (mesh, penalty, reversible part), of
    ``meshes`` only if given, fitted to the fitted runs of ``(u, y)`` alone, as the
    search fitted it.
    """
    lo, hi = fit.input_range
    x = np.clip((2.0 * np.r_[u, fresh] - (lo + hi)) / (hi - lo), -1.0, 1.0)
    problems = {}
    for c in fit.metrics['search']:
        mesh = c['mesh']
        if meshes is not None and mesh not in meshes:
            continue
        if mesh not in problems:
            problems[mesh] = Problem(design(x, mesh), reversible_columns(x, mesh),
                                     np.r_[y, truth], [(fit.start, fit.split)], None)
        p = problems[mesh]
        rev = None if c['reversible'] == 'linear' else c['reversible']
        params = p.solve([0], c['regularization_relative'], rev)
        yield (c, y[fit.split:] - p.predict(params, fit.split, len(u)),
               truth - p.predict(params, len(u), len(x)))
